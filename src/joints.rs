//! The joint types every layer shares: the model, the control laws, the drivers and the
//! simulator meet here, never inside each other's modules.
//!
//! - [`JointVec`]: one fixed-size vector of joint values (`n` meaningful entries, no heap), the
//!   shape joint data takes at every boundary. Its length is fixed when it is made, so code that
//!   takes one needs no per-call length check.
//! - [`JointState`], [`ArmState`], [`JointCommand`], [`ArmMode`]: what a bus reads and writes.
//! - [`JointLimits`]: position, velocity, effort and current limits with has-flags (as in
//!   ros2_control's `joint_limits`), and the one place commands are clamped to them.
//! - [`Transmission`]: device units <-> joint units, and motor current <-> joint torque.
//! - [`wrap_into`], [`nearest_period`], [`JointLimits::nearest_turn`]: angles of continuous
//!   joints, which are the same modulo a turn.
//!
//! Everything is SI: rad, rad/s, N·m, A (m, m/s and N for a linear joint such as the jaws).

use std::ops::{Deref, DerefMut};
use std::time::Instant;

use crate::model::MAX_DOF;

/// Most joints one bus addresses: the arm's joints and its jaws (Bravo 7: six rotary joints and
/// the jaws). A [`JointVec`] holds as many, so bus-order and model-order vectors are one type.
pub const MAX_JOINTS: usize = 8;

// Bus-order and model-order vectors share one type: the two bounds must be the same number.
const _: () = assert!(MAX_JOINTS == MAX_DOF);

/// A vector of `len()` joint values (at most [`MAX_JOINTS`]), stored inline.
///
/// It dereferences to the slice of its `len()` entries; the entries past `len()` are kept at zero.
#[derive(Clone, Copy, PartialEq)]
pub struct JointVec {
    n: usize,
    v: [f64; MAX_JOINTS],
}

impl std::fmt::Debug for JointVec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list().entries(self.iter()).finish()
    }
}

impl serde::Serialize for JointVec {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeSeq;
        let mut seq = s.serialize_seq(Some(self.n))?;
        for x in self.iter() {
            seq.serialize_element(x)?;
        }
        seq.end()
    }
}

impl JointVec {
    /// `n` zeros. `n` is clamped to [`MAX_JOINTS`] (callers size it from a validated joint map).
    pub const fn zeros(n: usize) -> Self {
        let n = if n > MAX_JOINTS { MAX_JOINTS } else { n };
        Self {
            n,
            v: [0.0; MAX_JOINTS],
        }
    }

    /// `n` copies of `x`.
    pub fn repeat(n: usize, x: f64) -> Self {
        let mut out = Self::zeros(n);
        out.fill(x);
        out
    }

    /// The values of `s`; `None` when it has more than [`MAX_JOINTS`] entries.
    pub fn from_slice(s: &[f64]) -> Option<Self> {
        if s.len() > MAX_JOINTS {
            return None;
        }
        let mut out = Self::zeros(s.len());
        out.v[..s.len()].copy_from_slice(s);
        Some(out)
    }

    /// The first `n` entries of a padded array (the model's `[f64; MAX_DOF]` outputs).
    pub fn from_array(a: &[f64; MAX_JOINTS], n: usize) -> Self {
        let mut out = Self::zeros(n);
        let n = out.n;
        out.v[..n].copy_from_slice(&a[..n]);
        out
    }

    /// The padded array (entries past `len()` are zero).
    pub fn as_array(&self) -> &[f64; MAX_JOINTS] {
        &self.v
    }

    /// Every entry finite.
    pub fn is_finite(&self) -> bool {
        self.iter().all(|x| x.is_finite())
    }

    /// The largest absolute entry (0 when empty).
    pub fn max_abs(&self) -> f64 {
        self.iter().fold(0.0, |m, x| m.max(x.abs()))
    }
}

