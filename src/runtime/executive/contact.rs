//! The contact task: approach along a direction until the tool touches, then push with the
//! force target where it touched (see the executive's table for the reference it moves).
//!
//! Contact is judged three ways: the force estimate above half the target (3 N at least) for
//! [`CONTACT_CONFIRM_S`], above twice that once the tool has slowed, or the tool held back at
//! the end of its leash for [`CONTACT_STALL_S`] (sensorless, a light touch reads as stiction).
//! A joint at its limit stops the tool as a surface would: that is no contact.

use nalgebra::{Isometry3, UnitQuaternion, Vector3};

use super::reference::{ned_base, progress_tick};
use super::{Asked, Executive, Observed, Task};
use crate::control::limiter::flags as limit_flags;
use crate::control::{ForceSetpoint, SurfaceFrame};
use crate::joints::JointVec;
use crate::link::vehicle::VehicleMotion;
use crate::task::{Progress, Report};

/// How long the force estimate must stay above the contact threshold to count as contact.
pub(super) const CONTACT_CONFIRM_S: f64 = 0.25;
/// How long a contact task's tool must stay held back at the end of its leash to count as
/// touching, s.
pub(super) const CONTACT_STALL_S: f64 = 0.75;
/// The low-pass on the approaching tool's measured speed, s.
const APPROACH_SPEED_FILTER_S: f64 = 0.05;
/// How far a contact task's approach reference may run ahead of the tool, m.
pub(super) const APPROACH_LEASH_M: f64 = 0.02;

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum ContactPhase {
    Approach,
    /// Pushing since `since`; force within tolerance since `settled`.
    Push {
        since: f64,
        settled: Option<f64>,
        reported: bool,
    },
}

#[derive(Debug, Clone, Copy)]
pub(super) struct ContactTask {
    ticket: u64,
    direction: Vector3<f64>,
    force_n: f64,
    speed: f64,
    max_travel: f64,
    p0: Vector3<f64>,
    rotation: Option<UnitQuaternion<f64>>,
    t0: f64,
    /// Where the approach began (the back-off goes there).
    pub(super) q_start: JointVec,
    phase: ContactPhase,
    /// Since when the force has been above the contact threshold.
    over_since: Option<f64>,
    /// Since when the tool has been held back at the end of its leash.
    stalled_since: Option<f64>,
    /// The tool's last distance along the direction, m, and its speed along it (low-passed
    /// over APPROACH_SPEED_FILTER_S), m/s.
    along_last: Option<f64>,
    speed_along: f64,
    /// The tool has moved at half the approach speed at least.
    was_moving: bool,
    /// How far the reference has moved along the direction, m.
    travel: f64,
    /// The base frame in the local NED frame when the task began, if the vehicle's position
    /// was known: the task then stays put in the world while the vehicle moves (positions
    /// and directions are kept in that start frame and moved to the current base frame each
    /// cycle), else it is held in the base frame.
    pub(super) t_ned_base0: Option<Isometry3<f64>>,
    /// Where the tool touched, in the start frame.
    p_hold: Vector3<f64>,
    /// In the approach, the tool has slowed under half the approach speed after moving at
    /// it, or is at the end of its leash, or the push is above the contact threshold: the law
    /// then keeps the force estimate's tare
    /// (`Setpoint::contact_expected`). While the tool moves on, the tare tracks the estimate's
    /// offset as the pose changes (whatever the law's lag behind its reference); once
    /// something holds the tool back, a force that builds slowly there is not tared away,
    /// and the tool stays held back until it has moved on a leash past there (`held_from`):
    /// a tool that bounces on a surface as the vehicle rolls is held back all the while.
    held_back: bool,
    /// Where the tool was (along the direction, m) when it was first held back: it stays
    /// held back until it has moved on a leash past there.
    held_from: Option<f64>,
}

/// One cycle as the task sees it: the start frame moved to the base frame now (identity
/// without the vehicle's pose), the direction and the orientation in the base frame, and the
/// estimate's push along the direction.
#[derive(Debug, Clone, Copy)]
struct Cycle {
    t_s: f64,
    dt: f64,
    corr: Isometry3<f64>,
    d_now: Vector3<f64>,
    rot_now: Option<UnitQuaternion<f64>>,
    push: f64,
}

/// What one cycle of the approach found.
#[derive(Debug, Clone, Copy)]
struct Approached {
    threshold: f64,
    along: Option<f64>,
    travel: f64,
    p: Vector3<f64>,
    p_meas: Option<Vector3<f64>>,
    stalled: bool,
    touched: bool,
}

