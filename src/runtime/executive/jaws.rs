//! The jaws: to either end of their travel, or held at their present opening. The jaw's
//! command stays as set until the next jaw request, whatever the arm's task.

use crate::joints::JointCommand;
use crate::task::{JawAction, Report};

use super::Executive;

/// Set the jaw's command for `action`, or deny it when the arm has no jaws on its bus.
pub(super) fn start(
    exec: &mut Executive,
    ticket: u64,
    action: JawAction,
    emit: &mut impl FnMut(Report),
) {
    let Some((closed, open)) = exec.cfg.jaw_range_m else {
        return Executive::deny(ticket, "this arm has no jaws on its bus".into(), emit);
    };
    exec.jaw = match action {
        JawAction::Open => JointCommand::Position(open),
        JawAction::Close => JointCommand::Position(closed),
        // the device's own velocity loop at zero holds the opening it has, on whatever the
        // jaws closed on
        JawAction::Hold => JointCommand::Velocity(0.0),
    };
}
