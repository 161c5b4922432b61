//! What several laws do alike before their own work: check the input's lengths and
//! finiteness, take the cycle's time step, evaluate the model's terms at the measured state
//! (Jacobian, mass matrix, bias with and without friction) and read the tool target.

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Matrix3, Vector3, Vector6};

use crate::model::{BaseMotion, Jacobian, JointMatrix, Model, Pose, Terms, Workspace, MAX_DOF};

use super::observer::EstimatorTerms;
use super::{ControlError, ControlInput, Setpoint};

/// Each `(what, length)` must be `n`: the first that is not is the error.
pub(crate) fn check_lengths<const K: usize>(
    n: usize,
    lengths: [(&'static str, usize); K],
) -> Result<(), ControlError> {
    for (what, len) in lengths {
        if len != n {
            return Err(ControlError::Dimension {
                what,
                expected: n,
                got: len,
            });
        }
    }
    Ok(())
}

/// Checks the lengths an operational-space law needs (the joint state, the measured torque,
/// the joint setpoint).
pub(crate) fn check_dims(n: usize, input: &ControlInput<'_>) -> Result<(), ControlError> {
    check_lengths(
        n,
        [
            ("q", input.q.len()),
            ("qd", input.qd.len()),
            ("tau_measured", input.tau_measured.len()),
            ("setpoint.q", input.setpoint.q.len()),
        ],
    )
}

/// The time step a law integrates over: the measured one, clamped to 0.1 s, or none on the
/// first update after a reset.
pub(crate) fn cycle_dt(started: bool, dt_s: f64) -> f64 {
    if started {
        dt_s.clamp(0.0, 0.1)
    } else {
        0.0
    }
}

/// True when every number the laws read is finite.
pub(crate) fn input_finite(input: &ControlInput<'_>) -> bool {
    let b = input.base;
    let v3 = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
    input.q.is_finite()
        && input.qd.is_finite()
        && input.tau_measured.is_finite()
        && input.setpoint.q.is_finite()
        && input.setpoint.qd.is_finite()
        && v3(&b.omega)
        && v3(&b.domega)
        && v3(&b.linear_velocity)
        && v3(&b.linear_acceleration)
        && v3(&b.gravity)
        && v3(&b.water_velocity)
        && input.setpoint.tool.is_none_or(|t| {
            v3(&t.position_m)
                && v3(&t.velocity_m_s)
                && v3(&t.angular_velocity_rad_s)
                && t.rotation
                    .is_none_or(|r| r.coords.iter().all(|x| x.is_finite()))
        })
        && input
            .setpoint
            .force
            .is_none_or(|f| f.force_n.is_finite() && v3(&f.direction))
}

/// The friction torques of the model's parameters at q̇ (the same law as the RNEA's).
pub(crate) fn friction_torques(model: &Model, qd: &[f64], out: &mut [f64]) {
    for (i, j) in model.params().joints.iter().enumerate().take(out.len()) {
        let mut t = j.friction_viscous * qd[i];
        if j.friction_coulomb > 0.0 && j.friction_smoothing_velocity > 0.0 {
            t += j.friction_coulomb * (qd[i] / j.friction_smoothing_velocity).tanh();
        }
        out[i] = t;
    }
}

/// The bias ĥ(q, q̇, base) into `h`, and the same without friction into `h_nf`: the RNEA
/// without friction, the friction added once (its smooth sign is an update's costliest
/// scalar work).
pub(crate) fn bias_split(
    model: &Model,
    ws: &mut Workspace,
    q: &[f64],
    qd: &[f64],
    base: &BaseMotion,
    h: &mut [f64],
    h_nf: &mut [f64],
) -> Result<(), ControlError> {
    let no_friction = Terms {
        friction: false,
        ..Terms::all()
    };
    model.bias(q, qd, base, no_friction, ws, h_nf)?;
    friction_torques(model, qd, h);
    for (h, nf) in h.iter_mut().zip(h_nf.iter()) {
        *h += nf;
    }
    Ok(())
}

/// The model's terms at the measured state that the laws and the force estimate share: the
/// tool Jacobian (base frame), the mass matrix, and the bias with and without friction.
/// Preallocated with the law; [`LawTerms::evaluate`] fills it once a cycle.
#[derive(Debug, Clone)]
pub(crate) struct LawTerms {
    pub jac: Jacobian,
    pub mass: JointMatrix,
    pub h: [f64; MAX_DOF],
    pub h_nf: [f64; MAX_DOF],
    n: usize,
}

impl LawTerms {
    pub fn new(n: usize) -> Self {
        Self {
            jac: Jacobian::zeros(),
            mass: JointMatrix::zeros(),
            h: [0.0; MAX_DOF],
            h_nf: [0.0; MAX_DOF],
            n,
        }
    }

    /// The terms at `(q, qd)` with the base's motion; returns the tool's pose.
    pub fn evaluate(
        &mut self,
        model: &Model,
        ws: &mut Workspace,
        q: &[f64],
        qd: &[f64],
        base: &BaseMotion,
    ) -> Result<Pose, ControlError> {
        let n = self.n;
        let pose = model.tool_jacobian(q, ws, &mut self.jac)?;
        model.mass_matrix(q, Terms::all(), ws, &mut self.mass)?;
        bias_split(
            model,
            ws,
            q,
            qd,
            base,
            &mut self.h[..n],
            &mut self.h_nf[..n],
        )?;
        Ok(pose)
    }

    /// The terms as the force estimator takes them.
    pub fn estimator_terms(&self) -> EstimatorTerms<'_> {
        EstimatorTerms {
            mass: &self.mass,
            bias: &self.h[..self.n],
            bias_no_friction: &self.h_nf[..self.n],
            jacobian: &self.jac,
        }
    }

    /// The tool's twist `J q̇` (linear rows first).
    pub fn twist(&self, qd: &[f64]) -> Vector6<f64> {
        let mut t = Vector6::zeros();
        for k in 0..self.n {
            t += self.jac.column(k) * qd[k];
        }
        t
    }
}

/// The tool target of an operational-space law, base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ToolTarget {
    pub position_m: Vector3<f64>,
    /// The orientation target (base <- tool); `None` on an arm with fewer than six joints or
    /// a position-only setpoint: the task is then the 3-D position.
    pub rotation: Option<Matrix3<f64>>,
    pub velocity_m_s: Vector3<f64>,
    pub angular_velocity_rad_s: Vector3<f64>,
}

impl ToolTarget {
    /// The setpoint's tool target, or, without one, its joints through the forward
    /// kinematics (at rest). The orientation is kept only on an arm of six joints or more.
    pub fn from_setpoint(
        model: &Model,
        ws: &mut Workspace,
        sp: &Setpoint,
    ) -> Result<Self, ControlError> {
        let mut t = match sp.tool {
            Some(t) => Self {
                position_m: t.position_m,
                rotation: t.rotation.map(|r| r.to_rotation_matrix().into_inner()),
                velocity_m_s: t.velocity_m_s,
                angular_velocity_rad_s: t.angular_velocity_rad_s,
            },
            None => {
                let p = model.forward_kinematics(&sp.q, ws)?;
                Self {
                    position_m: p.translation,
                    rotation: Some(p.rotation),
                    velocity_m_s: Vector3::zeros(),
                    angular_velocity_rad_s: Vector3::zeros(),
                }
            }
        };
        if model.dof() < 6 {
            t.rotation = None;
        }
        Ok(t)
    }

    /// The task's dimension: 6 with an orientation target, 3 without.
    pub fn task_dim(&self) -> usize {
        if self.rotation.is_some() {
            6
        } else {
            3
        }
    }
}
