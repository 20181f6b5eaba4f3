//! A session under test: the real `rig up` on an iceoryx2 prefix, root,
//! control socket and session directory of its own, and `rig ctl` against
//! it.

use std::path::{Path, PathBuf};
use std::process::{Child, Output, Stdio};
use std::time::{Duration, Instant};

use rig_node::ipc::IpcSettings;

use crate::common::{isolation, rig_command};

pub struct Session {
    pub ipc: IpcSettings,
    pub socket: PathBuf,
    pub dir: PathBuf,
    up: Option<Child>,
    _tmp: tempfile::TempDir,
}

impl Session {
    /// `rig up EXTRA...`, waited for until `rig ctl status` answers.
    pub fn up(tag: &str, extra: &[&str]) -> Session {
        Session::up_with_env(tag, extra, &[])
    }

    /// [`Session::up`] with `env` set for `rig up`.
    pub fn up_with_env(tag: &str, extra: &[&str], env: &[(&str, &std::path::Path)]) -> Session {
        Session::start(tag, None, extra, env)
    }

    /// [`Session::up`] with its session directory at `dir`.
    pub fn up_in(tag: &str, dir: &Path, extra: &[&str]) -> Session {
        Session::start(tag, Some(dir.to_owned()), extra, &[])
    }

    fn start(
        tag: &str,
        dir: Option<PathBuf>,
        extra: &[&str],
        env: &[(&str, &std::path::Path)],
    ) -> Session {
        let ipc = isolation(tag);
        let tmp = tempfile::tempdir().expect("tempdir");
        let socket = PathBuf::from(format!("{}.sock", ipc.root.trim_end_matches('/')));
        let dir = dir.unwrap_or_else(|| tmp.path().join("session"));
        let up = rig_command()
            .arg("up")
            .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root])
            .arg("--ctl-socket")
            .arg(&socket)
            .arg("--session-dir")
            .arg(&dir)
            .args(extra)
            .envs(env.iter().map(|(k, v)| (*k, v.as_os_str())))
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::from(
                std::fs::File::create(tmp.path().join("up.log")).expect("up.log"),
            ))
            .spawn()
            .expect("rig up starts");
        let mut session = Session {
            ipc,
            socket,
            dir,
            up: Some(up),
            _tmp: tmp,
        };
        session.await_up();
        session
    }

    fn up_log(&self) -> String {
        std::fs::read_to_string(self._tmp.path().join("up.log")).unwrap_or_default()
    }

    /// Until the supervisor answers and every persistent process runs.
    fn await_up(&mut self) {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            if let Some(up) = self.up.as_mut()
                && let Ok(Some(status)) = up.try_wait()
            {
                panic!("rig up exited {status}:\n{}", self.up_log());
            }
            if self.up_log().contains("session up:") {
                return;
            }
            assert!(
                Instant::now() < deadline,
                "rig up not up within 60 s:\n{}",
                self.up_log()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// `rig ctl --socket S ARGS...`.
    pub fn ctl(&self, args: &[&str]) -> Output {
        rig_command()
            .arg("ctl")
            .arg("--socket")
            .arg(&self.socket)
            .args(args)
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .output()
            .expect("rig ctl runs")
    }

    /// `rig ctl run config/scenarios/SCENARIO.toml EXTRA...`, to its end:
    /// its exit code, stdout and stderr.
    pub fn run(&self, scenario: &str, extra: &[&str]) -> (i32, String, String) {
        let mut args = vec![
            "run".to_owned(),
            format!("config/scenarios/{scenario}.toml"),
        ];
        args.extend(extra.iter().map(|s| (*s).to_owned()));
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = self.ctl(&refs);
        (
            out.status.code().unwrap_or(-1),
            String::from_utf8_lossy(&out.stdout).into_owned(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    }

    /// `rig ctl status --json`'s `status`.
    pub fn status(&self) -> serde_json::Value {
        let out = self.ctl(&["status", "--json"]);
        assert!(out.status.success(), "status: {out:?}");
        let response: serde_json::Value =
            serde_json::from_slice(&out.stdout).expect("status is JSON");
        response["status"].clone()
    }

    /// The pid of the set's process `name` (from `rig ctl status`).
    pub fn pid_of(&self, name: &str) -> u64 {
        let status = self.status();
        status["processes"]
            .as_array()
            .expect("processes")
            .iter()
            .find(|p| p["name"] == name)
            .and_then(|p| p["pid"].as_u64())
            .unwrap_or_else(|| panic!("no pid for {name} in {status}"))
    }

    /// The run directory of run `id`.
    pub fn run_dir(&self, id: u16, scenario: &str) -> PathBuf {
        self.dir.join("runs").join(format!("{id:03}-{scenario}"))
    }

    /// `rig ctl down`, then the wait for `rig up` to exit: its status.
    pub fn down(&mut self) -> std::process::ExitStatus {
        let out = self.ctl(&["down"]);
        assert!(out.status.success(), "down: {out:?}");
        let status = self.wait_exit(Duration::from_secs(30));
        if !status.success() {
            eprintln!("rig up exited {status} after down:\n{}", self.up_log());
        }
        status
    }

    /// Waits for `rig up` to exit.
    pub fn wait_exit(&mut self, limit: Duration) -> std::process::ExitStatus {
        let mut up = self.up.take().expect("rig up running");
        let deadline = Instant::now() + limit;
        loop {
            if let Some(status) = up.try_wait().expect("wait") {
                return status;
            }
            if Instant::now() > deadline {
                let _ = up.kill();
                panic!("rig up did not exit within {limit:?}:\n{}", self.up_log());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The pid of `rig up`.
    pub fn supervisor_pid(&self) -> u32 {
        self.up.as_ref().expect("rig up running").id()
    }

    /// `rig up`'s log so far (stderr), for failure messages.
    pub fn log(&self) -> String {
        self.up_log()
    }

    pub fn session_dir(&self) -> &Path {
        &self.dir
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        if let Some(mut up) = self.up.take() {
            let _ = up.kill();
            let _ = up.wait();
        }
        // The test's own prefix and root: what a killed supervisor could
        // not release (its lock, iceoryx2's management file) goes too.
        rig_testkit::remove_isolation(&self.ipc);
    }
}

/// The pids of the processes whose command line names `prefix` (every
/// process of a set gets `--ipc-prefix PREFIX`).
pub fn processes_on(prefix: &str) -> Vec<(u32, String)> {
    let mut found = Vec::new();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return found;
    };
    for entry in entries.flatten() {
        let Some(pid) = entry
            .file_name()
            .to_str()
            .and_then(|s| s.parse::<u32>().ok())
        else {
            continue;
        };
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmdline
            .split(|b| *b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        let named = args
            .windows(2)
            .any(|w| w[0] == "--ipc-prefix" && w[1] == prefix);
        // Not a zombie: a reaped-late child is not running.
        let state = std::fs::read_to_string(entry.path().join("stat")).unwrap_or_default();
        let zombie = state
            .rsplit_once(") ")
            .is_some_and(|(_, rest)| rest.starts_with('Z'));
        if named && !zombie {
            found.push((pid, args.join(" ")));
        }
    }
    found
}
