//! Gripping on the simulator: the library's gripper and grasp detector in the sim-only run of
//! `pick_and_place*.toml`, judged on the plant's truth (the object held, slipping, dropped,
//! released).

use crate::plant_common::*;
use mavarm_sitl::plant::objects::ObjectPhase;
use mavarm_sitl::scenario::{run_offline, OfflineOptions, RunOutput, Scenario};

fn shipped_bravo7() -> (mavarm::config::ArmFile, mavarm_sitl::scenario::SimSetup) {
    let arm = mavarm::config::ArmFile::load(&repo_path("config/arms/bravo7.toml")).unwrap();
    let setup =
        mavarm_sitl::scenario::SimSetup::from_arm(&arm, mavarm::model::SEA_WATER_DENSITY_KG_M3)
            .unwrap();
    (arm, setup)
}

fn run(s: &Scenario) -> RunOutput {
    let (arm, setup) = shipped_bravo7();
    let mut base = s
        .vehicle_base(mavarm::config::to_model::mount_pose(&arm))
        .unwrap();
    run_offline(s, &setup, &mut base, &OfflineOptions::default()).unwrap()
}

fn load(name: &str) -> Scenario {
    Scenario::load(&scenario_path(name)).unwrap()
}

/// When the truth first entered `phase`.
fn first(out: &RunOutput, phase: ObjectPhase) -> Option<f64> {
    out.object_events
        .iter()
        .find(|e| e.phase == phase)
        .map(|e| e.t_s)
}

fn detected(out: &RunOutput, event: &str) -> Vec<f64> {
    out.grasp_events
        .iter()
        .filter(|e| e.event == event)
        .map(|e| e.t_s)
        .collect()
}

#[test]
fn grip_explore() {
    let _rt = crate::realtime::shared();
    for f in ["pick_and_place.toml", "pick_and_place_heavy.toml"] {
        let out = run(&load(f));
        eprintln!("{f}: truth {:?}", out.object_events);
        eprintln!("{f}: detected {:?}", out.grasp_events);
        let last = out.samples.last().unwrap();
        eprintln!("{f}: last err {:?}", last.position_error_m());
    }
}
