//! Calibration files: what a free-motion identification ([`crate::identify`]) found
//! of an arm's joints, applied over its arm file.
//!
//! ```toml
//! arm = "bravo7"
//! [[joint]]
//! name = "F"
//! torque_constant_scale = 0.957          # the true torque per ampere / the arm file's
//! friction_coulomb_nm = 7.61
//! friction_viscous_nm_s_per_rad = 30.2
//! link_mass_scale = 1.12                 # the links this joint moves (not its children's)
//! link_volume_scale = 0.95
//! ```
//!
//! A config names one with `[arm] calibration = "..."` (relative to the config file). Joints it
//! does not list keep the arm file's values. The scale multiplies the motor's torque constant
//! (so the currents are read, and commanded, with the identified torque per ampere); the
//! friction replaces the arm file's, and an identified breakaway torque
//! (`friction_static_nm`) is scaled with the Coulomb level. The link scales multiply the mass
//! (and with it the inertia: the same shape, a denser material) and the displaced volume of
//! every link the joint moves directly; without them the links stay as the arm file has them.
//! A calibration is made against the arm file as shipped: its scales mean nothing on top of
//! another calibration.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{read_toml, ArmFile, ConfigError, FieldError};
use crate::identify::JointCalibration;

/// A calibration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationFile {
    /// The arm file's `name` it was made on.
    pub arm: String,
    /// How it was made (free text).
    #[serde(default)]
    pub note: String,
    #[serde(default)]
    pub joint: Vec<JointCalibrationEntry>,
}

/// `[[joint]]` of a calibration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointCalibrationEntry {
    pub name: String,
    /// The identified torque per ampere over the arm file's.
    pub torque_constant_scale: f64,
    pub friction_coulomb_nm: f64,
    pub friction_viscous_nm_s_per_rad: f64,
    /// The identified mass and displaced volume of the links this joint moves, over the arm
    /// file's (none: as the arm file has them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub link_mass_scale: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub link_volume_scale: Option<f64>,
    /// The fit: windows used, and the RMS of their torque balance before and after (N·m).
    #[serde(default)]
    pub windows: u32,
    #[serde(default)]
    pub rms_before_nm: f64,
    #[serde(default)]
    pub rms_after_nm: f64,
}

/// The range a torque-constant scale must fall in.
pub const TORQUE_SCALE_RANGE: [f64; 2] = [0.5, 2.0];
/// The range a link's mass or volume scale must fall in.
pub const LINK_SCALE_RANGE: [f64; 2] = [0.3, 3.0];

impl CalibrationFile {
    pub fn load(file: &Path) -> Result<Self, ConfigError> {
        read_toml(file)
    }

    /// The identified joints of `fit` (model order, named by `names`) for `arm`; a joint the
    /// fit did not identify is left out (it keeps the arm file's values) unless its link's
    /// weight was (then its own values are the arm file's). A link scale the fit held at 1 is
    /// left out.
    pub fn from_fit(arm: &str, names: &[String], fit: &[JointCalibration], note: &str) -> Self {
        Self {
            arm: arm.to_owned(),
            note: note.to_owned(),
            joint: names
                .iter()
                .zip(fit)
                .filter(|(_, f)| f.identified || f.mass_scale != 1.0 || f.volume_scale != 1.0)
                .map(|(name, f)| JointCalibrationEntry {
                    name: name.clone(),
                    torque_constant_scale: f.torque_scale,
                    friction_coulomb_nm: f.coulomb_nm,
                    friction_viscous_nm_s_per_rad: f.viscous_nm_s_per_rad,
                    link_mass_scale: (f.mass_scale != 1.0).then_some(f.mass_scale),
                    link_volume_scale: (f.volume_scale != 1.0).then_some(f.volume_scale),
                    windows: f.windows,
                    rms_before_nm: f.rms_before_nm,
                    rms_after_nm: f.rms_after_nm,
                })
                .collect(),
        }
    }

    /// As TOML, with a header comment.
    pub fn to_toml(&self) -> Result<String, toml::ser::Error> {
        Ok(format!(
            "# A joint calibration (torque constants and friction from free motion), made by\n\
             # `mavarm calibrate`; name it in a config with `[arm] calibration = \"<this file>\"`.\n{}",
            toml::to_string(self)?
        ))
    }

