//! `rig replay` through the real binaries: a `rig test` of the ABS stop
//! (rule_based) makes the recording, and `rig replay` feeds it to real
//! controller processes (`rig-brake`, `rig-abs-next`) over iceoryx2.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;

use rig_msgs::{BrakeCommand, Phase, status};
use rig_recording::{
    Metadata, RUN_METADATA, Recording, RecordingGap, RecordingWriter, TICK_TOPICS, WALL_START_KEY,
    gap_reason,
};
use serde_json::Value;

fn rig() -> PathBuf {
    rig_testkit::binary("rig")
}

/// `rig` in the workspace root, without `CARGO`: a `rig` that sees it
/// builds the binaries again (they are built already).
fn rig_command() -> Command {
    let mut command = Command::new(rig());
    command
        .current_dir(rig_testkit::workspace_root())
        .env_remove("CARGO")
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null());
    command
}

/// A `rig replay` run: its output and its pid (which names its iceoryx2
/// prefix and root).
struct Replay {
    output: Output,
    pid: u32,
}

impl Replay {
    fn code(&self) -> Option<i32> {
        self.output.status.code()
    }

    fn stdout(&self) -> String {
        String::from_utf8_lossy(&self.output.stdout).into_owned()
    }

    fn stderr(&self) -> String {
        String::from_utf8_lossy(&self.output.stderr).into_owned()
    }
}

fn rig_replay(recording: &Path, args: &[&str]) -> Replay {
    let child = rig_command()
        .arg("replay")
        .arg(recording)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rig starts");
    let pid = child.id();
    let output = child.wait_with_output().expect("rig runs");
    Replay { output, pid }
}

/// The directory of this test process's recordings, under cargo's
/// temporary directory for tests; those of test processes that are gone
/// are removed first.
fn test_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let base = Path::new(env!("CARGO_TARGET_TMPDIR")).join("rig-replay");
        for entry in std::fs::read_dir(&base).into_iter().flatten().flatten() {
            let pid = entry
                .file_name()
                .to_str()
                .and_then(|n| n.parse::<u32>().ok());
            if pid.is_some_and(|p| !rig_testkit::process_running(p)) {
                let _ = std::fs::remove_dir_all(entry.path());
            }
        }
        let dir = base.join(std::process::id().to_string());
        std::fs::create_dir_all(&dir).expect("test dir");
        dir
    })
}

/// A `rig test` of `abs-stop` (rule_based) with `extra` arguments, into
/// `name` under [`test_dir`]; its recording.
fn record(name: &str, extra: &[&str]) -> PathBuf {
    let out = test_dir().join(name);
    let ipc = rig_testkit::isolation("rpl");
    let socket = format!("{}.sock", ipc.root.trim_end_matches('/'));
    let output = rig_command()
        .args(["test", "config/scenarios/abs-stop.toml", "--out"])
        .arg(&out)
        .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root])
        .args(["--ctl-socket", &socket])
        .args(extra)
        .output()
        .expect("rig test runs");
    rig_testkit::remove_isolation(&ipc);
    assert_eq!(
        output.status.code(),
        Some(0),
        "rig test: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    out.join("recording.mcap")
}

/// One recording of the ABS stop for every test here.
fn abs_stop() -> &'static Path {
    static RECORDING: OnceLock<PathBuf> = OnceLock::new();
    RECORDING.get_or_init(|| record("abs-stop", &[]))
}

fn report(out: &Path) -> Value {
    let text = std::fs::read_to_string(out.join("replay.json")).expect("replay.json written");
    serde_json::from_str(&text).expect("replay.json is JSON")
}

/// The run's ticks in the recording: its frames but the closing one.
fn recorded_ticks(rec: &Recording) -> Vec<u64> {
    rec.sensor
        .iter()
        .filter(|f| f.status & status::RUN_COMPLETE == 0)
        .map(|f| f.tick)
        .collect()
}

/// The recorded (single-slot) command of each tick.
fn command_at(rec: &Recording, tick: u64) -> BrakeCommand {
    *rec.brake
        .iter()
        .find(|c| c.tick == tick)
        .expect("a command at the tick")
}

