//! What a scenario builds: the true arm (the mismatch drawn from the seed), the plant's
//! configuration and faults, the contact environment, the vehicle as the plant's base, the
//! report's samples, and the controller's arm from its config ([`SimSetup`]).

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use mavarm::model::{ModelParams, MAX_DOF};

use crate::contact::{rpy, ContactFrame, Environment, Obstacle, Shape};
use crate::plant::objects::{ObjectSpec, Shape as ObjShape};
use crate::plant::{
    ActuatorSpec, BaseMotionSource, JawSpec, PlantConfig, PlantFault, PlantFaultKind, GRAVITY_M_S2,
};
use crate::report::ReportSample;
use mavarm::control::OrientationMode;

use super::{
    invalid, ContactSection, Draw, FaultEvent, FaultKind, Mismatch, ObjectShape, ObstacleKind,
    Scenario, ScenarioError, Sensors,
};

impl Draw {
    fn draw(&self, rng: &mut ChaCha8Rng) -> f64 {
        match *self {
            Draw::Fixed(v) => v,
            Draw::Range([lo, hi]) => {
                let u: f64 = rng.gen();
                lo + (hi - lo) * u
            }
        }
    }
}

impl Mismatch {
    /// The true model and actuators from the nominal ones; deterministic in `seed`.
    pub fn apply(
        &self,
        nominal: &ModelParams,
        actuators: &[ActuatorSpec],
        seed: u64,
    ) -> (ModelParams, Vec<ActuatorSpec>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6d69_736d_6174_6368);
        let mut p = nominal.clone();
        let mut friction_draws = Vec::with_capacity(p.joints.len());
        for j in &mut p.joints {
            for b in &mut j.bodies {
                b.mass_kg *= self.mass_scale.draw(&mut rng);
                b.inertia_com_kg_m2 *= self.inertia_scale.draw(&mut rng);
                b.volume_m3 *= self.volume_scale.draw(&mut rng);
                for k in 0..3 {
                    b.cob_m[k] += self.cob_offset_m.draw(&mut rng);
                }
            }
            // drawn either way, so the other draws stay the same for a seed
            let f = self.friction_scale.draw(&mut rng);
            let f = if self.friction_as_model { 1.0 } else { f };
            j.friction_viscous *= f;
            j.friction_coulomb *= f;
            friction_draws.push(f);
        }
        let d = self.drag_coefficient_scale.draw(&mut rng);
        p.water.drag_coefficient_normal *= d;
        p.water.drag_coefficient_axial *= d;
        p.water.linear_drag_n_s_per_m2 *= d;
        p.water.added_mass_coefficient *= self.added_mass_scale.draw(&mut rng);
        let acts = actuators
            .iter()
            .zip(&p.joints)
            .zip(&friction_draws)
            .map(|((a, j), f)| ActuatorSpec {
                torque_per_amp_nm_per_a: a.torque_per_amp_nm_per_a
                    * self.torque_constant_scale.draw(&mut rng),
                // the nominal breakaway torque (the arm's identified figure, or 1.3 x its
                // Coulomb level) under the joint's friction draw, and at least the scenario's
                // ratio times the true Coulomb level
                friction_static_nm: if self.friction_as_model {
                    j.friction_coulomb
                } else {
                    (a.friction_static_nm * f).max(j.friction_coulomb * self.static_friction_ratio)
                },
                ..a.clone()
            })
            .collect();
        (p, acts)
    }
}

impl Sensors {
    /// The plant's sensor, when there is one.
    pub fn force_torque_spec(&self) -> Option<crate::plant::ForceTorqueSpec> {
        self.force_torque.then(|| crate::plant::ForceTorqueSpec {
            t_tool_sensor: nalgebra::Isometry3::translation(
                self.ft_origin_tool_m[0],
                self.ft_origin_tool_m[1],
                self.ft_origin_tool_m[2],
            ),
            force_noise_std_n: self.ft_force_noise_std_n,
            torque_noise_std_nm: self.ft_torque_noise_std_nm,
            bias: [
                self.ft_force_bias_n[0],
                self.ft_force_bias_n[1],
                self.ft_force_bias_n[2],
                self.ft_torque_bias_nm[0],
                self.ft_torque_bias_nm[1],
                self.ft_torque_bias_nm[2],
            ],
        })
    }
}

