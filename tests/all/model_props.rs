//! Property tests of the arm model over random arms and random states.

use crate::model_common::*;
use mavarm::model::*;
use nalgebra::{Matrix3, Vector3};
use proptest::prelude::*;

fn terms_variants() -> [Terms; 3] {
    [
        Terms::rigid(),
        Terms::all(),
        Terms {
            drag: false,
            friction: false,
            ..Terms::all()
        },
    ]
}

/// Symmetric M, positive definite (Cholesky succeeds with positive pivots).
fn check_spd(m: &JointMatrix, n: usize) {
    let scale = mat_max_abs(m, n);
    for i in 0..n {
        for j in 0..n {
            assert!(
                (m[(i, j)] - m[(j, i)]).abs() <= 1e-12 * scale,
                "M not symmetric at {i},{j}"
            );
        }
    }
    let mut l = *m;
    let mut b = vec![1.0; n];
    cholesky_solve(&mut l, n, &mut b).expect("M positive definite");
    let e = m.view((0, 0), (n, n)).into_owned().symmetric_eigenvalues();
    assert!(e.min() > 0.0, "eigenvalues {e}");
}

proptest! {
    // A fixed seed: CI runs the same 96 arms every time, and a failure reproduces.
    #![proptest_config(ProptestConfig {
        cases: 96,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x04D0_DE15),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn mass_matrix_spd(seed in any::<u64>()) {
        let model = Model::new(&random_arm(seed, 7)).unwrap();
        let n = model.dof();
        let mut ws = model.workspace();
        let mut rng = Rng(seed ^ 0x55);
        let q = rng.joint_vec(n, 3.0);
        let mut m = JointMatrix::zeros();
        for t in terms_variants() {
            model.mass_matrix(&q, t, &mut ws, &mut m).unwrap();
            check_spd(&m, n);
            for i in 0..MAX_DOF { for j in 0..MAX_DOF { if i >= n || j >= n { prop_assert_eq!(m[(i, j)], 0.0); } } }
        }
    }

    #[test]
    fn rnea_equals_m_qdd_plus_h(seed in any::<u64>()) {
        let model = Model::new(&random_arm(seed, 7)).unwrap();
        let n = model.dof();
        let mut ws = model.workspace();
        let mut rng = Rng(seed ^ 0x77);
        let (q, qd, qdd) = (rng.joint_vec(n, 3.0), rng.joint_vec(n, 2.0), rng.joint_vec(n, 5.0));
        let base = random_base(&mut rng);
        for t in terms_variants() {
            let mut tau = vec![0.0; n];
            let mut h = vec![0.0; n];
            let mut m = JointMatrix::zeros();
            model.inverse_dynamics(&q, &qd, &qdd, &base, t, &mut ws, &mut tau).unwrap();
            model.bias(&q, &qd, &base, t, &mut ws, &mut h).unwrap();
            model.mass_matrix(&q, t, &mut ws, &mut m).unwrap();
            for i in 0..n {
                let mq: f64 = (0..n).map(|k| m[(i, k)] * qdd[k]).sum();
                let e = tau[i] - (mq + h[i]);
                prop_assert!(e.abs() < 1e-9 * (1.0 + tau[i].abs()), "joint {i}: {} vs {}", tau[i], mq + h[i]);
            }
        }
    }

    #[test]
    fn coriolis_matrix_skew_and_consistent(seed in any::<u64>()) {
        let model = Model::new(&random_arm(seed, 7)).unwrap();
        let n = model.dof();
        let mut ws = model.workspace();
        let mut rng = Rng(seed ^ 0x99);
        let (q, qd) = (rng.joint_vec(n, 3.0), rng.joint_vec(n, 2.0));
        for added in [false, true] {
            let t = Terms { added_mass: added, ..Terms::none() };
            let mut c = JointMatrix::zeros();
            model.coriolis_matrix(&q, &qd, t, &mut ws, &mut c).unwrap();
            // C q̇ = velocity products of the RNEA (fixed base, no gravity, drag, friction)
            let mut h = vec![0.0; n];
            model.bias(&q, &qd, &BaseMotion::fixed(Vector3::zeros()), t, &mut ws, &mut h).unwrap();
            for i in 0..n {
                let cq: f64 = (0..n).map(|k| c[(i, k)] * qd[k]).sum();
                prop_assert!((cq - h[i]).abs() < 1e-9 * (1.0 + h[i].abs()), "C qd {cq} vs h {}", h[i]);
            }
            // Ṁ by central difference along q̇
            let eps = 1e-6;
            let qp: Vec<f64> = q.iter().zip(&qd).map(|(a, b)| a + eps * b).collect();
            let qm: Vec<f64> = q.iter().zip(&qd).map(|(a, b)| a - eps * b).collect();
            let (mut mp, mut mm) = (JointMatrix::zeros(), JointMatrix::zeros());
            model.mass_matrix(&qp, t, &mut ws, &mut mp).unwrap();
            model.mass_matrix(&qm, t, &mut ws, &mut mm).unwrap();
            let mdot = (mp - mm) / (2.0 * eps);
            let s = mdot - c * 2.0;
            let scale = 1.0 + mat_max_abs(&mdot, n) + mat_max_abs(&c, n);
            for i in 0..n { for j in 0..n {
                prop_assert!((s[(i, j)] + s[(j, i)]).abs() < 1e-6 * scale, "Mdot-2C not skew at {i},{j}: {} {}", s[(i, j)], s[(j, i)]);
            } }
            // Cᵀ q̇ helper
            let mut ctq = vec![0.0; n];
            model.coriolis_transpose_qd(&q, &qd, t, &mut ws, &mut ctq).unwrap();
            for i in 0..n {
                let e: f64 = (0..n).map(|k| c[(k, i)] * qd[k]).sum();
                prop_assert!((ctq[i] - e).abs() < 1e-12 * (1.0 + e.abs()));
            }
        }
    }

    #[test]
    fn forward_dynamics_inverts_inverse_dynamics(seed in any::<u64>()) {
        let model = Model::new(&random_arm(seed, 7)).unwrap();
        let n = model.dof();
        let mut ws = model.workspace();
        let mut rng = Rng(seed ^ 0x11);
        let (q, qd, qdd) = (rng.joint_vec(n, 3.0), rng.joint_vec(n, 2.0), rng.joint_vec(n, 5.0));
        let base = random_base(&mut rng);
        let w = Wrench::new(rng.uniform(-20.0, 20.0), rng.uniform(-20.0, 20.0), rng.uniform(-20.0, 20.0),
                            rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0));
        let mut jac = Jacobian::zeros();
        model.tool_jacobian(&q, &mut ws, &mut jac).unwrap();
        for t in terms_variants() {
            let mut tau = vec![0.0; n];
            model.inverse_dynamics(&q, &qd, &qdd, &base, t, &mut ws, &mut tau).unwrap();
            // τ − Jᵀ F must produce the same motion as τ_id: so apply τ = τ_id + Jᵀ F.
            let tau_c: Vec<f64> = (0..n).map(|i| tau[i] + jac.column(i).dot(&w)).collect();
            let mut out = vec![0.0; n];
            model.forward_dynamics(&q, &qd, &tau_c, Some(&w), &base, t, &mut ws, &mut out).unwrap();
            for i in 0..n { prop_assert!((out[i] - qdd[i]).abs() < 1e-7 * (1.0 + qdd[i].abs()), "{out:?} vs {qdd:?}"); }
            model.forward_dynamics(&q, &qd, &tau, None, &base, t, &mut ws, &mut out).unwrap();
            for i in 0..n { prop_assert!((out[i] - qdd[i]).abs() < 1e-7 * (1.0 + qdd[i].abs())); }
        }
    }

    #[test]
    fn jacobian_matches_finite_differences(seed in any::<u64>()) {
        let model = Model::new(&random_arm(seed, 8)).unwrap();
        let n = model.dof();
        let mut ws = model.workspace();
        let mut rng = Rng(seed ^ 0x33);
        let q = rng.joint_vec(n, 3.0);
        let qd = rng.joint_vec(n, 2.0);
        let mut jac = Jacobian::zeros();
        let pose = model.tool_jacobian(&q, &mut ws, &mut jac).unwrap();
        let eps = 1e-6;
        for k in 0..n {
            let mut qp = q.clone(); qp[k] += eps;
            let mut qm = q.clone(); qm[k] -= eps;
            let pp = model.forward_kinematics(&qp, &mut ws).unwrap();
            let pm = model.forward_kinematics(&qm, &mut ws).unwrap();
            let dp = (pp.translation - pm.translation) / (2.0 * eps);
            let dr = (pp.rotation - pm.rotation) / (2.0 * eps);
            let w = dr * pose.rotation.transpose(); // skew(ω)
            let omega = Vector3::new(w[(2, 1)], w[(0, 2)], w[(1, 0)]);
            for r in 0..3 {
                prop_assert!((jac[(r, k)] - dp[r]).abs() < 1e-7, "lin col {k}");
                prop_assert!((jac[(3 + r, k)] - omega[r]).abs() < 1e-7, "ang col {k}");
            }
        }
        // world-frame Jacobian rows are rotated rows
        let rwb: Matrix3<f64> = rng.rotation().to_rotation_matrix().into_inner();
        let mut jw = Jacobian::zeros();
        model.tool_jacobian_world(&q, &rwb, &mut ws, &mut jw).unwrap();
        for k in 0..n {
            let l: Vector3<f64> = rwb * jac.fixed_view::<3, 1>(0, k);
            let a: Vector3<f64> = rwb * jac.fixed_view::<3, 1>(3, k);
            prop_assert!((jw.fixed_view::<3, 1>(0, k) - l).norm() < 1e-12);
            prop_assert!((jw.fixed_view::<3, 1>(3, k) - a).norm() < 1e-12);
        }
        // twist = J q̇
        let tw = model.tool_twist(&q, &qd, &mut ws).unwrap();
        let jq = jac * nalgebra::SVector::<f64, MAX_DOF>::from_fn(|i, _| if i < n { qd[i] } else { 0.0 });
        prop_assert!((tw - jq).norm() < 1e-12);
        // J̇q̇ = d/dt (J(q + q̇ t) q̇) at t = 0
        let jdqd = model.tool_jdot_qdot(&q, &qd, &mut ws).unwrap();
        let h = 1e-6;
        let qp: Vec<f64> = q.iter().zip(&qd).map(|(a, b)| a + h * b).collect();
        let qm: Vec<f64> = q.iter().zip(&qd).map(|(a, b)| a - h * b).collect();
        let tp = model.tool_twist(&qp, &qd, &mut ws).unwrap();
        let tm = model.tool_twist(&qm, &qd, &mut ws).unwrap();
        let fd = (tp - tm) / (2.0 * h);
        prop_assert!((fd - jdqd).norm() < 1e-6 * (1.0 + fd.norm()), "Jdot qd {jdqd} vs fd {fd}");
    }

    #[test]
    fn buoyancy_cancels_gravity_when_neutral(seed in any::<u64>()) {
        let mut p = random_arm(seed, 7);
        let rho = p.water.density_kg_m3;
        for j in &mut p.joints { for b in &mut j.bodies { b.cob_m = b.com_m; b.volume_m3 = b.mass_kg / rho; } }
        let model = Model::new(&p).unwrap();
        let n = model.dof();
        let mut ws = model.workspace();
        let mut rng = Rng(seed ^ 0x44);
        let q = rng.joint_vec(n, 3.0);
        let gvec = rng.unit() * 9.81;
        let mut g = vec![0.0; n];
        let mut g_dry = vec![0.0; n];
        model.gravity_torques(&q, &gvec, Terms::all(), &mut ws, &mut g).unwrap();
        model.gravity_torques(&q, &gvec, Terms::rigid(), &mut ws, &mut g_dry).unwrap();
        let scale = 1.0 + g_dry.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        for i in 0..n { prop_assert!(g[i].abs() < 1e-12 * scale, "joint {i}: {} (dry {})", g[i], g_dry[i]); }
    }

    #[test]
    fn base_linear_acceleration_is_gravity_minus_a(seed in any::<u64>()) {
        let model = Model::new(&random_arm(seed, 7)).unwrap();
        let n = model.dof();
        let mut ws = model.workspace();
        let mut rng = Rng(seed ^ 0x66);
        let (q, qd, qdd) = (rng.joint_vec(n, 3.0), rng.joint_vec(n, 2.0), rng.joint_vec(n, 5.0));
        let mut base = random_base(&mut rng);
        base.omega = Vector3::zeros();
        base.domega = Vector3::zeros();
        let mut equiv = base;
        equiv.linear_acceleration = Vector3::zeros();
        equiv.gravity = base.gravity - base.linear_acceleration;
        let (mut t1, mut t2) = (vec![0.0; n], vec![0.0; n]);
        model.inverse_dynamics(&q, &qd, &qdd, &base, Terms::rigid(), &mut ws, &mut t1).unwrap();
        model.inverse_dynamics(&q, &qd, &qdd, &equiv, Terms::rigid(), &mut ws, &mut t2).unwrap();
        for i in 0..n { prop_assert!((t1[i] - t2[i]).abs() < 1e-10 * (1.0 + t1[i].abs())); }
        // and the base acceleration does matter
        let mut still = base; still.linear_acceleration = Vector3::zeros();
        let mut t3 = vec![0.0; n];
        model.inverse_dynamics(&q, &qd, &qdd, &still, Terms::rigid(), &mut ws, &mut t3).unwrap();
        let diff: f64 = (0..n).map(|i| (t1[i] - t3[i]).abs()).sum();
        prop_assert!(diff > 1e-6 || base.linear_acceleration.norm() < 1e-3);
    }

    /// The moving-base RNEA against an independent computation: Newton–Euler per body from
    /// finite differences in time of the world-frame body motion, mapped by the body Jacobians.
    #[test]
    fn moving_base_matches_newton_euler_from_finite_differences(seed in any::<u64>()) {
        let mut p = random_arm(seed, 5);
        for j in &mut p.joints { j.armature_kg_m2 = 0.0; }
        let model = Model::new(&p).unwrap();
        let n = model.dof();
        let mut ws = model.workspace();
        let mut rng = Rng(seed ^ 0x22);
        let (q, qd, qdd) = (rng.joint_vec(n, 3.0), rng.joint_vec(n, 1.5), rng.joint_vec(n, 3.0));
        let base = random_base(&mut rng);
        let mut tau = vec![0.0; n];
        model.inverse_dynamics(&q, &qd, &qdd, &base, Terms::rigid(), &mut ws, &mut tau).unwrap();

        // world frame = base frame at t = 0; base rotation Exp(ω t + ½ ω̇ t²), origin ½ a t² (+ v t)
        let pose_at = |t: f64, ws: &mut Workspace, i: usize| {
            let qt: Vec<f64> = (0..n).map(|k| q[k] + qd[k] * t + 0.5 * qdd[k] * t * t).collect();
            model.forward_kinematics(&qt, ws).unwrap();
            let bp = ws.body_pose(i);
            let rb = nalgebra::Rotation3::new(base.omega * t + base.domega * (0.5 * t * t)).into_inner();
            let xb = base.linear_velocity * t + base.linear_acceleration * (0.5 * t * t);
            (rb * bp.rotation, rb * bp.translation + xb)
        };
        let h = 1e-4;
        let mut expect = vec![0.0; n];
        model.forward_kinematics(&q, &mut ws).unwrap();
        let poses: Vec<_> = (0..n).map(|i| ws.body_pose(i)).collect();
        for i in 0..n {
            let spec = &p.joints[i];
            let m: f64 = spec.bodies.iter().map(|b| b.mass_kg).sum();
            let c_local = spec.bodies.iter().map(|b| b.com_m * b.mass_kg).sum::<Vector3<f64>>() / m;
            let mut i_com = Matrix3::zeros();
            for b in &spec.bodies {
                let d = b.com_m - c_local;
                i_com += b.inertia_com_kg_m2 + (Matrix3::identity() * d.dot(&d) - d * d.transpose()) * b.mass_kg;
            }
            let com = |t: f64, ws: &mut Workspace| { let (r, pp) = pose_at(t, ws, i); r * c_local + pp };
            let acc = (com(h, &mut ws) - com(0.0, &mut ws) * 2.0 + com(-h, &mut ws)) / (h * h);
            let omega_at = |t: f64, ws: &mut Workspace| {
                let (rp, _) = pose_at(t + h, ws, i);
                let (rm, _) = pose_at(t - h, ws, i);
                let (r0, _) = pose_at(t, ws, i);
                let w = (rp - rm) / (2.0 * h) * r0.transpose();
                Vector3::new(w[(2, 1)] - w[(1, 2)], w[(0, 2)] - w[(2, 0)], w[(1, 0)] - w[(0, 1)]) * 0.5
            };
            let w0 = omega_at(0.0, &mut ws);
            let alpha = (omega_at(h, &mut ws) - omega_at(-h, &mut ws)) / (2.0 * h);
            let r0 = poses[i].rotation;
            let iw = r0 * i_com * r0.transpose();
            let f = (acc - base.gravity) * m;
            let nn = iw * alpha + w0.cross(&(iw * w0));
            let cw = poses[i].transform_point(&c_local);
            for k in 0..n {
                if !model.is_ancestor(k, i) { continue; }
                let z: Vector3<f64> = poses[k].rotation.column(2).into_owned();
                expect[k] += match p.joints[k].kind {
                    JointKind::Revolute => z.cross(&(cw - poses[k].translation)).dot(&f) + z.dot(&nn),
                    JointKind::Prismatic => z.dot(&f),
                };
            }
        }
        let scale = 1.0 + expect.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        for k in 0..n { prop_assert!((tau[k] - expect[k]).abs() < 2e-4 * scale, "joint {k}: rnea {} vs NE {}", tau[k], expect[k]); }
    }
}

