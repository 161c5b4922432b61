use super::gains::ST_EPS;
use super::*;
use crate::control::common::friction_torques;
use crate::control::dls::extreme_eigenvalues;
use crate::control::testplant::{perturbed, Plant, Sample, Wall};
use crate::control::{
    ForceConfig, ForceSetpoint, ForceSource, Setpoint, SurfaceFrame, ToolSetpoint,
};
use crate::model::sample::{alpha_like, bravo_like};
use crate::model::{BaseMotion, Terms};
use nalgebra::{UnitQuaternion, Vector3, Vector6};

// a well-conditioned Bravo pose (weighted condition number about 11)
const Q0: [f64; 6] = [0.1, 0.6, 2.0, 1.0, 1.3, 0.1];
const DT: f64 = 0.005;

fn target(p: &ModelParams, q: &[f64]) -> (JointVec, ToolSetpoint) {
    let m = Model::new(p).unwrap();
    let mut ws = m.workspace();
    let pose = m.forward_kinematics(q, &mut ws).unwrap();
    let r = UnitQuaternion::from_matrix(&pose.rotation);
    (
        JointVec::from_slice(q).unwrap(),
        ToolSetpoint::at(pose.translation, Some(r)),
    )
}

/// The update takes the RNEA's bias without friction and adds [`friction_torques`]: the
/// two must be the RNEA's own friction, or the law's equivalent control would be off.
#[test]
fn the_friction_torques_are_the_rneas_friction() {
    let m = Model::new(&bravo_like()).unwrap();
    let mut ws = m.workspace();
    let base = crate::model::BaseMotion::fixed(Vector3::new(0.0, 0.0, 9.81));
    let no_friction = Terms {
        friction: false,
        ..Terms::all()
    };
    for (k, v) in [0.0, 1e-4, -0.003, 0.02, -0.4, 1.5].into_iter().enumerate() {
        let qd: Vec<f64> = (0..6).map(|i| v * (1.0 + 0.3 * i as f64)).collect();
        let q: Vec<f64> = Q0.iter().map(|x| x + 0.1 * k as f64).collect();
        let (mut all, mut nf, mut ff) = ([0.0; 6], [0.0; 6], [0.0; 6]);
        m.bias(&q, &qd, &base, Terms::all(), &mut ws, &mut all)
            .unwrap();
        m.bias(&q, &qd, &base, no_friction, &mut ws, &mut nf)
            .unwrap();
        friction_torques(&m, &qd, &mut ff);
        assert!(ff.iter().any(|f| f.abs() > 0.0) || v == 0.0);
        for i in 0..6 {
            assert!(
                (all[i] - nf[i] - ff[i]).abs() < 1e-9,
                "joint {i} at q̇ {}: {} against {}",
                qd[i],
                all[i] - nf[i],
                ff[i]
            );
        }
    }
}

#[test]
fn the_cheap_extreme_eigenvalues_match_a_full_decomposition() {
    let m = Model::new(&bravo_like()).unwrap();
    let mut ws = m.workspace();
    let mut j = Jacobian::zeros();
    for q in [
        Q0,
        [0.3, -0.2, 1.1, 0.4, 0.9, -1.0],
        [0.0, 0.5, 1.6, 1.0, 0.5, 0.0],
    ] {
        m.tool_jacobian(&q, &mut ws, &mut j).unwrap();
        let j6 = j.fixed_view::<6, 6>(0, 0).into_owned();
        for dim in [3usize, 6] {
            let a6 = j6 * j6.transpose();
            // cold, then warm from the cold result on a slightly different matrix
            let mut warm = [Vector6::zeros(); 2];
            let (lo, hi, det) = extreme_eigenvalues(&a6, dim, &mut warm);
            let _ = extreme_eigenvalues(&(a6 * 1.01), dim, &mut warm);
            let (lo2, hi2, _) = extreme_eigenvalues(&a6, dim, &mut warm);
            assert!((hi2 - hi).abs() <= 2e-2 * hi && (lo2 - lo).abs() <= 2e-2 * lo + 1e-9);
            let (elo, ehi, edet) = if dim == 6 {
                let e = nalgebra::SymmetricEigen::new(a6).eigenvalues;
                (e.min(), e.max(), e.product())
            } else {
                let b = a6.fixed_view::<3, 3>(0, 0).into_owned();
                let e = nalgebra::SymmetricEigen::new(b).eigenvalues;
                (e.min(), e.max(), e.product())
            };
            // an estimate for a threshold: within 2%
            assert!((hi - ehi).abs() <= 2e-2 * ehi, "{dim}: hi {hi} vs {ehi}");
            assert!(
                (lo - elo).abs() <= 1e-6 * ehi + 2e-2 * elo,
                "{dim}: lo {lo} vs {elo}"
            );
            assert!(
                (det - edet).abs() <= 1e-9 + 1e-9 * edet.abs(),
                "{dim}: det {det} vs {edet}"
            );
        }
    }
}

fn smc(p: &ModelParams, force: ForceConfig) -> Smc {
    Smc::for_period(p, DT, force).unwrap()
}

/// ±25-30% mass, buoyancy and drag error: the 6-D task converges below 2 mm, V falls
/// while reaching, and once on the layer the error stays inside Φ/λ.
#[test]
fn smc_converges_in_free_space_with_model_error() {
    converges_in_free_space_with_model_error(RobustLaw::BoundaryLayer);
}

/// The same with the super-twisting term: the same bounds hold.
#[test]
fn smc_super_twisting_converges_in_free_space_with_model_error() {
    converges_in_free_space_with_model_error(RobustLaw::SuperTwisting);
}

