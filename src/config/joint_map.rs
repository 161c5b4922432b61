//! The joint map: the arm description's joints (model order, base to tip), the jaws and the
//! bus's joints (bus order) resolved into one another ONCE, at load, by name.
//!
//! Policy: the bus may list its joints in any order (a daisy chain's order is the wiring's, not
//! the kinematics'); each bus joint is matched to the arm's joint of the same name and the map
//! carries the permutation, so bus index `i` is never taken for model joint `i`. What cannot be
//! mapped is refused, naming the field and both values: a name the arm does not have, an arm
//! joint missing from the bus, a device id that differs from the arm description's, a `linear`
//! flag that does not fit the joint's role. The jaws are found by their role (the arm's `[jaw]`,
//! named `jaw` on the bus), wherever they sit on the bus; a bus without them is allowed.
//!
//! The map also carries the bus's torque interface and turns the law's joint torques into
//! per-joint commands ([`JointMap::torque_command`]): motor current through the torque
//! constant and gear ratio (the default), or the torque itself where the arm file declares a
//! torque mode and the bus chooses it; the per-joint limits apply either way.
//!
//! Continuous joints (the arm file's `continuous = true`) are unwrapped here, the one place
//! where every bus's readings become model positions: a real Bravo reports G, D and B in
//! [0, 2π) (shared/reference/README.md, "figures from real arms"). Each reading is taken to
//! the multi-turn angle nearest the previous one; the first to its representative in
//! (−π, π]. A gap (stale joints, a reconnect) does not start again: the angle nearest the
//! last one is the smallest motion that explains the new reading, and the executive's
//! targets, kept in the same multi-turn angles, stay valid. Position commands to those
//! joints go back into the device's own turn ([`JointMap::bus_commands`]). Velocities are the
//! devices' own, never differences of readings.

use std::path::Path;
use std::time::{Duration, Instant};

use serde::Serialize;

use super::Protocol;
use super::{ArmFile, BusConfig, FieldError, TorqueInterface, JAW_NAME};
use crate::joints::{
    nearest_period, wrap_into, ArmState, Clamped, JointCommand, JointLimits, JointVec,
    Transmission, MAX_JOINTS, TURN_RAD,
};

/// What a bus joint is to the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum JointRole {
    /// Joint `k` of the model (the arm description's `joint[k]`).
    Model(usize),
    /// The jaws.
    Jaw,
}

/// One bus joint, resolved.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MappedJoint {
    pub name: String,
    pub device_id: u8,
    /// Its index in `[bus].joints`.
    pub bus_index: usize,
    pub role: JointRole,
    /// Device units and motor current to joint units and torque.
    pub transmission: Transmission,
    pub limits: JointLimits,
}

/// The resolved joint map of one arm on one bus.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JointMap {
    dof: usize,
    /// How joint torques are commanded (`[bus] torque_interface`, allowed by the arm file).
    torque_interface: TorqueInterface,
    /// Bus order.
    joints: Vec<MappedJoint>,
    /// `model_to_bus[k]`: the bus index of model joint `k` (each joint's `bus_index` and `role`
    /// say the same for the printed form).
    #[serde(skip)]
    model_to_bus: [usize; MAX_JOINTS],
    #[serde(skip)]
    jaw: Option<usize>,
    /// Where a device's single turn starts, device rad: 0 on BPL (positions in [0, 2π)), −π
    /// on Dynamixel (position mode's ticks 0..4095 about the centre 2048 = 0 rad).
    #[serde(skip)]
    device_turn_start: f64,
    /// The continuous joints' multi-turn angles so far (model order).
    #[serde(skip)]
    turns: Turns,
}

/// The latest multi-turn angle of each continuous model joint, once it has been read.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Turns {
    last: [Option<f64>; MAX_JOINTS],
}

impl Default for Turns {
    fn default() -> Self {
        Self {
            last: [None; MAX_JOINTS],
        }
    }
}

impl Turns {
    /// Joint `k`'s reading `raw` (which the device wraps every `period`) as a multi-turn
    /// angle: the one nearest the previous, or the representative in (−period/2, period/2]
    /// the first time. A reading that is not finite is passed on and not kept.
    fn take(&mut self, k: usize, raw: f64, period: f64) -> f64 {
        if !raw.is_finite() {
            return raw;
        }
        let q = match self.last[k] {
            Some(prev) => nearest_period(raw, prev, period),
            None => -wrap_into(-raw, -0.5 * period, period),
        };
        self.last[k] = Some(q);
        q
    }
}

