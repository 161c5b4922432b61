//! Who commands the arm: one owner at a time, as MAVLink's gimbal protocol v2 has a primary
//! controller.
//!
//! A client takes control with MANIPULATOR_COMMAND_CONTROL (1) and gives it back with the
//! same command (0). While nobody owns the arm, the first motion command's sender becomes its
//! owner: a pilot who sends ENABLE and a move expects nobody else to drive the arm under him
//! without having had to know about ownership first, and a lone ground station or script works
//! as it did. Motion commands from anyone but the owner are denied with the owner's name; the
//! protective stop is taken from anyone, always (see [`needs_control`]). An owner not heard
//! for the timeout (any message counts; ground stations send HEARTBEAT at 1 Hz) loses control,
//! and the component holds the arm. When configured, the pilot (the sender of MANUAL_CONTROL,
//! heard within the timeout) may always take control, pre-empting the owner.
//!
//! Pure: the time comes in as an argument; every change is returned as an [`OwnerChange`] for
//! the caller to log and announce.

use std::fmt;
use std::time::{Duration, Instant};

use super::intent::Intent;

/// A client that may command the arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Client {
    /// A ground station, script or onboard component, by its MAVLink ids.
    Mavlink { system: u8, component: u8 },
    /// The operator's web page.
    Web,
}

impl Client {
    pub fn mavlink((system, component): (u8, u8)) -> Self {
        Client::Mavlink { system, component }
    }

    /// MANIPULATOR_OWNER and the MAVLink ids for MANIPULATOR_STATUS: (kind, system, component).
    pub fn status_fields(owner: Option<Client>) -> (u8, u8, u8) {
        match owner {
            None => (0, 0, 0),
            Some(Client::Mavlink { system, component }) => (1, system, component),
            Some(Client::Web) => (2, 0, 0),
        }
    }
}

impl fmt::Display for Client {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Client::Mavlink { system, component } => write!(f, "MAVLink {system}/{component}"),
            Client::Web => f.write_str("the web page"),
        }
    }
}

/// Whether `intent` may come only from the owner: everything but the protective stop.
pub fn needs_control(intent: &Intent) -> bool {
    !matches!(intent, Intent::ProtectiveStop)
}

/// How control is given and lost.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OwnerPolicy {
    /// An owner not heard this long loses control.
    pub timeout: Duration,
    /// The pilot (MANUAL_CONTROL's sender) may always take control.
    pub pilot_takes_over: bool,
}

/// Why the owner changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChangeCause {
    /// Taken with MANIPULATOR_COMMAND_CONTROL.
    Taken,
    /// Taken by the pilot from the previous owner.
    TakenOver,
    /// Nobody owned the arm; this client sent the first motion command.
    FirstCommand,
    Released,
    /// The owner was not heard for the timeout.
    Silent,
}

/// A change of owner, to be logged and announced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OwnerChange {
    pub before: Option<Client>,
    pub after: Option<Client>,
    pub cause: ChangeCause,
}

impl fmt::Display for OwnerChange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let name = |c: Option<Client>| c.map_or("nobody".to_owned(), |c| c.to_string());
        let (before, after) = (name(self.before), name(self.after));
        match self.cause {
            ChangeCause::Taken => write!(f, "control: {after} took the arm"),
            ChangeCause::TakenOver => {
                write!(f, "control: {after} (pilot) took the arm from {before}")
            }
            ChangeCause::FirstCommand => write!(f, "control: {after} has the arm (first command)"),
            ChangeCause::Released => write!(f, "control: {before} released the arm"),
            ChangeCause::Silent => write!(f, "control: {before} silent, control lost, holding"),
        }
    }
}

/// A request refused because another client owns the arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NotOwner {
    pub owner: Client,
}

impl fmt::Display for NotOwner {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} has control of the arm", self.owner)
    }
}

impl std::error::Error for NotOwner {}

#[derive(Debug, Clone, Copy)]
struct Held {
    who: Client,
    heard: Instant,
}

/// The arm's owner, and the pilot last heard.
#[derive(Debug, Clone)]
pub struct Ownership {
    policy: OwnerPolicy,
    owner: Option<Held>,
    pilot: Option<(Client, Instant)>,
}

impl Ownership {
    pub fn new(policy: OwnerPolicy) -> Self {
        Self {
            policy,
            owner: None,
            pilot: None,
        }
    }

    pub fn owner(&self) -> Option<Client> {
        self.owner.map(|h| h.who)
    }

