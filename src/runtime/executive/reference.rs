//! The reference the law tracks, and how the tasks move it: the joint reference and the tool
//! pose it puts the tool at (solved both ways, so joint-space and operational-space laws see
//! the same target), the frames a target may be given in, and the speed cap every task's
//! reference keeps to.

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3, Vector6};

use super::{Executive, LimitError, Task};
use crate::control::dls::dls_factor;
use crate::control::{ik_dls, IkOptions, ToolSetpoint};
use crate::joints::JointVec;
use crate::link::vehicle::VehicleMotion;
use crate::model::{ModelError, Pose};

impl Executive {
    pub(super) fn tool_pose(
        &mut self,
        q: &JointVec,
    ) -> Result<(Vector3<f64>, Matrix3<f64>), ModelError> {
        let p = self.model.forward_kinematics(q, &mut self.ws)?;
        Ok((p.translation, p.rotation))
    }

    pub(super) fn rotation_of(&self, r: &Matrix3<f64>) -> Option<UnitQuaternion<f64>> {
        self.cfg.orientation.then(|| UnitQuaternion::from_matrix(r))
    }

    pub(super) fn check_limits(&self, q: &JointVec) -> Result<(), LimitError> {
        for k in 0..self.n {
            let l = &self.cfg.limits[k];
            if !q[k].is_finite() {
                return Err(LimitError::NotANumber { joint: k + 1 });
            }
            if l.has_position_limits && (q[k] < l.min_position || q[k] > l.max_position) {
                return Err(LimitError::OutsideLimits {
                    joint: k + 1,
                    value: q[k],
                    min: l.min_position,
                    max: l.max_position,
                });
            }
        }
        Ok(())
    }

    /// references' changes over the cycle.
    pub(super) fn track_tool(
        &mut self,
        p: Vector3<f64>,
        rot: Option<UnitQuaternion<f64>>,
        dt: f64,
    ) {
        let q_prev = self.q_ref;
        let p_prev = self.tool_ref.position_m;
        if self.solve_tool(p, rot).is_some() {
            for k in 0..self.n {
                self.qd_ref[k] = if dt > 0.0 {
                    (self.q_ref[k] - q_prev[k]) / dt
                } else {
                    0.0
                };
            }
        }
        self.tool_ref.velocity_m_s = if dt > 0.0 {
            (p - p_prev) / dt
        } else {
            Vector3::zeros()
        };
    }

    /// As [`Self::track_tool`], with the tool's velocity given (base frame) and the joints'
    /// solved from it ([`Self::joint_velocity_from_tool`]).
    pub(super) fn track_tool_at(
        &mut self,
        p: Vector3<f64>,
        rot: Option<UnitQuaternion<f64>>,
        velocity: Vector3<f64>,
    ) {
        self.solve_tool(p, rot);
        self.tool_ref.velocity_m_s = velocity;
        self.joint_velocity_from_tool(rot.is_some());
    }

    /// The tool reference at `p` (and `rot`) and the joint reference solved for it; the IK's
    /// position error, m, or `None` when it failed (the joint reference is then left where
    /// it was).
    pub(super) fn solve_tool(
        &mut self,
        p: Vector3<f64>,
        rot: Option<UnitQuaternion<f64>>,
    ) -> Option<f64> {
        let opts = IkOptions {
            max_iterations: 4,
            ..self.ik
        };
        let r = rot.map(|q| *q.to_rotation_matrix().matrix());
        let solved = ik_dls(
            &self.model,
            &mut self.ws,
            &self.q_ref,
            &p,
            r.as_ref(),
            &self.cfg.limits[..self.n],
            &opts,
        );
        if let Ok(sol) = &solved {
            self.q_ref[..self.n].copy_from_slice(&sol.q[..self.n]);
        }
        self.tool_ref.position_m = p;
        self.tool_ref.rotation = rot;
        solved.ok().map(|s| s.position_error_m)
    }

    /// The joint reference moves no joint faster than 90 % of its velocity limit, whatever the
    /// task made of it (a stream's IK near a singularity, a world target carried through a
    /// roll): a faster step is scaled down, every joint together so that the tool keeps its
    /// direction, and the tool reference is put where the joints then put the tool. A standby
    /// follows the arm and is left alone.
    pub(super) fn limit_reference_speed(&mut self, q_before: &JointVec, dt: f64) {
        if dt <= 0.0 || matches!(self.task, Task::Standby) {
            return;
        }
        let mut scale = 1.0f64;
        for k in 0..self.n {
            let l = &self.cfg.limits[k];
            if !l.has_velocity_limits {
                continue;
            }
            let top = 0.9 * l.max_velocity;
            let step = (self.q_ref[k] - q_before[k]).abs();
            if step > top * dt {
                scale = scale.min(top * dt / step);
            }
            if self.qd_ref[k].abs() > top {
                scale = scale.min(top / self.qd_ref[k].abs());
            }
        }
        if scale >= 1.0 || !scale.is_finite() {
            return;
        }
        for k in 0..self.n {
            self.q_ref[k] = q_before[k] + (self.q_ref[k] - q_before[k]) * scale;
            self.qd_ref[k] *= scale;
        }
        if let Ok((p, r)) = self.tool_pose(&self.q_ref.clone()) {
            self.tool_ref.position_m = p;
            if self.tool_ref.rotation.is_some() {
                self.tool_ref.rotation = self.rotation_of(&r);
            }
            self.tool_ref.velocity_m_s *= scale;
            self.tool_ref.angular_velocity_rad_s *= scale;
        }
    }

