//! The supervisor: starts a process set in dependency order, waits for each
//! to be ready, runs the test, watches every process (child exit and
//! iceoryx2 dead-node detection, polled every [`POLL`]), applies each one's
//! death policy, hot-swaps the ABS controller on the operator's command,
//! and serves `rig ctl` on a Unix socket.
//!
//! Death policies: restart (logger, braking controller), with backoff and at
//! most `max_restarts` per window; safe stop (emulator, plant or I/O,
//! watchdog): SAFE_STOP to the tick owner, which holds the actuator,
//! releases the brake, records one tick of it and ends the run.
//!
//! Hot swap: the new controller process starts in the free slot, in shadow:
//! it computes on the same frames and publishes on its own slot while its
//! output is compared with the active one's. After [`SHADOW_TICKS`] compared
//! ticks the supervisor picks the switch tick (realtime: the requested one,
//! or [`SWITCH_LEAD_TICKS`] ahead of the newest; lockstep: the requested
//! one, the ticks held for the swap so that it is in time however slow the
//! machine, [`swap`]'s `hold`) and publishes a `BrakeSelect`; the watchdog's arbiter switches at that tick boundary and
//! publishes its decision (applied, active and standby slot, the selection
//! in effect, what changed) in every `SafetyState`. The previous controller
//! stays running as the standby: if the new one misses its deadline, the
//! watchdog falls back to it at that same tick, and the supervisor then
//! retires the failed process. The supervisor reads all of this from the
//! watchdog's state; it keeps no slot state of its own.
//!
//! Sessions (`session`): the set stays up across runs; one run of it is
//! `session::run`, the queue and the index of runs `session::state`. A
//! `rig test` is a session of one run (`crate::lifecycle`).
//!
//! Hangs are detected like deaths (`hangs`): a process that stops beating
//! while the set waits on it is hung, with a per-process limit from the
//! set; a hung tick owner gets SAFE_STOP, any other hung process is killed
//! and its death policy applies.
//!
//! A standby (a set's `standby = true` braking controller) runs from the
//! start in slot 1: the first `BrakeSelect` names it, so the watchdog falls
//! back to it at the tick the active controller misses its deadline. The
//! failed controller is restarted by its policy and, once it runs, becomes
//! the new standby.
//!
//! The parts: `spawn` (commands, starting, readiness, real-time checks),
//! `deaths` (detection, restart window, safe stop), `hangs` (heartbeat
//! hangs), `swap` (the swap
//! state machine, pure), `slots` (the supervisor's side of the brake-slot
//! conversation), `status` (`rig ctl` requests), `run` (the supervise
//! loop and shutdown).

mod deaths;
mod hangs;
mod health;
mod link;
mod restart;
mod run;
pub mod session;
mod slots;
mod spawn;
mod status;
pub mod swap;
mod table;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result};
use rig_msgs::{Heartbeat, RunResult, SafetyState};
use rig_node::ipc::IpcSettings;
use rig_node::namespace::IpcNamespace;
use rig_node::process::{ProcessArgs, StopFlag};
use rig_rt::{ProcessGrant, RealtimeRequest};
use serde::Serialize;

use crate::ctl::CtlServer;
use crate::set::{ProcessSet, Role};

pub use deaths::{DISK_FULL_ACTION, DeathRecord};
pub use hangs::OWNER_HANG_GRACE;
pub use restart::{RestartDecision, RestartWindow};
pub use session::{Down, RunStop, Runs, StopBy};
pub use spawn::ProcState;
pub use swap::{JOIN_LEAD_TICKS, SHADOW_TICKS, SWITCH_LEAD_TICKS, SwapOutcome, SwapRecord};

/// How often the supervisor looks at its children, the dead-node list, the
/// control socket and the set's topics. A death is seen within this (plus
/// the time one look takes), well inside the 10 ms the rig asks for.
pub const POLL: Duration = Duration::from_millis(2);

