//! A tiny closed-loop harness for the laws' tests: the library's own forward dynamics as the
//! plant (a "true" model with its parameters off the controller's nominal ones), semi-implicit
//! Euler sub-steps under a zero-order-hold torque, and an optional spring wall. A law that
//! commands joint velocities drives the joints through a device-like velocity PI run at the
//! sub-step rate ([`VelocityLoop`]), whose torque is what the currents measure.

#![allow(clippy::needless_range_loop)]

use nalgebra::Vector3;

use crate::joints::JointVec;
use crate::model::{BaseMotion, Model, ModelParams, Terms, Wrench};

use super::{ControlInput, ControlOutput, Controller, Setpoint, ToolWrench};

/// The nominal parameters with the mass (and inertia) scaled by `mass`, the displaced volume
/// by `volume` and the drag coefficients by `drag`: the truth the tests run against.
pub fn perturbed(nominal: &ModelParams, mass: f64, volume: f64, drag: f64) -> ModelParams {
    let mut p = nominal.clone();
    for j in &mut p.joints {
        for b in &mut j.bodies {
            b.mass_kg *= mass;
            b.inertia_com_kg_m2 *= mass;
            b.volume_m3 *= volume;
        }
    }
    p.water.drag_coefficient_normal *= drag;
    p.water.drag_coefficient_axial *= drag;
    p.water.linear_drag_n_s_per_m2 *= drag;
    p
}

/// A plane wall: points x with `(x − point)·normal > 0` are inside it; it pushes back with
/// `stiffness` N/m along −normal.
#[derive(Debug, Clone, Copy)]
pub struct Wall {
    pub point: Vector3<f64>,
    pub normal: Vector3<f64>,
    pub stiffness: f64,
}

/// One sample of a run, taken after each control update.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    pub t: f64,
    pub q: JointVec,
    pub tool: Vector3<f64>,
    /// The true force of the environment on the tool (wall + any constant external force).
    pub f_env: Vector3<f64>,
    pub out: ControlOutput,
}

/// The devices' own velocity loop for velocity commands: `τ = k_p (q̇_cmd − q̇) + k_i ∫ …`,
/// per joint, N·m·s/rad and N·m/rad.
#[derive(Debug, Clone, Copy)]
pub struct VelocityLoop {
    pub kp: f64,
    pub ki: f64,
}

pub struct Plant {
    pub truth: Model,
    pub ws: crate::model::Workspace,
    pub q: JointVec,
    pub qd: JointVec,
    pub base: BaseMotion,
    pub wall: Option<Wall>,
    /// A constant force of the environment on the tool, N.
    pub external: Vector3<f64>,
    pub sensor: bool,
    /// What the sensor reads on top of the true force at time t, N (noise, a glitch).
    pub sensor_error: Option<fn(f64) -> Vector3<f64>>,
    pub tau_meas: JointVec,
    pub velocity_loop: VelocityLoop,
    velocity_integral: JointVec,
}

impl Plant {
    pub fn new(truth: &ModelParams, q0: &[f64]) -> Self {
        let truth = Model::new(truth).unwrap();
        let ws = truth.workspace();
        let n = truth.dof();
        Self {
            truth,
            ws,
            q: JointVec::from_slice(q0).unwrap(),
            qd: JointVec::zeros(n),
            base: BaseMotion::fixed(Vector3::new(0.0, 0.0, -crate::model::STANDARD_GRAVITY_M_S2)),
            wall: None,
            external: Vector3::zeros(),
            sensor: false,
            sensor_error: None,
            tau_meas: JointVec::zeros(n),
            // the simulator's devices' defaults
            velocity_loop: VelocityLoop {
                kp: 10.0,
                ki: 100.0,
            },
            velocity_integral: JointVec::zeros(n),
        }
    }

