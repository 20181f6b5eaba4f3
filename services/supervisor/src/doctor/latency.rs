//! The timer-latency baseline, as cyclictest measures it: one thread per
//! CPU, pinned to it, at SCHED_FIFO if permitted, sleeping with
//! `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` to deadlines one
//! emulation period apart; each wake-up's lateness goes into the project's
//! latency histogram ([`rig_tick::LatencyMeter`]).
//!
//! As in cyclictest, a wake-up later than the next deadline skips the
//! deadlines it overslept (counted as `missed_periods`), and the baseline
//! is a number of wake-ups (`latency_s / period`), not a time, so every CPU
//! has its full count on a host that misses periods; it gives up at three
//! times its planned time plus a second (`wakeups` then says how many it
//! got).
//!
//! The loop allocates nothing and its histogram is allocated before it, so
//! it takes no page fault that the timer would not; it does not mlockall,
//! which would lock the memory of the whole caller (`rig up`).

use std::time::Duration;

use nix::sched::{CpuSet, sched_setaffinity};
use nix::sys::time::TimeSpec;
use nix::time::{ClockId, ClockNanosleepFlags, clock_gettime, clock_nanosleep};
use nix::unistd::Pid;
use rig_tick::LatencyMeter;
use serde::Serialize;

use super::{Check, FAIL_FRACTION, Verdict, WARN_FRACTION};

/// What the baseline does on each CPU.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Plan {
    pub(crate) period: Duration,
    pub(crate) wakeups: u64,
    /// The longest it runs, whatever it has by then.
    pub(crate) give_up_after: Duration,
    pub(crate) fifo_priority: Option<u8>,
}

impl Plan {
    pub(crate) fn new(period_s: f64, latency_s: f64, fifo_priority: Option<u8>) -> Plan {
        let period = Duration::try_from_secs_f64(period_s).unwrap_or(Duration::from_millis(1));
        let latency = Duration::try_from_secs_f64(latency_s.max(0.0)).unwrap_or_default();
        let wakeups = (latency.as_secs_f64() / period.as_secs_f64())
            .round()
            .max(1.0) as u64;
        Plan {
            period,
            wakeups,
            give_up_after: latency * 3 + Duration::from_secs(1),
            fifo_priority,
        }
    }
}

/// Upper bounds of the histogram's buckets, µs (cyclictest's rough
/// decades); the last bucket takes the rest.
const BUCKET_BOUNDS_US: [u64; 10] = [10, 20, 50, 100, 200, 500, 1_000, 2_000, 10_000, 100_000];

/// Wake-ups whose latency fell below `below_us` (and at or above the bucket
/// before); the last bucket has `below_us: None`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct LatencyBucket {
    pub below_us: Option<u64>,
    pub count: u64,
}

/// The percentiles of one CPU's wake-up latencies, µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LatencyFigures {
    /// Wake-ups recorded.
    pub count: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p99_9_us: f64,
    pub max_us: f64,
}

/// One CPU's baseline.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CpuLatency {
    pub cpu: usize,
    /// `SCHED_FIFO 85`, or `SCHED_OTHER` and why SCHED_FIFO was refused.
    pub scheduling: String,
    /// Whether the thread ran under SCHED_FIFO.
    pub fifo: bool,
    pub period_us: f64,
    pub planned_wakeups: u64,
    /// Deadlines skipped because a wake-up came after them.
    pub missed_periods: u64,
    /// How long the baseline ran on this CPU, s.
    pub wall_s: f64,
    pub figures: LatencyFigures,
    pub histogram: Vec<LatencyBucket>,
}

/// Runs `plan` on every CPU of `cpus` at once, one thread each; per CPU the
/// baseline or why it could not run.
pub(crate) fn measure(cpus: &[usize], plan: &Plan) -> Vec<Result<CpuLatency, String>> {
    let threads: Vec<_> = cpus
        .iter()
        .map(|&cpu| {
            let plan = *plan;
            std::thread::Builder::new()
                .name(format!("doctor-cpu{cpu}"))
                .spawn(move || run_on(cpu, &plan))
                .map_err(|e| format!("starting the latency thread for CPU {cpu}: {e}"))
        })
        .collect();
    threads
        .into_iter()
        .map(|thread| {
            thread?
                .join()
                .map_err(|_| "the latency thread panicked".to_owned())?
        })
        .collect()
}

fn monotonic_now() -> Result<Duration, String> {
    clock_gettime(ClockId::CLOCK_MONOTONIC)
        .map(Duration::from)
        .map_err(|e| format!("clock_gettime(CLOCK_MONOTONIC): {e}"))
}

fn sleep_until(deadline: Duration) -> Result<(), String> {
    let deadline = TimeSpec::from(deadline);
    loop {
        match clock_nanosleep(
            ClockId::CLOCK_MONOTONIC,
            ClockNanosleepFlags::TIMER_ABSTIME,
            &deadline,
        ) {
            Ok(_) => return Ok(()),
            // A signal: the deadline is absolute, so sleep on to it.
            Err(nix::errno::Errno::EINTR) => continue,
            Err(e) => return Err(format!("clock_nanosleep(TIMER_ABSTIME): {e}")),
        }
    }
}

