//! The status line's text, and the thread on a small set of publishers on
//! a prefix of the test's own.

use std::time::{Duration, Instant};

use iceoryx2::node::{Node, NodeState, NodeView};
use iceoryx2::prelude::CallbackProgression;
use rig_msgs::topics::{SAFETY, SENSOR, SEQUENCE};
use rig_msgs::{Phase, SafetyState, SensorFrame, SequenceState, status, trip};
use rig_node::ipc::{IpcSettings, Sender};

use super::*;

fn snapshot() -> Snapshot {
    Snapshot {
        tick: 1234,
        time_s: 1.234,
        drum_speed_m_per_s: 25.0,
        slip: Some(0.1234),
        brake_pressure_bar: 61.6,
        phase: Some(Phase::Braking),
        trip: None,
        safe_state: None,
        run_complete: false,
    }
}

#[test]
fn the_line_shows_tick_speed_slip_pressure_phase_and_the_watchdog() {
    assert_eq!(
        render_line(&snapshot(), 200),
        "tick 1234 (1.2 s)  drum 90.0 km/h  slip 12.3 %  62 bar  braking  watchdog ok"
    );
    let tripped = Snapshot {
        slip: None,
        phase: None,
        trip: Some("stale_brake_command"),
        safe_state: Some("watchdog_trip"),
        ..snapshot()
    };
    assert_eq!(
        render_line(&tripped, 200),
        "tick 1234 (1.2 s)  drum 90.0 km/h  62 bar  -  TRIPPED stale_brake_command"
    );
    let safe = Snapshot {
        safe_state: Some("safe_stop"),
        ..snapshot()
    };
    assert!(render_line(&safe, 200).ends_with("  62 bar  braking  SAFE STATE safe_stop"));
}

#[test]
fn a_sessions_idle_tick_shows_as_idle_counted_from_the_sessions_first_not_raw() {
    let idle = Snapshot {
        tick: rig_msgs::IDLE_TICK_BASE + 35,
        time_s: 0.035,
        drum_speed_m_per_s: 0.0,
        slip: None,
        phase: None,
        ..snapshot()
    };
    let line = render_line(&idle, 200);
    assert_eq!(
        line,
        "idle tick 35 (0.0 s)  drum 0.0 km/h  62 bar  -  watchdog ok"
    );
    assert!(
        !line.contains(&rig_msgs::IDLE_TICK_BASE.to_string()[..6]),
        "{line}"
    );
    let first_of_run = Snapshot { tick: 0, ..idle };
    assert!(
        render_line(&first_of_run, 200).starts_with("tick 0 (0.0 s)"),
        "a run's tick 0 is a run's"
    );
}

#[test]
fn a_logged_status_shows_a_runs_first_frame_at_once_after_idle_ticks_then_waits_its_period() {
    let output = LiveOutput::Log {
        every: Duration::from_secs(3600),
    };
    let at = |tick| Snapshot { tick, ..snapshot() };
    let mut last = None;
    let idle = rig_msgs::IDLE_TICK_BASE + 8;
    assert!(show(output, at(idle), &mut last), "the first line at once");
    assert!(
        !show(output, at(idle + 1), &mut last),
        "idle: not before its period"
    );
    assert!(
        show(output, at(0), &mut last),
        "the run's first frame at once"
    );
    assert!(
        !show(output, at(1), &mut last),
        "then not before its period"
    );
    assert!(
        show(output, at(idle + 300), &mut last),
        "idle again: at once"
    );
}

#[test]
fn the_line_is_cut_to_one_column_less_than_the_terminal() {
    assert_eq!(render_line(&snapshot(), 21), "tick 1234 (1.2 s)  d");
}

#[test]
fn the_snapshot_takes_the_phase_of_the_slot_the_watchdog_names_active() {
    let frame = SensorFrame {
        tick: 10,
        drum_speed_m_per_s: 20.0,
        wheel_speed_rad_per_s: 50.0,
        ..SensorFrame::default()
    };
    let sequence = |slot, phase: Phase, tick| SequenceState {
        tick,
        phase: phase as u8,
        slot,
        ..SequenceState::default()
    };
    let seen = Seen {
        frame: Some(frame),
        sequence: [
            Some(sequence(0, Phase::Braking, 10)),
            Some(sequence(1, Phase::Apply, 11)),
        ],
        safety: Some(SafetyState {
            active_slot: 0,
            ..SafetyState::default()
        }),
    };
    let s = seen.snapshot(Some(0.3)).expect("a frame was seen");
    assert_eq!(s.phase, Some(Phase::Braking));
    // (20 - 50 × 0.3) / 20
    assert!((s.slip.expect("slip") - 0.25).abs() < 1e-12);
    assert_eq!(seen.snapshot(None).and_then(|s| s.slip), None);
}

