//! Latency metering: one HDR histogram type for every latency the set
//! measures (the tick owner's frame-to-command time, `rig-io`'s SYNC to
//! frame, `rig-bench`'s percentiles), and the realtime owner's timing of
//! each tick's actuator command.

use core::time::Duration;
use std::time::Instant;

/// The marker of the line a realtime tick owner prints at its end with its
/// tick-to-command latency as JSON; the supervisor reads it from the
/// owner's log into the run summary.
pub const LATENCY_LINE_MARKER: &str = "TICK_TO_COMMAND_LATENCY";

/// The largest latency the histogram tells apart, nanoseconds (10 s);
/// longer ones are recorded as this.
const HIGHEST_NS: u64 = 10_000_000_000;

/// Percentiles of the time from a sensor frame's publication to the arrival
/// of its actuator command at the tick owner, microseconds; commands that
/// came after their tick's deadline are included, with their real latency.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LatencySummary {
    pub samples: u64,
    /// Commands overtaken by a later one before they came (not in samples).
    pub never_arrived: u64,
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
}

impl LatencySummary {
    /// The line a realtime tick owner prints at each run's end, for the
    /// supervisor to find by [`LATENCY_LINE_MARKER`]: the run's summary as
    /// JSON, `null` for a run with no command timed, so that the newest
    /// line of a session's owner is always the run's own.
    pub fn marker_line(summary: Option<&Self>) -> Option<String> {
        let json = serde_json::to_string(&summary).ok()?;
        Some(format!("{LATENCY_LINE_MARKER} {json}"))
    }
}

/// An HDR histogram of latencies, 1 ns to 10 s at 3 significant digits,
/// allocated up front so that recording never allocates.
pub struct LatencyMeter {
    histogram: hdrhistogram::Histogram<u64>,
    never: u64,
}

impl LatencyMeter {
    pub fn new() -> Self {
        // Constant, valid bounds (low >= 1, high >= 2 low, 3 digits): this
        // cannot fail.
        LatencyMeter {
            histogram: hdrhistogram::Histogram::new_with_bounds(1, HIGHEST_NS, 3)
                .expect("constant histogram bounds are valid"),
            never: 0,
        }
    }

    /// A command that never came (another tick's overtook it): counted.
    pub fn never(&mut self) {
        self.never += 1;
    }

    /// Records one latency; under 1 ns counts as 1 ns, over 10 s as 10 s.
    pub fn record(&mut self, latency: Duration) {
        let ns = u64::try_from(latency.as_nanos()).unwrap_or(u64::MAX).max(1);
        self.histogram.saturating_record(ns);
    }

    /// Forgets what was recorded (a new run's), without allocating.
    pub fn reset(&mut self) {
        self.histogram.reset();
        self.never = 0;
    }

    /// Latencies recorded so far.
    pub fn samples(&self) -> u64 {
        self.histogram.len()
    }

    /// The percentiles, or `None` before the first sample.
    pub fn summary(&self) -> Option<LatencySummary> {
        let h = &self.histogram;
        if h.is_empty() {
            return None;
        }
        let us = |ns: u64| ns as f64 / 1e3;
        Some(LatencySummary {
            samples: h.len(),
            never_arrived: self.never,
            p50_us: us(h.value_at_quantile(0.5)),
            p90_us: us(h.value_at_quantile(0.9)),
            p99_us: us(h.value_at_quantile(0.99)),
            p999_us: us(h.value_at_quantile(0.999)),
            max_us: us(h.max()),
        })
    }
}

impl Default for LatencyMeter {
    fn default() -> Self {
        Self::new()
    }
}

impl core::fmt::Debug for LatencyMeter {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("LatencyMeter")
            .field("samples", &self.histogram.len())
            .field("never", &self.never)
            .finish()
    }
}

/// Realtime: times each tick's actuator command from its frame's
/// publication to the command's arrival. A command that misses its tick's
/// deadline is still timed when it comes; one overtaken by a later tick's
/// command before it came counts as never arrived.
#[derive(Debug, Default)]
pub(crate) struct CommandTiming {
    meter: LatencyMeter,
    /// The tick whose command is awaited and when its frame went out.
    pending: Option<(u64, Instant)>,
    /// The newest tick whose command missed its deadline, still timed.
    late: Option<(u64, Instant)>,
}

impl CommandTiming {
    /// Frame `tick` went out at `at`: its command is awaited.
    pub(crate) fn frame_sent(&mut self, tick: u64, at: Instant) {
        self.pending = Some((tick, at));
    }

    /// The newest actuator command is for `newest_command_tick`, seen at
    /// `now`: times the late and the awaited command if it covers them.
    pub(crate) fn commands_seen(&mut self, newest_command_tick: Option<u64>, now: Instant) {
        let covers = |tick: u64| newest_command_tick.is_some_and(|t| t >= tick);
        if let Some((late_tick, sent_at)) = self.late
            && covers(late_tick)
        {
            self.meter.record(now.saturating_duration_since(sent_at));
            self.late = None;
        }
        if let Some((tick, sent_at)) = self.pending
            && covers(tick)
        {
            self.meter.record(now.saturating_duration_since(sent_at));
            self.pending = None;
        }
    }

    /// Whether the command of the tick under way is still awaited.
    pub(crate) fn awaiting(&self) -> bool {
        self.pending.is_some()
    }

    /// The tick's deadline passed: an awaited command is timed on as late,
    /// and the one late before it will never come.
    pub(crate) fn deadline_passed(&mut self) {
        if let Some(pending) = self.pending.take() {
            if self.late.is_some() {
                self.meter.never();
            }
            self.late = Some(pending);
        }
    }

