//! The checks of a scenario: structural ones ([`Scenario::validate`]) and those against the
//! selected arm ([`Scenario::validate_arm`]).

use nalgebra::Vector3;

use mavarm::control::OrientationMode;

use super::{
    invalid, Draw, FaultKind, Mismatch, PhaseKind, Scenario, ScenarioError, Sensors, Trajectory,
};

impl Draw {
    fn check(&self, field: &str, min: f64) -> Result<(), ScenarioError> {
        let ok = match *self {
            Draw::Fixed(v) => v.is_finite() && v >= min,
            Draw::Range([lo, hi]) => lo.is_finite() && hi.is_finite() && lo <= hi && lo >= min,
        };
        if ok {
            Ok(())
        } else {
            Err(invalid(
                format!("mismatch.{field}"),
                format!("must be finite, >= {min} (ranges lo <= hi)"),
            ))
        }
    }
}

impl Mismatch {
    fn validate(&self) -> Result<(), ScenarioError> {
        self.mass_scale.check("mass_scale", 0.0)?;
        self.inertia_scale.check("inertia_scale", 0.0)?;
        self.volume_scale.check("volume_scale", 0.0)?;
        self.cob_offset_m.check("cob_offset_m", f64::NEG_INFINITY)?;
        self.drag_coefficient_scale
            .check("drag_coefficient_scale", 0.0)?;
        self.added_mass_scale.check("added_mass_scale", 0.0)?;
        self.friction_scale.check("friction_scale", 0.0)?;
        self.torque_constant_scale
            .check("torque_constant_scale", 0.0)?;
        if !(self.static_friction_ratio.is_finite() && self.static_friction_ratio >= 1.0) {
            return Err(invalid("mismatch.static_friction_ratio", "must be >= 1"));
        }
        Ok(())
    }
}

impl Sensors {
    fn validate(&self) -> Result<(), ScenarioError> {
        let finite = |k: &str, v: &[f64]| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                Err(invalid(format!("sensors.{k}"), "must be finite"))
            }
        };
        finite("ft_origin_tool_m", &self.ft_origin_tool_m)?;
        finite("ft_force_bias_n", &self.ft_force_bias_n)?;
        finite("ft_torque_bias_nm", &self.ft_torque_bias_nm)?;
        for (k, v) in [
            ("ft_force_noise_std_n", self.ft_force_noise_std_n),
            ("ft_torque_noise_std_nm", self.ft_torque_noise_std_nm),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(invalid(format!("sensors.{k}"), "must be finite and >= 0"));
            }
        }
        Ok(())
    }
}

impl Scenario {
    /// Checks against the selected arm: joint counts, orientation modes, sensors. (Reachability
    /// needs the arm's model: [`Scenario::joint_targets`].)
    pub fn validate_arm(&self) -> Result<(), ScenarioError> {
        let n = self.arm.dof();
        let arm = self.arm.as_str();
        let hint = if self.arm_override.contains_key(arm) {
            String::new()
        } else {
            format!(" (an [arm_override.{arm}] table can give them)")
        };
        if self.initial.joint_positions_rad.len() != n {
            return Err(invalid(
                "initial.joint_positions_rad",
                format!(
                    "{} values for the {arm}'s {n} joints{hint}",
                    self.initial.joint_positions_rad.len()
                ),
            ));
        }
        for (i, p) in self.phase.iter().enumerate() {
            let f = |k: &str| format!("phase[{i}] ({}).{k}", p.name);
            if let Some(j) = &p.joint_positions_rad {
                if j.len() != n {
                    return Err(invalid(
                        f("joint_positions_rad"),
                        format!("{} values for the {arm}'s {n} joints{hint}", j.len()),
                    ));
                }
            }
            if p.orientation == Some(OrientationMode::Full) && n < 6 {
                return Err(invalid(
                    f("orientation"),
                    format!(
                        "\"full\" needs 6 joints, the {arm} has {n}: use \"position_first\" or \"free\""
                    ),
                ));
            }
            if p.orientation.is_some_and(|m| m != OrientationMode::Free) && p.tool_rpy_rad.is_none()
            {
                return Err(invalid(
                    f("orientation"),
                    "an orientation mode other than \"free\" needs tool_rpy_rad",
                ));
            }
        }
        if self.sensors.force_torque && !self.arm.has_force_torque_option() {
            return Err(invalid(
                "sensors.force_torque",
                format!("the {arm} has no force/torque sensor"),
            ));
        }
        Ok(())
    }

