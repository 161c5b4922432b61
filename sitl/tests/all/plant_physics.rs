//! Physics of the simulated plant against closed forms.

use mavarm::model::{
    sample, BodySpec, Cylinder, JointKind, JointSpec, ModelParams, Terms, WaterParams,
};
use mavarm_sitl::contact::{ContactFrame, Environment, Obstacle, Shape, SurfaceParams};
use mavarm_sitl::io::{DeviceMode, SimArm};
use mavarm_sitl::plant::{mechanical_energy, ActuatorSpec, FixedBase, Plant, PlantConfig};
use nalgebra::{Isometry3, Matrix3, Vector3};

const G: f64 = 9.81;

#[allow(clippy::too_many_arguments)]
/// One joint carrying one solid cylinder (axis `axis`, centre `center`) of mass `mass`.
fn one_body(
    kind: JointKind,
    mass: f64,
    r: f64,
    len: f64,
    axis: Vector3<f64>,
    center: Vector3<f64>,
    fv: f64,
    fc: f64,
) -> ModelParams {
    let aat = axis * axis.transpose();
    let i_ax = 0.5 * mass * r * r;
    let i_tr = mass * (3.0 * r * r + len * len) / 12.0;
    let inertia = aat * i_ax + (Matrix3::identity() - aat) * i_tr;
    ModelParams {
        joints: vec![JointSpec {
            name: "J".into(),
            kind,
            parent: None,
            origin: Isometry3::identity(),
            bodies: vec![BodySpec {
                mass_kg: mass,
                com_m: center,
                inertia_com_kg_m2: inertia,
                volume_m3: std::f64::consts::PI * r * r * len,
                cob_m: center,
                cylinder: Some(Cylinder {
                    radius_m: r,
                    length_m: len,
                    axis,
                    center_m: center,
                }),
            }],
            friction_viscous: fv,
            friction_coulomb: fc,
            friction_smoothing_velocity: 0.01,
            armature_kg_m2: 0.0,
        }],
        tool_parent: 0,
        tool_offset: Isometry3::translation(center.x * 2.0, center.y * 2.0, center.z * 2.0),
        water: WaterParams::fresh(),
        gravity_base_default: Vector3::new(0.0, 0.0, -G),
    }
}

fn act(limits: Option<(f64, f64)>, fs: f64) -> ActuatorSpec {
    ActuatorSpec {
        torque_per_amp_nm_per_a: 10.0,
        current_max_a: 5.0,
        effort_max_nm: 50.0,
        position_limits_rad: limits,
        friction_static_nm: fs,
    }
}

fn plant(
    params: ModelParams,
    acts: Vec<ActuatorSpec>,
    terms: Terms,
    q0: Vec<f64>,
) -> (Plant, SimArm) {
    let mut cfg = PlantConfig::new(params, acts);
    cfg.terms = terms;
    cfg.q0 = q0;
    cfg.sensors.current_noise_std_a = 0.0;
    let p = Plant::new(cfg).unwrap();
    let ids: Vec<u8> = (1..=p.dof() as u8).collect();
    let arm = p.make_sim_arm(&ids, None).unwrap();
    (p, arm)
}

fn run(p: &mut Plant, arm: &mut SimArm, base: &mut FixedBase, seconds: f64) {
    let steps = (seconds / p.dt_s()).round() as usize;
    for _ in 0..steps {
        p.step(arm, base).unwrap();
    }
}

