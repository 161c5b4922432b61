//! The joint-space hold: `τ = Kp (q* − q) + Kd (q̇* − q̇) + Ki ∫(q* − q) + ĝ(q)`, with `ĝ` the
//! gravity and buoyancy torques of the controller's (nominal) model for the gravity the base
//! motion gives. The baseline of the comparisons, and what holds the arm between tasks.

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use crate::joints::{JointLimits, JointVec, MAX_JOINTS};
use crate::model::{JointMatrix, Model, ModelError, ModelParams, Terms, Workspace, MAX_DOF};

use super::common::{check_lengths, cycle_dt};
use super::{ControlError, ControlInput, ControlOutput, Controller};

/// Per-joint gains, N·m/rad, N·m·s/rad, N·m/(rad·s), and the integral's torque limit, N·m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointPdGains {
    pub kp: [f64; MAX_DOF],
    pub kd: [f64; MAX_DOF],
    pub ki: [f64; MAX_DOF],
    pub integral_limit_nm: [f64; MAX_DOF],
}

impl JointPdGains {
    /// Gains placing each joint near 4 Hz with ζ ≈ 0.8 on the nominal M's diagonal at `q_ref`
    /// (added mass included), with a stiffness floor of 40 N·m/rad (light wrist joints are
    /// friction-dominated), `Ki = Kp · 1 /s` and an integral limit of half the joint's effort
    /// limit (10 N·m where it has none).
    pub fn auto(
        model: &Model,
        ws: &mut Workspace,
        q_ref: &[f64],
        limits: &[JointLimits],
    ) -> Result<Self, ModelError> {
        let mut m = JointMatrix::zeros();
        model.mass_matrix(q_ref, Terms::all(), ws, &mut m)?;
        let w = std::f64::consts::TAU * 4.0;
        let mut g = JointPdGains {
            kp: [0.0; MAX_DOF],
            kd: [0.0; MAX_DOF],
            ki: [0.0; MAX_DOF],
            integral_limit_nm: [0.0; MAX_DOF],
        };
        for k in 0..model.dof() {
            let mk = m[(k, k)].max(1e-4);
            let kp = (mk * w * w).max(40.0);
            g.kp[k] = kp;
            g.kd[k] = 2.0 * 0.8 * (kp * mk).sqrt();
            g.ki[k] = kp;
            g.integral_limit_nm[k] = 0.5
                * limits
                    .get(k)
                    .filter(|l| l.has_effort_limits)
                    .map_or(10.0, |l| l.max_effort);
        }
        Ok(g)
    }

    /// [`JointPdGains::auto`] softened for a loop of period `period_s`, so that each joint's
    /// closed loop stays well inside what a sampled loop with one period of delay can carry:
    /// natural frequency ω ≤ 0.25/T and derivative gain kd ≤ 0.5·M_kk/T.
    pub fn for_period(
        model: &Model,
        ws: &mut Workspace,
        q_ref: &[f64],
        limits: &[JointLimits],
        period_s: f64,
    ) -> Result<Self, ModelError> {
        let mut g = Self::auto(model, ws, q_ref, limits)?;
        let mut m = JointMatrix::zeros();
        model.mass_matrix(q_ref, Terms::all(), ws, &mut m)?;
        let w_max = 0.25 / period_s.max(1e-6);
        for k in 0..model.dof() {
            let mk = m[(k, k)].max(1e-4);
            let kp_max = mk * w_max * w_max;
            if g.kp[k] > kp_max {
                g.ki[k] *= kp_max / g.kp[k];
                g.kp[k] = kp_max;
            }
            g.kd[k] = g.kd[k]
                .min(2.0 * 0.8 * (g.kp[k] * mk).sqrt())
                .min(0.5 * mk / period_s.max(1e-6));
        }
        Ok(g)
    }
}

/// The joint hold (see the module doc).
#[derive(Debug, Clone)]
pub struct JointPd {
    model: Model,
    ws: Workspace,
    n: usize,
    gains: JointPdGains,
    integral: [f64; MAX_DOF],
    started: bool,
    terms: Terms,
    gravity: [f64; MAX_DOF],
}

impl JointPd {
    /// From the controller's nominal model and these gains.
    pub fn new(nominal: &ModelParams, gains: JointPdGains) -> Result<Self, ModelError> {
        let model = Model::new(nominal)?;
        let n = model.dof();
        let ws = model.workspace();
        Ok(Self {
            model,
            ws,
            n,
            gains,
            integral: [0.0; MAX_DOF],
            started: false,
            terms: Terms {
                gravity: true,
                buoyancy: true,
                ..Terms::none()
            },
            gravity: [0.0; MAX_DOF],
        })
    }

    pub fn gains(&self) -> &JointPdGains {
        &self.gains
    }
    pub fn model(&self) -> &Model {
        &self.model
    }
}

