//! What a session keeps beside the supervisor's per-run state: the run
//! asked for and the one going, the runs over, why no more can go, and
//! where the runs' specs are written.

use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;

use anyhow::{Context, Result};
use rig_node::process::ProcessArgs;
use rig_node::session::Corner;

use crate::ctl::{RunEntry, RunState};
use crate::set::ControllerSpec;

/// A run asked for and cleared (its input loaded, its loop through the
/// preflight), waiting for the session loop to take it.
#[derive(Debug, Clone)]
pub struct RunPlan {
    pub id: u16,
    /// The run's arguments: the session's configuration and `--set`, the
    /// run's scenario and `--set`.
    pub process: ProcessArgs,
    /// The run's own `--set`, as written into its spec file.
    pub sets: Vec<String>,
    pub dir: PathBuf,
    pub controller: String,
    /// The preflight that cleared it (at `rig ctl run`).
    pub preflight: crate::preflight::PreflightReport,
    /// The run's `wheel.rolling_radius_m`, for the client's live status.
    pub wheel_radius_m: f64,
    /// The corner the run starts from: `rig ctl run` goes on from the one
    /// the run before left; a campaign's run starts from its scenario's
    /// initial state, so that it equals a separate `rig test`.
    pub corner: Corner,
}

/// The run the session is in.
#[derive(Debug, Clone)]
pub(super) struct CurrentRun {
    pub(super) plan: RunPlan,
}

/// How many runs a set is up for: `rig test`'s one, or a session's many
/// (the [lifecycle](crate::lifecycle)'s `Runs`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Runs {
    /// `rig test`: the set starts with the run's own scenario, and that
    /// run's preflight clears it (`--allow-unstable` as given).
    One { allow_unstable: bool },
    /// `rig up`: the set idles with its idle scenario; each run is cleared
    /// when it is asked for. In rig mode the host must pass `rig doctor`.
    Many,
}

/// What a session keeps beside the supervisor's per-run state.
#[derive(Debug)]
pub struct SessionState {
    pub runs: Runs,
    /// The session's directory: `logs/` of the persistent processes,
    /// `specs/run-N.toml`, `runs/NNN-SCENARIO/` and `runs.jsonl` (a `rig
    /// test`'s: its output directory, its one spec elsewhere).
    pub dir: PathBuf,
    /// The process-set file, named in errors and the preflight.
    pub set_path: PathBuf,
    /// Where the runs' spec files go (`run-N.toml`), read by the persistent
    /// processes (`--session-runs`).
    pub specs: SpecDir,
    pub(super) queue: RunQueue,
    pub(in crate::supervisor) down: bool,
    /// The persistent processes' start, first spawn to all ready, s: set
    /// once they are up (runs can go).
    pub(in crate::supervisor) up_wall_s: Option<f64>,
    /// Why no more runs can go (a persistent process is gone).
    pub(super) broken: Option<String>,
    /// A swap between runs: the controller the next runs start with.
    pub(super) next_controller: Option<(String, ControllerSpec)>,
    history: RunHistory,
}

/// The directory of a session's run specs. A `rig test`'s one spec lives in
/// a directory of its own, not among its outputs; removed with the session.
#[derive(Debug)]
pub struct SpecDir {
    pub path: PathBuf,
    _of_one_run: Option<tempfile::TempDir>,
}

/// The run asked for and the one going.
#[derive(Debug, Default)]
pub(super) struct RunQueue {
    pub(super) current: Option<CurrentRun>,
    pub(super) pending: Option<RunPlan>,
    last_id: u16,
}

/// The runs over: the newest [`RUNS_KEPT`]'s results for `run-result` and
/// index lines (every run's line is in `runs.jsonl`), so that a session's
/// memory stays flat however many runs it makes.
#[derive(Debug, Default)]
struct RunHistory {
    finished: BTreeMap<u16, RunState>,
    index: VecDeque<RunEntry>,
    done: u64,
}

/// How many finished runs a session keeps in memory: far more than a
/// client waits on (`rig ctl run` asks for its own run's result at once).
pub const RUNS_KEPT: usize = 100;

impl SessionState {
    /// A session in `dir`; its runs' specs in `dir/specs` (a session of
    /// one run: in a temporary directory of its own).
    pub fn new(dir: PathBuf, set_path: PathBuf, runs: Runs) -> Result<Self> {
        let specs = match runs {
            Runs::Many => SpecDir {
                path: dir.join("specs"),
                _of_one_run: None,
            },
            Runs::One { .. } => {
                let tmp = tempfile::Builder::new()
                    .prefix("rig-test-specs.")
                    .tempdir()
                    .context("a directory for the run's spec")?;
                SpecDir {
                    path: tmp.path().to_owned(),
                    _of_one_run: Some(tmp),
                }
            }
        };
        std::fs::create_dir_all(&specs.path)
            .with_context(|| format!("creating {}", specs.path.display()))?;
        Ok(SessionState {
            runs,
            dir,
            set_path,
            specs,
            queue: RunQueue::default(),
            down: false,
            up_wall_s: None,
            broken: None,
            next_controller: None,
            history: RunHistory::default(),
        })
    }

