//! Hydrodynamics of the model: drag closed forms, drag against current, passivity, buoyancy.

use crate::model_common::*;
use mavarm::model::*;
use nalgebra::{Isometry3, Matrix3, Vector3};

const RHO: f64 = 1000.0;

/// One horizontal link along body x from 0 to L, joint about base z, cylinder radius r.
fn rod(l: f64, r: f64, kind: JointKind, axis: Vector3<f64>) -> ModelParams {
    let mut p = sample::planar(&[l], &[0.4]);
    let b = &mut p.joints[0].bodies[0];
    b.com_m = axis * (l / 2.0);
    b.inertia_com_kg_m2 = Matrix3::from_diagonal(&Vector3::new(1e-5, 1e-5, 1e-5));
    b.cylinder = Some(Cylinder {
        radius_m: r,
        length_m: l,
        axis,
        center_m: axis * (l / 2.0),
    });
    b.volume_m3 = std::f64::consts::PI * r * r * l;
    b.cob_m = axis * (l / 2.0);
    p.joints[0].kind = kind;
    p.water = WaterParams {
        density_kg_m3: RHO,
        drag_coefficient_normal: 1.2,
        drag_coefficient_axial: 0.8,
        linear_drag_n_s_per_m2: 0.0,
        added_mass_coefficient: 1.0,
    };
    p
}

fn drag_only() -> Terms {
    Terms {
        drag: true,
        ..Terms::none()
    }
}

fn tau1(model: &Model, q: f64, qd: f64, base: &BaseMotion, terms: Terms) -> f64 {
    let mut ws = model.workspace();
    let mut t = [0.0];
    model
        .inverse_dynamics(&[q], &[qd], &[0.0], base, terms, &mut ws, &mut t)
        .unwrap();
    t[0]
}

#[test]
fn cross_current_on_a_still_link_closed_form() {
    let (l, r, c) = (0.5, 0.03, 0.7);
    let model = Model::new(&rod(l, r, JointKind::Revolute, Vector3::x())).unwrap();
    let mut base = BaseMotion::fixed(Vector3::zeros());
    base.water_velocity = Vector3::new(0.0, c, 0.0);
    // The current pushes the link along +y: moment +z about the joint, so holding it takes -z.
    let expect = -0.5 * RHO * 1.2 * 2.0 * r * c * c * l * l / 2.0;
    let t = tau1(&model, 0.0, 0.0, &base, drag_only());
    assert!((t - expect).abs() < 1e-12 * expect.abs(), "{t} vs {expect}");
    // As if the arm (the base) moved at -current through still water.
    let mut moving = BaseMotion::fixed(Vector3::zeros());
    moving.linear_velocity = -base.water_velocity;
    let t2 = tau1(&model, 0.0, 0.0, &moving, drag_only());
    assert!((t - t2).abs() < 1e-15);
    // Current along the link: no moment from the axial drag on the joint axis line.
    base.water_velocity = Vector3::new(c, 0.0, 0.0);
    assert!(tau1(&model, 0.0, 0.0, &base, drag_only()).abs() < 1e-14);
    // Linear drag term: dF = -c_lin v ds.
    let mut p = rod(l, r, JointKind::Revolute, Vector3::x());
    p.water.drag_coefficient_normal = 0.0;
    p.water.linear_drag_n_s_per_m2 = 3.0;
    let model = Model::new(&p).unwrap();
    base.water_velocity = Vector3::new(0.0, c, 0.0);
    let t = tau1(&model, 0.0, 0.0, &base, drag_only());
    let expect = -3.0 * c * l * l / 2.0;
    assert!((t - expect).abs() < 1e-12, "{t} vs {expect}");
}

