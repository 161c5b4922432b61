mod plant_common;
use mavarm_sitl::scenario::Scenario;
use mavarm_sitl::targets::PhaseTracker;
use mavarm::model::Model;
use plant_common::*;
#[test]
fn scratch() {
    let s = Scenario::load(&scenario_path("contact.toml")).unwrap();
    let setup = bravo_setup();
    let limits: Vec<_> = setup.actuators.iter().map(|a| a.position_limits_rad).collect();
    let mut tr = PhaseTracker::new(&s, Model::new(&setup.nominal).unwrap(), limits).unwrap();
    let t0 = nalgebra::Isometry3::identity();
    for k in 0..5 {
        let t = tr.update(&s, k as f64 * 0.005, &t0).unwrap();
        println!("{:?}", t);
    }
}