/// A link on a vertical prismatic joint reaches the terminal speed of ½ρC_d(2rL)v² = (m − ρV)g.
#[test]
fn sinking_and_rising_link_reach_closed_form_terminal_speed() {
    let _rt = crate::realtime::shared();
    let (r, len) = (0.05, 0.3);
    let rho = 1000.0;
    let vol = std::f64::consts::PI * r * r * len;
    for mass in [3.0, 1.5] {
        let params = one_body(
            JointKind::Prismatic,
            mass,
            r,
            len,
            Vector3::x(),
            Vector3::zeros(),
            0.0,
            0.0,
        );
        let (mut p, mut arm) = plant(params, vec![act(None, 0.0)], Terms::all(), vec![0.0]);
        let mut base = FixedBase::with_gravity(Vector3::new(0.0, 0.0, -G));
        run(&mut p, &mut arm, &mut base, 4.0);
        let net = (mass - rho * vol) * G; // downward
        let v_closed = (net.abs() / (0.5 * rho * 1.1 * 2.0 * r * len)).sqrt();
        let v = p.qd()[0];
        if net > 0.0 {
            assert!(v < 0.0, "a heavy link must sink, v = {v}");
        } else {
            assert!(v > 0.0, "a buoyant link must rise, v = {v}");
        }
        assert!(
            (v.abs() - v_closed).abs() < 0.01 * v_closed,
            "mass {mass}: terminal speed {v} vs closed form {v_closed}"
        );
    }
}

/// A released pendulum with drag and friction settles hanging down if heavy, up if buoyant.
#[test]
fn released_pendulum_settles_where_weight_and_buoyancy_say() {
    let _rt = crate::realtime::shared();
    for (mass, expect) in [
        (1.5, -std::f64::consts::FRAC_PI_2),
        (0.4, std::f64::consts::FRAC_PI_2),
    ] {
        let params = one_body(
            JointKind::Revolute,
            mass,
            0.03,
            0.3,
            Vector3::x(),
            Vector3::new(0.15, 0.0, 0.0),
            0.2,
            0.02,
        );
        let (mut p, mut arm) = plant(
            params.clone(),
            vec![act(None, 0.03)],
            Terms::all(),
            vec![0.0],
        );
        // gravity along -y of the base: the joint axis (z) is horizontal
        let mut base = FixedBase::with_gravity(Vector3::new(0.0, -G, 0.0));
        run(&mut p, &mut arm, &mut base, 8.0);
        let q = p.qd()[0];
        assert!(q.abs() < 1e-3, "mass {mass}: still moving, q̇ = {q}");
        let vol = std::f64::consts::PI * 0.03 * 0.03 * 0.3;
        let net = (mass - 1000.0 * vol).abs() * G * 0.15;
        let tol = (0.03 / net).asin() + 0.01; // stiction band
        assert!(
            (p.q()[0] - expect).abs() < tol,
            "mass {mass}: settled at {} rad, expected {expect} ± {tol}",
            p.q()[0]
        );
    }
}

/// With drag and friction off the symplectic integrator keeps the energy of a swinging 6-DOF arm
/// in water (gravity, buoyancy, added mass) within a small bounded band.
#[test]
fn energy_is_conserved_without_drag_and_friction() {
    let _rt = crate::realtime::shared();
    let params = sample::alpha_like();
    let n = params.joints.len();
    let terms = Terms {
        drag: false,
        friction: false,
        ..Terms::all()
    };
    let q0 = vec![0.3, 1.0, 1.2, 0.4];
    let acts = vec![act(None, 0.0); n];
    let mut cfg = PlantConfig::new(params, acts);
    cfg.terms = terms;
    cfg.q0 = q0;
    cfg.physics_rate_hz = std::env::var("RATE")
        .map(|r| r.parse().unwrap())
        .unwrap_or(2000.0);
    let mut p = Plant::new(cfg).unwrap();
    let mut arm = p.make_sim_arm(&[1, 2, 3, 4], None).unwrap();
    let g = Vector3::new(0.0, 0.0, -G);
    let mut base = FixedBase::with_gravity(g);
    let model = p.model().clone();
    let mut ws = model.workspace();
    let e0 = mechanical_energy(&model, p.q(), p.qd(), &g, terms, &mut ws).unwrap();
    let (mut emin, mut emax, mut ke_max) = (e0, e0, 0.0f64);
    let mut first_half = 0.0f64;
    let steps = (3.0 / p.dt_s()) as usize;
    for s in 0..steps {
        p.step(&mut arm, &mut base).unwrap();
        let e = mechanical_energy(&model, p.q(), p.qd(), &g, terms, &mut ws).unwrap();
        let ke = mechanical_energy(
            &model,
            p.q(),
            p.qd(),
            &g,
            Terms {
                gravity: false,
                buoyancy: false,
                ..terms
            },
            &mut ws,
        )
        .unwrap()
            - mechanical_energy(
                &model,
                p.q(),
                &[0.0; 4],
                &g,
                Terms {
                    gravity: false,
                    buoyancy: false,
                    ..terms
                },
                &mut ws,
            )
            .unwrap();
        ke_max = ke_max.max(ke);
        emin = emin.min(e);
        emax = emax.max(e);
        if s == steps / 2 {
            first_half = (emax - e0).abs().max((emin - e0).abs());
        }
    }
    assert!(
        ke_max > 0.5,
        "the arm should swing (max kinetic energy {ke_max} J)"
    );
    let band = (emax - e0).abs().max((emin - e0).abs());
    eprintln!(
        "e0 {e0} band {band} first half {first_half} ke_max {ke_max} rate {}",
        1.0 / p.dt_s()
    );
    assert!(
        band < 0.03 * ke_max,
        "energy band {band} J vs max kinetic {ke_max} J"
    );
    assert!(
        band < 2.0 * first_half + 1e-3 * ke_max,
        "energy drifts: {first_half} J in the first half, {band} J overall"
    );
}

