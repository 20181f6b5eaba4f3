//! What the backend counted, and its JSON for `--stats-json`: the run's
//! ticks apart from a session's idle ticks (`IDLE_TICK_BASE + n`, which
//! cycle the bus too), and the cycles outside any tick (bring-up, approach,
//! shutdown) apart from both.

use std::time::{Duration, Instant};

use rig_can::BusFaultCounts;
use rig_tick::LatencySummary;

use super::options::{Feedback, LinkCause};

/// What the cycle counted over ticks of one kind: the run's, or the idle
/// ticks'.
#[derive(Debug, Clone, Default)]
pub struct TickCounts {
    /// Ticks sampled (SYNC sent, sensor frame published). A run's include
    /// its run-complete frame, which has no commands: one more than the
    /// tick owner's `ticks`.
    pub ticks: u64,
    /// Ticks published with `DEGRADED`.
    pub degraded_ticks: u64,
    /// Ticks each feedback message was missing (in [`Feedback`] order).
    pub missing: [u64; Feedback::COUNT],
    /// Feedback frames that answered an earlier SYNC.
    pub late_frames: u64,
    /// A second copy of a tick's feedback frame.
    pub duplicate_frames: u64,
    /// Boot-up frames in these ticks (a node reset).
    pub node_resets: u64,
    /// SYNC, RPDO or NMT frames from someone else (a second master).
    pub foreign_frames: u64,
    /// Ticks the drive's statusword showed a fault.
    pub drive_fault_ticks: u64,
    /// Drive faults (a fault's first tick).
    pub drive_faults: u64,
    pub faults: BusFaultCounts,
    pub frames_received: u64,
    pub frames_sent: u64,
    pub send_failures: u64,
    /// Command values saturated to their signal's range.
    pub saturated_commands: u64,
    /// From SYNC sent to the sensor frame ready (hdrhistogram percentiles;
    /// None before the first tick).
    pub sync_to_frame: Option<LatencySummary>,
    /// Wall time from the first of these ticks to their end (summed over
    /// a session's idles), s.
    pub wall_s: f64,
    /// The process's CPU time over the same, s (None: not measured).
    pub cpu_s: Option<f64>,
}

impl TickCounts {
    /// Frames on the bus in these ticks, both ways.
    pub fn frames(&self) -> u64 {
        self.frames_sent + self.frames_received
    }

    /// The process's CPU time per tick, us.
    pub fn cpu_us_per_tick(&self) -> Option<f64> {
        self.cpu_s
            .filter(|_| self.ticks > 0)
            .map(|s| s * 1e6 / self.ticks as f64)
    }

    fn to_json(&self) -> serde_json::Map<String, serde_json::Value> {
        let missing: serde_json::Map<String, serde_json::Value> = Feedback::ALL
            .iter()
            .map(|f| (f.name().to_owned(), self.missing[*f as usize].into()))
            .collect();
        let latency = self.sync_to_frame;
        let json = serde_json::json!({
            "ticks": self.ticks,
            "degraded_ticks": self.degraded_ticks,
            "missing": missing,
            "late_frames": self.late_frames,
            "duplicate_frames": self.duplicate_frames,
            "node_resets": self.node_resets,
            "foreign_frames": self.foreign_frames,
            "drive_fault_ticks": self.drive_fault_ticks,
            "drive_faults": self.drive_faults,
            "bus_faults": self.faults,
            "frames_received": self.frames_received,
            "frames_sent": self.frames_sent,
            "send_failures": self.send_failures,
            "saturated_commands": self.saturated_commands,
            "sync_to_frame_us": {
                "count": latency.map_or(0, |l| l.samples),
                "p50": latency.map(|l| l.p50_us),
                "p90": latency.map(|l| l.p90_us),
                "p99": latency.map(|l| l.p99_us),
                "p999": latency.map(|l| l.p999_us),
                "max": latency.map(|l| l.max_us),
            },
        });
        match json {
            serde_json::Value::Object(map) => map,
            _ => serde_json::Map::new(),
        }
    }
}

/// What the backend saw: the run's ticks (a session's last run: each run's
/// counts start afresh, as the tick owner's do), the session's idle ticks,
/// and what lasts across both.
#[derive(Debug, Clone, Default)]
pub struct IoStats {
    pub run: TickCounts,
    /// A session's idle ticks, before, between and after its runs.
    pub idle: TickCounts,
    /// The idle ticks before the run's first tick (before its SYNC 0 on
    /// the bus).
    pub idle_ticks_before_run: u64,
    /// Frames sent outside any tick: the boot (NMT), the bring-up, approach
    /// and shutdown cycles, and the NMT stop.
    pub frames_sent_outside_run: u64,
    pub link_cause: Option<LinkCause>,
    pub safe_state_at: Option<u64>,
}

impl IoStats {
    /// The report as JSON: the run's counts as top-level keys, the idle
    /// ticks' under `idle` (SYNC-to-frame percentiles in us, null before
    /// the first tick).
    pub fn to_json(&self) -> serde_json::Value {
        let mut json = self.run.to_json();
        let mut idle = self.idle.to_json();
        idle.insert("ticks_before_run".into(), self.idle_ticks_before_run.into());
        idle.insert("wall_s".into(), self.idle.wall_s.into());
        idle.insert("cpu_us_per_tick".into(), self.idle.cpu_us_per_tick().into());
        json.insert("idle".into(), idle.into());
        json.insert(
            "frames_sent_outside_run".into(),
            self.frames_sent_outside_run.into(),
        );
        json.insert(
            "link_cause".into(),
            serde_json::to_value(self.link_cause).unwrap_or_default(),
        );
        json.insert("safe_state_at".into(), self.safe_state_at.into());
        json.into()
    }
}

