//! What the backend saw over a run, and its JSON for `--stats-json`.

use rig_can::BusFaultCounts;
use rig_tick::LatencySummary;

use super::options::{Feedback, LinkCause};

/// What the backend saw over a run.
#[derive(Debug, Clone, Default)]
pub struct IoStats {
    pub ticks: u64,
    /// Ticks published with `DEGRADED`.
    pub degraded_ticks: u64,
    /// Ticks each feedback message was missing (in [`Feedback`] order).
    pub missing: [u64; Feedback::COUNT],
    /// Feedback frames that answered an earlier SYNC.
    pub late_frames: u64,
    /// A second copy of a tick's feedback frame.
    pub duplicate_frames: u64,
    /// Boot-up frames during the run (a node reset).
    pub node_resets: u64,
    /// SYNC, RPDO or NMT frames from someone else (a second master).
    pub foreign_frames: u64,
    /// Ticks the drive's statusword showed a fault.
    pub drive_fault_ticks: u64,
    /// Drive faults (a fault's first tick) in the run.
    pub drive_faults: u64,
    pub faults: BusFaultCounts,
    pub frames_received: u64,
    /// Frames sent in the run (boot included; the bring-up, approach and
    /// shutdown cycles are `frames_sent_outside_run`).
    pub frames_sent: u64,
    pub frames_sent_outside_run: u64,
    pub send_failures: u64,
    /// Command values saturated to their signal's range.
    pub saturated_commands: u64,
    pub link_cause: Option<LinkCause>,
    pub safe_state_at: Option<u64>,
    /// From SYNC sent to the sensor frame ready (hdrhistogram percentiles;
    /// None before the first tick).
    pub sync_to_frame: Option<LatencySummary>,
}

impl IoStats {
    /// The report as JSON (counts; SYNC-to-frame percentiles in us, null
    /// before the first tick).
    pub fn to_json(&self) -> serde_json::Value {
        let missing: serde_json::Map<String, serde_json::Value> = Feedback::ALL
            .iter()
            .map(|f| (f.name().to_owned(), self.missing[*f as usize].into()))
            .collect();
        let latency = self.sync_to_frame;
        serde_json::json!({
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
            "frames_sent_outside_run": self.frames_sent_outside_run,
            "send_failures": self.send_failures,
            "saturated_commands": self.saturated_commands,
            "link_cause": self.link_cause,
            "safe_state_at": self.safe_state_at,
            "sync_to_frame_us": {
                "count": latency.map_or(0, |l| l.samples),
                "p50": latency.map(|l| l.p50_us),
                "p90": latency.map(|l| l.p90_us),
                "p99": latency.map(|l| l.p99_us),
                "p999": latency.map(|l| l.p999_us),
                "max": latency.map(|l| l.max_us),
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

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
            sync_to_frame: meter.summary(),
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
        let empty = IoStats::default().to_json();
        assert_eq!(empty["sync_to_frame_us"]["count"], 0);
        assert!(empty["sync_to_frame_us"]["p50"].is_null());
    }
}