impl Deref for JointVec {
    type Target = [f64];
    fn deref(&self) -> &[f64] {
        &self.v[..self.n]
    }
}

impl DerefMut for JointVec {
    fn deref_mut(&mut self) -> &mut [f64] {
        &mut self.v[..self.n]
    }
}

/// The kind of set-point a joint is commanded with.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum JointCommand {
    /// Motor current in A (the default torque interface: torque = current × output torque
    /// constant).
    Current(f64),
    /// Joint torque in N·m (N for a linear joint), sent as such to devices that have a torque
    /// mode (`[bus] torque_interface = "torque"`, Bravo MKII only): no torque-constant
    /// conversion.
    Torque(f64),
    /// Joint velocity in rad/s (m/s for the jaws).
    Velocity(f64),
    /// Joint position in rad (m for the jaws).
    Position(f64),
    /// Leave this joint as it is this cycle.
    None,
}

/// The bus-wide mode the arm is put in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArmMode {
    /// Accepting commands (the control mode follows the commands written).
    Enabled,
    /// Motors off; on BPL the device ignores control packets.
    Disabled,
    /// Holding the present position with the device's own loop (a safe state).
    Hold,
    /// Back-drivable, no torque (a safe state).
    Passive,
}

/// One joint's measured state. `stale` is true when this cycle's read did not refresh it; the
/// values are then the last ones received, stamped with the time they arrived.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct JointState {
    /// rad (m for the jaws)
    pub position: f64,
    /// rad/s (m/s for the jaws)
    pub velocity: f64,
    /// motor current, A
    pub current_a: f64,
    #[serde(skip)]
    pub stamp: Option<Instant>,
    pub stale: bool,
}

impl Default for JointState {
    fn default() -> Self {
        Self {
            position: 0.0,
            velocity: 0.0,
            current_a: 0.0,
            stamp: None,
            stale: true,
        }
    }
}

/// The state of every joint on the bus, in BUS order (the order of `[bus].joints`). The
/// configuration's [`JointMap`](crate::config::JointMap) turns it into model order.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ArmState {
    pub n: usize,
    pub joints: [JointState; MAX_JOINTS],
}

impl Default for ArmState {
    fn default() -> Self {
        Self {
            n: 0,
            joints: [JointState::default(); MAX_JOINTS],
        }
    }
}

impl ArmState {
    pub fn joints(&self) -> &[JointState] {
        &self.joints[..self.n]
    }
    /// True when no joint is stale.
    pub fn all_fresh(&self) -> bool {
        self.joints().iter().all(|j| !j.stale)
    }
}

/// Which limit a clamp acted on (for the counters the limiter reports).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Clamped {
    pub position: bool,
    pub velocity: bool,
    pub effort: bool,
    pub current: bool,
}

impl Clamped {
    pub fn any(&self) -> bool {
        self.position || self.velocity || self.effort || self.current
    }
}

/// One turn, rad.
pub const TURN_RAD: f64 = std::f64::consts::TAU;

/// `x` moved by whole periods into `[start, start + period)` (`period` > 0).
pub fn wrap_into(x: f64, start: f64, period: f64) -> f64 {
    let w = start + (x - start).rem_euclid(period);
    // rem_euclid of a tiny negative rounds up to the period itself
    if w >= start + period {
        start
    } else {
        w
    }
}

/// `x + k·period` (k whole) nearest `from`; `x` itself when either is not finite.
pub fn nearest_period(x: f64, from: f64, period: f64) -> f64 {
    if !(x.is_finite() && from.is_finite()) {
        return x;
    }
    x + period * ((from - x) / period).round()
}

/// A joint's limits, each with its has-flag (a continuous joint has no position limits).
/// Units: rad, rad/s, N·m, A (m, m/s, N for a linear joint).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct JointLimits {
    /// A rotary joint that turns without end (the arm file's `continuous = true`): no
    /// position range, and its angles are the same modulo a turn.
    pub continuous: bool,
    pub has_position_limits: bool,
    pub min_position: f64,
    pub max_position: f64,
    pub has_velocity_limits: bool,
    pub max_velocity: f64,
    pub has_effort_limits: bool,
    pub max_effort: f64,
    pub has_current_limits: bool,
    pub max_current: f64,
}

