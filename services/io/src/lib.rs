//! The hardware I/O process: the rig over SocketCAN in place of the
//! simulated plant. It publishes and subscribes exactly the topics the plant
//! does (it runs the same [`rig_tick::run`] loop), so the rest
//! of the set cannot tell the two apart.
//!
//! The CAN map is `config/rig.dbc` (`--dbc`), loaded at start; a DBC that
//! lacks a signal the rig needs stops the process with exit code 2 naming
//! it. The process resets and starts the CANopen nodes (NMT), walks the
//! drive to Operation Enabled, tares the load cell and brings the plate
//! down onto the corner (a refusal there is exit code 2, naming the drive's
//! state or the load reached), reports READY, and then per tick sends SYNC,
//! publishes the tick's sensor frame and sends the tick's commands as RPDOs;
//! see [`rig::CanRig`] for the cycle, what happens to missing data, and the
//! local fail-safe. At the end it takes the drive down (quick stop, disable
//! voltage) and stops the nodes (NMT stop).
//!
//! `rig-io` opens a SocketCAN interface ([`run`]); [`run_with`] runs on any
//! [`CanBus`]. The rig's nodes simulated on an in-memory bus in the same
//! process (for machines without CAN) are another binary, `rig-io-mem`
//! (`services/io-mem`), so that this one links no test peer.

pub mod rig;

use std::path::PathBuf;
use std::time::Duration;

use rig_can::{BusError, CanBus, DbcError, RigCanMap, SocketCanBus};
use rig_config::RigConfig;
use rig_config::scenario::{Scenario, ScenarioError};
use rig_msgs::role;
use rig_node::process::{Clock, ProcessArgs, StopFlag};
use rig_tick::{OwnerStats, TickOwnerError};

pub use rig::{
    ApproachPlan, ApproachReport, CanRig, CanRigError, CycleSample, Feedback, IoOptions, IoStats,
    LinkCause, TickCounts, cpu_time,
};

/// The window in lockstep: frames of a simulated peer always come, so
/// this only bounds how long a lost frame costs; long enough that a stalled
/// VM does not lose frames (and with them determinism).
pub const LOCKSTEP_WINDOW: Duration = Duration::from_secs(1);

