//! `report.html`: drawn by `rig-plot campaign DIR` from the `results.json`
//! just written, in a process of its own, so that `rig` links no plotting
//! code. The page follows from `results.json` alone (see rig-plot's
//! `campaign` module): the same results give the same bytes.

use std::path::Path;
use std::process::{Command, Stdio};

use rig_supervisor::binaries::{self, PLOT_TOOL};

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// Its cause is its `source()` alone, so that a chain names it once.
    #[error("report.html not written: cannot start {tool}")]
    Start {
        tool: String,
        source: std::io::Error,
    },
    #[error("report.html not written: {tool} campaign {dir} failed ({status}): {stderr}")]
    Failed {
        tool: String,
        dir: String,
        status: String,
        stderr: String,
    },
}

/// Writes `dir/report.html` with the rig-plot beside `launcher`.
pub fn write_report(launcher: &Path, dir: &Path) -> Result<(), ReportError> {
    let tool = binaries::resolve(launcher, PLOT_TOOL);
    let output = Command::new(&tool)
        .arg("campaign")
        .arg(dir)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .output()
        .map_err(|source| ReportError::Start {
            tool: tool.display().to_string(),
            source,
        })?;
    if output.status.success() {
        return Ok(());
    }
    let stderr = String::from_utf8_lossy(&output.stderr);
    let stderr = stderr.trim();
    Err(ReportError::Failed {
        tool: tool.display().to_string(),
        dir: dir.display().to_string(),
        status: output.status.to_string(),
        stderr: stderr.strip_prefix("error: ").unwrap_or(stderr).to_owned(),
    })
}
