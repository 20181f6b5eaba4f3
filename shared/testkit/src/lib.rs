//! Helpers for the workspace's tests (dev-only): the workspace binaries,
//! built fresh; an iceoryx2 prefix and root of their own for every run; the
//! Python interpreter of a virtual environment under `target/` with the
//! packages the tests need (and the repo's own package, `python/`); and
//! `iox2`, iceoryx2's command line, built into `target/`; and the programs
//! of Debian's packages a test runs, installed when missing ([`debian`]).
//!
//! Nothing here skips: a missing tool is an error that says what is missing.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicUsize, Ordering};

use rig_node::ipc::IpcSettings;

pub mod book;
pub mod debian;
pub use debian::debian_program;

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .canonicalize()
        .expect("the workspace root exists")
}

/// The target directory and profile directory of the running test binary
/// (`target/debug/deps/NAME-HASH` → `target/debug`).
pub fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("the test binary has a path");
    let deps = exe.parent().expect("the test binary is in deps/");
    deps.parent()
        .expect("deps/ is in the profile dir")
        .to_owned()
}

/// A workspace binary (`rig-emulator`, `rig-plot`, ...), in the running
/// test's profile. The first call in a test process builds every binary of
/// the workspace with the cargo that runs the tests, so no test ever starts
/// a stale one (cargo builds only the binaries of the package under test).
pub fn binary(name: &str) -> PathBuf {
    static BUILT: OnceLock<Result<(), String>> = OnceLock::new();
    let built = BUILT.get_or_init(build_workspace_binaries);
    if let Err(e) = built {
        panic!("building the workspace binaries: {e}");
    }
    let path = profile_dir().join(name);
    assert!(
        path.is_file(),
        "{name} is not a binary of the workspace ({} missing)",
        path.display()
    );
    path
}

fn build_workspace_binaries() -> Result<(), String> {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let dir = profile_dir();
    let mut command = Command::new(cargo);
    command
        .args(["build", "--workspace", "--bins"])
        .current_dir(workspace_root());
    match dir.file_name().and_then(|n| n.to_str()) {
        Some("debug") => {}
        Some("release") => {
            command.arg("--release");
        }
        Some(other) => {
            command.args(["--profile", other]);
        }
        None => return Err(format!("no profile in {}", dir.display())),
    }
    let status = command.status().map_err(|e| format!("cargo: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("cargo build --workspace --bins: {status}"))
    }
}

/// An iceoryx2 prefix and a short root of its own for one run, so tests run
/// in parallel without meeting. `tag` names the test file in the prefix.
pub fn isolation(tag: &str) -> IpcSettings {
    static RUN: AtomicUsize = AtomicUsize::new(0);
    let n = RUN.fetch_add(1, Ordering::Relaxed);
    let id = format!("{tag}{}_{n}", std::process::id());
    IpcSettings {
        prefix: format!("{id}_"),
        // Unix socket paths end at ~108 bytes: keep the root short.
        root: format!("/tmp/{id}/"),
    }
}

/// Removes everything of a test's own [`isolation`]: iceoryx2's files of
/// the prefix and the whole root, which the test owns. (A supervisor's
/// cleanup leaves directories it did not make; a test's root is its own.)
pub fn remove_isolation(ipc: &IpcSettings) {
    ipc.remove_files();
    let _ = std::fs::remove_dir_all(&ipc.root);
}

/// What a set of `ipc` left in `/dev/shm`.
pub fn shm_leftovers(ipc: &IpcSettings) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(&ipc.prefix))
                .collect()
        })
        .unwrap_or_default()
}

/// What a set of `ipc` left under its root: every entry, as a path below
/// the root, directories included; nothing when the root is gone.
pub fn root_leftovers(ipc: &IpcSettings) -> Vec<String> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<String>) {
        for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let path = entry.path();
            let below = path.strip_prefix(root).unwrap_or(&path);
            out.push(below.display().to_string());
            if entry.file_type().is_ok_and(|t| t.is_dir()) {
                walk(root, &path, out);
            }
        }
    }
    let root = Path::new(&ipc.root);
    let mut out = Vec::new();
    walk(root, root, &mut out);
    out.sort();
    out
}

