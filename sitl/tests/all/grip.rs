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

/// When the phase named `name` begins, s.
fn phase_start(s: &Scenario, name: &str) -> f64 {
    s.phase
        .iter()
        .take_while(|p| p.name != name)
        .map(|p| p.duration_s)
        .sum()
}

#[test]
fn pick_and_place_grasps_carries_places_and_releases_the_bag() {
    let _rt = crate::realtime::shared();
    let s = load("pick_and_place.toml");
    let out = run(&s);
    // the truth: held once, never dropped, released at the place
    let held = first(&out, ObjectPhase::Held).expect("the jaws closed on the bag");
    assert!(
        held > phase_start(&s, "grasp") && held < phase_start(&s, "lift"),
        "{held}"
    );
    assert_eq!(
        first(&out, ObjectPhase::Dropped),
        None,
        "{:?}",
        out.object_events
    );
    let released = first(&out, ObjectPhase::Released).expect("released");
    assert!(released >= phase_start(&s, "release"), "{released}");
    // the detector: one grasp within 100 ms of the stall, of the bag's width; no loss
    let grasped = detected(&out, "grasped");
    assert_eq!(grasped.len(), 1, "{:?}", out.grasp_events);
    let delay = grasped[0] - held;
    assert!(
        (0.0..=0.1).contains(&delay),
        "grasp told {delay} s after the stall"
    );
    let width = out.grasp_events[0].width_m;
    assert!((width - 0.007).abs() < 1e-3, "width {width}");
    assert!(detected(&out, "lost").is_empty(), "{:?}", out.grasp_events);
    // carried: where it was let go is the place target's tool point
    let ev = out
        .object_events
        .iter()
        .rev()
        .find(|e| e.phase == ObjectPhase::Released);
    assert!(ev.is_some_and(|e| e.slip_m < 0.002), "{ev:?}");
    eprintln!(
        "pick_and_place: stall at {held:.4} s, grasp told at {:.4} s ({:.0} ms), width {:.2} mm",
        grasped[0],
        delay * 1e3,
        width * 1e3
    );
}

#[test]
fn a_bag_too_heavy_for_the_grip_slips_out_and_its_loss_is_told() {
    let _rt = crate::realtime::shared();
    let s = load("pick_and_place_heavy.toml");
    let out = run(&s);
    let lift = phase_start(&s, "lift");
    // grasped on its ledge, then out of the fingers once lifted
    let grasped = detected(&out, "grasped");
    assert_eq!(grasped.len(), 1, "{:?}", out.grasp_events);
    assert!(grasped[0] < lift);
    let dropped = first(&out, ObjectPhase::Dropped).expect("the bag must slip out");
    assert!(dropped > lift, "{dropped}");
    let slipping = out
        .object_events
        .iter()
        .find(|e| e.phase == ObjectPhase::Slipping && e.t_s > lift)
        .map(|e| e.t_s)
        .expect("slipping");
    // the loss told within 100 ms of the bag leaving the fingers
    let lost = detected(&out, "lost");
    assert_eq!(lost.len(), 1, "{:?}", out.grasp_events);
    let delay = lost[0] - dropped;
    assert!(
        (0.0..=0.1).contains(&delay),
        "loss told {delay} s after the drop"
    );
    eprintln!(
        "pick_and_place_heavy: slipping from {slipping:.4} s, out of the fingers at {dropped:.4} s \
         (10 mm of slide), loss told at {:.4} s ({:.0} ms after it was out)",
        lost[0],
        delay * 1e3
    );
}

#[test]
fn the_jaws_closing_on_nothing_or_left_alone_tell_no_grasp() {
    let _rt = crate::realtime::shared();
    let mut s = load("pick_and_place.toml");
    s.object.clear();
    let out = run(&s);
    assert!(
        detected(&out, "grasped").is_empty(),
        "{:?}",
        out.grasp_events
    );
    assert_eq!(
        detected(&out, "closed_empty").len(),
        1,
        "{:?}",
        out.grasp_events
    );
    assert!(out.object_events.is_empty());
    // a free-motion scenario without jaw actions: the gripper is never used
    let mut t = load("tracking.toml");
    t.duration_s = Some(2.0);
    assert!(run(&t).grasp_events.is_empty());
}