    /// The joint reference's velocity from the tool reference's: the damped least-squares
    /// solution of `J q̇ = (v, 0)` at the joint reference, with the IK's damping (`v` alone when
    /// the orientation is not held). Left as it is where the Jacobian fails or the solve does.
    pub(super) fn joint_velocity_from_tool(&mut self, hold_orientation: bool) {
        let q = self.q_ref;
        if self
            .model
            .tool_jacobian(&q, &mut self.ws, &mut self.jac)
            .is_err()
        {
            return;
        }
        let v = self.tool_ref.velocity_m_s;
        let rows = if hold_orientation { 6 } else { 3 };
        // (the laws' own factor of J Jᵀ + μ² I, damped with the IK's μ throughout)
        let dls = dls_factor(
            &self.jac,
            self.n,
            rows,
            self.ik.damping,
            f64::INFINITY,
            f64::INFINITY,
            1.0,
            None,
        );
        let rhs = Vector6::new(v.x, v.y, v.z, 0.0, 0.0, 0.0);
        let Some(y) = dls.chol.map(|c| c.solve(&rhs)) else {
            return;
        };
        for k in 0..self.n {
            let qd: f64 = (0..rows).map(|r| self.jac[(r, k)] * y[r]).sum();
            if qd.is_finite() {
                self.qd_ref[k] = qd;
            }
        }
    }

    /// The tool reference from the joint reference (a joint path).
    pub(super) fn tool_ref_from_joints(&mut self) {
        let (q, qd) = (self.q_ref, self.qd_ref);
        if let Some((pose, v, w)) = self.tool_twist(&q, &qd) {
            self.tool_ref = ToolSetpoint {
                position_m: pose.translation,
                rotation: self.rotation_of(&pose.rotation),
                velocity_m_s: v,
                angular_velocity_rad_s: w,
            };
        }
    }

    /// The tool's pose at `q` and its linear and angular velocity (base frame) for the joint
    /// velocities `qd`, through the tool Jacobian; `None` where the model fails.
    pub(super) fn tool_twist(
        &mut self,
        q: &JointVec,
        qd: &JointVec,
    ) -> Option<(Pose, Vector3<f64>, Vector3<f64>)> {
        let pose = self
            .model
            .tool_jacobian(q, &mut self.ws, &mut self.jac)
            .ok()?;
        let mut v = Vector3::zeros();
        let mut w = Vector3::zeros();
        for k in 0..self.n {
            for r in 0..3 {
                v[r] += self.jac[(r, k)] * qd[k];
                w[r] += self.jac[(r + 3, k)] * qd[k];
            }
        }
        Some((pose, v, w))
    }
}

/// A progress report is due about twice a second.
pub(super) fn progress_tick(t_s: f64, dt: f64) -> bool {
    dt > 0.0 && (t_s / 0.5).floor() != ((t_s - dt) / 0.5).floor()
}

/// The velocity, in the base frame, of a point at `p` (base frame) that stays put in the world
/// while the vehicle moves: `−(v_o + ω × p)`, with the base's angular velocity ω and its
/// origin's velocity v_o (the vehicle's navigation velocity plus ω × the lever arm; none
/// without a navigation velocity), both in the base frame.
pub(super) fn world_point_velocity(
    vm: &VehicleMotion,
    t_body_base: &Isometry3<f64>,
    p: &Vector3<f64>,
) -> Vector3<f64> {
    let base_body = t_body_base.rotation.inverse();
    let omega_base = base_body * vm.omega_body;
    let v_body = vm
        .velocity_ned
        .map_or_else(Vector3::zeros, |v| vm.q_ned_body.inverse() * v)
        + vm.omega_body.cross(&t_body_base.translation.vector);
    -(base_body * v_body + omega_base.cross(p))
}

/// The arm's base frame in the local NED frame, when the vehicle's position is known.
pub(super) fn ned_base(vm: &VehicleMotion, t_body_base: &Isometry3<f64>) -> Option<Isometry3<f64>> {
    let p = vm.position_ned?;
    vm.attitude_stamp?;
    let t_ned_body = Isometry3::from_parts(Translation3::from(p), vm.q_ned_body);
    Some(t_ned_body * t_body_base)
}

/// A MANIPULATOR_FRAME's pose in the base frame (base <- frame).
pub(super) fn frame_to_base(
    frame: u8,
    vm: &VehicleMotion,
    t_body_base: &Isometry3<f64>,
    tool: &ToolSetpoint,
) -> Option<Isometry3<f64>> {
    match frame {
        0 => Some(Isometry3::identity()),
        1 => Some(t_body_base.inverse()),
        2 => ned_base(vm, t_body_base).map(|t| t.inverse()),
        3 => Some(Isometry3::from_parts(
            Translation3::from(tool.position_m),
            tool.rotation.unwrap_or_else(UnitQuaternion::identity),
        )),
        _ => None,
    }
}
