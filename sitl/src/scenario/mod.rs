//! Scenario files (`sitl/scenarios/*.toml`) and what the simulator makes of them.
//!
//! A scenario names the arm and its protocol, the seed, how the true arm differs from the
//! controller's config (`[mismatch]`), the water, the vehicle (an opaque table handed to the
//! vehicle-motion model), the contact environment, the faults and the task as a list of
//! `[[phase]]`s. The pieces:
//!
//! - `schema`: the serde types, one per table of the file;
//! - `merge`: `[arm_override.<arm>]`, a partial scenario deep-merged into the file when that arm
//!   is selected ([`Scenario::load_for_arm`], [`merge_override`]): tables merge key by key,
//!   `[[phase]]` and `[[contact.obstacle]]` element by element on their `name`, anything else
//!   replaces;
//! - `validate`: the structural checks and those against the selected arm (a tool target's
//!   orientation mode `"full" | "position_first" | "free"`, see [`OrientationMode`], where an arm
//!   with fewer than 6 joints cannot take `"full"`; `[sensors]`, the Bravo 7's wrist force/torque
//!   sensor, see [`Sensors`]);
//! - `build`: the plant configuration, faults, vehicle base and report samples of a scenario,
//!   and the controller's arm ([`SimSetup`]);
//! - `offline`: [`run_offline`], the scenario run in-process through the library's runtime
//!   cycle on a [`SteppedClock`](mavarm::runtime::SteppedClock) and a [`SimBus`] over the plant's devices, with one of the
//!   library's laws ([`OfflineOptions`]; the joint hold [`JointPd`](mavarm::control::JointPd)
//!   by default, the tests' end-to-end check; `mavarm-sitl demo --offline` runs the demo's
//!   default law).
//!
//! Reachability of the phase targets ([`Scenario::joint_targets`]) lives with the rest of the
//! phase-target code in [`crate::targets`].
//!
//! Frames: `world` is NED with the vehicle's nominal start position at the origin (yaw 0);
//! `base` is the arm's base frame (DH {0}, as mounted on the vehicle). Every key carries its unit.
//!
//! [`OrientationMode`]: mavarm::control::OrientationMode

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]
// Checks are written `!(x > lo)` on purpose: NaN must fail them.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

mod build;
mod merge;
mod offline;
mod schema;
mod validate;

use std::path::{Path, PathBuf};

use mavarm::model::ModelError;

use crate::plant::PlantError;
use crate::report::PhaseInfo;

pub use build::{SimSetup, VehicleBase};
pub use mavarm::control::min_jerk;
pub use merge::merge_override;
pub use offline::{
    calibration_scenario, run_calibration, run_offline, CalibrationRun, GraspRecord,
    OfflineOptions, RunOutput, SimBus, SmcTraceRow, VehicleCompensation,
};
pub use schema::{
    ArmName, Circle, ContactSection, Draw, FaultEvent, FaultKind, Faults, Initial, JawPhaseAction,
    Mismatch, ObjectConfig, ObjectShape, ObstacleConfig, ObstacleKind, Phase, PhaseKind,
    PlantSection, Protocol, Scenario, Sensors, Trajectory, Water, BRAVO7_FT_ORIGIN_TOOL_M,
};

/// Errors loading, validating or running a scenario; they name the file or field.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// (the cause of this one and the next is their source: printed after them by `{:#}`, not
    /// in the message too)
    #[error("{path}: cannot read")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: cannot parse")]
    Parse {
        path: String,
        source: Box<toml::de::Error>,
    },
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    #[error("phase {phase:?}: tool target not reachable (IK residual {residual_m:.4} m)")]
    Unreachable { phase: String, residual_m: f64 },
    #[error("plant: {0}")]
    Plant(#[from] PlantError),
    #[error("model: {0}")]
    Model(#[from] ModelError),
}

fn invalid(field: impl Into<String>, reason: impl Into<String>) -> ScenarioError {
    ScenarioError::Invalid {
        field: field.into(),
        reason: reason.into(),
    }
}

/// The simulator's scenarios as shipped (`sitl/scenarios/`), wherever the binary runs from.
pub fn scenarios_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios")
}

/// Resolve `--scenario NAME|FILE` as [`mavarm::config::arm_path`] resolves an arm: a file that
/// exists from the working directory is that file; a bare name (`tracking`, `tracking.toml`)
/// is in `sitl/scenarios/`; a relative path that does not exist here is taken from the
/// repository's root (`sitl/scenarios/faults.toml` works from any directory). Anything else
/// is returned as given, for the loader to name.
pub fn scenario_path(name_or_file: &Path) -> PathBuf {
    if name_or_file.exists() || name_or_file.is_absolute() {
        return name_or_file.to_owned();
    }
    let text = name_or_file.to_string_lossy();
    if !text.contains('/') {
        let file = if text.ends_with(".toml") {
            text.into_owned()
        } else {
            format!("{text}.toml")
        };
        return scenarios_dir().join(file);
    }
    let from_root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(name_or_file);
    if from_root.exists() {
        return from_root;
    }
    name_or_file.to_owned()
}

