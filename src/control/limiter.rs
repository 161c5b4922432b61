//! The limiter: applied after every law, never bypassed. Pure, allocation-free, and every
//! clamp is counted in [`LimiterStats`].
//!
//! In order, on the law's joint torques:
//! 1. a non-finite torque becomes zero (all of them: a NaN means the law's output is void);
//! 2. maximum contact force: a push beyond the limit commands a force back off along the
//!    contact normal, `Jᵀ(−k (|f| − f_max) n)`, on top of whatever the law asked;
//! 3. maximum tool speed: above it, a damping force against the tool's velocity;
//! 4. velocity: within a margin of a joint's velocity limit, damping against the motion, at
//!    most the torque along it (never reversed: the law brakes, the limiter stops pushing);
//! 5. position envelope: within a soft margin of a position limit, the torque pushing further
//!    toward that limit is scaled down to zero at the limit (and past it the joint is damped);
//! 6. effort: each joint's torque clamped to its limit (last, so nothing above can exceed it).
//!
//! A law that commands joint velocities instead goes through [`Limiter::apply_velocity`], the
//! same clamps in velocity form: a non-finite velocity zeroes them all; above the contact-force
//! limit the tool's velocity into the surface is removed and a back-off velocity added; the
//! tool speed is scaled down to its limit; the joints' velocities are scaled down together
//! until every one is within its limit (one joint clamped alone would turn the tool's motion
//! off its direction); and within the soft margin of a position limit the velocity toward it is scaled down to zero at
//! the limit (none at all past it). Counted in the same [`LimiterStats`].

#![allow(clippy::needless_range_loop)]

use nalgebra::Vector3;

use super::keepout::Keepout;
use crate::joints::{JointLimits, JointVec, MAX_JOINTS};
use crate::model::Jacobian;

/// The bits of [`Limiter::apply_flagged`]'s per-joint flags: what held each joint back in one
/// cycle (the dialect's MANIPULATOR_JOINT_LIMIT values).
pub mod flags {
    /// Inside the soft margin of the lower position limit, or past it.
    pub const POSITION_MIN: u8 = 1;
    /// Inside the soft margin of the upper position limit, or past it.
    pub const POSITION_MAX: u8 = 2;
    /// The velocity clamp damped the joint.
    pub const VELOCITY: u8 = 4;
    /// The torque was clamped to the effort limit.
    pub const EFFORT: u8 = 8;
    /// A task-space limit (contact force, tool speed) added torque on the joint.
    pub const TASK: u8 = 16;
    /// The law's torque was not finite and became zero.
    pub const NON_FINITE: u8 = 32;
}

/// The limiter's settings (SI).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimiterConfig {
    /// Soft margin inside each position limit, rad (m).
    pub position_margin: f64,
    /// Damping past a position limit, N·m·s/rad.
    pub position_damping: f64,
    /// Share of the velocity limit where damping starts (0.9: from 90%).
    pub velocity_soft_fraction: f64,
    /// Damping per rad/s above the soft velocity, N·m·s/rad.
    pub velocity_damping: f64,
    /// Largest push on the environment, N (infinite: off).
    pub max_contact_force_n: f64,
    /// Back-off force per newton above the limit (dimensionless).
    pub contact_backoff_gain: f64,
    /// Largest tool-point speed, m/s (infinite: off).
    pub max_tool_speed_m_s: f64,
    /// Damping per m/s above it, N·s/m.
    pub tool_speed_damping: f64,
    /// Velocity commands: the tool's back-off speed per newton above the contact-force limit,
    /// m/(N·s).
    pub contact_backoff_speed_m_s_per_n: f64,
}

impl Default for LimiterConfig {
    fn default() -> Self {
        Self {
            position_margin: 0.05,
            position_damping: 5.0,
            velocity_soft_fraction: 0.9,
            velocity_damping: 20.0,
            max_contact_force_n: 40.0,
            contact_backoff_gain: 2.0,
            max_tool_speed_m_s: 0.5,
            tool_speed_damping: 200.0,
            contact_backoff_speed_m_s_per_n: 0.002,
        }
    }
}

