//! The jaws as a tool: a grip at a limited current, and the grasp it makes or loses.
//!
//! [`Gripper`] turns the operator's [`JawAction`]s into the jaw's command, cycle by cycle:
//! RELEASE drives the jaws to the open end of their travel, GRAB squeezes them shut with the
//! grip current (a current command, which the jaw's limits clamp like every joint's), HOLD
//! keeps the present opening (squeezing with the grip current while it holds something), a
//! toggle grabs or releases, and "open, wait, close" runs those three steps with progress.
//!
//! [`GraspDetector`] watches the jaw's reading while the jaws squeeze: a **grasp** is the jaws
//! stalled before they are closed (speed near zero, the current at the grip current, the
//! opening above the closed end, for `stall_time_s`), the opening then being the object's
//! width; a **loss** is a held grasp that closes further (the object slipped out) or whose
//! current drops (the squeeze is gone). Both are pure functions of the readings and the time
//! given, so they are tested on synthetic series.

use crate::joints::JointCommand;

use super::intent::JawAction;

/// The jaws' travel and how a grasp is judged.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripConfig {
    /// The jaws' position closed and open, m (`[jaw] position_min_m`, `position_max_m`).
    pub closed_m: f64,
    pub open_m: f64,
    /// The current the jaws squeeze with, A (a magnitude; GRIP_CURRENT_A).
    pub grip_current_a: f64,
    /// The jaw's current limit, A (`[jaw] current_max_a`): the grip current is held below it.
    pub current_max_a: f64,
    /// Slower than this the jaws are stalled, m/s.
    pub stall_speed_m_s: f64,
    /// How long a stall lasts before it is a grasp (or the jaws closed empty), s (GRIP_STALL_S).
    pub stall_time_s: f64,
    /// An opening at most this far from the closed end is closed, m.
    pub closed_margin_m: f64,
    /// The squeezing current reads at least this fraction of the grip current at a grasp.
    pub current_fraction: f64,
    /// A held grasp that closes further than this is lost, m.
    pub loss_travel_m: f64,
    /// A held grasp whose current stays below half the grasp's for this long is lost, s.
    pub loss_time_s: f64,
    /// "Open, wait, close" waits at most this long for the jaws to open, s.
    pub open_timeout_s: f64,
}

impl GripConfig {
    /// The jaws from `closed_m` to `open_m`, squeezing with `grip_current_a` (held within
    /// `current_max_a`), opening at `velocity_max_m_s`; the judging defaults.
    pub fn new(
        closed_m: f64,
        open_m: f64,
        grip_current_a: f64,
        current_max_a: f64,
        velocity_max_m_s: f64,
    ) -> Self {
        let travel = (open_m - closed_m).abs();
        let open_timeout_s = if velocity_max_m_s > 0.0 {
            2.0 * travel / velocity_max_m_s + 1.0
        } else {
            10.0
        };
        Self {
            closed_m,
            open_m,
            grip_current_a: grip_current_a.abs().min(current_max_a.abs()),
            current_max_a: current_max_a.abs(),
            stall_speed_m_s: 1.0e-3,
            stall_time_s: 0.05,
            closed_margin_m: 0.5e-3,
            current_fraction: 0.7,
            loss_travel_m: 1.0e-3,
            loss_time_s: 0.05,
            open_timeout_s,
        }
    }

    /// How far the jaws are open at `position_m` (0 closed), m.
    pub fn opening_m(&self, position_m: f64) -> f64 {
        (position_m - self.closed_m) * (self.open_m - self.closed_m).signum()
    }

    /// The squeezing part of a jaw current (positive when it closes the jaws), A.
    pub fn squeeze_a(&self, current_a: f64) -> f64 {
        current_a * (self.closed_m - self.open_m).signum()
    }

    /// The jaw's current command that squeezes with the grip current.
    pub fn squeeze_command(&self) -> JointCommand {
        JointCommand::Current(self.grip_current_a * (self.closed_m - self.open_m).signum())
    }
}

/// What the jaw's device reports in a cycle (joint units: m, m/s, A).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JawReading {
    pub position_m: f64,
    pub velocity_m_s: f64,
    pub current_a: f64,
}

