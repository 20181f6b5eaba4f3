//! Row 1, at any moment (issue 26): another writer fills the disk under a
//! realtime run, from its first second to its last. Whenever it fills, the
//! recording keeps every chunk that was on the disk when it filled, ends as
//! a complete MCAP file (summary section and footer) that ordinary readers
//! open (Python `mcap` with the ROS 2 decoder, `tools/lichtblick-check`),
//! and the summary says at which tick it ends.
//!
//! Run with `-- --nocapture` for the table of the moments.

use std::path::{Path, PathBuf};
use std::process::{Child, Output, Stdio};
use std::time::{Duration, Instant};

use rig_node::ipc::IpcSettings;
use rig_recording::Recording;
use rig_supervisor::ctl::{self, Request};
use serde_json::Value;

use crate::common::{SmallDisk, check_mcap, isolation, rig_command, shm_leftovers};

/// The ticks at which the disk is filled, one run each: abs-stop stops
/// about 3.1 s in and ends 0.3 s later.
const FILL_AT_TICKS: [u64; 5] = [300, 1000, 1700, 2400, 3200];
/// A few times the recording (~1 MB): the room check passes at the start,
/// as on a rig whose disk other programs share.
const DISK_SIZE: &str = "24m";

/// What one moment of the sweep found.
struct Moment {
    fill_at_tick: u64,
    /// The set's tick when the disk was filled (None: the run had ended).
    filled_at_tick: Option<u64>,
    /// The last sensor tick of the part as it was on the disk then.
    on_disk_last_tick: Option<u64>,
    kept_last_tick: Option<u64>,
    bytes: u64,
    exit: Option<i32>,
    stopping: String,
}

/// A realtime `rig test` of abs-stop into `out`, with its own namespace and
/// control socket.
fn start(out: &Path, ipc: &IpcSettings, socket: &Path) -> Child {
    rig_command()
        .args([
            "test",
            "config/scenarios/abs-stop.toml",
            "--clock",
            "realtime",
        ])
        .arg("--out")
        .arg(out)
        .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root])
        .arg("--ctl-socket")
        .arg(socket)
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rig starts")
}

/// The set's tick, if its supervisor answers.
fn tick_of(socket: &Path) -> Option<u64> {
    ctl::request(socket, &Request::Status, Duration::from_secs(2))
        .ok()
        .and_then(|r| r.status)
        .map(|s| s.tick)
}

