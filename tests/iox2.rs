//! `iox2` (iceoryx2-cli 0.10) on a running set out of the box (issue 17).
//! `iox2` takes the iceoryx2 prefix and root only from a config file
//! (`./config/iceoryx2.toml` of its working directory, then the user's and
//! the system's), so a run's and a session's directory have the set's
//! there, and `rig ctl iox2-config` prints the same text. `iox2` started in
//! that directory lists the set's services and nodes; started elsewhere it
//! sees none of them.
//!
//! `iox2` is built into `target/iox2` on first use
//! (`rig_testkit::iox2_bin_dir`).

mod common;

use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use rig_msgs::topics::{SEQUENCE, TOPICS};
use rig_node::ipc::IpcSettings;

use common::{isolation, rig_command, shm_leftovers};

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// The lines a config of `ipc` must have.
fn assert_names(config: &str, ipc: &IpcSettings) {
    assert!(config.contains("[global]\n"), "{config}");
    assert!(
        config.contains(&format!("\nprefix = \"{}\"\n", ipc.prefix)),
        "{config}"
    );
    assert!(
        config.contains(&format!("\nroot-path = \"{}\"\n", ipc.root)),
        "{config}"
    );
}

#[test]
fn a_rig_test_writes_the_iceoryx2_config_of_its_prefix_and_root_where_iox2_looks() {
    let ipc = isolation("ioxt");
    let out = tempfile::tempdir().expect("tempdir");
    let socket = format!("{}.sock", ipc.root.trim_end_matches('/'));
    let output = rig_command()
        .args(["test", "config/scenarios/abs-stop.toml", "--out"])
        .arg(out.path())
        .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root])
        .args(["--ctl-socket", &socket])
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .output()
        .expect("rig runs");
    let leftovers = shm_leftovers(&ipc);
    rig_testkit::remove_isolation(&ipc);
    assert!(leftovers.is_empty(), "left in /dev/shm: {leftovers:?}");
    assert_eq!(output.status.code(), Some(0), "{}", text(&output.stderr));
    let path = out.path().join("config/iceoryx2.toml");
    let config =
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_names(&config, &ipc);
}

/// `rig ctl --socket SOCKET ARGS`.
fn ctl(socket: &Path, args: &[&str]) -> Output {
    rig_command()
        .arg("ctl")
        .arg("--socket")
        .arg(socket)
        .args(args)
        .output()
        .expect("rig ctl runs")
}

/// `iox2 ARGS` in `dir`, with its subcommands on PATH.
fn iox2(bin: &Path, dir: &Path, args: &[&str]) -> Output {
    let path = std::env::join_paths(std::iter::once(bin.to_owned()).chain(std::env::split_paths(
        &std::env::var_os("PATH").unwrap_or_default(),
    )))
    .expect("PATH");
    Command::new(bin.join("iox2"))
        .args(args)
        .current_dir(dir)
        .env("PATH", path)
        .output()
        .expect("iox2 runs")
}

/// A lockstep session (`rig up`) on `ipc` into `dir`, answering on `socket`.
fn session(ipc: &IpcSettings, dir: &Path, socket: &Path) -> Child {
    rig_command()
        .args(["up", "--session-dir"])
        .arg(dir)
        .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root])
        .arg("--ctl-socket")
        .arg(socket)
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rig up starts")
}

#[test]
fn a_session_has_its_config_rig_ctl_prints_it_and_iox2_there_lists_the_sets_services_and_nodes() {
    // First: the first use builds it.
    let bin = rig_testkit::iox2_bin_dir();
    let ipc = isolation("ioxs");
    let dir = tempfile::tempdir().expect("tempdir");
    let socket = std::path::PathBuf::from(format!("{}.sock", ipc.root.trim_end_matches('/')));
    let mut up = session(&ipc, dir.path(), &socket);

    // Up once the supervisor answers.
    let deadline = Instant::now() + Duration::from_secs(120);
    let printed = loop {
        let answer = ctl(&socket, &["iox2-config"]);
        if answer.status.success() {
            break text(&answer.stdout);
        }
        if let Some(status) = up.try_wait().expect("rig up") {
            let output = up.wait_with_output().expect("rig up's output");
            panic!("rig up ended ({status}): {}", text(&output.stderr));
        }
        if Instant::now() >= deadline {
            let _ = up.kill();
            panic!("the session never answered on {}", socket.display());
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    // The socket answers while the set is still starting: the nodes are
    // listed once every persistent process is up ("session: idle").
    loop {
        let status = ctl(&socket, &["status"]);
        if text(&status.stdout).contains("session: idle") {
            break;
        }
        if let Some(status) = up.try_wait().expect("rig up") {
            let output = up.wait_with_output().expect("rig up's output");
            panic!("rig up ended ({status}): {}", text(&output.stderr));
        }
        if Instant::now() >= deadline {
            let _ = up.kill();
            panic!("the session never came up: {}", text(&status.stdout));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let written = std::fs::read_to_string(dir.path().join("config/iceoryx2.toml"))
        .expect("the session's config/iceoryx2.toml");
    assert_eq!(printed, written);
    assert_names(&written, &ipc);

    let services = iox2(&bin, dir.path(), &["service", "list"]);
    let nodes = iox2(&bin, dir.path(), &["node", "list"]);
    let elsewhere = tempfile::tempdir().expect("tempdir");
    let default = iox2(&bin, elsewhere.path(), &["service", "list"]);

    let down = ctl(&socket, &["down"]);
    if !down.status.success() {
        let _ = up.kill();
    }
    let ended = up.wait_with_output().expect("rig up ends");
    let leftovers = shm_leftovers(&ipc);
    rig_testkit::remove_isolation(&ipc);

    let listed = text(&services.stdout);
    assert!(services.status.success(), "{}", text(&services.stderr));
    // Every topic the set's persistent processes open; the sequence topic
    // only its per-run ones (the braking controller, the logger).
    for topic in TOPICS.iter().filter(|t| t.name != SEQUENCE.name) {
        assert!(
            listed.contains(&format!("PublishSubscribe(\"{}\")", topic.name)),
            "{} missing: {listed}",
            topic.name
        );
    }
    let nodes = text(&nodes.stdout);
    for executable in ["rig", "rig-plant", "rig-emulator", "rig-watchdog"] {
        assert!(
            nodes.contains(&format!("executable: Some(\"{executable}\")")),
            "{executable} missing: {nodes}"
        );
    }
    assert!(
        !text(&default.stdout).contains("rigstack/sensor"),
        "iox2 without the config saw the set: {}",
        text(&default.stdout)
    );
    assert!(down.status.success(), "{}", text(&down.stderr));
    assert_eq!(ended.status.code(), Some(0), "{}", text(&ended.stderr));
    assert!(leftovers.is_empty(), "left in /dev/shm: {leftovers:?}");
}
