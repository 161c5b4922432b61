//! Arm actions that no command of ours carries: the autopilot's servo outputs
//! (SERVO_OUTPUT_RAW, as ArduSub's joystick buttons drive them) and the params of
//! MAV_CMD_DO_SET_ACTUATOR, each mapped by the configuration to an [`OutputAction`].

use std::time::Instant;

use super::{Component, Dest, OutputAction, OutputLevel};
use crate::link::dialect::{self as d};
use crate::task::{Client, Intent, Request};

impl Component {
    /// SERVO_OUTPUT_RAW from the autopilot: port 0 carries servos 1-16 (ArduSub sends one
    /// message for all).
    pub(super) fn on_servo_output_raw(&mut self, o: &d::SERVO_OUTPUT_RAW_DATA, now: Instant) {
        let pwm = [
            o.servo1_raw,
            o.servo2_raw,
            o.servo3_raw,
            o.servo4_raw,
            o.servo5_raw,
            o.servo6_raw,
            o.servo7_raw,
            o.servo8_raw,
            o.servo9_raw,
            o.servo10_raw,
            o.servo11_raw,
            o.servo12_raw,
            o.servo13_raw,
            o.servo14_raw,
            o.servo15_raw,
            o.servo16_raw,
        ];
        if o.port == 0 {
            self.on_servo_outputs(&pwm, now);
        }
    }

    /// A request that no command carries (an autopilot output's action) from `who`: judged
    /// by the arm's owner (`None`: not, as for the parameters' effects, open to all) and in
    /// the current state, sent to the runtime, a refusal said in a STATUSTEXT. True if sent.
    pub(super) fn submit_action(
        &mut self,
        what: &str,
        who: Option<Client>,
        intent: Intent,
        now: Instant,
    ) -> bool {
        let state = self.state(now);
        let why = match who
            .and_then(|w| self.why_not_owner(w, &intent))
            .or_else(|| self.why_forbidden(&intent, state))
            .or_else(|| who.and_then(|w| self.admit(w, &intent, now).err()))
        {
            Some(why) => why,
            None => {
                let ticket = self.take_ticket();
                match self.side.requests.try_send(Request {
                    ticket,
                    intent,
                    received: None,
                }) {
                    Ok(()) => {
                        log::info!("{what}");
                        return true;
                    }
                    Err(_) => "the controller is busy or not running".to_owned(),
                }
            }
        };
        let msg = format!("{what}: {why}");
        log::info!("refused: {msg}");
        self.warn(&msg, Dest::All, now);
        false
    }

    /// Who pressed the autopilot's button that moved a servo output: the pilot (whose
    /// MANUAL_CONTROL carries the buttons to the autopilot) if heard, else the autopilot.
    fn button_presser(&self) -> Client {
        self.ownership
            .pilot()
            .or(self.cfg.autopilot.map(Client::mavlink))
            .unwrap_or(Client::mavlink((self.cfg.system_id, 1)))
    }

    /// The autopilot's servo outputs: an action on each configured channel that changed level.
    fn on_servo_outputs(&mut self, pwm: &[u16; 16], now: Instant) {
        for k in 0..self.cfg.servo_actions.len() {
            let (channel, action) = self.cfg.servo_actions[k];
            let Some(i) = (channel as usize).checked_sub(1).filter(|i| *i < 16) else {
                continue;
            };
            let level = OutputLevel::of_pwm(pwm[i]);
            let before = self.servo_levels[i].replace(level);
            // the first reading only sets the level: an output already high at start-up is
            // not a button press
            if before.is_none() || before == Some(level) {
                continue;
            }
            if let Some(intent) = action.intent(level) {
                let what = format!("servo {channel} ({}, {} µs)", action.as_str(), pwm[i]);
                let who = self.button_presser();
                self.submit_action(&what, Some(who), intent, now);
            }
        }
    }

    /// DO_SET_ACTUATOR's params 1-6 (`p`) as the configured actions they trigger, in order:
    /// the param's index, its action and the request it makes.
    pub(super) fn actuator_intents(&self, p: &[f32]) -> Vec<(usize, OutputAction, Intent)> {
        let mut triggered = Vec::new();
        for (k, v) in p.iter().take(6).enumerate() {
            let Some(action) = self.cfg.actuator_actions[k] else {
                continue;
            };
            if let Some(intent) = v
                .is_finite()
                .then(|| action.intent(OutputLevel::of_actuator(*v)))
                .flatten()
            {
                triggered.push((k, action, intent));
            }
        }
        triggered
    }
}
