//! `rig doctor`: is this host fit to run the 1 kHz set? Checked before a
//! rig session (`rig up` runs [`check`]; in rig mode it refuses a host that
//! fails, offline it warns).
//!
//! Each [`Check`] has what was found, a [`Verdict`] and, when it is not a
//! pass, what to change:
//!
//! - `kernel.preemption`: PREEMPT_RT passes; any other model warns (the
//!   latency baseline then decides);
//! - `rt_throttling`: `sched_rt_runtime_us = -1` passes; a budget warns (a
//!   CPU whose RT tasks use it up runs them no more until the period ends);
//! - `cpu_isolation`: the CPUs are all in `isolated` passes, else warns;
//! - `governor.cpuN`: `performance` passes; another governor, or no cpufreq
//!   at all (a VM), warns;
//! - `limits.rtprio`, `limits.memlock`: what SCHED_FIFO and mlockall of the
//!   set need (CAP_SYS_NICE / CAP_IPC_LOCK, as root has, cover them); short
//!   of it fails, since a rig-mode process then refuses to run;
//! - `timer_latency.cpuN`: a cyclictest-style baseline on each CPU
//!   ([`CpuLatency`]), judged against the emulation period: the worst wake-up
//!   fails at [`FAIL_FRACTION`] of the period, warns at [`WARN_FRACTION`].
//!
//! The report's verdict is the worst of its checks. `rig doctor` exits 0 on
//! pass or warn (warnings printed), 1 on fail, 2 on bad input.

mod cli;
mod host;
mod latency;

use serde::Serialize;

use crate::set::ProcessSet;

pub use cli::{DoctorArgs, run_cli};
pub use latency::{CpuLatency, LatencyBucket, LatencyFigures};

/// The worst wake-up latency at or above this fraction of the emulation
/// period fails: the tick owner then wakes after the next tick's deadline,
/// so that tick is applied without its own command (a deadline miss, and
/// one more sample of I/O latency than the preflight cleared).
pub const FAIL_FRACTION: f64 = 1.0;

/// The worst wake-up latency at or above this fraction of the period warns:
/// a tick holds two wake-ups in series (the tick owner's timer, then the
/// emulator's and controllers' on the frame's event, whose round trip alone
/// has a p99 of 0.1-0.2 ms on a quiet host: platform-notes.md) plus the
/// compute, so a timer wake-up past half the period leaves the rest of the
/// tick no margin.
pub const WARN_FRACTION: f64 = 0.5;

/// The SCHED_FIFO priority of the latency threads when the set asks for
/// none: cyclictest's usual `-p 80`.
pub const DEFAULT_LATENCY_FIFO_PRIORITY: u8 = 80;

/// How a check, or the whole host, came out. Ordered: the report's verdict
/// is the greatest of its checks'.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    Pass,
    Warn,
    Fail,
}

impl Verdict {
    pub fn as_str(self) -> &'static str {
        match self {
            Verdict::Pass => "pass",
            Verdict::Warn => "warn",
            Verdict::Fail => "fail",
        }
    }
}

/// One thing checked.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Check {
    /// What is checked, e.g. `rt_throttling`, `governor.cpu1`.
    pub name: String,
    /// What was found.
    pub value: String,
    pub verdict: Verdict,
    /// What to change; set whenever the verdict is not a pass.
    pub fix: Option<String>,
}

impl Check {
    pub(crate) fn pass(name: impl Into<String>, value: impl Into<String>) -> Check {
        Check {
            name: name.into(),
            value: value.into(),
            verdict: Verdict::Pass,
            fix: None,
        }
    }

    pub(crate) fn warn(
        name: impl Into<String>,
        value: impl Into<String>,
        fix: impl Into<String>,
    ) -> Check {
        Check {
            name: name.into(),
            value: value.into(),
            verdict: Verdict::Warn,
            fix: Some(fix.into()),
        }
    }

    pub(crate) fn fail(
        name: impl Into<String>,
        value: impl Into<String>,
        fix: impl Into<String>,
    ) -> Check {
        Check {
            name: name.into(),
            value: value.into(),
            verdict: Verdict::Fail,
            fix: Some(fix.into()),
        }
    }
}

/// What the set's processes ask of the host's limits.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct RealtimeNeeds {
    /// The highest SCHED_FIFO priority any process (or the supervisor)
    /// asks for.
    pub max_fifo_priority: Option<u8>,
    /// Whether any of them locks its memory.
    pub mlockall: bool,
}

