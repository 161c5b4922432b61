//! Inbound frames to their handlers: the target check (and its counter), the allow-list of
//! system ids, the owner's signs of life, the autopilot's vehicle motion and clock, and the answer (UNSUPPORTED or
//! DENIED) to a command of a message this dialect does not know. Frames whose signature or
//! sequence was refused never get here: [`frame`] and the endpoint's signing drop them.

use std::time::{Duration, Instant};

use mavlink::{MavHeader, MessageData};

use super::commands::Cmd;
use super::{Component, Dest, Outgoing};
use crate::link::dialect::{self as d, MavMessage, MavResult};
use crate::link::frame::{self, Inbound};
use crate::task::Client;

/// Silence from the autopilot after which its streams are asked for again when it speaks.
const AUTOPILOT_SILENT: Duration = Duration::from_secs(3);

impl Component {
    /// Take one inbound frame from link `link`.
    pub fn handle(&mut self, link: usize, inbound: Inbound, now: Instant) {
        match inbound {
            Inbound::Message(h, m) => self.on_message(link, h, m, now),
            Inbound::Undecodable {
                header,
                msg_id,
                payload,
            } => {
                self.counters.undecodable += 1;
                let Some((command, ts, tc)) = frame::raw_command_fields(msg_id, &payload) else {
                    return;
                };
                if !self.for_us(ts, tc) || tc == 0 {
                    self.counters.not_for_us += 1;
                    return;
                }
                let sys = header.system_id as u8;
                let result = if self.allowed(sys) {
                    self.counters.commands += 1;
                    self.counters.commands_unsupported += 1;
                    MavResult::MAV_RESULT_UNSUPPORTED
                } else {
                    self.counters.not_allowed += 1;
                    MavResult::MAV_RESULT_DENIED
                };
                let p =
                    frame::raw_command_ack_payload(command, result as u8, sys, header.component_id);
                let h = self.header();
                self.out.push(Outgoing {
                    dest: Dest::Link(link),
                    bytes: frame::frame_v2(h, d::COMMAND_ACK_DATA::ID, &p),
                });
                if result == MavResult::MAV_RESULT_DENIED {
                    let msg = format!("command {command}: {}", Self::not_allowed_why(sys));
                    log::info!("command refused: {msg}");
                    self.warn(&msg, Dest::Link(link), now);
                }
            }
        }
    }

    fn for_us(&self, ts: u8, tc: u8) -> bool {
        (ts == 0 || ts == self.cfg.system_id) && (tc == 0 || tc == self.cfg.component_id)
    }

    fn on_message(&mut self, link: usize, h: MavHeader, m: MavMessage, now: Instant) {
        let requester = (h.system_id as u8, h.component_id);
        if Some(requester) == self.cfg.autopilot {
            self.fold_autopilot(&m, now);
        }
        // any message from the arm's owner says it is still there
        self.ownership.heard(Client::mavlink(requester), now);
        match m {
            // (a target check that fails has counted it; nothing else takes these messages)
            MavMessage::COMMAND_LONG(c) if self.addressed(c.target_system, c.target_component) => {
                let cmd = Cmd::from_long(&c);
                self.on_command(link, requester, c.target_component, cmd, now);
            }
            // (a target check that fails has counted it; nothing else takes these messages)
            MavMessage::COMMAND_INT(c) if self.addressed(c.target_system, c.target_component) => {
                let cmd = Cmd::from_int(&c);
                self.on_command(link, requester, c.target_component, cmd, now);
            }
            MavMessage::PARAM_REQUEST_LIST(r) => self.on_param_request_list(link, &r),
            MavMessage::PARAM_REQUEST_READ(r) => self.on_param_request_read(link, &r, now),
            MavMessage::PARAM_SET(s) => self.on_param_set_message(link, &s, requester.0, now),
            MavMessage::MANIPULATOR_SETPOINT(_)
            | MavMessage::MANIPULATOR_JOINT_SETPOINT(_)
            | MavMessage::MANIPULATOR_FORCE_SETPOINT(_) => self.on_setpoint(&m, requester, now),
            // a ground station not allowed to command us does not keep teleoperation alive
            MavMessage::HEARTBEAT(hb)
                if hb.mavtype == d::MavType::MAV_TYPE_GCS && self.allowed(requester.0) =>
            {
                self.last_gcs_heartbeat = Some(now);
            }
            MavMessage::SERVO_OUTPUT_RAW(o)
                if Some(requester) == self.cfg.autopilot && !self.cfg.servo_actions.is_empty() =>
            {
                self.on_servo_output_raw(&o, now);
            }
            MavMessage::MANUAL_CONTROL(mc) => self.on_manual_control(&mc, requester, now),
            MavMessage::TIMESYNC(t) => self.on_timesync(link, requester, &t, now),
            _ => {}
        }
    }