/// Raises the calling thread to SCHED_FIFO `priority`; what it runs under.
fn raise(priority: Option<u8>) -> (String, bool) {
    let Some(priority) = priority else {
        return ("SCHED_OTHER (no SCHED_FIFO asked)".to_owned(), false);
    };
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: a plain syscall wrapper; `param` outlives the call, and pid 0
    // is the calling thread.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        (format!("SCHED_FIFO {priority}"), true)
    } else {
        let errno = nix::errno::Errno::last();
        (
            format!(
                "SCHED_OTHER (SCHED_FIFO {priority} refused: {errno}, {})",
                errno.desc()
            ),
            false,
        )
    }
}

fn run_on(cpu: usize, plan: &Plan) -> Result<CpuLatency, String> {
    let mut set = CpuSet::new();
    set.set(cpu)
        .map_err(|e| format!("CPU {cpu} does not fit a cpu_set_t: {e}"))?;
    sched_setaffinity(Pid::from_raw(0), &set)
        .map_err(|e| format!("sched_setaffinity(CPU {cpu}): {e} ({})", e.desc()))?;
    let (scheduling, fifo) = raise(plan.fifo_priority);

    let mut meter = LatencyMeter::new();
    let mut buckets = [0u64; BUCKET_BOUNDS_US.len() + 1];
    let mut missed_periods = 0u64;
    let mut woken = 0u64;
    let start = monotonic_now()?;
    let mut deadline = start + plan.period;
    let mut now = start;
    while woken < plan.wakeups {
        sleep_until(deadline)?;
        now = monotonic_now()?;
        let late = now.saturating_sub(deadline);
        meter.record(late);
        let late_us = late.as_micros();
        let bucket = BUCKET_BOUNDS_US
            .iter()
            .position(|&bound| late_us < u128::from(bound))
            .unwrap_or(BUCKET_BOUNDS_US.len());
        buckets[bucket] += 1;
        woken += 1;
        deadline += plan.period;
        while deadline <= now {
            deadline += plan.period;
            missed_periods += 1;
        }
        if now - start > plan.give_up_after {
            break;
        }
    }
    let summary = meter
        .summary()
        .ok_or_else(|| "no wake-up recorded".to_owned())?;
    let histogram = buckets
        .iter()
        .enumerate()
        .map(|(i, &count)| LatencyBucket {
            below_us: BUCKET_BOUNDS_US.get(i).copied(),
            count,
        })
        .collect();
    Ok(CpuLatency {
        cpu,
        scheduling,
        fifo,
        period_us: plan.period.as_secs_f64() * 1e6,
        planned_wakeups: plan.wakeups,
        missed_periods,
        wall_s: (now - start).as_secs_f64(),
        figures: LatencyFigures {
            count: summary.samples,
            p50_us: summary.p50_us,
            p99_us: summary.p99_us,
            p99_9_us: summary.p999_us,
            max_us: summary.max_us,
        },
        histogram,
    })
}

/// Formats microseconds for a person: µs below a millisecond, else ms.
pub(crate) fn show_us(us: f64) -> String {
    if us < 1000.0 {
        format!("{us:.0} µs")
    } else {
        format!("{:.1} ms", us / 1000.0)
    }
}

/// The check of one CPU's baseline against the period `period_s`.
pub(crate) fn judge(latency: &CpuLatency, period_s: f64) -> Check {
    let name = format!("timer_latency.cpu{}", latency.cpu);
    let f = &latency.figures;
    let period_us = period_s * 1e6;
    let fraction = f.max_us / period_us;
    let short = if f.count < latency.planned_wakeups {
        format!(
            ", cut short at {} of {} wake-ups",
            f.count, latency.planned_wakeups
        )
    } else {
        String::new()
    };
    let value = format!(
        "p50 {}, p99 {}, p99.9 {}, max {} = {:.0} % of the {} period ({}; {} wake-ups, {} periods missed{short})",
        show_us(f.p50_us),
        show_us(f.p99_us),
        show_us(f.p99_9_us),
        show_us(f.max_us),
        fraction * 100.0,
        show_us(period_us),
        latency.scheduling,
        f.count,
        latency.missed_periods,
    );
    let verdict = if fraction >= FAIL_FRACTION {
        Verdict::Fail
    } else if fraction >= WARN_FRACTION {
        Verdict::Warn
    } else {
        Verdict::Pass
    };
    let threshold = |at: f64| show_us(period_us * at);
    match verdict {
        Verdict::Pass => Check::pass(name, value),
        Verdict::Warn => Check::warn(
            name,
            value,
            format!(
                "the worst wake-up takes over {} ({:.0} % of the period), leaving the tick's other wake-ups and its compute no margin: use a PREEMPT_RT kernel, isolate CPU {} and set its governor to performance",
                threshold(WARN_FRACTION),
                WARN_FRACTION * 100.0,
                latency.cpu
            ),
        ),
        Verdict::Fail => Check::fail(
            name,
            value,
            format!(
                "the worst wake-up reaches {} (a whole period): a tick would miss its deadline; use a PREEMPT_RT kernel on bare metal, isolate CPU {} (isolcpus, nohz_full), turn RT throttling off and set the governor to performance{}",
                threshold(FAIL_FRACTION),
                latency.cpu,
                if latency.fifo {
                    ""
                } else {
                    "; run with SCHED_FIFO (LimitRTPRIO or CAP_SYS_NICE)"
                }
            ),
        ),
    }
}
