//! The vehicle description (`config/vehicles/*.toml`): the volumes fixed to the vehicle that
//! the arm's links must keep out of (`[[keepout]]`, boxes, cylinders and spheres in the
//! vehicle's FRD body frame) and the damper that keeps them out (`[damper]`). Pointed to by the
//! controller's `[vehicle] file`; validated with the field path, turned into
//! [`crate::control::keepout`]'s volumes by [`VehicleFile::volumes`].

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::{read_toml, ConfigError, FieldError};
use crate::control::keepout::{KeepoutConfig, Volume, VolumeShape};

/// `[vehicle]` in the controller's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleRef {
    /// Path of the vehicle description, relative to this config file (or absolute).
    pub file: PathBuf,
}

/// A keep-out volume's shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ShapeKind {
    /// `size_m` = [x, y, z] full lengths along the volume's axes.
    Box,
    /// `radius_m` and `length_m`, along the volume's z axis.
    Cylinder,
    /// `radius_m`.
    Sphere,
}

/// One `[[keepout]]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeepoutVolume {
    pub name: String,
    pub shape: ShapeKind,
    /// The volume's centre in the vehicle's FRD body frame (x forward, y right, z down), m.
    pub position_m: [f64; 3],
    /// Roll, pitch, yaw (Z-Y-X) of the volume's axes in the body frame.
    #[serde(default)]
    pub rpy_rad: [f64; 3],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub size_m: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius_m: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub length_m: Option<f64>,
}

/// `[damper]`: how the links are kept out.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Damper {
    /// No approach closer than this, m.
    pub margin_m: f64,
    /// Farther than this a link moves freely, m.
    pub influence_m: f64,
    /// The approach speed allowed at the influence distance, m/s.
    pub max_approach_m_s: f64,
}

impl Default for Damper {
    fn default() -> Self {
        let k = KeepoutConfig::default();
        Self {
            margin_m: k.margin_m,
            influence_m: k.influence_m,
            max_approach_m_s: k.max_approach_m_s,
        }
    }
}

/// A vehicle description file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleFile {
    pub name: String,
    #[serde(default)]
    pub damper: Damper,
    #[serde(default)]
    pub keepout: Vec<KeepoutVolume>,
}

impl VehicleFile {
    /// Read and validate `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let v: VehicleFile = read_toml(path)?;
        v.validate().map_err(|e| e.in_file(path))?;
        Ok(v)
    }

    pub fn validate(&self) -> Result<(), FieldError> {
        let d = &self.damper;
        let ok = |x: f64| x.is_finite() && x >= 0.0;
        if !(ok(d.margin_m) && ok(d.influence_m) && d.influence_m > d.margin_m) {
            return Err(FieldError::new(
                "damper.influence_m",
                format!(
                    "needs 0 <= margin_m ({}) < influence_m ({})",
                    d.margin_m, d.influence_m
                ),
            ));
        }
        if !ok(d.max_approach_m_s) {
            return Err(FieldError::new(
                "damper.max_approach_m_s",
                "must be finite and >= 0",
            ));
        }
        for (i, v) in self.keepout.iter().enumerate() {
            v.validate(&format!("keepout[{i}]"))?;
            if self.keepout[..i].iter().any(|o| o.name == v.name) {
                return Err(FieldError::new(
                    format!("keepout[{i}].name"),
                    format!("{:?} is used twice", v.name),
                ));
            }
        }
        Ok(())
    }

    /// The damper's settings for [`crate::control::keepout::Keepout`].
    pub fn keepout_config(&self) -> KeepoutConfig {
        KeepoutConfig {
            margin_m: self.damper.margin_m,
            influence_m: self.damper.influence_m,
            max_approach_m_s: self.damper.max_approach_m_s,
            ..KeepoutConfig::default()
        }
    }

    /// The volumes (valid after [`Self::validate`]).
    pub fn volumes(&self) -> Vec<Volume> {
        self.keepout.iter().map(KeepoutVolume::volume).collect()
    }
}