impl ContactTask {
    /// Start a contact task (a law with a force estimate, a force within the limit).
    pub(super) fn start(
        ex: &mut Executive,
        asked: &Asked<'_>,
        direction: Vector3<f64>,
        force_n: f64,
        approach_speed_m_s: f64,
        max_travel_m: f64,
        emit: &mut impl FnMut(Report),
    ) {
        let (ticket, t_s, vehicle) = (asked.ticket, asked.t_s, asked.vehicle);
        if !ex.law_has_force {
            return Executive::deny(
                ticket,
                format!(
                    "the {} law has no contact-force estimate: select smc or impedance",
                    ex.law.as_str()
                ),
                emit,
            );
        }
        if force_n > ex.cfg.force_max_n {
            return Executive::deny(
                ticket,
                format!(
                    "{force_n:.1} N is above the force limit FORCE_MAX_N {:.1} N",
                    ex.cfg.force_max_n
                ),
                emit,
            );
        }
        let d = direction.try_normalize(1e-9).unwrap_or_else(Vector3::z);
        ex.end_task(
            || Progress::Failed("superseded by a contact task".into()),
            emit,
        );
        ex.teleop = false;
        let (p0, rotation) = (ex.tool_ref.position_m, ex.tool_ref.rotation);
        ex.task = Task::Contact(ContactTask {
            ticket,
            direction: d,
            force_n,
            speed: approach_speed_m_s,
            max_travel: max_travel_m,
            p0,
            rotation,
            t0: t_s,
            q_start: ex.q_ref,
            phase: ContactPhase::Approach,
            over_since: None,
            stalled_since: None,
            along_last: None,
            speed_along: 0.0,
            was_moving: false,
            travel: 0.0,
            t_ned_base0: ned_base(vehicle, &ex.cfg.t_body_base),
            p_hold: p0,
            held_back: false,
            held_from: None,
        });
        emit(Report {
            ticket,
            progress: Progress::InProgress(0),
        });
    }

    /// Whether the law keeps the force estimate's tare this cycle (see `held_back`).
    pub(super) fn contact_expected(&self) -> bool {
        self.phase == ContactPhase::Approach && self.held_back
    }

    /// The ticket an ending reports on: none once the push was reported settled.
    pub(super) fn open_ticket(&self) -> Option<u64> {
        match self.phase {
            ContactPhase::Push { reported: true, .. } => None,
            _ => Some(self.ticket),
        }
    }

    /// One cycle of the task.
    pub(super) fn advance(
        &mut self,
        ex: &mut Executive,
        obs: &Observed<'_>,
        vehicle: &VehicleMotion,
        dt: f64,
        emit: &mut impl FnMut(Report),
    ) {
        let t_s = obs.t_s;
        // the start frame -> the base frame now (identity without the vehicle's pose)
        let corr = match (self.t_ned_base0, ned_base(vehicle, &ex.cfg.t_body_base)) {
            (Some(a), Some(b)) => b.inverse() * a,
            _ => Isometry3::identity(),
        };
        let d_now = corr.rotation * self.direction;
        let rot_now = self.rotation.map(|r| corr.rotation * r);
        let push = match obs.force_estimate_n {
            Some(f) => -f.dot(&d_now),
            None => 0.0,
        };
        let now = Cycle {
            t_s,
            dt,
            corr,
            d_now,
            rot_now,
            push,
        };
        match self.phase {
            ContactPhase::Approach => {
                let a = self.approach(ex, &now);
                self.approached(ex, obs, &now, &a, emit);
            }
            ContactPhase::Push {
                since,
                settled,
                reported,
            } => self.push(ex, &now, since, settled, reported, emit),
        }
    }