    /// The velocity loop's integral preloaded with the torque that holds the arm at rest where
    /// it is (gravity and buoyancy), as a device that was holding it before the run.
    pub fn preload_velocity_loop(&mut self) {
        let n = self.truth.dof();
        let mut h = [0.0; crate::model::MAX_DOF];
        let zero = JointVec::zeros(n);
        self.truth
            .bias(
                &self.q,
                &zero,
                &self.base,
                Terms::all(),
                &mut self.ws,
                &mut h[..n],
            )
            .unwrap();
        for i in 0..n {
            self.velocity_integral[i] = h[i] / self.velocity_loop.ki;
        }
    }

    pub fn tool(&mut self) -> Vector3<f64> {
        self.truth
            .forward_kinematics(&self.q, &mut self.ws)
            .unwrap()
            .translation
    }

    fn f_env(&mut self) -> Vector3<f64> {
        let x = self.tool();
        let mut f = self.external;
        if let Some(w) = self.wall {
            let pen = (x - w.point).dot(&w.normal);
            if pen > 0.0 {
                f -= w.normal * (w.stiffness * pen);
            }
        }
        f
    }

    /// One control period: update `ctrl` (dt 0 when `first`), then `sub` plant sub-steps.
    pub fn step(
        &mut self,
        ctrl: &mut dyn Controller,
        dt: f64,
        sub: usize,
        t: f64,
        setpoint: &Setpoint,
        first: bool,
    ) -> Sample {
        let n = self.truth.dof();
        let mut out = ControlOutput::zeros(n);
        let h = dt / sub as f64;
        let f_env = self.f_env();
        let wrench = ToolWrench {
            force_n: f_env + self.sensor_error.map_or_else(Vector3::zeros, |e| e(t)),
            moment_nm: Vector3::zeros(),
        };
        let input = ControlInput {
            dt_s: if first { 0.0 } else { dt },
            q: &self.q,
            qd: &self.qd,
            tau_measured: &self.tau_meas,
            base: &self.base,
            setpoint,
            sensor_wrench: if self.sensor { Some(&wrench) } else { None },
        };
        ctrl.update(&input, &mut out).unwrap();
        let mut tau = out.torque_nm;
        assert!(tau.is_finite(), "torque not finite at t = {t}");
        let velocity = out.velocity_rad_s;
        if let Some(v) = &velocity {
            assert!(v.is_finite(), "velocity not finite at t = {t}");
        }
        let tool = self.tool();
        let sample = Sample {
            t,
            q: self.q,
            tool,
            f_env,
            out,
        };
        for _ in 0..sub {
            if let Some(v) = &velocity {
                let l = self.velocity_loop;
                for i in 0..n {
                    let e = v[i] - self.qd[i];
                    self.velocity_integral[i] += e * h;
                    tau[i] = l.kp * e + l.ki * self.velocity_integral[i];
                }
            }
            let f = self.f_env();
            // forward_dynamics takes the wrench the tool exerts: minus the environment's
            let w = Wrench::new(-f.x, -f.y, -f.z, 0.0, 0.0, 0.0);
            let mut qdd = [0.0; crate::model::MAX_DOF];
            self.truth
                .forward_dynamics(
                    &self.q,
                    &self.qd,
                    &tau,
                    Some(&w),
                    &self.base,
                    Terms::all(),
                    &mut self.ws,
                    &mut qdd[..n],
                )
                .unwrap();
            for i in 0..n {
                self.qd[i] += h * qdd[i];
                self.q[i] += h * self.qd[i];
            }
        }
        // the torque the joints applied (what the motor currents measure next cycle)
        self.tau_meas = tau;
        sample
    }

    /// Run `ctrl` for `duration` s at control period `dt` with `sub` plant sub-steps, the
    /// setpoint from `sp(t)`; `each` sees every sample.
    pub fn run(
        &mut self,
        ctrl: &mut dyn Controller,
        dt: f64,
        sub: usize,
        duration: f64,
        sp: &mut dyn FnMut(f64) -> Setpoint,
        each: &mut dyn FnMut(&Sample),
    ) {
        let steps = (duration / dt).round() as usize;
        for k in 0..steps {
            let t = k as f64 * dt;
            let setpoint = sp(t);
            let s = self.step(ctrl, dt, sub, t, &setpoint, k == 0);
            each(&s);
        }
    }
}
