//! The arm description (`config/arms/*.toml`): DH rows, joints with their actuators, the jaws,
//! and links with inertial, hydrostatic and hydrodynamic data.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{read_toml, ConfigError, FieldError};

/// The name the jaws go by on the bus.
pub const JAW_NAME: &str = "jaw";

/// `[mount]`: the arm's base frame (DH {0}) in the vehicle's FRD body frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mount {
    pub position_m: [f64; 3],
    /// Roll, pitch, yaw (Z-Y-X) of the base frame relative to the body frame.
    pub rpy_rad: [f64; 3],
}

/// `[hydrodynamics]`: coefficients of the link cylinders.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hydrodynamics {
    /// Quadratic drag coefficient across the cylinder (area 2rL).
    pub drag_coefficient_normal: f64,
    /// Quadratic drag coefficient along the axis (area πr²).
    pub drag_coefficient_axial: f64,
    /// Linear (low-speed) drag: N per metre of cylinder length per m/s.
    pub linear_drag_n_s_per_m2: f64,
    /// Added-mass coefficient Ca of the cylinders (1 for a long cylinder across its axis).
    pub added_mass_coefficient: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DhKind {
    Revolute,
    Prismatic,
    Fixed,
}

/// One standard-DH row: `T = Rz(θ) Tz(d) Tx(a) Rx(α)`, θ = q + theta_offset (revolute) or
/// d = d_m + q (prismatic).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DhRow {
    pub kind: DhKind,
    /// The joint this row moves (absent on fixed rows).
    #[serde(default)]
    pub joint: Option<String>,
    pub d_m: f64,
    pub a_m: f64,
    pub alpha_rad: f64,
    pub theta_offset_rad: f64,
}

/// One rotary (or prismatic) joint of the chain, with its actuator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointConfig {
    pub name: String,
    pub device_id: u8,
    /// No position limits (a joint that turns forever).
    #[serde(default)]
    pub continuous: bool,
    #[serde(default)]
    pub position_min_rad: Option<f64>,
    #[serde(default)]
    pub position_max_rad: Option<f64>,
    pub velocity_max_rad_s: f64,
    pub effort_max_nm: f64,
    pub current_max_a: f64,
    /// Motor-side torque constant.
    pub motor_torque_constant_nm_per_a: f64,
    pub gear_ratio: f64,
    pub efficiency: f64,
    pub friction_viscous_nm_s_per_rad: f64,
    pub friction_coulomb_nm: f64,
    /// Breakaway (static) friction, N·m, where it was identified (>= the Coulomb level);
    /// absent: not known.
    #[serde(default)]
    pub friction_static_nm: Option<f64>,
    /// Reflected rotor inertia (rotor inertia × gear ratio²).
    #[serde(default)]
    pub armature_kg_m2: f64,
}

impl JointConfig {
    /// The joint's limits as the runtime enforces them: velocity, effort, current, and the
    /// position range unless the joint is continuous.
    pub fn limits(&self) -> crate::joints::JointLimits {
        let l = crate::joints::JointLimits::default()
            .with_velocity(self.velocity_max_rad_s)
            .with_effort(self.effort_max_nm)
            .with_current(self.current_max_a);
        match (
            self.continuous,
            self.position_min_rad,
            self.position_max_rad,
        ) {
            (false, Some(lo), Some(hi)) => l.with_position(lo, hi),
            (true, _, _) => l.continuous(),
            _ => l,
        }
    }

    /// Output torque per motor ampere: Kt × gear ratio × efficiency.
    pub fn torque_per_amp_nm_per_a(&self) -> f64 {
        self.motor_torque_constant_nm_per_a * self.gear_ratio * self.efficiency
    }
}

/// `[jaw]`: the gripper, a linear axis outside the kinematic chain.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JawConfig {
    pub device_id: u8,
    pub position_min_m: f64,
    pub position_max_m: f64,
    pub velocity_max_m_s: f64,
    pub current_max_a: f64,
    /// The current the jaws grip with unless GRIP_CURRENT_A says otherwise, A (at most
    /// `current_max_a`; default half of it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grip_current_a: Option<f64>,
}

impl JawConfig {
    /// The default grip current, A.
    pub fn grip_current_a(&self) -> f64 {
        self.grip_current_a.unwrap_or(0.5 * self.current_max_a)
    }
}