impl JointMap {
    /// Match `bus` to `arm`; `arm_file` names the arm description in the messages.
    pub fn resolve(arm: &ArmFile, bus: &BusConfig, arm_file: &Path) -> Result<Self, FieldError> {
        let dof = arm.joint.len();
        if dof > MAX_JOINTS {
            return Err(FieldError::new(
                "arm.file",
                format!("{}: {dof} joints, at most {MAX_JOINTS}", arm_file.display()),
            ));
        }
        if bus.torque_interface == TorqueInterface::Torque && !arm.capabilities.torque_mode {
            return Err(FieldError::new(
                "bus.torque_interface",
                format!(
                    "\"torque\", but the arm {} ({}) does not declare [capabilities] \
                     torque_mode = true (torque mode, MODE 0x30 / TORQUE 0x0B, exists on the \
                     Bravo MKII only); use \"current\", or declare it in the arm file if your \
                     arm has it",
                    arm.name,
                    arm_file.display()
                ),
            ));
        }
        let mut model_to_bus = [usize::MAX; MAX_JOINTS];
        let mut jaw = None;
        let mut joints = Vec::with_capacity(bus.joints.len());
        for (i, b) in bus.joints.iter().enumerate() {
            let field = |f: &str| format!("bus.joints[{i}].{f}");
            let (role, arm_id, transmission, limits) = if b.name == JAW_NAME {
                let Some(j) = &arm.jaw else {
                    return Err(FieldError::new(
                        field("name"),
                        format!(
                            "\"jaw\": the arm {} ({}) has no [jaw]",
                            arm.name,
                            arm_file.display()
                        ),
                    ));
                };
                if !b.linear {
                    return Err(FieldError::new(
                        field("linear"),
                        "false, but the jaws are a linear axis: set linear = true",
                    ));
                }
                jaw = Some(i);
                let limits = JointLimits::default()
                    .with_position(j.position_min_m, j.position_max_m)
                    .with_velocity(j.velocity_max_m_s)
                    .with_current(j.current_max_a);
                (JointRole::Jaw, j.device_id, b.transmission(), limits)
            } else {
                let Some(k) = arm.joint.iter().position(|j| j.name == b.name) else {
                    let mut known: Vec<&str> = arm.joint.iter().map(|j| j.name.as_str()).collect();
                    if arm.jaw.is_some() {
                        known.push(JAW_NAME);
                    }
                    return Err(FieldError::new(
                        field("name"),
                        format!(
                            "unknown joint {:?}: the arm {} has {}",
                            b.name,
                            arm.name,
                            known.join(", ")
                        ),
                    ));
                };
                if b.linear {
                    return Err(FieldError::new(
                        field("linear"),
                        format!(
                            "true, but joint {:?} is rotary (only the jaws are linear)",
                            b.name
                        ),
                    ));
                }
                let a = &arm.joint[k];
                model_to_bus[k] = i;
                let limits = a.limits();
                let transmission = Transmission {
                    motor_torque_constant_nm_per_a: a.motor_torque_constant_nm_per_a,
                    gear_ratio: a.gear_ratio,
                    efficiency: a.efficiency,
                    ..b.transmission()
                };
                (JointRole::Model(k), a.device_id, transmission, limits)
            };
            if b.device_id != arm_id {
                return Err(FieldError::new(
                    field("device_id"),
                    format!(
                        "{}, but {} gives joint {:?} device_id {arm_id}: a device id given twice must agree",
                        b.device_id,
                        arm_file.display(),
                        b.name
                    ),
                ));
            }
            joints.push(MappedJoint {
                name: b.name.clone(),
                device_id: b.device_id,
                bus_index: i,
                role,
                transmission,
                limits,
            });
        }
        for (k, j) in arm.joint.iter().enumerate() {
            if model_to_bus[k] == usize::MAX {
                return Err(FieldError::new(
                    "bus.joints",
                    format!(
                        "joint {:?} of the arm {} ({}) is not on the bus",
                        j.name,
                        arm.name,
                        arm_file.display()
                    ),
                ));
            }
        }
        Ok(Self {
            dof,
            torque_interface: bus.torque_interface,
            joints,
            model_to_bus,
            jaw,
            device_turn_start: device_turn_start(bus.protocol),
            turns: Turns::default(),
        })
    }

