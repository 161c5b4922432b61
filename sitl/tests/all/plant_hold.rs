//! The library's joint hold (`mavarm::control::JointPd`) on the true (mismatched) plant in water, through the devices'
//! current mode and the delayed, quantised sensors.

use crate::plant_common::*;
use mavarm::control::{ControlInput, ControlOutput, Controller, JointPd, JointPdGains, Setpoint};
use mavarm::joints::{JointLimits, JointVec};
use mavarm::model::BaseMotion;
use mavarm::model::Terms;
use mavarm_sitl::io::DeviceMode;
use mavarm_sitl::plant::{BaseMotionSource, FixedBase, Plant, PlantConfig};
use mavarm_sitl::scenario::{Draw, Mismatch};
use nalgebra::Vector3;

fn hold_run(base: &mut dyn BaseMotionSource, seconds: f64) -> (Vec<f64>, Vec<f64>, [f64; 6], f64) {
    let nominal = bravo_params();
    let acts = bravo_actuators();
    let mismatch = Mismatch {
        mass_scale: Draw::Range([0.8, 1.2]),
        inertia_scale: Draw::Range([0.8, 1.2]),
        volume_scale: Draw::Range([0.8, 1.2]),
        friction_scale: Draw::Range([0.8, 1.2]),
        drag_coefficient_scale: Draw::Range([0.8, 1.2]),
        ..Mismatch::default()
    };
    let (true_params, true_acts) = mismatch.apply(&nominal, &acts, 11);
    assert_ne!(true_params, nominal);
    let q0 = vec![std::f64::consts::PI, 2.4, 1.0, 0.0, 2.6, 0.0];
    let target = [3.3, 2.1, 1.4, 0.3, 2.3, 0.4];
    let mut cfg = PlantConfig::new(true_params, true_acts);
    cfg.terms = Terms::all();
    cfg.q0 = q0.clone();
    let mut plant = Plant::new(cfg).unwrap();
    let mut arm = plant.make_sim_arm(&[7, 6, 5, 4, 3, 2], None).unwrap();
    let limits: Vec<JointLimits> = acts.iter().map(|a| a.limits()).collect();
    let model = mavarm::model::Model::new(&nominal).unwrap();
    let gains = JointPdGains::auto(&model, &mut model.workspace(), &q0, &limits).unwrap();
    let mut hold = JointPd::new(&nominal, gains).unwrap();
    let mut out = ControlOutput::zeros(6);
    let setpoint = Setpoint::hold(JointVec::from_slice(&target).unwrap());
    // the controller's gravity: the nominal model's default (the arm level)
    let g_base = nominal.gravity_base_default;
    let mut last_t: Option<f64> = None;
    let steps = (seconds / plant.dt_s()).round() as usize;
    let mut max_current: f64 = 0.0;
    for s in 0..steps {
        if s % 10 == 0 {
            // 200 Hz controller on the measured state
            let q: Vec<f64> = arm.devices.iter().map(|d| d.position).collect();
            let qd: Vec<f64> = arm.devices.iter().map(|d| d.velocity).collect();
            let (q, qd) = (
                JointVec::from_slice(&q).unwrap(),
                JointVec::from_slice(&qd).unwrap(),
            );
            let t = plant.time_s();
            let bm = BaseMotion::fixed(g_base);
            let input = ControlInput {
                dt_s: last_t.map_or(0.0, |l| t - l),
                q: &q,
                qd: &qd,
                tau_measured: &JointVec::zeros(6),
                base: &bm,
                setpoint: &setpoint,
                sensor_wrench: None,
            };
            last_t = Some(t);
            hold.update(&input, &mut out).unwrap();
            for k in 0..6 {
                let tau = limits[k].clamp_effort(out.torque_nm[k]);
                let i = limits[k].clamp_current(tau / acts[k].torque_per_amp_nm_per_a);
                arm.devices[k].mode = DeviceMode::Current(i);
                max_current = max_current.max(i.abs() / acts[k].current_max_a);
            }
        }
        plant.step(&mut arm, base).unwrap();
    }
    (plant.q().to_vec(), plant.qd().to_vec(), target, max_current)
}

