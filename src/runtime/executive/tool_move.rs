//! A tool move: the goal (base or world frame) solved by IK once, when it is accepted, then a
//! joint path to that solution; done when the tool is at the goal.

use nalgebra::{UnitQuaternion, Vector3};

use super::path::JointPath;
use super::reference::ned_base;
use super::{Asked, Executive, Task};
use crate::control::ik_dls;
use crate::joints::JointVec;
use crate::task::{Progress, Report, ToolFrame};

/// Start a tool move, denied when the goal is out of reach or its frame unknown.
pub(super) fn start(
    ex: &mut Executive,
    asked: &Asked<'_>,
    frame: ToolFrame,
    position_m: Vector3<f64>,
    rpy_rad: Option<Vector3<f64>>,
    duration_s: Option<f64>,
    emit: &mut impl FnMut(Report),
) {
    let (ticket, t_s, vehicle) = (asked.ticket, asked.t_s, asked.vehicle);
    let (p_base, r_base) = match frame {
        ToolFrame::Base => (
            position_m,
            rpy_rad.map(|r| {
                *UnitQuaternion::from_euler_angles(r.x, r.y, r.z)
                    .to_rotation_matrix()
                    .matrix()
            }),
        ),
        ToolFrame::WorldNed => {
            let Some(t_ned_base) = ned_base(vehicle, &ex.cfg.t_body_base) else {
                return Executive::deny(
                    ticket,
                    "a world-frame target needs LOCAL_POSITION_NED from the autopilot".into(),
                    emit,
                );
            };
            let inv = t_ned_base.inverse();
            let p = inv.transform_point(&position_m.into()).coords;
            let r = rpy_rad.map(|r| {
                let q = inv.rotation * UnitQuaternion::from_euler_angles(r.x, r.y, r.z);
                *q.to_rotation_matrix().matrix()
            });
            (p, r)
        }
    };
    let (_, r_now) = match ex.tool_pose(&ex.q_ref.clone()) {
        Ok(x) => x,
        Err(e) => return Executive::deny(ticket, format!("model: {e}"), emit),
    };
    let r_goal = r_base.unwrap_or(r_now);
    let sol = ik_dls(
        &ex.model,
        &mut ex.ws,
        &ex.q_ref,
        &p_base,
        Some(&r_goal),
        &ex.cfg.limits[..ex.n],
        &ex.ik,
    );
    let sol = match sol {
        Ok(s) if s.converged || s.position_error_m < 0.005 => s,
        Ok(s) => {
            return Executive::deny(
                ticket,
                format!(
                    "out of reach: the closest the arm gets is {:.0} mm off",
                    s.position_error_m * 1e3
                ),
                emit,
            )
        }
        Err(e) => return Executive::deny(ticket, format!("model: {e}"), emit),
    };
    let q1 = JointVec::from_array(&sol.q, ex.n);
    log::info!(
        "move tool: to [{:.3}, {:.3}, {:.3}] m (base), {} IK iterations, {:.1} mm",
        p_base.x,
        p_base.y,
        p_base.z,
        sol.iterations,
        sol.position_error_m * 1e3
    );
    ex.end_task(
        || Progress::Failed("superseded by a tool move".into()),
        emit,
    );
    ex.teleop = false;
    let note = JointPath::start(ex, ticket, t_s, q1, duration_s);
    if let Task::Path(p) = &mut ex.task {
        p.tool_goal = Some((p_base, r_goal));
    }
    Executive::started(ticket, note, emit);
}