#[test]
fn the_super_twisting_term_meets_the_boundary_layer_at_its_edge_and_grows_as_a_root() {
    use RobustLaw::*;
    for x in [-1.0, 1.0] {
        let (a, b) = (robust_term(BoundaryLayer, x), robust_term(SuperTwisting, x));
        assert!((a.0 - b.0).abs() < 1e-12, "{a:?} {b:?}");
    }
    let mut steepest: f64 = 0.0;
    let h = 1e-5;
    for k in -4000..=4000 {
        let x = k as f64 * 1e-3;
        let (u, v) = robust_term(SuperTwisting, x);
        let (um, _) = robust_term(SuperTwisting, -x);
        assert!((u + um).abs() < 1e-12, "odd at {x}");
        assert!(v.abs() < 1.0, "the integral's sign is below 1");
        steepest = steepest.max(
            (robust_term(SuperTwisting, x + h).0 - robust_term(SuperTwisting, x - h).0) / (2.0 * h),
        );
    }
    // the period cap's assumption: the steepest slope is √((1+ε)/ε) (at 0)
    let cap = ((1.0 + ST_EPS) / ST_EPS).sqrt();
    assert!(
        steepest <= cap + 1e-6 && steepest > cap - 1e-3,
        "{steepest}"
    );
    // beyond the layer it keeps growing (√|σ|), the boundary layer does not
    let far = robust_term(SuperTwisting, 9.0).0;
    assert!(
        (far - 2f64.sqrt() * 9.0 / 10f64.sqrt()).abs() < 1e-12,
        "{far}"
    );
    assert_eq!(robust_term(BoundaryLayer, 9.0).0, 1.0);
    assert_eq!(robust_term(SuperTwisting, f64::NAN), (0.0, 0.0));
    // and the cap lowers K_s/Φ by that slope
    let bl = SmcGains::default().capped_for_period(0.005);
    let st = SmcGains {
        robust: SuperTwisting,
        ..SmcGains::default()
    }
    .capped_for_period(0.005);
    assert!((st.k_s[0] / st.phi[0]) * 0.005 * cap <= 0.3 + 1e-9);
    assert!(bl.k_s[0] / bl.phi[0] * 0.005 <= 0.3 + 1e-9);
}

fn converges_in_free_space_with_model_error(robust: RobustLaw) {
    let nominal = bravo_like();
    let truth = perturbed(&nominal, 1.3, 0.7, 1.3);
    let mut q1 = Q0;
    for (i, x) in q1.iter_mut().enumerate() {
        *x += if i % 2 == 0 { 0.06 } else { -0.06 };
    }
    let (qt, tool) = target(&nominal, &q1);
    let gains = SmcGains {
        robust,
        ..*smc(&nominal, ForceConfig::default()).gains()
    };
    let mut c = Smc::new(&nominal, gains, ForceConfig::default()).unwrap();
    let g = *c.gains();
    let mut plant = Plant::new(&truth, &Q0);
    let mut samples: Vec<(Sample, SmcStatus)> = Vec::new();
    let sp = Setpoint {
        tool: Some(tool),
        ..Setpoint::hold(qt)
    };
    for k in 0..800 {
        let s = plant.step(&mut c, DT, 10, k as f64 * DT, &sp, k == 0);
        samples.push((s, *c.status()));
    }
    let st0 = samples[0].1;
    assert_eq!(st0.task_dim, 6);
    assert!(!st0.singular, "cond {}", st0.condition_number);
    let err = |s: &Sample| (s.tool - tool.position_m).norm();
    let tail = &samples[samples.len() - 200..];
    let worst = tail.iter().map(|(s, _)| err(s)).fold(0.0, f64::max);
    assert!(worst < 2e-3, "final position error {worst} m");
    let worst_rot = tail
        .iter()
        .map(|(_, st)| Vector3::new(st.error[3], st.error[4], st.error[5]).norm())
        .fold(0.0, f64::max);
    assert!(worst_rot < 0.01, "final orientation error {worst_rot} rad");
    println!(
        "free space: worst error over the last second {:.2e} m, orientation {:.2e} rad",
        worst, worst_rot
    );

    let in_layer = |st: &SmcStatus| (0..6).all(|i| st.s[i].abs() <= g.phi[i]);
    let first = samples
        .iter()
        .position(|(_, st)| in_layer(st))
        .expect("reaches the boundary layer");
    assert!(
        first > 2,
        "it starts outside the layer (first in at {first})"
    );
    // reaching phase: V decreases step after step
    for w in samples[1..=first].windows(2) {
        assert!(
            w[1].1.lyapunov < w[0].1.lyapunov,
            "V rose while reaching at t = {}: {} -> {}",
            w[1].0.t,
            w[0].1.lyapunov,
            w[1].1.lyapunov
        );
    }
    println!(
        "reaching phase: {first} steps, V {:.3e} -> {:.3e}",
        samples[1].1.lyapunov, samples[first].1.lyapunov
    );
    // on the layer: it stays there, and after 3/λ the error is inside Φ/λ
    let settle = first + (3.0 / g.lambda[0] / DT) as usize;
    for (s, st) in &samples[first..] {
        assert!(in_layer(st), "left the layer at t = {}", s.t);
    }
    for (s, st) in &samples[settle..] {
        for i in 0..6 {
            let bound = g.phi[i] / g.lambda[i];
            assert!(
                st.error[i].abs() <= bound,
                "|e_{i}| = {} > Φ/λ = {bound} at t = {}",
                st.error[i],
                s.t
            );
        }
    }
}

/// The nominal parameters with a real arm's joint friction: `viscous` N·m·s/rad and
/// `coulomb` N·m on every joint (smoothed over 0.05 rad/s), a geared motor's armature.
fn with_joint_friction(p: &ModelParams, viscous: f64, coulomb: f64) -> ModelParams {
    let mut p = p.clone();
    for j in &mut p.joints {
        j.friction_viscous = viscous;
        j.friction_coulomb = coulomb;
        j.friction_smoothing_velocity = 0.05;
        j.armature_kg_m2 = 0.15;
    }
    p
}