/// How often the supervisor lists iceoryx2's dead nodes. A child's death
/// is seen at the next [`POLL`] from its exit status; the list (a directory
/// walk, ~40 system calls) catches a node whose process is not a child that
/// exited, still inside the rig's 10 ms. At every poll it would cost a
/// lockstep set a tenth of its speed.
pub const DEAD_NODE_SCAN: Duration = Duration::from_millis(8);
/// How long each process may take to report ready.
pub const READY_TIMEOUT: Duration = Duration::from_secs(20);
/// How long processes get to exit after the run before they are killed.
pub const EXIT_TIMEOUT: Duration = Duration::from_secs(10);

#[derive(Debug, Clone)]
pub struct SuperviseRequest {
    pub process: ProcessArgs,
    pub out_dir: PathBuf,
    /// The `rig` executable: a set's binaries are looked up beside it.
    pub launcher: PathBuf,
    pub set: ProcessSet,
    /// Where `rig ctl` finds this supervisor.
    pub ctl_socket: PathBuf,
    /// The stability preflight's clearance for this run: no set starts
    /// without one ([`crate::preflight::clear`]).
    pub preflight: crate::preflight::Cleared,
}

/// The default control socket of a set: in its iceoryx2 root, named by its
/// prefix, so parallel sets never meet.
pub fn default_ctl_socket(ipc: &IpcSettings) -> PathBuf {
    Path::new(&ipc.root).join(format!("{}ctl.sock", ipc.prefix))
}

/// What the supervisor knows at the end of a run.
#[derive(Debug, Default)]
pub struct SupervisorReport {
    pub processes: BTreeMap<String, ProcessReport>,
    pub deaths: Vec<DeathRecord>,
    pub swaps: Vec<SwapRecord>,
    /// The critical process whose death stopped the run.
    pub safe_stop: Option<String>,
    /// Why: `died` or `hung`.
    pub safe_stop_cause: Option<String>,
    pub logger_parts: Vec<PathBuf>,
    pub last_beats: BTreeMap<u8, Heartbeat>,
    pub run_wall_s: Option<f64>,
    /// The run's processes' start until they were ready, s.
    pub start_wall_s: Option<f64>,
    /// The persistent processes' start until they were ready, s.
    pub up_wall_s: f64,
    /// Who stopped the run before its end, and at which tick.
    pub stopped_by: Option<RunStop>,
    /// What was cleaned up of earlier runs on the prefix before this one.
    pub cleaned_at_start: Option<String>,
    /// The watchdog's newest state: its latched trip reaches the summary
    /// also when the recording ended first (a full disk) or there is none.
    pub last_safety: Option<SafetyState>,
    /// The tick owner's own view of the run (its ticks, stop and safe
    /// state), sent at the run's end: the summary's results when the
    /// recording is short. None when the owner did not reach its end.
    pub owner_result: Option<RunResult>,
}

/// A run that failed, with what the supervisor knew when it did: the
/// summary still says who died and the recording is still merged.
#[derive(Debug, thiserror::Error)]
#[error("{error:#}")]
pub struct RunFailed {
    pub error: anyhow::Error,
    pub report: Box<SupervisorReport>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ProcessReport {
    pub role: Role,
    pub pid: Option<u32>,
    pub exit: String,
    pub restarts: u32,
    pub realtime_requested: RealtimeRequest,
    pub realtime_granted: Option<ProcessGrant>,
    pub realtime_problems: Vec<String>,
}

/// The supervisor, in parts that each own their state: the set's topics
/// (`link::Link`), its processes (`table::ProcessTable`), what their
/// deaths and hangs led to (`health::Health`), the brake slots and swaps
/// (`slots::Slots`), the run going (`run::RunState`) and the session
/// ([`session::SessionState`]). The methods that need more than one part
/// are the supervisor's, one file per concern.
pub struct Supervisor<'a> {
    request: &'a SuperviseRequest,
    link: link::Link,
    table: table::ProcessTable,
    health: health::Health,
    slots: slots::Slots,
    run: run::RunState,
    session: session::SessionState,
    ctl: Option<CtlServer>,
    /// What was cleaned up of earlier runs on the prefix before this one.
    cleaned_at_start: Option<String>,
    /// The prefix's lock; last, so that it goes after the node and ports.
    namespace: Option<IpcNamespace>,
}

