//! `replay.png`: drawn by `rig-plot replay OUT` from the `commands.csv` just
//! written, in a process of its own, so that `rig` links no plotting code;
//! the tick period and the texts go on its command line.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use rig_supervisor::binaries::{self, PLOT_TOOL};

use crate::ReplayError;

/// What the plot shows besides the traces.
pub struct PlotText {
    pub title: String,
    pub subtitle: String,
    pub replayed_label: String,
}

/// The rig-plot beside `launcher` (under cargo built first), before
/// anything runs; a missing one is bad input naming it.
pub fn tool(launcher: &Path) -> Result<PathBuf, ReplayError> {
    let missing = |problem: String| ReplayError::Tool {
        tool: PLOT_TOOL.to_owned(),
        problem,
    };
    binaries::build_if_under_cargo(launcher, &[PLOT_TOOL])
        .map_err(|e| missing(format!("{e:#}")))?;
    binaries::check(launcher, PLOT_TOOL).map_err(missing)
}

/// Draws `dir/replay.png` from `dir/commands.csv` with `tool`.
pub fn draw(tool: &Path, dir: &Path, period_s: f64, text: &PlotText) -> Result<(), ReplayError> {
    let png = dir.join("replay.png");
    let failed = |detail: String| ReplayError::Plot {
        path: png.clone(),
        detail,
    };
    // `{}` of an f64 reads back as the same f64.
    let output = Command::new(tool)
        .arg("replay")
        .arg(dir)
        .args(["--period-s", &period_s.to_string()])
        .args(["--title", &text.title])
        .args(["--subtitle", &text.subtitle])
        .args(["--replayed-label", &text.replayed_label])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .output()
        .map_err(|e| failed(format!("cannot start {}: {e}", tool.display())))?;
    if output.status.success() {
        return Ok(());
    }
    let stderr = String::from_utf8_lossy(&output.stderr);
    let stderr = stderr.trim();
    Err(failed(format!(
        "{} replay failed ({}): {}",
        tool.display(),
        output.status,
        stderr.strip_prefix("error: ").unwrap_or(stderr)
    )))
}