/// Viscous friction far above the inertia (the Bravo 7's: 11-34 N·m·s/rad against about
/// 0.15-0.5 kg·m²) that the nominal model overestimates by 25 %, at 200 Hz and at the
/// serial bus's 33 Hz. Compensated at the measured velocity, the excess is a negative
/// damping larger than all the law's own outside the boundary layer, and the arm ran away
/// (hundreds of mm); compensated at the reference velocity, the plant's friction damps s.
#[test]
fn smc_converges_when_the_model_overestimates_a_large_joint_friction() {
    // (the period the gains are sized for, the period the loop runs at, plant sub-steps)
    for (design, dt, sub) in [(DT, DT, 10), (0.03, 0.03, 60), (0.03, 0.05, 100)] {
        let nominal = with_joint_friction(&bravo_like(), 25.0, 6.0);
        let truth = with_joint_friction(&perturbed(&nominal, 1.2, 0.8, 1.2), 20.0, 4.8);
        let mut q1 = Q0;
        for (i, x) in q1.iter_mut().enumerate() {
            *x += if i % 2 == 0 { 0.06 } else { -0.06 };
        }
        let (qt, tool) = target(&nominal, &q1);
        let mut c = Smc::for_period(&nominal, design, ForceConfig::default()).unwrap();
        let mut plant = Plant::new(&truth, &Q0);
        let sp = Setpoint {
            tool: Some(tool),
            ..Setpoint::hold(qt)
        };
        let start = (plant.tool() - tool.position_m).norm();
        let mut errors = Vec::new();
        plant.run(&mut c, dt, sub, 5.0, &mut |_| sp, &mut |s| {
            errors.push((s.tool - tool.position_m).norm())
        });
        let worst = errors.iter().copied().fold(0.0, f64::max);
        let tail = &errors[errors.len() - (1.0 / dt) as usize..];
        let last = tail.iter().copied().fold(0.0, f64::max);
        println!("period {dt} s: start {start:.4} m, worst {worst:.4} m, last second {last:.2e} m");
        assert!(worst < 1.2 * start, "period {dt}: it ran away to {worst} m");
        assert!(last < 3e-3, "period {dt}: final error {last} m");
    }
}

/// A 5 kN/m wall 10 mm beyond the tool point at Q0 (normal -z), the free-space setpoint
/// there, and the 10 N press against it.
fn wall_task(nominal: &ModelParams) -> (Wall, Setpoint, Setpoint) {
    let (qt, mut tool) = target(nominal, &Q0);
    let d = Vector3::new(0.0, 0.0, -1.0);
    let wall = Wall {
        point: tool.position_m + d * 0.01,
        normal: d,
        stiffness: 5000.0,
    };
    tool.position_m = wall.point;
    let free = Setpoint {
        tool: Some(target(nominal, &Q0).1),
        ..Setpoint::hold(qt)
    };
    let press = Setpoint {
        tool: Some(tool),
        force: Some(ForceSetpoint {
            force_n: 10.0,
            direction: d,
            surface: SurfaceFrame::Base,
        }),
        ..Setpoint::hold(qt)
    };
    (wall, free, press)
}

fn contact_run(source: ForceSource, sensor: bool) -> (f64, f64, f64) {
    let nominal = bravo_like();
    let truth = perturbed(&nominal, 1.2, 0.8, 1.2);
    let (wall, free, press) = wall_task(&nominal);
    let d = wall.normal;
    let mut c = smc(&nominal, ForceConfig::with_source(source));
    let mut plant = Plant::new(&truth, &Q0);
    plant.wall = Some(wall);
    plant.sensor = sensor;
    let mut f = Vec::new();
    let mut est = Vec::new();
    // 1.5 s of hold in free space (the tare), then the press
    let sp = |t: f64| if t < 1.5 { free } else { press };
    plant.run(&mut c, DT, 10, 7.0, &mut |t| sp(t), &mut |s| {
        f.push(-s.f_env.dot(&d));
        est.push(-s.out.force_estimate_n.unwrap().dot(&d));

        assert_eq!(s.out.force_source, Some(source));
    });
    let tail = &f[f.len() - 200..];
    let mean = tail.iter().sum::<f64>() / tail.len() as f64;
    let worst = tail.iter().map(|x| (x - 10.0).abs()).fold(0.0, f64::max);
    let etail = &est[est.len() - 200..];
    let est_err = etail
        .iter()
        .zip(tail)
        .map(|(e, x)| (e - x).abs())
        .fold(0.0, f64::max);
    println!(
        "{source:?}: steady force {mean:.3} N, worst steady error {worst:.3} N, estimate error {est_err:.3} N"
    );
    (mean, worst, est_err)
}

#[test]
fn smc_presses_10_n_on_a_5_kn_per_m_wall_with_the_sensor() {
    let (mean, worst, _) = contact_run(ForceSource::Sensor, true);
    assert!(worst < 0.5, "steady force {mean} N, worst error {worst} N");
}