impl ContactSection {
    pub fn environment(&self) -> Result<Environment, ScenarioError> {
        let mut obs = Vec::new();
        for (i, o) in self.obstacle.iter().enumerate() {
            let f = |k: &str| format!("contact.obstacle[{i}].{k}");
            let p = Vector3::from(o.position_m);
            let shape = match o.kind {
                ObstacleKind::Plane => {
                    let n = Vector3::from(
                        o.normal
                            .ok_or_else(|| invalid(f("normal"), "a plane needs a normal"))?,
                    );
                    if !(n.norm() > 1e-9) {
                        return Err(invalid(f("normal"), "must be non-zero"));
                    }
                    Shape::Plane {
                        point: p,
                        normal: n.normalize(),
                    }
                }
                ObstacleKind::Box => {
                    let h = o
                        .half_extents_m
                        .ok_or_else(|| invalid(f("half_extents_m"), "a box needs half extents"))?;
                    if h.iter().any(|x| !(*x > 0.0)) {
                        return Err(invalid(f("half_extents_m"), "must be > 0"));
                    }
                    Shape::Box {
                        center: p,
                        rotation: rpy(o.rpy_rad),
                        half_extents: Vector3::from(h),
                    }
                }
            };
            let surface = o.surface.unwrap_or(self.surface);
            if !(surface.stiffness_n_per_m > 0.0
                && surface.damping_n_s_per_m >= 0.0
                && surface.friction_coefficient >= 0.0)
            {
                return Err(invalid(
                    f("surface"),
                    "stiffness must be > 0, damping and friction >= 0",
                ));
            }
            obs.push(Obstacle {
                name: o.name.clone(),
                frame: o.frame,
                shape,
                surface,
            });
        }
        Ok(Environment::new(obs))
    }
}

impl Scenario {
    /// The plant's objects (`[[object]]`), checked.
    pub fn object_specs(&self) -> Result<Vec<ObjectSpec>, ScenarioError> {
        let mut out = Vec::new();
        for (i, o) in self.object.iter().enumerate() {
            let f = |k: &str| format!("object[{i}].{k}");
            let pos = |k: &str, v: Option<f64>| match v {
                Some(x) if x.is_finite() && x > 0.0 => Ok(x),
                _ => Err(invalid(f(k), "must be given, finite and > 0")),
            };
            let shape = match o.shape {
                ObjectShape::Cylinder => ObjShape::Cylinder {
                    radius_m: pos("radius_m", o.radius_m)?,
                    length_m: pos("length_m", o.length_m)?,
                },
                ObjectShape::Box => {
                    let s = o
                        .size_m
                        .ok_or_else(|| invalid(f("size_m"), "must be given"))?;
                    for x in s {
                        pos("size_m", Some(x))?;
                    }
                    ObjShape::Box { size_m: s }
                }
            };
            pos("mass_kg", Some(o.mass_kg))?;
            let volume_m3 = pos("volume_m3", Some(o.volume_m3.unwrap_or(shape.volume_m3())))?;
            if !(o.friction_coefficient.is_finite() && o.friction_coefficient >= 0.0) {
                return Err(invalid(
                    f("friction_coefficient"),
                    "must be finite and >= 0",
                ));
            }
            if !o.position_m.iter().all(|x| x.is_finite()) {
                return Err(invalid(f("position_m"), "must be finite"));
            }
            out.push(ObjectSpec {
                name: o.name.clone(),
                shape,
                mass_kg: o.mass_kg,
                volume_m3,
                friction_coefficient: o.friction_coefficient,
                position_world_m: Vector3::from(o.position_m),
                grip_depth_m: pos("grip_depth_m", Some(o.grip_depth_m.unwrap_or(0.01)))?,
                capture_radius_m: pos(
                    "capture_radius_m",
                    Some(o.capture_radius_m.unwrap_or(0.02)),
                )?,
                drag_coefficient: 1.0,
                added_mass_coefficient: 1.0,
                water_density_kg_m3: self.water_density_kg_m3,
                // a firm handle: 0.15 mm under the Bravo's 30 N grip
                stiffness_n_per_m: 2.0e5,
                damping_n_s_per_m: 100.0,
            });
        }
        Ok(out)
    }

