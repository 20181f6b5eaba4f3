//! The command line of `rig campaign`.

use std::path::PathBuf;

/// The arguments of `rig campaign`.
#[derive(Debug, Clone, clap::Args)]
pub struct CampaignArgs {
    /// The campaign file.
    pub campaign: PathBuf,
}

/// Runs `rig campaign`; the process's exit code. `launcher` is the `rig`
/// executable, which runs each test.
pub fn run_cli(args: CampaignArgs, launcher: PathBuf) -> anyhow::Result<u8> {
    let _ = (args, launcher);
    anyhow::bail!("rig campaign: not built yet")
}
