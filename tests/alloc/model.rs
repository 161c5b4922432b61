//! The model allocates nothing per call once its workspace exists: a counting global allocator
//! around every evaluation function, for a 6-DOF and a 4-DOF arm.

use mavarm::model::*;
use nalgebra::{Matrix3, Vector3};

use crate::common::count;

struct St {
    ws: Workspace,
    q: [f64; MAX_DOF],
    qd: [f64; MAX_DOF],
    qdd: [f64; MAX_DOF],
    out: [f64; MAX_DOF],
    jac: Jacobian,
    m: JointMatrix,
    c: JointMatrix,
    base: BaseMotion,
    wrench: Wrench,
    n: usize,
}

type Call = (&'static str, fn(&Model, &mut St));

const CALLS: &[Call] = &[
    ("forward_kinematics", |md, s| {
        md.forward_kinematics(&s.q[..s.n], &mut s.ws).unwrap();
    }),
    ("tool_jacobian", |md, s| {
        md.tool_jacobian(&s.q[..s.n], &mut s.ws, &mut s.jac)
            .unwrap();
    }),
    ("tool_jacobian_world", |md, s| {
        md.tool_jacobian_world(&s.q[..s.n], &Matrix3::identity(), &mut s.ws, &mut s.jac)
            .unwrap();
    }),
    ("tool_twist", |md, s| {
        md.tool_twist(&s.q[..s.n], &s.qd[..s.n], &mut s.ws).unwrap();
    }),
    ("tool_jdot_qdot", |md, s| {
        md.tool_jdot_qdot(&s.q[..s.n], &s.qd[..s.n], &mut s.ws)
            .unwrap();
    }),
    ("mass_matrix rigid", |md, s| {
        md.mass_matrix(&s.q[..s.n], Terms::rigid(), &mut s.ws, &mut s.m)
            .unwrap();
    }),
    ("mass_matrix hydro", |md, s| {
        md.mass_matrix(&s.q[..s.n], Terms::all(), &mut s.ws, &mut s.m)
            .unwrap();
    }),
    ("inverse_dynamics rigid", |md, s| {
        let n = s.n;
        md.inverse_dynamics(
            &s.q[..n],
            &s.qd[..n],
            &s.qdd[..n],
            &s.base,
            Terms::rigid(),
            &mut s.ws,
            &mut s.out[..n],
        )
        .unwrap();
    }),
    ("inverse_dynamics hydro", |md, s| {
        let n = s.n;
        md.inverse_dynamics(
            &s.q[..n],
            &s.qd[..n],
            &s.qdd[..n],
            &s.base,
            Terms::all(),
            &mut s.ws,
            &mut s.out[..n],
        )
        .unwrap();
    }),
    ("bias", |md, s| {
        let n = s.n;
        md.bias(
            &s.q[..n],
            &s.qd[..n],
            &s.base,
            Terms::all(),
            &mut s.ws,
            &mut s.out[..n],
        )
        .unwrap();
    }),
    ("gravity_torques", |md, s| {
        let n = s.n;
        let g = s.base.gravity;
        md.gravity_torques(&s.q[..n], &g, Terms::all(), &mut s.ws, &mut s.out[..n])
            .unwrap();
    }),
    ("coriolis_matrix", |md, s| {
        md.coriolis_matrix(&s.q[..s.n], &s.qd[..s.n], Terms::all(), &mut s.ws, &mut s.c)
            .unwrap();
    }),
    ("coriolis_transpose_qd", |md, s| {
        let n = s.n;
        md.coriolis_transpose_qd(
            &s.q[..n],
            &s.qd[..n],
            Terms::all(),
            &mut s.ws,
            &mut s.out[..n],
        )
        .unwrap();
    }),
    ("forward_dynamics", |md, s| {
        let n = s.n;
        md.forward_dynamics(
            &s.q[..n],
            &s.qd[..n],
            &s.qdd[..n],
            None,
            &s.base,
            Terms::all(),
            &mut s.ws,
            &mut s.out[..n],
        )
        .unwrap();
    }),
    ("forward_dynamics with contact", |md, s| {
        let n = s.n;
        let w = s.wrench;
        md.forward_dynamics(
            &s.q[..n],
            &s.qd[..n],
            &s.qdd[..n],
            Some(&w),
            &s.base,
            Terms::all(),
            &mut s.ws,
            &mut s.out[..n],
        )
        .unwrap();
    }),
];

fn check_arm(params: &ModelParams) {
    let model = Model::new(params).unwrap();
    let mut s = St {
        ws: model.workspace(),
        q: [0.3, -0.7, 1.1, 0.4, -1.9, 0.8, 0.0, 0.0],
        qd: [0.5, 0.2, -0.4, 1.0, 0.3, -0.6, 0.0, 0.0],
        qdd: [1.0, -2.0, 0.5, 0.1, 3.0, -1.0, 0.0, 0.0],
        out: [0.0; MAX_DOF],
        jac: Jacobian::zeros(),
        m: JointMatrix::zeros(),
        c: JointMatrix::zeros(),
        base: BaseMotion {
            omega: Vector3::new(0.1, -0.2, 0.3),
            domega: Vector3::new(0.5, 0.1, -0.2),
            linear_velocity: Vector3::new(0.3, 0.0, -0.1),
            linear_acceleration: Vector3::new(0.2, 1.0, -0.5),
            gravity: Vector3::new(0.5, -0.3, 9.7),
            water_velocity: Vector3::new(0.2, 0.1, 0.0),
        },
        wrench: Wrench::new(1.0, 2.0, -3.0, 0.1, 0.2, 0.3),
        n: model.dof(),
    };
    for (name, f) in CALLS {
        f(&model, &mut s); // warm-up
        let (k, ()) = count(|| {
            for _ in 0..100 {
                f(&model, &mut s);
            }
        });
        assert_eq!(
            k, 0,
            "{name} allocated {k} times in 100 calls (n = {})",
            s.n
        );
    }
}

#[test]
fn model_calls_do_not_allocate() {
    // the counter works
    let (k, v) = count(|| vec![1u8; 16]);
    assert!(k >= 1 && v.len() == 16);
    check_arm(&sample::bravo_like());
    check_arm(&sample::alpha_like());
}
