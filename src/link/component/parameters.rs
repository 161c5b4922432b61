//! The parameter protocol (PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET, PARAM_VALUE)
//! and MAV_CMD_PREFLIGHT_STORAGE, over the [`ParamStore`]: a set is judged in the arm's state
//! (a law changes only in STANDBY or HOLD), made to take effect (a law's parameter rebuilds
//! the law, as SELECT_CONTROLLER does), persisted, and echoed to every link.

use std::time::Instant;

use tokio::sync::mpsc;

use super::{Component, Dest};
use crate::link::dialect::{self as d, MavCmd, MavMessage, MavResult};
use crate::link::params::{self, Applies, ParamType, ParamValues, SetError, PARAMS};
use crate::task::OperatingState;
use crate::task::{ControllerKind, Intent, Progress, Report, Request};

/// Why a parameter's new value could not be made to take effect (the value in force stays).
#[derive(Debug, thiserror::Error)]
pub(super) enum ApplyError {
    #[error("{0} is not a MANIPULATOR_CONTROLLER")]
    NotALaw(f32),
    #[error("the controller is busy (queue full)")]
    Busy,
    #[error("the controller is not running")]
    NotRunning,
}

impl Component {
    pub(super) fn on_param_request_list(&mut self, link: usize, r: &d::PARAM_REQUEST_LIST_DATA) {
        if !self.addressed(r.target_system, r.target_component) {
            return;
        }
        for i in 0..PARAMS.len() {
            self.send_param(Dest::Link(link), i);
        }
    }

    pub(super) fn on_param_request_read(
        &mut self,
        link: usize,
        r: &d::PARAM_REQUEST_READ_DATA,
        now: Instant,
    ) {
        if !self.addressed(r.target_system, r.target_component) {
            return;
        }
        let idx = if r.param_index >= 0 {
            Some(r.param_index as usize).filter(|i| *i < PARAMS.len())
        } else {
            r.param_id.to_str().ok().and_then(params::index_of)
        };
        match idx {
            Some(i) => self.send_param(Dest::Link(link), i),
            None => {
                let id = r.param_id.to_str().unwrap_or("?").to_owned();
                let msg = format!("no parameter {id:?} (index {})", r.param_index);
                self.warn(&msg, Dest::Link(link), now);
            }
        }
    }

    /// PARAM_SET from system `sys`: refused (the value in force echoed) for a sender not
    /// allowed.
    pub(super) fn on_param_set_message(
        &mut self,
        link: usize,
        s: &d::PARAM_SET_DATA,
        sys: u8,
        now: Instant,
    ) {
        if !self.addressed(s.target_system, s.target_component) {
            return;
        }
        let id = s.param_id.to_str().unwrap_or("").to_owned();
        if !self.allowed(sys) {
            self.counters.not_allowed += 1;
            let msg = format!("PARAM_SET refused: {}", Self::not_allowed_why(sys));
            log::info!("{msg}");
            // the value unchanged, as for any refused set
            if let Some(i) = params::index_of(&id) {
                self.send_param(Dest::Link(link), i);
            }
            self.warn(&msg, Dest::Link(link), now);
            return;
        }
        self.on_param_set(link, &id, s.param_value, now);
    }

    pub(super) fn send_param(&mut self, dest: Dest, i: usize) {
        let Some((def, v)) = self.params.value_at(i) else {
            return;
        };
        let mut id = [0u8; 16];
        let n = def.id.len().min(16);
        id[..n].copy_from_slice(&def.id.as_bytes()[..n]);
        let msg = MavMessage::PARAM_VALUE(d::PARAM_VALUE_DATA {
            param_value: v,
            param_count: PARAMS.len() as u16,
            param_index: i as u16,
            param_id: id.into(),
            param_type: match def.ty {
                ParamType::Real32 => d::MavParamType::MAV_PARAM_TYPE_REAL32,
                ParamType::Int32 => d::MavParamType::MAV_PARAM_TYPE_INT32,
                ParamType::Uint8 => d::MavParamType::MAV_PARAM_TYPE_UINT8,
            },
        });
        self.send(dest, &msg);
    }

