//! What the component sends of its own accord: HEARTBEAT, the telemetry streams at the rates
//! of their parameters (or of MAV_CMD_SET_MESSAGE_INTERVAL), STATUSTEXT rate-limited and in
//! chunks, the news of state changes and security refusals, and the stream requests and
//! TIMESYNC to the autopilot.

use std::time::{Duration, Instant};

use mavlink::MessageData;

use super::guard::owner_kind;
use super::names::{fault_names, manipulator_mode, manipulator_state, wrench_source};
use super::{Component, Dest};
use crate::link::dialect::{self as d, MavCmd, MavMessage, MavResult};
use crate::task::OperatingState;

/// A stream of one message at a rate.
#[derive(Debug, Clone, Copy)]
pub(super) struct Stream {
    pub(super) msg_id: u32,
    pub(super) param: &'static str,
    /// Set by MAV_CMD_SET_MESSAGE_INTERVAL: `Some(None)` = off, `Some(Some(d))` = every d.
    pub(super) overridden: Option<Option<Duration>>,
    pub(super) next: Option<Instant>,
}

const HEARTBEAT_PERIOD: Duration = Duration::from_secs(1);
/// How often our clock is compared with the autopilot's (TIMESYNC).
const TIMESYNC_EVERY: Duration = Duration::from_secs(1);
/// How often the stream requests to the autopilot are renewed.
const RENEW_STREAMS: Duration = Duration::from_secs(10);
pub(super) const TEXT_BURST: f64 = 5.0;
/// The longest STATUSTEXT sent: 4 chunks of 50 bytes.
const MAX_TEXT_CHUNKS: usize = 4;
/// At most one STATUSTEXT summary of security refusals per this period.
const SECURITY_SUMMARY_EVERY: Duration = Duration::from_secs(10);

/// How often the ground station is told that the arm's bus cannot be opened.
pub(super) const BUS_WARN_EVERY: Duration = Duration::from_secs(5);

/// The component's telemetry streams, each with the parameter that sets its rate.
pub(super) fn telemetry_streams() -> [Stream; 5] {
    [
        stream(d::MANIPULATOR_STATUS_DATA::ID, "TLM_STATUS_HZ"),
        stream(d::MANIPULATOR_JOINT_STATE_DATA::ID, "TLM_JOINT_HZ"),
        stream(d::MANIPULATOR_TOOL_STATE_DATA::ID, "TLM_TOOL_HZ"),
        stream(d::MANIPULATOR_WRENCH_DATA::ID, "TLM_WRENCH_HZ"),
        stream(d::MANIPULATOR_LINK_STATS_DATA::ID, "TLM_LINK_HZ"),
    ]
}

fn stream(msg_id: u32, param: &'static str) -> Stream {
    Stream {
        msg_id,
        param,
        overridden: None,
        next: None,
    }
}

impl Component {
    /// A STATUSTEXT at warning severity (see [`Component::text`]).
    pub(super) fn warn(&mut self, text: &str, dest: Dest, now: Instant) {
        self.text(d::MavSeverity::MAV_SEVERITY_WARNING, text, dest, now);
    }

    /// A STATUSTEXT, rate-limited by TLM_TEXT_HZ (a burst of 5, then that rate).
    pub(super) fn text(&mut self, severity: d::MavSeverity, text: &str, dest: Dest, now: Instant) {
        let rate = f64::from(self.params.get("TLM_TEXT_HZ"));
        if let Some(t) = self.text_refill {
            let dt = now.saturating_duration_since(t).as_secs_f64();
            self.text_tokens = (self.text_tokens + dt * rate).min(TEXT_BURST);
        }
        self.text_refill = Some(now);
        if self.text_tokens < 1.0 {
            self.counters.texts_dropped += 1;
            log::info!("STATUSTEXT dropped (rate limit): {text}");
            return;
        }
        self.text_tokens -= 1.0;
        self.counters.texts_sent += 1;
        // Up to 50 bytes in one message (id 0); longer texts in chunks of 50 sharing a
        // non-zero id, numbered by chunk_seq, the last one NUL-terminated (MAVLink 2).
        let src = text.as_bytes();
        let id = if src.len() > 50 {
            self.text_id = self.text_id.wrapping_add(1).max(1);
            self.text_id
        } else {
            0
        };
        for (seq, chunk) in src.chunks(50).take(MAX_TEXT_CHUNKS).enumerate() {
            let mut bytes = [0u8; 50];
            bytes[..chunk.len()].copy_from_slice(chunk);
            let msg = MavMessage::STATUSTEXT(d::STATUSTEXT_DATA {
                severity,
                text: bytes.into(),
                id,
                chunk_seq: seq as u8,
            });
            self.send(dest, &msg);
        }
        if src.len() > 50 && src.len() % 50 == 0 && src.len() < 50 * MAX_TEXT_CHUNKS {
            // the text ends on a chunk boundary: an empty chunk terminates it
            let msg = MavMessage::STATUSTEXT(d::STATUSTEXT_DATA {
                severity,
                text: [0u8; 50].into(),
                id,
                chunk_seq: (src.len() / 50) as u8,
            });
            self.send(dest, &msg);
        }
    }

