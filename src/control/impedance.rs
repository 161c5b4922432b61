//! Operational-space impedance (the seed's reference alternative): the tool behaves as a
//! mass-spring-damper about its target with its own (model) inertia,
//! `M_x ẍ = M_x (K e + D ė) + F_d d + F_env`, realised as `τ = M̂ q̈* + ĥ(q, q̇, base) + Jᵀ F_d d`
//! with `q̈* = J#(K e + D ė − J̇q̇) + (I − J#J) q̈_posture` and ĥ the nominal model's bias (drag,
//! gravity minus buoyancy, friction, the base's motion). K and D are per unit task inertia
//! (1/s², 1/s), so the stiffness the contact sees is `M_x K`. A force target is fed forward
//! along its direction; there is no force feedback, so the contact force is whatever the
//! stiffness and the target's depth give (that is the comparison). The contact-force estimate
//! is still computed and reported.

#![allow(clippy::needless_range_loop)]

use nalgebra::{Vector3, Vector6};

use crate::joints::JointVec;
use crate::model::{Jacobian, Model, ModelParams, Workspace, MAX_DOF};

use super::common::{check_dims, cycle_dt, input_finite, LawTerms, ToolTarget};
use super::dls::dls_factor;
use super::observer::{ForceConfig, ForceEstimator, ForceTare};
use super::{rotation_error, ControlError, ControlInput, ControlOutput, Controller};

/// Task stiffness K (1/s²) and damping D (1/s) per unit task inertia, posture gains (1/s², 1/s),
/// the DLS damping.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImpedanceGains {
    pub stiffness: [f64; 6],
    pub damping: [f64; 6],
    pub posture_kp: f64,
    pub posture_kd: f64,
    pub dls_damping: f64,
    /// The force estimate's tare time constant, s (as the sliding-mode law's).
    pub tare_time_s: f64,
}

impl Default for ImpedanceGains {
    /// The sliding-mode law's in-layer bandwidth (ω = 22 rad/s, `K = ω²`), critically damped.
    fn default() -> Self {
        Self {
            stiffness: [484.0; 6],
            damping: [44.0; 6],
            posture_kp: 25.0,
            posture_kd: 10.0,
            dls_damping: 0.02,
            tare_time_s: ForceTare::TIME_S,
        }
    }
}

/// The impedance law (see the module doc).
#[derive(Debug, Clone)]
pub struct Impedance {
    model: Model,
    ws: Workspace,
    n: usize,
    gains: ImpedanceGains,
    estimator: ForceEstimator,
    tare: ForceTare,
    terms: LawTerms,
    started: bool,
}

impl Impedance {
    pub fn new(
        nominal: &ModelParams,
        gains: ImpedanceGains,
        force: ForceConfig,
    ) -> Result<Self, ControlError> {
        let model = Model::new(nominal)?;
        let estimator = ForceEstimator::new(&model, force);
        let n = model.dof();
        Ok(Self {
            ws: model.workspace(),
            n,
            model,
            gains,
            estimator,
            tare: ForceTare::default(),
            terms: LawTerms::new(n),
            started: false,
        })
    }
    pub fn gains(&self) -> &ImpedanceGains {
        &self.gains
    }
    /// The last tool Jacobian (base frame), for the limiter.
    pub fn jacobian(&self) -> &Jacobian {
        &self.terms.jac
    }
}

