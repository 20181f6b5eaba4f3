//! One replay from the request to its outputs: read and plan, resolve the
//! inputs, replay each segment through its own controller process on the
//! replay's own iceoryx2 prefix, compare, write.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rig_msgs::SensorFrame;
use rig_node::ipc::IpcSettings;
use rig_node::namespace::IpcNamespace;
use rig_node::process::StopFlag;
use rig_recording::Recording;

use crate::compare::Comparison;
use crate::controller::{ControllerProcess, ControllerSpec, describe_exit};
use crate::inputs::{self, Inputs};
use crate::lockstep::{Driver, SegmentRun};
use crate::plan::Plan;
use crate::report::{self, Outputs, ReplayReport, ResumedFrom, SegmentReport, TickCounts, Timing};
use crate::{ControllerChoice, ReplayError, ReplayRequest, plot};

/// How long a controller gets to exit after its run-complete frame.
const EXIT_TIMEOUT: Duration = Duration::from_secs(10);

/// Runs a replay and writes its outputs; the report.
pub fn replay(request: &ReplayRequest) -> Result<ReplayReport, ReplayError> {
    let started = Instant::now();
    let spec = match &request.controller {
        ControllerChoice::Named(name) => ControllerSpec::named(&request.launcher, name)?,
        ControllerChoice::Binary(path) => ControllerSpec::binary(&request.launcher, path)?,
    };
    let plot_tool = plot::tool(&request.launcher)?;
    let path = &request.recording;
    let rec = Recording::read(path).map_err(|error| ReplayError::Recording {
        path: path.clone(),
        source: match error {
            rig_recording::RecordingError::Io { source, .. } => Box::new(source),
            other => Box::new(other),
        },
    })?;
    let plan = Plan::new(&rec).map_err(|source| ReplayError::Unreplayable {
        path: path.clone(),
        source,
    })?;
    let read_s = started.elapsed().as_secs_f64();
    let out_dir = request
        .out_dir
        .clone()
        .unwrap_or_else(|| default_out_dir(path, &spec.label));
    for dir in [out_dir.clone(), out_dir.join("logs")] {
        std::fs::create_dir_all(&dir)
            .map_err(|source| ReplayError::Output { path: dir, source })?;
    }
    let inputs = inputs::resolve(&rec.metadata, &request.inputs, &out_dir.join("inputs"))?;

    let ipc = own_ipc();
    let mut namespace = IpcNamespace::claim(&ipc)?.namespace;
    let runner = Runner {
        plan: &plan,
        spec: &spec,
        common: controller_args(&inputs, &ipc),
        out_dir: &out_dir,
        period_s: inputs.config.sample_period_s(),
        tick_timeout: request.tick_timeout,
    };
    let runs = runner.run(&mut namespace, request.stop.clone());
    // Whatever happened: the controllers are gone and the ports dropped.
    let removed = namespace.release();
    tracing::debug!(prefix = %ipc.prefix, %removed, "replay's iceoryx2 entries removed");
    let runs = runs?;

    let outputs_started = Instant::now();
    let commands: Vec<_> = runs.iter().map(|(run, _)| run.commands.clone()).collect();
    let cmp = Comparison::new(&plan, &commands);
    let mut report = build_report(path, &rec, &plan, &cmp, &spec, &inputs, &runs, &out_dir);
    report.timing.read_s = read_s;
    write_outputs(&report, &plan, &cmp, &inputs, &plot_tool)?;
    report.timing.outputs_s = outputs_started.elapsed().as_secs_f64();
    report.timing.wall_s = started.elapsed().as_secs_f64();
    report::write_json(&report)?;
    Ok(report)
}

/// The controller's process arguments (`rig_node::process::ProcessArgs`).
fn controller_args(inputs: &Inputs, ipc: &IpcSettings) -> Vec<String> {
    let mut args = vec![
        "--config".to_owned(),
        absolute(&inputs.config_path),
        "--scenario".to_owned(),
        absolute(&inputs.scenario_path),
    ];
    for o in &inputs.overrides {
        args.extend(["--set".to_owned(), o.raw().to_owned()]);
    }
    let rest = [
        "--clock",
        "lockstep",
        "--ipc-prefix",
        &ipc.prefix,
        "--ipc-root",
        &ipc.root,
    ];
    args.extend(rest.map(str::to_owned));
    args
}