impl Default for JointLimits {
    /// No limits at all.
    fn default() -> Self {
        Self {
            continuous: false,
            has_position_limits: false,
            min_position: f64::NEG_INFINITY,
            max_position: f64::INFINITY,
            has_velocity_limits: false,
            max_velocity: f64::INFINITY,
            has_effort_limits: false,
            max_effort: f64::INFINITY,
            has_current_limits: false,
            max_current: f64::INFINITY,
        }
    }
}

impl JointLimits {
    /// A continuous joint: no position range.
    pub fn continuous(mut self) -> Self {
        self.continuous = true;
        self.has_position_limits = false;
        self.min_position = f64::NEG_INFINITY;
        self.max_position = f64::INFINITY;
        self
    }
    /// Position limits `[lo, hi]` added (the joint is then not continuous).
    pub fn with_position(mut self, lo: f64, hi: f64) -> Self {
        self.continuous = false;
        self.has_position_limits = true;
        self.min_position = lo;
        self.max_position = hi;
        self
    }
    /// Velocity limit `±v` added.
    pub fn with_velocity(mut self, v: f64) -> Self {
        self.has_velocity_limits = true;
        self.max_velocity = v.abs();
        self
    }
    /// Effort limit `±e` added.
    pub fn with_effort(mut self, e: f64) -> Self {
        self.has_effort_limits = true;
        self.max_effort = e.abs();
        self
    }
    /// Current limit `±i` added.
    pub fn with_current(mut self, i: f64) -> Self {
        self.has_current_limits = true;
        self.max_current = i.abs();
        self
    }

    /// The way to `target` from `from` on this joint: for a continuous joint, `target` plus
    /// the whole turns that bring it nearest `from` (the shortest way round, at most half a
    /// turn; at exactly half a turn either way); any other joint's `target` unchanged.
    pub fn nearest_turn(&self, target: f64, from: f64) -> f64 {
        if self.continuous {
            nearest_period(target, from, TURN_RAD)
        } else {
            target
        }
    }

    /// The position range, when there is one.
    pub fn position_range(&self) -> Option<(f64, f64)> {
        self.has_position_limits
            .then_some((self.min_position, self.max_position))
    }

    pub fn clamp_position(&self, q: f64) -> f64 {
        if self.has_position_limits {
            q.clamp(self.min_position, self.max_position)
        } else {
            q
        }
    }
    pub fn clamp_velocity(&self, v: f64) -> f64 {
        if self.has_velocity_limits {
            v.clamp(-self.max_velocity, self.max_velocity)
        } else {
            v
        }
    }
    pub fn clamp_effort(&self, tau: f64) -> f64 {
        if self.has_effort_limits {
            tau.clamp(-self.max_effort, self.max_effort)
        } else {
            tau
        }
    }
    pub fn clamp_current(&self, i: f64) -> f64 {
        if self.has_current_limits {
            i.clamp(-self.max_current, self.max_current)
        } else {
            i
        }
    }

