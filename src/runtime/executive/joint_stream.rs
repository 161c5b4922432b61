//! Streamed joint setpoints (MANIPULATOR_JOINT_SETPOINT): the joint reference walks toward
//! the latest target (extrapolated with its velocity feed-forward), each joint at most at the
//! joint speed; the arm holds where it is once the setpoint is older than its timeout.

use super::{Asked, Executive, Task};
use crate::joints::{JointVec, MAX_JOINTS};
use crate::task::{Progress, Report};

/// The last streamed joint setpoint and the joint reference walking to it (each joint at most
/// `joint_speed_rad_s`).
#[derive(Debug, Clone, Copy)]
pub(super) struct JointStream {
    target: JointVec,
    velocity: JointVec,
    timeout_s: f64,
    stamp: f64,
}

impl JointStream {
    /// A streamed joint setpoint: a new stream, or the next target of the one running;
    /// denied when a target is outside its joint's limits.
    pub(super) fn setpoint(
        ex: &mut Executive,
        asked: &Asked<'_>,
        positions: [Option<f64>; MAX_JOINTS],
        velocities: [f64; MAX_JOINTS],
        timeout_s: f64,
        emit: &mut impl FnMut(Report),
    ) {
        let (ticket, t_s) = (asked.ticket, asked.t_s);
        let prev = match ex.task {
            Task::JointStream(js) => Some(js),
            _ => None,
        };
        let mut target = prev.map_or(ex.q_ref, |js| js.target);
        let mut velocity = JointVec::zeros(ex.n);
        for k in 0..ex.n {
            if let Some(p) = positions[k] {
                target[k] = ex.cfg.limits[k].nearest_turn(p, target[k]);
            }
            velocity[k] = velocities[k];
        }
        if let Err(why) = ex.check_limits(&target) {
            return Executive::deny(ticket, why.to_string(), emit);
        }
        if prev.is_none() {
            ex.end_task(
                || Progress::Failed("superseded by streamed joint setpoints".into()),
                emit,
            );
            ex.teleop = false;
            ex.force = None;
            ex.force_ned = None;
        }
        ex.task = Task::JointStream(JointStream {
            target,
            velocity,
            timeout_s,
            stamp: t_s,
        });
    }

    /// One cycle: each joint's reference a step toward its goal.
    pub(super) fn advance(
        &self,
        ex: &mut Executive,
        t_s: f64,
        dt: f64,
        emit: &mut impl FnMut(Report),
    ) {
        if t_s - self.stamp > self.timeout_s {
            ex.fired(crate::task::Event::StreamEnded);
            Executive::note(
                "streamed joint setpoints ended: holding where the arm is",
                emit,
            );
            ex.hold_here();
            return;
        }
        let step = ex.cfg.joint_speed_rad_s * dt;
        let ahead = t_s - self.stamp;
        for k in 0..ex.n {
            let l = &ex.cfg.limits[k];
            let mut goal = self.target[k] + self.velocity[k] * ahead;
            if l.has_position_limits {
                goal = goal.clamp(l.min_position, l.max_position);
            }
            let q = ex.q_ref[k] + (goal - ex.q_ref[k]).clamp(-step, step);
            ex.qd_ref[k] = if dt > 0.0 {
                (q - ex.q_ref[k]) / dt
            } else {
                0.0
            };
            ex.q_ref[k] = q;
        }
        ex.tool_ref_from_joints();
    }
}