#[test]
fn coaxial_base_rotation_equals_joint_velocity() {
    // Base spinning at ω about its z axis, first joint about the same axis through the base
    // origin: the arm moves exactly as a fixed-base arm with q̇₀ + ω.
    for seed in 0..40u64 {
        let mut p = random_arm(seed, 6);
        p.joints[0].kind = JointKind::Revolute;
        p.joints[0].origin = nalgebra::Isometry3::identity();
        p.joints[0].parent = None;
        for j in p.joints.iter_mut().skip(1) {
            if j.parent.is_none() {
                j.parent = Some(0);
            }
        }
        let model = Model::new(&p).unwrap();
        let n = model.dof();
        let mut ws = model.workspace();
        let mut rng = Rng(seed);
        let (q, qd, qdd) = (
            rng.joint_vec(n, 3.0),
            rng.joint_vec(n, 2.0),
            rng.joint_vec(n, 4.0),
        );
        let w = rng.uniform(-2.0, 2.0);
        let g = rng.unit() * 9.81;
        let mut base = BaseMotion::fixed(g);
        base.omega = Vector3::new(0.0, 0.0, w);
        let mut qd2 = qd.clone();
        qd2[0] += w;
        let (mut t1, mut t2, mut t0) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        model
            .inverse_dynamics(&q, &qd, &qdd, &base, Terms::rigid(), &mut ws, &mut t1)
            .unwrap();
        model
            .inverse_dynamics(
                &q,
                &qd2,
                &qdd,
                &BaseMotion::fixed(g),
                Terms::rigid(),
                &mut ws,
                &mut t2,
            )
            .unwrap();
        model
            .inverse_dynamics(
                &q,
                &qd,
                &qdd,
                &BaseMotion::fixed(g),
                Terms::rigid(),
                &mut ws,
                &mut t0,
            )
            .unwrap();
        for i in 0..n {
            assert!(
                (t1[i] - t2[i]).abs() < 1e-10 * (1.0 + t1[i].abs()),
                "seed {seed} joint {i}"
            );
        }
        if n > 1 && w.abs() > 0.5 {
            let d: f64 = (0..n).map(|i| (t1[i] - t0[i]).abs()).sum();
            assert!(d > 1e-6, "base rotation had no effect");
        }
    }
}

