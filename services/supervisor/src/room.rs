//! Room on the disk before a run: a run whose recording may not fit on its
//! `--out` is refused before anything starts (exit 2, [`NoRoom`]), and a
//! session warns in `rig ctl status` once its disk falls below its reserve
//! (`[disk] reserve_mb` of the process set).
//!
//! What a run may need is [`rig_recording::RecordingBound`] (the recording
//! uncompressed, the most it can be) for `max_duration_s`, plus its
//! outputs. The merge of several parts needs room for one more copy; when
//! there is none the parts stay, nothing is lost, and the summary says so,
//! so that copy is not asked for here. Free space is what an unprivileged
//! writer may use (`f_bavail`), on the filesystem `--out` is (or will be)
//! on.

use std::path::{Path, PathBuf};

use rig_config::RigConfig;
use rig_config::scenario::Scenario;

use crate::set::ProcessSet;

/// `summary.json` (its reserve, `crate::reserve`) and `plot.png` (some
/// 350 kB at its fixed size), rounded up.
pub const OUTPUT_BYTES: u64 = 1024 * 1024;
/// On top of the scenario's ticks: a realtime run's idle ticks before its
/// start and after its end are recorded too.
pub const IDLE_MARGIN: f64 = 1.1;

/// A run that cannot fit on its disk: bad input (exit 2).
#[derive(Debug, thiserror::Error)]
#[error(
    "no room for the run on {}: {} free, but the run may write up to {} ({}): \
     free space there, give a shorter `max_duration_s`, or another --out",
    dir.display(), bytes(*free_bytes), bytes(*needed_bytes), what
)]
pub struct NoRoom {
    pub dir: PathBuf,
    pub free_bytes: u64,
    pub needed_bytes: u64,
    /// How `needed_bytes` was made up.
    pub what: String,
}

/// What a run of `scenario` on `set` writes into its directory at most, and
/// how that was made up.
pub fn needed_bytes(
    config: &RigConfig,
    scenario: &Scenario,
    set: &ProcessSet,
) -> Result<(u64, String), rig_recording::RecordingError> {
    if set.recording == Some(false) {
        return Ok((OUTPUT_BYTES, "no recording: the summary".to_owned()));
    }
    let beating = set
        .processes
        .iter()
        .filter(|p| p.role.code().is_some())
        .count();
    let bound = rig_recording::RecordingBound::new(beating)?;
    let ticks = (scenario.max_duration_s / config.sample_period_s() * IDLE_MARGIN).ceil() as u64;
    let needed = bound.bytes(ticks) + OUTPUT_BYTES;
    let what = format!(
        "a recording of {ticks} ticks at most, {:.0} B each uncompressed: max_duration_s \
         {} s and 10 % for idle ticks; the summary and the plot",
        bound.bytes_per_tick(),
        scenario.max_duration_s,
    );
    Ok((needed, what))
}

/// Refuses a run of `scenario` into `dir` that may not fit there.
pub fn check(
    dir: &Path,
    config: &RigConfig,
    scenario: &Scenario,
    set: &ProcessSet,
) -> anyhow::Result<()> {
    let (needed, what) = needed_bytes(config, scenario, set)?;
    let free = free_bytes(dir)?;
    if free < needed {
        return Err(NoRoom {
            dir: dir.to_owned(),
            free_bytes: free,
            needed_bytes: needed,
            what,
        }
        .into());
    }
    Ok(())
}

/// Refuses a session whose disk is below its reserve from the start.
pub fn check_reserve(dir: &Path, set: &ProcessSet) -> anyhow::Result<()> {
    let free = free_bytes(dir)?;
    let reserve = set.disk.reserve_bytes();
    if free < reserve {
        return Err(NoRoom {
            dir: dir.to_owned(),
            free_bytes: free,
            needed_bytes: reserve,
            what: "the session's reserve, `[disk] reserve_mb` of its process set".to_owned(),
        }
        .into());
    }
    Ok(())
}

/// The warning `rig ctl status` gives once `dir`'s disk is below `reserve`.
pub fn below_reserve(dir: &Path, reserve_bytes: u64) -> Option<String> {
    match free_bytes(dir) {
        Ok(free) if free < reserve_bytes => Some(format!(
            "disk low: {} free on {}, below the session's reserve of {} \
             (`[disk] reserve_mb`); a run that cannot fit is refused",
            bytes(free),
            dir.display(),
            bytes(reserve_bytes)
        )),
        Ok(_) => None,
        Err(e) => Some(format!("disk: {e:#}")),
    }
}

/// Free bytes for an unprivileged writer on the filesystem of `dir`, or of
/// its nearest existing ancestor (a run's directory is made later).
pub fn free_bytes(dir: &Path) -> anyhow::Result<u64> {
    let absolute = std::path::absolute(dir).unwrap_or_else(|_| dir.to_owned());
    let existing = absolute
        .ancestors()
        .find(|p| p.exists())
        .unwrap_or(Path::new("/"));
    let stat = nix::sys::statvfs::statvfs(existing)
        .map_err(|e| anyhow::anyhow!("reading the free space of {}: {e}", existing.display()))?;
    Ok(stat.blocks_available() as u64 * stat.fragment_size() as u64)
}

/// `n` bytes for a person: kB, MB or GB (10^3 steps), three figures.
pub fn bytes(n: u64) -> String {
    let n = n as f64;
    if n < 1e6 {
        format!("{:.1} kB", n / 1e3)
    } else if n < 1e9 {
        format!("{:.1} MB", n / 1e6)
    } else {
        format!("{:.2} GB", n / 1e9)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bytes_are_written_in_kb_mb_or_gb() {
        assert_eq!(bytes(48_000), "48.0 kB");
        assert_eq!(bytes(7_250_000), "7.2 MB");
        assert_eq!(bytes(2_500_000_000), "2.50 GB");
    }

    #[test]
    fn the_free_space_of_a_directory_not_made_yet_is_its_parents() {
        let dir = tempfile::tempdir().expect("tempdir");
        let free_here = free_bytes(dir.path()).expect("free space");
        let free_below = free_bytes(&dir.path().join("not/made/yet")).expect("free space");
        // The same filesystem: within what other writers did in between.
        assert!(free_here.abs_diff(free_below) < 64 * 1024 * 1024);
        assert!(free_here > 0);
    }

    #[test]
    fn a_refusal_names_both_numbers_and_what_to_change() {
        let refusal = NoRoom {
            dir: PathBuf::from("/mnt/small"),
            free_bytes: 48_000,
            needed_bytes: 7_250_000,
            what: "8800 ticks".to_owned(),
        };
        let text = refusal.to_string();
        assert!(text.contains("48.0 kB free"), "{text}");
        assert!(text.contains("up to 7.2 MB"), "{text}");
        assert!(text.contains("max_duration_s"), "{text}");
        assert!(text.contains("/mnt/small"), "{text}");
    }
}