    fn heartbeat(&self) -> MavMessage {
        let t = *self.side.telemetry.borrow();
        let system_status = match t.state {
            OperatingState::Init => d::MavState::MAV_STATE_BOOT,
            OperatingState::Standby => d::MavState::MAV_STATE_STANDBY,
            OperatingState::Hold | OperatingState::Active => d::MavState::MAV_STATE_ACTIVE,
            OperatingState::Fault => d::MavState::MAV_STATE_CRITICAL,
        };
        let mut base_mode = d::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if t.state.enabled() {
            base_mode |= d::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(d::HEARTBEAT_DATA {
            // low byte: MANIPULATOR_STATE, next byte: MANIPULATOR_MODE
            custom_mode: t.state as u32 | (u32::from(t.mode) << 8),
            mavtype: self.cfg.mav_type,
            autopilot: d::MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode,
            system_status,
            mavlink_version: 3,
        })
    }

    pub(super) fn stream_interval(&self, s: &Stream) -> Option<Duration> {
        if let Some(o) = s.overridden {
            return o;
        }
        let hz = self.params.get(s.param);
        (hz > 0.0).then(|| Duration::from_secs_f64(1.0 / f64::from(hz)))
    }

    pub(super) fn stream_message(&self, msg_id: u32, now: Instant) -> Option<MavMessage> {
        let t = *self.side.telemetry.borrow();
        let us = |s: f64| (s.max(0.0) * 1e6) as u64;
        Some(match msg_id {
            d::MANIPULATOR_STATUS_DATA::ID => {
                let owner = crate::task::Client::status_fields(self.ownership.owner());
                MavMessage::MANIPULATOR_STATUS(d::MANIPULATOR_STATUS_DATA {
                    time_boot_ms: self.time_boot_ms(now),
                    state: manipulator_state(t.state),
                    mode: manipulator_mode(t.mode),
                    fault_flags: d::ManipulatorFault::from_bits_truncate(t.fault_flags),
                    x: t.tool.position_base_m[0],
                    y: t.tool.position_base_m[1],
                    z: t.tool.position_base_m[2],
                    q: t.tool.q_base_tool,
                    force: t.wrench.force_n,
                    torque: t.wrench.torque_nm,
                    force_setpoint: t.wrench.force_setpoint_n,
                    cycle_rate: t.timing.cycle_rate_hz,
                    deadline_misses: t.timing.deadline_misses,
                    grip_flags: d::ManipulatorGrip::from_bits_truncate(t.grip.flags),
                    jaw_opening: t.grip.opening_m.unwrap_or(f32::NAN),
                    grasp_width: t.grip.grasp_width_m.unwrap_or(f32::NAN),
                    force_blind_time: t.wrench.blind_s,
                    owner: owner_kind(owner.0),
                    owner_system: owner.1,
                    owner_component: owner.2,
                })
            }
            d::MANIPULATOR_JOINT_STATE_DATA::ID => {
                MavMessage::MANIPULATOR_JOINT_STATE(d::MANIPULATOR_JOINT_STATE_DATA {
                    time_usec: us(t.joints.t_s),
                    count: t.joints.count,
                    position: t.joints.position,
                    velocity: t.joints.velocity,
                    current: t.joints.current_a,
                    torque: t.joints.torque_nm,
                    torque_setpoint: t.joints.torque_setpoint_nm,
                    limit_flags: t.joints.limit_flags,
                })
            }
            d::MANIPULATOR_TOOL_STATE_DATA::ID => {
                let p = t.tool.position_ned_m.unwrap_or([f32::NAN; 3]);
                MavMessage::MANIPULATOR_TOOL_STATE(d::MANIPULATOR_TOOL_STATE_DATA {
                    time_usec: us(t.tool.t_s),
                    x: t.tool.position_base_m[0],
                    y: t.tool.position_base_m[1],
                    z: t.tool.position_base_m[2],
                    q: t.tool.q_base_tool,
                    vx: t.tool.velocity_base_m_s[0],
                    vy: t.tool.velocity_base_m_s[1],
                    vz: t.tool.velocity_base_m_s[2],
                    wx: t.tool.angular_velocity_base_rad_s[0],
                    wy: t.tool.angular_velocity_base_rad_s[1],
                    wz: t.tool.angular_velocity_base_rad_s[2],
                    x_ned: p[0],
                    y_ned: p[1],
                    z_ned: p[2],
                    q_ned: t.tool.q_ned_tool.unwrap_or([f32::NAN; 4]),
                })
            }
            d::MANIPULATOR_WRENCH_DATA::ID => {
                MavMessage::MANIPULATOR_WRENCH(d::MANIPULATOR_WRENCH_DATA {
                    time_usec: us(t.wrench.t_s),
                    force: t.wrench.force_n,
                    torque: t.wrench.torque_nm,
                    force_setpoint: t.wrench.force_setpoint_n,
                    force_limit: t.wrench.force_limit_n,
                    source: wrench_source(t.wrench.source),
                    guard_force: t.wrench.guard_force_n,
                    guard_uncertainty: t.wrench.guard_uncertainty_n,
                    guard_source: wrench_source(t.wrench.guard_source),
                })
            }
            d::MANIPULATOR_LINK_STATS_DATA::ID => {
                let c = &self.counters;
                let f = &c.frames;
                // wrapping, as the message says
                let w = |v: u64| v as u32;
                MavMessage::MANIPULATOR_LINK_STATS(d::MANIPULATOR_LINK_STATS_DATA {
                    time_boot_ms: self.time_boot_ms(now),
                    frames_ok: w(f.frames_ok),
                    junk_bytes: w(f.junk_bytes),
                    crc: w(f.crc),
                    unknown_id: w(f.unknown_id),
                    bad_flags: w(f.flags),
                    truncated: w(f.truncated),
                    bad_payload: w(f.payload),
                    bad_signature: w(f.signature),
                    replay: w(f.replay),
                    unsigned: w(f.unsigned),
                    not_allowed: w(c.not_allowed),
                    not_for_us: w(c.not_for_us),
                    undecodable: w(c.undecodable),
                    commands: w(c.commands),
                    commands_unsupported: w(c.commands_unsupported),
                    setpoints_rejected: w(c.setpoints_rejected),
                })
            }
            d::HEARTBEAT_DATA::ID => self.heartbeat(),
            _ => return None,
        })
    }

    /// The arm's bus that cannot be opened: said at once and every few seconds.
    pub(super) fn warn_bus(&mut self, now: Instant) {
        let bus = self.side.bus.borrow().clone();
        match bus {
            Some(why) => {
                if self.bus_warn.due(now) {
                    self.warn(&why, Dest::All, now);
                }
            }
            None => self.bus_warn.clear(),
        }
    }

    pub(super) fn heartbeat_if_due(&mut self, now: Instant) {
        if self.next_heartbeat.is_none_or(|t| now >= t) {
            let hb = self.heartbeat();
            self.send(Dest::All, &hb);
            let next = self.next_heartbeat.map_or(now, |t| t) + HEARTBEAT_PERIOD;
            // Late by more than a period (a stall): start again from now.
            self.next_heartbeat = Some(if next <= now {
                now + HEARTBEAT_PERIOD
            } else {
                next
            });
        }
    }

    /// The autopilot's streams of the vehicle's motion, and its clock against ours.
    pub(super) fn ask_autopilot(&mut self, now: Instant) {
        let Some((sys, comp)) = self.cfg.autopilot else {
            return;
        };
        if self.next_timesync.is_none_or(|t| now >= t) {
            self.next_timesync = Some(now + TIMESYNC_EVERY);
            let ts1 = self.clock_sync.request(self.boot_ns(now));
            let m = MavMessage::TIMESYNC(d::TIMESYNC_DATA {
                tc1: 0,
                ts1,
                target_system: sys,
                target_component: comp,
            });
            self.send(Dest::All, &m);
        }
        if self.next_stream_request.is_none_or(|t| now >= t) {
            self.next_stream_request = Some(now + RENEW_STREAMS);
            let r = self.cfg.vehicle_rates_hz;
            for (id, hz) in [
                (d::ATTITUDE_DATA::ID, r.attitude_hz),
                (d::HIGHRES_IMU_DATA::ID, r.imu_hz),
                (d::LOCAL_POSITION_NED_DATA::ID, r.position_hz),
            ] {
                if hz > 0.0 {
                    let m = interval_request(sys, comp, id, hz);
                    self.send(Dest::All, &m);
                }
            }
            // the servo outputs that drive actions, fast enough for a button press
            if !self.cfg.servo_actions.is_empty() {
                let m = interval_request(sys, comp, d::SERVO_OUTPUT_RAW_DATA::ID, 10.0);
                self.send(Dest::All, &m);
            }
        }
    }

    /// State changes and new faults, told in STATUSTEXT.
    pub(super) fn say_state_changes(&mut self, now: Instant) {
        let (state, faults) = {
            let t = self.side.telemetry.borrow();
            (t.state, t.fault_flags)
        };
        if self.last_state == Some((state, faults)) {
            return;
        }
        if let Some((s0, f0)) = self.last_state {
            if s0 != state {
                let sev = if state == OperatingState::Fault {
                    d::MavSeverity::MAV_SEVERITY_ERROR
                } else {
                    d::MavSeverity::MAV_SEVERITY_INFO
                };
                let msg = format!("arm {} -> {}", s0.as_str(), state.as_str());
                self.text(sev, &msg, Dest::All, now);
            }
            let new = faults & !f0;
            if new != 0 {
                let msg = format!("fault {}", fault_names(new));
                self.text(d::MavSeverity::MAV_SEVERITY_ERROR, &msg, Dest::All, now);
            }
        }
        self.last_state = Some((state, faults));
    }

    /// The telemetry streams that are due.
    pub(super) fn send_streams(&mut self, now: Instant) {
        for i in 0..self.streams.len() {
            let s = self.streams[i];
            let Some(iv) = self.stream_interval(&s) else {
                self.streams[i].next = None;
                continue;
            };
            let due = s.next.is_none_or(|t| now >= t);
            if due {
                if let Some(m) = self.stream_message(s.msg_id, now) {
                    self.send(Dest::All, &m);
                }
                let next = s.next.map_or(now, |t| t) + iv;
                self.streams[i].next = Some(if next <= now { now + iv } else { next });
            }
        }
    }

    /// A STATUSTEXT when frames or messages were refused for security since the last one (at
    /// most every SECURITY_SUMMARY_EVERY): the ground station learns that someone is knocking.
    pub(super) fn security_summary(&mut self, now: Instant) {
        let n = self.counters.security_refusals();
        let (last_n, last_t) = self.security_reported;
        if n == last_n
            || last_t.is_some_and(|t| now.saturating_duration_since(t) < SECURITY_SUMMARY_EVERY)
        {
            return;
        }
        self.security_reported = (n, Some(now));
        let c = self.counters;
        let msg = format!(
            "refused since start: {} bad signature, {} replay, {} unsigned, {} not allowed",
            c.frames.signature, c.frames.replay, c.frames.unsigned, c.not_allowed
        );
        log::warn!("MAVLink {msg}");
        self.warn(&msg, Dest::All, now);
    }

    pub(super) fn on_set_interval(
        &mut self,
        link: usize,
        requester: (u8, u8),
        p: [f32; 7],
        now: Instant,
    ) {
        let command = MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL;
        let id = p[0];
        let idx = (id.is_finite() && id >= 0.0)
            .then(|| self.streams.iter().position(|s| s.msg_id == id as u32))
            .flatten();
        let Some(i) = idx else {
            self.counters.commands_unsupported += 1;
            self.ack(link, requester, command, MavResult::MAV_RESULT_UNSUPPORTED);
            return;
        };
        let us = p[1];
        let set = if us == -1.0 {
            Some(None)
        } else if us == 0.0 {
            None
        } else if (5000.0..=60e6).contains(&us) {
            Some(Some(Duration::from_micros(us as u64)))
        } else {
            return self.refuse(
                link,
                requester,
                command,
                MavResult::MAV_RESULT_DENIED,
                "interval must be -1, 0 or 5000..60e6 us",
                now,
            );
        };
        self.streams[i].overridden = set;
        self.streams[i].next = None;
        self.ack(link, requester, command, MavResult::MAV_RESULT_ACCEPTED);
    }
}

/// MAV_CMD_SET_MESSAGE_INTERVAL for `msg_id` at `hz`, to (`sys`, `comp`).
fn interval_request(sys: u8, comp: u8, msg_id: u32, hz: f64) -> MavMessage {
    MavMessage::COMMAND_LONG(d::COMMAND_LONG_DATA {
        target_system: sys,
        target_component: comp,
        command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        confirmation: 0,
        param1: msg_id as f32,
        param2: (1e6 / hz) as f32,
        param3: 0.0,
        param4: 0.0,
        param5: 0.0,
        param6: 0.0,
        param7: 0.0,
    })
}