    /// A map from joints already resolved (bus order; each joint's `bus_index` is set to its
    /// place in `joints`): for a bus that is not described by a config file, such as the
    /// simulator's in-process arm. Every model joint `0..dof` must appear exactly once and
    /// the jaws at most once. Its devices count a turn as BPL's do, from 0.
    pub fn from_joints(
        torque_interface: TorqueInterface,
        mut joints: Vec<MappedJoint>,
    ) -> Result<Self, FieldError> {
        if joints.len() > MAX_JOINTS {
            return Err(FieldError::new(
                "joints",
                format!("{} joints, at most {MAX_JOINTS}", joints.len()),
            ));
        }
        let mut model_to_bus = [usize::MAX; MAX_JOINTS];
        let mut jaw = None;
        let mut dof = 0;
        for (i, j) in joints.iter_mut().enumerate() {
            j.bus_index = i;
            match j.role {
                JointRole::Jaw if jaw.is_none() => jaw = Some(i),
                JointRole::Jaw => {
                    return Err(FieldError::new(
                        format!("joints[{i}].role"),
                        "a second jaw (there is one at most)",
                    ))
                }
                JointRole::Model(k) if k < MAX_JOINTS && model_to_bus[k] == usize::MAX => {
                    model_to_bus[k] = i;
                    dof += 1;
                }
                JointRole::Model(k) => {
                    return Err(FieldError::new(
                        format!("joints[{i}].role"),
                        format!("model joint {k} given twice, or past {MAX_JOINTS}"),
                    ))
                }
            }
        }
        if let Some(k) = model_to_bus[..dof].iter().position(|&b| b == usize::MAX) {
            return Err(FieldError::new(
                "joints",
                format!("model joint {k} is missing ({dof} model joints given)"),
            ));
        }
        Ok(Self {
            dof,
            torque_interface,
            joints,
            model_to_bus,
            jaw,
            device_turn_start: device_turn_start(Protocol::Bpl),
            turns: Turns::default(),
        })
    }

    /// How joint torques are commanded on this bus.
    pub fn torque_interface(&self) -> TorqueInterface {
        self.torque_interface
    }

    /// Model joint `k`'s command for the law's torque `tau_nm`, within its limits, and which
    /// limit acted. Current interface: the torque clamped to the effort limit, converted to
    /// motor current (Kt × gear ratio × efficiency), clamped to the current limit. Torque
    /// interface: the torque clamped to the effort limit, sent as such. A non-finite torque
    /// gives [`JointCommand::None`]. The direction is the driver's (it applies the bus joint's
    /// mapping to currents and torques alike).
    pub fn torque_command(&self, k: usize, tau_nm: f64) -> (JointCommand, Clamped) {
        let j = self.model_joint(k);
        match self.torque_interface {
            TorqueInterface::Torque => j.limits.enforce(JointCommand::Torque(tau_nm)),
            TorqueInterface::Current => {
                let (tau, mut c) = match j.limits.enforce(JointCommand::Torque(tau_nm)) {
                    (JointCommand::Torque(t), c) => (t, c),
                    (_, c) => return (JointCommand::None, c),
                };
                let (cmd, ci) = j.limits.enforce(JointCommand::Current(
                    j.transmission.current_for_torque(tau),
                ));
                c.current = ci.current;
                (cmd, c)
            }
        }
    }

    /// Joints of the model (the jaws excluded).
    pub fn dof(&self) -> usize {
        self.dof
    }
    /// Joints on the bus (the jaws included when they are on it).
    pub fn bus_len(&self) -> usize {
        self.joints.len()
    }
    /// The bus joints, in bus order.
    pub fn bus_joints(&self) -> &[MappedJoint] {
        &self.joints
    }
    /// Model joint `k` (panics past [`JointMap::dof`], a programming error).
    pub fn model_joint(&self, k: usize) -> &MappedJoint {
        &self.joints[self.model_to_bus[k]]
    }
    /// The bus index of model joint `k`.
    pub fn bus_index(&self, k: usize) -> usize {
        self.model_to_bus[k]
    }
    /// The jaws, when they are on the bus.
    pub fn jaw(&self) -> Option<&MappedJoint> {
        self.jaw.map(|i| &self.joints[i])
    }
    /// The jaws' bus index, when they are on the bus.
    pub fn jaw_bus_index(&self) -> Option<usize> {
        self.jaw
    }

    /// The model joints' limits, in model order.
    pub fn model_limits(&self) -> [JointLimits; MAX_JOINTS] {
        let mut out = [JointLimits::default(); MAX_JOINTS];
        for (k, o) in out.iter_mut().enumerate().take(self.dof) {
            *o = self.model_joint(k).limits;
        }
        out
    }
    /// The model joints' transmissions, in model order.
    pub fn model_transmissions(&self) -> [Transmission; MAX_JOINTS] {
        let mut out = [Transmission::default(); MAX_JOINTS];
        for (k, o) in out.iter_mut().enumerate().take(self.dof) {
            *o = self.model_joint(k).transmission;
        }
        out
    }

