//! Streamed setpoints (MANIPULATOR_SETPOINT, _JOINT_SETPOINT, _FORCE_SETPOINT) and the
//! pilot's joystick (MANUAL_CONTROL) to intents: no COMMAND_ACK (they are not commands), a
//! setpoint that does not parse or is not allowed now counted as rejected; teleoperation
//! stopped when the pilot or the ground station goes silent.

use std::time::{Duration, Instant};

use nalgebra::Vector3;

use super::{Component, Dest};
use crate::link::dialect::{self as d, MavMessage};
use crate::task::{Client, Intent, Request};

impl Component {
    /// A setpoint message to (`ts`, `tc`) from `requester` (system, component), to its intent
    /// and on to the runtime; dropped and counted when it is not ours (see
    /// [`Component::admit_stream`]) or its sender has not control of the arm.
    pub(super) fn on_setpoint(&mut self, m: &MavMessage, requester: (u8, u8), now: Instant) {
        let (ts, tc, intent) = match m {
            MavMessage::MANIPULATOR_SETPOINT(sp) => {
                (sp.target_system, sp.target_component, setpoint_intent(sp))
            }
            MavMessage::MANIPULATOR_JOINT_SETPOINT(js) => (
                js.target_system,
                js.target_component,
                joint_setpoint_intent(js),
            ),
            MavMessage::MANIPULATOR_FORCE_SETPOINT(fs) => {
                let limit = f64::from(self.params.get("FORCE_MAX_N"));
                (
                    fs.target_system,
                    fs.target_component,
                    force_intent(fs, limit),
                )
            }
            _ => return,
        };
        if self.admit_stream(ts, tc, requester.0) {
            self.stream_or_count(intent, Client::mavlink(requester), now);
        }
    }

    /// A parsed setpoint streamed on, or counted as rejected if it did not parse.
    fn stream_or_count(&mut self, intent: Option<Intent>, who: Client, now: Instant) {
        match intent {
            Some(i) => self.stream_intent(i, who, now),
            None => self.counters.setpoints_rejected += 1,
        }
    }

    /// A streamed setpoint from `who` to the runtime: dropped (and counted) when another
    /// client has control, the arm is not enabled or the queue is full; no COMMAND_ACK (it is
    /// not a command).
    fn stream_intent(&mut self, intent: Intent, who: Client, now: Instant) {
        let state = self.state(now);
        if self.why_not_owner(who, &intent).is_some() {
            self.counters.setpoints_rejected += 1;
            return;
        }
        if self.why_forbidden(&intent, state).is_some() || self.admit(who, &intent, now).is_err() {
            self.counters.setpoints_rejected += 1;
            return;
        }
        let ticket = self.take_ticket();
        if self
            .side
            .requests
            .try_send(Request {
                ticket,
                intent,
                received: Some(now),
            })
            .is_err()
        {
            self.counters.setpoints_rejected += 1;
        }
    }

    /// MANUAL_CONTROL from `requester`: the pilot is heard; while teleoperation is on, the
    /// owner's sticks drive the tool (another's are counted and dropped).
    pub(super) fn on_manual_control(
        &mut self,
        mc: &d::MANUAL_CONTROL_DATA,
        requester: (u8, u8),
        now: Instant,
    ) {
        if mc.target != self.cfg.system_id {
            self.counters.not_for_us += 1;
            return;
        }
        if !self.allowed(requester.0) {
            self.counters.not_allowed += 1;
            return;
        }
        let who = Client::mavlink(requester);
        self.ownership.pilot_heard(who, now);
        let teleop_velocity = Intent::TeleopVelocity {
            v_vehicle_m_s: Vector3::zeros(),
        };
        if self.ownership.check(who, &teleop_velocity).is_err() {
            if self.teleop {
                self.counters.not_owner += 1;
            }
            return;
        }
        self.last_pilot_input = Some(now);
        if !self.teleop {
            return;
        }
        let db = f64::from(self.params.get("TELEOP_DEADBAND"));
        let scale = f64::from(self.params.get("TELEOP_SCALE"));
        let v = Vector3::new(
            stick(f64::from(mc.x) / 1000.0, db),
            stick(f64::from(mc.y) / 1000.0, db),
            // ArduSub's joystick: z (throttle) in 0..1000, 500 = neutral, up = lower z.
            -stick((f64::from(mc.z) - 500.0) / 500.0, db),
        ) * scale;
        let req = Request {
            ticket: 0,
            intent: Intent::TeleopVelocity { v_vehicle_m_s: v },
            received: None,
        };
        // A full queue drops this sample: the next one follows within 50 ms.
        let _ = self.side.requests.try_send(req);
    }

    /// Teleoperation stops (hold) when the pilot's input or the ground station's heartbeat
    /// is lost for TELEOP_TIMEOUT_S, or when the arm is no longer enabled.
    pub(super) fn teleop_watchdog(&mut self, now: Instant) {
        if !self.teleop {
            return;
        }
        let limit = Duration::from_secs_f64(f64::from(self.params.get("TELEOP_TIMEOUT_S")));
        let lost = |t: Option<Instant>| t.is_none_or(|t| now.saturating_duration_since(t) > limit);
        let input_lost = lost(self.last_pilot_input);
        let gcs_lost = self.last_gcs_heartbeat.is_some() && lost(self.last_gcs_heartbeat);
        if input_lost || gcs_lost {
            self.teleop = false;
            let ticket = self.take_ticket();
            let _ = self.side.requests.try_send(Request {
                ticket,
                intent: Intent::Hold,
                received: None,
            });
            let why = if input_lost {
                "teleoperation stopped, holding: pilot input lost"
            } else {
                "teleoperation stopped, holding: ground station lost"
            };
            log::warn!("{why}");
            self.warn(why, Dest::All, now);
        } else if !self.side.telemetry.borrow().state.enabled() {
            self.teleop = false;
        }
    }
}