fn valves_name(code: u8) -> &'static str {
    rig_msgs::valves_from_code(code).expect("valves").as_str()
}

/// The replay left nothing of its own in /dev/shm or /tmp.
fn assert_cleaned_up(replay: &Replay) {
    let prefix = format!("replay{}_", replay.pid);
    let shm: Vec<String> = std::fs::read_dir("/dev/shm")
        .expect("/dev/shm")
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&prefix))
        .collect();
    assert!(shm.is_empty(), "left in /dev/shm: {shm:?}");
    let root = PathBuf::from(format!("/tmp/{prefix}0"));
    assert!(!root.exists(), "{} left behind", root.display());
}

fn phase_tally<'a>(report: &'a Value, phase: &str) -> &'a Value {
    report["per_phase"]
        .as_array()
        .expect("per_phase")
        .iter()
        .find(|p| p["phase"] == phase)
        .unwrap_or_else(|| panic!("no phase {phase} in {:#}", report["per_phase"]))
}

#[test]
fn a_replay_through_the_same_controller_agrees_on_every_tick() {
    let recording = abs_stop();
    let rec = Recording::read(recording).expect("recording");
    let ticks = recorded_ticks(&rec);
    let out = tempfile::tempdir().expect("tempdir");
    let out_dir = out.path().to_str().expect("utf-8");
    let replay = rig_replay(recording, &["--controller", "rule_based", "--out", out_dir]);
    assert_eq!(replay.code(), Some(0), "{}", replay.stderr());
    assert_cleaned_up(&replay);
    let r = report(out.path());
    let n = ticks.len() as u64;
    assert_eq!(r["ticks"]["replayed"], n);
    assert_eq!(r["ticks"]["compared"], n);
    assert_eq!(r["agreement"]["agreeing"], n);
    assert_eq!(r["agreement"]["agreement"], 1.0);
    assert_eq!(r["first_divergence"], Value::Null);
    assert_eq!(r["phase_mismatches"], 0);
    for phase in ["hold_speed", "apply", "braking", "stopped", "release"] {
        assert_eq!(phase_tally(&r, phase)["agreement"], 1.0, "{phase}");
    }
    let braking = rec
        .brake
        .iter()
        .filter(|c| c.phase == Phase::Braking as u8)
        .count();
    assert_eq!(phase_tally(&r, "braking")["ticks"], braking as u64);
    assert_eq!(r["gaps"], serde_json::json!([]));
    assert_eq!(r["segments"].as_array().map(Vec::len), Some(1));
    assert_eq!(r["segments"][0]["controller_exit"], "exit 0");
    assert_eq!(r["recorded_controllers"], serde_json::json!(["rule_based"]));
    assert_eq!(
        r["inputs"]["scenario"],
        "the recording's text (recorded from config/scenarios/abs-stop.toml)"
    );
    let png = std::fs::read(out.path().join("replay.png")).expect("replay.png");
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let csv = std::fs::read_to_string(out.path().join("commands.csv")).expect("commands.csv");
    assert_eq!(
        csv.lines().count(),
        ticks.len() + 1,
        "a header and a line per tick"
    );
    let stdout = replay.stdout();
    assert!(stdout.contains("agreement:          100.0 %"), "{stdout}");
    assert!(stdout.contains("first divergence:   none"), "{stdout}");
}