#[test]
fn hold_reaches_and_keeps_a_joint_target_in_water_with_mismatch() {
    let _rt = crate::realtime::shared();
    let mut base = FixedBase::with_gravity(Vector3::new(
        0.0,
        0.0,
        -mavarm::model::STANDARD_GRAVITY_M_S2,
    ));
    let (q, qd, target, imax) = hold_run(&mut base, 5.0);
    let errs: Vec<f64> = (0..6).map(|k| q[k] - target[k]).collect();
    println!("joint hold errors (rad): {errs:?}");
    // With the identified Bravo 7 friction (static about 10 N·m per joint) the PD hold stops
    // wherever its torque falls below the breakaway torque: inside a stiction band of
    // about τ_static / Kp (0.016 rad measured on joint E), not at the target.
    for k in 0..6 {
        assert!(
            (q[k] - target[k]).abs() < 0.025,
            "joint {k}: q = {} target {}",
            q[k],
            target[k]
        );
        assert!(qd[k].abs() < 0.02, "joint {k} still moving: {}", qd[k]);
    }
    assert!(imax <= 1.0 + 1e-12);
}

#[test]
fn hold_keeps_the_target_while_the_vehicle_heaves_and_pitches() {
    let _rt = crate::realtime::shared();
    let (q, _, target, _) = hold_run(&mut waves(), 6.0);
    for k in 0..6 {
        assert!(
            (q[k] - target[k]).abs() < 0.03,
            "joint {k}: q = {} target {}",
            q[k],
            target[k]
        );
    }
}

fn alpha5() -> (mavarm::model::Model, Vec<JointLimits>) {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let arm = mavarm::config::ArmFile::load(&root.join("config/arms/alpha5.toml")).unwrap();
    let setup =
        mavarm_sitl::scenario::SimSetup::from_arm(&arm, mavarm::model::SEA_WATER_DENSITY_KG_M3)
            .unwrap();
    let limits = setup.actuators.iter().map(|a| a.limits()).collect();
    (mavarm::model::Model::new(&setup.nominal).unwrap(), limits)
}

/// On the 4-joint Alpha 5 a full 6-D pose is out of reach: the weighted 6-D IK gives up tool
/// position for orientation, position-first keeps the position exact and still matches what the
/// wrist roll can (better than ignoring the orientation).
#[test]
fn position_first_ik_keeps_the_position_and_uses_the_wrist_roll() {
    let _rt = crate::realtime::shared();
    use mavarm::control::{ik_dls, rotation_error, IkOptions, OrientationMode};
    let (model, limits) = alpha5();
    let mut ws = model.workspace();
    // a reachable point in front of the arm (base frame), and a rotation it cannot fully take:
    // the pose of another posture, turned 0.4 rad about base y
    let q_goal = [3.0, 0.6, 2.0, 2.2];
    let goal = model.forward_kinematics(&q_goal, &mut ws).unwrap();
    let r_target =
        nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), 0.4).into_inner() * goal.rotation;
    let p_target = goal.translation + Vector3::new(0.01, -0.02, 0.015);
    let q0 = [std::f64::consts::PI, 0.9, 1.6, 1.0];
    let solve = |rot: Option<&nalgebra::Matrix3<f64>>, position_first: bool| {
        let mut ws = model.workspace();
        let opt = IkOptions {
            orientation: if position_first {
                OrientationMode::PositionFirst
            } else {
                OrientationMode::Full
            },
            ..IkOptions::default()
        };
        let s = ik_dls(&model, &mut ws, &q0, &p_target, rot, &limits, &opt).unwrap();
        let pose = model.forward_kinematics(&s.q[..4], &mut ws).unwrap();
        let o = rotation_error(&(r_target * pose.rotation.transpose())).norm();
        ((p_target - pose.translation).norm(), o, s)
    };
    let (p_free, o_free, _) = solve(None, false);
    let (p_full, _, _) = solve(Some(&r_target), false);
    let (p_pf, o_pf, s_pf) = solve(Some(&r_target), true);
    assert!(
        p_free < 1e-4,
        "position-only IK reaches the point: {p_free}"
    );
    assert!(
        p_full > 5e-3,
        "the weighted 6-D IK trades position away: {p_full}"
    );
    assert!(p_pf < 1e-4, "position first: {p_pf} m");
    assert!(
        o_pf < o_free - 0.05,
        "the wrist roll takes what it can of the orientation: {o_pf} vs {o_free} rad"
    );
    assert!((s_pf.orientation_error_rad - o_pf).abs() < 1e-6);
    // what is left is out of the arm's reach: it is not a failure to converge
    assert!(s_pf.converged, "{s_pf:?}");
    assert!(o_pf > 0.1);
}