    fn on_param_set(&mut self, link: usize, id: &str, value: f32, now: Instant) {
        let state = self.state(now);
        let applies = Applies::of(id);
        if let Some(i) = params::index_of(id) {
            // a value that changes nothing is taken (and echoed) in every state
            let changes = self.params.get(id) != value;
            if let Some(why) = changes.then(|| param_refusal(applies, state)).flatten() {
                // the parameter protocol's refusal: the value in force, and the reason
                let msg = format!("{id}: {why}");
                log::info!("PARAM_SET refused: {msg}");
                self.refuse_param(link, i, &msg, now);
                return;
            }
        }
        let before = self.params.get(id);
        match self.params.set(id, value) {
            Ok(i) => {
                self.after_params_changed(Some(PARAMS[i].id));
                if before != value {
                    if let Err(why) = self.apply_param(i, applies, before, state, now) {
                        // not carried out: the value in force stays
                        let _ = self.params.set(id, before);
                        self.after_params_changed(Some(PARAMS[i].id));
                        let msg = format!("{id}: {why}");
                        log::warn!("PARAM_SET refused: {msg}");
                        self.refuse_param(link, i, &msg, now);
                        return;
                    }
                }
                if let Err(e) = self.params.persist() {
                    let msg = format!("{id} set but not saved: {e}");
                    log::error!("{msg}");
                    self.text(
                        d::MavSeverity::MAV_SEVERITY_ERROR,
                        &msg,
                        Dest::Link(link),
                        now,
                    );
                }
                // Every component on the link learns the new value.
                self.send_param(Dest::All, i);
            }
            Err(e) => {
                let msg = format!("PARAM_SET refused: {e}");
                log::warn!("{msg}");
                if let SetError::Unknown(_) = e {
                } else if let Some(i) = params::index_of(id) {
                    self.send_param(Dest::Link(link), i);
                }
                self.warn(&msg, Dest::Link(link), now);
            }
        }
    }

    /// A PARAM_SET of parameter `i` refused: the value in force, and why.
    fn refuse_param(&mut self, link: usize, i: usize, why: &str, now: Instant) {
        self.send_param(Dest::Link(link), i);
        self.warn(why, Dest::Link(link), now);
    }

    /// Make a parameter's new value (already in the store) take effect: CTRL_KIND selects its
    /// law and a law's gain rebuilds the law in force, both as SELECT_CONTROLLER does (while
    /// INIT the law is still to be built from the parameters); a parameter read at start says
    /// so. `Err`: why it could not be carried out.
    fn apply_param(
        &mut self,
        i: usize,
        applies: Applies,
        before: f32,
        state: OperatingState,
        now: Instant,
    ) -> Result<(), ApplyError> {
        let id = PARAMS[i].id;
        let value = self.params.get(id);
        let kind = match applies {
            Applies::Now => return Ok(()),
            Applies::AtStart => {
                let msg = format!("{id} saved: it takes effect when mavarm run starts again");
                log::info!("{msg}");
                self.text(d::MavSeverity::MAV_SEVERITY_INFO, &msg, Dest::All, now);
                return Ok(());
            }
            _ if state == OperatingState::Init => return Ok(()),
            Applies::SelectsLaw => {
                ControllerKind::from_number(value).ok_or(ApplyError::NotALaw(value))?
            }
            Applies::Law => {
                let in_force = self.side.telemetry.borrow().controller;
                match in_force.or_else(|| ControllerKind::from_number(self.params.get("CTRL_KIND")))
                {
                    Some(k) => k,
                    None => return Ok(()),
                }
            }
        };
        let ticket = self.next_ticket;
        self.side
            .requests
            .try_send(Request {
                ticket,
                intent: Intent::SelectController(kind),
                received: None,
            })
            .map_err(|e| match e {
                mpsc::error::TrySendError::Full(_) => ApplyError::Busy,
                mpsc::error::TrySendError::Closed(_) => ApplyError::NotRunning,
            })?;
        self.next_ticket += 1;
        // the runtime's refusal (the state changed meanwhile) puts the value back
        self.law_param = Some((ticket, i, before));
        match applies {
            Applies::SelectsLaw => log::info!(
                "{id} = {value}: the {} law from the next cycle",
                kind.as_str()
            ),
            _ => log::info!(
                "{id} = {value}: the {} law in force rebuilt with it from the next cycle",
                kind.as_str()
            ),
        }
        Ok(())
    }

    /// CTRL_KIND follows the law in force: when the law changes by other means than the
    /// parameter (a SELECT_CONTROLLER, a page's command), the parameter takes its number, so
    /// a ground station reading CTRL_KIND reads the law that runs.
    pub(super) fn follow_law_in_force(&mut self) {
        let in_force = self.side.telemetry.borrow().controller;
        if in_force.is_none() || in_force == self.law_seen {
            return;
        }
        self.law_seen = in_force;
        let Some(kind) = in_force else { return };
        let value = kind as u8 as f32;
        let Some(i) = params::index_of("CTRL_KIND") else {
            return;
        };
        if self.params.get("CTRL_KIND") == value {
            return;
        }
        if self.params.set("CTRL_KIND", value).is_err() {
            return;
        }
        self.after_params_changed(Some("CTRL_KIND"));
        if let Err(e) = self.params.persist() {
            log::error!("CTRL_KIND set to the law in force but not saved: {e}");
        }
        self.send_param(Dest::All, i);
        log::info!("CTRL_KIND = {value}: the {} law in force", kind.as_str());
    }

    pub(super) fn after_params_changed(&mut self, id: Option<&str>) {
        self.side.params.send_replace(self.params.values().clone());
        for s in self.streams.iter_mut() {
            if id.is_none() || id == Some(s.param) {
                // A new rate parameter wins over a SET_MESSAGE_INTERVAL of this session.
                s.overridden = None;
                s.next = None;
            }
        }
    }

