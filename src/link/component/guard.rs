//! Whether a request may be done in the arm's state, and by whom, as the component judges
//! commands, setpoints and actions before it forwards them: the state machine's own guard
//! ([`crate::task::refusal`]), which the runtime applies again when it takes them, and the
//! arm's ownership ([`Ownership`]: one client at a time commands the arm).
//!
//! Every caller in the component goes through [`Component::why_forbidden`] and
//! [`Component::admit`]; MANIPULATOR_COMMAND_CONTROL is answered by [`Component::on_control`].

use std::time::{Duration, Instant};

use super::{Component, Dest};
use crate::link::dialect::{self as d, MavResult};
use crate::task::{refusal, Client, Intent, OperatingState, OwnerChange, Request};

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

    /// Why `who` may not send `intent`: another client has control (its name). Counted.
    pub(super) fn why_not_owner(&mut self, who: Client, intent: &Intent) -> Option<String> {
        let e = self.ownership.check(who, intent).err()?;
        self.counters.not_owner += 1;
        Some(e.to_string())
    }

    /// Whether `who` may send `intent`: `Err` with the reason (the owner's name) when another
    /// client has control. With nobody in control `who` takes it, announced.
    pub(super) fn admit(
        &mut self,
        who: Client,
        intent: &Intent,
        now: Instant,
    ) -> Result<(), String> {
        match self.ownership.admit(who, intent, now) {
            Ok(change) => {
                if let Some(c) = change {
                    self.owner_changed(c, now);
                }
                Ok(())
            }
            Err(e) => {
                self.counters.not_owner += 1;
                Err(e.to_string())
            }
        }
    }

    /// MANIPULATOR_COMMAND_CONTROL from `who`: take (`take`) or release control. The answer:
    /// ACCEPTED, or DENIED with the owner's name.
    pub(super) fn on_control(
        &mut self,
        who: Client,
        take: bool,
        now: Instant,
    ) -> Result<(), String> {
        let r = if take {
            self.ownership.take(who, now)
        } else {
            self.ownership.release(who, now)
        };
        match r {
            Ok(change) => {
                if let Some(c) = change {
                    self.owner_changed(c, now);
                }
                Ok(())
            }
            Err(e) => {
                self.counters.not_owner += 1;
                Err(e.to_string())
            }
        }
    }

    /// A change of owner: logged, and told to every link.
    fn owner_changed(&mut self, c: OwnerChange, now: Instant) {
        let text = c.to_string();
        log::info!("{text}");
        self.text(d::MavSeverity::MAV_SEVERITY_NOTICE, &text, Dest::All, now);
    }

    /// The owner not heard for OWNER_TIMEOUT_S loses control: teleoperation ends and the arm
    /// holds (if it is enabled), announced.
    pub(super) fn owner_watchdog(&mut self, now: Instant) {
        let s = f64::from(self.params.get("OWNER_TIMEOUT_S"));
        self.ownership
            .set_timeout(Duration::from_secs_f64(s.max(0.0)));
        let Some(c) = self.ownership.expire(now) else {
            return;
        };
        let text = c.to_string();
        log::warn!("{text}");
        self.warn(&text, Dest::All, now);
        self.teleop = false;
        let state = self.state(now);
        if refusal(&Intent::Hold, state).is_none() {
            let ticket = self.take_ticket();
            let _ = self.side.requests.try_send(Request {
                ticket,
                intent: Intent::Hold,
                received: None,
            });
        }
    }

    /// The result a refusal for want of control is answered with.
    pub(super) const NOT_OWNER: MavResult = MavResult::MAV_RESULT_DENIED;
}

/// MANIPULATOR_OWNER of [`Client::status_fields`]' kind.
pub(super) fn owner_kind(kind: u8) -> d::ManipulatorOwner {
    match kind {
        1 => d::ManipulatorOwner::MANIPULATOR_OWNER_MAVLINK,
        2 => d::ManipulatorOwner::MANIPULATOR_OWNER_WEB,
        _ => d::ManipulatorOwner::MANIPULATOR_OWNER_NONE,
    }
}