/// Waits until the set has reached `tick`; the tick it is at then, or None
/// if the run ended first.
fn wait_for_tick(child: &mut Child, socket: &Path, tick: u64) -> Option<u64> {
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        if let Some(now) = tick_of(socket).filter(|&t| t >= tick) {
            return Some(now);
        }
        if child.try_wait().expect("rig's status").is_some() {
            return None;
        }
        assert!(
            Instant::now() < deadline,
            "the set never reached tick {tick}"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The last sensor tick a recording holds, reading linearly up to a torn
/// tail.
fn last_sensor_tick(path: &Path) -> Option<u64> {
    Recording::read(path)
        .ok()
        .and_then(|r| r.sensor.last().map(|f| f.tick))
}

/// One run with the disk filled at `fill_at_tick`; `spare` is off the
/// small disk.
fn run_filled_at(disk: &SmallDisk, spare: &Path, index: usize, fill_at_tick: u64) -> Moment {
    let ipc = isolation(&format!("dsw{index}"));
    let socket = PathBuf::from(format!("{}.sock", ipc.root.trim_end_matches('/')));
    let out = disk.path().join(format!("run{index}"));
    let mut child = start(&out, &ipc, &socket);
    let filled_at_tick = wait_for_tick(&mut child, &socket, fill_at_tick);
    let filler_path = disk.fill_leaving(0);
    // The part as it is on the disk now: it grows only by whole chunks, and
    // the disk is full.
    let part = out.join("recording.part00.mcap");
    let copy = spare.join(format!("run{index}.part00.mcap"));
    let on_disk_last_tick = std::fs::copy(&part, &copy)
        .ok()
        .and_then(|_| last_sensor_tick(&copy));

    let output: Output = child.wait_with_output().expect("rig runs");
    let leftovers = shm_leftovers(&ipc);
    assert!(leftovers.is_empty(), "shared memory left: {leftovers:?}");
    rig_testkit::remove_isolation(&ipc);
    let stderr = String::from_utf8_lossy(&output.stderr);
    let context = format!(
        "disk filled at tick {fill_at_tick}; rig: {}: {stderr}",
        output.status
    );
    let summary: Value = std::fs::read_to_string(out.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_else(|| panic!("no summary.json; {context}"));

    let recording = out.join("recording.mcap");
    let bytes = std::fs::metadata(&recording)
        .unwrap_or_else(|e| panic!("{}: {e}; {context}", recording.display()))
        .len();
    // A complete file: the crate's summary reader finds its footer and
    // statistics.
    let data = std::fs::read(&recording).expect("recording reads");
    let mcap_summary = mcap::Summary::read(&data)
        .unwrap_or_else(|e| panic!("summary of recording.mcap: {e}; {context}"))
        .unwrap_or_else(|| panic!("recording.mcap has no summary section; {context}"));
    let read = Recording::from_bytes(&data).expect("the project's reader reads it");
    assert!(
        !read.torn_tail,
        "recording.mcap is torn: {:?}; {context}",
        read.tail_error
    );
    let kept_last_tick = read.sensor.last().map(|f| f.tick);
    assert_eq!(
        mcap_summary.stats.as_ref().map(|s| s.message_count),
        Some(
            mcap::MessageStream::new(&data)
                .expect("strict stream")
                .count() as u64
        ),
        "the statistics count every message; {context}"
    );
    drop(data);
    // Every chunk that was on the disk when it filled is kept.
    assert!(
        kept_last_tick >= on_disk_last_tick,
        "kept up to tick {kept_last_tick:?}, but the disk held {on_disk_last_tick:?}; {context}"
    );

    // Ordinary readers open it: Python's mcap with the ROS 2 decoder
    // (make_reader: through the summary), and Lichtblick's decoders.
    let (code, report, py_stderr) = check_mcap(&recording, false);
    // Exit 3: decoded, with ticks that have no gap record. A part kept
    // unmerged (no room to merge) lacks the gap records its logger still
    // held for the two-slot topics (brake, sequence: written once the
    // slots' lag window has passed) and the merge would have added.
    let unmerged = summary["recording_problem"]
        .as_str()
        .is_some_and(|p| p.contains("unmerged"));
    assert!(
        code == 0 || (code == 3 && unmerged),
        "check_mcap.py exit {code}: {py_stderr}; {context}"
    );
    assert_eq!(report["torn"], false, "{report}");
    assert_eq!(
        report["topics"]["rigstack/sensor"]["messages"].as_u64(),
        Some(read.sensor.len() as u64),
        "Python decoded every sensor frame; {context}"
    );
    let (code, report, node_stderr) = rig_testkit::lichtblick_check(&recording, false);
    assert_eq!(code, 0, "lichtblick-check: {node_stderr}; {context}");
    assert_eq!(report["failures"], serde_json::json!([]), "{report}");

    // A logger the disk stopped: not restarted, the run incomplete (or a
    // safety stop), and the summary says where the recording ends.
    let disk_death = summary["deaths"].as_array().is_some_and(|d| {
        d.iter()
            .any(|d| d["action"] == "not restarted: its disk is full")
    });
    let exit = output.status.code();
    if disk_death {
        assert!(matches!(exit, Some(3 | 5)), "{context}");
        assert_eq!(summary["recording_complete"], false, "{summary:#}");
        let problem = summary["recording_problem"].as_str().unwrap_or_default();
        let end = kept_last_tick.map_or("no tick".to_owned(), |t| format!("tick {t}"));
        assert!(
            problem.contains(&format!("the recording ends at {end}")),
            "{problem}; {context}"
        );
    } else {
        assert!(matches!(exit, Some(0 | 3 | 5)), "{context}");
    }
    // The set ran to its end and made the stop: the summary says so from
    // the tick owner's view when the recording lacks the stop (never "not
    // made"). A trip (exit 3, a loaded machine's lateness) voids the test.
    if exit == Some(5) {
        let source = &summary["sources"]["stopping_distance_m"];
        assert!(summary["stopping_distance_m"].is_f64(), "{summary:#}");
        assert!(
            source == "tick_owner" || source == "recording",
            "{summary:#}"
        );
        assert_eq!(
            summary["ticks"], summary["tick_owner"]["ticks"],
            "{summary:#}"
        );
    }
    std::fs::remove_file(&filler_path).expect("filler removed");
    std::fs::remove_dir_all(&out).expect("run removed");
    Moment {
        fill_at_tick,
        filled_at_tick,
        on_disk_last_tick,
        kept_last_tick,
        bytes,
        exit,
        stopping: match &summary["stopping_distance_m"] {
            Value::Number(m) => format!(
                "{:.2} m, from the {}",
                m.as_f64().unwrap_or(f64::NAN),
                summary["sources"]["stopping_distance_m"]
                    .as_str()
                    .unwrap_or("?")
                    .replace('_', " ")
            ),
            other => other.to_string(),
        },
    }
}

#[test]
fn a_disk_filled_at_any_moment_of_a_realtime_run_keeps_every_chunk_it_held_in_a_complete_mcap_ordinary_readers_open()
 {
    let _turn = crate::disk::realtime_turn();
    let disk = SmallDisk::mount(DISK_SIZE);
    let spare = tempfile::tempdir().expect("tempdir");
    let moments: Vec<Moment> = FILL_AT_TICKS
        .iter()
        .enumerate()
        .map(|(i, &tick)| run_filled_at(&disk, spare.path(), i, tick))
        .collect();

    println!(
        "| disk filled at, s into the run (fill asked at tick) | last sensor tick on the disk then \
         | last sensor tick kept | recording.mcap bytes | exit | stopping distance (summary.json) and its source |"
    );
    println!("|---|---|---|---|---|---|");
    let ticks = |t: Option<u64>| t.map_or("none".to_owned(), |t| t.to_string());
    for m in &moments {
        println!(
            "| {} (tick {}) | {} | {} | {} | {} | {} |",
            m.filled_at_tick
                .map_or("after the end".to_owned(), |t| format!(
                    "{:.3}",
                    t as f64 / 1000.0
                )),
            m.fill_at_tick,
            ticks(m.on_disk_last_tick),
            ticks(m.kept_last_tick),
            m.bytes,
            m.exit.map_or("signal".to_owned(), |c| c.to_string()),
            m.stopping,
        );
    }
    // What is kept grows with the moment: a disk that fills in the last
    // second keeps more than one that fills in the first.
    let (first, last) = (&moments[0], &moments[moments.len() - 1]);
    assert!(
        last.kept_last_tick > first.kept_last_tick,
        "kept {:?} filled at tick {}, {:?} at tick {}",
        first.kept_last_tick,
        first.fill_at_tick,
        last.kept_last_tick,
        last.fill_at_tick
    );
}
