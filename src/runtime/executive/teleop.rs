//! Teleoperation: the tool point moved by the pilot's velocity (vehicle frame, turned into the
//! base frame), on a leash to the measured tool; the velocity counts as zero once it is older
//! than the stream timeout.

use nalgebra::Vector3;

use super::{Asked, Executive, Task, STREAM_TIMEOUT_S};
use crate::task::{Progress, Report};

const TELEOP_LEASH_M: f64 = 0.05;

/// Teleoperation: the pilot's velocity (base frame) and when it came.
#[derive(Debug, Clone, Copy)]
pub(super) struct Teleop {
    v_base: Vector3<f64>,
    stamp: f64,
}

impl Teleop {
    /// Teleoperation on (from holding where the arm is) or off.
    pub(super) fn switch(
        ex: &mut Executive,
        asked: &Asked<'_>,
        on: bool,
        emit: &mut impl FnMut(Report),
    ) {
        ex.teleop = on;
        if on {
            ex.end_task(
                || Progress::Failed("superseded by teleoperation".into()),
                emit,
            );
            ex.hold_here();
            ex.task = Task::Teleop(Teleop {
                v_base: Vector3::zeros(),
                stamp: asked.t_s,
            });
        } else if matches!(ex.task, Task::Teleop(_)) {
            ex.hold_here();
        }
    }

    /// The pilot's latest velocity (vehicle frame), taken only while teleoperating.
    pub(super) fn velocity(
        ex: &mut Executive,
        asked: &Asked<'_>,
        v_vehicle_m_s: nalgebra::Vector3<f64>,
    ) {
        let turn = ex.cfg.t_body_base.rotation.inverse();
        if let Task::Teleop(t) = &mut ex.task {
            t.v_base = turn * v_vehicle_m_s;
            t.stamp = asked.t_s;
        }
    }

    /// One cycle: the tool reference moved by the velocity, on its leash.
    pub(super) fn advance(&self, ex: &mut Executive, t_s: f64, dt: f64) {
        let v = if t_s - self.stamp > STREAM_TIMEOUT_S {
            Vector3::zeros()
        } else {
            self.v_base
        };
        let mut p = ex.tool_ref.position_m + v * dt;
        if let Ok((p_meas, _)) = ex.tool_pose(&ex.measured.clone()) {
            let off = p - p_meas;
            if off.norm() > TELEOP_LEASH_M {
                p = p_meas + off * (TELEOP_LEASH_M / off.norm());
            }
        }
        let rot = ex.tool_ref.rotation;
        ex.track_tool(p, rot, dt);
    }
}
