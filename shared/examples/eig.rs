use rig_shared::{config::*, sampled, scenario::*};
fn main() {
    let sc = Scenario::load("config/scenarios/position-mode-divergence.toml").unwrap();
    let src = ConfigSource::read("config/rig.toml").unwrap();
    let cfg = sc.rig_config(&src, &[]).unwrap();
    let r = sampled::analyse(&cfg, ReferenceMode::Position, 0);
    let t = cfg.sample_period_s();
    let mut e = r.eigenvalues.clone();
    e.sort_by(|a, b| b.norm().total_cmp(&a.norm()));
    for m in e.iter().take(6) {
        println!(
            "|mu|={:.6} growth={:.3} freq={:.3} rad/s",
            m.norm(),
            m.norm().ln() / t,
            m.arg() / t
        );
    }
}