    /// The plant's faults, resolved against the joint names (chain order) and device ids
    /// (`device_ids[k]` for joint k, `jaw_device_id` for the jaws).
    pub fn plant_faults(
        &self,
        joint_names: &[String],
        device_ids: &[u8],
        jaw_device_id: Option<u8>,
    ) -> Result<Vec<PlantFault>, ScenarioError> {
        let mut out = Vec::new();
        for (i, e) in self.faults.event.iter().enumerate() {
            let by_name = |name: &str| joint_names.iter().position(|j| j == name);
            let idx = match (&e.joint, e.device_id) {
                (Some(j), _) => Some(by_name(j).ok_or_else(|| {
                    invalid(
                        format!("faults.event[{i}].joint"),
                        format!("no joint {j:?}"),
                    )
                })?),
                (None, Some(id)) => device_ids
                    .iter()
                    .position(|d| *d == id)
                    .or((jaw_device_id == Some(id)).then_some(joint_names.len())),
                _ => None,
            };
            let kind = match e.kind {
                FaultKind::Stall => idx.map(|joint| PlantFaultKind::Stall { joint }),
                FaultKind::OverTemperature => {
                    idx.map(|device| PlantFaultKind::OverTemperature { device })
                }
                FaultKind::Silent | FaultKind::Unplug => None,
            };
            if let Some(kind) = kind {
                out.push(PlantFault {
                    kind,
                    start_s: e.start_s,
                    end_s: e.end_s,
                });
            }
        }
        Ok(out)
    }

    /// The events the emulator / pty carry out (silent device, unplug).
    pub fn wire_events(&self) -> impl Iterator<Item = &FaultEvent> {
        self.faults
            .event
            .iter()
            .filter(|e| matches!(e.kind, FaultKind::Silent | FaultKind::Unplug))
    }

    /// The plant configuration of this scenario around the TRUE model and actuators.
    pub fn plant_config(
        &self,
        true_params: ModelParams,
        true_actuators: Vec<ActuatorSpec>,
        jaw: Option<JawSpec>,
        faults: Vec<PlantFault>,
    ) -> Result<PlantConfig, ScenarioError> {
        let n = true_params.joints.len();
        if self.initial.joint_positions_rad.len() != n {
            return Err(invalid(
                "initial.joint_positions_rad",
                format!(
                    "{} values for {n} joints",
                    self.initial.joint_positions_rad.len()
                ),
            ));
        }
        let mut cfg = PlantConfig::new(true_params, true_actuators);
        cfg.jaw = jaw;
        cfg.smooth_friction = self.mismatch.friction_as_model;
        cfg.physics_rate_hz = self.physics_rate_hz;
        cfg.log_rate_hz = self.log_rate_hz;
        cfg.log_capacity = (self.total_duration_s() * self.log_rate_hz).ceil() as usize + 2;
        let ps = &self.plant;
        cfg.sensors.position_resolution_rad = ps.position_resolution_rad;
        cfg.sensors.velocity_filter_hz = ps.velocity_filter_hz;
        cfg.sensors.current_noise_std_a = ps.current_noise_std_a;
        cfg.sensors.delay_steps = ps.sensor_delay_steps;
        cfg.sensors.temperature_c = ps.temperature_c;
        cfg.sensors.supply_voltage_v = ps.supply_voltage_v;
        cfg.stops.stiffness_nm_per_rad = ps.stop_stiffness_nm_per_rad;
        cfg.stops.damping_nm_s_per_rad = ps.stop_damping_nm_s_per_rad;
        cfg.environment = self.contact.environment()?;
        cfg.water_current_world_m_s = Vector3::from(self.water.current_world_m_s);
        cfg.faults = faults;
        cfg.seed = self.seed;
        cfg.q0 = self.initial.joint_positions_rad.clone();
        cfg.jaw0_m = self.initial.jaw_position_m;
        cfg.force_torque = self.sensors.force_torque_spec();
        cfg.objects = self.object_specs()?;
        Ok(cfg)
    }
}