/// Why a held grasp was judged lost.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LossCause {
    /// The jaws closed further than the grasp's width: the object slipped out.
    ClosedFurther,
    /// The squeezing current dropped.
    CurrentDropped,
}

impl LossCause {
    pub fn as_str(self) -> &'static str {
        match self {
            LossCause::ClosedFurther => "the jaws closed further",
            LossCause::CurrentDropped => "the grip current dropped",
        }
    }
}

/// What the detector saw this cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GraspEvent {
    /// The jaws stalled on an object this wide, m.
    Grasped { width_m: f64 },
    /// The jaws closed on nothing.
    ClosedEmpty,
    /// The grasp of an object `width_m` wide was lost.
    Lost { width_m: f64, cause: LossCause },
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Watch {
    /// Not squeezing: nothing to judge.
    Idle,
    /// Squeezing; stalled since, with the opening then.
    Closing {
        stall_since: Option<f64>,
    },
    Held {
        width_m: f64,
        current_a: f64,
        low_since: Option<f64>,
    },
    Empty,
}

/// Grasp and loss detection on the jaw's readings (see the module's doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspDetector {
    cfg: GripConfig,
    watch: Watch,
}

impl GraspDetector {
    pub fn new(cfg: GripConfig) -> Self {
        Self {
            cfg,
            watch: Watch::Idle,
        }
    }

    pub fn config(&self) -> &GripConfig {
        &self.cfg
    }

    /// The grip current from now on, A (held within the jaw's current limit).
    pub fn set_grip_current(&mut self, a: f64) {
        if a.is_finite() && a > 0.0 {
            self.cfg.grip_current_a = a.min(self.cfg.current_max_a);
        }
    }

    /// The jaws were told to squeeze: watch for a stall (a grasp held goes on being watched).
    pub fn squeezing(&mut self) {
        if !matches!(self.watch, Watch::Held { .. } | Watch::Closing { .. }) {
            self.watch = Watch::Closing { stall_since: None };
        }
    }

    /// The jaws were told to open: nothing is held, nothing to watch.
    pub fn released(&mut self) {
        self.watch = Watch::Idle;
    }

    /// The width of the object held, m, while a grasp is held.
    pub fn held_width_m(&self) -> Option<f64> {
        match self.watch {
            Watch::Held { width_m, .. } => Some(width_m),
            _ => None,
        }
    }

    /// The jaws closed on nothing (and were not told otherwise since).
    pub fn closed_empty(&self) -> bool {
        self.watch == Watch::Empty
    }

    /// One reading at `t_s`: what changed, if anything.
    pub fn update(&mut self, r: &JawReading, t_s: f64) -> Option<GraspEvent> {
        let c = self.cfg;
        let opening = c.opening_m(r.position_m);
        let squeeze = c.squeeze_a(r.current_a);
        match self.watch {
            Watch::Idle | Watch::Empty => None,
            Watch::Closing { stall_since } => {
                let still = r.velocity_m_s.abs() < c.stall_speed_m_s;
                let closed = opening <= c.closed_margin_m;
                let pressing = squeeze >= c.current_fraction * c.grip_current_a;
                if !(still && (closed || pressing)) {
                    self.watch = Watch::Closing { stall_since: None };
                    return None;
                }
                let since = stall_since.unwrap_or(t_s);
                self.watch = Watch::Closing {
                    stall_since: Some(since),
                };
                if t_s - since < c.stall_time_s {
                    return None;
                }
                if closed {
                    self.watch = Watch::Empty;
                    Some(GraspEvent::ClosedEmpty)
                } else {
                    self.watch = Watch::Held {
                        width_m: opening,
                        current_a: squeeze,
                        low_since: None,
                    };
                    Some(GraspEvent::Grasped { width_m: opening })
                }
            }
            Watch::Held {
                width_m,
                current_a,
                low_since,
            } => {
                let lost = |cause| Some(GraspEvent::Lost { width_m, cause });
                if opening < width_m - c.loss_travel_m {
                    self.watch = Watch::Closing { stall_since: None };
                    return lost(LossCause::ClosedFurther);
                }
                if squeeze >= 0.5 * current_a {
                    self.watch = Watch::Held {
                        width_m,
                        current_a,
                        low_since: None,
                    };
                    return None;
                }
                let since = low_since.unwrap_or(t_s);
                if t_s - since >= c.loss_time_s {
                    self.watch = Watch::Closing { stall_since: None };
                    return lost(LossCause::CurrentDropped);
                }
                self.watch = Watch::Held {
                    width_m,
                    current_a,
                    low_since: Some(since),
                };
                None
            }
        }
    }
}

