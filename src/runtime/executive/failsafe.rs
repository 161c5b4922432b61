//! The runtime's failsafes, each a transition of the state table: the arm's bus or a device
//! failing, the force limit (backing off), the hold watchdog (safe mode) and deadline
//! overruns (holding).

use nalgebra::Vector3;

use super::path::JointPath;
use super::{fault_bits, Executive, Observed, Task};
use crate::control::ik_dls;
use crate::joints::JointVec;
use crate::task::{Event, ForceSource, Progress, Report};

/// How far a force above the limit backs the tool off the surface, m (a task with no start
/// to go back to).
const BACK_OFF_M: f64 = 0.02;
/// The hold watchdog: once the arm has held for HOLD_SETTLE_S, the tool faster than
/// HOLD_TOOL_SPEED_M_S or a joint faster than HOLD_JOINT_SPEED_RAD_S, both low-passed over
/// HOLD_SPEED_FILTER_S (a joint's stick-slip, a fraction of a millimetre in a few
/// milliseconds, is no motion), for HOLD_MOVING_S is a fault. The settling time is inside the
/// second in which a hold must come to rest.
const HOLD_SETTLE_S: f64 = 0.8;
const HOLD_TOOL_SPEED_M_S: f64 = 0.004;
const HOLD_JOINT_SPEED_RAD_S: f64 = 0.05;
const HOLD_SPEED_FILTER_S: f64 = 0.1;
const HOLD_MOVING_S: f64 = 0.02;
/// The joint-speed failsafe: a joint over OVER_SPEED times its velocity limit for
/// OVER_SPEED_S (at the Alpha 5's 45 Hz, five cycles).
const OVER_SPEED: f64 = 1.5;
const OVER_SPEED_S: f64 = 0.1;
/// The force guard blind ([`GuardReading::blind`](crate::control::guard::GuardReading)) for
/// BLIND_SAY_S while enabled is said to the operator, once per blind spell and at most every
/// BLIND_REPEAT_S.
const BLIND_SAY_S: f64 = 0.5;
const BLIND_REPEAT_S: f64 = 30.0;

impl Executive {
    /// The cycle's own faults (the bus, the devices): the task ends and the arm is in its
    /// safe mode while they last; once they are gone it holds where it is (if it was enabled).
    pub(super) fn bus_failsafe(&mut self, obs: &Observed<'_>, emit: &mut impl FnMut(Report)) {
        match (self.last_fault, obs.cycle_fault) {
            (None, Some(bits)) => {
                self.fired(Event::BusFault);
                self.end_task(
                    || Progress::Failed("the arm's bus failed: safe mode".into()),
                    emit,
                );
                self.teleop = false;
                if !matches!(self.task, Task::Standby) {
                    self.task = Task::Hold;
                }
                self.last_fault = Some(bits);
            }
            (Some(_), None) => {
                self.fired(Event::BusBack);
                self.last_fault = None;
                if !matches!(self.task, Task::Standby) {
                    self.hold_here();
                }
            }
            (Some(_), Some(bits)) => self.last_fault = Some(bits),
            (None, None) => {}
        }
        self.force_failsafe(obs, emit);
    }