/// Whether process `pid` still runs: a zombie (exited, not yet reaped by
/// whoever inherited it) does not.
pub fn process_running(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|stat| {
        stat.rfind(')')
            .and_then(|i| stat[i + 1..].split_whitespace().next())
            .is_some_and(|state| state != "Z" && state != "X")
    })
}

/// `tools/check_mcap.py` (the official Python MCAP reader) on a recording:
/// its exit code, its JSON report (`Null` if it printed none) and its
/// stderr.
pub fn check_mcap(recording: &Path, allow_torn: bool) -> (i32, serde_json::Value, String) {
    let mut command = Command::new(python());
    command.arg(workspace_root().join("tools/check_mcap.py"));
    if allow_torn {
        command.arg("--allow-torn");
    }
    let out = command
        .arg(recording)
        .output()
        .expect("the tests' python runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let report = serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null);
    (out.status.code().unwrap_or(-1), report, stderr)
}

/// `tools/lichtblick-check` (Lichtblick's MCAP and ROS 2 decoders, under
/// Node.js) on a recording: its exit code, its JSON report (`Null` if it
/// printed none) and its stderr.
pub fn lichtblick_check(recording: &Path, allow_torn: bool) -> (i32, serde_json::Value, String) {
    let tool = node_tool("lichtblick-check");
    let mut command = Command::new("node");
    command.arg(tool.join("check.mjs"));
    if allow_torn {
        command.arg("--allow-torn");
    }
    let out = command
        .arg(recording)
        .output()
        .expect("node runs (is Node.js installed?)");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let report = serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null);
    (out.status.code().unwrap_or(-1), report, stderr)
}

/// `tools/compare_runs.py A B` on two run directories (their summaries'
/// physics keys and every data topic of their recordings, value for
/// value): its exit code and its output, stdout then stderr.
pub fn compare_runs(a: &Path, b: &Path) -> (i32, String) {
    let out = Command::new(python())
        .arg(workspace_root().join("tools/compare_runs.py"))
        .args([a, b])
        .output()
        .expect("the tests' python runs");
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    (out.status.code().unwrap_or(-1), text)
}

/// The file listing the Python packages the tests use, pinned.
pub fn python_requirements() -> PathBuf {
    workspace_root().join("tools/requirements-test.txt")
}

/// The Python interpreter of `target/py`, a virtual environment with
/// [`python_requirements`] installed. Made on first use (pip needs the
/// package registry then); later calls reuse it. Panics, saying why, when it
/// cannot be made.
pub fn python() -> PathBuf {
    static PYTHON: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    match PYTHON.get_or_init(make_venv) {
        Ok(path) => path.clone(),
        Err(e) => panic!("the tests' Python environment (target/py): {e}"),
    }
}

fn make_venv() -> Result<PathBuf, String> {
    let venv = profile_dir()
        .parent()
        .ok_or("no target directory")?
        .join("py");
    let python = venv.join("bin/python");
    let requirements = python_requirements();
    let wanted = std::fs::read_to_string(&requirements)
        .map_err(|e| format!("{}: {e}", requirements.display()))?;
    let stamp = venv.join("requirements.txt");
    // Test binaries may run at the same time: one makes the venv, the others
    // wait on the lock and then find it made.
    let _lock = lock(&venv.with_extension("lock"))?;
    if python.is_file() && std::fs::read_to_string(&stamp).is_ok_and(|s| s == wanted) {
        return Ok(python);
    }
    run(Command::new("python3")
        .args(["-m", "venv", "--clear"])
        .arg(&venv))?;
    run(Command::new(&python)
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            "-r",
        ])
        .arg(&requirements))?;
    std::fs::write(&stamp, wanted).map_err(|e| format!("{}: {e}", stamp.display()))?;
    Ok(python)
}

