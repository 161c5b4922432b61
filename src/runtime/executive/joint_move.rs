//! A joint move: joints 1..n to the positions asked (the others kept), on a joint path.

use super::path::JointPath;
use super::{Asked, Executive};
use crate::task::{Progress, Report};

/// Start a joint move, denied when a target is outside its joint's limits.
pub(super) fn start(
    ex: &mut Executive,
    asked: &Asked<'_>,
    positions: [Option<f64>; 6],
    duration_s: Option<f64>,
    emit: &mut impl FnMut(Report),
) {
    let (ticket, t_s) = (asked.ticket, asked.t_s);
    let mut q1 = ex.q_ref;
    for (k, p) in positions.iter().enumerate().take(ex.n) {
        if let Some(p) = p {
            q1[k] = *p;
        }
    }
    if let Err(why) = ex.check_limits(&q1) {
        return Executive::deny(ticket, why.to_string(), emit);
    }
    ex.end_task(
        || Progress::Failed("superseded by a joint move".into()),
        emit,
    );
    ex.teleop = false;
    let note = JointPath::start(ex, ticket, t_s, q1, duration_s);
    Executive::started(ticket, note, emit);
}