    /// The force limit: the guard's force surely above FORCE_MAX_N for three cycles ends the
    /// task and backs off (a contact task to where its approach began, anything else away
    /// from the surface along the force).
    pub(super) fn force_failsafe(&mut self, obs: &Observed<'_>, emit: &mut impl FnMut(Report)) {
        let limit = self.cfg.force_max_n;
        // the limit lowered under the force a task pushes with: that task cannot go on
        let target = self.force.map_or(0.0, |f| f.force_n);
        if target > limit && !matches!(self.task, Task::Standby) {
            let msg = format!(
                "the force target {target:.1} N is above the limit FORCE_MAX_N {limit:.1} N: \
                 backing off"
            );
            return self.trip(
                obs,
                msg,
                obs.guard.map_or(Vector3::zeros(), |g| g.force_n),
                emit,
            );
        }
        let (over, force, low) = match (obs.guard, obs.force_estimate_n) {
            (Some(g), _) => (g.surely_above(limit), g.force_n, g.lower_bound_n()),
            (None, Some(f)) => (f.norm() > limit, f, f.norm()),
            (None, None) => {
                self.over_force = 0;
                return;
            }
        };
        let backing_off = matches!(self.task, Task::Path(ref p) if p.quiet);
        if !over || !force.norm().is_finite() {
            self.over_force = 0;
            // the flag shows until the back-off is over and the force well under the limit
            if low < 0.8 * limit && !backing_off {
                self.fault_bits &= !fault_bits::FORCE_LIMIT;
            }
            return;
        }
        // three cycles in a row; and again whatever the task becomes while it stays above
        // (a stream that goes on pushing after a back-off)
        self.over_force = self.over_force.saturating_add(1);
        if self.over_force < 3 || matches!(self.task, Task::Standby) {
            return;
        }
        // Already backing off (the force lags the arm leaving the surface and may cross the
        // limit again): keep backing off, as a hold here would stop the arm at the surface
        // it is leaving.
        if backing_off {
            self.fault_bits |= fault_bits::FORCE_LIMIT;
            return;
        }
        let msg = match obs.guard {
            Some(g) if g.source != ForceSource::Sensor => format!(
                "contact force {:.1} N (at least {low:.1} N) above the limit {limit:.1} N: \
                 backing off",
                force.norm()
            ),
            _ => format!(
                "contact force {:.1} N above the limit {limit:.1} N: backing off",
                force.norm()
            ),
        };
        self.trip(obs, msg, force, emit);
    }

    /// The force limit trips: the task ends with `msg` and the arm backs off (see
    /// [`Self::force_failsafe`]), away from `force` where the task has no start to go back to.
    pub(super) fn trip(
        &mut self,
        obs: &Observed<'_>,
        msg: String,
        force: Vector3<f64>,
        emit: &mut impl FnMut(Report),
    ) {
        log::warn!("{msg}");
        self.fired(Event::ForceLimit);
        self.fault_bits |= fault_bits::FORCE_LIMIT;
        let back = match self.task {
            Task::Contact(c) => Some(c.q_start),
            _ => self.away_from(&force),
        };
        self.end_task(|| Progress::Failed(msg.clone()), emit);
        self.teleop = false;
        match back {
            Some(q1) => {
                self.force = None;
                self.force_ned = None;
                self.task = Task::Path(JointPath::back_off(self, obs.t_s, q1));
            }
            None => self.hold_here(),
        }
    }

    /// The joints that put the tool [`BACK_OFF_M`] away from where it is now along `force`
    /// (the environment's force on the tool points away from the surface), solved from the
    /// measured posture; `None` where the IK cannot get there.
    pub(super) fn away_from(&mut self, force: &Vector3<f64>) -> Option<JointVec> {
        let d = force.try_normalize(1e-9)?;
        let q = self.measured;
        let (p, r) = self.tool_pose(&q).ok()?;
        let goal = p + d * BACK_OFF_M;
        let sol = ik_dls(
            &self.model,
            &mut self.ws,
            &q,
            &goal,
            self.cfg.orientation.then_some(&r),
            &self.cfg.limits[..self.n],
            &self.ik,
        )
        .ok()?;
        (sol.position_error_m < 0.5 * BACK_OFF_M).then(|| JointVec::from_array(&sol.q, self.n))
    }

