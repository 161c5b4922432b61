//! The telemetry snapshot the link streams, filled once per cycle from what the cycle saw and
//! the executive's state.

use nalgebra::UnitQuaternion;

use super::reference::ned_base;
use super::{fault_bits, Executive, Observed};
use crate::link::vehicle::VehicleMotion;
use crate::task::{ControlMode, ControllerKind, OperatingState};

impl Executive {
    pub(super) fn publish(&mut self, obs: &Observed<'_>, vm: &VehicleMotion) {
        let state = self.state();
        let t = &mut self.telemetry;
        t.state = state;
        t.fault_flags = self.fault_bits
            | obs.cycle_fault.unwrap_or(0)
            | if self.stopped { fault_bits::ESTOP } else { 0 };
        t.teleop = self.teleop;
        t.controller = Some(self.law);
        self.publish_grip(obs);
        let t = &mut self.telemetry;
        t.mode = match (state, self.law) {
            (OperatingState::Hold | OperatingState::Active, ControllerKind::Impedance) => {
                ControlMode::Impedance as u8
            }
            (OperatingState::Hold | OperatingState::Active, ControllerKind::Smc)
                if self.force.is_some() =>
            {
                ControlMode::TaskPositionForce as u8
            }
            (OperatingState::Hold | OperatingState::Active, ControllerKind::Smc) => {
                ControlMode::TaskPosition as u8
            }
            (OperatingState::Hold | OperatingState::Active, _) => ControlMode::Joint as u8,
            _ => ControlMode::None as u8,
        };
        let n = self.n.min(8);
        t.joints.t_s = obs.t_s;
        t.joints.count = n as u8;
        for k in 0..n {
            t.joints.position[k] = obs.q[k] as f32;
            t.joints.velocity[k] = obs.qd[k] as f32;
            t.joints.current_a[k] = obs.current_a[k] as f32;
            t.joints.torque_nm[k] = obs.torque_nm[k] as f32;
            t.joints.torque_setpoint_nm[k] =
                obs.torque_setpoint_nm.map_or(f32::NAN, |v| v[k] as f32);
            t.joints.limit_flags[k] = obs.limit_flags[k];
        }
        if let Ok(pose) = self.model.tool_jacobian(obs.q, &mut self.ws, &mut self.jac) {
            let mut v = [0.0f32; 3];
            let mut w = [0.0f32; 3];
            for k in 0..self.n {
                for r in 0..3 {
                    v[r] += (self.jac[(r, k)] * obs.qd[k]) as f32;
                    w[r] += (self.jac[(r + 3, k)] * obs.qd[k]) as f32;
                }
            }
            let q = UnitQuaternion::from_matrix(&pose.rotation);
            t.tool.t_s = obs.t_s;
            t.tool.position_base_m = [
                pose.translation.x as f32,
                pose.translation.y as f32,
                pose.translation.z as f32,
            ];
            t.tool.q_base_tool = [q.w as f32, q.i as f32, q.j as f32, q.k as f32];
            t.tool.velocity_base_m_s = v;
            t.tool.angular_velocity_base_rad_s = w;
            match ned_base(vm, &self.cfg.t_body_base) {
                Some(t_ned_base) => {
                    let p = t_ned_base.transform_point(&pose.translation.into());
                    let qn = t_ned_base.rotation * q;
                    t.tool.position_ned_m = Some([p.x as f32, p.y as f32, p.z as f32]);
                    t.tool.q_ned_tool = Some([qn.w as f32, qn.i as f32, qn.j as f32, qn.k as f32]);
                }
                None => {
                    t.tool.position_ned_m = None;
                    t.tool.q_ned_tool = None;
                }
            }
        }
        t.wrench.t_s = obs.t_s;
        match obs.force_estimate_n {
            Some(f) => {
                t.wrench.force_n = [f.x as f32, f.y as f32, f.z as f32];
                t.wrench.source = obs.force_source;
            }
            None => {
                t.wrench.force_n = [f32::NAN; 3];
                t.wrench.source = None;
            }
        }
        match obs.guard {
            Some(g) => {
                let f = g.force_n;
                t.wrench.guard_force_n = [f.x as f32, f.y as f32, f.z as f32];
                t.wrench.guard_uncertainty_n = g.uncertainty_n as f32;
                t.wrench.guard_source = Some(g.source);
            }
            None => {
                t.wrench.guard_force_n = [f32::NAN; 3];
                t.wrench.guard_uncertainty_n = f32::NAN;
                t.wrench.guard_source = None;
            }
        }
        t.wrench.force_setpoint_n = self.force.map_or(0.0, |f| f.force_n as f32);
        t.wrench.force_limit_n = self.cfg.force_max_n as f32;
        t.timing.cycle_rate_hz = if obs.period_s > 0.0 {
            (1.0 / obs.period_s) as f32
        } else {
            0.0
        };
        t.timing.deadline_misses = obs.deadline_misses.min(u64::from(u32::MAX)) as u32;
        t.timing.compute_s = obs.compute_s as f32;
    }
}