#[test]
fn current_on_a_still_arm_equals_arm_moving_against_it() {
    for seed in 0..50u64 {
        let model = Model::new(&random_arm(seed, 6)).unwrap();
        let n = model.dof();
        let mut ws = model.workspace();
        let mut rng = Rng(seed);
        let q = rng.joint_vec(n, 3.0);
        let zero = vec![0.0; n];
        let current = rng.vec3(1.0);
        let mut a = BaseMotion::fixed(Vector3::zeros());
        a.water_velocity = current;
        let mut b = BaseMotion::fixed(Vector3::zeros());
        b.linear_velocity = -current;
        let (mut ta, mut tb) = (vec![0.0; n], vec![0.0; n]);
        model
            .inverse_dynamics(&q, &zero, &zero, &a, drag_only(), &mut ws, &mut ta)
            .unwrap();
        model
            .inverse_dynamics(&q, &zero, &zero, &b, drag_only(), &mut ws, &mut tb)
            .unwrap();
        for i in 0..n {
            assert!((ta[i] - tb[i]).abs() < 1e-12 * (1.0 + ta[i].abs()));
        }
        assert!(
            ta.iter().any(|t| t.abs() > 1e-6),
            "current had no effect (seed {seed})"
        );
    }
}

#[test]
fn rotating_link_in_still_water_feels_opposing_torque() {
    let (l, r) = (0.4, 0.025);
    let model = Model::new(&rod(l, r, JointKind::Revolute, Vector3::x())).unwrap();
    let still = BaseMotion::fixed(Vector3::zeros());
    let ds = l / DRAG_STRIPS as f64;
    let strips: f64 = (0..DRAG_STRIPS)
        .map(|k| ((k as f64 + 0.5) * ds).powi(3) * ds)
        .sum();
    for &w in &[-2.0, -0.3, 0.5, 1.7] {
        let t = tau1(&model, 0.4, w, &still, drag_only());
        // torque needed to keep it turning = the drag moment, same sign as the motion
        let expect = 0.5 * RHO * 1.2 * 2.0 * r * w * w.abs() * strips;
        assert!((t - expect).abs() < 1e-12 * expect.abs(), "{t} vs {expect}");
        assert!(t * w > 0.0);
        // strip sum vs the continuous ∫ s³ ds = L⁴/4 (midpoint rule, 1/(2 N²) relative)
        let cont = 0.5 * RHO * 1.2 * 2.0 * r * w * w.abs() * l.powi(4) / 4.0;
        assert!((t - cont).abs() < 0.04 * cont.abs());
    }
}

#[test]
fn axial_drag_on_a_sliding_link() {
    // Prismatic joint along the cylinder axis (base z), velocity v: F = -½ ρ Cd_a π r² |v| v.
    let (l, r) = (0.3, 0.04);
    let mut p = rod(l, r, JointKind::Prismatic, Vector3::z());
    p.water.linear_drag_n_s_per_m2 = 2.0;
    let model = Model::new(&p).unwrap();
    let still = BaseMotion::fixed(Vector3::zeros());
    for &v in &[-0.8, 0.25, 1.1] {
        let t = tau1(&model, 0.05, v, &still, drag_only());
        let expect = 0.5 * RHO * 0.8 * std::f64::consts::PI * r * r * v * v.abs() + 2.0 * l * v;
        assert!((t - expect).abs() < 1e-12 * expect.abs(), "{t} vs {expect}");
    }
}

#[test]
fn drag_is_dissipative_on_random_arms() {
    for seed in 0..100u64 {
        let model = Model::new(&random_arm(seed, 7)).unwrap();
        let n = model.dof();
        let mut ws = model.workspace();
        let mut rng = Rng(seed ^ 0xd);
        let q = rng.joint_vec(n, 3.0);
        let qd = rng.joint_vec(n, 2.0);
        let zero = vec![0.0; n];
        let mut base = BaseMotion::fixed(Vector3::zeros());
        base.omega = Vector3::zeros();
        let (mut td, mut t0) = (vec![0.0; n], vec![0.0; n]);
        model
            .inverse_dynamics(&q, &qd, &zero, &base, drag_only(), &mut ws, &mut td)
            .unwrap();
        model
            .inverse_dynamics(&q, &qd, &zero, &base, Terms::none(), &mut ws, &mut t0)
            .unwrap();
        let power: f64 = (0..n).map(|i| (td[i] - t0[i]) * qd[i]).sum();
        assert!(power > 0.0, "seed {seed}: drag power {power}");
    }
}

