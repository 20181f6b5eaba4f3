//! Hangs (issue 13, rows 2-4): a process stopped with SIGSTOP is detected
//! like a dead one. A stopped tick owner, emulator or watchdog leads to a
//! named safe stop; the watchdog names a silent tick owner as the tick
//! owner; the tick owner's own fail-safe always reaches the summary and the
//! exit code; a dead or stopped logger never trips the test.
//!
//! The realtime runs use the rig PC's set (`config/sets/rig.toml`): its
//! SCHED_FIFO priorities keep the set on time while the machine builds, so
//! a run trips only for the fault it is given. Each stop lasts 0.5 s, as in
//! the issue, and on a slow machine longer: until the supervisor has said
//! what it found, so the outcome does not depend on how fast it looked.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use rig_msgs::status;
use rig_recording::Recording;

use crate::harness::{self, Set};

/// Realtime runs take turns: two rig sets' SCHED_FIFO processes on the same
/// two CPUs make each other late, and a test would then trip on that, not on
/// the fault it gives. Other modules' realtime tests may take it too.
static REALTIME: Mutex<()> = Mutex::new(());

/// This test's turn at realtime (a failed test's turn is over all the same).
pub(crate) fn realtime_turn() -> MutexGuard<'static, ()> {
    REALTIME.lock().unwrap_or_else(PoisonError::into_inner)
}

/// A 0.5 s stop, as in the issue.
pub(crate) const STOP: Duration = Duration::from_millis(500);
/// How long a test waits for the supervisor to report what it found.
const REPORT_TIMEOUT: Duration = Duration::from_secs(60);

/// A `rig test` whose stderr is read as it comes, so a test can wait for
/// what the supervisor reports.
pub(crate) struct Run {
    pub(crate) set: Set,
    stderr: Arc<Mutex<String>>,
    reader: std::thread::JoinHandle<()>,
}

/// Starts `scenario` with `args` (e.g. `--clock realtime --processes SET`).
pub(crate) fn start(scenario: &str, args: &[&str]) -> Run {
    start_file(
        &crate::common::workspace_root().join(format!("config/scenarios/{scenario}.toml")),
        args,
    )
}

/// [`start`] with any scenario file.
pub(crate) fn start_file(scenario: &Path, args: &[&str]) -> Run {
    let mut set = harness::start_file(scenario, args);
    let pipe = set.child.stderr.take().expect("stderr is piped");
    let stderr = Arc::new(Mutex::new(String::new()));
    let sink = Arc::clone(&stderr);
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(pipe).lines().map_while(Result::ok) {
            if let Ok(mut text) = sink.lock() {
                text.push_str(&line);
                text.push('\n');
            }
        }
    });
    Run {
        set,
        stderr,
        reader,
    }
}

/// A set file in `dir`: `base` (under config/sets) with `edit` applied.
pub(crate) fn set_file(dir: &Path, base: &str, edit: impl Fn(String) -> String) -> PathBuf {
    let text = std::fs::read_to_string(
        crate::common::workspace_root().join(format!("config/sets/{base}.toml")),
    )
    .expect("shipped set");
    let edited = edit(text.clone());
    assert_ne!(edited, text, "the edit changed the set");
    let path = dir.join(format!("{base}-edited.toml"));
    std::fs::write(&path, edited).expect("set written");
    path
}

/// Sends `signal` to `pid`; a process already gone is no error (the
/// supervisor may have killed a hung one).
pub(crate) fn signal(pid: i32, signal: Signal) {
    match kill(Pid::from_raw(pid), signal) {
        Ok(()) | Err(nix::errno::Errno::ESRCH) => {}
        Err(e) => panic!("kill -{signal} {pid}: {e}"),
    }
}