/// Static contact: a prismatic tool pushed with a constant current into a wall settles where
/// k δ equals the motor force, and the reported force is k δ.
#[test]
fn static_contact_force_is_stiffness_times_penetration() {
    let _rt = crate::realtime::shared();
    let params = one_body(
        JointKind::Prismatic,
        1.0,
        0.02,
        0.1,
        Vector3::x(),
        Vector3::zeros(),
        0.0,
        0.0,
    );
    let mut params = params;
    params.tool_offset = Isometry3::identity();
    let mut cfg = PlantConfig::new(params, vec![act(None, 0.0)]);
    cfg.terms = Terms {
        drag: false,
        ..Terms::all()
    };
    cfg.q0 = vec![0.45];
    let k = 5000.0;
    cfg.environment = Environment::new(vec![Obstacle {
        name: "wall".into(),
        frame: ContactFrame::World,
        shape: Shape::Plane {
            point: Vector3::new(0.0, 0.0, 0.5),
            normal: Vector3::new(0.0, 0.0, -1.0),
        },
        surface: SurfaceParams {
            stiffness_n_per_m: k,
            damping_n_s_per_m: 50.0,
            ..Default::default()
        },
    }]);
    let mut p = Plant::new(cfg).unwrap();
    let mut arm = p.make_sim_arm(&[1], None).unwrap();
    arm.devices[0].mode = DeviceMode::Current(1.0); // 10 N
    let mut base = FixedBase::with_gravity(Vector3::zeros());
    run(&mut p, &mut arm, &mut base, 2.0);
    let t = p.truth();
    let delta = t.contact.penetration_m;
    assert!(t.contact.active);
    assert!(
        (t.contact.normal_force_n - k * delta).abs() < 1e-6 * k,
        "force {} vs k δ {}",
        t.contact.normal_force_n,
        k * delta
    );
    assert!(
        (t.contact.normal_force_n - 10.0).abs() < 0.05,
        "force {} vs applied 10 N",
        t.contact.normal_force_n
    );
    assert!((p.q()[0] - (0.5 + 10.0 / k)).abs() < 2e-5, "q {}", p.q()[0]);
    assert!(
        (t.contact.force_on_env_base.z - 10.0).abs() < 0.05,
        "F on the environment {:?}",
        t.contact.force_on_env_base
    );
}

fn turntable(fc: f64, fs: f64, fv: f64, limits: Option<(f64, f64)>) -> (Plant, SimArm) {
    // the joint axis (base z) is vertical: gravity does no work on it
    let params = one_body(
        JointKind::Revolute,
        1.0,
        0.03,
        0.3,
        Vector3::x(),
        Vector3::new(0.15, 0.0, 0.0),
        fv,
        fc,
    );
    plant(
        params,
        vec![act(limits, fs)],
        Terms {
            drag: false,
            ..Terms::all()
        },
        vec![0.2],
    )
}