/// A segment's controller process, as the report names it.
struct ProcessRecord {
    pid: u32,
    /// From its spawn to its first beat.
    start_s: f64,
    exit: String,
    log: PathBuf,
}

/// Replays the segments of a plan.
struct Runner<'a> {
    plan: &'a Plan,
    spec: &'a ControllerSpec,
    common: Vec<String>,
    out_dir: &'a Path,
    period_s: f64,
    tick_timeout: Duration,
}

impl Runner<'_> {
    /// Every segment through its own controller process.
    fn run(
        &self,
        namespace: &mut IpcNamespace,
        stop: Option<StopFlag>,
    ) -> Result<Vec<(SegmentRun, ProcessRecord)>, ReplayError> {
        let mut driver = Driver::open(namespace.settings(), stop)?;
        let mut runs = Vec::with_capacity(self.plan.segments.len());
        for (i, segment) in self.plan.segments.iter().enumerate() {
            let log = self
                .out_dir
                .join("logs")
                .join(format!("controller-{i}.log"));
            driver.forget_beats()?;
            let spawned = Instant::now();
            let mut process =
                ControllerProcess::spawn(self.spec, &self.common, segment.slot, &log)?;
            namespace.record_started(process.pid, &self.spec.label)?;
            tracing::info!(
                segment = i,
                first_tick = segment.first_tick,
                last_tick = segment.last_tick,
                pid = process.pid,
                controller = %self.spec.label,
                "replaying"
            );
            driver.wait_ready(&mut process)?;
            let start_s = spawned.elapsed().as_secs_f64();
            let run = driver.run_segment(
                segment,
                self.plan.segment_frames(segment),
                &mut process,
                self.period_s,
                self.tick_timeout,
            )?;
            let pid = process.pid;
            let exit = describe_exit(process.finish(EXIT_TIMEOUT));
            if exit != "exit 0" {
                tracing::warn!(segment = i, pid, exit = %exit, log = %log.display(),
                    "the controller did not exit cleanly");
                // A killed controller leaves its ports: the next one needs them.
                rig_node::ipc::cleanup_dead_nodes(namespace.settings())?;
            }
            let record = ProcessRecord {
                pid,
                start_s,
                exit,
                log,
            };
            runs.push((run, record));
        }
        Ok(runs)
    }
}

#[allow(clippy::too_many_arguments)] // The parts of the report, each once.
fn build_report(
    recording: &Path,
    rec: &Recording,
    plan: &Plan,
    cmp: &Comparison,
    spec: &ControllerSpec,
    inputs: &Inputs,
    runs: &[(SegmentRun, ProcessRecord)],
    out_dir: &Path,
) -> ReplayReport {
    let replayed = cmp.rows.len() as u64;
    let last_tick = plan.frames.last().map_or(0, |f| f.tick);
    let segments = plan
        .segments
        .iter()
        .zip(runs)
        .enumerate()
        .map(|(i, (segment, (_, process)))| SegmentReport {
            first_tick: segment.first_tick,
            last_tick: segment.last_tick,
            ticks: segment.last_tick - segment.first_tick + 1,
            slot: segment.slot,
            resumed_from: segment.resume.map(|s| ResumedFrom {
                tick: s.tick,
                phase: rig_msgs::phase_from_code(s.phase).map_or("invalid", |p| p.as_str()),
                slot: s.slot,
                supply_pressure_bar: s.supply_pressure_bar,
            }),
            tally: cmp.per_segment.get(i).copied().unwrap_or_default(),
            first_divergence_tick: cmp.first_divergence_in(i),
            controller_pid: process.pid,
            controller_exit: process.exit.clone(),
            controller_log: process.log.clone(),
        })
        .collect();
    let lockstep_s: f64 = runs.iter().map(|(run, _)| run.lockstep_s).sum();
    ReplayReport {
        recording: recording.to_owned(),
        scenario: inputs.scenario.name.clone(),
        recorded_controllers: plan.recorded_controllers.clone(),
        controller: spec.clone(),
        inputs: inputs.origin.clone(),
        ticks: TickCounts {
            run: last_tick + 1,
            replayed,
            compared: cmp.overall.ticks,
            in_gaps: plan.gaps.iter().map(|g| g.ticks).sum(),
            not_compared: cmp.not_compared,
        },
        agreement: cmp.overall,
        per_phase: report::per_phase(cmp),
        first_divergence: cmp.first_divergence.clone(),
        phase_mismatches: cmp.phase_mismatches,
        gaps: plan.gaps.clone(),
        recorded_gaps: rec.gaps.clone(),
        torn_tail: rec.torn_tail,
        segments,
        timing: Timing {
            wall_s: 0.0,
            read_s: 0.0,
            controller_start_s: runs.iter().map(|(_, p)| p.start_s).sum(),
            lockstep_s,
            outputs_s: 0.0,
            us_per_tick: lockstep_s * 1e6 / replayed.max(1) as f64,
            build: if cfg!(debug_assertions) {
                "debug"
            } else {
                "release"
            },
        },
        outputs: Outputs::in_dir(out_dir),
    }
}

