//! Every figure rigstack draws, and `rig-plot`, the one binary that draws
//! them: a braking test's `plot.png` ([`test_plot`]), a campaign's
//! `report.html` with its inline SVG plots ([`campaign`]) and a replay's
//! `replay.png` ([`replay`]), with the text in a built-in font ([`fonts`]).
//!
//! `rig` calls the binary for all three, so that the supervisor, which runs
//! at real-time priority on the rig PC, links no plotting, font or image
//! code (tests/linking.rs checks it). The data types are defined once,
//! where the data are made: a campaign's results in `rig-campaign-results`
//! (which `rig campaign` writes `results.json` with, and the report reads it
//! with), a replay's comparison in `rig-replay` (whose `commands.csv` the
//! replay's plot is drawn from).

pub mod campaign;
pub mod fonts;
pub mod replay;
pub mod test_plot;
