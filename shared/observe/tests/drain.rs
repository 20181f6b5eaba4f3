//! A topic drained as the observers drain it, over real iceoryx2 ports: the
//! session's idle messages are no run's, a full queue's dropped samples are
//! the observer's own loss, and a gap in a drain that did not fill the
//! queue is upstream.

use rig_msgs::topics::SENSOR;
use rig_msgs::{IDLE_TICK_BASE, SensorFrame, status};
use rig_node::ipc::{IpcError, Sender};
use rig_observe::TopicObserver;

fn frame(tick: u64) -> SensorFrame {
    SensorFrame {
        tick,
        time_s: tick as f64 * 1e-3,
        ..SensorFrame::default()
    }
}

/// Drains `topic`; the ticks taken and the ones due.
fn drain(topic: &mut TopicObserver<SensorFrame>) -> (Vec<u64>, Vec<u64>) {
    let (mut taken, mut due) = (Vec::new(), Vec::new());
    topic
        .drain::<IpcError>(|f, is_due| {
            taken.push(f.tick);
            if is_due {
                due.push(f.tick);
            }
            Ok(())
        })
        .expect("drain");
    (taken, due)
}

#[test]
fn an_observer_counts_a_full_queues_drops_as_its_own_loss_and_other_gaps_as_upstream() {
    let ipc = rig_testkit::isolation("obs");
    let node = ipc.node("test").expect("node");
    let out = Sender::<SensorFrame>::open(&node, SENSOR).expect("sender");
    let mut topic = TopicObserver::<SensorFrame>::open(&node, 8, 10).expect("observer");
    let publish = |ticks: std::ops::RangeInclusive<u64>| {
        for tick in ticks {
            out.publish(frame(tick)).expect("publish");
        }
    };

    // A session idles before the run: its frames are no run's.
    for n in 0..3 {
        out.publish(SensorFrame {
            status: status::IDLE,
            ..frame(IDLE_TICK_BASE + n)
        })
        .expect("publish");
    }
    publish(0..=3);
    let (taken, due) = drain(&mut topic);
    assert_eq!(taken, [0, 1, 2, 3], "the idle frames are left out");
    assert_eq!(due, [0], "every tenth tick is due");
    assert_eq!(
        (topic.received, topic.lost(), topic.upstream_gaps()),
        (4, 0, 0)
    );

    // The observer falls behind: 20 frames into a queue of 8, which keeps
    // the newest 8 (16..=23) and drops 4..=15.
    publish(4..=23);
    let (taken, due) = drain(&mut topic);
    assert_eq!(taken, (16..=23).collect::<Vec<_>>());
    assert_eq!(due, [16, 20], "tick 16 stands in for the lost 10");
    assert_eq!((topic.lost(), topic.upstream_gaps()), (12, 0));

    // Tick 25 never published: a gap in a drain that did not fill the
    // queue is no loss of the observer's.
    out.publish(frame(24)).expect("publish");
    out.publish(frame(26)).expect("publish");
    let (taken, _) = drain(&mut topic);
    assert_eq!(taken, [24, 26]);
    assert_eq!(
        (topic.received, topic.lost(), topic.upstream_gaps()),
        (14, 12, 1)
    );

    drop((out, topic));
    drop(node);
    rig_testkit::remove_isolation(&ipc);
}