    /// `cmd` within these limits, and which limit acted. A non-finite value becomes
    /// [`JointCommand::None`] (nothing is sent rather than garbage) and counts as clamped.
    pub fn enforce(&self, cmd: JointCommand) -> (JointCommand, Clamped) {
        let mut c = Clamped::default();
        let out = match cmd {
            JointCommand::Current(i) if i.is_finite() => {
                let o = self.clamp_current(i);
                c.current = o != i;
                JointCommand::Current(o)
            }
            JointCommand::Torque(t) if t.is_finite() => {
                let o = self.clamp_effort(t);
                c.effort = o != t;
                JointCommand::Torque(o)
            }
            JointCommand::Velocity(v) if v.is_finite() => {
                let o = self.clamp_velocity(v);
                c.velocity = o != v;
                JointCommand::Velocity(o)
            }
            JointCommand::Position(p) if p.is_finite() => {
                let o = self.clamp_position(p);
                c.position = o != p;
                JointCommand::Position(o)
            }
            JointCommand::None => JointCommand::None,
            JointCommand::Current(_) => {
                c.current = true;
                JointCommand::None
            }
            JointCommand::Torque(_) => {
                c.effort = true;
                JointCommand::None
            }
            JointCommand::Velocity(_) => {
                c.velocity = true;
                JointCommand::None
            }
            JointCommand::Position(_) => {
                c.position = true;
                JointCommand::None
            }
        };
        (out, c)
    }
}

/// How one joint's device values and motor current relate to the joint's own values and
/// torque.
///
/// Positions: `joint = direction × scale × device + offset` (the device value already SI: the
/// codec converts mm, ticks, 0.229 rpm, ...). Rates carry direction and scale, not the offset.
/// Currents carry the direction only (the device's current is the motor's). Torque:
/// `τ = current × Kt × gear ratio × efficiency` at the joint. A torque sent as such (torque
/// mode) carries the direction and the scale: the device's torque is the one that does the
/// same work over the device's own motion, `τ_device = direction × scale × τ_joint`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Transmission {
    pub scale: f64,
    pub offset: f64,
    /// +1 or -1.
    pub direction: f64,
    /// Motor-side torque constant, N·m/A (0 where the joint's torque is not known, e.g. jaws).
    pub motor_torque_constant_nm_per_a: f64,
    pub gear_ratio: f64,
    pub efficiency: f64,
}

impl Default for Transmission {
    /// The identity mapping, with no torque constant.
    fn default() -> Self {
        Self {
            scale: 1.0,
            offset: 0.0,
            direction: 1.0,
            motor_torque_constant_nm_per_a: 0.0,
            gear_ratio: 1.0,
            efficiency: 1.0,
        }
    }
}

impl Transmission {
    /// A device mapping (scale, offset, direction) with no torque constant.
    pub fn device(scale: f64, offset: f64, direction: f64) -> Self {
        Self {
            scale,
            offset,
            direction,
            ..Self::default()
        }
    }

    /// Device (SI) position to joint position.
    pub fn position_from_device(&self, device: f64) -> f64 {
        self.direction * self.scale * device + self.offset
    }
    /// Joint position to device (SI) position.
    pub fn position_to_device(&self, joint: f64) -> f64 {
        (joint - self.offset) / (self.direction * self.scale)
    }
    /// Device velocity to joint velocity.
    pub fn rate_from_device(&self, device: f64) -> f64 {
        self.direction * self.scale * device
    }
    /// Joint velocity to device velocity.
    pub fn rate_to_device(&self, joint: f64) -> f64 {
        joint / (self.direction * self.scale)
    }
    /// Device current to the current in the joint's sense.
    pub fn current_from_device(&self, device_a: f64) -> f64 {
        self.direction * device_a
    }
    /// Current in the joint's sense to the device's.
    pub fn current_to_device(&self, joint_a: f64) -> f64 {
        self.direction * joint_a
    }

    /// Joint torque to the torque the device is told in torque mode (same work:
    /// `τ_j q̇_j = τ_d q̇_d` with `q̇_j = direction × scale × q̇_d`).
    pub fn torque_to_device(&self, joint_nm: f64) -> f64 {
        self.direction * self.scale * joint_nm
    }

