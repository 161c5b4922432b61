//! A minimum-jerk joint path: what joint moves, tool moves, stow and a force limit's back-off
//! all follow. Its duration is the one asked for, stretched so that no joint's peak speed is
//! above its path speed; it is done when the arm is at the goal (a tool move's goal judged on
//! the tool, whatever the joints), and fails when the arm is not there 5 s after the end.

use nalgebra::{Matrix3, Vector3};

use super::reference::progress_tick;
use super::{Executive, Task};
use crate::control::{min_jerk, min_jerk_rate};
use crate::joints::JointVec;
use crate::task::{Progress, Report};

/// A move is done when the tool is this close to its goal (and every joint within 0.05 rad).
const TOOL_TOLERANCE_M: f64 = 0.02;
const TOOL_TOLERANCE_RAD: f64 = 0.1;

/// A joint path of the executive.
#[derive(Debug, Clone, Copy)]
pub(super) struct JointPath {
    pub(super) ticket: u64,
    t0: f64,
    duration: f64,
    q0: JointVec,
    q1: JointVec,
    /// Settled once past the end and within this, rad.
    tolerance: f64,
    /// After a contact's back-off: no report when done.
    pub(super) quiet: bool,
    /// A tool move's goal (base frame): done when the tool is there, whatever the joints.
    pub(super) tool_goal: Option<(Vector3<f64>, Matrix3<f64>)>,
}

impl JointPath {
    /// A path from the reference to `q1`, timed so that no joint's peak speed is above
    /// [`Executive::path_speed`]: a duration asked for that is shorter is stretched to fit, and
    /// the note saying so is returned (to be told to the operator).
    pub(super) fn start(
        ex: &mut Executive,
        ticket: u64,
        t_s: f64,
        mut q1: JointVec,
        duration: Option<f64>,
    ) -> Option<String> {
        let q0 = ex.q_ref;
        for k in 0..ex.n {
            // a continuous joint the shortest way round
            q1[k] = ex.cfg.limits[k].nearest_turn(q1[k], q0[k]);
        }
        let (needed, slowest) = ex.path_time(&q0, &q1);
        let needed = needed.max(0.2);
        let asked = duration.filter(|d| d.is_finite() && *d > 0.0);
        let note = asked.filter(|d| *d < needed).map(|d| {
            format!(
                "move: {d:.1} s asked, {needed:.1} s taken to keep joint {} within {:.2} rad/s",
                slowest + 1,
                ex.path_speed(slowest)
            )
        });
        let duration = asked.map_or(needed, |d| d.max(needed));
        ex.force = None;
        ex.task = Task::Path(JointPath {
            ticket,
            t0: t_s,
            duration,
            q0,
            q1,
            tolerance: 0.05,
            quiet: false,
            tool_goal: None,
        });
        note
    }

    /// A force limit's back-off from the measured posture to `q1`: as fast as the joints may
    /// go (a short back-off at once), 0.5 s at least, and no report when done.
    pub(super) fn back_off(ex: &Executive, t_s: f64, q1: JointVec) -> Self {
        let q0 = ex.measured;
        let (needed, _) = ex.path_time(&q0, &q1);
        JointPath {
            ticket: 0,
            t0: t_s,
            duration: needed.max(0.5),
            q0,
            q1,
            tolerance: 0.05,
            quiet: true,
            tool_goal: None,
        }
    }

    /// One cycle: the reference along the path, the end judged once past it.
    pub(super) fn advance(
        &self,
        ex: &mut Executive,
        t_s: f64,
        dt: f64,
        emit: &mut impl FnMut(Report),
    ) {
        let s = (t_s - self.t0) / self.duration;
        let (a, ad) = (min_jerk(s), min_jerk_rate(s) / self.duration);
        for k in 0..ex.n {
            let d = self.q1[k] - self.q0[k];
            ex.q_ref[k] = self.q0[k] + a * d;
            ex.qd_ref[k] = ad * d;
        }
        ex.tool_ref_from_joints();
        if s >= 1.0 {
            let mut err = 0.0f64;
            for k in 0..ex.n {
                err = err.max((ex.measured[k] - self.q1[k]).abs());
            }
            // the tool within TOOL_TOLERANCE_M of where the goal puts it, and for a
            // tool move its orientation within TOOL_TOLERANCE_RAD (whatever the
            // joints); for a joint move every joint within the path's tolerance
            let (goal_p, goal_r) = match self.tool_goal {
                Some(g) => g,
                None => (ex.tool_ref.position_m, Matrix3::identity()),
            };
            let (tool_err, rot_err) = ex.tool_pose(&ex.measured.clone()).map_or(
                (f64::INFINITY, f64::INFINITY),
                |(p, r)| {
                    let e = crate::control::rotation_error(&(goal_r * r.transpose()));
                    ((p - goal_p).norm(), e.norm())
                },
            );
            let there = match self.tool_goal {
                Some(_) => {
                    tool_err <= TOOL_TOLERANCE_M
                        && (!ex.cfg.orientation || rot_err <= TOOL_TOLERANCE_RAD)
                }
                None => err <= self.tolerance && tool_err <= TOOL_TOLERANCE_M,
            };
            if there {
                if !self.quiet {
                    emit(Report {
                        ticket: self.ticket,
                        progress: Progress::Done,
                    });
                }
                ex.task = Task::Hold;
            } else if t_s - self.t0 > self.duration + 5.0 {
                let msg = if self.tool_goal.is_some() {
                    format!(
                        "the arm did not reach the goal: the tool {:.0} mm and {:.2} \
                         rad off after {:.1} s",
                        tool_err * 1e3,
                        rot_err,
                        t_s - self.t0
                    )
                } else {
                    format!(
                        "the arm did not reach the goal: a joint {:.3} rad, the tool \
                         {:.0} mm off after {:.1} s",
                        err,
                        tool_err * 1e3,
                        t_s - self.t0
                    )
                };
                ex.end_task(|| Progress::Failed(msg), emit);
                ex.task = Task::Hold;
            }
        } else if !self.quiet && progress_tick(t_s, dt) {
            emit(Report {
                ticket: self.ticket,
                progress: Progress::InProgress((s * 100.0) as u8),
            });
        }
    }
}

impl Executive {
    /// The fastest a joint path may move joint `k`, rad/s at its peak: the executive's joint
    /// speed, and within 90 % of the joint's own velocity limit.
    fn path_speed(&self, k: usize) -> f64 {
        let l = &self.cfg.limits[k];
        let own = if l.has_velocity_limits {
            0.9 * l.max_velocity
        } else {
            f64::INFINITY
        };
        self.cfg.joint_speed_rad_s.min(own).max(1e-3)
    }

    /// The shortest time a min-jerk path from `q0` to `q1` may take with every joint within
    /// [`Self::path_speed`] (the profile peaks at 1.875 x the mean speed), and the joint that
    /// sets it.
    pub(super) fn path_time(&self, q0: &JointVec, q1: &JointVec) -> (f64, usize) {
        let mut needed = 0.0f64;
        let mut slowest = 0;
        for k in 0..self.n {
            let t = 1.875 * (q1[k] - q0[k]).abs() / self.path_speed(k);
            if t > needed {
                needed = t;
                slowest = k;
            }
        }
        (needed, slowest)
    }
}
