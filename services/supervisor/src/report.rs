//! Placeholder until the output helper's module lands.
use std::path::Path;

use crate::rig_test::TestSummary;

pub fn short_summary(summary: &TestSummary, out_dir: &Path) -> String {
    format!(
        "result {:?}\nstopping distance {:?} m\nfiles {}\n",
        summary.test_outcome,
        summary.summary.stopping_distance_m,
        out_dir.display()
    )
}
