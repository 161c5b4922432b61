//! The page's commands: JSON into an [`Intent`] (checked: finite, in range), judged by the
//! state machine's guard, sent to the cycle on the MAVLink component's queue, and answered
//! with the cycle's word on it.

use std::time::{Duration, Instant};

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use tokio::sync::mpsc::error::TrySendError;

use super::reports::outcome;
use super::App;
use crate::task::{
    refusal, ControllerKind, Intent, JawAction, OperatingState, Progress, Request, ToolFrame,
};

/// How long the answer waits for the cycle's word on a request (a refusal comes within a
/// cycle or two).
const ANSWER_WITHIN: Duration = Duration::from_millis(300);
/// The longest move the page may ask for, s.
const MAX_DURATION_S: f64 = 600.0;

/// What the jaws are asked, as MAV_CMD_DO_GRIPPER names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Jaws {
    Grab,
    Release,
    Hold,
}

/// The frame of a tool move.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Frame {
    Base,
    WorldNed,
}

/// A command of the page, as `POST /api/command` takes it: `{"command": "enable"}`,
/// `{"command": "jaws", "action": "grab"}`, ... (the variants without fields are empty
/// structs so that an unknown field is refused for them too).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "command", rename_all = "snake_case", deny_unknown_fields)]
pub enum Command {
    Enable {},
    Disable {},
    Hold {},
    Stow {
        #[serde(default)]
        duration_s: Option<f64>,
    },
    Jaws {
        action: Jaws,
    },
    /// Joints from the base outwards, rad (m for a linear one); `null` keeps a joint.
    MoveJoints {
        positions: Vec<Option<f64>>,
        #[serde(default)]
        duration_s: Option<f64>,
    },
    MoveTool {
        frame: Frame,
        position_m: [f64; 3],
        #[serde(default)]
        rpy_rad: Option<[f64; 3]>,
        #[serde(default)]
        duration_s: Option<f64>,
    },
    Contact {
        force_n: f64,
        /// Base frame; normalised here.
        direction: [f64; 3],
        approach_speed_m_s: f64,
        max_travel_m: f64,
    },
    SelectLaw {
        law: ControllerKind,
    },
    ClearFaults {},
    Tare {},
    ProtectiveStop {},
}

/// The answer to a command.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Answer {
    /// `accepted` (a short request taken), `in_progress` (a long one under way; its outcome in
    /// the event feed), `done`, `denied`, `failed` (the cycle's word), `refused` (by the
    /// guard, before the cycle).
    pub result: &'static str,
    /// The reason of a refusal, denial or failure.
    pub reason: String,
    pub ticket: u64,
    /// The arm's state when the command was judged.
    pub state: &'static str,
}

/// Why a command was not sent: the HTTP status and the reason.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejection {
    pub status: u16,
    pub reason: String,
}

impl Rejection {
    fn new(status: u16, reason: impl Into<String>) -> Self {
        Self {
            status,
            reason: reason.into(),
        }
    }
}

fn duration(d: Option<f64>) -> Result<Option<f64>, Rejection> {
    match d {
        Some(v) if !(v.is_finite() && v > 0.0 && v <= MAX_DURATION_S) => Err(Rejection::new(
            400,
            format!("duration_s must be in (0, {MAX_DURATION_S}] s, got {v}"),
        )),
        d => Ok(d),
    }
}

fn finite3(name: &str, v: [f64; 3]) -> Result<Vector3<f64>, Rejection> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(Vector3::from(v))
    } else {
        Err(Rejection::new(400, format!("{name} must be finite")))
    }
}

impl Command {
    /// The intent, checked; `force_max_n` is FORCE_MAX_N.
    pub fn intent(&self, force_max_n: f64) -> Result<Intent, Rejection> {
        Ok(match self {
            Command::Enable {} => Intent::Enable(true),
            Command::Disable {} => Intent::Enable(false),
            Command::Hold {} => Intent::Hold,
            Command::Stow { duration_s } => Intent::Stow {
                duration_s: duration(*duration_s)?,
            },
            Command::Jaws { action } => Intent::Jaws(match action {
                Jaws::Grab => JawAction::Close,
                Jaws::Release => JawAction::Open,
                Jaws::Hold => JawAction::Hold,
            }),
            Command::MoveJoints {
                positions,
                duration_s,
            } => {
                if positions.is_empty() || positions.len() > 6 {
                    return Err(Rejection::new(
                        400,
                        "positions: 1 to 6 joints (null keeps one)",
                    ));
                }
                if positions.iter().flatten().any(|v| !v.is_finite()) {
                    return Err(Rejection::new(
                        400,
                        "positions must be finite (null keeps a joint)",
                    ));
                }
                if positions.iter().all(Option::is_none) {
                    return Err(Rejection::new(400, "no joint position given"));
                }
                let mut p = [None; 6];
                p[..positions.len()].copy_from_slice(positions);
                Intent::MoveJoints {
                    positions: p,
                    duration_s: duration(*duration_s)?,
                }
            }
            Command::MoveTool {
                frame,
                position_m,
                rpy_rad,
                duration_s,
            } => Intent::MoveTool {
                frame: match frame {
                    Frame::Base => ToolFrame::Base,
                    Frame::WorldNed => ToolFrame::WorldNed,
                },
                position_m: finite3("position_m", *position_m)?,
                rpy_rad: rpy_rad.map(|r| finite3("rpy_rad", r)).transpose()?,
                duration_s: duration(*duration_s)?,
            },
            Command::Contact {
                force_n,
                direction,
                approach_speed_m_s,
                max_travel_m,
            } => {
                let dir = finite3("direction", *direction)?;
                let n = dir.norm();
                if n < 1e-6 {
                    return Err(Rejection::new(400, "direction must be a non-zero vector"));
                }
                if !(force_n.is_finite() && *force_n > 0.0 && *force_n <= force_max_n) {
                    return Err(Rejection::new(
                        400,
                        format!(
                            "force_n must be in (0, {force_max_n}] N (FORCE_MAX_N), got {force_n}"
                        ),
                    ));
                }
                if !(approach_speed_m_s.is_finite()
                    && (0.0..=0.5).contains(approach_speed_m_s)
                    && *approach_speed_m_s > 0.0)
                {
                    return Err(Rejection::new(
                        400,
                        "approach_speed_m_s must be in (0, 0.5] m/s",
                    ));
                }
                if !(max_travel_m.is_finite() && *max_travel_m > 0.0 && *max_travel_m <= 2.0) {
                    return Err(Rejection::new(400, "max_travel_m must be in (0, 2] m"));
                }
                Intent::Contact {
                    direction: dir / n,
                    force_n: *force_n,
                    approach_speed_m_s: *approach_speed_m_s,
                    max_travel_m: *max_travel_m,
                }
            }
            Command::SelectLaw { law } => Intent::SelectController(*law),
            Command::ClearFaults {} => Intent::ClearFaults,
            Command::Tare {} => Intent::Tare,
            Command::ProtectiveStop {} => Intent::ProtectiveStop,
        })
    }
}