    pub fn policy(&self) -> OwnerPolicy {
        self.policy
    }

    pub fn set_timeout(&mut self, timeout: Duration) {
        self.policy.timeout = timeout;
    }

    /// Any message from `who`: the owner is alive.
    pub fn heard(&mut self, who: Client, now: Instant) {
        if let Some(h) = self.owner.as_mut().filter(|h| h.who == who) {
            h.heard = now;
        }
    }

    /// MANUAL_CONTROL from `who`: the pilot.
    pub fn pilot_heard(&mut self, who: Client, now: Instant) {
        self.pilot = Some((who, now));
        self.heard(who, now);
    }

    fn is_pilot(&self, who: Client, now: Instant) -> bool {
        self.pilot.is_some_and(|(p, t)| {
            p == who && now.saturating_duration_since(t) <= self.policy.timeout
        })
    }

    fn set(&mut self, who: Option<Client>, cause: ChangeCause, now: Instant) -> OwnerChange {
        let before = self.owner();
        self.owner = who.map(|who| Held { who, heard: now });
        OwnerChange {
            before,
            after: who,
            cause,
        }
    }

    /// `who` asks for control: granted if nobody else has it, or `who` is the pilot and the
    /// pilot may take over. `Ok(None)`: `who` had it already.
    pub fn take(&mut self, who: Client, now: Instant) -> Result<Option<OwnerChange>, NotOwner> {
        match self.owner() {
            Some(o) if o == who => {
                self.heard(who, now);
                Ok(None)
            }
            None => Ok(Some(self.set(Some(who), ChangeCause::Taken, now))),
            Some(_) if self.policy.pilot_takes_over && self.is_pilot(who, now) => {
                Ok(Some(self.set(Some(who), ChangeCause::TakenOver, now)))
            }
            Some(owner) => Err(NotOwner { owner }),
        }
    }

    /// `who` gives control back. `Ok(None)`: nobody had it.
    pub fn release(&mut self, who: Client, now: Instant) -> Result<Option<OwnerChange>, NotOwner> {
        match self.owner() {
            None => Ok(None),
            Some(o) if o == who => Ok(Some(self.set(None, ChangeCause::Released, now))),
            Some(owner) => Err(NotOwner { owner }),
        }
    }

    /// The pilot last heard (MANUAL_CONTROL's sender), if any.
    pub fn pilot(&self) -> Option<Client> {
        self.pilot.map(|(p, _)| p)
    }

    /// Whether `who` may send `intent` (without taking control): `Err` with the owner.
    pub fn check(&self, who: Client, intent: &Intent) -> Result<(), NotOwner> {
        match self.owner() {
            Some(owner) if owner != who && needs_control(intent) => Err(NotOwner { owner }),
            _ => Ok(()),
        }
    }

    /// Whether `who` may send `intent`: the owner may; anyone may send what needs no control;
    /// with no owner, `who` becomes the owner (returned as the change).
    pub fn admit(
        &mut self,
        who: Client,
        intent: &Intent,
        now: Instant,
    ) -> Result<Option<OwnerChange>, NotOwner> {
        if !needs_control(intent) {
            return Ok(None);
        }
        match self.owner() {
            Some(o) if o == who => {
                self.heard(who, now);
                Ok(None)
            }
            None => Ok(Some(self.set(Some(who), ChangeCause::FirstCommand, now))),
            Some(owner) => Err(NotOwner { owner }),
        }
    }