    /// The approach's reference for this cycle, and what it found.
    fn approach(&mut self, ex: &mut Executive, now: &Cycle) -> Approached {
        let Cycle {
            t_s,
            dt,
            corr,
            rot_now,
            push,
            ..
        } = *now;
        // contact: the push above half the target (3 N at least), and not under
        // half of that since, for CONTACT_CONFIRM_S: not one noisy sample of
        // the estimate. Meanwhile the reference waits where it is: no further
        // into a stiff surface, and not back to the tool either (the arm lags
        // its reference; taking the lag away let the surface push the tool off
        // before the contact was confirmed, and the approach bounced on the
        // wall for seconds, the force growing with each bounce as the
        // estimate's tare took it in between them)
        let threshold = (0.5 * self.force_n).max(3.0);
        // how far the tool itself has gone along the direction, and how fast
        let p_meas = ex.tool_pose(&ex.measured.clone()).ok().map(|t| t.0);
        let along_raw = p_meas.map(|p| {
            (corr.inverse_transform_point(&p.into()).coords - self.p0).dot(&self.direction)
        });
        if let (Some(a), Some(a0)) = (along_raw, self.along_last) {
            if dt > 0.0 {
                let k = dt / (APPROACH_SPEED_FILTER_S + dt);
                self.speed_along += ((a - a0) / dt - self.speed_along) * k;
            }
        }
        self.along_last = along_raw;
        let along = along_raw.map(|a| a.max(0.0));
        // (an estimate that hovers about the threshold is a contact, not noise)
        self.over_since = if push > threshold {
            self.over_since.or(Some(t_s))
        } else if push > 0.5 * threshold {
            self.over_since
        } else {
            None
        };
        if self.over_since.is_none() {
            self.travel = (self.travel + self.speed * dt).min(self.max_travel);
            // on a leash: a tool held back (a stuck joint, or a surface whose
            // push the estimate does not show yet) is not left behind by a
            // reference that goes on into the surface
            if let Some(a) = along {
                self.travel = self.travel.min(a + APPROACH_LEASH_M);
            }
        }
        // slowed: the tool moved on at the approach speed and now does not
        // (at rest at the start it has not slowed: the law's own transient as
        // the approach sets off is no hit)
        self.was_moving |= self.speed_along >= 0.5 * self.speed;
        let slowed = self.was_moving && self.speed_along < 0.5 * self.speed;
        // held back at the end of the leash: the tool has stopped against
        // something whose push the estimate does not show (sensorless, a
        // light contact reads as the joints' stiction)
        let at_leash = along.is_some_and(|a| self.travel - a >= 0.9 * APPROACH_LEASH_M)
            && self.travel < self.max_travel;
        let held_now = self.over_since.is_some() || slowed || at_leash;
        if held_now {
            self.held_from = self.held_from.or(along);
        } else if let (Some(h), Some(a)) = (self.held_from, along) {
            if a > h + APPROACH_LEASH_M {
                self.held_from = None;
            }
        }
        self.held_back = held_now || self.held_from.is_some();
        let travel = self.travel;
        let p = corr
            .transform_point(&(self.p0 + self.direction * travel).into())
            .coords;
        ex.track_tool(p, rot_now, dt);
        self.stalled_since = if at_leash {
            self.stalled_since.or(Some(t_s))
        } else {
            None
        };
        let stalled = self
            .stalled_since
            .is_some_and(|t0| t_s - t0 >= CONTACT_STALL_S);
        // (a clear hit, twice the threshold, needs no confirmation, but the
        // tool must have slowed: a sensorless estimate's transient in free
        // motion, as a joint breaks away, can pass it for a cycle or two)
        let hit = push > 2.0 * threshold && slowed;
        let touched = self
            .over_since
            .is_some_and(|t0| t_s - t0 >= CONTACT_CONFIRM_S)
            || hit
            || stalled;
        Approached {
            threshold,
            along,
            travel,
            p,
            p_meas,
            stalled,
            touched,
        }
    }

