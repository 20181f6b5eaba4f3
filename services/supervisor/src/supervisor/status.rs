//! `rig ctl` requests: status, stop, reset and swap-abs, each answered from
//! what the supervisor knows, refused with the reason when unsafe.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use rig_msgs::{run_command, slot, trip};

use super::Supervisor;
use super::slots::SwapFailed;
use crate::ctl::{ProcessStatus, Request, Response, StatusReport};

impl Supervisor<'_> {
    /// Answers whatever `rig ctl` clients have sent, without blocking.
    pub(super) fn serve_ctl(&mut self) {
        let Some(mut server) = self.ctl.take() else {
            return;
        };
        if let Err(e) = server.poll(|request| self.handle(request)) {
            tracing::warn!(error = %e, "control socket");
        }
        self.ctl = Some(server);
    }

    fn handle(&mut self, request: Request) -> Response {
        match request {
            Request::Status => Response::with_status("ok", self.status()),
            Request::Iox2Config => {
                Response::ok(crate::ctl::iox2::config_text(&self.request.process.ipc()))
            }
            Request::Run { scenario, out, set } => self.ask_run(scenario, out, set),
            request @ (Request::RunResult { .. } | Request::Runs | Request::Down) => {
                self.handle_session(request)
            }
            Request::SwapAbs {
                controller,
                binary,
                args,
                ..
            } if self.between_runs() => self.swap_between_runs(controller, binary, args),
            Request::Stop if self.between_runs() => {
                Response::refused("stop: no run is going; `rig ctl down` ends the session")
            }
            Request::Stop => {
                self.request_stop(super::StopBy::OPERATOR);
                Response::ok("stopping: the run ends at the next tick")
            }
            Request::Reset => self.reset(),
            Request::SwapAbs {
                controller,
                binary,
                args,
                at_tick,
            } => match self.swap(controller, binary, args, at_tick) {
                Ok(message) => Response::ok(message),
                Err(e) if e.downcast_ref::<SwapFailed>().is_some() => {
                    Response::refused(format!("swap-abs failed: {e:#}"))
                }
                Err(e) => Response::refused(format!("swap-abs refused: {e:#}")),
            },
        }
    }

    /// The latched trip, described, if the watchdog's newest state has one.
    pub(super) fn tripped(&self) -> Option<String> {
        self.link
            .latest_safety
            .filter(|s| s.tripped != 0)
            .map(|s| format!("{} at tick {}", trip::name(s.trip_reason), s.trip_tick))
    }

    fn reset(&mut self) -> Response {
        let Some(trip) = self.tripped() else {
            return Response::refused(
                "reset refused: nothing to reset, the watchdog has not tripped",
            );
        };
        if let Some(who) = &self.health.safe_stop {
            return Response::refused(format!("reset refused: {who} died and the set is stopping"));
        }
        if let Some(p) =
            self.table.procs.iter().find(|p| {
                p.spec.role.code().is_some() && !p.state.alive() && p.restart.due.is_some()
            })
        {
            return Response::refused(format!(
                "reset refused: {} is restarting; try again once it runs",
                p.spec.name
            ));
        }
        match self.send_control(run_command::RESET) {
            Ok(()) => Response::ok(format!(
                "reset requested ({trip}): the watchdog re-checks at the next tick and clears the trip only if every check passes; see `rig ctl status`"
            )),
            Err(e) => Response::refused(format!("reset: {e}")),
        }
    }

    /// `swap-abs`: checks it is safe and what to start, then begins it.
    fn swap(
        &mut self,
        controller: Option<String>,
        binary: Option<PathBuf>,
        args: Vec<String>,
        at_tick: Option<u64>,
    ) -> Result<String> {
        if self.run.started.is_none() {
            bail!("the run has not started");
        }
        if self.run_over() {
            bail!("the run is over");
        }
        if let Some(trip) = self.tripped() {
            bail!("the watchdog has tripped ({trip}); reset first");
        }
        if let Some(who) = &self.health.safe_stop {
            bail!("{who} died and the set is stopping");
        }
        let (label, binary, args) = match (controller, binary) {
            (Some(name), None) => {
                let name = name.replace('-', "_");
                let spec = self.request.set.controllers.get(&name).with_context(|| {
                    let known: Vec<&str> = self
                        .request
                        .set
                        .controllers
                        .keys()
                        .map(String::as_str)
                        .collect();
                    format!("no controller named `{name}`; known: {}", known.join(", "))
                })?;
                (name, spec.binary.clone(), spec.args.clone())
            }
            // Whether it can run is checked when it starts: a swap to a
            // binary that cannot start is on record as failed.
            (None, Some(path)) => (path.display().to_string(), path.display().to_string(), args),
            _ => bail!("give a controller or a binary"),
        };
        self.begin_swap(label, binary, args, at_tick)
    }

    fn status(&self) -> StatusReport {
        let swap = self.slots.swaps.last().map(|r| {
            format!(
                "#{} {} -> slot {}: {:?} ({})",
                r.plan.id, r.plan.controller, r.plan.slot, r.outcome, r.message
            )
        });
        let standby = self.standby_slot();
        StatusReport {
            mode: self.request.set.mode.as_str().to_owned(),
            clock: self.request.process.clock.as_str().to_owned(),
            tick: self.current_tick(),
            tripped: self.tripped(),
            active_brake_slot: Some(self.active_slot()),
            standby_brake_slot: (standby != slot::NONE).then_some(standby),
            swap,
            session: (self.session.runs == super::Runs::Many).then(|| self.session.describe()),
            disk_warning: (self.session.runs == super::Runs::Many)
                .then(|| {
                    crate::room::below_reserve(
                        &self.request.out_dir,
                        self.request.set.disk.reserve_bytes(),
                    )
                })
                .flatten(),
            processes: self
                .table
                .procs
                .iter()
                .map(|p| ProcessStatus {
                    name: p.spec.name.clone(),
                    role: match p.slot {
                        Some(s) => format!("{:?} slot {s}", p.spec.role).to_lowercase(),
                        None => format!("{:?}", p.spec.role).to_lowercase(),
                    },
                    pid: p.pid,
                    state: p.state.as_str().to_owned(),
                    restarts: p.restart.count,
                    tick: p.last_beat.map_or(0, |b| b.tick),
                    tick_rate_hz: p.rate.hz,
                    lost_samples: p.last_beat.map_or(0, |b| b.lost_samples),
                    deadline_misses: p.last_beat.map_or(0, |b| b.deadline_misses),
                    realtime: p
                        .grant
                        .as_ref()
                        .and_then(|g| serde_json::to_value(g.to_string()).ok()),
                })
                .collect(),
        }
    }
}
