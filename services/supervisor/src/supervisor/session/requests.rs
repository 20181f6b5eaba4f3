//! The session's `rig ctl` requests: `run` (checked and queued),
//! `run-result`, `runs`, `down`, and a swap between runs.

use std::path::PathBuf;

use rig_node::process::ProcessArgs;

use super::super::Supervisor;
use super::RunPlan;
use super::state::RUNS_KEPT;
use crate::ctl::{Request, Response, RunState};
use crate::set::ControllerSpec;

impl Supervisor<'_> {
    /// `rig ctl run`: the run's input loaded and its loop through the
    /// preflight, then queued for the session loop; refused with the reason
    /// when it cannot go.
    pub(in crate::supervisor) fn ask_run(
        &mut self,
        scenario: PathBuf,
        out: Option<PathBuf>,
        sets: Vec<String>,
    ) -> Response {
        let session = &self.session;
        if let Some(refused) = one_run_only(session, "run") {
            return refused;
        }
        if session.down {
            return Response::refused("run refused: the session is going down");
        }
        if session.up_wall_s.is_none() {
            return Response {
                not_yet: true,
                ..Response::refused("run refused: the session is coming up")
            };
        }
        if let Some(why) = session.broken() {
            return Response::refused(format!("run refused: {why}"));
        }
        if let Some(busy) = session.busy() {
            return Response::refused(format!("run refused: {busy}"));
        }
        if let Some(trip) = self.tripped() {
            return Response::refused(format!(
                "run refused: the watchdog is tripped ({trip}); `rig ctl trip-reset` first"
            ));
        }
        let plan = match self.plan_run(scenario, out, sets, None) {
            Ok(plan) => plan,
            Err(message) => return bad_input(message),
        };
        let (id, dir) = (plan.id, plan.dir.clone());
        tracing::info!(run = id, scenario = %plan.process.scenario.display(), controller = %plan.controller, dir = %dir.display(), "run queued");
        self.session.queue(plan);
        let state = self.run_state(id, &dir);
        Response {
            run: Some(state),
            ..Response::ok(format!("run {id} starts"))
        }
    }

    /// The next run, planned: the session's arguments with the run's
    /// scenario and `--set`, its input loaded, its loop cleared by the
    /// preflight (unless `cleared` already says how it was: a `rig test`'s
    /// run, cleared with its set), its directory (`out`, else one of the
    /// session's). Err: what is wrong with the input.
    pub fn plan_run(
        &self,
        scenario: PathBuf,
        out: Option<PathBuf>,
        sets: Vec<String>,
        cleared: Option<crate::preflight::PreflightReport>,
    ) -> Result<RunPlan, String> {
        let session = &self.session;
        let base = &self.request.process;
        let mut overrides = base.overrides.clone();
        for raw in &sets {
            let o = rig_config::Override::parse(raw).map_err(|e| format!("--set {raw}: {e}"))?;
            overrides.push(o);
        }
        let process = ProcessArgs {
            config: base.config.clone(),
            scenario,
            overrides,
            clock: base.clock,
            ipc_prefix: base.ipc_prefix.clone(),
            ipc_root: base.ipc_root.clone(),
            session_runs: None,
            realtime: Default::default(),
        };
        let (config, loaded) = process.load().map_err(|e| e.to_string())?;
        let cleared_here = cleared.is_none();
        let preflight = match cleared {
            Some(report) => report,
            None => crate::preflight::clear(
                &config,
                &loaded,
                &process,
                &self.request.set,
                &session.set_path,
                false,
            )
            .map_err(|refused| refused.to_string())?
            .report()
            .clone(),
        };
        let id = session.next_id();
        let stem = process
            .scenario
            .file_stem()
            .map_or_else(|| "run".into(), |s| s.to_string_lossy().into_owned());
        let dir = out.unwrap_or_else(|| session.dir.join("runs").join(format!("{id:03}-{stem}")));
        crate::run_record::refuse_unrecovered(&dir).map_err(|e| e.to_string())?;
        // A `rig test`'s run was checked with its set (`lifecycle::prepare`).
        if cleared_here {
            crate::room::check(&dir, &config, &loaded, &self.request.set)
                .map_err(|e| format!("{e:#}"))?;
        }
        Ok(RunPlan {
            id,
            controller: session.controller_label(loaded.controller.as_str()),
            wheel_radius_m: config.wheel.rolling_radius_m,
            process,
            sets,
            dir,
            preflight,
            corner: rig_node::session::Corner::Carried,
        })
    }

    /// Why the session can run no more tests (a persistent process is
    /// gone), if it cannot.
    pub fn broken(&self) -> Option<&str> {
        self.session.broken()
    }

    /// Queues a planned run (`rig test`'s one): [`Supervisor::run_one`]
    /// takes it.
    pub fn queue(&mut self, plan: RunPlan) {
        self.session.queue(plan);
    }

    /// A run going on, as `run-result` answers it.
    fn run_state(&self, id: u16, dir: &std::path::Path) -> RunState {
        RunState {
            id,
            dir: dir.to_owned(),
            done: false,
            exit_code: None,
            text: None,
            ipc_prefix: self.request.process.ipc_prefix.clone(),
            ipc_root: self.request.process.ipc_root.clone(),
            realtime: self.request.process.clock == rig_node::process::Clock::Realtime,
            wheel_radius_m: self
                .session
                .pending_or_current()
                .filter(|p| p.id == id)
                .map(|p| p.wheel_radius_m),
        }
    }

    /// `rig ctl run-result`, `runs`, `down`, and a swap between runs.
    pub(in crate::supervisor) fn handle_session(&mut self, request: Request) -> Response {
        let session = &self.session;
        if let Some(refused) = one_run_only(session, request.name()) {
            return refused;
        }
        match request {
            Request::RunResult { run } => {
                if let Some(plan) = session.pending_or_current().filter(|p| p.id == run) {
                    let state = self.run_state(run, &plan.dir);
                    return Response {
                        run: Some(state),
                        ..Response::ok(format!("run {run} is going"))
                    };
                }
                match session.finished(run) {
                    Some(state) => Response {
                        run: Some(state.clone()),
                        ..Response::ok(format!("run {run} is over"))
                    },
                    None if u64::from(run) <= session.runs_done() => Response::refused(format!(
                        "run {run} is over and no longer held (the newest {RUNS_KEPT} are): its line is in the session's runs.jsonl"
                    )),
                    None => Response::refused(format!("no run {run} in this session")),
                }
            }
            Request::Runs => {
                let runs = session.index();
                let message = if session.runs_done() > runs.len() as u64 {
                    format!(
                        "{} runs, the newest {} listed (every one in the session's runs.jsonl)",
                        session.runs_done(),
                        runs.len()
                    )
                } else {
                    format!("{} runs", runs.len())
                };
                Response {
                    runs,
                    ..Response::ok(message)
                }
            }
            Request::Down => {
                let going = session.in_run();
                self.session.down = true;
                Response::ok(if going {
                    "going down: the run going is stopped first"
                } else {
                    "going down"
                })
            }
            other => Response::refused(format!("{}: not a session command", other.name())),
        }
    }

    /// `swap-abs --controller NAME` between runs: the next runs start with
    /// it (between runs no controller process runs; during a run a swap is
    /// a hot swap).
    pub(in crate::supervisor) fn swap_between_runs(
        &mut self,
        controller: Option<String>,
        binary: Option<PathBuf>,
        args: Vec<String>,
    ) -> Response {
        let (name, spec) = match (controller, binary) {
            (Some(name), None) => match self.request.set.controllers.get(&name) {
                Some(spec) => (name, spec.clone()),
                None => {
                    let known: Vec<&str> = self
                        .request
                        .set
                        .controllers
                        .keys()
                        .map(String::as_str)
                        .collect();
                    return Response::refused(format!(
                        "swap-abs refused: the set names no controller {name} (it has: {})",
                        known.join(", ")
                    ));
                }
            },
            (None, Some(binary)) => (
                binary.display().to_string(),
                ControllerSpec {
                    binary: binary.display().to_string(),
                    args,
                },
            ),
            _ => return Response::refused("swap-abs needs a controller or a binary"),
        };
        if let Err(problem) = crate::binaries::check(&self.request.launcher, &spec.binary) {
            return Response::refused(format!("swap-abs refused: {}: {problem}", spec.binary));
        }
        let message = format!(
            "between runs: the next runs start with controller {name} (a swap during a run is a hot swap)"
        );
        self.session.choose_controller(name, spec);
        Response::ok(message)
    }

    /// Whether this supervisor runs a session and is between runs.
    pub(in crate::supervisor) fn between_runs(&self) -> bool {
        self.session.runs == super::Runs::Many && !self.session.in_run()
    }
}

/// A session's request to a `rig test`'s supervisor: refused.
fn one_run_only(session: &super::SessionState, what: &str) -> Option<Response> {
    (session.runs != super::Runs::Many).then(|| {
        Response::refused(format!(
            "{what}: this supervisor runs one `rig test`, not a session (`rig up`)"
        ))
    })
}

/// A run refused on its input: `rig ctl run` exits 2, as `rig test` does.
fn bad_input(message: String) -> Response {
    Response {
        run: Some(RunState {
            id: 0,
            dir: PathBuf::new(),
            done: true,
            exit_code: Some(2),
            text: None,
            ipc_prefix: String::new(),
            ipc_root: String::new(),
            realtime: false,
            wheel_radius_m: None,
        }),
        ..Response::refused(format!("run refused (bad input): {message}"))
    }
}