#[test]
fn stiction_holds_below_breakaway_and_slips_above() {
    let _rt = crate::realtime::shared();
    let mut base = FixedBase::with_gravity(Vector3::new(0.0, 0.0, -G));
    let (mut p, mut arm) = turntable(0.5, 0.8, 0.1, None);
    arm.devices[0].mode = DeviceMode::Current(0.07); // 0.7 N·m < 0.8
    run(&mut p, &mut arm, &mut base, 1.0);
    assert_eq!(p.q()[0], 0.2, "stuck joint moved");
    assert_eq!(p.qd()[0], 0.0);
    let (mut p, mut arm) = turntable(0.5, 0.8, 0.1, None);
    arm.devices[0].mode = DeviceMode::Current(0.09); // 0.9 N·m > 0.8
    run(&mut p, &mut arm, &mut base, 2.0);
    // slips, and the speed tends to (τ − F_c) / F_v = 4 rad/s
    assert!(p.q()[0] > 1.0, "joint did not break away: q = {}", p.q()[0]);
    assert!((p.qd()[0] - 4.0).abs() < 0.2, "slip speed {}", p.qd()[0]);
    // released again: kinetic friction stops it and it sticks
    arm.devices[0].mode = DeviceMode::Off;
    run(&mut p, &mut arm, &mut base, 1.0);
    let q_stop = p.q()[0];
    run(&mut p, &mut arm, &mut base, 0.5);
    assert_eq!(p.qd()[0], 0.0);
    assert_eq!(p.q()[0], q_stop);
}

#[test]
fn stops_hold_against_full_torque() {
    let _rt = crate::realtime::shared();
    let mut base = FixedBase::with_gravity(Vector3::new(0.0, 0.0, -G));
    let (mut p, mut arm) = turntable(0.0, 0.0, 0.05, Some((-1.0, 1.0)));
    arm.devices[0].mode = DeviceMode::Current(2.0); // 20 N·m
    run(&mut p, &mut arm, &mut base, 2.0);
    let over = p.q()[0] - 1.0;
    assert!(
        over > 0.0 && over < 1.1 * 20.0 / 2000.0,
        "overshoot into the stop {over} rad"
    );
    assert!(p.qd()[0].abs() < 1e-3);
    arm.devices[0].mode = DeviceMode::Current(-2.0);
    run(&mut p, &mut arm, &mut base, 2.0);
    let under = -1.0 - p.q()[0];
    assert!(
        under > 0.0 && under < 1.1 * 20.0 / 2000.0,
        "overshoot into the lower stop {under} rad"
    );
}

#[test]
fn device_position_mode_and_hold_reach_and_keep_the_set_point() {
    let _rt = crate::realtime::shared();
    let mut base = FixedBase::with_gravity(Vector3::new(0.0, 0.0, -G));
    let (mut p, mut arm) = turntable(0.02, 0.03, 0.05, None);
    arm.devices[0].mode = DeviceMode::Position(0.7);
    run(&mut p, &mut arm, &mut base, 2.0);
    assert!(
        (p.q()[0] - 0.7).abs() < 2e-3,
        "position mode: q = {}",
        p.q()[0]
    );
    arm.devices[0].mode = DeviceMode::Hold;
    let held = p.q()[0];
    run(&mut p, &mut arm, &mut base, 1.0);
    assert!(
        (p.q()[0] - held).abs() < 2e-3,
        "hold drifted from {held} to {}",
        p.q()[0]
    );
    arm.devices[0].mode = DeviceMode::Velocity(0.5);
    run(&mut p, &mut arm, &mut base, 1.0);
    assert!(
        (p.qd()[0] - 0.5).abs() < 0.05,
        "velocity mode: q̇ = {}",
        p.qd()[0]
    );
}