/// How an "open, wait, close" sequence is getting on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SequenceNews {
    /// Percent done: 0 opening, 33 waiting, 67 closing.
    Progress(u8),
    /// The jaws closed: on an object (its width, m) or on nothing.
    Done { width_m: Option<f64> },
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Stage {
    Opening { since: f64 },
    Waiting { until: f64 },
    Closing,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Goal {
    /// Not commanded since the start: the jaws are left as they are.
    Untouched,
    Open,
    Squeeze,
    /// At the closed end with nothing between them: held there by position.
    ClosedHere,
    /// Still where they are (nothing held).
    Still,
    Sequence {
        wait_s: f64,
        stage: Stage,
    },
}

/// What the gripper says after a cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripperOutput {
    pub command: JointCommand,
    pub event: Option<GraspEvent>,
    pub sequence: Option<SequenceNews>,
}

/// The jaws' actions and the grasp detector (see the module's doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gripper {
    detector: GraspDetector,
    goal: Goal,
    /// A sequence's start is reported once, in the next update.
    sequence_started: bool,
    last_t: f64,
}

impl Gripper {
    pub fn new(cfg: GripConfig) -> Self {
        Self {
            detector: GraspDetector::new(cfg),
            goal: Goal::Untouched,
            sequence_started: false,
            last_t: 0.0,
        }
    }

    pub fn detector(&self) -> &GraspDetector {
        &self.detector
    }

    pub fn set_grip_current(&mut self, a: f64) {
        self.detector.set_grip_current(a);
    }

    /// A sequence is running (a new action ends it).
    pub fn in_sequence(&self) -> bool {
        matches!(self.goal, Goal::Sequence { .. })
    }

    /// Take `action` (a sequence in progress ends: the caller reports it).
    pub fn act(&mut self, action: JawAction) {
        let squeezing = matches!(self.goal, Goal::Squeeze | Goal::ClosedHere)
            || self.detector.held_width_m().is_some();
        let action = match action {
            JawAction::Toggle if squeezing => JawAction::Open,
            JawAction::Toggle => JawAction::Close,
            a => a,
        };
        self.sequence_started = false;
        match action {
            JawAction::Open => {
                self.detector.released();
                self.goal = Goal::Open;
            }
            JawAction::Close => {
                self.detector.squeezing();
                self.goal = Goal::Squeeze;
            }
            JawAction::Hold if self.detector.held_width_m().is_some() => {
                self.goal = Goal::Squeeze;
            }
            JawAction::Hold => {
                self.detector.released();
                self.goal = Goal::Still;
            }
            JawAction::OpenWaitClose { wait_ms } => {
                self.detector.released();
                self.sequence_started = true;
                self.goal = Goal::Sequence {
                    wait_s: f64::from(wait_ms) * 1e-3,
                    stage: Stage::Opening { since: self.last_t },
                };
            }
            // resolved above
            JawAction::Toggle => {}
        }
    }

    /// One cycle at `t_s` with the jaw's reading (none when it is stale): the command, and
    /// what the detector and the sequence say.
    pub fn update(&mut self, reading: Option<&JawReading>, t_s: f64) -> GripperOutput {
        self.last_t = t_s;
        let event = reading.and_then(|r| self.detector.update(r, t_s));
        let mut sequence =
            std::mem::take(&mut self.sequence_started).then_some(SequenceNews::Progress(0));
        if let Goal::Sequence { wait_s, stage } = self.goal {
            if let Some(news) = self.sequence_step(wait_s, stage, reading, event, t_s) {
                sequence = Some(news);
            }
        }
        if event == Some(GraspEvent::ClosedEmpty) && self.goal == Goal::Squeeze {
            self.goal = Goal::ClosedHere;
        }
        let c = self.detector.config();
        let command = match self.goal {
            Goal::Untouched => JointCommand::None,
            Goal::Open => JointCommand::Position(c.open_m),
            Goal::Squeeze => c.squeeze_command(),
            Goal::ClosedHere => JointCommand::Position(c.closed_m),
            Goal::Still => JointCommand::Velocity(0.0),
            Goal::Sequence { stage, .. } => match stage {
                Stage::Opening { .. } | Stage::Waiting { .. } => JointCommand::Position(c.open_m),
                Stage::Closing => c.squeeze_command(),
            },
        };
        GripperOutput {
            command,
            event,
            sequence,
        }
    }

