//! The paper's gain sweeps (Figs. 6 and 7) on the shipped configuration.

use rig_config::{ConfigSource, ReferenceMode};
use rig_stability::locus::{self, Locus};

fn sweep(param: &str, mode: ReferenceMode, from: f64, to: f64, steps: usize) -> Locus {
    let source = ConfigSource::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/rig.toml"
    ))
    .expect("shipped config");
    locus::sweep(&source, &[], param, mode, &locus::linspace(from, to, steps)).expect("valid sweep")
}

#[test]
fn position_mode_is_unstable_for_every_kpp_from_near_zero_to_240_per_second() {
    // Fig. 6: K_PP "from a very small value to about 240/s".
    let locus = sweep("drive.kpp", ReferenceMode::Position, 0.1, 240.0, 600);
    let unstable = locus.unstable_steps(1e-9);
    assert_eq!(
        unstable.len(),
        locus.values.len(),
        "stable somewhere in the K_PP range"
    );
    // At every step it is a real right-half-plane root, not rounding near zero.
    for s in 0..locus.values.len() {
        let worst = locus
            .traces
            .iter()
            .map(|t| t[s].re)
            .fold(f64::NEG_INFINITY, f64::max);
        assert!(worst > 1e-3, "K_PP = {}: max Re = {worst}", locus.values[s]);
    }
}

#[test]
fn velocity_mode_is_stable_for_every_kpv_from_0_2e6_to_2_4e6() {
    // Fig. 7: K_PV from ~0.2e6 to ~2.4e6 N s/m leaves every root in the left half plane.
    let locus = sweep("drive.kpv", ReferenceMode::Velocity, 0.2e6, 2.4e6, 600);
    assert!(locus.unstable_steps(1e-9).is_empty());
    for trace in &locus.traces {
        assert!(trace.iter().all(|e| e.re < 0.0));
    }
}

#[test]
fn each_trace_moves_continuously_across_the_sweep() {
    // Matched traces step by little between adjacent gains; re-sorting at each
    // step would make a trace jump between eigenvalues far apart.
    let locus = sweep("drive.kpv", ReferenceMode::Velocity, 0.2e6, 2.4e6, 400);
    for (i, trace) in locus.traces.iter().enumerate() {
        for pair in trace.windows(2) {
            let step = (pair[1] - pair[0]).norm();
            assert!(
                step < 0.05 * pair[0].norm().max(1.0),
                "trace {i} jumps {step}"
            );
        }
    }
}