impl<'a> Supervisor<'a> {
    /// The supervisor of a set about to come up ([`Supervisor::up`]): the
    /// prefix claimed, the control socket bound, the set's topics open.
    fn new(request: &'a SuperviseRequest, set_path: PathBuf, runs: Runs) -> Result<Self> {
        // Before anything: the preflight must have cleared this very run.
        anyhow::ensure!(
            request.preflight.covers(&request.process),
            "the preflight cleared another run than this one ({:?})",
            request.process.to_args()
        );
        let settings = request.process.ipc();
        // The prefix first, before anything of it is touched: a live run on
        // it refuses this one here, with nothing deleted; a dead one's
        // leftovers are cleaned and named.
        let claim = IpcNamespace::claim(&settings)?;
        let mut cleaned_at_start = Vec::new();
        if let Some(stale) = &claim.stale_run {
            tracing::warn!("{stale}");
            cleaned_at_start.push(stale.to_string());
        }
        if claim.dead_nodes > 0 {
            tracing::warn!(
                cleaned = claim.dead_nodes,
                "removed iceoryx2 resources of dead processes from an earlier run"
            );
            cleaned_at_start.push(format!(
                "removed {} dead iceoryx2 nodes of an earlier run",
                claim.dead_nodes
            ));
        }
        // Dropped on any error below, after what iceoryx2 made here: that
        // removes it, and the lock.
        let namespace = claim.namespace;
        if !request.set.supervisor_realtime.is_empty() {
            let enforcement = request.set.mode.enforcement();
            // Before any child: they would inherit a FIFO policy; each sets
            // its own anyway.
            rig_rt::apply_and_check(&request.set.supervisor_realtime, enforcement)
                .context("the supervisor's real-time settings")?;
            if let Some(priority) = request.set.supervisor_realtime.sched_fifo_priority {
                spawn::reset_policy_on_fork(priority)?;
            }
        }
        // What the operator's paths can fail comes before iceoryx2 makes
        // anything.
        let logs = request.out_dir.join("logs");
        std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
        let session = session::SessionState::new(request.out_dir.clone(), set_path, runs)?;
        let ctl = Some(CtlServer::bind(&request.ctl_socket).context("control socket")?);
        tracing::info!(socket = %request.ctl_socket.display(), "rig ctl listens");
        let link = link::Link::open(settings)?;
        Ok(Supervisor {
            request,
            link,
            table: table::ProcessTable::new(logs),
            health: health::Health::new(),
            slots: slots::Slots::default(),
            run: run::RunState::default(),
            session,
            ctl,
            cleaned_at_start: (!cleaned_at_start.is_empty()).then(|| cleaned_at_start.join("; ")),
            namespace: Some(namespace),
        })
    }

    /// Step 2 of the [lifecycle](crate::lifecycle): the prefix claimed, the
    /// control socket bound, the persistent processes started (each once
    /// those it starts after are ready) and ready. On failure what started
    /// is stopped, the prefix released, and the report says what was known.
    pub fn up(
        request: &'a SuperviseRequest,
        set_path: PathBuf,
        runs: Runs,
        stop: &StopFlag,
    ) -> Result<Self, RunFailed> {
        let mut supervisor =
            Supervisor::new(request, set_path, runs).map_err(|error| RunFailed {
                error,
                report: Box::default(),
            })?;
        match supervisor.start_persistent(stop) {
            Ok(()) => Ok(supervisor),
            Err(error) => {
                let report = supervisor.take_down();
                Err(RunFailed {
                    error,
                    report: Box::new(report),
                })
            }
        }
    }

    /// The control socket this supervisor serves.
    pub fn ctl_socket(&self) -> &Path {
        &self.request.ctl_socket
    }

    /// The watchdog's newest tick; in a run (and all through a `rig test`)
    /// a run tick: the idle ticks before its START count as 0.
    fn current_tick(&self) -> u64 {
        let tick = self.link.current_tick();
        let of_a_run = self.session.in_run() || self.session.runs != Runs::Many;
        if of_a_run && rig_msgs::is_idle_tick(tick) {
            0
        } else {
            tick
        }
    }
}