    /// Joint torque per motor ampere: Kt × gear ratio × efficiency, N·m/A (0 when unknown).
    pub fn torque_per_amp_nm_per_a(&self) -> f64 {
        self.motor_torque_constant_nm_per_a * self.gear_ratio * self.efficiency
    }
    /// The joint torque a (joint-sense) motor current gives, N·m.
    pub fn torque_from_current(&self, current_a: f64) -> f64 {
        current_a * self.torque_per_amp_nm_per_a()
    }
    /// The (joint-sense) motor current for a joint torque, A; 0 when the torque constant is
    /// unknown (never a division by zero).
    pub fn current_for_torque(&self, torque_nm: f64) -> f64 {
        let k = self.torque_per_amp_nm_per_a();
        if k > 0.0 && k.is_finite() {
            torque_nm / k
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_vec_is_its_first_n_entries() {
        let mut v = JointVec::from_slice(&[1.0, -2.0, 3.0]).unwrap();
        assert_eq!(v.len(), 3);
        assert_eq!(&v[..], &[1.0, -2.0, 3.0]);
        v[1] = 5.0;
        assert_eq!(v.max_abs(), 5.0);
        assert_eq!(v.as_array()[3..], [0.0; MAX_JOINTS - 3]);
        assert!(JointVec::from_slice(&[0.0; MAX_JOINTS + 1]).is_none());
        assert_eq!(JointVec::zeros(MAX_JOINTS + 4).len(), MAX_JOINTS);
        let a = [7.0; MAX_JOINTS];
        assert_eq!(&JointVec::from_array(&a, 2)[..], &[7.0, 7.0]);
        assert!(!JointVec::from_slice(&[f64::NAN]).unwrap().is_finite());
        assert_eq!(serde_json::to_string(&v).unwrap(), "[1.0,5.0,3.0]");
    }

    #[test]
    fn limits_clamp_only_what_they_have() {
        let none = JointLimits::default();
        assert_eq!(none.clamp_position(1e9), 1e9);
        assert_eq!(none.position_range(), None);
        let l = JointLimits::default()
            .with_position(-1.0, 2.0)
            .with_velocity(0.5)
            .with_effort(-10.0)
            .with_current(3.0);
        assert_eq!(l.position_range(), Some((-1.0, 2.0)));
        assert_eq!(l.clamp_position(3.0), 2.0);
        assert_eq!(l.clamp_velocity(-0.7), -0.5);
        assert_eq!(l.clamp_effort(-11.0), -10.0);
        let (c, k) = l.enforce(JointCommand::Current(4.0));
        assert_eq!(c, JointCommand::Current(3.0));
        assert!(k.current && !k.position && k.any());
        let (c, k) = l.enforce(JointCommand::Position(0.5));
        assert_eq!(c, JointCommand::Position(0.5));
        assert!(!k.any());
        let (c, k) = l.enforce(JointCommand::Velocity(f64::NAN));
        assert_eq!(c, JointCommand::None);
        assert!(k.velocity);
        // a torque command is clamped to the effort limit, as a current one to the current limit
        let (c, k) = l.enforce(JointCommand::Torque(-12.5));
        assert_eq!(c, JointCommand::Torque(-10.0));
        assert!(k.effort && !k.current);
        let (c, k) = l.enforce(JointCommand::Torque(7.0));
        assert_eq!(c, JointCommand::Torque(7.0));
        assert!(!k.any());
        let (c, k) = l.enforce(JointCommand::Torque(f64::INFINITY));
        assert_eq!(c, JointCommand::None);
        assert!(k.effort);
        // without an effort limit nothing clamps it
        let (c, _) = JointLimits::default().enforce(JointCommand::Torque(1e6));
        assert_eq!(c, JointCommand::Torque(1e6));
        assert_eq!(l.enforce(JointCommand::None).0, JointCommand::None);
    }

    #[test]
    fn a_continuous_joint_goes_the_shortest_way_round_and_a_limited_one_does_not() {
        use std::f64::consts::PI;
        let c = JointLimits::default().with_velocity(0.5).continuous();
        assert!(c.continuous && !c.has_position_limits && c.has_velocity_limits);
        // a stow to 0 from a reading of 6.233 (D at -0.05 on a real Bravo): 0.05 rad, not a turn
        let from = (-0.05f64).rem_euclid(TURN_RAD);
        assert!((from - 6.233185).abs() < 1e-6);
        assert!((c.nearest_turn(0.0, from) - TURN_RAD).abs() < 1e-12);
        assert!((c.nearest_turn(0.0, -0.05) - 0.0).abs() < 1e-12);
        // G to 3.1416 from 10 rad (read 3.717): the turn nearest 10
        let g = c.nearest_turn(PI, 10.0);
        assert!((g - (PI + TURN_RAD)).abs() < 1e-12, "{g}");
        assert!((g - 10.0).abs() <= PI);
        // several turns away either side
        assert!((c.nearest_turn(0.1, -20.0) - (0.1 - 3.0 * TURN_RAD)).abs() < 1e-12);
        assert!((c.nearest_turn(-30.0, 0.0) - (-30.0 + 5.0 * TURN_RAD)).abs() < 1e-12);
        // not finite: unchanged
        assert!(c.nearest_turn(f64::NAN, 0.0).is_nan());
        assert_eq!(c.nearest_turn(1.0, f64::INFINITY), 1.0);
        // a limited joint and a joint with no limits that is not continuous: unchanged
        let l = JointLimits::default().with_position(0.0, 3.2);
        assert_eq!(l.nearest_turn(3.0, 10.0), 3.0);
        assert_eq!(JointLimits::default().nearest_turn(0.0, 6.2), 0.0);
        // limits given after continuous make it a limited joint
        assert!(!c.with_position(0.0, 1.0).continuous);
    }

    #[test]
    fn wrap_into_lands_in_the_half_open_turn() {
        assert_eq!(wrap_into(0.0, 0.0, TURN_RAD), 0.0);
        assert!((wrap_into(-0.05, 0.0, TURN_RAD) - (TURN_RAD - 0.05)).abs() < 1e-12);
        assert!((wrap_into(10.0, 0.0, TURN_RAD) - (10.0 - TURN_RAD)).abs() < 1e-12);
        assert_eq!(wrap_into(TURN_RAD, 0.0, TURN_RAD), 0.0);
        // a tiny negative does not come out as the period itself
        assert_eq!(wrap_into(-1e-18, 0.0, TURN_RAD), 0.0);
        let w = wrap_into(4.0, -std::f64::consts::PI, TURN_RAD);
        assert!((w - (4.0 - TURN_RAD)).abs() < 1e-12);
        assert!((nearest_period(0.2, 7.0, TURN_RAD) - (0.2 + TURN_RAD)).abs() < 1e-12);
    }

    #[test]
    fn transmission_round_trips_and_converts_torque() {
        let t = Transmission {
            scale: 2.0,
            offset: 0.3,
            direction: -1.0,
            motor_torque_constant_nm_per_a: 0.0134,
            gear_ratio: 120.0,
            efficiency: 0.8,
        };
        let q = 1.234;
        assert!((t.position_from_device(t.position_to_device(q)) - q).abs() < 1e-12);
        assert!((t.rate_from_device(t.rate_to_device(q)) - q).abs() < 1e-12);
        assert_eq!(t.position_from_device(0.0), 0.3);
        assert_eq!(t.current_from_device(1.0), -1.0);
        assert_eq!(t.current_to_device(t.current_from_device(0.7)), 0.7);
        let k = 0.0134 * 120.0 * 0.8;
        assert!((t.torque_per_amp_nm_per_a() - k).abs() < 1e-15);
        assert!((t.torque_from_current(2.0) - 2.0 * k).abs() < 1e-12);
        assert!((t.current_for_torque(t.torque_from_current(1.5)) - 1.5).abs() < 1e-12);
        assert_eq!(Transmission::default().current_for_torque(5.0), 0.0);
        // torque mode: direction and scale, no torque constant
        assert_eq!(t.torque_to_device(3.0), -6.0);
        assert_eq!(Transmission::default().torque_to_device(3.0), 3.0);
    }
}