impl Controller for JointPd {
    fn name(&self) -> &'static str {
        "jointpd"
    }

    fn reset(&mut self) {
        self.integral = [0.0; MAX_DOF];
        self.started = false;
    }

    fn update(
        &mut self,
        input: &ControlInput<'_>,
        out: &mut ControlOutput,
    ) -> Result<(), ControlError> {
        let n = self.n;
        out.torque_nm = JointVec::zeros(n);
        out.velocity_rad_s = None;
        check_lengths(
            n,
            [
                ("q", input.q.len()),
                ("qd", input.qd.len()),
                ("setpoint.q", input.setpoint.q.len()),
            ],
        )?;
        // the first update after a reset integrates nothing
        let dt = cycle_dt(self.started, input.dt_s);
        self.started = true;
        let g = &mut self.gravity;
        if self
            .model
            .gravity_torques(
                input.q,
                &input.base.gravity,
                self.terms,
                &mut self.ws,
                &mut g[..n],
            )
            .is_err()
        {
            *g = [0.0; MAX_DOF];
        }
        let sp = input.setpoint;
        let qd_ref = |k: usize| if sp.qd.len() == n { sp.qd[k] } else { 0.0 };
        for k in 0..n.min(MAX_JOINTS) {
            let e = sp.q[k] - input.q[k];
            let lim = self.gains.integral_limit_nm[k];
            self.integral[k] = (self.integral[k] + self.gains.ki[k] * e * dt).clamp(-lim, lim);
            let tau = self.gains.kp[k] * e
                + self.gains.kd[k] * (qd_ref(k) - input.qd[k])
                + self.integral[k]
                + g[k];
            out.torque_nm[k] = if tau.is_finite() { tau } else { 0.0 };
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::Setpoint;
    use crate::model::sample::alpha_like;
    use crate::model::BaseMotion;
    use nalgebra::Vector3;

    fn pd() -> (JointPd, [f64; 4]) {
        let p = alpha_like();
        let model = Model::new(&p).unwrap();
        let mut ws = model.workspace();
        let q = [0.3, 1.2, 1.4, 0.2];
        let g = JointPdGains::auto(&model, &mut ws, &q, &[]).unwrap();
        (JointPd::new(&p, g).unwrap(), q)
    }

    #[test]
    fn at_the_setpoint_at_rest_it_outputs_the_model_gravity() {
        let (mut c, q) = pd();
        let q = JointVec::from_slice(&q).unwrap();
        let zero = JointVec::zeros(4);
        let base = BaseMotion::fixed(Vector3::new(0.0, 0.0, -9.80665));
        let sp = Setpoint::hold(q);
        let input = ControlInput {
            dt_s: 0.01,
            q: &q,
            qd: &zero,
            tau_measured: &zero,
            base: &base,
            setpoint: &sp,
            sensor_wrench: None,
        };
        let mut out = ControlOutput::zeros(4);
        c.update(&input, &mut out).unwrap();
        let mut g = [0.0; 4];
        let mut ws = c.model().workspace();
        c.model()
            .gravity_torques(&q, &base.gravity, c.terms, &mut ws, &mut g)
            .unwrap();
        for k in 0..4 {
            assert!((out.torque_nm[k] - g[k]).abs() < 1e-12);
        }
        assert!(
            g.iter().any(|x| x.abs() > 1e-3),
            "gravity acts on some joint"
        );
    }

    #[test]
    fn it_pushes_towards_the_setpoint_and_integrates_a_steady_error() {
        let (mut c, q) = pd();
        let q = JointVec::from_slice(&q).unwrap();
        let mut target = q;
        target[1] += 0.1;
        let zero = JointVec::zeros(4);
        let base = BaseMotion::fixed(Vector3::zeros());
        let sp = Setpoint::hold(target);
        let input = ControlInput {
            dt_s: 0.01,
            q: &q,
            qd: &zero,
            tau_measured: &zero,
            base: &base,
            setpoint: &sp,
            sensor_wrench: None,
        };
        let mut out = ControlOutput::zeros(4);
        c.update(&input, &mut out).unwrap();
        let first = out.torque_nm[1];
        assert!(
            (first - c.gains().kp[1] * 0.1).abs() < 1e-9,
            "no integral on the first"
        );
        c.update(&input, &mut out).unwrap();
        assert!(out.torque_nm[1] > first, "the integral grows");
        assert_eq!(out.torque_nm[0], 0.0);
        c.reset();
        c.update(&input, &mut out).unwrap();
        assert!(
            (out.torque_nm[1] - first).abs() < 1e-9,
            "reset forgets the integral"
        );
        // a wrong-sized input is an error, not a panic
        let short = JointVec::zeros(3);
        let bad = ControlInput { q: &short, ..input };
        assert!(c.update(&bad, &mut out).is_err());
    }
}
