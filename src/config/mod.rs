//! Configuration: the controller's file (`config/mavarm.toml`) and the arm descriptions
//! (`config/arms/*.toml`).
//!
//! Every struct denies unknown fields, and every key carries its unit in its name. Loading is
//! two steps: serde parses (an unknown or mistyped key is reported with its path by toml), then
//! [`validate`](ArmFile::validate) rejects impossible values with the field path and the value.
//! [`ConfigError`] always names the file.

mod arm;
pub mod to_model;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub use arm::*;

use crate::arm::BusConfig;

/// A configuration error: which file, which field, what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {source}")]
    Read {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: {message}")]
    Parse { file: PathBuf, message: String },
    #[error("{file}: {field}: {message}")]
    Invalid {
        file: PathBuf,
        field: String,
        message: String,
    },
}

/// A validation failure before the file name is attached.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    pub field: String,
    pub message: String,
}

impl FieldError {
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            message: message.into(),
        }
    }
    fn in_file(self, file: &Path) -> ConfigError {
        ConfigError::Invalid {
            file: file.to_owned(),
            field: self.field,
            message: self.message,
        }
    }
}

pub(crate) fn read_toml<T: for<'de> Deserialize<'de>>(file: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(file).map_err(|source| ConfigError::Read {
        file: file.to_owned(),
        source,
    })?;
    toml::from_str(&text).map_err(|e| ConfigError::Parse {
        file: file.to_owned(),
        message: e.to_string().trim_end().to_owned(),
    })
}

fn default_density() -> f64 {
    crate::model::SEA_WATER_DENSITY_KG_M3
}
fn default_true() -> bool {
    true
}

/// `[arm]`: which arm description to use.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmRef {
    /// Path of the arm description, relative to this config file (or absolute).
    pub file: PathBuf,
}

/// `[water]`: where the vehicle dives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WaterConfig {
    /// 1025 for sea water, 1000 for fresh water.
    #[serde(default = "default_density")]
    pub density_kg_m3: f64,
}

impl Default for WaterConfig {
    fn default() -> Self {
        Self {
            density_kg_m3: default_density(),
        }
    }
}

/// `[model]`: which terms the controller's model includes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Buoyancy, added mass and drag.
    #[serde(default = "default_true")]
    pub hydrodynamics: bool,
    #[serde(default = "default_true")]
    pub friction: bool,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            hydrodynamics: true,
            friction: true,
        }
    }
}

/// The controller's configuration file as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfigFile {
    pub arm: ArmRef,
    #[serde(default)]
    pub water: WaterConfig,
    #[serde(default)]
    pub model: ModelConfig,
    pub bus: BusConfig,
}

/// The resolved configuration: the file plus the arm description it points to.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Config {
    pub file: PathBuf,
    pub water: WaterConfig,
    pub model: ModelConfig,
    pub bus: BusConfig,
    pub arm_file: PathBuf,
    pub arm: ArmFile,
}

impl Config {
    /// Read, resolve and validate `file`.
    pub fn load(file: &Path) -> Result<Self, ConfigError> {
        let raw: ConfigFile = read_toml(file)?;
        let arm_file = if raw.arm.file.is_absolute() {
            raw.arm.file.clone()
        } else {
            file.parent()
                .unwrap_or_else(|| Path::new("."))
                .join(&raw.arm.file)
        };
        let arm = ArmFile::load(&arm_file)?;
        let water = raw.water;
        if !(water.density_kg_m3.is_finite() && (500.0..=2000.0).contains(&water.density_kg_m3)) {
            return Err(FieldError::new(
                "water.density_kg_m3",
                format!("must be in [500, 2000], got {}", water.density_kg_m3),
            )
            .in_file(file));
        }
        let bus = raw.bus;
        bus.validate().map_err(|m| {
            let (field, message) = m.split_once(": ").unwrap_or(("bus", m.as_str()));
            FieldError::new(field, message).in_file(file)
        })?;
        // Every bus joint must be one of the arm's joints (or its jaws), and every arm joint
        // must be on the bus.
        let known: Vec<&str> = arm
            .joint
            .iter()
            .map(|j| j.name.as_str())
            .chain(arm.jaw.as_ref().map(|_| JAW_NAME))
            .collect();
        for (i, j) in bus.joints.iter().enumerate() {
            if !known.contains(&j.name.as_str()) {
                return Err(FieldError::new(
                    format!("bus.joints[{i}].name"),
                    format!(
                        "unknown joint {:?}: the arm {} has {}",
                        j.name,
                        arm.name,
                        known.join(", ")
                    ),
                )
                .in_file(file));
            }
        }
        for j in &arm.joint {
            if !bus.joints.iter().any(|b| b.name == j.name) {
                return Err(FieldError::new(
                    "bus.joints",
                    format!(
                        "joint {:?} of the arm {} is not on the bus",
                        j.name, arm.name
                    ),
                )
                .in_file(file));
            }
        }
        Ok(Self {
            file: file.to_owned(),
            water,
            model: raw.model,
            bus,
            arm_file,
            arm,
        })
    }
}

/// Resolve `--arm NAME|FILE`: a bare name is looked up as `config/arms/NAME.toml` under the
/// current directory, then next to the executable's project; anything with a `/` or a `.toml`
/// suffix is a path.
pub fn arm_path(name_or_file: &str) -> PathBuf {
    let p = Path::new(name_or_file);
    if name_or_file.contains('/') || name_or_file.ends_with(".toml") {
        return p.to_owned();
    }
    let rel = Path::new("config")
        .join("arms")
        .join(format!("{name_or_file}.toml"));
    if rel.exists() {
        return rel;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}
