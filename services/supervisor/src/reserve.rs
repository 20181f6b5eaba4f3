//! The disk space a run holds for its `summary.json`.

use std::path::PathBuf;

/// Space held in the output directory for `summary.json` while the run
/// fills the disk, released just before the summary is written, so a full
/// disk still gets its summary saying so.
const SUMMARY_RESERVE_BYTES: usize = 64 * 1024;

/// The reserve file; removed when dropped (every way out of a run).
pub struct SummaryReserve(Option<PathBuf>);

impl SummaryReserve {
    pub fn hold(out_dir: &std::path::Path) -> Self {
        let path = out_dir.join(".summary.reserve");
        match std::fs::write(&path, vec![0u8; SUMMARY_RESERVE_BYTES]) {
            Ok(()) => SummaryReserve(Some(path)),
            Err(e) => {
                tracing::warn!(path = %path.display(), error = %e, "no space held for the summary");
                let _ = std::fs::remove_file(&path);
                SummaryReserve(None)
            }
        }
    }

    pub fn release(&mut self) {
        if let Some(path) = self.0.take() {
            let _ = std::fs::remove_file(path);
        }
    }
}

impl Drop for SummaryReserve {
    fn drop(&mut self) {
        self.release();
    }
}