#[test]
fn a_replay_through_another_controller_diverges_once_the_brake_is_applied() {
    let recording = abs_stop();
    let rec = Recording::read(recording).expect("recording");
    let first_apply = rec
        .brake
        .iter()
        .find(|c| c.phase == Phase::Apply as u8)
        .expect("the brake is applied")
        .tick;
    let hold_speed = rec
        .brake
        .iter()
        .filter(|c| c.phase == Phase::HoldSpeed as u8)
        .count() as u64;
    let out = tempfile::tempdir().expect("tempdir");
    let out_dir = out.path().to_str().expect("utf-8");
    let replay = rig_replay(
        recording,
        &[
            "--controller",
            "slip_regulator",
            "--out",
            out_dir,
            "--require-agreement",
            "0.99",
        ],
    );
    assert_eq!(
        replay.code(),
        Some(1),
        "below the required agreement: {}",
        replay.stderr()
    );
    assert!(
        replay.stderr().contains("below the required"),
        "{}",
        replay.stderr()
    );
    let r = report(out.path());
    let agreement = r["agreement"]["agreement"].as_f64().expect("agreement");
    assert!(agreement < 0.99, "{agreement}");
    // Both controllers build pressure while the dyno holds the speed.
    assert_eq!(phase_tally(&r, "hold_speed")["ticks"], hold_speed);
    assert_eq!(phase_tally(&r, "hold_speed")["agreement"], 1.0);
    let first = &r["first_divergence"];
    let tick = first["tick"].as_u64().expect("a divergence");
    assert!(
        tick >= first_apply,
        "diverged at {tick}, before the brake at {first_apply}"
    );
    let recorded = command_at(&rec, tick);
    assert_eq!(first["recorded"]["valves"], valves_name(recorded.valves));
    assert_ne!(first["replayed"]["valves"], first["recorded"]["valves"]);
    assert_eq!(first["replayed"]["controller"], "slip_regulator");
    // Every tick before it agreed.
    let csv = std::fs::read_to_string(out.path().join("commands.csv")).expect("commands.csv");
    let disagreeing_before = csv
        .lines()
        .skip(1)
        .filter(|l| l.split(',').nth(8) == Some("0"))
        .filter_map(|l| l.split(',').next()?.parse::<u64>().ok())
        .filter(|&t| t < tick)
        .count();
    assert_eq!(disagreeing_before, 0);
    // Without the requirement the same replay exits 0.
    let again = rig_replay(
        recording,
        &["--controller", "slip-regulator", "--out", out_dir],
    );
    assert_eq!(again.code(), Some(0), "{}", again.stderr());
    assert_eq!(report(out.path())["agreement"]["agreement"], agreement);
}

#[test]
fn a_second_controller_binary_is_replayed_by_its_path() {
    let recording = abs_stop();
    let binary = rig_testkit::binary("rig-abs-next");
    let out = tempfile::tempdir().expect("tempdir");
    let replay = rig_replay(
        recording,
        &[
            "--binary",
            binary.to_str().expect("utf-8"),
            "--out",
            out.path().to_str().expect("utf-8"),
        ],
    );
    assert_eq!(replay.code(), Some(0), "{}", replay.stderr());
    assert_cleaned_up(&replay);
    let r = report(out.path());
    assert_eq!(r["controller"]["label"], "rig-abs-next");
    assert_eq!(r["controller"]["binary"], binary.to_str().expect("utf-8"));
    assert!(r["agreement"]["agreement"].as_f64().expect("agreement") < 1.0);
    assert_eq!(r["first_divergence"]["replayed"]["controller"], "external");
}

/// A slip threshold below the configuration's 0.16: the rule-based
/// controller dumps earlier.
const RECORDED_OVERRIDE: &str = "abs.rule_based.slip_threshold=0.13";

#[test]
fn the_recorded_overrides_are_replayed_and_a_given_one_after_them() {
    let recording = record("abs-stop-set", &["--set", RECORDED_OVERRIDE]);
    let out = tempfile::tempdir().expect("tempdir");
    let out_dir = out.path().to_str().expect("utf-8");
    let replay = rig_replay(
        &recording,
        &["--controller", "rule_based", "--out", out_dir],
    );
    assert_eq!(replay.code(), Some(0), "{}", replay.stderr());
    let r = report(out.path());
    assert_eq!(
        r["inputs"]["overrides"],
        serde_json::json!([RECORDED_OVERRIDE])
    );
    assert_eq!(r["agreement"]["agreement"], 1.0);
    // The configuration's own threshold again, given after the recorded
    // one: another controller, as far as the valves go.
    let replay = rig_replay(
        &recording,
        &[
            "--controller",
            "rule_based",
            "--out",
            out_dir,
            "--set",
            "abs.rule_based.slip_threshold=0.16",
        ],
    );
    assert_eq!(replay.code(), Some(0), "{}", replay.stderr());
    let r = report(out.path());
    assert_eq!(
        r["inputs"]["overrides"][1],
        "abs.rule_based.slip_threshold=0.16"
    );
    assert!(r["agreement"]["agreement"].as_f64().expect("agreement") < 1.0);
}