    /// The run id control messages carry: the current run's, else the last.
    pub fn run_id(&self) -> u16 {
        self.queue
            .current
            .as_ref()
            .map_or(self.queue.last_id, |c| c.plan.id)
    }

    /// Why a new run cannot go now, if one is going.
    pub fn busy(&self) -> Option<String> {
        self.pending_or_current().map(|plan| {
            format!(
                "run {} ({}) is going; one run at a time: wait for it to end (`rig ctl runs`)",
                plan.id,
                plan.process.scenario.display()
            )
        })
    }

    /// For `rig ctl status`: the run going (or idle) and the runs so far.
    pub fn describe(&self) -> String {
        let now = match (self.pending_or_current(), &self.broken) {
            (Some(plan), _) => format!(
                "run {} ({}) going",
                plan.id,
                plan.process.scenario.display()
            ),
            (None, Some(why)) => format!("stopped: {why}"),
            (None, None) if self.up_wall_s.is_some() => "idle".to_owned(),
            (None, None) => "coming up".to_owned(),
        };
        format!("{now}; {} runs done", self.history.done)
    }

    pub fn broken(&self) -> Option<&str> {
        self.broken.as_deref()
    }

    pub fn in_run(&self) -> bool {
        self.queue.current.is_some()
    }

    pub fn next_id(&self) -> u16 {
        self.queue.last_id + 1
    }

    /// Takes a cleared run: the session loop starts it.
    pub fn queue(&mut self, plan: RunPlan) {
        self.queue.last_id = plan.id;
        self.queue.pending = Some(plan);
    }

    pub fn pending_or_current(&self) -> Option<&RunPlan> {
        self.queue
            .pending
            .as_ref()
            .or(self.queue.current.as_ref().map(|c| &c.plan))
    }

    pub fn finished(&self, id: u16) -> Option<&RunState> {
        self.history.finished.get(&id)
    }

    /// The newest `RUNS_KEPT` runs' index lines, oldest first.
    pub fn index(&self) -> Vec<RunEntry> {
        self.history.index.iter().cloned().collect()
    }

    /// The runs over in this session.
    pub fn runs_done(&self) -> u64 {
        self.history.done
    }

    /// A swap between runs: the controller the next runs start with.
    pub fn choose_controller(&mut self, name: String, spec: ControllerSpec) {
        self.next_controller = Some((name, spec));
    }

    pub fn controller_label(&self, scenario_controller: &str) -> String {
        self.next_controller
            .as_ref()
            .map_or_else(|| scenario_controller.to_owned(), |(n, _)| n.clone())
    }

    pub fn record(&mut self, state: RunState, entry: RunEntry) {
        let history = &mut self.history;
        history.finished.insert(state.id, state);
        history.index.push_back(entry);
        history.done += 1;
        while history.index.len() > RUNS_KEPT {
            if let Some(old) = history.index.pop_front() {
                history.finished.remove(&old.id);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(id: u16) -> (RunState, RunEntry) {
        let dir = PathBuf::from(format!("runs/{id:03}-abs-stop"));
        let state = RunState {
            id,
            dir: dir.clone(),
            done: true,
            exit_code: Some(0),
            text: Some("completed".to_owned()),
            ipc_prefix: "p_".to_owned(),
            ipc_root: "/tmp/r/".to_owned(),
            realtime: false,
            wheel_radius_m: None,
        };
        let entry = RunEntry {
            id,
            scenario: "abs-stop".to_owned(),
            controller: "rule_based".to_owned(),
            started: "2026-12-25T00:00:00Z".to_owned(),
            result: "completed".to_owned(),
            exit_code: 0,
            stopping_distance_m: Some(36.5),
            dir,
        };
        (state, entry)
    }

    #[test]
    fn a_session_holds_only_its_newest_runs_however_many_it_makes_but_counts_them_all() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut session = SessionState::new(dir.path().to_owned(), "set.toml".into(), Runs::Many)
            .expect("session");
        let made = RUNS_KEPT as u16 + 5;
        for id in 1..=made {
            let (state, entry) = run(id);
            session.record(state, entry);
        }
        assert_eq!(session.runs_done(), u64::from(made));
        let index = session.index();
        assert_eq!(index.len(), RUNS_KEPT);
        assert_eq!(index.first().map(|e| e.id), Some(6), "the oldest held");
        assert_eq!(index.last().map(|e| e.id), Some(made));
        assert!(session.finished(5).is_none(), "an old run's result let go");
        assert!(session.finished(made).is_some());
        assert!(session.describe().ends_with(&format!("{made} runs done")));
    }
}
