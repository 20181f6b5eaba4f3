//! Set runs through the [run lifecycle](rig_supervisor::lifecycle): each
//! worker brings up a session on an iceoryx2 prefix, root and control
//! socket of its own (so parallel workers, and shards on one machine, never
//! meet), runs its share of the runs in it one after another, each from its
//! scenario's initial state (`corner = "reset"`, so that it equals a
//! separate `rig test` bit for bit), and brings it down. A session that
//! broke (a persistent process gone) is replaced by a new one for the next
//! run. A set a session of many runs cannot run on gets a session of one
//! run per run, as `rig test` makes it.
//!
//! The supervisor's log lines go to the run's `supervisor.log` (those of
//! a session's start and end to the session's, `sessions/<name>/`); its
//! processes' logs are in the run's `logs/` (the persistent processes' in
//! the session's).

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::time::Instant;

use rig_node::process::{Clock, ProcessArgs, StopFlag};
use rig_node::session::Corner;
use rig_supervisor::lifecycle::{self, PrepareFailed, Prepared, Runs, SetPlan};
use rig_supervisor::rig_test::{Collect, SafeStateEntry};
use rig_supervisor::supervisor::{RunFailed, StopBy, Supervisor};
use rig_supervisor::{TestRequest, TestSummary, ctl_socket_for};

use crate::execute::{Execution, Made};
use crate::metrics;
use crate::plan::{Plan, PlannedRun};

/// Where the sessions' iceoryx2 roots are made: short, for the control
/// socket's path (Unix sockets end at ~108 bytes).
pub const IPC_ROOTS: &str = "/dev/shm/rigstack-campaign";

/// Where a campaign directory keeps its sessions' own files.
pub const SESSIONS_DIR: &str = "sessions";

/// What stops one worker's run: the campaign's signal passed on, or the
/// run's time out. Its own flag: a run's stop lowers it
/// ([`StopFlag::take`]), which must not lower another worker's.
#[derive(Debug)]
pub struct WorkerStop {
    pub flag: StopFlag,
    /// When the run going must end, ms after [`Watcher::epoch`]; 0: none.
    deadline_ms: AtomicU64,
    timed_out: AtomicBool,
}

/// The campaign's signal passed on to each worker, and the runs' time outs.
pub struct Watcher {
    epoch: Instant,
    /// Raised once the campaign is stopped: no more runs start.
    pub stopping: AtomicBool,
    pub workers: Vec<WorkerStop>,
}

impl Watcher {
    pub fn new(workers: usize) -> Self {
        Watcher {
            epoch: Instant::now(),
            stopping: AtomicBool::new(false),
            workers: (0..workers)
                .map(|_| WorkerStop {
                    flag: StopFlag::never(),
                    deadline_ms: AtomicU64::new(0),
                    timed_out: AtomicBool::new(false),
                })
                .collect(),
        }
    }

    pub fn stopping(&self) -> bool {
        self.stopping.load(Ordering::Relaxed)
    }

    /// Once: each signal of the campaign's raises every worker's flag (a
    /// second Ctrl-C is a second signal to each run), and a run past its
    /// deadline is stopped. Returns the signal, if one came.
    pub fn check(&self, campaign: &StopFlag) -> Option<i32> {
        let signal = campaign.signal();
        if let Some(signal) = signal {
            campaign.take();
            self.stopping.store(true, Ordering::Relaxed);
            for w in &self.workers {
                w.flag.raise(signal);
            }
        }
        let now_ms = self.now_ms();
        for w in &self.workers {
            let deadline = w.deadline_ms.load(Ordering::Relaxed);
            if deadline != 0 && now_ms > deadline && !w.timed_out.swap(true, Ordering::Relaxed) {
                w.flag.raise(signal_hook::consts::SIGALRM);
            }
        }
        signal
    }

    fn now_ms(&self) -> u64 {
        u64::try_from(self.epoch.elapsed().as_millis()).unwrap_or(u64::MAX)
    }
}

/// One worker's side of the set runs.
pub struct Worker<'a> {
    pub plan: &'a Plan,
    pub dir: &'a Path,
    pub execution: &'a Execution,
    pub watcher: &'a Watcher,
    pub index: usize,
    /// Numbers the campaign's sessions (their prefixes and roots).
    pub sessions: &'a AtomicUsize,
    /// Whether the set takes a session of many runs.
    pub many: bool,
}

/// A session's names: prefix, root, directory. Unique among live processes
/// on this machine.
struct Names {
    name: String,
    root: PathBuf,
    dir: PathBuf,
}