/// How many times each clamp acted (joints counted one by one), and over how many cycles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct LimiterStats {
    pub cycles: u64,
    pub non_finite: u64,
    pub contact_force: u64,
    pub tool_speed: u64,
    pub velocity: u64,
    pub position: u64,
    pub effort: u64,
}

impl LimiterStats {
    /// Every clamp, all kinds together.
    pub fn total(&self) -> u64 {
        self.non_finite
            + self.contact_force
            + self.tool_speed
            + self.velocity
            + self.position
            + self.effort
    }
}

/// What the limiter reads besides the torques.
#[derive(Debug, Clone, Copy)]
pub struct LimiterInput<'a> {
    pub q: &'a JointVec,
    pub qd: &'a JointVec,
    /// The tool Jacobian at q (base frame); without it the contact and tool-speed limits are
    /// skipped.
    pub jacobian: Option<&'a Jacobian>,
    /// The environment's force ON the tool (the law's estimate or the sensor), N.
    pub contact_force_n: Option<Vector3<f64>>,
}

/// The limiter for one arm's joints (model order).
#[derive(Debug, Clone)]
pub struct Limiter {
    n: usize,
    limits: [JointLimits; MAX_JOINTS],
    cfg: LimiterConfig,
    /// The keep-out checks, applied before the clamps by the cycle (it has the links' poses).
    keepout: Option<Box<Keepout>>,
}

impl Limiter {
    /// The contact-force limit from now on, N (a parameter set while running).
    pub fn set_max_contact_force_n(&mut self, f: f64) {
        self.cfg.max_contact_force_n = f;
    }

    /// For these joints' limits (their number is the joint count, at most [`MAX_JOINTS`]).
    pub fn new(limits: &[JointLimits], cfg: LimiterConfig) -> Self {
        let mut l = [JointLimits::default(); MAX_JOINTS];
        let n = limits.len().min(MAX_JOINTS);
        l[..n].copy_from_slice(&limits[..n]);
        Self {
            n,
            limits: l,
            cfg,
            keepout: None,
        }
    }

    /// The same limiter with the keep-out checks ([`super::keepout`]).
    pub fn with_keepout(mut self, keepout: Keepout) -> Self {
        self.keepout = Some(Box::new(keepout));
        self
    }

    pub fn keepout(&self) -> Option<&Keepout> {
        self.keepout.as_deref()
    }

    pub fn config(&self) -> &LimiterConfig {
        &self.cfg
    }
    pub fn limits(&self) -> &[JointLimits] {
        &self.limits[..self.n]
    }

    /// Limit `torque` in place; returns the number of clamps this cycle.
    pub fn apply(
        &self,
        input: &LimiterInput<'_>,
        torque: &mut JointVec,
        stats: &mut LimiterStats,
    ) -> u64 {
        let mut scratch = [0u8; MAX_JOINTS];
        self.apply_flagged(input, torque, stats, &mut scratch)
    }