    /// The model joints' positions, velocities and motor currents out of a bus-order state,
    /// continuous joints unwrapped (see the module's doc: the map keeps their turns from one
    /// call to the next). Returns true when every model joint is fresh.
    pub fn model_state(
        &mut self,
        s: &ArmState,
        q: &mut JointVec,
        qd: &mut JointVec,
        current_a: &mut JointVec,
    ) -> bool {
        self.model_state_aged(s, None, q, qd, current_a) == Freshness::Fresh
    }

    /// [`JointMap::model_state`], and with `held = Some((now, max_age))` a stale joint whose
    /// last sample is at most `max_age` old at `now` counts as usable ([`Freshness::Held`]).
    pub fn model_state_aged(
        &mut self,
        s: &ArmState,
        held: Option<(Instant, Duration)>,
        q: &mut JointVec,
        qd: &mut JointVec,
        current_a: &mut JointVec,
    ) -> Freshness {
        *q = JointVec::zeros(self.dof);
        *qd = JointVec::zeros(self.dof);
        *current_a = JointVec::zeros(self.dof);
        let mut out = Freshness::Fresh;
        for k in 0..self.dof {
            let b = self.model_to_bus[k];
            let j = &s.joints[b];
            let mj = &self.joints[b];
            q[k] = if mj.limits.continuous && b < s.n {
                // the device wraps every turn of its own: in joint units, a turn × scale
                let period = TURN_RAD * mj.transmission.scale.abs();
                self.turns.take(k, j.position, period)
            } else {
                j.position
            };
            qd[k] = j.velocity;
            current_a[k] = j.current_a;
            if b >= s.n {
                out = Freshness::Stale;
            } else if j.stale && out != Freshness::Stale {
                let recent = match (held, j.stamp) {
                    (Some((now, max)), Some(t)) => now.saturating_duration_since(t) <= max,
                    _ => false,
                };
                out = if recent {
                    Freshness::Held
                } else {
                    Freshness::Stale
                };
            }
        }
        out
    }

    /// Bus-order commands from model-order ones and the jaws' command (`None` leaves a joint
    /// as it is). Entries past [`JointMap::bus_len`] are set to `None`. A position for a
    /// continuous joint is moved by whole turns into the device's own turn.
    pub fn bus_commands(
        &self,
        model: &[JointCommand],
        jaw: JointCommand,
        out: &mut [JointCommand; MAX_JOINTS],
    ) {
        *out = [JointCommand::None; MAX_JOINTS];
        for (k, c) in model.iter().enumerate().take(self.dof) {
            let j = self.model_joint(k);
            out[self.model_to_bus[k]] = match *c {
                JointCommand::Position(p) if j.limits.continuous && p.is_finite() => {
                    let tr = &j.transmission;
                    let device =
                        wrap_into(tr.position_to_device(p), self.device_turn_start, TURN_RAD);
                    JointCommand::Position(tr.position_from_device(device))
                }
                c => c,
            };
        }
        if let Some(i) = self.jaw {
            out[i] = jaw;
        }
    }
}

/// Where a device of `protocol` starts its single turn, device rad.
fn device_turn_start(protocol: Protocol) -> f64 {
    match protocol {
        Protocol::Bpl => 0.0,
        Protocol::Dxl => -std::f64::consts::PI,
    }
}