/// The cylinder a link is approximated by for its hydrodynamics (the seed paper's model).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CylinderConfig {
    pub radius_m: f64,
    pub length_m: f64,
    /// Unit axis in the link's DH frame.
    pub axis: [f64; 3],
    /// Centre in the link's DH frame.
    pub center_m: [f64; 3],
}

/// One rigid link, its data given in DH frame `{dh_frame}`, which it is rigid with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkConfig {
    pub name: String,
    pub dh_frame: usize,
    pub mass_kg: f64,
    pub com_m: [f64; 3],
    /// About the COM, axes of the DH frame, standard tensor convention (Ixy = −∫xy dm).
    pub inertia_com_kg_m2: [[f64; 3]; 3],
    pub volume_m3: f64,
    pub cob_m: [f64; 3],
    pub cylinder: CylinderConfig,
}

/// An arm description file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmFile {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub mount: Mount,
    pub hydrodynamics: Hydrodynamics,
    pub dh: Vec<DhRow>,
    pub joint: Vec<JointConfig>,
    #[serde(default)]
    pub jaw: Option<JawConfig>,
    pub link: Vec<LinkConfig>,
    /// What this arm's devices can do beyond the common set (all off unless declared).
    #[serde(default)]
    pub capabilities: Capabilities,
}

/// `[capabilities]` of an arm file: features only some arms (or firmware) have.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Capabilities {
    /// The devices have a torque mode (BPL MODE 0x30 with TORQUE 0x0B in N·m): Bravo MKII
    /// only, not Alpha nor Bravo MKI.
    #[serde(default)]
    pub torque_mode: bool,
}

fn finite(field: String, v: f64) -> Result<(), FieldError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(FieldError::new(field, format!("must be finite, got {v}")))
    }
}

fn positive(field: String, v: f64) -> Result<(), FieldError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(FieldError::new(field, format!("must be > 0, got {v}")))
    }
}

fn non_negative(field: String, v: f64) -> Result<(), FieldError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(FieldError::new(field, format!("must be >= 0, got {v}")))
    }
}

/// Symmetric, positive definite and satisfying the triangle inequality (a physical inertia).
fn check_inertia(field: String, i: &[[f64; 3]; 3]) -> Result<(), FieldError> {
    for r in i.iter().flatten() {
        finite(field.clone(), *r)?;
    }
    let scale = i[0][0].abs() + i[1][1].abs() + i[2][2].abs();
    for (a, b) in [(0, 1), (0, 2), (1, 2)] {
        if (i[a][b] - i[b][a]).abs() > 1e-9 * scale.max(1e-12) {
            return Err(FieldError::new(
                format!("{field}[{a}][{b}]"),
                format!("not symmetric: {} vs {}", i[a][b], i[b][a]),
            ));
        }
    }
    let m = nalgebra::Matrix3::from_fn(|r, c| i[r][c]);
    let eig = m.symmetric_eigenvalues();
    let (e0, e1, e2) = (eig[0], eig[1], eig[2]);
    if eig.iter().any(|e| *e <= 0.0) {
        return Err(FieldError::new(
            field,
            format!("not positive definite (eigenvalues {e0:.3e}, {e1:.3e}, {e2:.3e})"),
        ));
    }
    let tol = 1e-9 * scale;
    if e0 + e1 < e2 - tol || e0 + e2 < e1 - tol || e1 + e2 < e0 - tol {
        return Err(FieldError::new(
            field,
            format!("principal moments {e0:.3e}, {e1:.3e}, {e2:.3e} break the triangle inequality"),
        ));
    }
    Ok(())
}

impl ArmFile {
    /// Read and validate an arm description.
    pub fn load(file: &Path) -> Result<Self, ConfigError> {
        let arm: ArmFile = read_toml(file)?;
        arm.validate().map_err(|e| e.in_file(file))?;
        Ok(arm)
    }

    /// Rejects impossible values; the error names the field path and the value.
    pub fn validate(&self) -> Result<(), FieldError> {
        self.validate_hydrodynamics_and_mount()?;
        let row_joints = self.validate_dh()?;
        self.validate_joint_order(&row_joints)?;
        let ids = self.validate_joints()?;
        self.validate_jaw(&ids)?;
        self.validate_links()
    }

