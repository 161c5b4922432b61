//! Whether a request may be done in the arm's state, as the component judges commands,
//! setpoints and actions before it forwards them: the state machine's own guard
//! ([`crate::task::refusal`]), which the runtime applies again when it takes them.
//!
//! Every caller in the component goes through [`Component::why_forbidden`].

use super::Component;
use crate::task::{refusal, Intent, OperatingState};

impl Component {
    /// Why `intent` cannot be done now: the state machine's refusal, with the reason the
    /// controller is still starting when it is that the arm's bus cannot be opened.
    pub(super) fn why_forbidden(&self, intent: &Intent, state: OperatingState) -> Option<String> {
        let why = refusal(intent, state)?;
        match (state, self.side.bus.borrow().as_deref()) {
            (OperatingState::Init, Some(bus)) => Some(format!("the arm is not reachable ({bus})")),
            _ => Some(why.to_string()),
        }
    }
}