    /// HOLD holds: the arm told to hold still (HOLD, or standby in a safe mode that holds)
    /// that still moves once it has had [`HOLD_SETTLE_S`] to settle is put in its safe mode
    /// with the HOLD_MOTION fault (in standby it is already there: the fault says it moves).
    pub(super) fn hold_watchdog(&mut self, obs: &Observed<'_>, emit: &mut impl FnMut(Report)) {
        let watched = match self.task {
            Task::Hold => !self.stopped && self.last_fault.is_none(),
            Task::Standby => self.cfg.safe_mode_holds && self.last_fault.is_none(),
            _ => false,
        };
        if !watched || !obs.fresh {
            self.still_since = None;
            self.moving_since = None;
            self.tool_speed = 0.0;
            self.joint_speed = 0.0;
            return;
        }
        let since = *self.still_since.get_or_insert(obs.t_s);
        let dt = obs.period_s.max(1e-4);
        let v = self
            .tool_twist(obs.q, obs.qd)
            .map_or(0.0, |(_, v, _)| v.norm());
        let (mut joint, mut fastest) = (0, 0.0f64);
        for k in 0..self.n {
            if obs.qd[k].abs() > fastest {
                fastest = obs.qd[k].abs();
                joint = k;
            }
        }
        let a = dt / (HOLD_SPEED_FILTER_S + dt);
        if v.is_finite() && fastest.is_finite() {
            self.tool_speed += (v - self.tool_speed) * a;
            self.joint_speed += (fastest - self.joint_speed) * a;
        }
        let moving =
            self.tool_speed > HOLD_TOOL_SPEED_M_S || self.joint_speed > HOLD_JOINT_SPEED_RAD_S;
        if obs.t_s - since < HOLD_SETTLE_S || !moving {
            self.moving_since = None;
            return;
        }
        let from = *self.moving_since.get_or_insert(obs.t_s);
        let told = self.fault_bits & fault_bits::HOLD_MOTION != 0;
        if obs.t_s - from < HOLD_MOVING_S || (told && matches!(self.task, Task::Standby)) {
            return;
        }
        self.fired(Event::HoldMotion);
        self.fault_bits |= fault_bits::HOLD_MOTION;
        let what = if matches!(self.task, Task::Hold) {
            "holding"
        } else {
            "in standby"
        };
        let msg = format!(
            "the arm moved while {what}: the tool at {:.0} mm/s, joint {} at {:.2} rad/s: \
             safe mode (HOLD_MOTION)",
            self.tool_speed * 1e3,
            joint + 1,
            self.joint_speed
        );
        self.enter_safe_mode(msg, emit);
    }

    /// A failsafe puts the arm in its safe mode (STANDBY): the task in progress fails with
    /// `msg`, which the operator is also told on its own (ticket 0).
    fn enter_safe_mode(&mut self, msg: String, emit: &mut impl FnMut(Report)) {
        log::warn!("{msg}");
        self.end_task(|| Progress::Failed(msg.clone()), emit);
        emit(Report {
            ticket: 0,
            progress: Progress::Failed(msg),
        });
        self.teleop = false;
        self.force = None;
        self.force_ned = None;
        self.task = Task::Standby;
    }

    /// A joint faster than [`OVER_SPEED`] times its velocity limit for [`OVER_SPEED_S`] in
    /// a controlled state, whatever the task (no reference asks for more than 0.9 times the
    /// limit: this is a loop gone unstable, say pressed on a stiff surface at a slow rate),
    /// puts the arm in its safe mode, where the devices' own loops hold it, with JOINT_LIMIT
    /// latched.
    pub(super) fn speed_failsafe(&mut self, obs: &Observed<'_>, emit: &mut impl FnMut(Report)) {
        if matches!(self.task, Task::Standby) || self.stopped || !obs.fresh {
            self.over_speed_since = None;
            return;
        }
        let worst = (0..self.n)
            .filter(|&k| self.cfg.limits[k].has_velocity_limits)
            .map(|k| {
                (
                    k,
                    obs.qd[k].abs() / self.cfg.limits[k].max_velocity.max(1e-9),
                )
            })
            .filter(|(_, r)| r.is_finite())
            .max_by(|a, b| a.1.total_cmp(&b.1));
        let Some((joint, ratio)) = worst.filter(|(_, r)| *r > OVER_SPEED) else {
            self.over_speed_since = None;
            return;
        };
        let from = *self.over_speed_since.get_or_insert(obs.t_s);
        if obs.t_s - from < OVER_SPEED_S {
            return;
        }
        self.over_speed_since = None;
        self.fired(Event::JointSpeed);
        self.fault_bits |= fault_bits::JOINT_LIMIT;
        let msg = format!(
            "joint {} at {:.2} rad/s, {ratio:.1} x its limit: safe mode (JOINT_LIMIT)",
            joint + 1,
            obs.qd[joint].abs()
        );
        self.enter_safe_mode(msg, emit);
    }

