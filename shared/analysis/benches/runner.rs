//! Simulated seconds per wall second of the in-process runner.
//!
//! `cargo bench -p rig-analysis --bench runner [-- NAME ...]`, NAME a scenario
//! in config/scenarios (default abs-stop).
//!
//! Runs each scenario (default: abs-stop) 50 times after 5 warm-up runs and
//! prints the distribution of the real-time factor. The machine is a noisy
//! VM, so it reports percentiles, not one number.

use std::time::Instant;

use rig_analysis::sim::Simulation;
use rig_config::ConfigSource;
use rig_config::scenario::Scenario;

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut names: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    if names.is_empty() {
        names.push("abs-stop".to_owned());
    }
    let paths = names
        .iter()
        .map(|n| format!("{ROOT}/config/scenarios/{n}.toml"));
    let source = ConfigSource::read(format!("{ROOT}/config/rig.toml"))?;
    for path in paths {
        let scenario = Scenario::load(&path)?;
        let config = scenario.rig_config(&source, &[])?;
        let mut factors = Vec::new();
        let mut ticks = 0;
        for run in 0..55 {
            let start = Instant::now();
            let records = Simulation::new(config.clone(), &scenario).run(|_, _| {});
            let wall_s = start.elapsed().as_secs_f64();
            ticks = records.len();
            if run >= 5 {
                factors.push(ticks as f64 * config.sample_period_s() / wall_s);
            }
        }
        factors.sort_by(f64::total_cmp);
        let at = |q: f64| factors[((factors.len() - 1) as f64 * q).round() as usize];
        println!(
            "{}: {} ticks ({:.3} s simulated), real-time factor over {} runs: min {:.0}x, p10 {:.0}x, median {:.0}x, p90 {:.0}x, max {:.0}x",
            scenario.name,
            ticks,
            ticks as f64 * config.sample_period_s(),
            factors.len(),
            at(0.0),
            at(0.1),
            at(0.5),
            at(0.9),
            at(1.0)
        );
    }
    Ok(())
}
