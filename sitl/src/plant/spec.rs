//! Specifications of the plant's parts: the actuators, the jaws, the stops, the devices' own
//! loops and sensors, the wrist force/torque sensor, and the faults the plant produces.

use nalgebra::{Isometry3, Vector3};

/// One joint's actuator and limits (the TRUE values in the plant; the nominal ones in a controller).
#[derive(Debug, Clone, PartialEq)]
pub struct ActuatorSpec {
    /// Output torque per motor ampere: Kt × gear ratio × efficiency, N·m/A.
    pub torque_per_amp_nm_per_a: f64,
    pub current_max_a: f64,
    pub effort_max_nm: f64,
    /// Hard stops, rad; `None` for a continuous joint.
    pub position_limits_rad: Option<(f64, f64)>,
    /// Breakaway (static friction) torque, N·m; ≥ the Coulomb level of the joint.
    pub friction_static_nm: f64,
}

impl ActuatorSpec {
    /// The limits a controller knows of this actuator: its hard stops, effort and current.
    pub fn limits(&self) -> mavarm::joints::JointLimits {
        let l = mavarm::joints::JointLimits::default()
            .with_effort(self.effort_max_nm)
            .with_current(self.current_max_a);
        match self.position_limits_rad {
            Some((lo, hi)) => l.with_position(lo, hi),
            None => l.continuous(),
        }
    }

    /// From the config's actuator constants (`Kt`, gear ratio, efficiency).
    pub fn new(
        motor_torque_constant_nm_per_a: f64,
        gear_ratio: f64,
        efficiency: f64,
        current_max_a: f64,
        effort_max_nm: f64,
        position_limits_rad: Option<(f64, f64)>,
        friction_static_nm: f64,
    ) -> Self {
        Self {
            torque_per_amp_nm_per_a: motor_torque_constant_nm_per_a * gear_ratio * efficiency,
            current_max_a,
            effort_max_nm,
            position_limits_rad,
            friction_static_nm,
        }
    }
}

/// The jaws: a 1-DOF linear axis outside the chain (its load does not act on the chain).
#[derive(Debug, Clone, PartialEq)]
pub struct JawSpec {
    pub name: String,
    pub moving_mass_kg: f64,
    /// Jaw force per motor ampere, N/A (an estimate: not in the datasheets).
    pub force_per_amp_n_per_a: f64,
    pub current_max_a: f64,
    pub position_min_m: f64,
    pub position_max_m: f64,
    pub friction_viscous_n_s_per_m: f64,
    pub friction_coulomb_n: f64,
    pub friction_static_n: f64,
}

impl JawSpec {
    pub fn new(position_min_m: f64, position_max_m: f64, current_max_a: f64) -> Self {
        Self {
            name: "jaw".into(),
            moving_mass_kg: 0.1,
            force_per_amp_n_per_a: 60.0,
            current_max_a,
            position_min_m,
            position_max_m,
            friction_viscous_n_s_per_m: 200.0,
            friction_coulomb_n: 5.0,
            friction_static_n: 6.0,
        }
    }
}

/// Joint stops as stiff spring-dampers (they push, never pull).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopSpec {
    pub stiffness_nm_per_rad: f64,
    pub damping_nm_s_per_rad: f64,
    pub jaw_stiffness_n_per_m: f64,
    pub jaw_damping_n_s_per_m: f64,
}

impl Default for StopSpec {
    fn default() -> Self {
        Self {
            stiffness_nm_per_rad: 2000.0,
            damping_nm_s_per_rad: 5.0,
            jaw_stiffness_n_per_m: 2.0e4,
            jaw_damping_n_s_per_m: 100.0,
        }
    }
}

/// Gains of a device's own loops, in output units (N·m per rad etc.; converted to current with
/// the device's torque constant). The jaws use the same numbers per metre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceLoopGains {
    /// Hold mode: stiff PD about the position held on entry.
    pub hold_kp: f64,
    pub hold_kd: f64,
    /// Position mode PD.
    pub position_kp: f64,
    pub position_kd: f64,
    /// Velocity mode PI.
    pub velocity_kp: f64,
    pub velocity_ki: f64,
}