    fn validate_hydrodynamics_and_mount(&self) -> Result<(), FieldError> {
        let h = &self.hydrodynamics;
        non_negative(
            "hydrodynamics.drag_coefficient_normal".into(),
            h.drag_coefficient_normal,
        )?;
        non_negative(
            "hydrodynamics.drag_coefficient_axial".into(),
            h.drag_coefficient_axial,
        )?;
        non_negative(
            "hydrodynamics.linear_drag_n_s_per_m2".into(),
            h.linear_drag_n_s_per_m2,
        )?;
        non_negative(
            "hydrodynamics.added_mass_coefficient".into(),
            h.added_mass_coefficient,
        )?;
        for (k, v) in self
            .mount
            .position_m
            .iter()
            .chain(&self.mount.rpy_rad)
            .enumerate()
        {
            let name = if k < 3 { "position_m" } else { "rpy_rad" };
            finite(format!("mount.{name}[{}]", k % 3), *v)?;
        }
        Ok(())
    }

    /// The DH rows; the joints they move, in order.
    fn validate_dh(&self) -> Result<Vec<&str>, FieldError> {
        if self.dh.is_empty() {
            return Err(FieldError::new("dh", "at least one DH row is needed"));
        }
        let mut row_joints: Vec<&str> = Vec::new();
        for (r, row) in self.dh.iter().enumerate() {
            for (k, v) in [
                ("d_m", row.d_m),
                ("a_m", row.a_m),
                ("alpha_rad", row.alpha_rad),
                ("theta_offset_rad", row.theta_offset_rad),
            ] {
                finite(format!("dh[{r}].{k}"), v)?;
            }
            match (row.kind, &row.joint) {
                (DhKind::Fixed, Some(j)) => {
                    return Err(FieldError::new(
                        format!("dh[{r}].joint"),
                        format!("a fixed row moves no joint, got {j:?}"),
                    ))
                }
                (DhKind::Fixed, None) => {}
                (_, None) => {
                    return Err(FieldError::new(
                        format!("dh[{r}].joint"),
                        "a revolute/prismatic row must name its joint",
                    ))
                }
                (_, Some(j)) => {
                    if row_joints.contains(&j.as_str()) {
                        return Err(FieldError::new(
                            format!("dh[{r}].joint"),
                            format!("joint {j:?} is moved by two rows"),
                        ));
                    }
                    row_joints.push(j);
                }
            }
        }
        if row_joints.is_empty() {
            return Err(FieldError::new("dh", "no revolute or prismatic row"));
        }
        if row_joints.len() > crate::arm::MAX_JOINTS {
            return Err(FieldError::new(
                "dh",
                format!(
                    "{} joints, at most {}",
                    row_joints.len(),
                    crate::arm::MAX_JOINTS
                ),
            ));
        }
        Ok(row_joints)
    }

    fn validate_joint_order(&self, row_joints: &[&str]) -> Result<(), FieldError> {
        // joints: same names, same order as the DH rows
        let names: Vec<&str> = self.joint.iter().map(|j| j.name.as_str()).collect();
        for (i, j) in self.joint.iter().enumerate() {
            if !row_joints.contains(&j.name.as_str()) {
                return Err(FieldError::new(
                    format!("joint[{i}].name"),
                    format!(
                        "unknown joint {:?}: the DH rows move {}",
                        j.name,
                        row_joints.join(", ")
                    ),
                ));
            }
        }
        if names != row_joints {
            return Err(FieldError::new(
                "joint",
                format!(
                    "joints must be listed once each in DH order ({}), got {}",
                    row_joints.join(", "),
                    names.join(", ")
                ),
            ));
        }
        Ok(())
    }

