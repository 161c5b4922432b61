//! Stow: the configured stow posture, on a joint path.

use super::path::JointPath;
use super::{Asked, Executive};
use crate::task::{Progress, Report};

/// Start stowing, denied when no stow posture is configured.
pub(super) fn start(
    ex: &mut Executive,
    asked: &Asked<'_>,
    duration_s: Option<f64>,
    emit: &mut impl FnMut(Report),
) {
    let (ticket, t_s) = (asked.ticket, asked.t_s);
    let Some(q1) = ex.cfg.stow_q else {
        return Executive::deny(
            ticket,
            "no stow posture configured ([runtime] stow_rad)".into(),
            emit,
        );
    };
    ex.end_task(|| Progress::Failed("superseded by stow".into()), emit);
    ex.teleop = false;
    let note = JointPath::start(ex, ticket, t_s, q1, duration_s);
    Executive::started(ticket, note, emit);
}