    pub(crate) fn summary(&self) -> Option<LatencySummary> {
        self.meter.summary()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn a_meter_without_samples_has_no_summary() {
        let mut meter = LatencyMeter::new();
        meter.never();
        assert_eq!(meter.summary(), None);
        assert_eq!(meter.samples(), 0);
    }

    #[test]
    fn a_meter_reports_percentiles_in_microseconds_to_three_digits() {
        let mut meter = LatencyMeter::new();
        for us in 1..=1000 {
            meter.record(Duration::from_micros(us));
        }
        meter.never();
        let s = meter.summary().expect("samples were recorded");
        assert_eq!(s.samples, 1000);
        assert_eq!(s.never_arrived, 1);
        assert!((s.p50_us - 500.0).abs() <= 0.5, "p50 {}", s.p50_us);
        assert!((s.p90_us - 900.0).abs() <= 0.9, "p90 {}", s.p90_us);
        assert!((s.p99_us - 990.0).abs() <= 1.0, "p99 {}", s.p99_us);
        assert!((s.max_us - 1000.0).abs() <= 1.0, "max {}", s.max_us);
    }

    #[test]
    fn a_reset_meter_reports_only_what_was_recorded_after_the_reset() {
        let mut meter = LatencyMeter::new();
        meter.record(Duration::from_secs(1));
        meter.never();
        meter.reset();
        assert_eq!(meter.summary(), None);
        meter.record(Duration::from_micros(100));
        let s = meter.summary().expect("a sample after the reset");
        assert_eq!((s.samples, s.never_arrived), (1, 0));
        assert!((s.max_us - 100.0).abs() <= 0.1, "max {}", s.max_us);
    }

    #[test]
    fn a_meter_clamps_latencies_to_its_range() {
        let mut meter = LatencyMeter::new();
        meter.record(Duration::ZERO);
        meter.record(Duration::from_secs(3600));
        let s = meter.summary().expect("samples were recorded");
        assert_eq!(s.samples, 2);
        assert!(
            s.max_us >= 9.99e6 && s.max_us <= 1.001e7,
            "max {}",
            s.max_us
        );
    }

    #[test]
    fn the_marker_line_carries_the_summary_as_json() {
        let mut meter = LatencyMeter::new();
        meter.record(Duration::from_micros(250));
        let summary = meter.summary().expect("a sample was recorded");
        let line = LatencySummary::marker_line(Some(&summary)).expect("a summary serialises");
        let json = line
            .strip_prefix(LATENCY_LINE_MARKER)
            .expect("the line starts with the marker");
        let back: LatencySummary = serde_json::from_str(json.trim()).expect("valid JSON");
        assert_eq!(back, summary);
    }

    #[test]
    fn a_run_without_a_timed_command_prints_a_null_line_that_no_reader_takes_for_a_summary() {
        let line = LatencySummary::marker_line(None).expect("a line");
        let json = line
            .strip_prefix(LATENCY_LINE_MARKER)
            .expect("the line starts with the marker");
        assert_eq!(json.trim(), "null");
        assert!(serde_json::from_str::<LatencySummary>(json.trim()).is_err());
        let read: Option<LatencySummary> = serde_json::from_str(json.trim()).expect("JSON");
        assert_eq!(read, None);
    }

    #[test]
    fn a_command_in_time_is_timed_from_its_frame() {
        let t0 = Instant::now();
        let mut timing = CommandTiming::default();
        timing.frame_sent(7, t0);
        timing.commands_seen(Some(6), t0 + MS / 10);
        assert!(timing.awaiting(), "an older command does not answer tick 7");
        assert_eq!(timing.summary(), None);
        timing.commands_seen(Some(7), t0 + 3 * MS / 10);
        assert!(!timing.awaiting());
        let s = timing.summary().expect("tick 7 was timed");
        assert_eq!(s.samples, 1);
        assert!((s.max_us - 300.0).abs() < 1.0, "max {}", s.max_us);
        timing.deadline_passed();
        timing.commands_seen(Some(8), t0 + 2 * MS);
        assert_eq!(timing.summary().map(|s| s.samples), Some(1));
    }

    #[test]
    fn a_late_command_is_timed_when_it_comes() {
        let t0 = Instant::now();
        let mut timing = CommandTiming::default();
        timing.frame_sent(0, t0);
        timing.deadline_passed();
        timing.frame_sent(1, t0 + MS);
        timing.commands_seen(Some(0), t0 + 3 * MS / 2);
        let s = timing.summary().expect("the late command was timed");
        assert_eq!(s.samples, 1);
        assert!((s.max_us - 1500.0).abs() < 2.0, "max {}", s.max_us);
        assert!(timing.awaiting(), "tick 1's command is still awaited");
    }

    #[test]
    fn a_late_command_overtaken_by_the_next_late_one_never_arrived() {
        let t0 = Instant::now();
        let mut timing = CommandTiming::default();
        timing.frame_sent(0, t0);
        timing.deadline_passed();
        timing.frame_sent(1, t0 + MS);
        timing.deadline_passed();
        timing.frame_sent(2, t0 + 2 * MS);
        timing.commands_seen(Some(2), t0 + 5 * MS / 2);
        let s = timing.summary().expect("ticks 1 and 2 were timed");
        assert_eq!(s.never_arrived, 1, "tick 0's command never came");
        assert_eq!(s.samples, 2, "tick 1 (late) and tick 2 (in time)");
    }
}