/// A stretch of ticks of one kind being timed: since its first tick.
#[derive(Debug, Clone, Copy)]
pub(super) struct Stretch {
    pub(super) idle: bool,
    started: Instant,
    cpu: Option<Duration>,
}

impl Stretch {
    pub(super) fn start(idle: bool) -> Self {
        Stretch {
            idle,
            started: Instant::now(),
            cpu: cpu_time(),
        }
    }

    /// Adds the stretch's wall and CPU time so far to `counts`.
    pub(super) fn end(&self, counts: &mut TickCounts) {
        counts.wall_s += self.started.elapsed().as_secs_f64();
        counts.cpu_s = match (self.cpu, cpu_time()) {
            (Some(a), Some(b)) => Some(counts.cpu_s.unwrap_or(0.0) + (b - a).as_secs_f64()),
            _ => None,
        };
    }
}

/// This process's CPU time so far (user + system).
pub fn cpu_time() -> Option<Duration> {
    let mut usage = std::mem::MaybeUninit::<libc::rusage>::zeroed();
    // SAFETY: getrusage writes one rusage into the pointer it is given,
    // which points at enough zeroed, writable memory for it.
    let rc = unsafe { libc::getrusage(libc::RUSAGE_SELF, usage.as_mut_ptr()) };
    if rc != 0 {
        return None;
    }
    // SAFETY: rc == 0, so getrusage filled it (and it was zeroed anyway).
    let u = unsafe { usage.assume_init() };
    let tv = |t: libc::timeval| {
        Duration::from_secs(t.tv_sec.max(0) as u64) + Duration::from_micros(t.tv_usec.max(0) as u64)
    };
    Some(tv(u.ru_utime) + tv(u.ru_stime))
}

#[cfg(test)]
mod tests {
    use rig_tick::LatencyMeter;

    use super::*;

    #[test]
    fn the_json_has_the_sync_to_frame_percentiles_of_the_meter_in_microseconds() {
        let mut meter = LatencyMeter::new();
        for us in 1..=100u64 {
            meter.record(Duration::from_micros(us));
        }
        meter.record(Duration::from_millis(100));
        let stats = IoStats {
            run: TickCounts {
                sync_to_frame: meter.summary(),
                ..TickCounts::default()
            },
            ..IoStats::default()
        };
        let json = stats.to_json();
        let l = &json["sync_to_frame_us"];
        assert_eq!(l["count"], 101);
        // hdrhistogram at 3 significant digits: within 0.1 %.
        let near = |key: &str, want: f64| {
            let got = l[key].as_f64().unwrap_or(f64::NAN);
            assert!((got - want).abs() <= 1e-3 * want, "{key}: {got} vs {want}");
        };
        near("p50", 51.0);
        near("p99", 100.0);
        near("max", 100_000.0);
        assert_eq!(json["idle"]["sync_to_frame_us"]["count"], 0);
        let empty = IoStats::default().to_json();
        assert_eq!(empty["sync_to_frame_us"]["count"], 0);
        assert!(empty["sync_to_frame_us"]["p50"].is_null());
    }

    #[test]
    fn the_json_has_the_runs_counts_at_the_top_and_the_idle_ticks_under_idle() {
        let stats = IoStats {
            run: TickCounts {
                ticks: 1001,
                frames_sent: 3001,
                frames_received: 5005,
                missing: [0, 0, 1, 0, 0],
                wall_s: 1.0,
                cpu_s: Some(0.1001),
                ..TickCounts::default()
            },
            idle: TickCounts {
                ticks: 300,
                frames_sent: 900,
                frames_received: 1500,
                degraded_ticks: 2,
                wall_s: 0.3,
                cpu_s: Some(0.03),
                ..TickCounts::default()
            },
            idle_ticks_before_run: 250,
            frames_sent_outside_run: 6770,
            link_cause: Some(LinkCause::BusOff),
            safe_state_at: Some(7),
        };
        let json = stats.to_json();
        assert_eq!(json["ticks"], 1001);
        assert_eq!(json["frames_sent"], 3001);
        assert_eq!(json["frames_received"], 5005);
        assert_eq!(json["missing"][Feedback::DaqForceWheel.name()], 1);
        assert_eq!(json["degraded_ticks"], 0);
        assert_eq!(json["frames_sent_outside_run"], 6770);
        assert_eq!(json["link_cause"], "bus_off");
        assert_eq!(json["safe_state_at"], 7);
        let idle = &json["idle"];
        assert_eq!(idle["ticks"], 300);
        assert_eq!(idle["ticks_before_run"], 250);
        assert_eq!(idle["frames_sent"], 900);
        assert_eq!(idle["frames_received"], 1500);
        assert_eq!(idle["degraded_ticks"], 2);
        assert_eq!(idle["wall_s"], 0.3);
        let cpu = idle["cpu_us_per_tick"].as_f64().unwrap_or(f64::NAN);
        assert!((cpu - 100.0).abs() < 1e-9, "{cpu}");
        assert!((stats.run.cpu_us_per_tick().unwrap_or(f64::NAN) - 100.0).abs() < 1e-9);
        assert_eq!(stats.run.frames(), 8006);
    }
}