fn vec3(a: f32, b: f32, c: f32) -> Option<Vector3<f64>> {
    let v = Vector3::new(a, b, c).cast::<f64>();
    v.iter().all(|x| x.is_finite()).then_some(v)
}

/// MANIPULATOR_SETPOINT to an intent; `None` if a field it uses is not finite.
pub fn setpoint_intent(sp: &d::MANIPULATOR_SETPOINT_DATA) -> Option<Intent> {
    use d::ManipulatorSetpointTypeMask as M;
    let m = sp.type_mask;
    let position_m = if m.contains(M::MANIPULATOR_SETPOINT_TYPE_MASK_POSITION_IGNORE) {
        None
    } else {
        Some(vec3(sp.x, sp.y, sp.z)?)
    };
    let q_frame_tool = if m.contains(M::MANIPULATOR_SETPOINT_TYPE_MASK_ORIENTATION_IGNORE) {
        None
    } else {
        let q = sp.q.map(f64::from);
        let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        if !(n.is_finite() && n > 1e-6) {
            return None;
        }
        Some(q.map(|x| x / n))
    };
    let velocity_m_s = if m.contains(M::MANIPULATOR_SETPOINT_TYPE_MASK_LINEAR_VELOCITY_IGNORE) {
        None
    } else {
        Some(vec3(sp.vx, sp.vy, sp.vz)?)
    };
    let angular_velocity_rad_s =
        if m.contains(M::MANIPULATOR_SETPOINT_TYPE_MASK_ANGULAR_VELOCITY_IGNORE) {
            None
        } else {
            Some(vec3(sp.wx, sp.wy, sp.wz)?)
        };
    let force_normal_n = if m.contains(M::MANIPULATOR_SETPOINT_TYPE_MASK_FORCE_IGNORE) {
        None
    } else if sp.force_normal.is_finite() {
        Some(f64::from(sp.force_normal))
    } else {
        return None;
    };
    Some(Intent::ToolSetpoint {
        frame: sp.frame as u8,
        position_m,
        q_frame_tool,
        velocity_m_s,
        angular_velocity_rad_s,
        force_normal_n,
    })
}

/// The longest a streamed joint setpoint may stand (MANIPULATOR_JOINT_SETPOINT.timeout_ms).
pub const JOINT_SETPOINT_MAX_TIMEOUT_MS: u16 = 5000;

/// MANIPULATOR_JOINT_SETPOINT to an intent; `None` if a target is infinite, a velocity
/// infinite, or the timeout above [`JOINT_SETPOINT_MAX_TIMEOUT_MS`].
pub fn joint_setpoint_intent(js: &d::MANIPULATOR_JOINT_SETPOINT_DATA) -> Option<Intent> {
    let mut positions = [None; crate::joints::MAX_JOINTS];
    let mut velocities = [0.0; crate::joints::MAX_JOINTS];
    for k in 0..crate::joints::MAX_JOINTS {
        let p = f64::from(js.position[k]);
        if p.is_infinite() {
            return None;
        }
        positions[k] = p.is_finite().then_some(p);
        let v = f64::from(js.velocity[k]);
        if v.is_infinite() {
            return None;
        }
        velocities[k] = if v.is_nan() { 0.0 } else { v };
    }
    if positions.iter().all(Option::is_none) || js.timeout_ms > JOINT_SETPOINT_MAX_TIMEOUT_MS {
        return None;
    }
    let timeout_s = match js.timeout_ms {
        0 => 0.5,
        ms => f64::from(ms) * 1e-3,
    };
    Some(Intent::JointSetpoint {
        positions,
        velocities,
        timeout_s,
    })
}

/// MANIPULATOR_FORCE_SETPOINT to an intent; `None` if not finite or above `limit_n`.
pub fn force_intent(fs: &d::MANIPULATOR_FORCE_SETPOINT_DATA, limit_n: f64) -> Option<Intent> {
    let force_n = vec3(fs.force[0], fs.force[1], fs.force[2])?;
    let torque_nm = vec3(fs.torque[0], fs.torque[1], fs.torque[2])?;
    if force_n.norm() > limit_n || !fs.approach_speed.is_finite() || fs.approach_speed < 0.0 {
        return None;
    }
    let max = f64::from(fs.max_force);
    if !max.is_finite() || max < 0.0 {
        return None;
    }
    Some(Intent::ForceSetpoint {
        frame: fs.frame as u8,
        force_n,
        torque_nm,
        approach_speed_m_s: (fs.approach_speed > 0.0).then_some(f64::from(fs.approach_speed)),
        max_force_n: (max > 0.0).then_some(max.min(limit_n)),
    })
}

/// One joystick axis (-1..1) through the dead band, rescaled so that the output starts at 0 at
/// the band's edge and reaches 1 at full deflection.
pub fn stick(a: f64, deadband: f64) -> f64 {
    let a = a.clamp(-1.0, 1.0);
    if a.abs() <= deadband || deadband >= 1.0 {
        0.0
    } else {
        a.signum() * (a.abs() - deadband) / (1.0 - deadband)
    }
}