#[test]
fn sensors_are_quantised_and_one_sample_late() {
    let _rt = crate::realtime::shared();
    let params = one_body(
        JointKind::Revolute,
        1.0,
        0.03,
        0.3,
        Vector3::x(),
        Vector3::new(0.15, 0.0, 0.0),
        0.0,
        0.0,
    );
    let mut cfg = PlantConfig::new(params, vec![act(None, 0.0)]);
    cfg.terms = Terms::none();
    cfg.q0 = vec![0.12345];
    cfg.sensors.position_resolution_rad = 0.001;
    cfg.sensors.current_noise_std_a = 0.0;
    let mut p = Plant::new(cfg).unwrap();
    let mut arm = p.make_sim_arm(&[1], None).unwrap();
    p.set_state(&[0.12345], &[0.5]);
    let mut base = FixedBase::with_gravity(Vector3::zeros());
    let mut prev = p.q()[0];
    for _ in 0..20 {
        p.step(&mut arm, &mut base).unwrap();
        let meas = arm.devices[0].position;
        let expect = (prev / 0.001).round() * 0.001;
        assert_eq!(
            meas,
            expect,
            "measured {meas}, true before the step {prev}, now {}",
            p.q()[0]
        );
        assert!(((meas / 0.001) - (meas / 0.001).round()).abs() < 1e-9);
        prev = p.q()[0];
    }
    run(
        &mut p,
        &mut arm,
        &mut FixedBase::with_gravity(Vector3::zeros()),
        1.0,
    );
    assert!(
        (arm.devices[0].velocity - 0.5).abs() < 0.1,
        "encoder velocity {}",
        arm.devices[0].velocity
    );
}

#[test]
fn stalled_joint_is_locked_and_flagged() {
    let _rt = crate::realtime::shared();
    use mavarm_sitl::plant::{PlantFault, PlantFaultKind};
    let params = one_body(
        JointKind::Revolute,
        1.0,
        0.03,
        0.3,
        Vector3::x(),
        Vector3::new(0.15, 0.0, 0.0),
        0.05,
        0.0,
    );
    let mut cfg = PlantConfig::new(params, vec![act(None, 0.0)]);
    cfg.q0 = vec![0.0];
    cfg.faults = vec![
        PlantFault {
            kind: PlantFaultKind::Stall { joint: 0 },
            start_s: 0.0,
            end_s: Some(0.5),
        },
        PlantFault {
            kind: PlantFaultKind::OverTemperature { device: 0 },
            start_s: 0.2,
            end_s: None,
        },
    ];
    let mut p = Plant::new(cfg).unwrap();
    let mut arm = p.make_sim_arm(&[1], None).unwrap();
    arm.devices[0].mode = DeviceMode::Current(1.0);
    let mut base = FixedBase::with_gravity(Vector3::new(0.0, -G, 0.0));
    run(&mut p, &mut arm, &mut base, 0.4);
    assert_eq!(p.q()[0], 0.0);
    assert!(arm.devices[0].stalled && arm.devices[0].over_temperature);
    run(&mut p, &mut arm, &mut base, 0.3);
    assert!(p.q()[0] > 0.01, "released joint did not move");
    assert!(!arm.devices[0].stalled && arm.devices[0].over_temperature);
}

#[test]
fn same_seed_same_log_different_seed_different_noise() {
    let _rt = crate::realtime::shared();
    let mk = |seed| {
        let params = sample::alpha_like();
        let n = params.joints.len();
        let mut cfg = PlantConfig::new(params, vec![act(None, 0.05); n]);
        cfg.seed = seed;
        cfg.q0 = vec![0.1, 0.5, 0.5, 0.1];
        cfg.log_capacity = 1000;
        let mut p = Plant::new(cfg).unwrap();
        let mut arm = p.make_sim_arm(&[1, 2, 3, 4], None).unwrap();
        arm.devices[1].mode = DeviceMode::Current(0.3);
        let mut base = FixedBase::with_gravity(Vector3::new(0.0, 0.0, -G));
        let mut currents = Vec::new();
        for _ in 0..2000 {
            p.step(&mut arm, &mut base).unwrap();
            currents.push(arm.devices[1].current_a);
        }
        (p.take_log(), currents)
    };
    let (a, ca) = mk(3);
    let (b, cb) = mk(3);
    let (_, cc) = mk(4);
    assert_eq!(a.len(), 100);
    assert!(a == b, "same seed gave different logs");
    assert_eq!(ca, cb);
    assert_ne!(ca, cc);
}