impl Scenario {
    /// [`Scenario::load_for_arm`] with the file's own arm.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        Self::load_for_arm(path, None)
    }

    /// Read and parse a scenario file for `arm` (`None`: the file's `arm`); see
    /// [`Scenario::parse_for_arm`]. Errors name the file.
    pub fn load_for_arm(path: &Path, arm: Option<ArmName>) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse_for_arm(&text, arm).map_err(|e| match e {
            ScenarioError::Parse { path: p, source } => ScenarioError::Parse {
                path: p.replacen("<text>", &path.display().to_string(), 1),
                source,
            },
            ScenarioError::Invalid { field, reason } => ScenarioError::Invalid {
                field: format!("{}: {field}", path.display()),
                reason,
            },
            other => other,
        })
    }

    /// [`Scenario::parse_for_arm`] with the file's own arm.
    pub fn parse(text: &str) -> Result<Self, ScenarioError> {
        Self::parse_for_arm(text, None)
    }

    /// Parse a scenario for `arm` (`None`: the file's `arm`). When the file has an
    /// `[arm_override.<arm>]` table for the selected arm, it is deep-merged into the file first
    /// ([`merge_override`]) and `arm` is set to the selected one; then the scenario is checked,
    /// structurally and against the arm (joint counts, orientation modes, sensors). The
    /// overrides of the OTHER arms are checked the same way, so a broken override is found
    /// whichever arm runs (their errors name `arm_override.<arm>`).
    pub fn parse_for_arm(text: &str, arm: Option<ArmName>) -> Result<Self, ScenarioError> {
        let parse_err = |path: String| {
            move |e: toml::de::Error| ScenarioError::Parse {
                path,
                source: Box::new(e),
            }
        };
        let table: toml::Table = toml::from_str(text).map_err(parse_err("<text>".into()))?;
        let overrides = match table.get("arm_override") {
            None => toml::Table::new(),
            Some(toml::Value::Table(t)) => t.clone(),
            Some(_) => {
                return Err(invalid(
                    "arm_override",
                    "must be a table of [arm_override.<arm>] tables",
                ))
            }
        };
        for (k, v) in &overrides {
            if ArmName::from_name(k).is_none() {
                return Err(invalid(
                    format!("arm_override.{k}"),
                    format!(
                        "no arm {k:?} (one of {})",
                        ArmName::ALL.map(|a| a.as_str()).join(", ")
                    ),
                ));
            }
            if !v.is_table() {
                return Err(invalid(format!("arm_override.{k}"), "must be a table"));
            }
            if let Some(t) = v.as_table() {
                if t.contains_key("arm") || t.contains_key("arm_override") {
                    return Err(invalid(
                        format!("arm_override.{k}"),
                        "cannot set arm or arm_override",
                    ));
                }
            }
        }
        let own = match table.get("arm").and_then(|v| v.as_str()) {
            Some(a) => ArmName::from_name(a),
            None => None,
        };
        let selected = arm.or(own);
        let s = match selected {
            // the file as written: deserialised from the text, so errors carry line numbers
            Some(a) if Some(a) == own && !overrides.contains_key(a.as_str()) => {
                toml::from_str::<Scenario>(text).map_err(parse_err("<text>".into()))?
            }
            Some(a) => Self::merged(&table, &overrides, a)?,
            None => toml::from_str::<Scenario>(text).map_err(parse_err("<text>".into()))?,
        };
        s.validate()?;
        s.validate_arm()?;
        for other in ArmName::ALL {
            if Some(other) == selected || !overrides.contains_key(other.as_str()) {
                continue;
            }
            let f = |field: String| format!("arm_override.{}: {field}", other.as_str());
            let o = Self::merged(&table, &overrides, other).map_err(|e| match e {
                ScenarioError::Parse { path, source } => ScenarioError::Parse {
                    path: f(path),
                    source,
                },
                e => e,
            })?;
            o.validate()
                .and_then(|_| o.validate_arm())
                .map_err(|e| match e {
                    ScenarioError::Invalid { field, reason } => ScenarioError::Invalid {
                        field: f(field),
                        reason,
                    },
                    e => e,
                })?;
        }
        Ok(s)
    }

    pub fn total_duration_s(&self) -> f64 {
        self.duration_s
            .unwrap_or_else(|| self.phase.iter().map(|p| p.duration_s).sum())
    }

    /// Phase starts and metadata.
    pub fn phase_infos(&self) -> Vec<PhaseInfo> {
        let mut t = 0.0;
        self.phase
            .iter()
            .map(|p| {
                let i = PhaseInfo {
                    name: p.name.clone(),
                    kind: p.kind.as_str().into(),
                    start_s: t,
                    duration_s: p.duration_s,
                    force_setpoint_n: p.force_setpoint_n,
                };
                t += p.duration_s;
                i
            })
            .collect()
    }

    /// Index of the phase active at `t` (the last one after the end).
    pub fn phase_at(&self, t: f64) -> usize {
        let mut end = 0.0;
        for (i, p) in self.phase.iter().enumerate() {
            end += p.duration_s;
            if t < end {
                return i;
            }
        }
        self.phase.len() - 1
    }
}