/// Position-first on an arm that CAN take the pose (the 6-joint Bravo) reaches both.
#[test]
fn position_first_ik_reaches_a_reachable_pose_fully() {
    let _rt = crate::realtime::shared();
    use mavarm::control::{ik_dls, IkOptions, OrientationMode};
    let model = mavarm::model::Model::new(&bravo_params()).unwrap();
    let limits: Vec<_> = bravo_actuators().iter().map(|a| a.limits()).collect();
    let mut ws = model.workspace();
    let goal = model
        .forward_kinematics(&[3.3, 2.1, 1.4, 0.3, 2.3, 0.4], &mut ws)
        .unwrap();
    let opt = IkOptions {
        orientation: OrientationMode::PositionFirst,
        ..IkOptions::default()
    };
    let s = ik_dls(
        &model,
        &mut ws,
        &[std::f64::consts::PI, 2.4, 1.0, 0.0, 2.6, 0.0],
        &goal.translation,
        Some(&goal.rotation),
        &limits,
        &opt,
    )
    .unwrap();
    assert!(s.position_error_m < 1e-4, "{s:?}");
    assert!(s.orientation_error_rad < 1e-3, "{s:?}");
}

/// The rotation error is finite at (and near) the identity, where `acos` of a trace rounded past
/// 3 gives NaN, and matches the axis-angle of the rotation elsewhere, up to a half turn.
#[test]
fn rotation_error_is_the_rotation_vector_and_finite_at_the_identity() {
    let _rt = crate::realtime::shared();
    use mavarm::control::rotation_error;
    use nalgebra::{Matrix3, Rotation3, Unit};
    // a product that is the identity up to rounding
    let r = Rotation3::from_euler_angles(0.3, -1.2, 2.0).into_inner();
    let near_i: Matrix3<f64> = r * r.transpose() * (1.0 + 1e-15);
    let v = rotation_error(&near_i);
    assert!(v.iter().all(|x| x.is_finite()) && v.norm() < 1e-12, "{v:?}");
    let axis = Unit::new_normalize(Vector3::new(0.3, -0.5, 0.8));
    for angle in [1e-9, 1e-4, 0.3, 1.5, 3.0, std::f64::consts::PI - 1e-7] {
        let m = Rotation3::from_axis_angle(&axis, angle).into_inner();
        let v = rotation_error(&m);
        assert!(
            (v - axis.into_inner() * angle).norm() < 1e-6 * (1.0 + angle),
            "angle {angle}: {v:?}"
        );
    }
}

/// The phase tracker's first target is the start posture itself (it was NaN when the IK's
/// rotation error took `acos` of a trace rounded past 3).
#[test]
fn phase_tracker_starts_at_the_initial_posture() {
    let _rt = crate::realtime::shared();
    let s = mavarm_sitl::scenario::Scenario::load(&scenario_path("contact.toml")).unwrap();
    let limits: Vec<_> = bravo_actuators().iter().map(|a| a.limits()).collect();
    let model = mavarm::model::Model::new(&bravo_params()).unwrap();
    let mut tr = mavarm_sitl::targets::PhaseTracker::new(&s, model, limits).unwrap();
    let t = tr.update(&s, 0.0, &mount()).unwrap();
    for k in 0..6 {
        assert!(
            (t.q_rad[k] - s.initial.joint_positions_rad[k]).abs() < 1e-3,
            "joint {k}: {:?}",
            &t.q_rad[..6]
        );
    }
}