    /// The runtime refused the law a PARAM_SET asked for: the parameter is put back. True if
    /// `r` was that refusal.
    pub(super) fn put_back_law_param(&mut self, r: &Report, now: Instant) -> bool {
        let Some((ticket, i, before)) = self.law_param else {
            return false;
        };
        let (true, Progress::Failed(why) | Progress::Denied(why)) =
            (ticket == r.ticket, &r.progress)
        else {
            return false;
        };
        self.law_param = None;
        let id = PARAMS[i].id;
        let _ = self.params.set(id, before);
        self.after_params_changed(Some(id));
        if let Err(e) = self.params.persist() {
            log::error!("{id} put back but not saved: {e}");
        }
        self.send_param(Dest::All, i);
        let msg = format!("{id} put back to {before}: {why}");
        log::warn!("{msg}");
        self.warn(&msg, Dest::All, now);
        true
    }

    pub(super) fn on_storage(
        &mut self,
        link: usize,
        requester: (u8, u8),
        p: [f32; 7],
        state: OperatingState,
        now: Instant,
    ) {
        let command = MavCmd::MAV_CMD_PREFLIGHT_STORAGE;
        let action = p[0];
        if ![0.0, 1.0, 2.0].contains(&action) {
            return self.refuse(
                link,
                requester,
                command,
                MavResult::MAV_RESULT_DENIED,
                "param1 must be 0 (read), 1 (write) or 2 (defaults)",
                now,
            );
        }
        let no_file = self.cfg.param_file.is_none();
        if no_file && action != 2.0 {
            // nothing to read or write: say so rather than accept and do nothing
            return self.refuse(
                link,
                requester,
                command,
                MavResult::MAV_RESULT_DENIED,
                "no parameter file: set [runtime].param_file to keep the parameters \
                 (they are in memory only)",
                now,
            );
        }
        if action != 1.0 && matches!(state, OperatingState::Active | OperatingState::Fault) {
            // a reload or a reset changes the laws' parameters, which take effect only when
            // the law is rebuilt, in STANDBY or HOLD
            let why = format!(
                "the parameters are read or reset only in STANDBY or HOLD (the arm is {})",
                state.as_str()
            );
            return self.refuse(
                link,
                requester,
                command,
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                &why,
                now,
            );
        }
        let law_before = law_values(self.params.values());
        let result = if action == 0.0 {
            let w = self.params.reload();
            for m in &w {
                self.warn(m, Dest::Link(link), now);
            }
            self.after_params_changed(None);
            Ok(())
        } else if action == 1.0 {
            self.params.persist()
        } else {
            self.params.reset_defaults();
            self.after_params_changed(None);
            if no_file {
                self.text(
                    d::MavSeverity::MAV_SEVERITY_INFO,
                    "parameters reset to their defaults in memory only: no \
                     [runtime].param_file to write",
                    Dest::Link(link),
                    now,
                );
            }
            self.params.persist()
        };
        if action != 1.0 && law_values(self.params.values()) != law_before {
            // the law in force is rebuilt with the parameters now in force
            if let Some(kind) = ControllerKind::from_number(self.params.get("CTRL_KIND")) {
                if state != OperatingState::Init
                    && self.submit_action(
                        "PREFLIGHT_STORAGE: the law rebuilt with the parameters",
                        None,
                        Intent::SelectController(kind),
                        now,
                    )
                {
                    self.law_param = None;
                }
            }
        }
        match result {
            Ok(()) => self.ack(link, requester, command, MavResult::MAV_RESULT_ACCEPTED),
            Err(e) => {
                let why = format!("parameter file: {e}");
                self.refuse(
                    link,
                    requester,
                    command,
                    MavResult::MAV_RESULT_FAILED,
                    &why,
                    now,
                )
            }
        }
    }
}

/// The values of the parameters the law is built from (CTRL_KIND and the gains).
fn law_values(v: &ParamValues) -> Vec<f32> {
    PARAMS
        .iter()
        .filter(|p| matches!(Applies::of(p.id), Applies::Law | Applies::SelectsLaw))
        .map(|p| v.get(p.id))
        .collect()
}

/// Why a change of a parameter that `applies` so cannot take effect in `state` (the PARAM_SET is then
/// answered with the value in force): the law is selected or rebuilt only in STANDBY or HOLD
/// (and while INIT, when it is still to be built from the parameters).
pub fn param_refusal(applies: Applies, state: OperatingState) -> Option<String> {
    use OperatingState as S;
    let what = match applies {
        Applies::SelectsLaw => "the law changes",
        Applies::Law => "a gain of the laws changes (the law is rebuilt with it)",
        Applies::Now | Applies::AtStart => return None,
    };
    let then = match applies {
        Applies::SelectsLaw => "; use SELECT_CONTROLLER then",
        _ => "",
    };
    match state {
        S::Init | S::Standby | S::Hold => None,
        S::Active => Some(format!(
            "{what} only in STANDBY or HOLD (the arm is ACTIVE: hold first){then}"
        )),
        S::Fault => Some(format!(
            "{what} only in STANDBY or HOLD (a fault is latched: clear faults first){then}"
        )),
    }
}
