//! The jaws: the operator's jaw actions through the [`Gripper`] (a grip at the grip current,
//! grasp and loss detection, "open, wait, close"), whatever the arm's task. A grasp is told at
//! info severity with the object's width; a loss at warning severity, with the reaction
//! GRIP_LOSS_ACT asks for ([`GripLossAction`]).

use crate::task::grasp::SequenceNews;
use crate::task::{Event, GraspEvent, Gripper, JawAction, Progress, Report};

use super::{Executive, Observed, Task};

/// What the arm does when a held grasp is lost (GRIP_LOSS_ACT).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum GripLossAction {
    /// Only the warning; the task goes on.
    #[default]
    Warn,
    /// The task ends and the arm holds where it is.
    Hold,
    /// A protective stop: the arm to its safe mode until faults are cleared.
    Stop,
}

impl GripLossAction {
    /// GRIP_LOSS_ACT's value (0, 1, 2; anything else warns only).
    pub fn from_param(v: f32) -> Self {
        match v as i32 {
            1 => GripLossAction::Hold,
            2 => GripLossAction::Stop,
            _ => GripLossAction::Warn,
        }
    }
}

/// Take a jaw action, or deny it when the arm has no jaws on its bus.
pub(super) fn start(
    exec: &mut Executive,
    ticket: u64,
    action: JawAction,
    emit: &mut impl FnMut(Report),
) {
    let Some(g) = exec.gripper.as_mut() else {
        return Executive::deny(ticket, "this arm has no jaws on its bus".into(), emit);
    };
    if let Some(old) = exec.jaw_ticket.take() {
        emit(Report {
            ticket: old,
            progress: Progress::Failed("the jaws were given another action".into()),
        });
    }
    g.act(action);
    if let JawAction::OpenWaitClose { .. } = action {
        exec.jaw_ticket = Some(ticket);
    }
}

/// One cycle of the jaws: their command, and what the grasp detector and a sequence say.
pub(super) fn advance(exec: &mut Executive, obs: &Observed<'_>, emit: &mut impl FnMut(Report)) {
    let Some(g) = exec.gripper.as_mut() else {
        return;
    };
    let out = g.update(obs.jaw.as_ref(), obs.t_s);
    exec.jaw = out.command;
    exec.grasp_width_m = g.detector().held_width_m();
    if let (Some(news), Some(ticket)) = (out.sequence, exec.jaw_ticket) {
        let progress = match news {
            SequenceNews::Progress(p) => Progress::InProgress(p),
            SequenceNews::Done { .. } => {
                exec.jaw_ticket = None;
                Progress::Done
            }
        };
        emit(Report { ticket, progress });
    }
    match out.event {
        Some(GraspEvent::Grasped { width_m }) => {
            exec.grasp_lost = false;
            Executive::note(
                &format!(
                    "grasp: the jaws hold an object {:.1} mm wide",
                    width_m * 1e3
                ),
                emit,
            );
        }
        Some(GraspEvent::ClosedEmpty) => {
            Executive::note("jaws: closed on nothing", emit);
        }
        Some(GraspEvent::Lost { width_m, cause }) => lost(exec, width_m, cause.as_str(), emit),
        None => {}
    }
}

/// A held grasp lost: the warning, then the reaction.
fn lost(exec: &mut Executive, width_m: f64, why: &str, emit: &mut impl FnMut(Report)) {
    exec.fired(Event::GraspLost);
    exec.grasp_lost = true;
    let reaction = match exec.grip_loss {
        GripLossAction::Warn => "",
        GripLossAction::Hold => ": holding where the arm is",
        GripLossAction::Stop => ": protective stop",
    };
    let text = format!(
        "grasp lost: the object {:.1} mm wide slipped ({why}){reaction}",
        width_m * 1e3
    );
    log::warn!("{text}");
    // news of no command at warning severity
    emit(Report {
        ticket: 0,
        progress: Progress::Failed(text),
    });
    let enabled = !exec.stopped && !matches!(exec.task, Task::Standby);
    match exec.grip_loss {
        GripLossAction::Warn => {}
        GripLossAction::Hold if enabled => {
            exec.end_task(|| Progress::Failed("the grasp was lost".into()), emit);
            exec.teleop = false;
            exec.hold_here();
        }
        GripLossAction::Stop if enabled => {
            exec.end_task(|| Progress::Failed("the grasp was lost".into()), emit);
            exec.stopped = true;
            exec.teleop = false;
            exec.task = Task::Standby;
        }
        _ => {}
    }
}

impl Executive {
    /// The grip as the parameters now say: GRIP_CURRENT_A (0: the arm's own) and
    /// GRIP_LOSS_ACT.
    pub fn set_grip(&mut self, grip_current_a: f64, loss: GripLossAction) {
        self.grip_loss = loss;
        if let (Some(g), Some(cfg)) = (self.gripper.as_mut(), self.cfg.grip.as_ref()) {
            let a = if grip_current_a > 0.0 {
                grip_current_a
            } else {
                cfg.grip_current_a
            };
            g.set_grip_current(a);
        }
    }

    /// The jaws in the telemetry (MANIPULATOR_STATUS's grip fields).
    pub(super) fn publish_grip(&mut self, obs: &Observed<'_>) {
        use crate::task::GripTelemetry as G;
        let squeezing = matches!(self.jaw, crate::joints::JointCommand::Current(_));
        let g = &mut self.telemetry.grip;
        g.flags = if squeezing { G::SQUEEZING } else { 0 }
            | if self.grasp_width_m.is_some() {
                G::GRASPED
            } else {
                0
            }
            | if self.grasp_lost { G::LOST } else { 0 };
        g.grasp_width_m = self.grasp_width_m.map(|w| w as f32);
        g.opening_m = match (&self.cfg.grip, &obs.jaw) {
            (Some(c), Some(r)) => Some(c.opening_m(r.position_m) as f32),
            _ => None,
        };
    }

    /// The width of the object the jaws hold, m, while they hold one.
    pub fn grasp_width_m(&self) -> Option<f64> {
        self.grasp_width_m
    }
}

/// A new gripper for the executive's configuration.
pub(super) fn gripper(exec_cfg: &super::ExecConfig) -> Option<Gripper> {
    exec_cfg.grip.map(Gripper::new)
}