/// The phase targets in operational space: the tool target in the BASE frame (the world-frame
/// target seen from the mounted base), its rotation where the phase's orientation counts, and in
/// the contact phase the force set-point along the wall's normal, into the wall, base frame.
#[test]
fn phase_tracker_gives_the_tool_target_and_the_force_along_the_wall_normal() {
    let _rt = crate::realtime::shared();
    let s = mavarm_sitl::scenario::Scenario::load(&scenario_path("contact.toml")).unwrap();
    let limits: Vec<_> = bravo_actuators().iter().map(|a| a.limits()).collect();
    let model = mavarm::model::Model::new(&bravo_params()).unwrap();
    let mut tr = mavarm_sitl::targets::PhaseTracker::new(&s, model, limits).unwrap();
    let t_wb = mount();
    // the approach: a tool target, no force
    let t = tr.update(&s, 1.0, &t_wb).unwrap();
    let tool = t.tool.expect("approach tool target");
    let world = t.tool_m.unwrap();
    let back = t_wb
        .transform_point(&nalgebra::Point3::from(tool.position_m))
        .coords;
    assert!(
        (back - world).norm() < 1e-9,
        "base {:?} world {world:?}",
        tool.position_m
    );
    assert!(
        tool.rotation.is_some(),
        "6 joints, tool_rpy_rad given: the rotation counts"
    );
    assert!(tool.velocity_m_s.norm() > 1e-4, "moving along the approach");
    assert!(t.force.is_none());
    // the contact phase: 10 N into the wall, whose outward normal is -x in the world
    let mut last = None;
    let mut k = 0.0;
    while k <= 7.0 {
        last = Some(tr.update(&s, 5.0 + k, &t_wb).unwrap());
        k += 0.5;
    }
    let t = last.unwrap();
    let f = t.force.expect("the contact phase has a force set-point");
    assert_eq!(f.force_n, 10.0);
    let into_wall_base = t_wb.inverse_transform_vector(&Vector3::new(1.0, 0.0, 0.0));
    assert!(
        (f.direction - into_wall_base).norm() < 1e-9,
        "{:?}",
        f.direction
    );
    // the retract: no force again
    let t = tr.update(&s, 15.0, &t_wb).unwrap();
    assert!(t.force.is_none() && t.tool.is_some());
}

#[test]
fn friction_as_model_gives_the_true_arm_the_models_friction_and_keeps_the_other_draws() {
    let nominal = bravo_params();
    let acts = bravo_actuators();
    let drawn = Mismatch {
        mass_scale: Draw::Range([0.8, 1.2]),
        friction_scale: Draw::Range([0.8, 1.2]),
        torque_constant_scale: Draw::Range([0.9, 1.1]),
        ..Mismatch::default()
    };
    let exact = Mismatch {
        friction_as_model: true,
        ..drawn.clone()
    };
    let (p_drawn, a_drawn) = drawn.apply(&nominal, &acts, 3);
    let (p_exact, a_exact) = exact.apply(&nominal, &acts, 3);
    for k in 0..6 {
        let (n, d, e) = (&nominal.joints[k], &p_drawn.joints[k], &p_exact.joints[k]);
        // the drawn run's friction differs from the model's, the exact one's is the model's
        assert_ne!(d.friction_coulomb, n.friction_coulomb, "joint {k}");
        assert_eq!(e.friction_coulomb, n.friction_coulomb, "joint {k}");
        assert_eq!(e.friction_viscous, n.friction_viscous, "joint {k}");
        // no breakaway above the Coulomb level (the drawn arm has the identified 10 N·m)
        assert_eq!(
            a_exact[k].friction_static_nm, n.friction_coulomb,
            "joint {k}"
        );
        assert!(a_drawn[k].friction_static_nm > 1.3 * d.friction_coulomb * 0.99);
        // the other draws are the same for the seed
        assert_eq!(e.bodies[0].mass_kg, d.bodies[0].mass_kg, "joint {k}");
        assert_eq!(
            a_exact[k].torque_per_amp_nm_per_a, a_drawn[k].torque_per_amp_nm_per_a,
            "joint {k}"
        );
    }
}
