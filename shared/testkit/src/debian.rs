//! Programs the tests run that come from Debian's packages (Slurm, munge,
//! `systemd-analyze`, `ip`): found on `PATH`, or else installed with apt-get,
//! once per machine, by the first test that needs one. A fresh machine of
//! this project's kind lacks some of them, and the README's test command
//! must pass there with nothing installed by hand.
//!
//! Test binaries run at the same time, so the install is under a lock that
//! every test process of the machine shares (in the temporary directory,
//! not `target/`: the packages go to the machine, not to one checkout), and
//! apt-get waits for dpkg's own lock rather than failing on it. Without
//! root, nothing can be installed: the test fails with the command that
//! installs the packages. Nothing skips.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;

/// Where Debian puts programs besides a user's `PATH` (the Slurm daemons
/// are in `/usr/sbin`).
const SYSTEM_DIRS: [&str; 4] = ["/usr/sbin", "/sbin", "/usr/bin", "/bin"];

/// How long apt-get waits for dpkg's lock, s (another installer may hold it).
const DPKG_LOCK_TIMEOUT_S: u32 = 600;

/// The path of `program`, installing `packages` first when it is missing.
/// Panics, saying what to run, when it cannot be had.
pub fn debian_program(program: &str, packages: &[&str]) -> PathBuf {
    static INSTALLED: Mutex<Vec<(String, PathBuf)>> = Mutex::new(Vec::new());
    let mut installed = INSTALLED.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((_, path)) = installed.iter().find(|(p, _)| p == program) {
        return path.clone();
    }
    match find_or_install(program, packages) {
        Ok(path) => {
            installed.push((program.to_owned(), path.clone()));
            path
        }
        Err(e) => panic!("{program}: {e}"),
    }
}

fn find_or_install(program: &str, packages: &[&str]) -> Result<PathBuf, String> {
    if let Some(path) = find(program) {
        return Ok(path);
    }
    let install = format!("apt-get install -y {}", packages.join(" "));
    if !is_root() {
        return Err(format!(
            "not installed, and only root can install it: run `sudo {install}` \
             (as root the tests install it themselves)"
        ));
    }
    let _lock = crate::lock(&std::env::temp_dir().join("rigstack-testkit-apt.lock"))?;
    // Another test process may have installed it while this one waited.
    if let Some(path) = find(program) {
        return Ok(path);
    }
    eprintln!("rig-testkit: {program} is missing; {install}");
    let lock_wait = format!("DPkg::Lock::Timeout={DPKG_LOCK_TIMEOUT_S}");
    apt(&["-qq", "-o", &lock_wait, "update"])?;
    let mut args = vec!["-y", "-qq", "-o", &lock_wait, "install"];
    args.extend_from_slice(packages);
    apt(&args)?;
    find(program).ok_or_else(|| {
        format!("`{install}` succeeded, but {program} is still not on PATH or in /usr/sbin")
    })
}

fn apt(args: &[&str]) -> Result<(), String> {
    let out = Command::new("apt-get")
        .args(args)
        .env("DEBIAN_FRONTEND", "noninteractive")
        .output()
        .map_err(|e| format!("apt-get: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "apt-get {} failed ({}): {}",
            args.join(" "),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// `program` on `PATH` or in the system directories, as an executable file.
fn find(program: &str) -> Option<PathBuf> {
    use std::os::unix::fs::PermissionsExt;
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path)
        .chain(SYSTEM_DIRS.iter().map(PathBuf::from))
        .map(|dir| dir.join(program))
        .find(|candidate| {
            std::fs::metadata(candidate)
                .is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
        })
}

fn is_root() -> bool {
    // /proc/self/status's Uid line: real, effective, saved, filesystem.
    std::fs::read_to_string(Path::new("/proc/self/status"))
        .ok()
        .and_then(|status| {
            status
                .lines()
                .find_map(|l| l.strip_prefix("Uid:"))
                .and_then(|ids| ids.split_whitespace().nth(1).map(|euid| euid == "0"))
        })
        .unwrap_or(false)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_program_on_the_path_is_found_without_installing_anything() {
        let sh = debian_program("sh", &["dash"]);
        assert!(sh.is_file(), "{}", sh.display());
    }

    #[test]
    fn a_program_that_is_nowhere_is_not_found() {
        assert_eq!(find("rigstack-no-such-program"), None);
    }
}