impl Scenario {
    /// One logged instant for the report: the true state scored in the active phase's frame
    /// (joint-space phases in the base frame), with what the controller said of itself.
    pub fn report_sample(
        &self,
        tr: &crate::plant::Truth,
        q_target_rad: [f64; MAX_DOF],
        tool_target_m: Option<[f64; 3]>,
        force_estimate_n: Option<f64>,
        force_source: Option<mavarm::control::ForceSource>,
        cycle_period_s: Option<f64>,
    ) -> ReportSample {
        let k = self.phase_at(tr.t_s);
        let ph = &self.phase[k];
        let frame = if ph.joint_positions_rad.is_some() {
            ContactFrame::Base
        } else {
            ph.frame
        };
        let t_tool = match frame {
            ContactFrame::Base => &tr.t_base_tool,
            ContactFrame::World => &tr.t_world_tool,
        };
        // scored only where the orientation is a hard target
        let orientation_error_rad = ph
            .tool_rotation()
            .filter(|_| {
                ph.orientation_mode(tr.n) == OrientationMode::Full
                    && ph.joint_positions_rad.is_none()
            })
            .map(|rt| {
                let r_now = t_tool.rotation.to_rotation_matrix().into_inner();
                nalgebra::Rotation3::from_matrix_unchecked(rt * r_now.transpose()).angle()
            });
        let (roll, pitch, yaw) = tr.t_world_base.rotation.euler_angles();
        ReportSample {
            t_s: tr.t_s,
            phase: k,
            n: tr.n,
            q_rad: tr.q,
            q_target_rad,
            tool_m: t_tool.translation.vector.into(),
            tool_target_m,
            orientation_error_rad,
            force_true_n: tr.contact.normal_force_n,
            force_setpoint_n: ph.force_setpoint_n,
            force_estimate_n,
            force_source,
            base_position_world_m: tr.t_world_base.translation.vector.into(),
            base_rpy_rad: [roll, pitch, yaw],
            cycle_period_s,
        }
    }
}

/// What the sim-only runner needs besides the scenario: the controller's (nominal) arm.
#[derive(Debug, Clone)]
pub struct SimSetup {
    pub nominal: ModelParams,
    pub actuators: Vec<ActuatorSpec>,
    pub jaw: Option<JawSpec>,
    pub joint_device_ids: Vec<u8>,
    pub jaw_device_id: Option<u8>,
    /// The controller's joint limits (model order), as the runtime resolves them from the arm
    /// file: velocity, effort, current, position range.
    pub limits: Vec<mavarm::joints::JointLimits>,
    /// The breakaway torques the arm file identifies (`friction_static_nm`), model order, N·m;
    /// 0 where it gives none. What the controller knows of them (the actuators' figures above
    /// are the plant's nominal ones, with 1.3 × Coulomb where none was identified).
    pub identified_static_friction_nm: [f64; mavarm::model::MAX_DOF],
    /// The arm as shipped, when the fields above are a calibrated controller's view of it
    /// ([`SimSetup::calibrated`]): the plant's true arm is drawn around this one.
    pub uncalibrated: Option<Box<(ModelParams, Vec<ActuatorSpec>)>>,
}

