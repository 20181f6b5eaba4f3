//! `rig campaign`: a matrix of braking tests (scenarios × surfaces × speeds
//! × controllers × any rig key), each run through the real process set in
//! lockstep (or in-process for a quick sweep), judged against the
//! campaign's acceptance criteria, with `results.csv`, `results.json` and a
//! self-contained `report.html`. A set run goes through the run lifecycle
//! in this process, in a session per worker; the in-process runs and the
//! drawing are other binaries beside `rig` (`rig-sim`, `rig-plot`), so
//! that `rig` links no plotting code.
//!
//! A campaign is three steps, so that Slurm (or any batch system) can run
//! the middle one in shards: `plan` writes the run list into a directory,
//! `run --shard I/N` runs every N-th run, `report` merges what the shards
//! wrote. `rig campaign FILE` is the three in one.
//!
//! - [`plan`], the campaign file and its run list.
//! - [`execute`], running the runs (or a shard), several at a time;
//!   [`sessions`], the set runs in sessions; [`metrics`], a run's figures.
//! - [`criteria`], judging a run.
//! - [`merge`], the runs' results into the campaign's, and the verdict.
//! - [`results`], their types, [`baseline`], `--baseline`, a comparison
//!   with an earlier campaign, and the files `results.json` and
//!   `results.csv`: `rig-campaign-results` (tools/campaign/results), which
//!   rig-plot shares.
//! - [`report`], `report.html`, by `rig-plot`.

pub mod cli;
pub mod criteria;
pub mod execute;
pub mod merge;
pub mod metrics;
pub mod plan;
pub mod report;
pub mod sessions;

pub use rig_campaign_results::{baseline, results};