/// A copy of `source` without the ticks `gap` on every tick topic, with the
/// gap records a restarted logger's merge would write.
fn with_gap(source: &Path, out: &Path, gap: Range<u64>) {
    let rec = Recording::read(source).expect("recording");
    let run = rec.metadata[RUN_METADATA].clone();
    let wall_start_ns = run[WALL_START_KEY].parse().expect("wall start");
    let mut writer = RecordingWriter::create(out, wall_start_ns).expect("writer");
    writer
        .write_metadata(&Metadata {
            name: RUN_METADATA.to_owned(),
            metadata: run,
        })
        .expect("metadata");
    let keep = |tick: u64| !gap.contains(&tick);
    macro_rules! copy {
        ($($field:ident),*) => {$(
            for m in rec.$field.iter().filter(|m| keep(m.tick)) {
                writer.write(m).expect("message");
            }
        )*};
    }
    copy!(
        sensor, actuator, emulator, brake, sequence, safety, heartbeat
    );
    for m in &rec.run_control {
        writer.write(m).expect("message");
    }
    for m in &rec.brake_select {
        writer.write(m).expect("message");
    }
    for topic in TICK_TOPICS {
        writer
            .write_gap(&RecordingGap::new(
                topic,
                gap.start,
                gap.end - 1,
                gap_reason::RESTARTED,
            ))
            .expect("gap");
    }
    writer
        .finish()
        .expect("finish")
        .into_inner()
        .expect("flushed");
}

#[test]
fn a_recording_with_a_gap_is_replayed_around_it_and_the_sequence_resumed_after_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let gapped = dir.path().join("gapped.mcap");
    with_gap(abs_stop(), &gapped, 1000..1200);
    let rec = Recording::read(&gapped).expect("gapped recording");
    let ticks = recorded_ticks(&rec);
    let last = *ticks.last().expect("ticks");
    let out = dir.path().join("replay");
    let replay = rig_replay(
        &gapped,
        &[
            "--controller",
            "rule_based",
            "--out",
            out.to_str().expect("utf-8"),
        ],
    );
    assert_eq!(replay.code(), Some(0), "{}", replay.stderr());
    assert_cleaned_up(&replay);
    let r = report(&out);
    assert_eq!(
        r["gaps"],
        serde_json::json!([{
            "first_tick": 1000,
            "last_tick": 1199,
            "ticks": 200,
            "reason": gap_reason::RESTARTED,
        }])
    );
    assert_eq!(r["ticks"]["in_gaps"], 200);
    assert_eq!(r["ticks"]["replayed"], ticks.len() as u64);
    let segments = r["segments"].as_array().expect("segments");
    assert_eq!(segments.len(), 2);
    let (a, b) = (&segments[0], &segments[1]);
    assert_eq!(
        (a["first_tick"].as_u64(), a["last_tick"].as_u64()),
        (Some(0), Some(999))
    );
    assert_eq!(a["ticks"], 1000);
    assert_eq!(
        a["agreement"], 1.0,
        "before the gap the run is the recorded one"
    );
    assert_eq!(
        (b["first_tick"].as_u64(), b["last_tick"].as_u64()),
        (Some(1200), Some(last))
    );
    assert_eq!(b["resumed_from"]["tick"], 999);
    assert_eq!(b["resumed_from"]["phase"], "braking");
    assert_eq!(b["ticks"], last - 1199);
    assert_eq!(a["controller_exit"], "exit 0");
    assert_eq!(b["controller_exit"], "exit 0");
    // No tick of the gap was replayed; the first after it carries on the
    // recorded sequence (braking at full supply) instead of starting it
    // over (apply, ramping from 0).
    let csv = std::fs::read_to_string(out.join("commands.csv")).expect("commands.csv");
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert!(rows.iter().all(|row| {
        row[0]
            .parse::<u64>()
            .is_ok_and(|t| !(1000..1200).contains(&t))
    }));
    let first_after = rows.iter().find(|row| row[0] == "1200").expect("tick 1200");
    let recorded = command_at(&rec, 1200);
    assert_eq!(first_after[6], "braking", "replayed phase");
    assert_eq!(
        first_after[10].parse::<f64>().ok(),
        Some(recorded.supply_pressure_bar),
        "replayed supply"
    );
    // The wheel controller restarts from the measured state after the gap;
    // once its filters have settled it commands what the recorded one did.
    let settled_disagreeing: Vec<&str> = rows
        .iter()
        .filter(|row| row[0].parse::<u64>().is_ok_and(|t| t >= 1400) && row[8] == "0")
        .map(|row| row[0])
        .collect();
    assert!(
        settled_disagreeing.is_empty(),
        "ticks from 1400 on that differ: {settled_disagreeing:?}"
    );
    assert!(
        replay
            .stdout()
            .contains("gaps:               1000..=1199 (200 ticks"),
        "{}",
        replay.stdout()
    );
}

