//! The room the logger holds on its disk for closing its recording: a
//! file of zeros beside the part ([`reserve_path`]), at least as large as
//! what closing the part needs ([`rig_recording::RecordingWriter::closing_bytes`]),
//! grown as the part grows and released on a full disk right before the part
//! is closed ([`rig_recording::TornRecording`]).
//!
//! It grows rather than being sized for the whole run up front: how many
//! chunks a run makes depends on its wall time as well as its ticks (a chunk
//! every [`crate::FLUSH_INTERVAL`]), which a slow lockstep run or a session
//! does not bound.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Grown by this much beyond the need at a time: a write every few
/// hundred chunks, not every flush.
pub const GROWTH_BYTES: u64 = 32 * 1024;
/// Grown once less than this is left beyond the need: more than a disk's
/// allocation unit (a 4 kB page on tmpfs) and a few seconds of chunks.
pub const SLACK_BYTES: u64 = 8 * 1024;

pub use rig_recording::reserve_path;

/// The reserve file; removed when released or dropped.
pub struct Reserve {
    path: PathBuf,
    file: Option<File>,
    held_bytes: u64,
}

impl Reserve {
    /// Holds at least `need` bytes beside `part` (the file is created
    /// even if the disk cannot give them: what it got is held).
    pub fn hold(part: &Path, need: u64) -> std::io::Result<Reserve> {
        let path = reserve_path(part);
        let file = File::create(&path)?;
        let mut reserve = Reserve {
            path,
            file: Some(file),
            held_bytes: 0,
        };
        reserve.ensure(need)?;
        Ok(reserve)
    }

    /// The bytes held.
    pub fn held_bytes(&self) -> u64 {
        self.held_bytes
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Grows the reserve to `need` plus [`GROWTH_BYTES`] once less than
    /// [`SLACK_BYTES`] beyond `need` is held. A disk that cannot give it
    /// fails with its error (ENOSPC: the disk is full); what was written
    /// stays held.
    pub fn ensure(&mut self, need: u64) -> std::io::Result<()> {
        if self.held_bytes >= need + SLACK_BYTES {
            return Ok(());
        }
        let Some(file) = self.file.as_mut() else {
            return Ok(());
        };
        // Written, not `set_len`: a sparse file holds no blocks.
        const ZEROS: [u8; 4096] = [0; 4096];
        let target = need + GROWTH_BYTES;
        while self.held_bytes < target {
            let n = (target - self.held_bytes).min(ZEROS.len() as u64) as usize;
            let written = file.write(&ZEROS[..n])?;
            if written == 0 {
                return Err(std::io::ErrorKind::WriteZero.into());
            }
            self.held_bytes += written as u64;
        }
        Ok(())
    }

    /// Gives the space back (removes the file).
    pub fn release(&mut self) {
        if self.file.take().is_some() {
            if let Err(e) = std::fs::remove_file(&self.path) {
                tracing::warn!(path = %self.path.display(), error = %e, "reserve not removed");
            }
            self.held_bytes = 0;
        }
    }
}

impl Drop for Reserve {
    fn drop(&mut self) {
        self.release();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reserve_holds_its_need_and_more_grows_when_the_slack_is_used_and_is_removed_on_release() {
        let dir = tempfile::tempdir().expect("tempdir");
        let part = dir.path().join("recording.part03.mcap");
        let mut reserve = Reserve::hold(&part, 10_000).expect("held");
        let path = dir.path().join(".recording.part03.mcap.reserve");
        assert_eq!(reserve.path(), path);
        let len = || std::fs::metadata(&path).expect("reserve file").len();
        assert_eq!(reserve.held_bytes(), 10_000 + GROWTH_BYTES);
        assert_eq!(len(), reserve.held_bytes());
        // Within the slack: no write.
        reserve
            .ensure(10_000 + GROWTH_BYTES - SLACK_BYTES)
            .expect("ok");
        assert_eq!(len(), 10_000 + GROWTH_BYTES);
        reserve
            .ensure(10_001 + GROWTH_BYTES - SLACK_BYTES)
            .expect("grows");
        assert_eq!(len(), 10_001 + 2 * GROWTH_BYTES - SLACK_BYTES);
        reserve.release();
        assert!(!path.exists());
        assert_eq!(reserve.held_bytes(), 0);
    }

    #[test]
    fn a_reserve_that_the_disk_cannot_give_fails_with_the_disks_error() {
        // /dev/full: every write fails with ENOSPC, as on a full disk.
        let mut reserve = Reserve {
            path: PathBuf::from("/dev/full"),
            file: Some(
                File::options()
                    .write(true)
                    .open("/dev/full")
                    .expect("/dev/full"),
            ),
            held_bytes: 0,
        };
        let err = reserve.ensure(1000).expect_err("no room");
        assert_eq!(err.kind(), std::io::ErrorKind::StorageFull, "{err}");
        assert_eq!(reserve.held_bytes(), 0);
        // Not removed: it is no file of ours.
        reserve.file = None;
    }
}