    /// [`Self::apply`], also telling per joint what acted on it ([`flags`] bits; joints beyond
    /// the arm's get 0).
    pub fn apply_flagged(
        &self,
        input: &LimiterInput<'_>,
        torque: &mut JointVec,
        stats: &mut LimiterStats,
        joint_flags: &mut [u8; MAX_JOINTS],
    ) -> u64 {
        *joint_flags = [0; MAX_JOINTS];
        let before = stats.total();
        stats.cycles += 1;
        let n = self.n.min(torque.len());
        let c = &self.cfg;
        let q = |k: usize| input.q.get(k).copied().filter(|x| x.is_finite());
        let qd = |k: usize| {
            input
                .qd
                .get(k)
                .copied()
                .filter(|x| x.is_finite())
                .unwrap_or(0.0)
        };

        if !torque.iter().all(|t| t.is_finite()) {
            for t in torque.iter_mut() {
                *t = 0.0;
            }
            stats.non_finite += 1;
            for f in joint_flags.iter_mut().take(n) {
                *f |= flags::NON_FINITE;
            }
        }

        if let Some(jac) = input.jacobian.filter(|j| j.iter().all(|x| x.is_finite())) {
            let mut extra = Vector3::zeros();
            // contact: the push is minus the environment's force on the tool
            if let Some(f) = input
                .contact_force_n
                .filter(|f| f.iter().all(|x| x.is_finite()))
            {
                let push = f.norm();
                if push > c.max_contact_force_n && push > 0.0 {
                    let normal = -f / push; // into the surface
                    extra -= normal * (c.contact_backoff_gain * (push - c.max_contact_force_n));
                    stats.contact_force += 1;
                }
            }
            let mut v = Vector3::zeros();
            for k in 0..n {
                v += Vector3::new(jac[(0, k)], jac[(1, k)], jac[(2, k)]) * qd(k);
            }
            let speed = v.norm();
            if speed > c.max_tool_speed_m_s && speed > 0.0 {
                extra -= v * (c.tool_speed_damping * (speed - c.max_tool_speed_m_s) / speed);
                stats.tool_speed += 1;
            }
            if extra != Vector3::zeros() {
                for k in 0..n {
                    let add = jac[(0, k)] * extra.x + jac[(1, k)] * extra.y + jac[(2, k)] * extra.z;
                    torque[k] += add;
                    if add != 0.0 {
                        joint_flags[k] |= flags::TASK;
                    }
                }
            }
        }

        for k in 0..n {
            let l = &self.limits[k];
            let v = qd(k);
            if l.has_velocity_limits {
                let soft = c.velocity_soft_fraction.clamp(0.0, 1.0) * l.max_velocity;
                if v.abs() > soft && torque[k] * v > 0.0 {
                    // at most the torque along the motion: a damping that reverses it swings a
                    // light joint on a slow loop past the limit the other way in one cycle
                    // (the Alpha 5's wrist at 47 Hz: ±4 N·m on 0.01 kg·m², 2-4 rad/s)
                    let brake = (c.velocity_damping * (v.abs() - soft)).min(torque[k].abs());
                    torque[k] -= brake * v.signum();
                    stats.velocity += 1;
                    joint_flags[k] |= flags::VELOCITY;
                }
            }
            if let (true, Some(qk)) = (l.has_position_limits, q(k)) {
                let m = c.position_margin.max(1e-9);
                let to_hi = l.max_position - qk;
                let to_lo = qk - l.min_position;
                let mut hit = false;
                if to_hi < m {
                    joint_flags[k] |= flags::POSITION_MAX;
                }
                if to_lo < m {
                    joint_flags[k] |= flags::POSITION_MIN;
                }
                if to_hi < m && torque[k] > 0.0 {
                    torque[k] *= (to_hi / m).clamp(0.0, 1.0);
                    hit = true;
                }
                if to_lo < m && torque[k] < 0.0 {
                    torque[k] *= (to_lo / m).clamp(0.0, 1.0);
                    hit = true;
                }
                if (to_hi < 0.0 && v > 0.0) || (to_lo < 0.0 && v < 0.0) {
                    torque[k] -= c.position_damping * v;
                    hit = true;
                }
                if hit {
                    stats.position += 1;
                }
            }
            if l.has_effort_limits && torque[k].abs() > l.max_effort {
                torque[k] = torque[k].clamp(-l.max_effort, l.max_effort);
                stats.effort += 1;
                joint_flags[k] |= flags::EFFORT;
            }
            if !torque[k].is_finite() {
                torque[k] = 0.0;
                stats.non_finite += 1;
                joint_flags[k] |= flags::NON_FINITE;
            }
        }
        stats.total() - before
    }