/// How current a cycle's joint state is ([`JointMap::model_state_aged`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Freshness {
    /// Every model joint answered this cycle's request.
    Fresh,
    /// Some joint's reply is late, but its previous sample is recent enough to use.
    Held,
    /// Some joint has no usable sample.
    Stale,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{BusJoint, Protocol};
    use crate::joints::JointState;

    fn alpha5() -> ArmFile {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/arms/alpha5.toml");
        ArmFile::load(&p).unwrap_or_else(|e| panic!("{e}"))
    }

    fn bus(joints: &[(&str, u8)]) -> BusConfig {
        let mut b = BusConfig::new(Protocol::Bpl, "/dev/null", 115200);
        for (name, id) in joints {
            b = b.joint(if *name == "jaw" {
                BusJoint::jaw(*id)
            } else {
                BusJoint::new(name, *id)
            });
        }
        b
    }

    const FILE: &str = "arms/alpha5.toml";

    #[test]
    fn a_reversed_bus_maps_each_joint_to_its_model_index() {
        let arm = alpha5();
        // model order E D C B (ids 5 4 3 2), the jaws (1) first on the bus
        let b = bus(&[("jaw", 1), ("B", 2), ("C", 3), ("D", 4), ("E", 5)]);
        let mut map = JointMap::resolve(&arm, &b, Path::new(FILE)).unwrap();
        assert_eq!(map.dof(), 4);
        assert_eq!(map.bus_len(), 5);
        assert_eq!(map.jaw().map(|j| j.bus_index), Some(0));
        for (k, name) in ["E", "D", "C", "B"].iter().enumerate() {
            assert_eq!(map.model_joint(k).name, *name);
            assert_eq!(map.model_joint(k).role, JointRole::Model(k));
            assert_eq!(map.bus_index(k), 4 - k);
        }
        // a bus-order state becomes model order
        let mut s = ArmState {
            n: 5,
            ..ArmState::default()
        };
        for (i, j) in s.joints.iter_mut().enumerate().take(5) {
            *j = JointState {
                position: i as f64,
                velocity: 10.0 * i as f64,
                current_a: 0.1 * i as f64,
                stamp: None,
                stale: false,
            };
        }
        let (mut q, mut qd, mut ia) = (JointVec::zeros(0), JointVec::zeros(0), JointVec::zeros(0));
        assert!(map.model_state(&s, &mut q, &mut qd, &mut ia));
        assert_eq!(&q[..], &[4.0, 3.0, 2.0, 1.0]);
        assert_eq!(&qd[..], &[40.0, 30.0, 20.0, 10.0]);
        s.joints[0].stale = true; // the jaws' staleness does not matter to the model
        assert!(map.model_state(&s, &mut q, &mut qd, &mut ia));
        s.joints[4].stale = true; // E's does
        assert!(!map.model_state(&s, &mut q, &mut qd, &mut ia));
        // a late joint is usable at its previous sample while that is recent enough
        let now = Instant::now();
        let age = Duration::from_millis(8);
        let aged = |map: &mut JointMap,
                    s: &ArmState,
                    q: &mut JointVec,
                    qd: &mut JointVec,
                    ia: &mut JointVec| {
            map.model_state_aged(s, Some((now, age)), q, qd, ia)
        };
        assert_eq!(
            aged(&mut map, &s, &mut q, &mut qd, &mut ia),
            Freshness::Stale
        ); // no stamp
        s.joints[4].stamp = now.checked_sub(Duration::from_millis(5));
        assert_eq!(
            aged(&mut map, &s, &mut q, &mut qd, &mut ia),
            Freshness::Held
        );
        assert_eq!(q[0], 4.0); // E's previous sample
        assert_eq!(
            map.model_state_aged(&s, None, &mut q, &mut qd, &mut ia),
            Freshness::Stale
        );
        s.joints[2].stale = true; // another late joint, too old
        s.joints[2].stamp = now.checked_sub(Duration::from_millis(9));
        assert_eq!(
            aged(&mut map, &s, &mut q, &mut qd, &mut ia),
            Freshness::Stale
        );
        s.joints[2].stamp = now.checked_sub(Duration::from_millis(1));
        assert_eq!(
            aged(&mut map, &s, &mut q, &mut qd, &mut ia),
            Freshness::Held
        );
        s.joints[2].stale = false;
        s.joints[4].stale = false;
        assert_eq!(
            aged(&mut map, &s, &mut q, &mut qd, &mut ia),
            Freshness::Fresh
        );
        // model-order commands land on the right bus slots
        let model = [
            JointCommand::Current(1.0),
            JointCommand::Current(2.0),
            JointCommand::Current(3.0),
            JointCommand::Current(4.0),
        ];
        let mut out = [JointCommand::None; MAX_JOINTS];
        map.bus_commands(&model, JointCommand::Position(0.01), &mut out);
        assert_eq!(out[0], JointCommand::Position(0.01));
        assert_eq!(out[4], JointCommand::Current(1.0)); // E
        assert_eq!(out[1], JointCommand::Current(4.0)); // B
        assert_eq!(out[5], JointCommand::None);
    }

    fn bravo7() -> ArmFile {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/arms/bravo7.toml");
        ArmFile::load(&p).unwrap_or_else(|e| panic!("{e}"))
    }

    /// A fresh bus-order state of the Bravo's six joints (G F E D C B) at `positions`.
    fn bravo_state(positions: [f64; 6]) -> ArmState {
        let mut s = ArmState {
            n: 6,
            ..ArmState::default()
        };
        for (j, p) in s.joints.iter_mut().zip(positions) {
            *j = JointState {
                position: p,
                velocity: 0.01,
                current_a: 0.0,
                stamp: Some(Instant::now()),
                stale: false,
            };
        }
        s
    }

    #[test]
    fn continuous_joints_are_unwrapped_across_the_turn_and_commanded_in_the_devices_turn() {
        use std::f64::consts::TAU;
        let arm = bravo7();
        let b = bus(&[("G", 7), ("F", 6), ("E", 5), ("D", 4), ("C", 3), ("B", 2)]);
        let mut map = JointMap::resolve(&arm, &b, Path::new("arms/bravo7.toml")).unwrap();
        let continuous: Vec<bool> = (0..6)
            .map(|k| map.model_joint(k).limits.continuous)
            .collect();
        assert_eq!(continuous, [true, false, false, true, false, true]); // G, D, B
        let (mut q, mut qd, mut ia) = (JointVec::zeros(0), JointVec::zeros(0), JointVec::zeros(0));
        let read = |map: &mut JointMap, p: [f64; 6], q: &mut JointVec, qd: &mut JointVec| {
            let mut ia = JointVec::zeros(0);
            assert!(map.model_state(&bravo_state(p), q, qd, &mut ia));
        };
        // a real Bravo at D = B = -0.05 reads 6.233: the first reading is taken to (-pi, pi]
        let r = TAU - 0.05;
        read(&mut map, [3.0, 1.0, 1.5, r, 2.0, r], &mut q, &mut qd);
        assert!((q[3] + 0.05).abs() < 1e-12, "D {}", q[3]);
        assert!((q[5] + 0.05).abs() < 1e-12, "B {}", q[5]);
        assert!((q[0] - 3.0).abs() < 1e-12 && q[1] == 1.0 && q[4] == 2.0);
        assert_eq!(
            qd[3], 0.01,
            "the device's velocity, not a difference of readings"
        );
        // D across 0 upwards (6.233 -> 0.02 read): +0.07, not -6.21
        read(&mut map, [3.0, 1.0, 1.5, 0.02, 2.0, r], &mut q, &mut qd);
        assert!((q[3] - 0.02).abs() < 1e-12, "{}", q[3]);
        // and back down (0.02 -> 6.27 read): -0.033
        read(
            &mut map,
            [3.0, 1.0, 1.5, TAU - 0.013, 2.0, r],
            &mut q,
            &mut qd,
        );
        assert!((q[3] + 0.013).abs() < 1e-12, "{}", q[3]);
        // G past pi (3.0 -> 3.3) stays past it, and on round a whole turn and more
        let mut g = 3.0;
        for _ in 0..40 {
            g += 0.2;
            read(&mut map, [g % TAU, 1.0, 1.5, 0.0, 2.0, r], &mut q, &mut qd);
            assert!((q[0] - g).abs() < 1e-9, "G {} for {g}", q[0]);
        }
        assert!(q[0] > TAU + 3.0);
        // a limited joint is never moved by a turn: C read at 6.2 (out of its range) stays
        read(&mut map, [g % TAU, 1.0, 1.5, 0.0, 6.2, r], &mut q, &mut qd);
        assert_eq!(q[4], 6.2);
        // a missing reading (not finite) is passed on and not kept
        read(&mut map, [f64::NAN, 1.0, 1.5, 0.0, 2.0, r], &mut q, &mut qd);
        assert!(q[0].is_nan());
        read(&mut map, [g % TAU, 1.0, 1.5, 0.0, 2.0, r], &mut q, &mut qd);
        assert!((q[0] - g).abs() < 1e-9);
        // a stale joint's kept sample is the same angle, not another turn
        let mut s = bravo_state([g % TAU, 1.0, 1.5, TAU - 0.01, 2.0, r]);
        s.joints[3].stale = true;
        assert!(!map.model_state(&s, &mut q, &mut qd, &mut ia));
        assert!((q[3] + 0.01).abs() < 1e-12, "{}", q[3]);
        // a position for a continuous joint goes to the device in [0, 2pi); others as given
        let model = [
            JointCommand::Position(g),
            JointCommand::Position(1.0),
            JointCommand::Current(0.5),
            JointCommand::Position(-0.05),
            JointCommand::Position(2.0),
            JointCommand::Position(TAU),
        ];
        let mut out = [JointCommand::None; MAX_JOINTS];
        map.bus_commands(&model, JointCommand::None, &mut out);
        let pos = |c: JointCommand| match c {
            JointCommand::Position(p) => p,
            c => panic!("{c:?}"),
        };
        assert!((pos(out[0]) - g % TAU).abs() < 1e-9, "{:?}", out[0]);
        assert_eq!(out[1], JointCommand::Position(1.0));
        assert_eq!(out[2], JointCommand::Current(0.5));
        assert!((pos(out[3]) - (TAU - 0.05)).abs() < 1e-12);
        assert_eq!(out[4], JointCommand::Position(2.0));
        assert_eq!(pos(out[5]), 0.0);
        // a fresh map (a new run) starts again at the representative
        let mut fresh = JointMap::resolve(&arm, &b, Path::new("arms/bravo7.toml")).unwrap();
        read(
            &mut fresh,
            [g % TAU, 1.0, 1.5, 0.0, 2.0, r],
            &mut q,
            &mut qd,
        );
        assert!(q[0] > -std::f64::consts::PI && q[0] <= std::f64::consts::PI);
        // on Dynamixel the device's turn is its position mode's, [-pi, pi)
        let mut dxl = b.clone();
        dxl.protocol = Protocol::Dxl;
        let map = JointMap::resolve(&arm, &dxl, Path::new("arms/bravo7.toml")).unwrap();
        map.bus_commands(&model, JointCommand::None, &mut out);
        assert!((pos(out[3]) + 0.05).abs() < 1e-12);
        assert!((pos(out[0]) - (g % TAU - TAU)).abs() < 1e-9, "{:?}", out[0]);
    }

    #[test]
    fn a_map_from_resolved_joints_equals_the_resolved_one_and_refuses_gaps() {
        let arm = alpha5();
        let b = bus(&[("jaw", 1), ("B", 2), ("C", 3), ("D", 4), ("E", 5)]);
        let map = JointMap::resolve(&arm, &b, Path::new(FILE)).unwrap();
        let mut joints = map.bus_joints().to_vec();
        for j in &mut joints {
            j.bus_index = 99; // set again from the order
        }
        let again = JointMap::from_joints(map.torque_interface(), joints.clone()).unwrap();
        assert_eq!(again, map);
        assert_eq!(again.bus_index(0), 4, "E is last on the bus");
        // a model joint missing, one given twice, a second jaw: refused, naming the place
        let mut gap = joints.clone();
        gap.remove(2); // C, model joint 2
        let e = JointMap::from_joints(TorqueInterface::Current, gap).unwrap_err();
        assert!(e.message.contains("model joint"), "{e:?}");
        let mut twice = joints.clone();
        twice[1].role = JointRole::Model(0);
        let e = JointMap::from_joints(TorqueInterface::Current, twice).unwrap_err();
        assert_eq!(e.field, "joints[4].role", "{e:?}");
        let mut jaws = joints;
        jaws[2].role = JointRole::Jaw;
        let e = JointMap::from_joints(TorqueInterface::Current, jaws).unwrap_err();
        assert_eq!(e.field, "joints[2].role", "{e:?}");
    }

    #[test]
    fn transmissions_and_limits_come_from_both_files() {
        let arm = alpha5();
        let mut b = bus(&[("E", 5), ("D", 4), ("C", 3), ("B", 2), ("jaw", 1)]);
        b.joints[1].direction = -1.0;
        let map = JointMap::resolve(&arm, &b, Path::new(FILE)).unwrap();
        let d = map.model_joint(1);
        assert_eq!(d.transmission.direction, -1.0);
        let a = &arm.joint[1];
        assert!(
            (d.transmission.torque_per_amp_nm_per_a() - a.torque_per_amp_nm_per_a()).abs() < 1e-12
        );
        assert_eq!(d.limits.max_effort, a.effort_max_nm);
        assert_eq!(d.limits.max_current, a.current_max_a);
        let jaw = map.jaw().unwrap();
        assert_eq!(jaw.role, JointRole::Jaw);
        assert!(jaw.limits.has_position_limits && !jaw.limits.has_effort_limits);
    }

    #[test]
    fn torques_become_currents_by_default_and_torques_in_torque_mode() {
        let mut arm = alpha5();
        let b = bus(&[("jaw", 1), ("B", 2), ("C", 3), ("D", 4), ("E", 5)]);
        let map = JointMap::resolve(&arm, &b, Path::new(FILE)).unwrap();
        assert_eq!(map.torque_interface(), TorqueInterface::Current);
        // the default: the current for the torque, unchanged from what it always was
        let j = &arm.joint[1]; // D
        let k = j.torque_per_amp_nm_per_a();
        let tau = 0.2 * j.current_max_a * k; // well inside both limits
        let (c, clamped) = map.torque_command(1, tau);
        let JointCommand::Current(i) = c else {
            panic!("{c:?}")
        };
        assert!((i - tau / k).abs() < 1e-12, "{i}");
        assert!(!clamped.any());
        // beyond the effort limit: clamped there first, then to the current limit
        let (c, clamped) = map.torque_command(1, -10.0 * j.effort_max_nm);
        let expect = (-j.effort_max_nm / k).max(-j.current_max_a);
        assert_eq!(c, JointCommand::Current(expect));
        assert!(clamped.effort);
        assert_eq!(map.torque_command(1, f64::NAN).0, JointCommand::None);

        // torque mode, declared by the arm and chosen by the bus: the law's torque as such
        arm.capabilities.torque_mode = true;
        let mut b = b;
        b.torque_interface = TorqueInterface::Torque;
        b.joints[3].direction = -1.0; // D reversed on the bus: the driver's business, not ours
        let map = JointMap::resolve(&arm, &b, Path::new(FILE)).unwrap();
        assert_eq!(map.torque_interface(), TorqueInterface::Torque);
        let (c, clamped) = map.torque_command(1, tau);
        assert_eq!(c, JointCommand::Torque(tau));
        assert!(!clamped.any());
        let (c, clamped) = map.torque_command(1, 3.0 * j.effort_max_nm);
        assert_eq!(c, JointCommand::Torque(j.effort_max_nm));
        assert!(clamped.effort && !clamped.current);
        let (c, _) = map.torque_command(1, -3.0 * j.effort_max_nm);
        assert_eq!(c, JointCommand::Torque(-j.effort_max_nm));
        assert_eq!(map.torque_command(1, f64::INFINITY).0, JointCommand::None);
        // the model-order command lands on D's bus slot, where the driver reverses it
        let mut out = [JointCommand::None; MAX_JOINTS];
        let model = [
            JointCommand::None,
            c,
            JointCommand::None,
            JointCommand::None,
        ];
        map.bus_commands(&model, JointCommand::None, &mut out);
        assert_eq!(out[3], c);
        assert_eq!(map.model_joint(1).transmission.torque_to_device(1.5), -1.5);
    }

    #[test]
    fn torque_mode_on_an_arm_that_does_not_declare_it_is_refused() {
        let arm = alpha5();
        assert!(!arm.capabilities.torque_mode);
        let mut b = bus(&[("E", 5), ("D", 4), ("C", 3), ("B", 2)]);
        b.torque_interface = TorqueInterface::Torque;
        let e = JointMap::resolve(&arm, &b, Path::new(FILE)).unwrap_err();
        assert_eq!(e.field, "bus.torque_interface", "{e:?}");
        assert!(e.message.contains(FILE), "{e:?}");
        assert!(e.message.contains("torque_mode = true"), "{e:?}");
    }

    #[test]
    fn every_mismatch_is_refused_with_its_field_and_both_values() {
        let arm = alpha5();
        type Case<'a> = (&'a [(&'a str, u8)], &'a str, &'a [&'a str]);
        let cases: [Case; 4] = [
            (
                &[("E", 5), ("D", 4), ("C", 9), ("B", 2)],
                "bus.joints[2].device_id",
                &["9", "device_id 3", FILE],
            ),
            (
                &[("E", 5), ("D", 4), ("C", 3), ("Z", 2)],
                "bus.joints[3].name",
                &["\"Z\"", "E, D, C, B, jaw"],
            ),
            (
                &[("E", 5), ("D", 4), ("C", 3)],
                "bus.joints",
                &["\"B\"", "not on the bus"],
            ),
            (
                &[("E", 5), ("D", 4), ("C", 3), ("B", 2), ("jaw", 7)],
                "bus.joints[4].device_id",
                &["7", "device_id 1"],
            ),
        ];
        for (joints, field, words) in cases {
            let e = JointMap::resolve(&arm, &bus(joints), Path::new(FILE)).unwrap_err();
            assert_eq!(e.field, field, "{e:?}");
            for w in words {
                assert!(e.message.contains(w), "{w:?} not in {e:?}");
            }
        }
        // the linear flag must fit the role
        let mut b = bus(&[("E", 5), ("D", 4), ("C", 3), ("B", 2), ("jaw", 1)]);
        b.joints[4].linear = false;
        let e = JointMap::resolve(&arm, &b, Path::new(FILE)).unwrap_err();
        assert_eq!(e.field, "bus.joints[4].linear");
        b.joints[4].linear = true;
        b.joints[0].linear = true;
        let e = JointMap::resolve(&arm, &b, Path::new(FILE)).unwrap_err();
        assert_eq!(e.field, "bus.joints[0].linear");
        // the jaws on an arm without them
        let mut no_jaw = arm.clone();
        no_jaw.jaw = None;
        let b = bus(&[("E", 5), ("D", 4), ("C", 3), ("B", 2), ("jaw", 1)]);
        let e = JointMap::resolve(&no_jaw, &b, Path::new(FILE)).unwrap_err();
        assert_eq!(e.field, "bus.joints[4].name");
        // a bus without the jaws is fine
        let b = bus(&[("B", 2), ("E", 5), ("D", 4), ("C", 3)]);
        let map = JointMap::resolve(&arm, &b, Path::new(FILE)).unwrap();
        assert!(map.jaw().is_none());
        assert_eq!(map.bus_index(0), 1);
    }
}