    /// The sequence's next stage, and its news.
    fn sequence_step(
        &mut self,
        wait_s: f64,
        stage: Stage,
        reading: Option<&JawReading>,
        event: Option<GraspEvent>,
        t_s: f64,
    ) -> Option<SequenceNews> {
        let c = *self.detector.config();
        let next = match stage {
            Stage::Opening { since } => {
                let opened = reading.is_some_and(|r| {
                    c.opening_m(r.position_m) >= c.opening_m(c.open_m) - c.closed_margin_m
                });
                (opened || t_s - since >= c.open_timeout_s).then_some(Stage::Waiting {
                    until: t_s + wait_s,
                })
            }
            Stage::Waiting { until } => (t_s >= until).then_some(Stage::Closing),
            Stage::Closing => {
                let done = match event {
                    Some(GraspEvent::Grasped { width_m }) => Some(Some(width_m)),
                    Some(GraspEvent::ClosedEmpty) => Some(None),
                    _ => None,
                };
                if let Some(width_m) = done {
                    self.goal = if width_m.is_some() {
                        Goal::Squeeze
                    } else {
                        Goal::ClosedHere
                    };
                    return Some(SequenceNews::Done { width_m });
                }
                None
            }
        }?;
        self.goal = Goal::Sequence {
            wait_s,
            stage: next,
        };
        Some(match next {
            Stage::Waiting { .. } => SequenceNews::Progress(33),
            Stage::Closing => {
                self.detector.squeezing();
                SequenceNews::Progress(67)
            }
            Stage::Opening { .. } => SequenceNews::Progress(0),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.005;

    fn cfg() -> GripConfig {
        // the Alpha 5's jaws: 0-15 mm, 0.4 A at most, a 0.2 A grip
        GripConfig::new(0.0, 0.015, 0.2, 0.4, 0.003)
    }

    /// Jaws closing at 20 mm/s from `from` until they stall at `stop` (an object, or the
    /// closed end), the current at the grip current throughout.
    fn closing_series(from: f64, stop: f64, cycles: usize) -> Vec<JawReading> {
        let mut x = from;
        (0..cycles)
            .map(|_| {
                let v = if x > stop { -0.02 } else { 0.0 };
                x = (x + v * DT).max(stop);
                JawReading {
                    position_m: x,
                    velocity_m_s: v,
                    current_a: -0.2,
                }
            })
            .collect()
    }

    /// The events of a series fed from t = 0, with their times.
    fn events(det: &mut GraspDetector, series: &[JawReading]) -> Vec<(f64, GraspEvent)> {
        series
            .iter()
            .enumerate()
            .filter_map(|(k, r)| det.update(r, k as f64 * DT).map(|e| (k as f64 * DT, e)))
            .collect()
    }

    #[test]
    fn a_stall_on_an_object_is_a_grasp_of_its_width_within_the_stall_time() {
        let mut det = GraspDetector::new(cfg());
        det.squeezing();
        // from open to a 6 mm object: 0.45 s of travel, then stalled
        let series = closing_series(0.015, 0.006, 200);
        let ev = events(&mut det, &series);
        assert_eq!(ev.len(), 1, "{ev:?}");
        let (t, e) = ev[0];
        let GraspEvent::Grasped { width_m } = e else {
            panic!("{e:?}")
        };
        assert!((width_m - 0.006).abs() < 1e-9);
        let stall_t = 0.45;
        assert!(t >= stall_t + 0.04 && t <= stall_t + 0.1, "at {t}");
        assert_eq!(det.held_width_m(), Some(width_m));
    }

    #[test]
    fn closing_on_nothing_is_no_grasp() {
        let mut det = GraspDetector::new(cfg());
        det.squeezing();
        let ev = events(&mut det, &closing_series(0.015, 0.0, 300));
        assert_eq!(ev.len(), 1, "{ev:?}");
        assert_eq!(ev[0].1, GraspEvent::ClosedEmpty);
        assert!(det.closed_empty());
        assert_eq!(det.held_width_m(), None);
    }

    #[test]
    fn a_slow_close_or_a_weak_current_is_no_grasp() {
        // moving at 2 mm/s (above the stall speed) never stalls
        let mut det = GraspDetector::new(cfg());
        det.squeezing();
        let slow: Vec<_> = (0..100)
            .map(|k| JawReading {
                position_m: 0.012 - 0.002 * k as f64 * DT,
                velocity_m_s: -0.002,
                current_a: -0.2,
            })
            .collect();
        assert!(events(&mut det, &slow).is_empty());
        // still but not squeezing (the current at a tenth of the grip): not a grasp
        let weak = vec![
            JawReading {
                position_m: 0.01,
                velocity_m_s: 0.0,
                current_a: -0.02,
            };
            100
        ];
        assert!(events(&mut det, &weak).is_empty());
        // and while not told to squeeze, nothing is judged
        let mut idle = GraspDetector::new(cfg());
        assert!(events(&mut idle, &closing_series(0.015, 0.006, 200)).is_empty());
    }

    #[test]
    fn a_held_grasp_that_closes_further_is_lost_and_a_current_drop_too() {
        let mut det = GraspDetector::new(cfg());
        det.squeezing();
        let mut series = closing_series(0.015, 0.006, 150);
        // the object slips out: the jaws close on to the closed end
        series.extend(closing_series(0.006, 0.0, 100));
        let ev = events(&mut det, &series);
        assert!(matches!(ev[0].1, GraspEvent::Grasped { .. }), "{ev:?}");
        let (t_lost, lost) = ev[1];
        assert_eq!(
            lost,
            GraspEvent::Lost {
                width_m: ev[0].1.width(),
                cause: LossCause::ClosedFurther
            }
        );
        // 1 mm of closing at 20 mm/s after the slip began at 0.75 s
        assert!(t_lost > 0.75 && t_lost < 0.75 + 0.06, "at {t_lost}");
        // then the empty close
        assert_eq!(ev[2].1, GraspEvent::ClosedEmpty);

        let mut det = GraspDetector::new(cfg());
        det.squeezing();
        let mut series = closing_series(0.015, 0.006, 150);
        series.extend(std::iter::repeat_n(
            JawReading {
                position_m: 0.006,
                velocity_m_s: 0.0,
                current_a: -0.01,
            },
            40,
        ));
        let ev = events(&mut det, &series);
        assert!(matches!(
            ev[1].1,
            GraspEvent::Lost {
                cause: LossCause::CurrentDropped,
                ..
            }
        ));
    }

    #[test]
    fn releasing_a_grasp_is_no_loss() {
        let mut det = GraspDetector::new(cfg());
        det.squeezing();
        assert_eq!(
            events(&mut det, &closing_series(0.015, 0.006, 150)).len(),
            1
        );
        det.released();
        let opening: Vec<_> = (0..50)
            .map(|k| JawReading {
                position_m: 0.006 + 0.02 * k as f64 * DT,
                velocity_m_s: 0.02,
                current_a: 0.1,
            })
            .collect();
        assert!(events(&mut det, &opening).is_empty());
    }

    impl GraspEvent {
        fn width(&self) -> f64 {
            match *self {
                GraspEvent::Grasped { width_m } | GraspEvent::Lost { width_m, .. } => width_m,
                GraspEvent::ClosedEmpty => 0.0,
            }
        }
    }

    fn at(x: f64, v: f64, i: f64) -> JawReading {
        JawReading {
            position_m: x,
            velocity_m_s: v,
            current_a: i,
        }
    }

    #[test]
    fn the_jaw_commands_grab_release_hold_and_toggle() {
        let mut g = Gripper::new(cfg());
        // untouched: the jaws left alone
        assert_eq!(g.update(None, 0.0).command, JointCommand::None);
        g.act(JawAction::Close);
        assert_eq!(g.update(None, 0.0).command, JointCommand::Current(-0.2));
        g.set_grip_current(5.0);
        assert_eq!(
            g.update(None, 0.0).command,
            JointCommand::Current(-0.4),
            "held to the jaw's current limit"
        );
        g.set_grip_current(0.2);
        g.act(JawAction::Open);
        assert_eq!(g.update(None, 0.0).command, JointCommand::Position(0.015));
        // hold with nothing held: still where they are
        g.act(JawAction::Hold);
        assert_eq!(g.update(None, 0.0).command, JointCommand::Velocity(0.0));
        // toggle from still: grab; again: release
        g.act(JawAction::Toggle);
        assert_eq!(g.update(None, 0.0).command, JointCommand::Current(-0.2));
        g.act(JawAction::Toggle);
        assert_eq!(g.update(None, 0.0).command, JointCommand::Position(0.015));
    }

    #[test]
    fn a_grab_on_nothing_ends_held_at_the_closed_end_and_hold_keeps_a_grasp_squeezed() {
        let mut g = Gripper::new(cfg());
        g.act(JawAction::Close);
        let mut t = 0.0;
        let mut last = JointCommand::None;
        for r in closing_series(0.015, 0.0, 300) {
            last = g.update(Some(&r), t).command;
            t += DT;
        }
        assert_eq!(last, JointCommand::Position(0.0));
        // on an object: hold squeezes on with the grip current
        let mut g = Gripper::new(cfg());
        g.act(JawAction::Close);
        let mut grasped = None;
        for (k, r) in closing_series(0.015, 0.008, 200).iter().enumerate() {
            if let Some(GraspEvent::Grasped { width_m }) = g.update(Some(r), k as f64 * DT).event {
                grasped = Some(width_m);
            }
        }
        assert!(grasped.is_some_and(|w| (w - 0.008).abs() < 1e-9));
        g.act(JawAction::Hold);
        assert_eq!(
            g.update(Some(&at(0.008, 0.0, -0.2)), 1.0).command,
            JointCommand::Current(-0.2)
        );
        // and toggle releases what is held
        g.act(JawAction::Toggle);
        assert_eq!(
            g.update(Some(&at(0.008, 0.0, -0.2)), 1.01).command,
            JointCommand::Position(0.015)
        );
    }

    #[test]
    fn open_wait_close_opens_waits_then_grabs_with_progress() {
        let mut g = Gripper::new(cfg());
        g.act(JawAction::OpenWaitClose { wait_ms: 500 });
        let mut news = Vec::new();
        let mut r = at(0.004, 0.0, 0.0);
        let mut t = 0.0;
        let mut closing_at = None;
        for _ in 0..600 {
            let out = g.update(Some(&r), t);
            // a plant: toward the target at 20 mm/s under a position command, onto a 5 mm
            // object under the squeeze
            let x = r.position_m;
            r = match out.command {
                JointCommand::Position(p) => {
                    let dx = (p - x).clamp(-0.02 * DT, 0.02 * DT);
                    at(x + dx, dx / DT, 0.0)
                }
                JointCommand::Current(i) => {
                    closing_at.get_or_insert(t);
                    let dx = (-0.02 * DT).max(0.005 - x).min(0.0);
                    at(x + dx, dx / DT, i)
                }
                c => panic!("{c:?}"),
            };
            if let Some(n) = out.sequence {
                news.push((t, n));
            }
            t += DT;
        }
        let pcts: Vec<_> = news.iter().map(|(_, n)| *n).collect();
        assert_eq!(pcts[0], SequenceNews::Progress(0));
        assert_eq!(pcts[1], SequenceNews::Progress(33));
        assert_eq!(pcts[2], SequenceNews::Progress(67));
        assert!(
            matches!(pcts[3], SequenceNews::Done { width_m: Some(w) } if (w - 0.005).abs() < 2e-4),
            "{pcts:?}"
        );
        // the close began the wait after the jaws opened (11 mm at 20 mm/s: 0.55 s)
        let waited = news[2].0 - news[1].0;
        assert!((waited - 0.5).abs() < 0.011, "{waited}");
        assert!(closing_at.is_some_and(|c| c > 1.0));
        assert!(!g.in_sequence());
    }
}