/// Joints held by their friction hide a change of the contact force from the sensorless
/// estimate (the stiction rule keeps what they last showed); the contact spring carries it
/// on through the tool's motion against the surface. Here the joints read a steady 10 N
/// push while moving, then stop (stuck), and the vehicle moves into the surface at 2 mm/s
/// for 0.5 s: 5 N more on a 5 kN/m surface, that the stuck joints' torques do not show.
/// With the spring the estimate rises by those 5 N through the base's velocity; without it,
/// or with the sensor, it stays.
#[test]
fn a_force_that_stuck_joints_hide_is_carried_on_by_the_contact_spring() {
    let nominal = bravo_like();
    let model = Model::new(&nominal).unwrap();
    // the 10 N target into the surface (its setpoint's target is not what is tested)
    let (wall, _, mut press) = wall_task(&nominal);
    let d = wall.normal;
    let mut run = |source: ForceSource, spring: bool, surface: SurfaceFrame| {
        if let Some(f) = press.force.as_mut() {
            f.surface = surface;
        }
        let force = ForceConfig {
            static_friction_nm: [2.0; MAX_DOF],
            ..ForceConfig::with_source(source)
        };
        let mut g = *smc(&nominal, force).gains();
        if !spring {
            g.contact_spring_time_s = 0.0;
        }
        let mut c = Smc::new(&nominal, g, force).unwrap();
        let mut ws = model.workspace();
        let mut out = ControlOutput::zeros(6);
        let mut q = JointVec::from_slice(&Q0).unwrap();
        let mut jac = Jacobian::zeros();
        let mut push = Vec::new();
        for k in 0..300 {
            let t = k as f64 * DT;
            // 0.5 s moving (every joint at 0.02 rad/s or more, which the estimate sees, the
            // tool along the surface), 0.5 s stuck, the vehicle moving into the surface
            // from 1.0 s on
            model.tool_jacobian(&q, &mut ws, &mut jac).unwrap();
            let w: Vec<f64> = (0..6)
                .map(|i| (0..3).map(|r| jac[(r, i)] * d[r]).sum::<f64>())
                .collect();
            let mut qd = JointVec::zeros(6);
            if t < 0.5 {
                let c = [0.05, 0.05, -0.05, 0.05, 0.05, 0.05];
                let a =
                    (0..6).map(|i| c[i] * w[i]).sum::<f64>() / w.iter().map(|x| x * x).sum::<f64>();
                for i in 0..6 {
                    qd[i] = c[i] - a * w[i];
                    assert!(qd[i].abs() > 0.02, "joint {i} at {} rad/s", qd[i]);
                }
            }
            let mut base = BaseMotion::fixed(Vector3::new(0.0, 0.0, -9.81));
            let v = if t >= 1.0 { 0.002 } else { 0.0 };
            base.linear_velocity = d * v;
            // the torque that holds a 10 N push (τ = h − Jᵀ F_env, F_env = −10 d) at rest:
            // the joints' friction takes whatever the surface adds while they are stuck
            let mut tau = JointVec::zeros(6);
            model
                .bias(&q, &qd, &base, Terms::all(), &mut ws, &mut tau[..])
                .unwrap();
            for i in 0..6 {
                tau[i] += 10.0 * w[i];
            }
            let wrench = crate::control::ToolWrench {
                force_n: -d * (10.0 + 5000.0 * v * (t - 1.0).max(0.0)),
                moment_nm: Vector3::zeros(),
            };
            let input = ControlInput {
                dt_s: if k == 0 { 0.0 } else { DT },
                q: &q,
                qd: &qd,
                tau_measured: &tau,
                base: &base,
                setpoint: &press,
                sensor_wrench: (source == ForceSource::Sensor).then_some(&wrench),
            };
            c.update(&input, &mut out).unwrap();
            push.push(-out.force_estimate_n.unwrap().dot(&d));
            // a constant joint velocity: q̈ = 0, and the torque above holds the push
            for i in 0..6 {
                q[i] += qd[i] * DT;
            }
        }
        // the push at 1.0 s (stuck, before the vehicle moves) and at 1.5 s
        (push[199], push[299])
    };
    let (before, after) = run(ForceSource::Observer, true, SurfaceFrame::Earth);
    assert!((before - 10.0).abs() < 0.3, "stuck at {before} N");
    assert!(
        (after - 15.0).abs() < 0.3,
        "the spring carried it to {after} N"
    );
    // without it, or with a surface the runtime does not know to be fixed to the earth
    // (a vehicle-frame target, the vehicle's velocity unknown), or one fixed to the base,
    // which the vehicle's motion does not move against the tool: it stays
    for (spring, surface) in [
        (false, SurfaceFrame::Earth),
        (true, SurfaceFrame::Unknown),
        (true, SurfaceFrame::Base),
    ] {
        let (before, after) = run(ForceSource::Observer, spring, surface);
        assert!(
            (before - 10.0).abs() < 0.3 && (after - before).abs() < 0.05,
            "{spring} {surface:?}: {before} -> {after}"
        );
    }
    // the sensor reads the force itself: no spring on it
    let (before, after) = run(ForceSource::Sensor, true, SurfaceFrame::Earth);
    assert!(
        (before - 10.0).abs() < 0.3 && (after - 15.0).abs() < 0.3,
        "{before} -> {after}"
    );
}

/// The target at `Q0`, a 10 N force target straight down (its direction), smc on the wrist
/// sensor.
fn pressing_down(
    nominal: &ModelParams,
) -> (
    JointVec,
    ToolSetpoint,
    Vector3<f64>,
    Option<ForceSetpoint>,
    Smc,
) {
    let (qt, tool) = target(nominal, &Q0);
    let d = Vector3::new(0.0, 0.0, -1.0);
    let force = Some(ForceSetpoint {
        force_n: 10.0,
        direction: d,
        surface: SurfaceFrame::Base,
    });
    let c = smc(nominal, ForceConfig::with_source(ForceSource::Sensor));
    (qt, tool, d, force, c)
}

/// The force loop's anti-windup: with a force target and nothing to push on, the reference
/// offset creeps at the search speed at most (none of the proportional part, none at all
/// while the target itself still moves into the surface); a wall 6 mm past the target is
/// then found and pressed with 10 N, without the offset having run ahead of it.
#[test]
fn the_force_loop_searches_slowly_out_of_contact_and_then_presses() {
    let nominal = bravo_like();
    let (qt, tool, d, force, mut c) = pressing_down(&nominal);
    let v = c.gains().force_search_speed_m_s;
    assert!(v > 0.0);
    // a target moving into the surface faster than the search speed: no creep
    let mut moving = tool;
    moving.velocity_m_s = d * (2.0 * v);
    let sp_moving = Setpoint {
        tool: Some(moving),
        force,
        ..Setpoint::hold(qt)
    };
    let mut plant = Plant::new(&nominal, &Q0);
    plant.sensor = true;
    plant.run(&mut c, DT, 10, 0.5, &mut |_| sp_moving, &mut |_| {});
    assert_eq!(c.status().force_offset_m, 0.0, "{:?}", c.status());
    // the target at rest, no surface within reach: the offset grows, at most v per second
    let still = Setpoint {
        tool: Some(tool),
        force,
        ..Setpoint::hold(qt)
    };
    plant.run(&mut c, DT, 10, 0.4, &mut |_| still, &mut |s| {
        // nothing touched: the sensor reads no force
        assert!(s.out.force_estimate_n.unwrap().norm() < 1e-9);
    });
    let x_f = c.status().force_offset_m;
    assert!(
        x_f > 0.0 && x_f <= v * 0.4 + 1e-9,
        "offset {x_f} m after 0.4 s"
    );
    // a wall 6 mm past the target: found at the search speed, then pressed with 10 N
    let mut c = smc(&nominal, ForceConfig::with_source(ForceSource::Sensor));
    let mut plant = Plant::new(&nominal, &Q0);
    plant.sensor = true;
    plant.wall = Some(Wall {
        point: tool.position_m + d * 0.006,
        normal: d,
        stiffness: 5000.0,
    });
    let mut f = Vec::new();
    plant.run(&mut c, DT, 10, 3.0, &mut |_| still, &mut |s| {
        f.push(-s.f_env.dot(&d))
    });
    let peak = f.iter().copied().fold(0.0, f64::max);
    let tail = &f[f.len() - 100..];
    let mean = tail.iter().sum::<f64>() / tail.len() as f64;
    assert!((mean - 10.0).abs() < 0.5, "pressing {mean} N");
    assert!(peak < 13.0, "the touch peaked at {peak} N");
}

