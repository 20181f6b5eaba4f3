use rig_shared::{config::*, control::*, scenario::*, sim::*};
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let mut sc = Scenario::load(&a[1]).unwrap();
    let src = ConfigSource::read("config/rig.toml").unwrap();
    let cfg = sc.rig_config(&src, &[]).unwrap();
    let swap = a.get(2).map(|s| s.as_str());
    if swap == Some("sr2rb") {
        sc.controller = ControllerKind::SlipRegulator;
    }
    let mut sim = Simulation::new(cfg.clone(), &sc);
    let mut w = String::new();
    while !sim.finished() {
        let r = sim.step();
        if r.tick == 1500 && swap == Some("sr2rb") {
            sim.swap_controller(abs::controller(ControllerKind::RuleBased, &cfg));
        }
        w += &format!(
            "{:.3} {} {} {:.3} {:.3} {:.4} {:.1} {:.1} {:.5} {} {}\n",
            r.time_s,
            r.phase.as_str(),
            r.valves.as_str(),
            r.drum_speed_m_per_s,
            r.wheel_speed_m_per_s,
            r.slip,
            r.brake_pressure_bar,
            r.load_cell_force_n,
            r.actuator_position_m,
            r.force_saturated as u8,
            r.on_end_stop as u8
        );
    }
    std::fs::write("/tmp/dbg.txt", w).unwrap();
}