impl DeviceLoopGains {
    pub fn joints_default() -> Self {
        Self {
            hold_kp: 300.0,
            hold_kd: 3.0,
            position_kp: 150.0,
            position_kd: 2.0,
            velocity_kp: 10.0,
            velocity_ki: 100.0,
        }
    }
    pub fn jaw_default() -> Self {
        Self {
            hold_kp: 2.0e4,
            hold_kd: 100.0,
            position_kp: 1.0e4,
            position_kd: 80.0,
            velocity_kp: 200.0,
            velocity_ki: 5000.0,
        }
    }
}

/// What the devices measure and how.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorSpec {
    /// Joint encoder resolution, rad per count.
    pub position_resolution_rad: f64,
    /// Jaw encoder resolution, m per count.
    pub position_resolution_m: f64,
    /// Cut-off of the first-order filter on the encoder's difference velocity, Hz.
    pub velocity_filter_hz: f64,
    /// Standard deviation of the current measurement noise, A.
    pub current_noise_std_a: f64,
    /// Physics steps between a measurement and its appearance in the device (≥ 0; 1 = one sample).
    pub delay_steps: usize,
    pub temperature_c: f64,
    pub over_temperature_c: f64,
    pub supply_voltage_v: f64,
}

impl Default for SensorSpec {
    fn default() -> Self {
        Self {
            position_resolution_rad: std::f64::consts::TAU / 65536.0,
            position_resolution_m: 1.0e-5,
            velocity_filter_hz: 40.0,
            current_noise_std_a: 0.01,
            delay_steps: 1,
            temperature_c: 30.0,
            over_temperature_c: 85.0,
            supply_voltage_v: 24.0,
        }
    }
}

/// The wrist force/torque sensor (the Bravo 7's option).
///
/// Its reading is the wrench the environment applies to the TOOL at the contact point (the tool
/// point), referred to the sensor origin and expressed in the sensor frame:
/// `f_s = R_base_sensorᵀ f`, `τ_s = R_base_sensorᵀ ((p_tool − p_sensor) × f)` with `f` the contact
/// force on the tool (base frame); then `bias` is added and white Gaussian noise (per axis).
/// Force in N, torque in N·m, ordered fx, fy, fz, tx, ty, tz as in the BPL FORCE_TORQUE packet.
/// The jaws' weight and buoyancy are not included (as after a tare). The reading is of the
/// state at the start of the step, like [`Truth::contact`](super::Truth::contact).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceTorqueSpec {
    /// The sensor frame in the tool frame (`T_tool_sensor`).
    pub t_tool_sensor: Isometry3<f64>,
    pub force_noise_std_n: f64,
    pub torque_noise_std_nm: f64,
    /// Constant offset, N (first three) and N·m (last three), sensor frame.
    pub bias: [f64; 6],
}

impl ForceTorqueSpec {
    /// The noise- and bias-free reading for a contact force on the tool `f_on_tool_base` (base
    /// frame) with the tool at `t_base_tool`.
    pub fn ideal_reading(
        &self,
        t_base_tool: &Isometry3<f64>,
        f_on_tool_base: &Vector3<f64>,
    ) -> [f64; 6] {
        let t_base_sensor = t_base_tool * self.t_tool_sensor;
        let r_bs = t_base_sensor.rotation.to_rotation_matrix().into_inner();
        let lever = t_base_tool.translation.vector - t_base_sensor.translation.vector;
        let f = r_bs.transpose() * f_on_tool_base;
        let t = r_bs.transpose() * lever.cross(f_on_tool_base);
        [f.x, f.y, f.z, t.x, t.y, t.z]
    }
}

/// A fault the plant itself produces (wire faults are the emulators').
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlantFaultKind {
    /// The joint (chain index) is mechanically locked and its device reports a stall.
    Stall { joint: usize },
    /// The device (chain index, or `n` for the jaws) reports over-temperature.
    OverTemperature { device: usize },
}

/// A fault active from `start_s` to `end_s` (exclusive; `None` = to the end).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantFault {
    pub kind: PlantFaultKind,
    pub start_s: f64,
    pub end_s: Option<f64>,
}

impl PlantFault {
    pub fn active_at(&self, t: f64) -> bool {
        t >= self.start_s && self.end_s.is_none_or(|e| t < e)
    }
}