/// A force reading that flicks above the contact threshold for single cycles (a sensorless
/// estimate's free-motion noise) is not contact: the offset still only creeps, at the
/// search speed at most. Taken as contact, each flick would run the integral at its
/// contact gain (here, 0.4 s of it: about 9 mm against the 4 mm of the creep).
#[test]
fn a_force_reading_flicking_above_the_threshold_is_not_contact() {
    let nominal = bravo_like();
    let (qt, tool, d, force, mut c) = pressing_down(&nominal);
    let v = c.gains().force_search_speed_m_s;
    let threshold = c.gains().contact_threshold_n;
    let mut plant = Plant::new(&nominal, &Q0);
    plant.sensor = true;
    // a push of 4 N one cycle in four, else a pull of 1 N (the environment's force on the
    // tool is −push·d)
    plant.sensor_error = Some(|t| {
        let k = (t / DT).round() as i64;
        let push = if k % 4 == 1 { 4.0 } else { -1.0 };
        Vector3::new(0.0, 0.0, -1.0) * -push
    });
    let still = Setpoint {
        tool: Some(tool),
        force,
        ..Setpoint::hold(qt)
    };
    let mut flicks = 0;
    plant.run(&mut c, DT, 10, 0.4, &mut |_| still, &mut |s| {
        let push = -s.out.force_estimate_n.unwrap().dot(&d);
        if push > threshold {
            flicks += 1;
        }
    });
    assert!(
        flicks >= 15,
        "the reading flicked {flicks} times above {threshold} N"
    );
    let st = c.status();
    assert!(!st.in_contact, "{st:?}");
    let x_f = st.force_offset_m;
    assert!(
        x_f > 0.0 && x_f <= v * 0.4 + 1e-9,
        "offset {x_f} m after 0.4 s (the creep allows {} m)",
        v * 0.4
    );
}

/// In free motion the tare tracks the estimate's offset, which also hides a force that
/// builds slower than its time constant; with a contact expected (a contact task's
/// approach) the tare stays where it was and the same force shows in full. The impedance
/// law's estimate is tared the same way.
#[test]
fn a_contact_expected_keeps_the_tare_so_a_slowly_building_force_shows() {
    for law in ["smc", "impedance"] {
        a_contact_expected_keeps_the_tare_for(law);
    }
}

fn a_contact_expected_keeps_the_tare_for(law: &str) {
    use crate::control::impedance::{Impedance, ImpedanceGains};
    let nominal = bravo_like();
    let (qt, tool, _, _, _) = pressing_down(&nominal);
    let tau = SmcGains::default().tare_time_s;
    assert_eq!(tau, ImpedanceGains::default().tare_time_s);
    let mut seen = [0.0; 2];
    for (k, expected) in [false, true].into_iter().enumerate() {
        let cfg = ForceConfig::with_source(ForceSource::Sensor);
        let mut c: Box<dyn Controller> = if law == "smc" {
            Box::new(smc(&nominal, cfg))
        } else {
            Box::new(Impedance::new(&nominal, ImpedanceGains::default(), cfg).unwrap())
        };
        let mut plant = Plant::new(&nominal, &Q0);
        plant.sensor = true;
        // the reading builds at 5 N/s (nothing moves the arm: only the reading changes)
        plant.sensor_error = Some(|t| Vector3::new(0.0, 0.0, 5.0 * t));
        let sp = Setpoint {
            tool: Some(tool),
            contact_expected: expected,
            ..Setpoint::hold(qt)
        };
        let mut last = 0.0;
        plant.run(c.as_mut(), DT, 10, 1.0, &mut |_| sp, &mut |s| {
            last = s.out.force_estimate_n.unwrap().z
        });
        seen[k] = last;
    }
    // tracked: about the rate times the tare's time constant
    assert!(
        (seen[0] - 5.0 * tau).abs() < 0.3,
        "{law}, free motion: {} N (the tare's lag {} N)",
        seen[0],
        5.0 * tau
    );
    assert!(
        (seen[1] - 5.0).abs() < 0.2,
        "{law}, contact expected: {} N",
        seen[1]
    );
}

#[test]
fn smc_presses_10_n_sensorless_with_the_observer() {
    let (mean, worst, est_err) = contact_run(ForceSource::Observer, false);
    assert!(
        worst < 0.5,
        "steady force {mean} N, worst error {worst} N (estimate off by {est_err} N)"
    );
}

#[test]
fn smc_presses_10_n_sensorless_with_the_torque_residual() {
    let (mean, worst, est_err) = contact_run(ForceSource::Residual, false);
    assert!(
        worst < 0.5,
        "steady force {mean} N, worst error {worst} N (estimate off by {est_err} N)"
    );
}