impl RealtimeNeeds {
    /// What `set` asks for, the supervisor's own settings included.
    pub fn of_set(set: &ProcessSet) -> RealtimeNeeds {
        let requests = set
            .processes
            .iter()
            .map(|p| &p.realtime)
            .chain([&set.supervisor_realtime]);
        let mut needs = RealtimeNeeds::default();
        for request in requests {
            needs.max_fifo_priority = needs.max_fifo_priority.max(request.sched_fifo_priority);
            needs.mlockall |= request.mlockall;
        }
        needs
    }
}

/// What to check.
#[derive(Debug, Clone, PartialEq)]
pub struct DoctorRequest {
    /// The CPUs to check and time; empty: every online CPU.
    pub cpus: Vec<usize>,
    /// Where the CPUs come from, for the report (`--cpus`, the set's
    /// `cpu_affinity`, all online).
    pub cpus_source: String,
    /// The emulation period the latency is judged against, s
    /// (1 / `emulation.rate_hz`).
    pub period_s: f64,
    pub needs: RealtimeNeeds,
    /// How long the latency baseline runs: `latency_s / period_s` wake-ups
    /// per CPU (that many seconds on a host that misses no period). `None`
    /// skips it, and the report then judges the host's settings only.
    pub latency_s: Option<f64>,
    /// The latency threads' SCHED_FIFO priority, if permitted; `None`:
    /// SCHED_OTHER.
    pub latency_fifo_priority: Option<u8>,
}

impl DoctorRequest {
    /// The check before `set` runs with emulation period `period_s`: on
    /// the CPUs its processes are pinned to (all online CPUs when it pins
    /// none), against its real-time settings, the latency threads at its
    /// highest SCHED_FIFO priority (or [`DEFAULT_LATENCY_FIFO_PRIORITY`]).
    pub fn for_set(set: &ProcessSet, period_s: f64, latency_s: Option<f64>) -> DoctorRequest {
        let cpus = set_cpus(set);
        let needs = RealtimeNeeds::of_set(set);
        DoctorRequest {
            cpus_source: if cpus.is_empty() {
                "all online CPUs (the set pins no process)".to_owned()
            } else {
                "the set's cpu_affinity".to_owned()
            },
            cpus,
            period_s,
            needs,
            latency_s,
            latency_fifo_priority: Some(
                needs
                    .max_fifo_priority
                    .unwrap_or(DEFAULT_LATENCY_FIFO_PRIORITY),
            ),
        }
    }
}

/// The CPUs any process of `set` (or the supervisor) is pinned to, sorted.
pub fn set_cpus(set: &ProcessSet) -> Vec<usize> {
    let mut cpus: Vec<usize> = set
        .processes
        .iter()
        .map(|p| &p.realtime)
        .chain([&set.supervisor_realtime])
        .filter_map(|r| r.cpu_affinity.as_deref())
        .flatten()
        .copied()
        .collect();
    cpus.sort_unstable();
    cpus.dedup();
    cpus
}

/// The worst wake-up against the period.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DeadlineVerdict {
    pub period_us: f64,
    /// [`WARN_FRACTION`] and [`FAIL_FRACTION`] of the period, µs.
    pub warn_at_us: f64,
    pub fail_at_us: f64,
    /// The CPU with the worst wake-up, and it; `None` without a baseline.
    pub worst_cpu: Option<usize>,
    pub worst_max_us: Option<f64>,
    /// `worst_max_us / period_us`.
    pub worst_fraction: Option<f64>,
    /// How the worst CPU's latency check came out; `None` without a
    /// baseline.
    pub verdict: Option<Verdict>,
}

/// What `rig doctor` found.
#[derive(Debug, Clone, Serialize)]
pub struct DoctorReport {
    /// The CPUs checked and timed.
    pub cpus: Vec<usize>,
    pub cpus_source: String,
    pub checks: Vec<Check>,
    /// The baseline per CPU; `None` when it was not asked for.
    pub latency: Option<Vec<CpuLatency>>,
    pub deadline: DeadlineVerdict,
    /// The worst verdict of the checks.
    pub verdict: Verdict,
}