    /// The owner loses control when not heard for the timeout.
    pub fn expire(&mut self, now: Instant) -> Option<OwnerChange> {
        let h = self.owner?;
        (now.saturating_duration_since(h.heard) > self.policy.timeout)
            .then(|| self.set(None, ChangeCause::Silent, now))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GCS: Client = Client::Mavlink {
        system: 255,
        component: 190,
    };
    const SCRIPT: Client = Client::Mavlink {
        system: 254,
        component: 1,
    };

    fn ownership(pilot_takes_over: bool) -> (Ownership, Instant) {
        let o = Ownership::new(OwnerPolicy {
            timeout: Duration::from_secs(3),
            pilot_takes_over,
        });
        (o, Instant::now())
    }

    #[test]
    fn the_first_motion_command_takes_the_arm_and_others_are_denied_with_its_name() {
        let (mut o, t0) = ownership(false);
        let c = o.admit(GCS, &Intent::Hold, t0).unwrap().unwrap();
        assert_eq!(c.cause, ChangeCause::FirstCommand);
        assert_eq!(o.owner(), Some(GCS));
        assert_eq!(o.admit(GCS, &Intent::Hold, t0), Ok(None));
        assert_eq!(o.check(GCS, &Intent::Tare), Ok(()));
        assert_eq!(o.check(SCRIPT, &Intent::Tare), Err(NotOwner { owner: GCS }));
        assert_eq!(o.check(SCRIPT, &Intent::ProtectiveStop), Ok(()));
        let e = o.admit(SCRIPT, &Intent::Tare, t0).unwrap_err();
        assert_eq!(e.owner, GCS);
        assert_eq!(e.to_string(), "MAVLink 255/190 has control of the arm");
        // a take from the other is denied as well
        assert_eq!(o.take(SCRIPT, t0), Err(NotOwner { owner: GCS }));
    }

    #[test]
    fn the_protective_stop_is_taken_from_anyone_and_takes_nothing() {
        let (mut o, t0) = ownership(false);
        assert_eq!(o.admit(SCRIPT, &Intent::ProtectiveStop, t0), Ok(None));
        assert_eq!(o.owner(), None);
        o.take(GCS, t0).unwrap();
        assert_eq!(o.admit(SCRIPT, &Intent::ProtectiveStop, t0), Ok(None));
        assert_eq!(o.owner(), Some(GCS));
    }

    #[test]
    fn release_frees_the_arm_for_the_next_and_only_the_owner_releases() {
        let (mut o, t0) = ownership(false);
        assert_eq!(o.release(GCS, t0), Ok(None));
        o.take(GCS, t0).unwrap();
        assert_eq!(o.release(SCRIPT, t0), Err(NotOwner { owner: GCS }));
        let c = o.release(GCS, t0).unwrap().unwrap();
        assert_eq!(
            (c.before, c.after, c.cause),
            (Some(GCS), None, ChangeCause::Released)
        );
        let c = o.take(SCRIPT, t0).unwrap().unwrap();
        assert_eq!(c.cause, ChangeCause::Taken);
        assert_eq!(o.owner(), Some(SCRIPT));
    }

    #[test]
    fn a_silent_owner_loses_control_one_heard_keeps_it() {
        let (mut o, t0) = ownership(false);
        o.take(GCS, t0).unwrap();
        // heard at 2 s (a heartbeat): still the owner at 4.5 s
        o.heard(GCS, t0 + Duration::from_secs(2));
        // another's messages keep nobody alive
        o.heard(SCRIPT, t0 + Duration::from_secs(4));
        assert_eq!(o.expire(t0 + Duration::from_millis(4500)), None);
        let c = o.expire(t0 + Duration::from_millis(5100)).unwrap();
        assert_eq!(
            (c.before, c.after, c.cause),
            (Some(GCS), None, ChangeCause::Silent)
        );
        assert_eq!(o.owner(), None);
        assert_eq!(o.expire(t0 + Duration::from_secs(9)), None);
    }

    #[test]
    fn the_pilot_takes_over_only_when_configured_and_only_while_heard() {
        for takes_over in [false, true] {
            let (mut o, t0) = ownership(takes_over);
            o.take(SCRIPT, t0).unwrap();
            o.pilot_heard(GCS, t0);
            let r = o.take(GCS, t0 + Duration::from_secs(1));
            if takes_over {
                let c = r.unwrap().unwrap();
                assert_eq!((c.before, c.cause), (Some(SCRIPT), ChangeCause::TakenOver));
                assert_eq!(o.owner(), Some(GCS));
            } else {
                assert_eq!(r, Err(NotOwner { owner: SCRIPT }));
            }
        }
        // a pilot not heard for the timeout is not the pilot any more
        let (mut o, t0) = ownership(true);
        o.pilot_heard(GCS, t0);
        o.take(SCRIPT, t0 + Duration::from_secs(4)).unwrap();
        assert_eq!(
            o.take(GCS, t0 + Duration::from_secs(4)),
            Err(NotOwner { owner: SCRIPT })
        );
    }

    #[test]
    fn changes_read_as_a_pilot_would_want() {
        let c = OwnerChange {
            before: Some(SCRIPT),
            after: Some(Client::Web),
            cause: ChangeCause::TakenOver,
        };
        assert_eq!(
            c.to_string(),
            "control: the web page (pilot) took the arm from MAVLink 254/1"
        );
        assert_eq!(Client::status_fields(Some(GCS)), (1, 255, 190));
        assert_eq!(Client::status_fields(None), (0, 0, 0));
    }
}