/// A stuck joint that the reference moves gets its breakaway torque's excess over the
/// Coulomb level on top of the compensation at q̇_r (the same smooth sign); a moving joint,
/// or a joint whose breakaway is not known, gets the Coulomb level alone.
#[test]
fn a_stuck_joint_gets_its_breakaway_torque_and_a_moving_one_its_coulomb_level() {
    let nominal = with_joint_friction(&bravo_like(), 20.0, 6.0);
    let mut q1 = Q0;
    for (i, x) in q1.iter_mut().enumerate() {
        *x += if i % 2 == 0 { 0.02 } else { -0.02 };
    }
    let (_, tool) = target(&nominal, &q1);
    let q = JointVec::from_slice(&Q0).unwrap();
    // joints 0, 2, 4 at rest (stuck), 1, 3, 5 moving
    let qd = JointVec::from_slice(&[0.0, 0.05, 0.001, -0.04, 0.0, 0.03]).unwrap();
    let tau = JointVec::zeros(6);
    let base = crate::model::BaseMotion::fixed(Vector3::new(0.0, 0.0, -9.81));
    let sp = Setpoint {
        tool: Some(tool),
        ..Setpoint::hold(JointVec::from_slice(&q1).unwrap())
    };
    let input = ControlInput {
        dt_s: 0.0,
        q: &q,
        qd: &qd,
        tau_measured: &tau,
        base: &base,
        setpoint: &sp,
        sensor_wrench: None,
    };
    let run = |static_nm: f64, on: bool| {
        let force = ForceConfig {
            static_friction_nm: [static_nm; MAX_DOF],
            ..ForceConfig::default()
        };
        let mut g = *smc(&nominal, force).gains();
        if !on {
            g.breakaway_velocity_rad_s = 0.0;
        }
        let mut c = Smc::new(&nominal, g, force).unwrap();
        let mut out = ControlOutput::zeros(6);
        c.update(&input, &mut out).unwrap();
        out.torque_nm
    };
    let (with, without) = (run(10.0, true), run(10.0, false));
    for k in 0..6 {
        let d = with[k] - without[k];
        if qd[k].abs() < 0.005 {
            // 4 N·m of excess behind the smooth sign of q̇_r
            assert!(d.abs() > 0.05 && d.abs() < 4.0, "joint {k}: {d}");
        } else {
            assert_eq!(d, 0.0, "joint {k} moves: its Coulomb level alone");
        }
    }
    // unknown breakaway (0): nothing added
    assert_eq!(run(0.0, true), run(0.0, false));
    // over consecutive cycles a joint that stays stuck gets it every other cycle (pulsed,
    // the default), or in every cycle; a reset starts the pulse again
    let cycles = |pulsed: bool| {
        let force = ForceConfig {
            static_friction_nm: [10.0; MAX_DOF],
            ..ForceConfig::default()
        };
        let g = SmcGains {
            breakaway_pulsed: pulsed,
            ..*smc(&nominal, force).gains()
        };
        let mut c = Smc::new(&nominal, g, force).unwrap();
        let mut out = ControlOutput::zeros(6);
        let mut given = Vec::new();
        for i in 0..5 {
            if i == 3 {
                c.reset();
            }
            c.update(&input, &mut out).unwrap();
            given.push((out.torque_nm[0] - without[0]).abs() > 0.05);
        }
        given
    };
    assert_eq!(cycles(true), [true, false, true, true, false]);
    assert_eq!(cycles(false), [true; 5]);
}

fn velocity_smc(p: &ModelParams, force: ForceConfig) -> Smc {
    let g = SmcGains {
        actuation: Actuation::Velocity,
        ..*smc(p, force).gains()
    };
    Smc::new(p, g, force).unwrap()
}

/// The velocity form: finite joint velocities and no torques; at a well-conditioned pose
/// (no DLS damping) they realise the task velocity exactly, `J q̇_cmd = ẋ_d + Λ e` (the
/// posture only in the null space); a non-finite input holds (zero velocities); the torque
/// form gives no velocities.
#[test]
fn the_velocity_form_commands_the_task_velocity_through_the_dls_inverse() {
    let nominal = bravo_like();
    let mut q1 = Q0;
    for (i, x) in q1.iter_mut().enumerate() {
        *x += if i % 2 == 0 { 0.03 } else { -0.03 };
    }
    let (qt, mut tool) = target(&nominal, &q1);
    tool.velocity_m_s = Vector3::new(0.01, -0.02, 0.005);
    tool.angular_velocity_rad_s = Vector3::new(0.0, 0.02, -0.01);
    let mut c = velocity_smc(&nominal, ForceConfig::default());
    let g = *c.gains();
    let q = JointVec::from_slice(&Q0).unwrap();
    let qd = JointVec::from_slice(&[0.05, -0.02, 0.01, 0.0, 0.03, -0.04]).unwrap();
    let tau = JointVec::zeros(6);
    let base = crate::model::BaseMotion::fixed(Vector3::new(0.0, 0.0, -9.81));
    // the joint reference away from q: the posture acts, but only in the null space
    let mut qp = qt;
    qp[0] += 0.2;
    let sp = Setpoint {
        tool: Some(tool),
        ..Setpoint::hold(qp)
    };
    let input = ControlInput {
        dt_s: 0.0,
        q: &q,
        qd: &qd,
        tau_measured: &tau,
        base: &base,
        setpoint: &sp,
        sensor_wrench: None,
    };
    let mut out = ControlOutput::zeros(6);
    c.update(&input, &mut out).unwrap();
    let v = out.velocity_rad_s.expect("velocity commands");
    assert!(v.is_finite(), "{v:?}");
    assert!(
        out.torque_nm.iter().all(|t| *t == 0.0),
        "{:?}",
        out.torque_nm
    );
    assert!(
        out.force_estimate_n.is_some(),
        "the force estimate keeps working"
    );
    let st = *c.status();
    assert_eq!(st.task_dim, 6);
    assert_eq!(st.damping, 0.0, "cond {}", st.condition_number);
    let jac = c.jacobian();
    let vd = [
        tool.velocity_m_s.x,
        tool.velocity_m_s.y,
        tool.velocity_m_s.z,
        tool.angular_velocity_rad_s.x,
        tool.angular_velocity_rad_s.y,
        tool.angular_velocity_rad_s.z,
    ];
    for i in 0..6 {
        let jv: f64 = (0..6).map(|k| jac[(i, k)] * v[k]).sum();
        let want = vd[i] + g.lambda[i] * st.error[i];
        assert!(
            (jv - want).abs() < 1e-9 + 1e-6 * want.abs(),
            "row {i}: J q̇ = {jv}, ẋ_d + Λ e = {want}"
        );
    }
    assert!(st.error.iter().any(|e| e.abs() > 1e-3), "{:?}", st.error);
    // no acceleration-level terms in velocity actuation
    assert_eq!(st.adaptive, [0.0; 6]);
    // a non-finite input: hold (zero velocities), not limp
    let bad = JointVec::from_slice(&[f64::NAN; 6]).unwrap();
    let input_bad = ControlInput { q: &bad, ..input };
    c.update(&input_bad, &mut out).unwrap();
    assert_eq!(out.velocity_rad_s, Some(JointVec::zeros(6)));
    assert!(c.status().invalid_input);
    // the torque form: no velocities
    let mut t = smc(&nominal, ForceConfig::default());
    t.update(&input, &mut out).unwrap();
    assert!(out.velocity_rad_s.is_none());
    assert!(out.torque_nm.iter().any(|x| *x != 0.0));
}