impl Worker<'_> {
    fn stop(&self) -> &WorkerStop {
        &self.watcher.workers[self.index]
    }

    /// Runs what `next` gives until it gives none or the campaign stops;
    /// `done` gets each run's outcome and wall time.
    pub fn run_all<'r>(
        &self,
        mut next: impl FnMut() -> Option<&'r PlannedRun>,
        mut done: impl FnMut(&'r PlannedRun, Made, f64),
    ) {
        let mut pending = None;
        while !self.watcher.stopping() {
            let Some(first) = pending.take().or_else(&mut next) else {
                break;
            };
            let names = self.names();
            if let Err(e) = std::fs::create_dir_all(&names.root) {
                let why = format!("cannot create {}: {e}", names.root.display());
                done(first, Made::Failed(why), 0.0);
                continue;
            }
            if self.many {
                pending = self.session(&names, first, &mut next, &mut done);
            } else {
                let started = Instant::now();
                let made = self.alone(&names, first);
                done(first, made, started.elapsed().as_secs_f64());
            }
            // (IPC_ROOTS itself stays: another worker may be making its
            // root in it.)
            let _ = std::fs::remove_dir_all(&names.root);
        }
    }

    fn names(&self) -> Names {
        let n = self.sessions.fetch_add(1, Ordering::Relaxed);
        let name = format!("rc{}x{n}", std::process::id());
        Names {
            root: Path::new(IPC_ROOTS).join(&name),
            dir: self.dir.join(SESSIONS_DIR).join(&name),
            name,
        }
    }

    fn process_args(&self, names: &Names, scenario: PathBuf) -> Result<ProcessArgs, String> {
        let overrides = self
            .plan
            .overrides
            .iter()
            .map(|o| rig_config::Override::parse(o).map_err(|e| format!("--set {o}: {e}")))
            .collect::<Result<_, _>>()?;
        Ok(ProcessArgs {
            config: self.plan.config.clone(),
            scenario,
            overrides,
            clock: Clock::Lockstep,
            ipc_prefix: format!("{}_", names.name),
            ipc_root: format!("{}/", names.root.display()),
            session_runs: None,
            realtime: Default::default(),
        })
    }

    /// A session: up with `first`'s scenario, `first` and whatever `next`
    /// gives run in it, down. Returns a run it could not take (the session
    /// broke), for the next session.
    fn session<'r>(
        &self,
        names: &Names,
        first: &'r PlannedRun,
        next: &mut impl FnMut() -> Option<&'r PlannedRun>,
        done: &mut impl FnMut(&'r PlannedRun, Made, f64),
    ) -> Option<&'r PlannedRun> {
        let started = Instant::now();
        let log = names.dir.join("supervisor.log");
        let prepared = match logged(&log, || self.prepare(names, first)) {
            Ok(prepared) => prepared,
            Err(why) => {
                done(first, self.failed_or_stopped(why), secs(started));
                return None;
            }
        };
        let up = logged(&log, || prepared.up(&self.stop().flag));
        let mut supervisor = match up {
            Ok(supervisor) => supervisor,
            Err(RunFailed { error, .. }) => {
                done(
                    first,
                    self.failed_or_stopped(refusal(&error)),
                    secs(started),
                );
                return None;
            }
        };
        let collect = Collect::of(&prepared, names.dir.join("logs"));
        let mut run = Some(first);
        let mut ran = 0;
        let mut left = None;
        while let Some(r) = run {
            if let Some(why) = supervisor.broken() {
                if ran > 0 {
                    left = Some(r);
                } else {
                    done(r, Made::Failed(why.to_owned()), secs(started));
                }
                break;
            }
            let started = Instant::now();
            let run_log = self.dir.join(r.dir()).join("supervisor.log");
            let (made, left_clean) = logged(&run_log, || {
                self.run_in(&mut supervisor, &collect, &prepared, r)
            });
            done(r, made, secs(started));
            ran += 1;
            // A run that left the set in its safe state (a trip latched, a
            // safe stop) or failed: the next run gets a fresh session, as a
            // separate `rig test` would start it. (A stop's safe state, a
            // time out's, is left by the next run's start.)
            if self.watcher.stopping() || !left_clean {
                break;
            }
            run = next();
        }
        let down = logged(&log, || supervisor.down());
        if let Err(e) = down.result {
            tracing::warn!(session = %names.dir.display(), error = %format!("{e:#}"), "session down");
        }
        left
    }

    /// The lifecycle's first step for a session of many runs.
    fn prepare(&self, names: &Names, first: &PlannedRun) -> Result<Prepared, String> {
        let process = self.process_args(names, self.scenario(first))?;
        let ctl_socket = ctl_socket_for(&process.ipc());
        lifecycle::prepare(SetPlan {
            process,
            processes: self.plan.processes.clone(),
            launcher: self.execution.launcher.clone(),
            dir: names.dir.clone(),
            ctl_socket,
            runs: Runs::Many,
        })
        .map_err(|PrepareFailed { error, .. }| refusal(&error))
    }

    fn scenario(&self, run: &PlannedRun) -> PathBuf {
        self.dir.join(run.dir()).join("scenario.toml")
    }

    /// One run in the session, from its scenario's initial state, collected
    /// into its directory.
    fn run_in(
        &self,
        supervisor: &mut Supervisor<'_>,
        collect: &Collect,
        prepared: &Prepared,
        run: &PlannedRun,
    ) -> (Made, bool) {
        let run_dir = self.dir.join(run.dir());
        let mut plan = match supervisor.plan_run(
            self.scenario(run),
            Some(run_dir.clone()),
            Vec::new(),
            None,
        ) {
            Ok(plan) => plan,
            Err(message) => return (Made::Failed(format!("exit 2: {message}")), true),
        };
        plan.corner = Corner::Reset;
        let request = TestRequest {
            process: plan.process.clone(),
            out_dir: run_dir,
            launcher: self.execution.launcher.clone(),
            processes: self.plan.processes.clone(),
            ctl_socket: prepared.request.ctl_socket.clone(),
            allow_unstable: false,
        };
        let mut left_clean = false;
        let made = self.timed(|stop| {
            let ended = supervisor.run_one(plan, stop);
            let summary = collect.run(&request, ended, &|| false);
            left_clean = summary.as_ref().is_ok_and(|s| {
                s.safety_trip.is_none()
                    && s.safe_stop.is_none()
                    && s.safe_state.as_ref().is_none_or(SafeStateEntry::is_stop)
            });
            summary
        });
        (made, left_clean)
    }

    /// A run of a set no session of many runs takes: `rig test`'s session
    /// of one run.
    fn alone(&self, names: &Names, run: &PlannedRun) -> Made {
        let run_dir = self.dir.join(run.dir());
        let process = match self.process_args(names, self.scenario(run)) {
            Ok(process) => process,
            Err(why) => return Made::Failed(format!("exit 2: {why}")),
        };
        let request = TestRequest {
            ctl_socket: ctl_socket_for(&process.ipc()),
            process,
            out_dir: run_dir.clone(),
            launcher: self.execution.launcher.clone(),
            processes: self.plan.processes.clone(),
            allow_unstable: false,
        };
        logged(&run_dir.join("supervisor.log"), || {
            self.timed(|stop| rig_supervisor::run_test(&request, stop))
        })
    }

    /// `run` under the run's time out; what it gave, judged: a run the
    /// campaign's signal stopped was not made.
    fn timed(&self, run: impl FnOnce(&StopFlag) -> anyhow::Result<TestSummary>) -> Made {
        let stop = self.stop();
        let timeout_ms = u64::try_from(self.execution.run_timeout.as_millis()).unwrap_or(u64::MAX);
        stop.timed_out.store(false, Ordering::Relaxed);
        stop.deadline_ms.store(
            self.watcher.now_ms().saturating_add(timeout_ms).max(1),
            Ordering::Relaxed,
        );
        let summary = run(&stop.flag);
        stop.deadline_ms.store(0, Ordering::Relaxed);
        let timed_out = stop.timed_out.load(Ordering::Relaxed);
        // A time out's stop, if the run ended before it was seen.
        if timed_out {
            stop.flag.take();
        }
        match summary {
            Ok(summary) => match summary.stopped_by {
                Some(s) if timed_out => Made::Failed(format!(
                    "took longer than {:.0} s and was stopped at tick {}",
                    self.execution.run_timeout.as_secs_f64(),
                    s.tick
                )),
                Some(s) if s.by != StopBy::OPERATOR && self.watcher.stopping() => {
                    Made::Stopped(format!("stopped by {} at tick {}", s.by, s.tick))
                }
                _ => Made::Ran(metrics::of_test(&summary)),
            },
            Err(error) => self.failed_or_stopped(refusal(&error)),
        }
    }

    /// A run that failed: not made if the campaign was stopped meanwhile
    /// (its failure is likely the stop's).
    fn failed_or_stopped(&self, why: String) -> Made {
        if self.watcher.stopping() {
            Made::Stopped(why)
        } else {
            Made::Failed(why)
        }
    }
}

/// An error of the lifecycle as a run's: with `rig test`'s exit code for
/// it ([`exit_code_of`](rig_supervisor::lifecycle::exit_code_of)).
fn refusal(error: &anyhow::Error) -> String {
    let code = rig_supervisor::lifecycle::exit_code_of(error);
    format!("exit {code}: {error:#}")
}

fn secs(since: Instant) -> f64 {
    since.elapsed().as_secs_f64()
}

/// `f` with this thread's log lines in `path` (appended; `RUST_LOG`, else
/// `info`); where it cannot be written, where they would go otherwise.
fn logged<T>(path: &Path, f: impl FnOnce() -> T) -> T {
    let file = path
        .parent()
        .map_or(Ok(()), std::fs::create_dir_all)
        .and_then(|()| {
            std::fs::File::options()
                .create(true)
                .append(true)
                .open(path)
        });
    let Ok(file) = file else {
        return f();
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let subscriber = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(false)
        .with_writer(Mutex::new(file))
        .finish();
    tracing::subscriber::with_default(subscriber, f)
}