impl DoctorReport {
    /// Why a rig session must not start on this host: each failing check
    /// with what was found and what to change, one per line; `None` when
    /// nothing fails.
    pub fn refusal(&self) -> Option<String> {
        let lines: Vec<String> = self
            .checks
            .iter()
            .filter(|c| c.verdict == Verdict::Fail)
            .map(|c| {
                let fix = c.fix.as_deref().unwrap_or("(no fix known)");
                format!("{}: {} -> {fix}", c.name, c.value)
            })
            .collect();
        (!lines.is_empty()).then(|| {
            format!(
                "the host fails `rig doctor` ({} check{}):\n  {}",
                lines.len(),
                if lines.len() == 1 { "" } else { "s" },
                lines.join("\n  ")
            )
        })
    }

    /// The checks that warn, one line each, as [`Self::refusal`] words them.
    pub fn warnings(&self) -> Vec<String> {
        self.checks
            .iter()
            .filter(|c| c.verdict == Verdict::Warn)
            .map(|c| {
                let fix = c.fix.as_deref().unwrap_or("(no fix known)");
                format!("{}: {} -> {fix}", c.name, c.value)
            })
            .collect()
    }
}

/// Checks this host for `request`; with a latency baseline this takes
/// about `latency_s` (longer on a host that misses periods).
pub fn check(request: &DoctorRequest) -> DoctorReport {
    check_on(request, &host::Host::system(), &host::Limits::of_process())
}

/// [`check`] on the files of `host` (tests: a fake /proc and /sys) with
/// process limits `limits`; the latency baseline always runs on this
/// machine.
pub(crate) fn check_on(
    request: &DoctorRequest,
    host: &host::Host,
    limits: &host::Limits,
) -> DoctorReport {
    let mut checks = Vec::new();
    let (cpus, cpus_check) = host::select_cpus(host, &request.cpus);
    checks.extend(cpus_check);
    checks.push(host::preemption(host));
    checks.push(host::rt_throttling(host));
    checks.push(host::isolation(host, &cpus));
    checks.extend(cpus.iter().map(|&cpu| host::governor(host, cpu)));
    let capabilities = host::Capabilities::read(host);
    checks.push(host::rtprio(limits, &capabilities, &request.needs));
    checks.push(host::memlock(limits, &capabilities, &request.needs));

    let period_s = request.period_s;
    // A period of at least a microsecond: anything else would make the
    // baseline spin (config validation keeps `emulation.rate_hz` sane; this
    // is for other callers).
    let period_ok = period_s.is_finite() && period_s >= 1e-6;
    if !period_ok {
        checks.push(Check::fail(
            "emulation_period",
            format!("{period_s} s"),
            "give the request the emulation period, 1 / emulation.rate_hz",
        ));
    }
    let latency = request.latency_s.filter(|_| period_ok).map(|latency_s| {
        let plan = latency::Plan::new(period_s, latency_s, request.latency_fifo_priority);
        latency::measure(&cpus, &plan)
    });
    let mut deadline = DeadlineVerdict {
        period_us: period_s * 1e6,
        warn_at_us: period_s * 1e6 * WARN_FRACTION,
        fail_at_us: period_s * 1e6 * FAIL_FRACTION,
        worst_cpu: None,
        worst_max_us: None,
        worst_fraction: None,
        verdict: None,
    };
    let latency = latency.map(|results| {
        let mut measured = Vec::new();
        for (cpu, result) in cpus.iter().zip(results) {
            match result {
                Ok(cpu_latency) => {
                    let check = latency::judge(&cpu_latency, period_s);
                    let max_us = cpu_latency.figures.max_us;
                    if deadline.worst_max_us.is_none_or(|worst| max_us > worst) {
                        deadline.worst_cpu = Some(*cpu);
                        deadline.worst_max_us = Some(max_us);
                        deadline.worst_fraction = Some(max_us / (period_s * 1e6));
                        deadline.verdict = Some(check.verdict);
                    }
                    checks.push(check);
                    measured.push(cpu_latency);
                }
                Err(message) => checks.push(Check::fail(
                    format!("timer_latency.cpu{cpu}"),
                    format!("not measured: {message}"),
                    format!("check that CPU {cpu} is online and in this process's cpuset"),
                )),
            }
        }
        measured
    });
    let verdict = checks
        .iter()
        .map(|c| c.verdict)
        .max()
        .unwrap_or(Verdict::Pass);
    DoctorReport {
        cpus,
        cpus_source: request.cpus_source.clone(),
        checks,
        latency,
        deadline,
        verdict,
    }
}

#[cfg(test)]
mod tests;