/// The velocity form on joints with a velocity PI (the simulator's devices' gains) and
/// ±30 % model error: the Bravo's 6-D task and the Alpha's 3-D task with its posture
/// converge within 1 mm (1 mrad), the error never growing past its start.
#[test]
fn the_velocity_form_converges_in_free_space_on_velocity_controlled_joints() {
    // the Alpha with a geared motor's armature and friction (its light links alone would
    // make the devices' loop gains stiff beyond the plant's Euler sub-steps)
    let cases: [(ModelParams, Vec<f64>, f64); 2] = [
        (bravo_like(), Q0.to_vec(), 0.06),
        (
            with_joint_friction(&alpha_like(), 2.0, 1.0),
            vec![0.3, 1.2, 1.4, 0.2],
            0.05,
        ),
    ];
    for (nominal, q0, step) in cases {
        let n = q0.len();
        let truth = perturbed(&nominal, 1.3, 0.7, 1.3);
        let q1: Vec<f64> = q0
            .iter()
            .enumerate()
            .map(|(i, x)| x + if i % 2 == 0 { step } else { -step })
            .collect();
        let (qt, mut tool) = target(&nominal, &q1);
        if n < 6 {
            tool.rotation = None;
        }
        let mut c = velocity_smc(&nominal, ForceConfig::default());
        let mut plant = Plant::new(&truth, &q0);
        plant.preload_velocity_loop();
        let sp = Setpoint {
            tool: Some(tool),
            ..Setpoint::hold(qt)
        };
        let start = (plant.tool() - tool.position_m).norm();
        let mut errors = Vec::new();
        let mut rot = Vec::new();
        plant.run(&mut c, DT, 10, 4.0, &mut |_| sp, &mut |s| {
            assert!(s.out.velocity_rad_s.is_some());
            errors.push((s.tool - tool.position_m).norm());
        });
        let st = *c.status();
        rot.push(Vector3::new(st.error[3], st.error[4], st.error[5]).norm());
        let worst = errors.iter().copied().fold(0.0, f64::max);
        let last = errors[errors.len() - 200..]
            .iter()
            .copied()
            .fold(0.0, f64::max);
        println!(
            "velocity form, {n} joints: start {start:.4} m, worst {worst:.4} m, last second \
             {last:.2e} m, final orientation error {:.2e} rad",
            rot[0]
        );
        assert_eq!(st.task_dim, if n >= 6 { 6 } else { 3 });
        assert!(worst < 1.1 * start, "{n} joints: grew to {worst} m");
        assert!(last < 1e-3, "{n} joints: final error {last} m");
        assert!(
            rot[0] < 1e-3,
            "{n} joints: orientation error {} rad",
            rot[0]
        );
    }
}

/// The velocity form pressing a 5 kN/m wall with 10 N (the force loop moving the reference,
/// the devices' velocity loops holding it): (steady mean, worst steady error, peak) N.
fn velocity_contact_run(source: ForceSource, sensor: bool) -> (f64, f64, f64) {
    let nominal = bravo_like();
    let truth = perturbed(&nominal, 1.2, 0.8, 1.2);
    let (wall, free, press) = wall_task(&nominal);
    let d = wall.normal;
    let mut c = velocity_smc(&nominal, ForceConfig::with_source(source));
    let mut plant = Plant::new(&truth, &Q0);
    plant.preload_velocity_loop();
    plant.wall = Some(wall);
    plant.sensor = sensor;
    let mut f = Vec::new();
    let sp = |t: f64| if t < 1.5 { free } else { press };
    plant.run(&mut c, DT, 10, 7.0, &mut |t| sp(t), &mut |s| {
        f.push(-s.f_env.dot(&d));
        assert_eq!(s.out.force_source, Some(source));
    });
    let tail = &f[f.len() - 200..];
    let mean = tail.iter().sum::<f64>() / tail.len() as f64;
    let worst = tail.iter().map(|x| (x - 10.0).abs()).fold(0.0, f64::max);
    let peak = f.iter().copied().fold(0.0, f64::max);
    println!(
        "velocity form, {source:?}: steady force {mean:.3} N, worst steady error {worst:.3} N, \
         peak {peak:.2} N"
    );
    (mean, worst, peak)
}

#[test]
fn the_velocity_form_presses_10_n_on_a_5_kn_per_m_wall() {
    for (source, sensor, bound) in [
        (ForceSource::Sensor, true, 0.5),
        (ForceSource::Observer, false, 0.5),
    ] {
        let (mean, worst, peak) = velocity_contact_run(source, sensor);
        assert!(
            worst < bound,
            "{source:?}: steady force {mean} N, worst error {worst} N"
        );
        assert!(peak < 15.0, "{source:?}: peak {peak} N");
    }
}