    /// Structural checks (the arm-dependent ones are in [`Scenario::joint_targets`]).
    pub fn validate(&self) -> Result<(), ScenarioError> {
        if !(self.physics_rate_hz >= 1000.0 && self.physics_rate_hz <= 1.0e5) {
            return Err(invalid("physics_rate_hz", "must be in [1000, 100000]"));
        }
        if !(self.controller_rate_hz > 0.0 && self.controller_rate_hz <= self.physics_rate_hz) {
            return Err(invalid(
                "controller_rate_hz",
                "must be in (0, physics_rate_hz]",
            ));
        }
        if !(self.log_rate_hz > 0.0 && self.log_rate_hz <= self.physics_rate_hz) {
            return Err(invalid("log_rate_hz", "must be in (0, physics_rate_hz]"));
        }
        if !(self.water_density_kg_m3 >= 0.0 && self.water_density_kg_m3 < 2000.0) {
            return Err(invalid("water_density_kg_m3", "must be in [0, 2000)"));
        }
        if self.duration_s.is_some_and(|d| !(d > 0.0)) {
            return Err(invalid("duration_s", "must be > 0"));
        }
        self.mismatch.validate()?;
        self.sensors.validate()?;
        self.contact.environment()?;
        if self.phase.is_empty() {
            return Err(invalid("phase", "at least one [[phase]] is needed"));
        }
        for (i, p) in self.phase.iter().enumerate() {
            let f = |k: &str| format!("phase[{i}] ({}).{k}", p.name);
            if !(p.duration_s > 0.0 && p.duration_s.is_finite()) {
                return Err(invalid(f("duration_s"), "must be > 0"));
            }
            if !(p.force_setpoint_n >= 0.0 && p.force_setpoint_n.is_finite()) {
                return Err(invalid(f("force_setpoint_n"), "must be >= 0"));
            }
            let has_tool = p.tool_position_m.is_some()
                || (p.trajectory == Trajectory::Circle && p.circle.is_some());
            if !has_tool && p.joint_positions_rad.is_none() {
                return Err(invalid(
                    f("tool_position_m"),
                    "every phase needs a tool target or joint_positions_rad",
                ));
            }
            if p.trajectory == Trajectory::Circle {
                let c = p.circle.ok_or_else(|| {
                    invalid(f("circle"), "trajectory = \"circle\" needs [phase.circle]")
                })?;
                if !(c.radius_m > 0.0 && c.period_s > 0.0 && Vector3::from(c.normal).norm() > 1e-9)
                {
                    return Err(invalid(
                        f("circle"),
                        "radius_m and period_s must be > 0, normal non-zero",
                    ));
                }
            }
            if p.kind == PhaseKind::Contact || p.kind == PhaseKind::Slide {
                if self.contact.obstacle.is_empty() {
                    return Err(invalid(
                        f("kind"),
                        "a contact/slide phase needs a [[contact.obstacle]]",
                    ));
                }
            } else if p.force_setpoint_n != 0.0 {
                return Err(invalid(
                    f("force_setpoint_n"),
                    "only contact and slide phases have a force set-point",
                ));
            }
        }
        for (i, e) in self.faults.event.iter().enumerate() {
            let f = |k: &str| format!("faults.event[{i}].{k}");
            if !(e.start_s >= 0.0) || e.end_s.is_some_and(|x| !(x > e.start_s)) {
                return Err(invalid(f("end_s"), "need 0 <= start_s < end_s"));
            }
            match e.kind {
                FaultKind::Stall if e.joint.is_none() => {
                    return Err(invalid(f("joint"), "a stall names its joint"))
                }
                FaultKind::Silent if e.device_id.is_none() => {
                    return Err(invalid(f("device_id"), "silent needs a device_id"))
                }
                FaultKind::OverTemperature if e.joint.is_none() && e.device_id.is_none() => {
                    return Err(invalid(
                        f("joint"),
                        "over_temperature needs a joint or device_id",
                    ))
                }
                _ => {}
            }
        }
        Ok(())
    }
}