/// The Python interpreter of [`python`]'s `target/py` with the package in
/// `python/` (`rigstack`) installed as `pip install ./python` installs it
/// (its dependencies are pinned in [`python_requirements`], so pip finds
/// them there). Reinstalled whenever a file of the package changes; built
/// from a copy under `target/`, so the build leaves nothing in `python/`.
/// Panics, saying why, when it cannot be installed.
pub fn python_with_rigstack() -> PathBuf {
    static INSTALLED: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    match INSTALLED.get_or_init(install_rigstack) {
        Ok(path) => path.clone(),
        Err(e) => panic!("the Python package rigstack in target/py: {e}"),
    }
}

/// The files of the Python package that an install takes: its modules and
/// its `py.typed` marker (pyproject.toml's package-data).
fn rigstack_package_files() -> Result<Vec<PathBuf>, String> {
    let source = workspace_root().join("python");
    let package = source.join("rigstack");
    let mut files = vec![source.join("pyproject.toml"), source.join("README.md")];
    let entries = std::fs::read_dir(&package).map_err(|e| format!("{}: {e}", package.display()))?;
    let mut modules: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.extension().is_some_and(|x| x == "py")
                || p.file_name().is_some_and(|n| n == "py.typed")
        })
        .collect();
    modules.sort();
    files.extend(modules);
    Ok(files)
}

fn install_rigstack() -> Result<PathBuf, String> {
    let python = python();
    let source = workspace_root().join("python");
    let venv = python
        .parent()
        .and_then(Path::parent)
        .ok_or("no venv directory")?
        .to_owned();
    let files = rigstack_package_files()?;
    let mut fingerprint = String::new();
    for file in &files {
        let text = std::fs::read_to_string(file).map_err(|e| format!("{}: {e}", file.display()))?;
        fingerprint.push_str(&format!("== {}\n{text}\n", file.display()));
    }
    let stamp = venv.join("rigstack.installed");
    let _lock = lock(&venv.with_extension("rigstack.lock"))?;
    if std::fs::read_to_string(&stamp).is_ok_and(|s| s == fingerprint) {
        return Ok(python);
    }
    // setuptools builds in the source tree (build/, *.egg-info): a copy.
    let copy = venv.with_extension("rigstack-src");
    let _ = std::fs::remove_dir_all(&copy);
    for file in &files {
        let below = file.strip_prefix(&source).map_err(|e| e.to_string())?;
        let to = copy.join(below);
        if let Some(dir) = to.parent() {
            std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        }
        std::fs::copy(file, &to).map_err(|e| format!("{}: {e}", file.display()))?;
    }
    // Uninstalled first: pip keeps an installed package of the same version.
    run(Command::new(&python).args(["-m", "pip", "uninstall", "--quiet", "--yes", "rigstack"]))?;
    run(Command::new(&python)
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
        ])
        .arg(&copy))?;
    std::fs::write(&stamp, fingerprint).map_err(|e| format!("{}: {e}", stamp.display()))?;
    Ok(python)
}

/// The iceoryx2 command line the tests run: `iox2`, from the crate
/// iceoryx2-cli of the rig's iceoryx2 version (the shared-memory names carry
/// it).
pub const IOX2_CLI_VERSION: &str = "0.10.0";

/// The directory with `iox2` and its subcommands (`iox2-service`,
/// `iox2-node`, ...), which `iox2` finds on `PATH`: `target/iox2/bin`,
/// installed with `cargo install iceoryx2-cli` on first use (a debug build,
/// ~2 min of CPU against ~3.5 for a release one; the tools only list and
/// count), reused while its version is [`IOX2_CLI_VERSION`]. Panics, saying
/// why, when it cannot be installed.
pub fn iox2_bin_dir() -> PathBuf {
    static INSTALLED: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    match INSTALLED.get_or_init(install_iox2) {
        Ok(path) => path.clone(),
        Err(e) => panic!("iox2 (iceoryx2-cli {IOX2_CLI_VERSION}) in target/iox2: {e}"),
    }
}

