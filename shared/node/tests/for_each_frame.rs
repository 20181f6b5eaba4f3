//! `for_each_frame` in a realtime session: a per-run process started while
//! the set idles sees idle frames first, and they are not its run's.

use rig_msgs::topics::{HEARTBEAT, SENSOR};
use rig_msgs::{Heartbeat, IDLE_TICK_BASE, SensorFrame, process_state, role, status};
use std::cell::Cell;

use rig_node::ipc::{Connect, IpcError, IpcSettings, Receiver, Sender};
use rig_node::process::{Heartbeats, StopFlag, for_each_frame};

/// A port that counts how often it was asked to connect.
#[derive(Default)]
struct Counted(Cell<u32>);

impl Connect for Counted {
    fn connect(&self) -> Result<(), IpcError> {
        self.0.set(self.0.get() + 1);
        Ok(())
    }
}

fn frame(tick: u64, bits: u32) -> SensorFrame {
    SensorFrame {
        tick,
        time_s: 0.0,
        status: bits,
        ..SensorFrame::default()
    }
}

#[test]
fn idle_frames_are_skipped_ports_connect_before_the_run_and_it_counts_from_its_first_frame() {
    let id = format!("fef{}", std::process::id());
    let ipc = IpcSettings {
        prefix: format!("{id}_"),
        root: format!("/tmp/{id}/"),
    };
    let node = ipc.node("test").expect("node");
    let sensor_out = Sender::<SensorFrame>::open(&node, SENSOR).expect("sender");
    let sensor_in = Receiver::<SensorFrame>::open(&node, SENSOR, 64).expect("receiver");
    let beats_in = Receiver::<Heartbeat>::open(&node, HEARTBEAT, 256).expect("beats");
    let mut beats = Heartbeats::open(&node, role::BRAKE).expect("heartbeats");
    let stop = StopFlag::install().expect("stop flag");

    for n in 0..5 {
        sensor_out
            .send(frame(IDLE_TICK_BASE + 100 + n, status::IDLE))
            .expect("send");
    }
    for tick in 0..3 {
        sensor_out.send(frame(tick, 0)).expect("send");
    }
    sensor_out
        .send(frame(3, status::RUN_COMPLETE))
        .expect("send");

    let mut seen = Vec::new();
    let port = Counted::default();
    let mut connects_at_frame = Vec::new();
    let stats = for_each_frame::<IpcError>(&sensor_in, &[&port], &mut beats, &stop, |f| {
        seen.push(f.tick);
        connects_at_frame.push(port.0.get());
        Ok(())
    })
    .expect("the loop");
    assert_eq!(seen, [0, 1, 2], "only the run's frames reach on_frame");
    // Its ports were connected while it waited (the idle frames' READY
    // beat), so its run's first sends pay for no connection; not again in
    // the run.
    assert!(connects_at_frame[0] >= 1, "{connects_at_frame:?}");
    assert!(
        connects_at_frame.iter().all(|&n| n == connects_at_frame[0]),
        "{connects_at_frame:?}"
    );
    assert_eq!((stats.ticks, stats.lost_frames), (3, 0));

    let mut states = Vec::new();
    while let Some(b) = beats_in.try_receive().expect("beats") {
        states.push((b.state, b.tick));
    }
    assert_eq!(
        states.first(),
        Some(&(process_state::READY, 0)),
        "READY while only idle frames come: {states:?}"
    );
    let running: Vec<u64> = states
        .iter()
        .filter(|(s, _)| *s == process_state::RUNNING)
        .map(|(_, t)| *t)
        .collect();
    assert_eq!(running, [0, 1, 2], "no RUNNING beat for an idle frame");
    assert_eq!(states.last(), Some(&(process_state::DONE, 3)));

    drop((sensor_out, sensor_in, beats_in, beats));
    drop(node);
    ipc.remove_files();
    let _ = std::fs::remove_dir_all(&ipc.root);
}