fn rk4_energy_drift(seed: u64, terms: Terms) -> (f64, f64) {
    let model = Model::new(&random_arm(seed, 4)).unwrap();
    let n = model.dof();
    let mut ws = model.workspace();
    let mut rng = Rng(seed ^ 0xabc);
    let g = rng.unit() * 9.81;
    let base = BaseMotion::fixed(g);
    let mut q = rng.joint_vec(n, 2.0);
    let mut qd = rng.joint_vec(n, 1.0);
    let tau = vec![0.0; n];
    let energy = |q: &[f64], qd: &[f64], ws: &mut Workspace| {
        let mut m = JointMatrix::zeros();
        model.mass_matrix(q, terms, ws, &mut m).unwrap();
        let mut ke = 0.0;
        for i in 0..n {
            for j in 0..n {
                ke += 0.5 * qd[i] * m[(i, j)] * qd[j];
            }
        }
        ke + potential(&model, q, &g, terms.buoyancy, ws)
    };
    let e0 = energy(&q, &qd, &mut ws);
    let dt = 2e-4;
    let acc = |q: &[f64], qd: &[f64], ws: &mut Workspace| {
        let mut a = vec![0.0; n];
        model
            .forward_dynamics(q, qd, &tau, None, &base, terms, ws, &mut a)
            .unwrap();
        a
    };
    let mut ke_max: f64 = 0.0;
    for _ in 0..1000 {
        let k1v = qd.clone();
        let k1a = acc(&q, &qd, &mut ws);
        let q2: Vec<f64> = (0..n).map(|i| q[i] + 0.5 * dt * k1v[i]).collect();
        let v2: Vec<f64> = (0..n).map(|i| qd[i] + 0.5 * dt * k1a[i]).collect();
        let k2a = acc(&q2, &v2, &mut ws);
        let q3: Vec<f64> = (0..n).map(|i| q[i] + 0.5 * dt * v2[i]).collect();
        let v3: Vec<f64> = (0..n).map(|i| qd[i] + 0.5 * dt * k2a[i]).collect();
        let k3a = acc(&q3, &v3, &mut ws);
        let q4: Vec<f64> = (0..n).map(|i| q[i] + dt * v3[i]).collect();
        let v4: Vec<f64> = (0..n).map(|i| qd[i] + dt * k3a[i]).collect();
        let k4a = acc(&q4, &v4, &mut ws);
        for i in 0..n {
            q[i] += dt / 6.0 * (k1v[i] + 2.0 * v2[i] + 2.0 * v3[i] + v4[i]);
            qd[i] += dt / 6.0 * (k1a[i] + 2.0 * k2a[i] + 2.0 * k3a[i] + k4a[i]);
        }
        ke_max = ke_max.max(qd.iter().map(|v| v.abs()).fold(0.0, f64::max));
    }
    let e1 = energy(&q, &qd, &mut ws);
    (e1 - e0, e0.abs() + 1.0)
}

#[test]
fn free_arm_conserves_energy() {
    for seed in 0..12u64 {
        for terms in [
            Terms::rigid(),
            Terms {
                drag: false,
                friction: false,
                ..Terms::all()
            },
        ] {
            let (d, scale) = rk4_energy_drift(seed, terms);
            assert!(
                d.abs() < 1e-7 * scale,
                "seed {seed} {terms:?}: energy drift {d}"
            );
        }
    }
}

#[test]
fn friction_and_drag_dissipate() {
    for seed in 0..12u64 {
        let (d, scale) = rk4_energy_drift(
            seed,
            Terms {
                buoyancy: true,
                ..Terms::all()
            },
        );
        assert!(
            d < -1e-6 * scale,
            "seed {seed}: energy did not decrease ({d})"
        );
    }
}