/// The I/O process's arguments: the common ones plus the CAN cycle's (the
/// bus itself is the binary's: `rig-io --can-interface`, or `rig-io-mem`).
#[derive(Debug, Clone, clap::Args)]
pub struct IoArgs {
    #[command(flatten)]
    pub process: ProcessArgs,
    /// The rig's CAN map.
    #[arg(long, default_value = "config/rig.dbc")]
    pub dbc: PathBuf,
    /// How long after SYNC a tick's frames may arrive, us. Default: half
    /// the tick period in realtime, 1 s in lockstep.
    #[arg(long)]
    pub window_us: Option<u64>,
    /// Deceleration of the fail-safe velocity ramp, m/s^2.
    #[arg(long, default_value_t = 10.0)]
    pub fail_safe_decel_m_per_s2: f64,
    /// Ticks a feedback message may be missing in a row before the I/O
    /// process goes to its safe state on its own.
    #[arg(long, default_value_t = 20)]
    pub max_silent_ticks: u32,
    /// How long to wait for the three nodes' boot-up frames, s.
    #[arg(long, default_value_t = 10.0)]
    pub boot_timeout_s: f64,
    /// How long each step of the drive's CiA 402 power state machine
    /// (bring-up, fault reset, shutdown) may take, s.
    #[arg(long, default_value_t = 2.0)]
    pub drive_step_timeout_s: f64,
    /// The plate approach's speed down onto the corner, m/s (it slows to a
    /// fortieth of this over the last fifth of the static load).
    #[arg(long, default_value_t = 0.02)]
    pub approach_speed_m_per_s: f64,
    /// How long the plate approach may take before it is refused, s.
    #[arg(long, default_value_t = 60.0)]
    pub approach_timeout_s: f64,
    /// How far the plate may travel down in the approach before it is
    /// refused, m.
    #[arg(long, default_value_t = 0.2)]
    pub approach_max_travel_m: f64,
    /// Writes the run's CAN statistics (counts, SYNC-to-frame latency, CPU
    /// time per tick) as JSON here at the end, a session's idle ticks'
    /// apart (services/io/README.md, "What it counts").
    #[arg(long)]
    pub stats_json: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum IoError {
    #[error(transparent)]
    Input(#[from] ScenarioError),
    #[error(transparent)]
    Map(#[from] DbcError),
    #[error("invalid argument: {0}")]
    Argument(String),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Rig(#[from] CanRigError),
    #[error(transparent)]
    Owner(#[from] TickOwnerError<CanRigError>),
    #[error("cannot write {path}")]
    Stats {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

impl IoError {
    /// Bad configuration, scenario, DBC or arguments, or a bring-up the
    /// rig refused (the drive stuck in a state, the static load not
    /// reached): exit code 2, before the process reported READY.
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            IoError::Input(_)
                | IoError::Map(_)
                | IoError::Argument(_)
                | IoError::Owner(TickOwnerError::Input(_))
                | IoError::Rig(CanRigError::DriveStuck { .. } | CanRigError::Approach { .. })
        )
    }
}

/// What the run did (a session's last run), and the session's idle ticks.
#[derive(Debug, Clone)]
pub struct IoReport {
    pub owner: OwnerStats,
    pub io: IoStats,
}

impl IoReport {
    /// The run's figures at the top (the tick owner's, its wall time and
    /// CPU time per tick), the bus's under `can` (the idle ticks' under
    /// `can.idle`).
    pub fn to_json(&self) -> serde_json::Value {
        let o = &self.owner;
        serde_json::json!({
            "ticks": o.ticks,
            "deadline_misses": o.deadline_misses,
            "safety_timeouts": o.safety_timeouts,
            "safe_state_at": o.safe_state_at,
            "safe_state_cause": o.safe_state_cause,
            "runs": o.runs,
            "idle_deadline_misses": o.idle_deadline_misses,
            "cpu_us_per_tick": self.io.run.cpu_us_per_tick(),
            "wall_s": self.io.run.wall_s,
            "can": self.io.to_json(),
        })
    }
}

/// The options for a run: the window from the clock unless given.
pub fn options(args: &IoArgs, period_s: f64) -> Result<IoOptions, IoError> {
    let window = match (args.window_us, args.process.clock) {
        (Some(us), _) => Duration::from_micros(us),
        (None, Clock::Lockstep) => LOCKSTEP_WINDOW,
        (None, Clock::Realtime) => Duration::from_secs_f64(0.5 * period_s),
    };
    if !(args.fail_safe_decel_m_per_s2.is_finite() && args.fail_safe_decel_m_per_s2 > 0.0) {
        return Err(IoError::Argument(format!(
            "--fail-safe-decel-m-per-s2 must be positive, not {}",
            args.fail_safe_decel_m_per_s2
        )));
    }
    if !(args.boot_timeout_s.is_finite() && args.boot_timeout_s > 0.0) {
        return Err(IoError::Argument(format!(
            "--boot-timeout-s must be positive, not {}",
            args.boot_timeout_s
        )));
    }
    for (name, v) in [
        ("--drive-step-timeout-s", args.drive_step_timeout_s),
        ("--approach-speed-m-per-s", args.approach_speed_m_per_s),
        ("--approach-timeout-s", args.approach_timeout_s),
        ("--approach-max-travel-m", args.approach_max_travel_m),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(IoError::Argument(format!(
                "{name} must be positive, not {v}"
            )));
        }
    }
    Ok(IoOptions {
        fail_safe_decel_m_per_s2: args.fail_safe_decel_m_per_s2,
        max_silent_ticks: args.max_silent_ticks,
        pace_outside_run: args.process.clock == Clock::Realtime,
        drive_step_timeout: Duration::from_secs_f64(args.drive_step_timeout_s),
        ..IoOptions::new(period_s, window)
    })
}

/// The plate approach for a configuration and the options.
pub fn approach_plan(args: &IoArgs, config: &RigConfig) -> ApproachPlan {
    let g = config.physics.gravity_m_per_s2;
    ApproachPlan {
        plate_weight_n: config.corner.adapter_plate_mass_kg * g,
        static_load_n: config.emulation.sprung_mass_kg * g,
        approach_speed_m_per_s: args.approach_speed_m_per_s,
        creep_speed_m_per_s: args.approach_speed_m_per_s / 40.0,
        tare_cycles: 200,
        // A hundredth of the static load: far above any cell's noise, far
        // below the load the move slows for.
        contact_load_n: 0.01 * config.emulation.sprung_mass_kg * g,
        timeout: Duration::from_secs_f64(args.approach_timeout_s),
        max_travel_m: args.approach_max_travel_m,
    }
}

/// A run's input, loaded and checked before any bus is touched, so that a
/// bad DBC or scenario is reported as such.
#[derive(Debug, Clone)]
pub struct Setup {
    pub config: RigConfig,
    pub scenario: Scenario,
    pub map: RigCanMap,
    pub opts: IoOptions,
}

/// Loads the configuration, the scenario and the CAN map, and the options.
pub fn setup(args: &IoArgs) -> Result<Setup, IoError> {
    let (config, scenario) = args.process.load()?;
    let map = RigCanMap::from_dbc_file(&args.dbc)?;
    let opts = options(args, config.sample_period_s())?;
    Ok(Setup {
        config,
        scenario,
        map,
        opts,
    })
}

/// Runs on the SocketCAN interface `interface`.
pub fn run(args: &IoArgs, interface: &str, stop: &StopFlag) -> Result<IoReport, IoError> {
    let Setup { map, opts, .. } = setup(args)?;
    if interface == "mem" {
        // What `--can-interface mem` used to do is a binary of its own.
        return Err(IoError::Argument(
            "there is no CAN interface `mem`: the rig's nodes simulated on an in-memory \
             bus are the binary rig-io-mem"
                .into(),
        ));
    }
    let bus = SocketCanBus::open(interface)?;
    tracing::info!(interface, dbc = %args.dbc.display(), window = ?opts.window, "CAN up");
    run_with(args, stop, map, opts, bus)
}

/// Runs on any bus (tests use an in-memory one).
pub fn run_with<B: CanBus>(
    args: &IoArgs,
    stop: &StopFlag,
    map: RigCanMap,
    opts: IoOptions,
    bus: B,
) -> Result<IoReport, IoError> {
    let (config, _) = args.process.load()?;
    let plan = approach_plan(args, &config);
    let mut rig = CanRig::new(map, bus, opts);
    rig.boot(Duration::from_secs_f64(args.boot_timeout_s))?;
    // The bring-up, before READY: a refusal ends the process here, the
    // drive where it stayed.
    let step = opts.drive_step_timeout;
    if let Err(e) = rig.enable_drive(step) {
        let _ = rig.shutdown();
        return Err(e.into());
    }
    if let Err(e) = rig.approach(&plan) {
        // Leave the drive off on the way out.
        if let Err(d) = rig.disable_drive(step) {
            tracing::error!(error = %d, "drive not disabled");
        }
        let _ = rig.shutdown();
        return Err(e.into());
    }
    let owner = rig_tick::run(&args.process, stop, "io", role::IO, &mut rig);
    rig.end_ticks();
    // The end: quick stop and disable, checked, then NMT stop.
    if let Err(e) = rig.disable_drive(step) {
        tracing::error!(error = %e, "drive shutdown");
    }
    if let Err(e) = rig.shutdown() {
        tracing::warn!(error = %e, "NMT stop not sent");
    }
    let owner = owner?;
    let report = IoReport {
        owner,
        io: rig.stats(),
    };
    if let Some(path) = &args.stats_json {
        let text = serde_json::to_string_pretty(&report.to_json()).unwrap_or_default();
        std::fs::write(path, text + "\n").map_err(|source| IoError::Stats {
            path: path.clone(),
            source,
        })?;
    }
    Ok(report)
}

/// The line a binary logs at the end of a run.
pub fn log_report(report: &IoReport) {
    let run = &report.io.run;
    tracing::info!(
        ticks = report.owner.ticks,
        degraded_ticks = run.degraded_ticks,
        bus_faults = run.faults.total(),
        late_frames = run.late_frames,
        send_failures = run.send_failures,
        sync_to_frame_p50_us = run.sync_to_frame.map(|l| l.p50_us),
        sync_to_frame_p99_us = run.sync_to_frame.map(|l| l.p99_us),
        cpu_us_per_tick = run.cpu_us_per_tick(),
        idle_ticks = report.io.idle.ticks,
        idle_degraded_ticks = report.io.idle.degraded_ticks,
        "io done"
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        io: IoArgs,
    }

    fn args(extra: &[&str]) -> IoArgs {
        let mut argv = vec!["rig-io"];
        if !extra.contains(&"--scenario") {
            argv.extend_from_slice(&["--scenario", "s.toml"]);
        }
        argv.extend_from_slice(extra);
        Cli::parse_from(argv).io
    }

    #[test]
    fn the_window_is_half_a_period_in_realtime_and_a_second_in_lockstep_unless_given() {
        let rt = options(&args(&["--clock", "realtime"]), 0.001).expect("valid");
        assert_eq!(rt.window, Duration::from_micros(500));
        let ls = options(&args(&[]), 0.001).expect("valid");
        assert_eq!(ls.window, LOCKSTEP_WINDOW);
        let given = options(&args(&["--window-us", "250"]), 0.001).expect("valid");
        assert_eq!(given.window, Duration::from_micros(250));
        assert_eq!(args(&[]).dbc.to_str(), Some("config/rig.dbc"));
    }

    #[test]
    fn a_non_positive_ramp_or_boot_timeout_is_bad_input() {
        let e = options(&args(&["--fail-safe-decel-m-per-s2", "0"]), 0.001).expect_err("bad");
        assert!(
            e.is_bad_input() && e.to_string().contains("fail-safe-decel"),
            "{e}"
        );
        let e = options(&args(&["--boot-timeout-s=-1"]), 0.001).expect_err("bad");
        assert!(e.is_bad_input(), "{e}");
    }

    #[test]
    fn a_dbc_without_a_rig_signal_stops_the_process_as_bad_input_naming_it() {
        let dir = std::env::temp_dir().join(format!("rig-io-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let dbc = dir.join("broken.dbc");
        let text = include_str!("../../../config/rig.dbc").replace("LoadCellForce", "Force");
        std::fs::write(&dbc, text).expect("write");
        let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");
        let scenario = format!("{root}/config/scenarios/abs-stop.toml");
        let config = format!("{root}/config/rig.toml");
        let a = args(&[
            "--scenario",
            &scenario,
            "--config",
            &config,
            "--dbc",
            dbc.to_str().expect("utf-8 path"),
        ]);
        let stop = StopFlag::install().expect("signals");
        // vcan0 need not exist: the DBC is read before the bus is opened.
        let err = run(&a, "vcan0", &stop).expect_err("the DBC lacks LoadCellForce");
        let _ = std::fs::remove_dir_all(&dir);
        assert!(err.is_bad_input(), "{err}");
        assert!(
            err.to_string()
                .contains("DAQ_TPDO1 lacks signal LoadCellForce"),
            "{err}"
        );
    }
}
