//! `rig-bench latency`: the emulator's tick-to-command latency in realtime
//! mode, next to a raw iceoryx2 event ping-pong measured in the same run.
//!
//! Both phases run the same loop at the emulation rate on absolute
//! deadlines: publish a sensor frame, block on the actuator topic's event
//! until the command for that tick arrives, record the time. The baseline's
//! peer echoes each frame as a command at once; the measured peer is the
//! real `rig-emulator`, integrating a plant that the benchmark advances with
//! its commands. Timing is wall-clock by nature: this is a benchmark, not a
//! test, and the machine is a noisy VM, so it reports percentiles and ratios.

pub mod campaign;
pub mod lockstep;
pub mod swaps;

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use rig_model::cores::PlantCore;
use rig_msgs::topics::{ACTUATOR, SENSOR};
use rig_msgs::{ActuatorCommand, BrakeCommand, SensorFrame, status};
use rig_node::ipc::{IpcSettings, Receiver, Sender};
use rig_node::process::{Clock, ProcessArgs};
use rig_tick::{LatencyMeter, LatencySummary};

/// One phase's result.
pub struct Phase {
    pub name: &'static str,
    /// Frame to command; a tick without its command counts a full period.
    pub latency: LatencyMeter,
    /// Ticks whose command had not come back by the next tick's deadline.
    pub deadline_misses: u64,
    pub ticks: u64,
}

impl Phase {
    /// The percentiles; all zero for a phase without ticks.
    pub fn summary(&self) -> LatencySummary {
        self.latency.summary().unwrap_or(LatencySummary {
            samples: 0,
            never_arrived: 0,
            p50_us: 0.0,
            p90_us: 0.0,
            p99_us: 0.0,
            p999_us: 0.0,
            max_us: 0.0,
        })
    }

    pub fn report(&self) -> String {
        let s = self.summary();
        format!(
            "{:<10} ticks {:>6}  p50 {:>8.1} us  p90 {:>8.1} us  p99 {:>8.1} us  p99.9 {:>9.1} us  max {:>9.1} us  deadline misses {}",
            self.name,
            self.ticks,
            s.p50_us,
            s.p90_us,
            s.p99_us,
            s.p999_us,
            s.max_us,
            self.deadline_misses
        )
    }
}

/// The echo peer: answers each sensor frame with a command for its tick.
pub fn echo(ipc: &IpcSettings) -> Result<()> {
    let node = ipc.node("bench-echo")?;
    let frames = Receiver::<SensorFrame>::open(&node, SENSOR, 16)?;
    let commands = Sender::<ActuatorCommand>::open(&node, ACTUATOR)?;
    loop {
        frames.wait(Duration::from_millis(100))?;
        while let Some(frame) = frames.try_receive()? {
            if frame.status & status::RUN_COMPLETE != 0 {
                return Ok(());
            }
            commands.send(ActuatorCommand {
                tick: frame.tick,
                time_s: frame.time_s,
                ..ActuatorCommand::default()
            })?;
        }
    }
}

/// Runs one phase against a peer that is already starting.
pub fn drive(
    name: &'static str,
    ipc: &IpcSettings,
    process: &ProcessArgs,
    seconds: f64,
    peer: &mut Child,
) -> Result<Phase> {
    let (config, scenario) = process.load()?;
    let node = ipc.node("bench-plant")?;
    let frames = Sender::<SensorFrame>::open(&node, SENSOR)?;
    let commands = Receiver::<ActuatorCommand>::open(&node, ACTUATOR, 16)?;
    let mut plant = PlantCore::new(&config, &scenario);
    let period = Duration::from_secs_f64(config.sample_period_s());
    let ticks = (seconds / config.sample_period_s()) as u64;
    let mut latency = LatencyMeter::new();
    let mut deadline_misses = 0;

    // Wait until the peer answers before timing anything.
    // The emulator integrates this one warm-up frame too: harmless here.
    let ready_by = Instant::now() + Duration::from_secs(20);
    let warm = plant.sensors();
    loop {
        if let Some(status) = peer.try_wait()? {
            bail!("{name} peer exited before answering: {status}");
        }
        if Instant::now() > ready_by {
            bail!("{name} peer did not answer within 20 s");
        }
        frames.send(warm)?;
        if commands.wait(Duration::from_millis(50))? {
            while commands.try_receive()?.is_some() {}
            break;
        }
    }
    let start = Instant::now() + Duration::from_millis(10);
    let brake = BrakeCommand::default();
    let mut last = ActuatorCommand::default();
    for k in 0..ticks {
        let deadline = start + period * k as u32;
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        }
        let frame = plant.sensors();
        let sent = Instant::now();
        frames.send(frame)?;
        let next_deadline = deadline + period;
        let mut answered = false;
        while !answered {
            let left = next_deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            commands.wait(left)?;
            while let Some(c) = commands.try_receive()? {
                if c.tick == frame.tick {
                    latency.record(sent.elapsed());
                    last = c;
                    answered = true;
                }
            }
        }
        if !answered {
            deadline_misses += 1;
            // Record the miss at the full period so percentiles stay honest.
            latency.record(period);
        }
        plant.advance(&last, &brake);
    }
    let mut done = plant.sensors();
    done.status |= status::RUN_COMPLETE;
    frames.send(done)?;
    Ok(Phase {
        name,
        latency,
        deadline_misses,
        ticks,
    })
}

/// Starts a peer binary with the benchmark's IPC settings.
pub fn spawn(binary: &PathBuf, args: &[String]) -> Result<Child> {
    Command::new(binary)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .with_context(|| format!("starting {}", binary.display()))
}

/// The process arguments of a phase.
pub fn process_args(config: PathBuf, scenario: PathBuf, ipc: &IpcSettings) -> ProcessArgs {
    ProcessArgs {
        config,
        scenario,
        overrides: Vec::new(),
        clock: Clock::Realtime,
        ipc_prefix: ipc.prefix.clone(),
        ipc_root: ipc.root.clone(),
        session_runs: None,
        realtime: Default::default(),
    }
}

/// Removes a phase's iceoryx2 files once its processes are gone.
pub fn clean(ipc: &IpcSettings) {
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with(&ipc.prefix) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    let _ = std::fs::remove_dir_all(&ipc.root);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_phase_reports_the_percentiles_of_its_meter() {
        let mut latency = LatencyMeter::new();
        for us in [1, 2, 3, 4] {
            latency.record(Duration::from_micros(us));
        }
        let phase = Phase {
            name: "baseline",
            latency,
            deadline_misses: 3,
            ticks: 4,
        };
        let report = phase.report();
        assert!(report.starts_with("baseline   ticks      4"), "{report}");
        assert!(report.contains("p50      2.0 us"), "{report}");
        assert!(report.contains("max       4.0 us"), "{report}");
        assert!(report.ends_with("deadline misses 3"), "{report}");
    }

    #[test]
    fn a_phase_without_ticks_reports_zeros() {
        let phase = Phase {
            name: "emulator",
            latency: LatencyMeter::new(),
            deadline_misses: 0,
            ticks: 0,
        };
        assert_eq!(phase.summary().samples, 0);
        assert!(
            phase.report().contains("p99.9       0.0 us"),
            "{}",
            phase.report()
        );
    }
}