#[test]
fn the_alpha_runs_a_3d_task_with_a_posture() {
    let nominal = alpha_like();
    let truth = perturbed(&nominal, 1.2, 0.8, 1.2);
    let q0 = [0.3, 1.2, 1.4, 0.2];
    let (qt, tool0) = target(&nominal, &[0.35, 1.15, 1.45, 0.25]);
    let tool = ToolSetpoint::at(tool0.position_m, None);
    let mut c = smc(&nominal, ForceConfig::default());
    let mut plant = Plant::new(&truth, &q0);
    let sp = Setpoint {
        tool: Some(tool),
        ..Setpoint::hold(qt)
    };
    let mut last = Vector3::zeros();
    plant.run(&mut c, DT, 10, 4.0, &mut |_| sp, &mut |s| last = s.tool);
    assert_eq!(c.status().task_dim, 3);
    let e = (last - tool.position_m).norm();
    assert!(e < 2e-3, "alpha position error {e} m");
}

// The stages alone, on a workspace filled by hand.

#[test]
fn the_sliding_surface_takes_the_task_rows_only() {
    let g = SmcGains::default();
    let mut d = super::stages::SmcData::new(6);
    d.m = 3;
    d.e = [0.01, -0.02, 0.03, 0.5, 0.5, 0.5];
    d.ed = [0.1, 0.2, -0.1, 1.0, 1.0, 1.0];
    super::stages::sliding_surface(&g, &mut d);
    let mut v = 0.0;
    for i in 0..3 {
        let s = d.ed[i] + g.lambda[i] * d.e[i];
        assert_eq!(d.s[i], s, "row {i}");
        v += 0.5 * g.lambda[i] * s * s;
    }
    assert_eq!(&d.s[3..], &[0.0; 3], "rows past the task's dimension");
    assert_eq!(d.v_lyap, v);
}

#[test]
fn without_a_force_target_the_force_loop_bleeds_its_offset_away() {
    let g = SmcGains::default();
    let mut st = super::stages::SmcState::default();
    let mut d = super::stages::SmcData::new(6);
    st.force_integral_m = 0.01;
    st.force_dir = Vector3::new(0.0, 0.0, -1.0);
    st.push_filtered = 4.0;
    d.target.position_m = Vector3::new(0.4, 0.0, 0.2);
    let sp = Setpoint::hold(JointVec::zeros(6));
    let dt = 0.01;
    super::stages::force_loop(&g, &mut st, &mut d, &sp, dt);
    let x_f = 0.01 * (-dt / g.force_bleed_s).exp();
    assert_eq!(st.force_integral_m, x_f);
    assert_eq!(d.x_f, x_f);
    assert_eq!(st.push_filtered, 0.0);
    assert!(!d.in_contact);
    assert_eq!(d.x_c, d.target.position_m + st.force_dir * x_f);
}

#[test]
fn a_position_task_has_no_orientation_error() {
    let mut d = super::stages::SmcData::new(6);
    d.x_c = Vector3::new(0.3, 0.1, 0.0);
    d.target.velocity_m_s = Vector3::new(0.0, 0.05, 0.0);
    d.twist = Vector6::new(0.01, 0.0, 0.0, 0.2, 0.2, 0.2);
    super::stages::errors(&mut d);
    assert_eq!(&d.e[..3], &[0.3, 0.1, 0.0]);
    assert_eq!(&d.ed[..3], &[-0.01, 0.05, 0.0]);
    assert_eq!(&d.e[3..], &[0.0; 3]);
    assert_eq!(&d.ed[3..], &[0.0; 3]);
}

fn arm_model(name: &str) -> Model {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config/arms")
        .join(format!("{name}.toml"));
    let arm = crate::config::ArmFile::load(&path).unwrap();
    Model::new(&crate::config::to_model::model_params(&arm, 1025.0).unwrap()).unwrap()
}

/// The Alpha 5's joints (armature 0.3 kg·m² against 0.5 N·m·s/rad) keep their velocity for
/// many of its 47 Hz bus's periods: its motion law is a sampled PD on an inertia, and gets the
/// inertial caps (λ 10 /s, K_s/Φ 30 /s instead of 7 and 14). The Bravo 7's joints settle on a
/// velocity within a few milliseconds: the friction caps at any rate. At 200 Hz neither cap
/// bites, and both arms run the defaults.
#[test]
fn an_inertia_dominated_arm_on_a_slow_bus_gets_the_inertial_caps() {
    let t = 1.0 / 46.5;
    let alpha = SmcGains::for_model(&arm_model("alpha5"), t);
    assert_eq!(alpha.period_caps, INERTIAL_CAPS);
    assert!(
        (alpha.lambda[0] * t - 0.215).abs() < 1e-3,
        "{:?}",
        alpha.lambda
    );
    let kt = alpha.k_s[0] / alpha.phi[0] * t;
    assert!(
        kt > 0.6 && kt <= INERTIAL_CAPS.robust_t + 1e-12,
        "(K/Φ) T = {kt}"
    );
    // the search ahead of a touch slows with the force integral the period allows
    let d = SmcGains::default();
    let ratio = alpha.force_ki_m_per_ns / d.force_ki_m_per_ns;
    assert!(ratio < 0.3, "{ratio}");
    assert!((alpha.force_search_speed_m_s - d.force_search_speed_m_s * ratio).abs() < 1e-12);

    let bravo = SmcGains::for_model(&arm_model("bravo7"), t);
    assert_eq!(bravo.period_caps, FRICTION_CAPS);
    assert!(bravo.lambda[0] * t <= FRICTION_CAPS.lambda_t + 1e-12);
    assert!(bravo.k_s[0] / bravo.phi[0] * t <= FRICTION_CAPS.robust_t + 1e-12);

    for name in ["alpha5", "bravo7"] {
        let g = SmcGains::for_model(&arm_model(name), 0.005);
        assert_eq!((g.lambda, g.k_s, g.phi), (d.lambda, d.k_s, d.phi), "{name}");
        assert_eq!(g.force_search_speed_m_s, d.force_search_speed_m_s, "{name}");
    }
    // the caps travel with the gains: the law's per-cycle capping keeps them
    assert_eq!(alpha.capped_for_period(t), alpha);
}