#[test]
fn buoyancy_closed_form_on_one_link() {
    // Horizontal rod about z, gravity -y: g = (m l_c - ρ V l_b) g cos q.
    let (l, r) = (0.5, 0.03);
    let mut p = rod(l, r, JointKind::Revolute, Vector3::x());
    p.joints[0].bodies[0].cob_m = Vector3::new(0.2, 0.0, 0.0);
    let model = Model::new(&p).unwrap();
    let mut ws = model.workspace();
    let v = std::f64::consts::PI * r * r * l;
    let gv = Vector3::new(0.0, -9.81, 0.0);
    for &q in &[0.0, 0.7, 2.5] {
        let mut g = [0.0];
        model
            .gravity_torques(&[q], &gv, Terms::all(), &mut ws, &mut g)
            .unwrap();
        let expect = (0.4 * l / 2.0 - RHO * v * 0.2) * 9.81 * f64::cos(q);
        assert!((g[0] - expect).abs() < 1e-12, "{} vs {expect}", g[0]);
    }
    // buoyancy does not follow the base's acceleration, added mass does
    let mut base = BaseMotion::fixed(gv);
    base.linear_acceleration = Vector3::new(0.0, 2.0, 0.0);
    let t_rigid_buoy = tau1(
        &model,
        0.0,
        0.0,
        &base,
        Terms {
            buoyancy: true,
            ..Terms::rigid()
        },
    );
    let expect = (0.4 * l / 2.0) * (9.81 + 2.0) - RHO * v * 0.2 * 9.81;
    assert!(
        (t_rigid_buoy - expect).abs() < 1e-12,
        "{t_rigid_buoy} vs {expect}"
    );
    let t_am = tau1(
        &model,
        0.0,
        0.0,
        &base,
        Terms {
            added_mass: true,
            ..Terms::none()
        },
    );
    // rigid mass + transverse added mass m_n, both uniform along the rod, accelerated at 2 m/s²
    // across it
    let m_n = RHO * std::f64::consts::PI * r * r * l;
    let expect = (0.4 + m_n) * 2.0 * l / 2.0;
    assert!((t_am - expect).abs() < 1e-12, "{t_am} vs {expect}");
    // and the added mass has no weight
    let t_am_g = tau1(
        &model,
        0.0,
        0.0,
        &BaseMotion::fixed(gv),
        Terms {
            added_mass: true,
            ..Terms::none()
        },
    );
    assert!(t_am_g.abs() < 1e-15);
}

#[test]
fn neutral_arm_is_unaffected_by_vehicle_attitude() {
    // An arm whose every body is neutrally buoyant with COB = COM has zero restoring torque for
    // any gravity direction (vehicle attitude).
    let mut p = sample::bravo_like();
    for j in &mut p.joints {
        for b in &mut j.bodies {
            b.volume_m3 = b.mass_kg / p.water.density_kg_m3;
            b.cob_m = b.com_m;
        }
    }
    p.joints[0].origin = Isometry3::identity() * p.joints[0].origin;
    let model = Model::new(&p).unwrap();
    let mut ws = model.workspace();
    let mut rng = Rng(5);
    for _ in 0..20 {
        let q = rng.joint_vec(6, 3.0);
        let mut g = [0.0; 6];
        model
            .gravity_torques(&q, &(rng.unit() * 9.81), Terms::all(), &mut ws, &mut g)
            .unwrap();
        assert!(g.iter().all(|x| x.abs() < 1e-12), "{g:?}");
    }
}