    /// Every value possible, every joint named once.
    pub fn validate(&self) -> Result<(), FieldError> {
        for (k, j) in self.joint.iter().enumerate() {
            let field = |f: &str| format!("joint[{k}] ({}).{f}", j.name);
            let [lo, hi] = TORQUE_SCALE_RANGE;
            if !(j.torque_constant_scale.is_finite()
                && (lo..=hi).contains(&j.torque_constant_scale))
            {
                return Err(FieldError::new(
                    field("torque_constant_scale"),
                    format!("must be in [{lo}, {hi}], got {}", j.torque_constant_scale),
                ));
            }
            for (name, v) in [
                ("friction_coulomb_nm", j.friction_coulomb_nm),
                (
                    "friction_viscous_nm_s_per_rad",
                    j.friction_viscous_nm_s_per_rad,
                ),
            ] {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(FieldError::new(
                        field(name),
                        format!("must be >= 0, got {v}"),
                    ));
                }
            }
            let [lo, hi] = LINK_SCALE_RANGE;
            for (name, v) in [
                ("link_mass_scale", j.link_mass_scale),
                ("link_volume_scale", j.link_volume_scale),
            ] {
                if let Some(v) = v {
                    if !(v.is_finite() && (lo..=hi).contains(&v)) {
                        return Err(FieldError::new(
                            field(name),
                            format!("must be in [{lo}, {hi}], got {v}"),
                        ));
                    }
                }
            }
            if self.joint[..k].iter().any(|o| o.name == j.name) {
                return Err(FieldError::new(field("name"), "named twice"));
            }
        }
        Ok(())
    }
}