    /// The approach touched, ran out of travel, or goes on.
    fn approached(
        &mut self,
        ex: &mut Executive,
        obs: &Observed<'_>,
        now: &Cycle,
        a: &Approached,
        emit: &mut impl FnMut(Report),
    ) {
        let Cycle {
            t_s,
            dt,
            corr,
            d_now,
            rot_now,
            push,
        } = *now;
        let Approached {
            threshold,
            along,
            travel,
            p,
            p_meas,
            stalled,
            touched,
        } = *a;
        // a joint at its limit (or its torque at its own) stops the tool and
        // loads the estimate as a surface would: that is no contact
        if let Some(why) = touched.then(|| ex.held_by_a_limit(obs)).flatten() {
            let msg = format!("no contact: {why}");
            log::warn!("contact: {msg}");
            ex.end_task(|| Progress::Failed(msg), emit);
            ex.hold_here();
            return;
        }
        if touched {
            // said to the pilot too: where it touched, and whether the
            // estimate showed it or only the stop did
            let how = if stalled && push <= threshold {
                format!(
                    "the tool stopped, {push:.1} N estimated, under the \
                             {threshold:.1} N threshold"
                )
            } else {
                format!("{push:.1} N estimated")
            };
            let note = format!(
                "contact: touched after {:.0} mm ({how}); pushing {:.1} N",
                along.unwrap_or(travel) * 1e3,
                self.force_n
            );
            log::info!("{note}");
            emit(Report {
                ticket: self.ticket,
                progress: Progress::Note(note),
            });
            // hold the tool where it touched, push with the force target
            let p_now = p_meas.unwrap_or(p);
            self.p_hold = corr.inverse_transform_point(&p_now.into()).coords;
            ex.track_tool(p_now, rot_now, dt);
            ex.force = Some(ForceSetpoint {
                force_n: self.force_n,
                direction: d_now,
                surface: SurfaceFrame::Unknown,
            });
            self.phase = ContactPhase::Push {
                since: t_s,
                settled: None,
                reported: false,
            };
        } else if travel >= self.max_travel
            && t_s - self.t0 > self.max_travel / self.speed.max(1e-3) + 1.0
        {
            let msg = format!("no contact within {:.0} mm", self.max_travel * 1e3);
            log::warn!("contact: {msg}");
            ex.end_task(|| Progress::Failed(msg), emit);
            ex.hold_here();
        } else if progress_tick(t_s, dt) {
            emit(Report {
                ticket: self.ticket,
                progress: Progress::InProgress((50.0 * travel / self.max_travel.max(1e-6)) as u8),
            });
        }
    }

    /// Pushing where the tool touched: done once the force has settled for 0.5 s.
    fn push(
        &mut self,
        ex: &mut Executive,
        now: &Cycle,
        since: f64,
        settled: Option<f64>,
        reported: bool,
        emit: &mut impl FnMut(Report),
    ) {
        let Cycle {
            t_s,
            dt,
            corr,
            d_now,
            rot_now,
            push,
        } = *now;
        // the touch point and the direction stay put in the world
        let p = corr.transform_point(&self.p_hold.into()).coords;
        ex.track_tool(p, rot_now, dt);
        if let Some(f) = &mut ex.force {
            f.direction = d_now;
        }
        let ok = (push - self.force_n).abs() <= (0.15 * self.force_n).max(1.0);
        let settled = if ok { settled.or(Some(t_s)) } else { None };
        let mut reported = reported;
        if !reported {
            if settled.is_some_and(|s| t_s - s >= 0.5) {
                log::info!(
                    "contact: pushing {push:.1} N (target {:.1} N)",
                    self.force_n
                );
                emit(Report {
                    ticket: self.ticket,
                    progress: Progress::Done,
                });
                reported = true;
            } else if t_s - since > 15.0 {
                let msg = format!(
                    "the force did not settle: {push:.1} N of {:.1} N after 15 s",
                    self.force_n
                );
                ex.end_task(|| Progress::Failed(msg), emit);
                reported = true;
            } else if progress_tick(t_s, dt) {
                emit(Report {
                    ticket: self.ticket,
                    progress: Progress::InProgress(
                        (50.0 + 50.0 * (push / self.force_n).clamp(0.0, 0.99)) as u8,
                    ),
                });
            }
        }
        self.phase = ContactPhase::Push {
            since,
            settled,
            reported,
        };
    }
}

/// A joint limit that holds the tool back as a surface would (no contact).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
enum HeldByLimit {
    #[error("joint {joint} is at its position limit at {q:.3} rad: the tool cannot go on")]
    Position { joint: usize, q: f64 },
    #[error("joint {joint} is at its effort limit at {q:.3} rad: the tool cannot go on")]
    Effort { joint: usize, q: f64 },
}

impl Executive {
    /// What holds the arm back if it is a limit, not a surface: a joint inside its position
    /// limit's margin, or at its effort limit, as the limiter flagged it this cycle.
    fn held_by_a_limit(&self, obs: &Observed<'_>) -> Option<HeldByLimit> {
        use limit_flags::{EFFORT, POSITION_MAX, POSITION_MIN};
        (0..self.n).find_map(|k| {
            let (f, joint, q) = (obs.limit_flags[k], k + 1, obs.q[k]);
            if f & (POSITION_MIN | POSITION_MAX) != 0 {
                Some(HeldByLimit::Position { joint, q })
            } else if f & EFFORT != 0 {
                Some(HeldByLimit::Effort { joint, q })
            } else {
                None
            }
        })
    }
}