    /// Each joint's limits and drive; their device ids.
    fn validate_joints(&self) -> Result<Vec<u8>, FieldError> {
        let mut ids: Vec<u8> = Vec::new();
        for (i, j) in self.joint.iter().enumerate() {
            let f = |k: &str| format!("joint[{i}].{k}");
            if j.name == JAW_NAME {
                return Err(FieldError::new(f("name"), "\"jaw\" is reserved for [jaw]"));
            }
            if ids.contains(&j.device_id) {
                return Err(FieldError::new(
                    f("device_id"),
                    format!("{} is used twice", j.device_id),
                ));
            }
            ids.push(j.device_id);
            match (j.continuous, j.position_min_rad, j.position_max_rad) {
                (true, None, None) => {}
                (true, _, _) => {
                    return Err(FieldError::new(
                        f("continuous"),
                        "a continuous joint has no position_min_rad/position_max_rad",
                    ))
                }
                (false, Some(lo), Some(hi)) => {
                    finite(f("position_min_rad"), lo)?;
                    finite(f("position_max_rad"), hi)?;
                    if lo >= hi {
                        return Err(FieldError::new(
                            f("position_min_rad"),
                            format!("min {lo} must be below max {hi}"),
                        ));
                    }
                }
                (false, _, _) => return Err(FieldError::new(
                    f("position_min_rad"),
                    "position_min_rad and position_max_rad are required unless continuous = true",
                )),
            }
            positive(f("velocity_max_rad_s"), j.velocity_max_rad_s)?;
            positive(f("effort_max_nm"), j.effort_max_nm)?;
            positive(f("current_max_a"), j.current_max_a)?;
            positive(
                f("motor_torque_constant_nm_per_a"),
                j.motor_torque_constant_nm_per_a,
            )?;
            positive(f("gear_ratio"), j.gear_ratio)?;
            if !(j.efficiency > 0.0 && j.efficiency <= 1.0) {
                return Err(FieldError::new(
                    f("efficiency"),
                    format!("must be in (0, 1], got {}", j.efficiency),
                ));
            }
            non_negative(
                f("friction_viscous_nm_s_per_rad"),
                j.friction_viscous_nm_s_per_rad,
            )?;
            non_negative(f("friction_coulomb_nm"), j.friction_coulomb_nm)?;
            if let Some(fs) = j.friction_static_nm {
                if !(fs.is_finite() && fs >= j.friction_coulomb_nm) {
                    return Err(FieldError::new(
                        f("friction_static_nm"),
                        format!(
                            "must be finite and >= friction_coulomb_nm ({}), got {fs}",
                            j.friction_coulomb_nm
                        ),
                    ));
                }
            }
            non_negative(f("armature_kg_m2"), j.armature_kg_m2)?;
        }
        Ok(ids)
    }

    /// The jaw, whose device id must not be a joint's (`ids`).
    fn validate_jaw(&self, ids: &[u8]) -> Result<(), FieldError> {
        if let Some(jaw) = &self.jaw {
            if ids.contains(&jaw.device_id) {
                return Err(FieldError::new(
                    "jaw.device_id",
                    format!("{} is also a joint's device id", jaw.device_id),
                ));
            }
            finite("jaw.position_min_m".into(), jaw.position_min_m)?;
            finite("jaw.position_max_m".into(), jaw.position_max_m)?;
            if jaw.position_min_m >= jaw.position_max_m {
                return Err(FieldError::new(
                    "jaw.position_min_m",
                    format!(
                        "min {} must be below max {}",
                        jaw.position_min_m, jaw.position_max_m
                    ),
                ));
            }
            positive("jaw.velocity_max_m_s".into(), jaw.velocity_max_m_s)?;
            positive("jaw.current_max_a".into(), jaw.current_max_a)?;
            if let Some(g) = jaw.grip_current_a {
                positive("jaw.grip_current_a".into(), g)?;
                if g > jaw.current_max_a {
                    return Err(FieldError::new(
                        "jaw.grip_current_a",
                        format!("{g} A is above current_max_a {} A", jaw.current_max_a),
                    ));
                }
            }
        }
        Ok(())
    }