    /// A message from the autopilot, folded into the vehicle-motion snapshot. First heard of
    /// (or again, after a silence: a reboot, a new link): its streams and its clock are asked
    /// for now, not at the next renewal (over `udpin` what was sent before it spoke never
    /// reached it).
    fn fold_autopilot(&mut self, m: &MavMessage, now: Instant) {
        let silent = self
            .autopilot_heard
            .is_none_or(|t| now.saturating_duration_since(t) > AUTOPILOT_SILENT);
        if silent {
            self.next_stream_request = None;
            self.next_timesync = None;
        }
        self.autopilot_heard = Some(now);
        let sync = Some((&self.clock_sync, self.start));
        self.side
            .vehicle
            .send_if_modified(|v| v.fold_synced(m, now, sync));
    }

    /// TIMESYNC: the autopilot's answer to our request (its clock against ours), or anyone's
    /// request to us, answered.
    fn on_timesync(
        &mut self,
        link: usize,
        requester: (u8, u8),
        t: &d::TIMESYNC_DATA,
        now: Instant,
    ) {
        if t.tc1 != 0 && Some(requester) == self.cfg.autopilot {
            let now_ns = self.boot_ns(now);
            if self.clock_sync.answer(t.tc1, t.ts1, now_ns) {
                if let Some((off, rtt)) = self.clock_sync.offset_ns() {
                    log::debug!(
                        "TIMESYNC: autopilot clock {:.3} ms ahead (round trip {:.3} ms)",
                        off as f64 * 1e-6,
                        rtt as f64 * 1e-6
                    );
                }
            }
            return;
        }
        if t.tc1 != 0 || !self.for_us(t.target_system, t.target_component) {
            return;
        }
        let ns = self.boot_ns(now);
        let reply = MavMessage::TIMESYNC(d::TIMESYNC_DATA {
            tc1: ns.max(1),
            ts1: t.ts1,
            target_system: requester.0,
            target_component: requester.1,
        });
        self.send(Dest::Link(link), &reply);
    }

    /// Whether a message to (`ts`, `tc`) is ours; counted when not.
    pub(super) fn addressed(&mut self, ts: u8, tc: u8) -> bool {
        let ours = self.for_us(ts, tc);
        if !ours {
            self.counters.not_for_us += 1;
        }
        ours
    }

    /// Whether a streamed setpoint to (`ts`, `tc`) from system `sys` is ours to take; counted
    /// when not (wrong target, or a sender not allowed).
    pub(super) fn admit_stream(&mut self, ts: u8, tc: u8, sys: u8) -> bool {
        if !self.for_us(ts, tc) {
            self.counters.not_for_us += 1;
            false
        } else if !self.allowed(sys) {
            self.counters.not_allowed += 1;
            false
        } else {
            true
        }
    }

    /// Whether commands and streams from `system_id` are taken.
    pub(super) fn allowed(&self, system_id: u8) -> bool {
        let a = &self.cfg.allowed_system_ids;
        a.is_empty() || a.contains(&system_id)
    }

    pub(super) fn not_allowed_why(system_id: u8) -> String {
        format!("system {system_id} is not in mavlink.allowed_system_ids")
    }
}
