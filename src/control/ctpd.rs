//! Computed torque with PD in joint space: `τ = M̂(q) (q̈* + K_p (q* − q) + K_d (q̇* − q̇)) + ĥ(q,
//! q̇, base)`, the nominal model's full inverse dynamics (added mass, drag, gravity minus
//! buoyancy, friction, the base's motion) around a PD on the joint error. It follows
//! `setpoint.q`/`qd` (a tool target must reach it through the IK) and has no sliding term, no
//! integral and no force loop: the baseline that shows what the model alone buys.

#![allow(clippy::needless_range_loop)]

use crate::joints::JointVec;
use crate::model::{JointMatrix, Model, ModelParams, Terms, Workspace, MAX_DOF};

use super::common::{check_dims, input_finite};
use super::{ControlError, ControlInput, ControlOutput, Controller};

/// Per-joint natural frequency, rad/s, and damping ratio of the error dynamics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CtpdGains {
    pub omega_rad_s: [f64; MAX_DOF],
    pub zeta: [f64; MAX_DOF],
}

impl CtpdGains {
    /// The same closed-loop bandwidth as the sliding-mode law's boundary layer
    /// (`ω = √(λ K_s/Φ)`, about 22 rad/s at 200 Hz), capped at `ω T ≤ 0.12`, critically damped.
    pub fn for_period(period_s: f64) -> Self {
        let t = if period_s.is_finite() && period_s > 0.0 {
            period_s
        } else {
            0.005
        };
        let w = 22.0f64.min(0.12 / t);
        Self {
            omega_rad_s: [w; MAX_DOF],
            zeta: [1.0; MAX_DOF],
        }
    }
}

impl Default for CtpdGains {
    fn default() -> Self {
        Self::for_period(0.005)
    }
}

/// The computed-torque PD law (see the module doc).
#[derive(Debug, Clone)]
pub struct Ctpd {
    model: Model,
    ws: Workspace,
    n: usize,
    gains: CtpdGains,
    mass: JointMatrix,
}

impl Ctpd {
    pub fn new(nominal: &ModelParams, gains: CtpdGains) -> Result<Self, ControlError> {
        let model = Model::new(nominal)?;
        Ok(Self {
            ws: model.workspace(),
            n: model.dof(),
            model,
            gains,
            mass: JointMatrix::zeros(),
        })
    }
    pub fn gains(&self) -> &CtpdGains {
        &self.gains
    }
}

impl Controller for Ctpd {
    fn name(&self) -> &'static str {
        "ctpd"
    }

    fn reset(&mut self) {}

    fn update(
        &mut self,
        input: &ControlInput<'_>,
        out: &mut ControlOutput,
    ) -> Result<(), ControlError> {
        let n = self.n;
        *out = super::ControlOutput::zeros(n);
        check_dims(n, input)?;
        if !input_finite(input) {
            return Ok(());
        }
        let q = &input.q[..n];
        let qd = &input.qd[..n];
        let sp = input.setpoint;
        self.model
            .mass_matrix(q, Terms::all(), &mut self.ws, &mut self.mass)?;
        let mut h = [0.0; MAX_DOF];
        self.model
            .bias(q, qd, input.base, Terms::all(), &mut self.ws, &mut h[..n])?;
        let mut a = [0.0; MAX_DOF];
        for k in 0..n {
            let w = self.gains.omega_rad_s[k];
            let qd_ref = if sp.qd.len() == n { sp.qd[k] } else { 0.0 };
            a[k] = w * w * (sp.q[k] - q[k]) + 2.0 * self.gains.zeta[k] * w * (qd_ref - qd[k]);
        }
        let mut tau = JointVec::zeros(n);
        for k in 0..n {
            tau[k] = h[k] + (0..n).map(|j| self.mass[(k, j)] * a[j]).sum::<f64>();
        }
        if tau.is_finite() {
            out.torque_nm = tau;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::testplant::{perturbed, Plant};
    use crate::control::Setpoint;
    use crate::model::sample::bravo_like;

    #[test]
    fn ctpd_reaches_a_joint_target_on_the_exact_model() {
        let p = bravo_like();
        let truth = perturbed(&p, 1.0, 1.0, 1.0);
        let q0 = [0.1, 0.6, 1.2, 0.2, 0.5, 0.1];
        let mut qt = JointVec::from_slice(&q0).unwrap();
        qt[1] += 0.1;
        let mut c = Ctpd::new(&p, CtpdGains::default()).unwrap();
        let mut plant = Plant::new(&truth, &q0);
        let mut last = JointVec::zeros(6);
        plant.run(
            &mut c,
            0.005,
            10,
            2.0,
            &mut |_| Setpoint::hold(qt),
            &mut |s| last = s.q,
        );
        for k in 0..6 {
            assert!((last[k] - qt[k]).abs() < 1e-3, "joint {k}: {last:?}");
        }
    }
}