/// The vehicle-motion model as the plant's base: the vehicle (FRD body, NED world) carries the
/// arm base at `t_vehicle_base` (the arm config's mount). The world frame of the plant is NED
/// with its origin at the vehicle's MEAN position (`mean_position_ned_m`), so scenario targets
/// are written relative to where the vehicle holds station. The model's water current (NED) is
/// passed as the base's water velocity; the scenario's `[water]` current adds to it.
#[derive(Debug, Clone)]
pub struct VehicleBase {
    pub motion: crate::vehicle_motion::VehicleMotion,
    pub t_vehicle_base: nalgebra::Isometry3<f64>,
    origin_ned: Vector3<f64>,
}

impl VehicleBase {
    pub fn new(
        motion: crate::vehicle_motion::VehicleMotion,
        t_vehicle_base: nalgebra::Isometry3<f64>,
    ) -> Self {
        let origin_ned = Vector3::from(motion.config().mean_position_ned_m);
        Self {
            motion,
            t_vehicle_base,
            origin_ned,
        }
    }
}

impl BaseMotionSource for VehicleBase {
    fn sample(&mut self, t_s: f64) -> crate::plant::BaseSample {
        let k = self.motion.sample(t_s);
        let r_nb = k.q_ned_body.to_rotation_matrix().into_inner();
        let r_vb = self
            .t_vehicle_base
            .rotation
            .to_rotation_matrix()
            .into_inner();
        let p_vb = self.t_vehicle_base.translation.vector;
        let (w, al) = (k.omega_body_rad_s, k.alpha_body_rad_s2);
        let r_wb = r_nb * r_vb;
        let p_wb = k.position_ned_m - self.origin_ned + r_nb * p_vb;
        let v_wb = k.velocity_ned_m_s + r_nb * w.cross(&p_vb);
        let a_wb = k.accel_ned_m_s2 + r_nb * (al.cross(&p_vb) + w.cross(&w.cross(&p_vb)));
        let motion = mavarm::model::BaseMotion {
            omega: r_vb.transpose() * w,
            domega: r_vb.transpose() * al,
            linear_velocity: r_wb.transpose() * v_wb,
            linear_acceleration: r_wb.transpose() * a_wb,
            gravity: r_wb.transpose() * Vector3::new(0.0, 0.0, GRAVITY_M_S2),
            water_velocity: r_wb.transpose() * k.current_ned_m_s,
        };
        let rot = nalgebra::UnitQuaternion::from_matrix(&r_wb);
        crate::plant::BaseSample {
            motion,
            t_world_base: nalgebra::Isometry3::from_parts(p_wb.into(), rot),
        }
    }
}

impl Scenario {
    /// The `[vehicle]` table as the vehicle-motion model's config; its seed defaults to the
    /// scenario's.
    pub fn vehicle_config(
        &self,
    ) -> Result<crate::vehicle_motion::VehicleMotionConfig, ScenarioError> {
        let mut t = self.vehicle.clone();
        if !t.contains_key("seed") {
            let seed = i64::try_from(self.seed)
                .map_err(|_| invalid("seed", "must fit in an i64 for the vehicle model"))?;
            t.insert("seed".into(), toml::Value::Integer(seed));
        }
        let cfg: crate::vehicle_motion::VehicleMotionConfig = toml::Value::Table(t)
            .try_into()
            .map_err(|e: toml::de::Error| invalid("vehicle", e.to_string()))?;
        cfg.validate()
            .map_err(|e| invalid("vehicle", e.to_string()))?;
        Ok(cfg)
    }