    /// How long the force guard has been blind while enabled, s (`None`: it sees, or the arm
    /// is in standby): a push on the tool below the stuck joints' breakaway torques moves
    /// nothing and changes no current, so FORCE_MAX_N is not enforced on it.
    pub fn guard_blind_s(&self, t_s: f64) -> Option<f64> {
        self.blind_since.map(|t0| (t_s - t0).max(0.0))
    }

    /// The force guard blind for [`BLIND_SAY_S`] while enabled: the log and the operator are
    /// told, once per blind spell (at most every [`BLIND_REPEAT_S`]), and when it sees again.
    pub(super) fn blind_watch(&mut self, obs: &Observed<'_>, emit: &mut impl FnMut(Report)) {
        let blind =
            obs.fresh && !matches!(self.task, Task::Standby) && obs.guard.is_some_and(|g| g.blind);
        if !blind {
            if let Some(t0) = self.blind_since.take() {
                if self.blind_said_s.is_some_and(|t| t >= t0) {
                    log::info!(
                        "the force guard sees again after {:.1} s blind",
                        obs.t_s - t0
                    );
                }
            }
            return;
        }
        let since = *self.blind_since.get_or_insert(obs.t_s);
        let spell_said = self.blind_said_s.is_some_and(|t| t >= since);
        let recent = self
            .blind_said_s
            .is_some_and(|t| obs.t_s - t < BLIND_REPEAT_S);
        if obs.t_s - since < BLIND_SAY_S || spell_said || recent {
            return;
        }
        self.blind_said_s = Some(obs.t_s);
        let msg = format!(
            "force guard blind for {:.1} s: the joints that carry a force on the tool are held \
             by their stiction, and a push below their breakaway torques cannot be seen \
             (FORCE_MAX_N is not enforced on it without a wrist sensor)",
            obs.t_s - since
        );
        log::warn!("{msg}");
        emit(Report {
            ticket: 0,
            progress: Progress::Note(msg),
        });
    }

    pub(super) fn deadline_failsafe(&mut self, obs: &Observed<'_>, emit: &mut impl FnMut(Report)) {
        let (t0, misses0, cycles) = &mut self.miss_window;
        *cycles += 1;
        if obs.t_s - *t0 < 1.0 {
            return;
        }
        let misses = obs.deadline_misses.saturating_sub(*misses0);
        // the share of the second's deadlines that were skipped
        let slots = misses + *cycles;
        let overloaded =
            misses > 0 && misses as f64 > self.cfg.overrun_hold_fraction * slots as f64;
        *t0 = obs.t_s;
        *misses0 = obs.deadline_misses;
        *cycles = 0;
        if overloaded {
            self.fault_bits |= fault_bits::DEADLINE;
            if matches!(
                self.task,
                Task::Path(_)
                    | Task::Contact(_)
                    | Task::Teleop(_)
                    | Task::Stream(_)
                    | Task::JointStream(_)
            ) {
                let msg = format!("{misses} deadlines missed in 1 s: holding");
                log::warn!("{msg}");
                self.fired(Event::Overrun);
                self.end_task(|| Progress::Failed(msg.clone()), emit);
                self.teleop = false;
                self.hold_here();
            }
        } else {
            self.fault_bits &= !fault_bits::DEADLINE;
        }
    }
}