impl Controller for Impedance {
    fn name(&self) -> &'static str {
        "impedance"
    }

    fn reset(&mut self) {
        self.estimator.reset();
        self.tare.reset();
        self.started = false;
    }

    fn update(
        &mut self,
        input: &ControlInput<'_>,
        out: &mut ControlOutput,
    ) -> Result<(), ControlError> {
        let n = self.n;
        *out = ControlOutput::zeros(n);
        check_dims(n, input)?;
        if !input_finite(input) || !input.dt_s.is_finite() {
            self.started = false;
            return Ok(());
        }
        let dt = cycle_dt(self.started, input.dt_s);
        let g = self.gains;
        let q = &input.q[..n];
        let qd = &input.qd[..n];
        let sp = input.setpoint;
        let pose = self
            .terms
            .evaluate(&self.model, &mut self.ws, q, qd, input.base)?;
        // the estimate (for the report; the law itself does not feed it back)
        let (f_env, src) = self.estimator.update(
            &self.terms.estimator_terms(),
            qd,
            &input.tau_measured[..n],
            input.sensor_wrench,
            dt,
        );
        let f_env = self
            .tare
            .apply(f_env, sp.tracks_tare(), self.gains.tare_time_s, dt);
        self.started = true;

        let target = ToolTarget::from_setpoint(&self.model, &mut self.ws, sp)?;
        let (x_d, v_d, w_d) = (
            target.position_m,
            target.velocity_m_s,
            target.angular_velocity_rad_s,
        );
        let m = target.task_dim();
        let twist = self.terms.twist(qd);
        let mut b = Vector6::zeros();
        let jdqd = self.model.tool_jdot_qdot(q, qd, &mut self.ws)?;
        let ep = x_d - pose.translation;
        for i in 0..3 {
            b[i] = g.stiffness[i] * ep[i] + g.damping[i] * (v_d[i] - twist[i]) - jdqd[i];
        }
        if let Some(rd) = target.rotation {
            let eo = rotation_error(&(rd * pose.rotation.transpose()));
            for i in 0..3 {
                b[3 + i] = g.stiffness[3 + i] * eo[i] + g.damping[3 + i] * (w_d[i] - twist[3 + i])
                    - jdqd[3 + i];
            }
        }
        let mut push = Vector3::zeros();
        if let Some(fs) = sp.force {
            if fs.direction.norm() > 1e-9 {
                push = fs.direction.normalize() * fs.force_n;
            }
        }
        let dls = dls_factor(
            &self.terms.jac,
            n,
            m,
            g.dls_damping,
            f64::INFINITY,
            f64::INFINITY,
            1.0,
            None,
        );
        let mut qp = [0.0; MAX_DOF];
        for k in 0..n {
            qp[k] = g.posture_kp * (sp.q[k] - q[k]) - g.posture_kd * qd[k];
        }
        let mut qdd = qp;
        if let Some(ch) = &dls.chol {
            let mut jqp = Vector6::zeros();
            for i in 0..m {
                jqp[i] = (0..n).map(|k| self.terms.jac[(i, k)] * qp[k]).sum();
            }
            let y = ch.solve(&(b - jqp));
            for k in 0..n {
                for i in 0..m {
                    qdd[k] += self.terms.jac[(i, k)] * y[i];
                }
            }
        }
        let mut tau = JointVec::zeros(n);
        for k in 0..n {
            let mut t = self.terms.h[k];
            for j in 0..n {
                t += self.terms.mass[(k, j)] * qdd[j];
            }
            t += (0..3)
                .map(|r| self.terms.jac[(r, k)] * push[r])
                .sum::<f64>();
            tau[k] = t;
        }
        if tau.is_finite() {
            out.torque_nm = tau;
            out.force_estimate_n = Some(f_env);
            out.force_source = Some(src);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::testplant::{perturbed, Plant};
    use crate::control::{Setpoint, ToolSetpoint};
    use crate::model::sample::bravo_like;
    use nalgebra::UnitQuaternion;

    #[test]
    fn impedance_settles_near_a_tool_target_on_the_exact_model() {
        let p = bravo_like();
        let truth = perturbed(&p, 1.0, 1.0, 1.0);
        let q0 = [0.1, 0.6, 1.2, 0.2, 0.5, 0.1];
        let model = Model::new(&p).unwrap();
        let mut ws = model.workspace();
        let q1 = [0.15, 0.55, 1.25, 0.25, 0.45, 0.15];
        let pose = model.forward_kinematics(&q1, &mut ws).unwrap();
        let tool = ToolSetpoint::at(
            pose.translation,
            Some(UnitQuaternion::from_matrix(&pose.rotation)),
        );
        let sp = Setpoint {
            tool: Some(tool),
            ..Setpoint::hold(JointVec::from_slice(&q1).unwrap())
        };
        let mut c = Impedance::new(&p, ImpedanceGains::default(), ForceConfig::default()).unwrap();
        let mut plant = Plant::new(&truth, &q0);
        let mut last = Vector3::zeros();
        plant.run(&mut c, 0.005, 10, 3.0, &mut |_| sp, &mut |s| last = s.tool);
        let e = (last - tool.position_m).norm();
        assert!(e < 2e-3, "impedance error {e} m");
    }
}