    fn validate_links(&self) -> Result<(), FieldError> {
        if self.link.is_empty() {
            return Err(FieldError::new("link", "at least one link is needed"));
        }
        for (i, l) in self.link.iter().enumerate() {
            let f = |k: &str| format!("link[{i}].{k}");
            if l.dh_frame > self.dh.len() {
                return Err(FieldError::new(
                    f("dh_frame"),
                    format!(
                        "{} is beyond the last DH frame {}",
                        l.dh_frame,
                        self.dh.len()
                    ),
                ));
            }
            non_negative(f("mass_kg"), l.mass_kg)?;
            non_negative(f("volume_m3"), l.volume_m3)?;
            for k in 0..3 {
                finite(format!("link[{i}].com_m[{k}]"), l.com_m[k])?;
                finite(format!("link[{i}].cob_m[{k}]"), l.cob_m[k])?;
            }
            if l.mass_kg > 0.0 {
                check_inertia(f("inertia_com_kg_m2"), &l.inertia_com_kg_m2)?;
            }
            let c = &l.cylinder;
            positive(f("cylinder.radius_m"), c.radius_m)?;
            positive(f("cylinder.length_m"), c.length_m)?;
            let n = (c.axis[0].powi(2) + c.axis[1].powi(2) + c.axis[2].powi(2)).sqrt();
            if n.is_nan() || (n - 1.0).abs() >= 1e-6 {
                return Err(FieldError::new(
                    f("cylinder.axis"),
                    format!("must be a unit vector, has length {n}"),
                ));
            }
        }
        Ok(())
    }

    /// Names of the chain's joints, base to tip.
    pub fn joint_names(&self) -> impl Iterator<Item = &str> {
        self.joint.iter().map(|j| j.name.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(name: &str) -> ArmFile {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("config/arms/{name}.toml"));
        ArmFile::load(&p).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn shipped_arms_load_and_validate() {
        let a = load("alpha5");
        assert_eq!(a.joint_names().collect::<Vec<_>>(), ["E", "D", "C", "B"]);
        let b = load("bravo7");
        assert_eq!(
            b.joint_names().collect::<Vec<_>>(),
            ["G", "F", "E", "D", "C", "B"]
        );
        let mass: f64 = b.link.iter().map(|l| l.mass_kg).sum();
        assert!((mass - 10.95).abs() < 1e-9, "{mass}");
        let vol: f64 = a.link.iter().map(|l| l.volume_m3).sum();
        assert!((vol - 0.000573).abs() < 1e-12, "{vol}");
    }

    fn expect_field(arm: &ArmFile, field: &str) {
        match arm.validate() {
            Err(e) => assert_eq!(e.field, field, "{e:?}"),
            Ok(()) => panic!("accepted a bad {field}"),
        }
    }

    #[test]
    fn impossible_values_are_refused_by_field() {
        let good = load("alpha5");
        let mut a = good.clone();
        a.link[2].mass_kg = -1.0;
        expect_field(&a, "link[2].mass_kg");

        let mut a = good.clone();
        a.link[1].inertia_com_kg_m2[0][0] = -1e-3;
        expect_field(&a, "link[1].inertia_com_kg_m2");

        let mut a = good.clone();
        a.link[1].inertia_com_kg_m2 = [[1e-3, 0.0, 0.0], [0.0, 1e-3, 0.0], [0.0, 0.0, 3e-3]];
        expect_field(&a, "link[1].inertia_com_kg_m2"); // triangle inequality

        let mut a = good.clone();
        a.link[1].inertia_com_kg_m2[0][1] = 1e-4;
        expect_field(&a, "link[1].inertia_com_kg_m2[0][1]");

        let mut a = good.clone();
        a.joint[1].position_min_rad = Some(4.0);
        expect_field(&a, "joint[1].position_min_rad");

        let mut a = good.clone();
        a.joint[0].name = "Q".into();
        expect_field(&a, "joint[0].name");

        let mut a = good.clone();
        a.joint.swap(0, 1);
        expect_field(&a, "joint");

        let mut a = good.clone();
        a.joint[3].device_id = 5;
        expect_field(&a, "joint[3].device_id");

        let mut a = good.clone();
        a.link[0].cylinder.axis = [1.0, 1.0, 0.0];
        expect_field(&a, "link[0].cylinder.axis");

        let mut a = good.clone();
        a.jaw.as_mut().unwrap().position_max_m = -0.1;
        expect_field(&a, "jaw.position_min_m");

        let mut a = good;
        a.joint[2].efficiency = 1.5;
        expect_field(&a, "joint[2].efficiency");
    }

    #[test]
    fn unknown_keys_are_refused_with_their_name() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/arms/alpha5.toml");
        let text = std::fs::read_to_string(p).unwrap();
        let bad = text.replacen("gear_ratio =", "gear_ration =", 1);
        let err = toml::from_str::<ArmFile>(&bad).unwrap_err().to_string();
        assert!(err.contains("gear_ration"), "{err}");
    }
}
