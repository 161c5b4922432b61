//! Whether a request may be done in the arm's state: the state machine's guard, as the
//! component judges commands, setpoints and actions before it forwards them (the runtime
//! judges them again with the same function when it takes them).
//!
//! Every caller in the component goes through [`Component::why_forbidden`].

use super::Component;
use crate::link::intent::Intent;
use crate::link::telemetry::ArmState;

/// Why `intent` cannot be done in `state` (answered TEMPORARILY_REJECTED: it can be done once
/// the state changes).
pub fn forbidden(intent: &Intent, state: ArmState) -> Option<String> {
    use ArmState as S;
    let needs_enabled = matches!(
        intent,
        Intent::Jaws { .. }
            | Intent::MoveTool { .. }
            | Intent::MoveJoints { .. }
            | Intent::Contact { .. }
            | Intent::Hold
            | Intent::Stow { .. }
            | Intent::Teleop(true)
            | Intent::TeleopVelocity { .. }
            | Intent::ToolSetpoint { .. }
            | Intent::JointSetpoint { .. }
            | Intent::ForceSetpoint { .. }
    );
    match (intent, state) {
        // Stopping is always possible.
        (Intent::ProtectiveStop | Intent::Enable(false) | Intent::Teleop(false), _) => None,
        (_, S::Init) => Some("the controller is starting".into()),
        (Intent::Enable(true), S::Fault) => Some("a fault is latched: clear faults first".into()),
        (Intent::SelectController(_) | Intent::SetMode { .. }, S::Active) => {
            Some("not while ACTIVE: hold first".into())
        }
        (Intent::SelectController(_) | Intent::SetMode { .. }, S::Fault) => {
            Some("a fault is latched: clear faults first".into())
        }
        (_, s) if needs_enabled && !s.enabled() => Some(format!(
            "the arm is {}: enable it first (MAV_CMD_COMPONENT_ARM_DISARM)",
            s.as_str()
        )),
        _ => None,
    }
}

impl Component {
    /// Why `intent` cannot be done now: [`forbidden`], with the reason the controller is
    /// still starting when it is that the arm's bus cannot be opened.
    pub(super) fn why_forbidden(&self, intent: &Intent, state: ArmState) -> Option<String> {
        let why = forbidden(intent, state)?;
        match (state, self.side.bus.borrow().as_deref()) {
            (ArmState::Init, Some(bus)) => Some(format!("the arm is not reachable ({bus})")),
            _ => Some(why),
        }
    }
}