/// `commands.csv`, and `replay.png` drawn from it by `plot_tool`.
fn write_outputs(
    report: &ReplayReport,
    plan: &Plan,
    cmp: &Comparison,
    inputs: &Inputs,
    plot_tool: &Path,
) -> Result<(), ReplayError> {
    let radius_m = inputs.config.wheel.rolling_radius_m;
    let slip_at = |f: &SensorFrame| {
        rig_model::control::measured_slip(f.drum_speed_m_per_s, f.wheel_speed_rad_per_s, radius_m)
    };
    let frames: BTreeMap<u64, &SensorFrame> = plan.frames.iter().map(|f| (f.tick, f)).collect();
    report::write_csv(&report.outputs.csv, cmp, &|tick| {
        frames.get(&tick).map(|f| report::Measured {
            slip: slip_at(f),
            brake_pressure_bar: f.brake_pressure_bar,
        })
    })?;
    let text = plot::PlotText {
        title: format!(
            "{}: replay through {}",
            report.scenario, report.controller.label
        ),
        subtitle: plot_subtitle(report),
        replayed_label: format!("replayed valve command ({})", report.controller.label),
    };
    plot::draw(
        plot_tool,
        &report.outputs.dir,
        inputs.config.sample_period_s(),
        &text,
    )
}

fn plot_subtitle(report: &ReplayReport) -> String {
    let agreement = report
        .agreement
        .agreement
        .map_or_else(|| "-".to_owned(), |a| format!("{:.1} %", a * 100.0));
    let divergence = report.first_divergence.as_ref().map_or_else(
        || "no divergence".to_owned(),
        |d| format!("first divergence at tick {} ({:.3} s)", d.tick, d.time_s),
    );
    format!(
        "{}, recorded {}: valve agreement {agreement} of {} ticks, {divergence}; \
         shaded: red differs, grey not recorded",
        report.recording.display(),
        report.recorded_controllers.join(", "),
        report.agreement.ticks,
    )
}

/// `replay-<label>` beside the recording.
fn default_out_dir(recording: &Path, label: &str) -> PathBuf {
    let dir = recording.parent().unwrap_or(Path::new("."));
    dir.join(format!("replay-{label}"))
}

fn absolute(path: &Path) -> String {
    std::path::absolute(path)
        .unwrap_or_else(|_| path.to_owned())
        .display()
        .to_string()
}

/// A prefix and a short root of this replay's own.
fn own_ipc() -> IpcSettings {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static N: AtomicUsize = AtomicUsize::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    let id = format!("replay{}_{n}", std::process::id());
    IpcSettings {
        prefix: format!("{id}_"),
        root: format!("/tmp/{id}/"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_output_is_beside_the_recording_named_by_the_controller() {
        assert_eq!(
            default_out_dir(Path::new("out/abs-stop/recording.mcap"), "slip_regulator"),
            Path::new("out/abs-stop/replay-slip_regulator")
        );
        assert_eq!(
            default_out_dir(Path::new("recording.mcap"), "rig-abs-next"),
            Path::new("replay-rig-abs-next")
        );
    }

    #[test]
    fn every_replay_of_a_process_has_its_own_short_prefix_and_root() {
        let (a, b) = (own_ipc(), own_ipc());
        assert_ne!(a.prefix, b.prefix);
        assert_ne!(a.root, b.root);
        assert!(a.root.len() < 60, "{}", a.root);
        assert!(rig_node::process::parse_ipc_prefix(&a.prefix).is_ok());
    }
}