/// A token bucket: `rate` commands a second, as many in a burst.
#[derive(Debug)]
pub struct Bucket {
    rate: f64,
    tokens: f64,
    last: Option<Instant>,
}

impl Bucket {
    pub fn new(rate: f64) -> Self {
        Self {
            rate,
            tokens: rate.max(1.0),
            last: None,
        }
    }

    /// Whether a command may be taken at `now`.
    pub fn take(&mut self, now: Instant) -> bool {
        if let Some(last) = self.last {
            let dt = now.saturating_duration_since(last).as_secs_f64();
            self.tokens = (self.tokens + dt * self.rate).min(self.rate.max(1.0));
        }
        self.last = Some(now);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

impl App {
    /// Judge `cmd` from `source` and send it to the cycle; the cycle's word on it.
    pub(crate) async fn command(&self, cmd: &Command, source: &str) -> Result<Answer, Rejection> {
        let stop = matches!(cmd, Command::ProtectiveStop {});
        if !self.cfg.control {
            log::info!("web command from {source} refused (read-only): {cmd:?}");
            return Err(Rejection::new(
                403,
                "the page is read-only ([web] control = false)",
            ));
        }
        // a protective stop is always taken
        let allowed = stop
            || self
                .bucket
                .lock()
                .map(|mut b| b.take(Instant::now()))
                .unwrap_or(false);
        if !allowed {
            return Err(Rejection::new(
                429,
                format!(
                    "too many commands (at most {} a second)",
                    self.cfg.max_commands_per_s
                ),
            ));
        }
        let force_max_n = f64::from(self.side.params.borrow().get("FORCE_MAX_N"));
        let intent = cmd.intent(force_max_n)?;
        let state = self.side.telemetry.borrow().state;
        let ticket = self
            .next_ticket
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        log::info!("web command from {source}: {intent:?} (ticket {ticket}, arm {state})");
        if let Some(why) = self.why_forbidden(&intent, state) {
            log::info!("web command refused: {why}");
            self.side.reports.push(ticket, "refused", why.clone());
            return Ok(Answer {
                result: "refused",
                reason: why,
                ticket,
                state: state.as_str(),
            });
        }
        let long = intent.is_long();
        let mut news = self.side.reports.watch(ticket);
        match self.side.requests.try_send(Request {
            ticket,
            intent,
            received: None,
        }) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => {
                return Err(Rejection::new(503, "the controller is busy (queue full)"))
            }
            Err(TrySendError::Closed(_)) => {
                return Err(Rejection::new(503, "the controller is not running"))
            }
        }
        let deadline = tokio::time::Instant::now() + ANSWER_WITHIN;
        let mut result = if long { "in_progress" } else { "accepted" };
        let mut reason = String::new();
        while let Ok(Some(p)) = tokio::time::timeout_at(deadline, news.recv()).await {
            match p {
                Progress::InProgress(_) | Progress::Note(_) => continue,
                p => {
                    (result, reason) = outcome(&p);
                    break;
                }
            }
        }
        if result == "accepted" {
            // a long request's IN_PROGRESS is in the feed already
            self.side.reports.push(ticket, result, String::new());
        }
        Ok(Answer {
            result,
            reason,
            ticket,
            state: state.as_str(),
        })
    }

    /// The guard's refusal, with the bus's trouble when the controller is still starting.
    fn why_forbidden(&self, intent: &Intent, state: OperatingState) -> Option<String> {
        let why = refusal(intent, state)?;
        match (state, self.side.bus.borrow().as_deref()) {
            (OperatingState::Init, Some(bus)) => Some(format!("the arm is not reachable ({bus})")),
            _ => Some(why.to_string()),
        }
    }
}
