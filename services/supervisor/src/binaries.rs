//! Where the set's binaries come from.
//!
//! Every service is its own executable (`rig-emulator`, `rig-plant`, ...),
//! and so is every tool `rig` runs (`rig-plot` draws the figures, `rig-sim`
//! makes a campaign's in-process runs), so each process links only what it
//! uses. A set names its binaries by file name, and they, like the tools,
//! are looked up beside the `rig` executable, as they are installed
//! on the rig PC (`/opt/rigstack/bin`) and as cargo builds them
//! (`target/release`). A name with a `/` is a path; anything else not found
//! beside `rig` is looked up on `PATH`.
//!
//! `cargo run -- test ...` builds only `rig` itself. When `rig` runs under
//! cargo (cargo sets `CARGO` and `CARGO_MANIFEST_DIR` for what it runs) from
//! a cargo target directory (one with cargo's `CACHEDIR.TAG`), it first
//! builds the binaries the set needs with that cargo and profile, so they
//! are never stale: a no-op when they are up to date. A deployed `rig` has
//! neither. The tests build every binary first (`rig_testkit::binary`) and
//! start `rig` without `CARGO`.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};

/// The binary that draws every figure: `rig test`'s `plot.png`, `rig
/// campaign`'s `report.html`, `rig replay`'s `replay.png`. Drawing stays out
/// of `rig`, so that the supervisor, at real-time priority on the rig PC,
/// links no plotting, font or image code (tests/linking.rs).
pub const PLOT_TOOL: &str = "rig-plot";

/// The executable a set's `binary` names: beside `launcher`, a path, or a
/// name for `PATH`.
pub fn resolve(launcher: &Path, binary: &str) -> PathBuf {
    if binary.contains('/') {
        return PathBuf::from(binary);
    }
    launcher
        .parent()
        .map(|dir| dir.join(binary))
        .filter(|p| p.is_file())
        .unwrap_or_else(|| PathBuf::from(binary))
}

/// A set names a binary that is not there: bad input (`rig test` exits 2).
#[derive(Debug, thiserror::Error)]
#[error("process set {set}: `{process}` names binary `{binary}`, {problem}")]
pub struct UnknownBinary {
    pub set: PathBuf,
    pub process: String,
    pub binary: String,
    pub problem: String,
}

/// Checks that `binary` (as [`resolve`] finds it) is an executable file;
/// says where it was looked for if not.
pub fn check(launcher: &Path, binary: &str) -> std::result::Result<PathBuf, String> {
    use std::os::unix::fs::PermissionsExt;
    let path = resolve(launcher, binary);
    let found = if path.components().count() > 1 {
        Some(path.clone())
    } else {
        // A bare name: what `Command` would run from PATH.
        std::env::var_os("PATH").and_then(|paths| {
            std::env::split_paths(&paths)
                .map(|dir| dir.join(&path))
                .find(|p| p.is_file())
        })
    };
    let beside = launcher
        .parent()
        .map_or_else(|| "`rig`".to_owned(), |d| d.display().to_string());
    let Some(found) = found.filter(|p| p.exists()) else {
        return Err(if binary.contains('/') {
            "which does not exist".to_owned()
        } else {
            format!("which is neither beside rig ({beside}) nor on PATH")
        });
    };
    match std::fs::metadata(&found) {
        Ok(m) if m.is_file() && m.permissions().mode() & 0o111 != 0 => Ok(found),
        Ok(_) => Err(format!("but {} is not an executable file", found.display())),
        Err(e) => Err(format!("but {}: {e}", found.display())),
    }
}

/// Builds `binaries` (file names of workspace binaries) when `launcher` runs
/// under cargo from this workspace's target directory; otherwise does
/// nothing. Names with a `/` are paths and are left alone.
pub fn build_if_under_cargo(launcher: &Path, binaries: &[&str]) -> Result<()> {
    let (Some(cargo), Some(manifest_dir)) = (
        std::env::var_os("CARGO"),
        std::env::var_os("CARGO_MANIFEST_DIR"),
    ) else {
        return Ok(());
    };
    let Some(profile_dir) = launcher.parent() else {
        return Ok(());
    };
    if !in_cargo_target_dir(profile_dir) {
        return Ok(());
    }
    let mut names: Vec<&str> = binaries
        .iter()
        .copied()
        .filter(|b| !b.contains('/'))
        .collect();
    names.sort_unstable();
    names.dedup();
    if names.is_empty() {
        return Ok(());
    }
    let mut command = Command::new(cargo);
    command
        .args(["build", "--workspace"])
        .current_dir(&manifest_dir);
    match profile_dir.file_name().and_then(|n| n.to_str()) {
        Some("debug") => {}
        Some("release") => {
            command.arg("--release");
        }
        Some(other) => {
            command.args(["--profile", other]);
        }
        None => return Ok(()),
    }
    for name in &names {
        command.args(["--bin", name]);
    }
    tracing::info!(binaries = ?names, "started by cargo: building the set's binaries");
    let status = command
        .status()
        .with_context(|| format!("running cargo build for {names:?}"))?;
    if !status.success() {
        bail!("cargo build of the set's binaries {names:?} failed ({status})");
    }
    Ok(())
}

/// Whether `profile_dir` (`target/release`, `target/debug`, ...) is in a
/// directory cargo made: cargo marks its target directories with
/// `CACHEDIR.TAG`.
fn in_cargo_target_dir(profile_dir: &Path) -> bool {
    profile_dir
        .parent()
        .is_some_and(|target| target.join("CACHEDIR.TAG").is_file())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_name_is_looked_up_beside_the_launcher_and_a_path_is_taken_as_it_is() {
        let dir = tempfile::tempdir().expect("tempdir");
        let launcher = dir.path().join("rig");
        std::fs::write(dir.path().join("rig-emulator"), b"").expect("write");
        assert_eq!(
            resolve(&launcher, "rig-emulator"),
            dir.path().join("rig-emulator")
        );
        assert_eq!(resolve(&launcher, "rig-other"), PathBuf::from("rig-other"));
        assert_eq!(
            resolve(&launcher, "/opt/x/rig-brake"),
            PathBuf::from("/opt/x/rig-brake")
        );
    }

    #[test]
    fn a_missing_or_non_executable_binary_is_named_with_where_it_was_looked_for() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().expect("tempdir");
        let launcher = dir.path().join("rig");
        let problem = check(&launcher, "rig-nonesuch").expect_err("missing");
        assert!(problem.contains("neither beside rig"), "{problem}");
        let plain = dir.path().join("rig-plain");
        std::fs::write(&plain, b"").expect("write");
        let problem = check(&launcher, "rig-plain").expect_err("not executable");
        assert!(problem.contains("not an executable"), "{problem}");
        std::fs::set_permissions(&plain, std::fs::Permissions::from_mode(0o755)).expect("chmod");
        assert_eq!(check(&launcher, "rig-plain").expect("found"), plain);
        assert!(check(&launcher, "sh").is_ok(), "found on PATH");
        assert!(check(&launcher, "/no/such/rig-brake").is_err());
    }

    #[test]
    fn only_a_profile_directory_of_a_cargo_target_directory_counts_as_a_build() {
        let dir = tempfile::tempdir().expect("tempdir");
        let profile = dir.path().join("release");
        std::fs::create_dir(&profile).expect("mkdir");
        assert!(!in_cargo_target_dir(&profile), "an install directory");
        std::fs::write(dir.path().join("CACHEDIR.TAG"), b"Signature").expect("write");
        assert!(in_cargo_target_dir(&profile));
    }
}