#[test]
fn bad_input_is_refused_with_exit_2_naming_what_and_where() {
    let dir = tempfile::tempdir().expect("tempdir");
    let text = dir.path().join("notes.mcap");
    std::fs::write(&text, "not a recording\n").expect("write");
    let empty = dir.path().join("empty.mcap");
    RecordingWriter::create(&empty, 0)
        .expect("writer")
        .finish()
        .expect("finish")
        .into_inner()
        .expect("flushed");
    let missing_binary = dir.path().join("rig-nonesuch");
    let cases: [(&Path, Vec<&str>, Vec<String>); 5] = [
        (
            &text,
            vec!["--controller", "rule_based"],
            vec![text.display().to_string(), "not an MCAP file".to_owned()],
        ),
        (
            &empty,
            vec!["--controller", "rule_based"],
            vec![empty.display().to_string(), "no sensor frames".to_owned()],
        ),
        (
            abs_stop(),
            vec!["--controller", "pid_magic"],
            vec!["unknown controller `pid_magic`".to_owned()],
        ),
        (
            abs_stop(),
            vec!["--binary", missing_binary.to_str().expect("utf-8")],
            vec![
                missing_binary.display().to_string(),
                "does not exist".to_owned(),
            ],
        ),
        (
            &dir.path().join("absent.mcap"),
            vec!["--controller", "rule_based"],
            vec!["absent.mcap".to_owned(), "No such file".to_owned()],
        ),
    ];
    for (recording, args, expected) in cases {
        let out = dir.path().join("out");
        let mut args = args;
        args.extend(["--out", out.to_str().expect("utf-8")]);
        let replay = rig_replay(recording, &args);
        let stderr = replay.stderr();
        assert_eq!(replay.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.starts_with("error: "), "{stderr}");
        for part in &expected {
            assert!(
                stderr.contains(part.as_str()),
                "{args:?}: `{part}` not in {stderr}"
            );
        }
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(!out.join("replay.json").exists());
    }
}

#[test]
fn a_missing_rig_plot_is_refused_before_the_replay_with_exit_2_naming_it() {
    // A `rig` with nothing beside it: a hard link finds its binaries
    // beside the link, where there are none.
    let dir = tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR")).expect("tempdir");
    let lone = dir.path().join("rig");
    std::fs::hard_link(rig(), &lone).expect("a hard link to rig");
    let out = dir.path().join("out");
    let output = Command::new(&lone)
        .current_dir(rig_testkit::workspace_root())
        .env_remove("CARGO")
        .env("PATH", "/usr/bin:/bin")
        .arg("replay")
        .arg(abs_stop())
        .arg("--binary")
        .arg(rig_testkit::binary("rig-brake"))
        .arg("--out")
        .arg(&out)
        .stdin(Stdio::null())
        .output()
        .expect("rig replay runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("rig-plot (it draws replay.png), which is neither beside rig"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(!out.exists(), "nothing was replayed");
}