    /// The vehicle as the plant's base, the arm mounted at `t_vehicle_base`.
    pub fn vehicle_base(
        &self,
        t_vehicle_base: nalgebra::Isometry3<f64>,
    ) -> Result<VehicleBase, ScenarioError> {
        let m = crate::vehicle_motion::VehicleMotion::new(self.vehicle_config()?)
            .map_err(|e| invalid("vehicle", e.to_string()))?;
        Ok(VehicleBase::new(m, t_vehicle_base))
    }
}

impl SimSetup {
    /// The controller's arm from its config file: the model (`config::to_model::model_params`),
    /// the actuators (Kt × gear ratio × efficiency, current and effort limits, stops, the arm
    /// file's identified static friction `friction_static_nm`, else 1.3 × the Coulomb level; the
    /// plant's true value comes from the mismatch), the
    /// jaws and the device ids.
    pub fn from_arm(
        arm: &mavarm::config::ArmFile,
        water_density_kg_m3: f64,
    ) -> Result<Self, ScenarioError> {
        let nominal = mavarm::config::to_model::model_params(arm, water_density_kg_m3)
            .map_err(|e| invalid(format!("arm {}: {}", arm.name, e.field), e.message))?;
        let mut actuators = Vec::new();
        let mut ids = Vec::new();
        let mut joint_limits = Vec::new();
        for j in &nominal.joints {
            let jc = arm.joint.iter().find(|c| c.name == j.name).ok_or_else(|| {
                invalid(
                    format!("arm {}", arm.name),
                    format!("no [[joint]] {}", j.name),
                )
            })?;
            let limits = match (jc.continuous, jc.position_min_rad, jc.position_max_rad) {
                (false, Some(lo), Some(hi)) => Some((lo, hi)),
                _ => None,
            };
            actuators.push(ActuatorSpec::new(
                jc.motor_torque_constant_nm_per_a,
                jc.gear_ratio,
                jc.efficiency,
                jc.current_max_a,
                jc.effort_max_nm,
                limits,
                jc.friction_static_nm
                    .unwrap_or(1.3 * jc.friction_coulomb_nm)
                    .max(jc.friction_coulomb_nm),
            ));
            ids.push(jc.device_id);
            joint_limits.push(jc.limits());
        }
        let jaw = arm
            .jaw
            .as_ref()
            .map(|c| JawSpec::new(c.position_min_m, c.position_max_m, c.current_max_a));
        Ok(Self {
            identified_static_friction_nm: mavarm::config::to_model::static_friction_nm(
                arm, &nominal,
            ),
            nominal,
            actuators,
            limits: joint_limits,
            jaw,
            joint_device_ids: ids,
            jaw_device_id: arm.jaw.as_ref().map(|c| c.device_id),
            uncalibrated: None,
        })
    }

    /// The controller's view of `arm` (the arm this setup was made from) with `cal` applied:
    /// its model's friction and its transmissions' torque per ampere are the calibration's,
    /// while the plant stays drawn around the arm as shipped.
    pub fn calibrated(
        &self,
        arm: &mavarm::config::ArmFile,
        cal: &mavarm::config::CalibrationFile,
        water_density_kg_m3: f64,
    ) -> Result<Self, ScenarioError> {
        let c = arm
            .calibrated(cal)
            .map_err(|e| invalid(format!("calibration: {}", e.field), e.message))?;
        let mut s = Self::from_arm(&c, water_density_kg_m3)?;
        let (p, a) = self.plant_nominal();
        s.uncalibrated = Some(Box::new((p.clone(), a.to_vec())));
        Ok(s)
    }

    /// The joints' names, model order.
    pub fn joint_names(&self) -> Vec<String> {
        self.nominal.joints.iter().map(|j| j.name.clone()).collect()
    }

    /// The arm the plant's true one is drawn around (the mismatch): the arm as shipped.
    pub fn plant_nominal(&self) -> (&ModelParams, &[ActuatorSpec]) {
        match &self.uncalibrated {
            Some(b) => (&b.0, &b.1),
            None => (&self.nominal, &self.actuators),
        }
    }
}