fn install_iox2() -> Result<PathBuf, String> {
    let root = profile_dir()
        .parent()
        .ok_or("no target directory")?
        .join("iox2");
    let bin = root.join("bin");
    let stamp = root.join("installed-version");
    let _lock = lock(&root.with_extension("lock"))?;
    if bin.join("iox2").is_file()
        && std::fs::read_to_string(&stamp).is_ok_and(|s| s == IOX2_CLI_VERSION)
    {
        return Ok(bin);
    }
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    run(Command::new(cargo)
        .args(["install", "iceoryx2-cli", "--locked", "--debug", "--force"])
        .args(["--version", IOX2_CLI_VERSION])
        .arg("--root")
        .arg(&root))?;
    std::fs::write(&stamp, IOX2_CLI_VERSION).map_err(|e| format!("{}: {e}", stamp.display()))?;
    Ok(bin)
}

/// A Node.js test tool of `tools/<name>` (a `package.json` with its
/// `package-lock.json`), installed with `npm ci` into `target/npm/<name>`
/// on first use (npm needs the package registry then; later calls reuse it
/// while the lock file is unchanged). Returns the installed directory: the
/// tool's files are copied there beside its `node_modules`, so
/// `node <dir>/<script>` runs it. Panics, saying why, when it cannot be
/// installed.
pub fn node_tool(name: &str) -> PathBuf {
    static TOOLS: std::sync::Mutex<Vec<(String, PathBuf)>> = std::sync::Mutex::new(Vec::new());
    let mut tools = TOOLS.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((_, dir)) = tools.iter().find(|(n, _)| n == name) {
        return dir.clone();
    }
    match install_node_tool(name) {
        Ok(dir) => {
            tools.push((name.to_owned(), dir.clone()));
            dir
        }
        Err(e) => panic!("the tests' Node.js tool {name} (target/npm/{name}): {e}"),
    }
}

fn install_node_tool(name: &str) -> Result<PathBuf, String> {
    let source = workspace_root().join("tools").join(name);
    let dir = profile_dir()
        .parent()
        .ok_or("no target directory")?
        .join("npm")
        .join(name);
    let lock_file = source.join("package-lock.json");
    let wanted =
        std::fs::read_to_string(&lock_file).map_err(|e| format!("{}: {e}", lock_file.display()))?;
    let stamp = dir.join(".installed-lock.json");
    let _lock = lock(&dir.with_extension("lock"))?;
    let installed = std::fs::read_to_string(&stamp).is_ok_and(|s| s == wanted);
    // The tool's own files, always fresh (they change without the lock).
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let entries = std::fs::read_dir(&source).map_err(|e| format!("{}: {e}", source.display()))?;
    for entry in entries {
        let entry = entry.map_err(|e| format!("{}: {e}", source.display()))?;
        let path = entry.path();
        if path.is_file() {
            std::fs::copy(&path, dir.join(entry.file_name()))
                .map_err(|e| format!("{}: {e}", path.display()))?;
        }
    }
    if !installed {
        run(Command::new("npm")
            .args(["ci", "--silent", "--no-audit", "--no-fund"])
            .current_dir(&dir))?;
        std::fs::write(&stamp, wanted).map_err(|e| format!("{}: {e}", stamp.display()))?;
    }
    Ok(dir)
}

fn run(command: &mut Command) -> Result<(), String> {
    let out = command
        .output()
        .map_err(|e| format!("{command:?}: {e} (is it installed?)"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "{command:?} failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        ))
    }
}

/// An exclusive lock on `path` for as long as the returned file lives.
fn lock(path: &Path) -> Result<std::fs::File, String> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(path)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    file.lock()
        .map_err(|e| format!("locking {}: {e}", path.display()))?;
    Ok(file)
}