impl KeepoutVolume {
    fn validate(&self, at: &str) -> Result<(), FieldError> {
        let field = |f: &str| format!("{at}.{f}");
        if self.name.trim().is_empty() {
            return Err(FieldError::new(field("name"), "must not be empty"));
        }
        for (k, x) in self.position_m.iter().chain(&self.rpy_rad).enumerate() {
            if !x.is_finite() {
                let f = if k < 3 { "position_m" } else { "rpy_rad" };
                return Err(FieldError::new(field(f), "must be finite"));
            }
        }
        let positive = |name: &str, v: Option<f64>| match v {
            Some(x) if x.is_finite() && x > 0.0 => Ok(()),
            Some(x) => Err(FieldError::new(
                field(name),
                format!("must be > 0, got {x}"),
            )),
            None => Err(FieldError::new(
                field(name),
                format!("a {:?} needs it", self.shape).to_lowercase(),
            )),
        };
        let unused = |name: &str, present: bool| {
            if present {
                Err(FieldError::new(
                    field(name),
                    format!("not a size of a {:?}", self.shape).to_lowercase(),
                ))
            } else {
                Ok(())
            }
        };
        match self.shape {
            ShapeKind::Box => {
                let s = self
                    .size_m
                    .ok_or_else(|| FieldError::new(field("size_m"), "a box needs it"))?;
                for x in s {
                    positive("size_m", Some(x))?;
                }
                unused("radius_m", self.radius_m.is_some())?;
                unused("length_m", self.length_m.is_some())
            }
            ShapeKind::Cylinder => {
                positive("radius_m", self.radius_m)?;
                positive("length_m", self.length_m)?;
                unused("size_m", self.size_m.is_some())
            }
            ShapeKind::Sphere => {
                positive("radius_m", self.radius_m)?;
                unused("size_m", self.size_m.is_some())?;
                unused("length_m", self.length_m.is_some())
            }
        }
    }

    fn volume(&self) -> Volume {
        let [x, y, z] = self.position_m;
        let [r, p, w] = self.rpy_rad;
        let shape = match self.shape {
            ShapeKind::Box => {
                let s = self.size_m.unwrap_or([0.0; 3]);
                VolumeShape::Box {
                    half_extents_m: Vector3::new(s[0], s[1], s[2]) / 2.0,
                }
            }
            ShapeKind::Cylinder => VolumeShape::Cylinder {
                radius_m: self.radius_m.unwrap_or(0.0),
                length_m: self.length_m.unwrap_or(0.0),
            },
            ShapeKind::Sphere => VolumeShape::Sphere {
                radius_m: self.radius_m.unwrap_or(0.0),
            },
        };
        Volume {
            name: self.name.clone(),
            shape,
            t_vehicle_volume: Isometry3::from_parts(
                Translation3::new(x, y, z),
                UnitQuaternion::from_euler_angles(r, p, w),
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config/vehicles/bluerov2_heavy.toml")
    }

    #[test]
    fn the_bluerov2_heavy_template_loads_with_its_volumes() {
        let v = VehicleFile::load(&shipped()).unwrap();
        let names: Vec<&str> = v.keepout.iter().map(|k| k.name.as_str()).collect();
        for want in ["frame", "camera dome", "tether exit"] {
            assert!(names.contains(&want), "{names:?}");
        }
        assert!(names.iter().filter(|n| n.contains("thruster")).count() >= 8);
        assert_eq!(v.volumes().len(), v.keepout.len());
    }

    #[test]
    fn a_bad_volume_names_its_field() {
        let text = r#"
            name = "test"
            [[keepout]]
            name = "a"
            shape = "sphere"
            position_m = [0.0, 0.0, 0.0]
            radius_m = 0.1
            [[keepout]]
            name = "b"
            shape = "cylinder"
            position_m = [0.0, 0.0, 0.0]
            radius_m = 0.1
        "#;
        let v: VehicleFile = toml::from_str(text).unwrap();
        let e = v.validate().unwrap_err();
        assert_eq!(e.field, "keepout[1].length_m");
        let mut v2 = v.clone();
        v2.keepout[1].length_m = Some(0.2);
        v2.keepout[1].name = "a".into();
        assert_eq!(v2.validate().unwrap_err().field, "keepout[1].name");
        v2.keepout[1].name = "b".into();
        v2.keepout[0].size_m = Some([1.0; 3]);
        assert_eq!(v2.validate().unwrap_err().field, "keepout[0].size_m");
        v2.keepout[0].size_m = None;
        v2.damper.influence_m = 0.01;
        assert_eq!(v2.validate().unwrap_err().field, "damper.influence_m");
        assert!(toml::from_str::<VehicleFile>("name = \"x\"\nmass = 1").is_err());
    }
}
