//! The I/O cycle's cost off the rig: `CanRig` against the CAN peer in
//! another thread on the in-memory bus, next to a baseline measured in the
//! same run (one frame there and back on the same bus, no codec, no plant).
//!
//!     cargo bench -p rig-io --bench cycle [-- TICKS]
//!
//! Reports, per tick: SYNC to sensor frame ready (p50, p99, max), the
//! baseline round trip, frames per second through the I/O side, and the
//! process's CPU time per tick (both threads: the peer runs the plant).
//! Nothing is asserted: this machine is a noisy VM.

use std::time::{Duration, Instant};

use rig_can::{CanBus, CanFrame, MemoryBus, RigCanMap};
use rig_can_peer::{CanPeer, PeerFaults, serve};
use rig_config::ConfigSource;
use rig_config::scenario::Scenario;
use rig_io::{CanRig, IoOptions, cpu_time};
use rig_msgs::{ActuatorCommand, BrakeCommand};
use rig_node::process::StopFlag;
use rig_tick::{LatencyMeter, RigBackend};

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");

fn main() {
    let ticks: u64 = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(20_000);
    let scenario = Scenario::load(format!("{ROOT}/config/scenarios/velocity-mode-settle.toml"))
        .expect("scenario");
    let source = ConfigSource::read(format!("{ROOT}/config/rig.toml")).expect("config");
    let config = scenario.rig_config(&source, &[]).expect("valid");
    let map = RigCanMap::from_dbc_file(format!("{ROOT}/config/rig.dbc").as_ref()).expect("dbc");

    // Baseline: one frame there and back between two threads.
    let (mut a, mut b) = MemoryBus::pair();
    let echo = std::thread::spawn(move || {
        while let Ok(Some(f)) = b.recv_timeout(Duration::from_secs(5)) {
            if b.send(&f).is_err() {
                break;
            }
        }
    });
    let ping = CanFrame::data_frame(0x80, &[1]).expect("frame");
    let mut rtt = LatencyMeter::new();
    for _ in 0..ticks {
        let t = Instant::now();
        a.send(&ping).expect("send");
        a.recv_timeout(Duration::from_secs(5))
            .expect("recv")
            .expect("echo");
        rtt.record(t.elapsed());
    }
    drop(a);
    echo.join().expect("echo thread");

    // The cycle: SYNC, five TPDOs back, two RPDOs out, per tick.
    let (io_end, mut peer_end) = MemoryBus::pair();
    let mut peer = CanPeer::new(map.clone(), &config, &scenario, PeerFaults::none());
    let stop = StopFlag::install().expect("signals");
    let server = std::thread::spawn(move || serve(&mut peer, &mut peer_end, &stop, None));
    let opts = IoOptions::new(config.sample_period_s(), Duration::from_secs(5));
    let mut rig = CanRig::new(map, io_end, opts);
    rig.boot(Duration::from_secs(10)).expect("boot");
    let cpu0 = cpu_time();
    let started = Instant::now();
    let mut cycle = LatencyMeter::new();
    for k in 0..ticks {
        let t = Instant::now();
        let frame = rig
            .sample(k, k as f64 * config.sample_period_s())
            .expect("sample");
        cycle.record(t.elapsed());
        let cmd = ActuatorCommand {
            tick: k,
            time_s: frame.time_s,
            ..ActuatorCommand::default()
        };
        rig.apply(&cmd, &BrakeCommand::default()).expect("apply");
    }
    let wall = started.elapsed().as_secs_f64();
    let cpu = match (cpu0, cpu_time()) {
        (Some(a), Some(b)) => (b - a).as_secs_f64() * 1e6 / ticks as f64,
        _ => f64::NAN,
    };
    rig.shutdown().expect("stop");
    server.join().expect("peer thread").expect("peer");
    let stats = rig.stats();
    assert_eq!(stats.run.degraded_ticks, 0, "a benchmark of a clean bus");

    let rtt = rtt.summary().expect("the baseline ran");
    let cycle = cycle.summary().expect("the cycle ran");
    let frames = (stats.run.frames_received + stats.run.frames_sent) as f64;
    println!("ticks: {ticks}");
    println!(
        "baseline round trip (us): p50 {:.1}  p99 {:.1}  max {:.1}",
        rtt.p50_us, rtt.p99_us, rtt.max_us
    );
    println!(
        "SYNC to sensor frame (us): p50 {:.1}  p99 {:.1}  max {:.1}  (p50 {:.1}x baseline)",
        cycle.p50_us,
        cycle.p99_us,
        cycle.max_us,
        cycle.p50_us / rtt.p50_us
    );
    println!(
        "frames through the I/O side: {:.0}/s ({} per tick), {:.0} ticks/s",
        frames / wall,
        frames / ticks as f64,
        ticks as f64 / wall
    );
    println!("CPU per tick, both threads (us): {cpu:.1}");
}
