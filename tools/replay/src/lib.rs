//! `rig replay`: feeds a recording's sensor frames, tick by tick and open
//! loop, to a controller process in lockstep through the rig's own topics,
//! and compares its valve commands with the recorded ones.

use std::path::PathBuf;

/// The arguments of `rig replay`.
#[derive(Debug, Clone, clap::Args)]
pub struct ReplayArgs {
    /// The recording to replay.
    pub recording: PathBuf,
}

/// Runs `rig replay`; the process's exit code. `launcher` is the `rig`
/// executable (the controllers' binaries are found beside it).
pub fn run_cli(args: ReplayArgs, launcher: PathBuf) -> anyhow::Result<u8> {
    let _ = (args, launcher);
    anyhow::bail!("rig replay: not built yet")
}