/// A prefix and root of this test's own (the testkit's isolation, which
/// this crate does not depend on).
fn isolation(tag: &str) -> IpcSettings {
    let id = format!("live{tag}{}", std::process::id());
    IpcSettings {
        prefix: format!("{id}_"),
        root: format!("/tmp/{id}/"),
    }
}

/// Whether a live node named [`NODE_NAME`] is on `ipc`.
fn live_node_present(ipc: &IpcSettings) -> bool {
    let config = ipc.config().expect("config");
    let mut present = false;
    Node::<ipc::Service>::list(&config, |state| {
        if let NodeState::Alive(view) = &state
            && view
                .details()
                .as_ref()
                .is_some_and(|d| d.name().as_str() == NODE_NAME)
        {
            present = true;
        }
        CallbackProgression::Continue
    })
    .expect("node list");
    present
}

/// Publishes until `done` says so or a minute passes (a bound for a hung
/// test, no timing the test depends on); false if it never did.
fn publish_until(
    sensor: &Sender<SensorFrame>,
    frame: impl Fn() -> SensorFrame,
    mut done: impl FnMut() -> bool,
    also: impl Fn(),
) -> bool {
    let limit = Instant::now() + Duration::from_secs(60);
    while Instant::now() < limit {
        also();
        sensor.send(frame()).expect("send a frame");
        if done() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    false
}

#[test]
fn the_status_reads_a_running_set_and_lets_go_of_it_on_the_last_frame() {
    let ipc = isolation("run");
    let node = ipc.node("test-set").expect("node");
    let sensor = Sender::<SensorFrame>::open(&node, SENSOR).expect("sensor");
    let sequence = Sender::<SequenceState>::open(&node, SEQUENCE).expect("sequence");
    let safety = Sender::<SafetyState>::open(&node, SAFETY).expect("safety");
    let live = spawn(
        ipc.clone(),
        LiveSettings {
            wheel_radius_m: Some(0.3),
            output: LiveOutput::Off,
        },
    );
    let frame = |tick, status| SensorFrame {
        tick,
        time_s: tick as f64 / 1000.0,
        drum_speed_m_per_s: 20.0,
        wheel_speed_rad_per_s: 60.0,
        brake_pressure_bar: 40.0,
        status,
        ..SensorFrame::default()
    };
    let side_topics = || {
        sequence
            .send(SequenceState {
                tick: 7,
                phase: Phase::Braking as u8,
                slot: 0,
                ..SequenceState::default()
            })
            .expect("sequence");
        safety
            .send(SafetyState {
                tick: 7,
                tripped: 1,
                trip_reason: trip::STROKE_LIMIT,
                ..SafetyState::default()
            })
            .expect("safety");
    };
    assert!(
        publish_until(
            &sensor,
            || frame(7, 0),
            || live
                .latest()
                .is_some_and(|s| s.phase.is_some() && s.trip.is_some()),
            side_topics
        ),
        "the status never read the set's three topics"
    );
    assert!(live_node_present(&ipc));
    // The last frame: it closes its ports and node while it still runs.
    assert!(
        publish_until(
            &sensor,
            || frame(8, status::RUN_COMPLETE),
            || !live_node_present(&ipc),
            side_topics
        ),
        "the status kept its node after the run's last frame"
    );
    let report = live.stop();
    assert!(report.opened);
    assert!(report.frames_read >= 1, "{report:?}");
    let last = report.latest.expect("a frame was read");
    assert_eq!(last.tick, 8);
    assert!(last.run_complete);
    assert_eq!(last.phase, Some(Phase::Braking));
    assert_eq!(last.trip, Some("stroke_limit"));
    // (20 - 60 × 0.3) / 20
    assert!((last.slip.expect("slip") - 0.1).abs() < 1e-12);
    assert_eq!(report.lines_shown, 0, "LiveOutput::Off shows nothing");
    drop((sensor, sequence, safety, node));
    ipc.remove_files();
    let _ = std::fs::remove_dir_all(&ipc.root);
}

#[test]
fn the_status_never_makes_the_sets_services_and_stops_while_it_waits_for_them() {
    let ipc = isolation("wait");
    let live = spawn(
        ipc.clone(),
        LiveSettings {
            wheel_radius_m: None,
            output: LiveOutput::Off,
        },
    );
    // Long enough for a few attempts to open (it tries every 100 ms);
    // what is checked does not depend on how many it made.
    std::thread::sleep(Duration::from_millis(300));
    let report = live.stop();
    assert!(!report.opened);
    assert!(report.latest.is_none());
    let config = ipc.config().expect("config");
    let name = ServiceName::new(SENSOR.name).expect("name");
    assert!(
        !ipc::Service::does_exist(&name, &config, MessagingPattern::PublishSubscribe)
            .expect("lookup"),
        "the status created the sensor topic"
    );
    ipc.remove_files();
    let _ = std::fs::remove_dir_all(&ipc.root);
}