    /// Limit the joint velocities `velocity` (rad/s, model order) in place, the velocity form
    /// of [`Self::apply_flagged`] (see the module doc); returns the number of clamps this
    /// cycle. `input.qd` is not read: the command itself is what is limited.
    pub fn apply_velocity(
        &self,
        input: &LimiterInput<'_>,
        velocity: &mut JointVec,
        stats: &mut LimiterStats,
        joint_flags: &mut [u8; MAX_JOINTS],
    ) -> u64 {
        *joint_flags = [0; MAX_JOINTS];
        let before = stats.total();
        stats.cycles += 1;
        let n = self.n.min(velocity.len());
        let c = &self.cfg;
        let q = |k: usize| input.q.get(k).copied().filter(|x| x.is_finite());

        if !velocity.iter().all(|v| v.is_finite()) {
            for v in velocity.iter_mut() {
                *v = 0.0;
            }
            stats.non_finite += 1;
            for f in joint_flags.iter_mut().take(n) {
                *f |= flags::NON_FINITE;
            }
        }

        if let Some(jac) = input.jacobian.filter(|j| j.iter().all(|x| x.is_finite())) {
            let col = |k: usize| Vector3::new(jac[(0, k)], jac[(1, k)], jac[(2, k)]);
            let tool_v = |v: &JointVec| (0..n).fold(Vector3::zeros(), |a, k| a + col(k) * v[k]);
            // contact: no tool velocity into the surface, and a back-off along the normal, by
            // the minimum-norm joint velocity along Jᵀ n (n·J Jᵀ n = |Jᵀ n|²)
            if let Some(f) = input
                .contact_force_n
                .filter(|f| f.iter().all(|x| x.is_finite()))
            {
                let push = f.norm();
                if push > c.max_contact_force_n && push > 0.0 {
                    let normal = -f / push; // into the surface
                    let mut jtn = [0.0; MAX_JOINTS];
                    let mut norm2 = 0.0;
                    for k in 0..n {
                        jtn[k] = col(k).dot(&normal);
                        norm2 += jtn[k] * jtn[k];
                    }
                    if norm2 > 1e-12 {
                        let into = tool_v(velocity).dot(&normal).max(0.0);
                        let back = c.contact_backoff_speed_m_s_per_n.max(0.0)
                            * (push - c.max_contact_force_n);
                        let a = (into + back) / norm2;
                        for k in 0..n {
                            velocity[k] -= a * jtn[k];
                            if jtn[k] != 0.0 {
                                joint_flags[k] |= flags::TASK;
                            }
                        }
                    }
                    stats.contact_force += 1;
                }
            }
            let speed = tool_v(velocity).norm();
            if speed > c.max_tool_speed_m_s && speed > 0.0 {
                let scale = (c.max_tool_speed_m_s / speed).clamp(0.0, 1.0);
                for k in 0..n {
                    velocity[k] *= scale;
                    joint_flags[k] |= flags::TASK;
                }
                stats.tool_speed += 1;
            }
        }

        // one scale for all the joints: the largest that keeps each within its limit
        let mut scale: f64 = 1.0;
        for k in 0..n {
            let l = &self.limits[k];
            if l.has_velocity_limits && velocity[k].abs() > l.max_velocity {
                scale = scale.min(l.max_velocity.max(0.0) / velocity[k].abs());
                stats.velocity += 1;
                joint_flags[k] |= flags::VELOCITY;
            }
        }
        for k in 0..n {
            let l = &self.limits[k];
            if scale < 1.0 {
                velocity[k] *= scale;
                // rounding: never a hair above the limit
                if l.has_velocity_limits {
                    velocity[k] = velocity[k].clamp(-l.max_velocity, l.max_velocity);
                }
            }
            if let (true, Some(qk)) = (l.has_position_limits, q(k)) {
                let m = c.position_margin.max(1e-9);
                let to_hi = l.max_position - qk;
                let to_lo = qk - l.min_position;
                let mut hit = false;
                if to_hi < m {
                    joint_flags[k] |= flags::POSITION_MAX;
                    if velocity[k] > 0.0 {
                        velocity[k] *= (to_hi / m).clamp(0.0, 1.0);
                        hit = true;
                    }
                }
                if to_lo < m {
                    joint_flags[k] |= flags::POSITION_MIN;
                    if velocity[k] < 0.0 {
                        velocity[k] *= (to_lo / m).clamp(0.0, 1.0);
                        hit = true;
                    }
                }
                if hit {
                    stats.position += 1;
                }
            }
            if !velocity[k].is_finite() {
                velocity[k] = 0.0;
                stats.non_finite += 1;
                joint_flags[k] |= flags::NON_FINITE;
            }
        }
        stats.total() - before
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lim() -> Limiter {
        let l = JointLimits::default()
            .with_position(-1.0, 1.0)
            .with_velocity(2.0)
            .with_effort(10.0);
        Limiter::new(&[l, l], LimiterConfig::default())
    }

    #[test]
    fn inside_every_limit_nothing_changes() {
        let l = lim();
        let q = JointVec::from_slice(&[0.0, 0.2]).unwrap();
        let qd = JointVec::from_slice(&[0.5, -0.5]).unwrap();
        let mut t = JointVec::from_slice(&[3.0, -4.0]).unwrap();
        let mut s = LimiterStats::default();
        let input = LimiterInput {
            q: &q,
            qd: &qd,
            jacobian: None,
            contact_force_n: None,
        };
        assert_eq!(l.apply(&input, &mut t, &mut s), 0);
        assert_eq!(&t[..], &[3.0, -4.0]);
        assert_eq!(s.cycles, 1);
    }

    #[test]
    fn each_clamp_acts_and_is_counted_and_flagged() {
        let l = lim();
        let mut s = LimiterStats::default();
        let mut f = [0u8; MAX_JOINTS];
        // effort
        let q = JointVec::from_slice(&[0.0, 0.0]).unwrap();
        let z = JointVec::zeros(2);
        let mut t = JointVec::from_slice(&[50.0, -50.0]).unwrap();
        let input = LimiterInput {
            q: &q,
            qd: &z,
            jacobian: None,
            contact_force_n: None,
        };
        l.apply_flagged(&input, &mut t, &mut s, &mut f);
        assert_eq!(&t[..], &[10.0, -10.0]);
        assert_eq!(s.effort, 2);
        assert_eq!(f[..3], [flags::EFFORT, flags::EFFORT, 0]);
        // position: 0.025 from the limit at +1 with a margin of 0.05, the push is halved; away
        // from the limit it is untouched (but the joint is flagged as at its limit)
        let q = JointVec::from_slice(&[0.975, -0.99]).unwrap();
        let mut t = JointVec::from_slice(&[4.0, 4.0]).unwrap();
        let input = LimiterInput { q: &q, ..input };
        l.apply_flagged(&input, &mut t, &mut s, &mut f);
        assert!((t[0] - 2.0).abs() < 1e-9 && t[1] == 4.0, "{t:?}");
        assert_eq!(s.position, 1);
        assert_eq!(f[..2], [flags::POSITION_MAX, flags::POSITION_MIN], "{f:?}");
        // velocity: moving at 1.95 rad/s (soft from 1.8) with torque along the motion
        let qd = JointVec::from_slice(&[1.95, 0.0]).unwrap();
        let q = JointVec::zeros(2);
        let mut t = JointVec::from_slice(&[4.0, 0.0]).unwrap();
        let input = LimiterInput {
            q: &q,
            qd: &qd,
            ..input
        };
        l.apply_flagged(&input, &mut t, &mut s, &mut f);
        assert!(t[0] < 4.0);
        assert_eq!(s.velocity, 1);
        assert_eq!(
            f[..2],
            [flags::VELOCITY, 0],
            "the flags are this cycle's only"
        );
        // NaN
        let mut t = JointVec::from_slice(&[f64::NAN, 1.0]).unwrap();
        l.apply_flagged(&input, &mut t, &mut s, &mut f);
        assert_eq!(&t[..], &[0.0, 0.0]);
        assert_eq!(s.non_finite, 1);
        assert_eq!(f[1], flags::NON_FINITE);
    }

    /// A light joint on a slow loop: 20 N·m·s/rad against 1.2 rad/s over the soft limit was
    /// −23.5 N·m where the law asked 0.5 N·m along the motion, which swings the joint past its
    /// limit the other way within one cycle. The clamp stops the push; it never reverses it.
    #[test]
    fn the_velocity_clamp_stops_the_push_along_the_motion_and_never_reverses_it() {
        let l = lim();
        let mut s = LimiterStats::default();
        let q = JointVec::zeros(2);
        let qd = JointVec::from_slice(&[3.0, -1.85]).unwrap();
        let mut t = JointVec::from_slice(&[0.5, -6.0]).unwrap();
        let input = LimiterInput {
            q: &q,
            qd: &qd,
            jacobian: None,
            contact_force_n: None,
        };
        l.apply(&input, &mut t, &mut s);
        assert_eq!(t[0], 0.0, "{t:?}");
        // a small excess with a large push: damped by its excess alone (20 x 0.05 = 1 N·m)
        assert!((t[1] + 5.0).abs() < 1e-9, "{t:?}");
        assert_eq!(s.velocity, 2);
    }

    #[test]
    fn velocity_commands_are_clamped_to_the_limits_and_the_envelope_and_counted() {
        let l = lim();
        let mut s = LimiterStats::default();
        let mut f = [0u8; MAX_JOINTS];
        let z = JointVec::zeros(2);
        // inside every limit: unchanged
        let q = JointVec::from_slice(&[0.0, 0.2]).unwrap();
        let input = LimiterInput {
            q: &q,
            qd: &z,
            jacobian: None,
            contact_force_n: None,
        };
        let mut v = JointVec::from_slice(&[1.5, -1.5]).unwrap();
        assert_eq!(l.apply_velocity(&input, &mut v, &mut s, &mut f), 0);
        assert_eq!(&v[..], &[1.5, -1.5]);
        // above the 2 rad/s limit: both scaled by the same factor, the faster to its limit
        let mut v = JointVec::from_slice(&[5.0, -3.0]).unwrap();
        l.apply_velocity(&input, &mut v, &mut s, &mut f);
        assert!(
            (v[0] - 2.0).abs() < 1e-12 && (v[1] + 1.2).abs() < 1e-12,
            "{v:?}"
        );
        assert_eq!(s.velocity, 2);
        assert_eq!(f[..2], [flags::VELOCITY, flags::VELOCITY]);
        // one joint too fast slows the other with it
        let mut v = JointVec::from_slice(&[4.0, 1.0]).unwrap();
        l.apply_velocity(&input, &mut v, &mut s, &mut f);
        assert!(
            (v[0] - 2.0).abs() < 1e-12 && (v[1] - 0.5).abs() < 1e-12,
            "{v:?}"
        );
        assert_eq!(s.velocity, 3);
        assert_eq!(f[..2], [flags::VELOCITY, 0]);
        // 0.025 from +1 (margin 0.05): the velocity toward it halved; away from the limit it
        // is untouched; past the limit nothing further goes
        let q = JointVec::from_slice(&[0.975, 1.02]).unwrap();
        let input = LimiterInput { q: &q, ..input };
        let mut v = JointVec::from_slice(&[1.0, 0.5]).unwrap();
        l.apply_velocity(&input, &mut v, &mut s, &mut f);
        assert!((v[0] - 0.5).abs() < 1e-12 && v[1] == 0.0, "{v:?}");
        assert_eq!(s.position, 2);
        let mut v = JointVec::from_slice(&[-1.0, -0.5]).unwrap();
        l.apply_velocity(&input, &mut v, &mut s, &mut f);
        assert_eq!(&v[..], &[-1.0, -0.5], "away from the limit");
        assert_eq!(s.position, 2);
        // NaN: all zero
        let mut v = JointVec::from_slice(&[f64::NAN, 1.0]).unwrap();
        l.apply_velocity(&input, &mut v, &mut s, &mut f);
        assert_eq!(&v[..], &[0.0, 0.0]);
        assert_eq!(s.non_finite, 1);
        assert_eq!(s.cycles, 6);
    }

    #[test]
    fn a_velocity_into_too_much_contact_force_is_removed_and_backs_off_and_speed_is_scaled() {
        let l = Limiter::new(&[JointLimits::default(); 3], LimiterConfig::default());
        let mut jac = Jacobian::zeros();
        for k in 0..3 {
            jac[(k, k)] = 1.0;
        }
        let q = JointVec::zeros(3);
        let mut s = LimiterStats::default();
        let mut f = [0u8; MAX_JOINTS];
        // pushing along −z into a surface that pushes back with 60 N (limit 40)
        let mut v = JointVec::from_slice(&[0.01, 0.0, -0.05]).unwrap();
        let input = LimiterInput {
            q: &q,
            qd: &q,
            jacobian: Some(&jac),
            contact_force_n: Some(Vector3::new(0.0, 0.0, 60.0)),
        };
        l.apply_velocity(&input, &mut v, &mut s, &mut f);
        let back = LimiterConfig::default().contact_backoff_speed_m_s_per_n * 20.0;
        assert!((v[2] - back).abs() < 1e-12, "backs off along +z: {v:?}");
        assert_eq!(v[0], 0.01, "across the normal untouched");
        assert_eq!(s.contact_force, 1);
        // 1 m/s along x, limit 0.5: scaled to 0.5
        let mut v = JointVec::from_slice(&[1.0, 0.0, 0.0]).unwrap();
        let input = LimiterInput {
            contact_force_n: None,
            ..input
        };
        l.apply_velocity(&input, &mut v, &mut s, &mut f);
        assert!((v[0] - 0.5).abs() < 1e-12, "{v:?}");
        assert_eq!(s.tool_speed, 1);
    }

    #[test]
    fn too_much_contact_force_backs_off_along_the_normal_and_speed_is_damped() {
        let l = Limiter::new(&[JointLimits::default(); 3], LimiterConfig::default());
        // a Jacobian that maps joint k to tool axis k
        let mut jac = Jacobian::zeros();
        for k in 0..3 {
            jac[(k, k)] = 1.0;
        }
        let q = JointVec::zeros(3);
        let qd = JointVec::zeros(3);
        let mut s = LimiterStats::default();
        // the surface pushes back with 60 N along +z: the tool pushes along −z
        let mut t = JointVec::zeros(3);
        let input = LimiterInput {
            q: &q,
            qd: &qd,
            jacobian: Some(&jac),
            contact_force_n: Some(Vector3::new(0.0, 0.0, 60.0)),
        };
        let mut f = [0u8; MAX_JOINTS];
        l.apply_flagged(&input, &mut t, &mut s, &mut f);
        assert!((t[2] - 40.0).abs() < 1e-9, "back off along +z: {t:?}");
        assert_eq!(s.contact_force, 1);
        assert_eq!(
            f[..3],
            [0, 0, flags::TASK],
            "only the joint the back-off moves: {f:?}"
        );
        // 1 m/s along x, limit 0.5: a force against it
        let qd = JointVec::from_slice(&[1.0, 0.0, 0.0]).unwrap();
        let mut t = JointVec::zeros(3);
        let input = LimiterInput {
            qd: &qd,
            contact_force_n: None,
            ..input
        };
        l.apply(&input, &mut t, &mut s);
        assert!((t[0] + 100.0).abs() < 1e-9, "{t:?}");
        assert_eq!(s.tool_speed, 1);
    }
}