impl ArmFile {
    /// This arm with `cal` applied (see the module doc). Errors name the calibration's field.
    pub fn calibrated(&self, cal: &CalibrationFile) -> Result<ArmFile, FieldError> {
        if cal.arm != self.name {
            return Err(FieldError::new(
                "arm",
                format!("made on arm `{}`, this arm is `{}`", cal.arm, self.name),
            ));
        }
        cal.validate()?;
        let mut arm = self.clone();
        // the joint each link moves with, for the link scales
        let owners = super::to_model::link_joints(self);
        for (k, c) in cal.joint.iter().enumerate() {
            let j = arm
                .joint
                .iter_mut()
                .find(|j| j.name == c.name)
                .ok_or_else(|| {
                    FieldError::new(
                        format!("joint[{k}].name"),
                        format!("the arm has no joint `{}`", c.name),
                    )
                })?;
            j.motor_torque_constant_nm_per_a *= c.torque_constant_scale;
            if let Some(fs) = j.friction_static_nm.as_mut() {
                if j.friction_coulomb_nm > 0.0 {
                    *fs *= c.friction_coulomb_nm / j.friction_coulomb_nm;
                }
            }
            j.friction_coulomb_nm = c.friction_coulomb_nm;
            j.friction_viscous_nm_s_per_rad = c.friction_viscous_nm_s_per_rad;
            // (a scale the file leaves out is 1: an exact product)
            let ms = c.link_mass_scale.unwrap_or(1.0);
            let vs = c.link_volume_scale.unwrap_or(1.0);
            let moved = arm.link.iter_mut().zip(&owners);
            for (link, _) in moved.filter(|(_, o)| o.as_deref() == Some(c.name.as_str())) {
                link.mass_kg *= ms;
                link.inertia_com_kg_m2
                    .iter_mut()
                    .flatten()
                    .for_each(|x| *x *= ms);
                link.volume_m3 *= vs;
            }
        }
        arm.validate()?;
        Ok(arm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bravo() -> ArmFile {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/arms/bravo7.toml");
        ArmFile::load(&p).unwrap()
    }

    fn fit(scale: f64, identified: bool) -> JointCalibration {
        JointCalibration {
            torque_scale: scale,
            coulomb_nm: 8.0,
            viscous_nm_s_per_rad: 20.0,
            std: [0.01; 3],
            mass_scale: 1.0,
            volume_scale: 1.0,
            link_std: [0.0; 2],
            windows: 120,
            rms_before_nm: 2.0,
            rms_after_nm: 0.3,
            identified,
            reason: None,
        }
    }

    #[test]
    fn a_calibration_scales_the_torque_constant_and_replaces_the_friction() {
        let arm = bravo();
        let names = vec!["F".to_string(), "E".to_string()];
        let cal =
            CalibrationFile::from_fit("bravo7", &names, &[fit(1.1, true), fit(0.9, false)], "test");
        // the joint the fit did not identify is not written
        assert_eq!(cal.joint.len(), 1);
        let text = cal.to_toml().unwrap();
        let back: CalibrationFile = toml::from_str(&text).unwrap();
        assert_eq!(back, cal);
        let out = arm.calibrated(&back).unwrap();
        let (a, b) = (
            arm.joint.iter().find(|j| j.name == "F").unwrap(),
            out.joint.iter().find(|j| j.name == "F").unwrap(),
        );
        assert!(
            (b.motor_torque_constant_nm_per_a - 1.1 * a.motor_torque_constant_nm_per_a).abs()
                < 1e-12
        );
        assert_eq!(b.friction_coulomb_nm, 8.0);
        assert_eq!(b.friction_viscous_nm_s_per_rad, 20.0);
        let fs = a.friction_static_nm.unwrap() * 8.0 / a.friction_coulomb_nm;
        assert!((b.friction_static_nm.unwrap() - fs).abs() < 1e-9);
        // the others are untouched
        let e = |arm: &ArmFile| arm.joint.iter().find(|j| j.name == "E").cloned();
        assert_eq!(e(&arm), e(&out));
    }

    #[test]
    fn a_calibration_scales_the_weight_of_the_links_its_joint_moves() {
        let arm = bravo();
        let names = vec!["D".to_string(), "C".to_string()];
        // C's own values not identified, its link's weight was
        let mut c = fit(1.0, false);
        (c.mass_scale, c.volume_scale) = (1.2, 0.9);
        let cal = CalibrationFile::from_fit("bravo7", &names, &[fit(1.0, true), c], "");
        assert_eq!(cal.joint.len(), 2);
        assert_eq!(cal.joint[0].link_mass_scale, None);
        let back: CalibrationFile = toml::from_str(&cal.to_toml().unwrap()).unwrap();
        assert_eq!(back, cal);
        let out = arm.calibrated(&back).unwrap();
        let owners = super::super::to_model::link_joints(&arm);
        let mut moved = 0;
        for ((a, b), owner) in arm.link.iter().zip(&out.link).zip(&owners) {
            if owner.as_deref() == Some("C") {
                moved += 1;
                assert!((b.mass_kg - 1.2 * a.mass_kg).abs() < 1e-12, "{}", a.name);
                assert!(
                    (b.volume_m3 - 0.9 * a.volume_m3).abs() < 1e-12,
                    "{}",
                    a.name
                );
                let i = (b.inertia_com_kg_m2[1][1] - 1.2 * a.inertia_com_kg_m2[1][1]).abs();
                assert!(i < 1e-12, "{}", a.name);
                assert_eq!(b.com_m, a.com_m);
            } else {
                assert_eq!(a, b);
            }
        }
        // the wrist pitch's link only: C moves the roll joint B, whose links are B's
        assert_eq!(moved, 1, "{owners:?}");
        assert_eq!(owners[0], None, "the fixed base link moves with no joint");
        let mut bad = back.clone();
        bad.joint[1].link_volume_scale = Some(0.0);
        let e = arm.calibrated(&bad).unwrap_err();
        assert_eq!(e.field, "joint[1] (C).link_volume_scale");
    }

    #[test]
    fn a_bad_calibration_names_its_field() {
        let arm = bravo();
        let names = vec!["F".to_string()];
        let mut cal = CalibrationFile::from_fit("bravo7", &names, &[fit(1.0, true)], "");
        cal.arm = "alpha5".into();
        let e = arm.calibrated(&cal).unwrap_err();
        assert_eq!(e.field, "arm");
        cal.arm = "bravo7".into();
        cal.joint[0].torque_constant_scale = 3.0;
        let e = arm.calibrated(&cal).unwrap_err();
        assert_eq!(e.field, "joint[0] (F).torque_constant_scale");
        cal.joint[0].torque_constant_scale = 1.0;
        cal.joint[0].friction_viscous_nm_s_per_rad = -1.0;
        let e = arm.calibrated(&cal).unwrap_err();
        assert!(e.field.ends_with("friction_viscous_nm_s_per_rad"), "{e}");
        cal.joint[0].friction_viscous_nm_s_per_rad = 1.0;
        cal.joint[0].name = "Q".into();
        let e = arm.calibrated(&cal).unwrap_err();
        assert!(e.message.contains("no joint `Q`"), "{e}");
        assert!(toml::from_str::<CalibrationFile>("arm = \"x\"\ncolour = 1\n").is_err());
    }
}