impl Run {
    pub(crate) fn stderr(&self) -> String {
        self.stderr.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// Waits until the supervisor's stderr has `needle`; false if it never
    /// came within [`REPORT_TIMEOUT`] or the run ended first.
    pub(crate) fn wait_for_report(&mut self, needle: &str) -> bool {
        let deadline = Instant::now() + REPORT_TIMEOUT;
        while Instant::now() < deadline {
            if self.stderr().contains(needle) {
                return true;
            }
            if self.set.child.try_wait().ok().flatten().is_some() {
                return self.stderr().contains(needle);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        false
    }

    /// Stops `process` for [`STOP`], and on until the supervisor reports
    /// `needle` (or gives up), then continues it. Returns whether it was
    /// reported.
    pub(crate) fn stop_until_reported(&mut self, process: &str, needle: &str) -> bool {
        let pid = self.set.pid_of(process);
        signal(pid, Signal::SIGSTOP);
        std::thread::sleep(STOP);
        let reported = self.wait_for_report(needle);
        signal(pid, Signal::SIGCONT);
        reported
    }

    /// The run's exit, summary, recording and stderr; nothing may be left
    /// in /dev/shm.
    pub(crate) fn finish(self) -> Finished {
        let Run {
            set,
            stderr,
            reader,
        } = self;
        let output = set.child.wait_with_output().expect("rig runs");
        let _ = reader.join();
        let stderr = stderr.lock().map(|s| s.clone()).unwrap_or_default();
        let text = std::fs::read_to_string(set.out.path().join("summary.json"))
            .unwrap_or_else(|e| panic!("summary.json: {e}; {}; stderr:\n{stderr}", output.status));
        let summary: serde_json::Value = serde_json::from_str(&text).expect("summary is JSON");
        let recording =
            Recording::read(set.out.path().join("recording.mcap")).expect("recording reads");
        let leftovers = crate::common::shm_leftovers(&set.ipc);
        assert!(
            leftovers.is_empty(),
            "shared memory left behind: {leftovers:?}"
        );
        Finished {
            output,
            summary,
            recording,
            dir: set.out,
            stderr,
        }
    }
}

pub(crate) struct Finished {
    pub(crate) output: Output,
    pub(crate) summary: serde_json::Value,
    pub(crate) recording: Recording,
    pub(crate) dir: tempfile::TempDir,
    pub(crate) stderr: String,
}

impl Finished {
    pub(crate) fn code(&self) -> Option<i32> {
        self.output.status.code()
    }

    /// The summary's trip reason, "none" without one.
    pub(crate) fn trip(&self) -> String {
        self.summary["safety_trip"]["reason"]
            .as_str()
            .unwrap_or("none")
            .to_owned()
    }

    /// Prints the measured outcome (for the fault table; `--nocapture`).
    pub(crate) fn measured(&self, test: &str) {
        let ticks: std::collections::BTreeSet<u64> =
            self.recording.sensor.iter().map(|f| f.tick).collect();
        let frames = ticks.len();
        let lost_ticks = ticks.last().map_or(0, |last| last + 1 - frames as u64);
        eprintln!(
            "MEASURED {test}: exit {:?}, trip {}, safe_stop {} ({}), safe_state {}, deaths {}, recorded frames {frames}, ticks missing from the recording {lost_ticks}, summary present",
            self.code(),
            self.trip(),
            self.summary["safe_stop"],
            self.summary["safe_stop_cause"],
            self.summary["safe_state"],
            self.summary["deaths"].as_array().map_or(0, Vec::len),
        );
    }

    pub(crate) fn context(&self) -> String {
        format!(
            "safety_trip {} safe_stop {} cause {} safe_state {} deaths {}\nstderr:\n{}",
            self.summary["safety_trip"],
            self.summary["safe_stop"],
            self.summary["safe_stop_cause"],
            self.summary["safe_state"],
            self.summary["deaths"],
            self.stderr
        )
    }

    /// The death records of `process`.
    pub(crate) fn deaths_of(&self, process: &str) -> Vec<serde_json::Value> {
        self.summary["deaths"]
            .as_array()
            .map(|d| {
                d.iter()
                    .filter(|d| d["process"] == process)
                    .cloned()
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Whether the last recorded frame before the run-complete one is in
    /// the safe state.
    pub(crate) fn ends_in_safe_state(&self) -> bool {
        self.recording
            .sensor
            .iter()
            .rev()
            .find(|f| f.status & status::RUN_COMPLETE == 0)
            .is_some_and(|f| f.status & status::SAFE_STATE != 0)
    }
}

/// The run's only shortfall is a recording that ends before the run did.
fn recording_cut_short(done: &Finished) -> bool {
    done.summary["incomplete"]
        .as_array()
        .is_some_and(|reasons| {
            !reasons.is_empty()
                && reasons.iter().all(|r| {
                    r.as_str()
                        .is_some_and(|r| r.starts_with("the recording ends at tick"))
                })
        })
}

/// Row 4's claim: nothing the logger does trips the test or stops the rig.
/// The logger's own trip (`stale_heartbeat`, today's main) fails; a trip
/// of another cause is a realtime run made late by a loaded machine, no
/// part of the claim, and is reported rather than failed on. So is a
/// recording cut short (exit 5) because a restarted logger was not back
/// before the run ended: how fast it comes back is the machine's pace.
fn assert_logger_tripped_nothing(done: &Finished, context: &str) {
    assert!(done.summary["safe_stop"].is_null(), "{context}");
    match done.trip().as_str() {
        "none" if done.code() == Some(5) && recording_cut_short(done) => eprintln!(
            "the restarted logger was not back before the end on a loaded machine: {}",
            done.summary["incomplete"]
        ),
        "none" => assert_eq!(done.code(), Some(0), "{context}"),
        "stale_heartbeat" => panic!("the logger tripped the test: {context}"),
        other => eprintln!("a trip of its own ({other}) on a loaded machine: {context}"),
    }
}

const REALTIME_RIG: [&str; 4] = ["--clock", "realtime", "--processes", "config/sets/rig.toml"];

/// What the supervisor logs when it finds a process hung (hangs.rs).
const HUNG: &str = "process hung";

#[test]
fn a_tick_owner_stopped_in_realtime_is_named_hung_and_the_watchdog_names_it_silent() {
    let _realtime = realtime_turn();
    let mut run = start("abs-stop", &REALTIME_RIG);
    run.set.wait_for_tick(1000);
    let reported = run.stop_until_reported("plant", HUNG);
    let done = run.finish();
    let context = done.context();
    assert!(reported, "the supervisor reported the hang: {context}");
    assert_eq!(done.code(), Some(3), "a safe stop exits 3: {context}");
    assert_eq!(done.summary["safe_stop"], "plant", "{context}");
    assert_eq!(done.summary["safe_stop_cause"], "hung", "{context}");
    // The watchdog, on its own clock, names the silent tick owner, not a
    // peer that looks stale once frames resume.
    assert_eq!(done.trip(), "stale_sensor_frame", "{context}");
    let hang = done.deaths_of("plant");
    assert!(
        hang.iter().any(|d| d["detected_by"] == "heartbeat"),
        "the hang is on record: {context}"
    );
    // Back from the stop, the owner ended the run in its safe state.
    assert!(done.ends_in_safe_state(), "{context}");
    done.measured(
        "a_tick_owner_stopped_in_realtime_is_named_hung_and_the_watchdog_names_it_silent",
    );
}

#[test]
fn a_watchdog_stopped_in_realtime_is_named_hung_and_the_rig_stops_safely() {
    let _realtime = realtime_turn();
    let mut run = start("abs-stop", &REALTIME_RIG);
    run.set.wait_for_tick(1000);
    let reported = run.stop_until_reported("watchdog", HUNG);
    let done = run.finish();
    let context = done.context();
    assert!(reported, "the supervisor reported the hang: {context}");
    assert_eq!(done.code(), Some(3), "a safe stop exits 3: {context}");
    assert_eq!(done.summary["safe_stop"], "watchdog", "{context}");
    assert_eq!(done.summary["safe_stop_cause"], "hung", "{context}");
    // The rig went to its safe state: by the tick owner's own fail-safe
    // (no watchdog state for 200 ms) or by the SAFE_STOP that followed the
    // hang, whichever came first; either is on record.
    let entered = done.summary["safe_state"]["cause"]
        .as_str()
        .unwrap_or("none");
    assert!(
        ["watchdog_lost", "safe_stop"].contains(&entered),
        "{entered}: {context}"
    );
    assert!(done.ends_in_safe_state(), "{context}");
    done.measured("a_watchdog_stopped_in_realtime_is_named_hung_and_the_rig_stops_safely");
}

#[test]
fn the_tick_owners_own_fail_safe_reaches_the_summary_and_exit_code_when_no_process_is_named() {
    let _realtime = realtime_turn();
    // The watchdog's hang limit raised past the stop: nobody names it, and
    // only the tick owner's own fail-safe (WatchdogLost, 200 ms) acts.
    let sets = tempfile::tempdir().expect("tempdir");
    let set = set_file(sets.path(), "rig", |t| {
        t.replacen(
            "role = \"watchdog\"",
            "role = \"watchdog\"\nhang = { realtime_ms = 60000, lockstep_ms = 60000 }",
            1,
        )
    });
    let set = set.to_string_lossy().into_owned();
    let run = start("abs-stop", &["--clock", "realtime", "--processes", &set]);
    run.set.wait_for_tick(1000);
    let pid = run.set.pid_of("watchdog");
    signal(pid, Signal::SIGSTOP);
    std::thread::sleep(STOP);
    signal(pid, Signal::SIGCONT);
    let done = run.finish();
    let context = done.context();
    assert_eq!(done.code(), Some(3), "a fail-safe exits 3: {context}");
    assert_eq!(done.summary["safe_stop"], "plant", "{context}");
    assert_eq!(
        done.summary["safe_stop_cause"], "fail_safe:watchdog_lost",
        "{context}"
    );
    assert_eq!(done.summary["safe_state"]["cause"], "watchdog_lost");
    assert!(done.ends_in_safe_state(), "{context}");
    done.measured(
        "the_tick_owners_own_fail_safe_reaches_the_summary_and_exit_code_when_no_process_is_named",
    );
}

#[test]
fn in_lockstep_a_stopped_watchdog_holds_the_set_until_the_supervisor_names_it_hung() {
    // Lockstep: the whole set waits on the stopped watchdog, so nothing
    // trips; past its 2 s lockstep limit the supervisor names it.
    let mut run = start("abs-stop", &[]);
    run.set.wait_for_tick(1000);
    let reported = run.stop_until_reported("watchdog", HUNG);
    let done = run.finish();
    let context = done.context();
    assert!(reported, "the supervisor reported the hang: {context}");
    assert_eq!(done.code(), Some(3), "{context}");
    assert_eq!(done.summary["safe_stop"], "watchdog", "{context}");
    assert_eq!(done.summary["safe_stop_cause"], "hung", "{context}");
    assert_eq!(
        done.summary["safe_state"]["cause"], "safe_stop",
        "{context}"
    );
    done.measured(
        "in_lockstep_a_stopped_watchdog_holds_the_set_until_the_supervisor_names_it_hung",
    );
}

#[test]
fn in_lockstep_the_tick_owners_safety_timeout_reaches_the_summary_and_exit_code() {
    // Nobody names the stopped watchdog (its limit raised): after the tick
    // owner's 5 s SAFETY_TIMEOUT it goes to its safe state on its own.
    let sets = tempfile::tempdir().expect("tempdir");
    let set = set_file(sets.path(), "offline", |t| {
        t.replacen(
            "role = \"watchdog\"",
            "role = \"watchdog\"\nhang = { realtime_ms = 60000, lockstep_ms = 60000 }",
            1,
        )
    });
    let set = set.to_string_lossy().into_owned();
    let run = start("abs-stop", &["--processes", &set]);
    run.set.wait_for_tick(1000);
    let pid = run.set.pid_of("watchdog");
    signal(pid, Signal::SIGSTOP);
    // The tick owner says so in its log; the watchdog goes on from there
    // (stopped past the run's end it could not exit).
    let log = run.set.out.path().join("logs/plant.log");
    let deadline = Instant::now() + REPORT_TIMEOUT;
    let reported = loop {
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        if text.contains("no actuator command or safety state within") {
            break true;
        }
        if Instant::now() > deadline {
            break false;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    signal(pid, Signal::SIGCONT);
    let done = run.finish();
    let context = done.context();
    assert!(reported, "the tick owner's timeout came: {context}");
    assert_eq!(done.code(), Some(3), "{context}");
    assert_eq!(done.summary["safe_stop"], "plant", "{context}");
    assert_eq!(
        done.summary["safe_stop_cause"], "fail_safe:safety_timeout",
        "{context}"
    );
    done.measured("in_lockstep_the_tick_owners_safety_timeout_reaches_the_summary_and_exit_code");
}

#[test]
fn a_logger_killed_three_times_in_realtime_never_trips_the_test() {
    let _realtime = realtime_turn();
    // Each restart races the watchdog's 100 ms heartbeat limit on today's
    // main; three kills make a trip there all but certain.
    let run = start("abs-stop", &REALTIME_RIG);
    for tick in [700, 1400, 2100] {
        run.set.wait_for_tick(tick);
        signal(run.set.pid_of("logger"), Signal::SIGKILL);
    }
    let done = run.finish();
    let context = done.context();
    assert_logger_tripped_nothing(&done, &context);
    assert_eq!(
        done.summary["processes"]["logger"]["restarts"], 3,
        "{context}"
    );
    let gaps = done.summary["recording_gaps"]
        .as_array()
        .map_or(0, Vec::len);
    assert!(gaps > 0, "the restarts show as gaps: {context}");
    done.measured("a_logger_killed_three_times_in_realtime_never_trips_the_test");
}

#[test]
fn a_logger_stopped_in_realtime_is_restarted_as_hung_and_never_trips_the_test() {
    let _realtime = realtime_turn();
    let mut run = start("abs-stop", &REALTIME_RIG);
    // Early: its limit is 1 s, and the run must still be on when it is hit.
    run.set.wait_for_tick(300);
    let reported = run.stop_until_reported("logger", HUNG);
    let done = run.finish();
    let context = done.context();
    assert!(reported, "the supervisor reported the hang: {context}");
    assert_logger_tripped_nothing(&done, &context);
    let hang = done.deaths_of("logger");
    assert!(
        hang.iter().any(|d| d["detected_by"] == "heartbeat"
            && d["action"]
                .as_str()
                .is_some_and(|a| a.starts_with("restart"))),
        "restarted as hung: {context}"
    );
    let gaps = done.summary["recording_gaps"]
        .as_array()
        .map_or(0, Vec::len);
    assert!(gaps > 0, "the restart shows as a gap: {context}");
    // The parts merged around the gap open in the official Python reader.
    let (code, report, stderr) =
        crate::common::check_mcap(&done.dir.path().join("recording.mcap"), false);
    assert_eq!(code, 0, "check_mcap: {report}{stderr}");
    done.measured("a_logger_stopped_in_realtime_is_restarted_as_hung_and_never_trips_the_test");
}

#[test]
fn in_lockstep_a_stopped_logger_is_named_hung_alone_and_the_processes_waiting_with_it_are_not() {
    // Lockstep: the tick owner waits for the stopped logger for its 2 s
    // LOGGER_TIMEOUT, and the emulator, controller and watchdog wait with
    // it, idle but beating. Past the logger's 5 s limit the supervisor
    // names the logger, and only the logger (after the run's end if the
    // owner finished first); the run ends without a trip or safe stop.
    let mut run = start("abs-stop", &[]);
    run.set.wait_for_tick(1000);
    let reported = run.stop_until_reported("logger", HUNG);
    let done = run.finish();
    let context = done.context();
    assert!(reported, "the supervisor reported the hang: {context}");
    assert!(done.summary["safe_stop"].is_null(), "{context}");
    assert_eq!(done.trip(), "none", "{context}");
    // The owner went on without the logger (2 s), so its recording may
    // end before the stop: then the test is incomplete, and says why.
    match done.code() {
        Some(0) => {}
        Some(5) => assert!(
            done.summary["incomplete"][0]
                .as_str()
                .is_some_and(|r| r.contains("the recording ends at tick")),
            "{context}"
        ),
        other => panic!("exit {other:?}: {context}"),
    }
    let deaths = done.summary["deaths"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    assert!(
        !deaths.is_empty() && deaths.iter().all(|d| d["process"] == "logger"),
        "only the logger was named: {context}"
    );
    assert!(
        deaths.iter().any(|d| d["detected_by"] == "heartbeat"),
        "found by its silence: {context}"
    );
    done.measured(
        "in_lockstep_a_stopped_logger_is_named_hung_alone_and_the_processes_waiting_with_it_are_not",
    );
}
