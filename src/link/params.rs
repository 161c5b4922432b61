//! The component's parameters: one table ([`PARAMS`]) of every gain, limit and rate, with its
//! MAVLink id, type, unit, range, default and description; the values in a [`ParamStore`]
//! persisted to a file with an atomic write.
//!
//! To add a parameter, add one row to [`PARAMS`] (ids are at most 16 characters, upper case, and
//! never reused for another meaning), say in [`Applies::of`] when a change takes effect (a
//! gain the laws read is [`Applies::Law`]: refused while ACTIVE, the law rebuilt in STANDBY or
//! HOLD), then run `MAVARM_BLESS=1 cargo test -p mavarm --lib link::params` to regenerate the
//! reference in docs/parameters.md. Integer parameters travel as their
//! value cast to the float of PARAM_VALUE ("C cast" encoding, as ArduPilot does).

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// How a parameter's value is typed on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamType {
    Real32,
    /// An integer (C-cast into the float); enums are integers.
    Int32,
    Uint8,
}

impl ParamType {
    pub fn as_str(&self) -> &'static str {
        match self {
            ParamType::Real32 => "float",
            ParamType::Int32 => "int32",
            ParamType::Uint8 => "uint8",
        }
    }

    pub fn is_integer(&self) -> bool {
        !matches!(self, ParamType::Real32)
    }
}

/// One row of the parameter table.
#[derive(Debug, Clone, Copy)]
pub struct ParamDef {
    /// MAVLink id, at most 16 characters.
    pub id: &'static str,
    pub ty: ParamType,
    /// SI unit ("" for none).
    pub unit: &'static str,
    pub min: f32,
    pub max: f32,
    pub default: f32,
    pub description: &'static str,
}

const fn real(
    id: &'static str,
    unit: &'static str,
    min: f32,
    max: f32,
    default: f32,
    description: &'static str,
) -> ParamDef {
    ParamDef {
        id,
        ty: ParamType::Real32,
        unit,
        min,
        max,
        default,
        description,
    }
}

/// Every parameter of mavarm. Order is the PARAM_VALUE index: append new rows at the end.
pub const PARAMS: &[ParamDef] = &[
    ParamDef {
        id: "CTRL_KIND",
        ty: ParamType::Uint8,
        unit: "",
        min: 0.0,
        max: 3.0,
        default: 0.0,
        description: "Control law (MANIPULATOR_CONTROLLER): 0 smc, 1 impedance, 2 ctpd, 3 jointpd; a set selects it as SELECT_CONTROLLER does, in STANDBY or HOLD (refused while ACTIVE or FAULT)",
    },
    real(
        "CTRL_PERIOD_S",
        "s",
        0.0,
        0.1,
        0.0,
        "Control cycle period (0: runtime.period_s, else the bus's pace; read at start)",
    ),
    real(
        "CTRL_STALE_S",
        "s",
        0.0,
        1.0,
        0.0,
        "Grace time for stale joint states before the safe mode (0: supervisor.stale_grace_s; read at start)",
    ),
    real(
        "FORCE_MAX_N",
        "N",
        0.0,
        500.0,
        50.0,
        "Contact force limit (a task may ask for less, never more)",
    ),
    real(
        "FORCE_KI",
        "m/(N.s)",
        0.0,
        0.1,
        0.0,
        "smc: integral gain of the force loop along the contact normal (0: the law's own); held to 0.25/(5 kN/m x period)",
    ),
    real(
        "FORCE_BLIND",
        "",
        0.0,
        1.0,
        0.0,
        "smc: share of the force loop's integral rate kept in contact while the sensorless estimate cannot see the force (every joint that carries it stuck); 1 keeps it all (0: the law's own, 0.2)",
    ),
    real(
        "OBS_LAG_MS",
        "ms",
        0.0,
        20.0,
        0.0,
        "smc, impedance: how much later the sensorless estimate takes the measured torque, to line it up with the joints' momentum (0: runtime.torque_delay_s)",
    ),
    real(
        "SMC_LAMBDA",
        "1/s",
        0.0,
        100.0,
        0.0,
        "smc: sliding-surface slope, translation (0: the law's own)",
    ),
    real(
        "SMC_K",
        "m/s",
        0.0,
        2.0,
        0.0,
        "smc: switching gain, translation (0: the law's own)",
    ),
    real(
        "SMC_PHI",
        "m/s",
        0.0,
        1.0,
        0.0,
        "smc: boundary-layer width, translation (0: the law's own)",
    ),
    real(
        "IMP_K",
        "N/m",
        0.0,
        5000.0,
        0.0,
        "impedance: stiffness, translation (0: the law's own)",
    ),
    real(
        "IMP_D",
        "N.s/m",
        0.0,
        1000.0,
        0.0,
        "impedance: damping, translation (0: the law's own)",
    ),
    real(
        "CTPD_KP",
        "1/s^2",
        0.0,
        2500.0,
        0.0,
        "ctpd: proportional gain, every joint (0: the law's own)",
    ),
    real(
        "CTPD_KD",
        "1/s",
        0.0,
        200.0,
        0.0,
        "ctpd: derivative gain, every joint (0: the law's own)",
    ),
    real(
        "JPD_KP",
        "N.m/rad",
        0.0,
        2000.0,
        0.0,
        "jointpd: proportional gain, every joint (0: the law's own)",
    ),
    real(
        "JPD_KD",
        "N.m.s/rad",
        0.0,
        200.0,
        0.0,
        "jointpd: derivative gain, every joint (0: the law's own)",
    ),
    real(
        "TLM_STATUS_HZ",
        "Hz",
        0.0,
        50.0,
        2.0,
        "MANIPULATOR_STATUS rate (0 = off)",
    ),
    real(
        "TLM_JOINT_HZ",
        "Hz",
        0.0,
        100.0,
        20.0,
        "MANIPULATOR_JOINT_STATE rate (0 = off)",
    ),
    real(
        "TLM_TOOL_HZ",
        "Hz",
        0.0,
        100.0,
        20.0,
        "MANIPULATOR_TOOL_STATE rate (0 = off)",
    ),
    real(
        "TLM_WRENCH_HZ",
        "Hz",
        0.0,
        100.0,
        20.0,
        "MANIPULATOR_WRENCH rate (0 = off)",
    ),
    real(
        "TLM_LINK_HZ",
        "Hz",
        0.0,
        10.0,
        1.0,
        "MANIPULATOR_LINK_STATS rate: input frames taken and dropped, by cause (0 = off)",
    ),
    real(
        "TLM_TEXT_HZ",
        "Hz",
        0.2,
        20.0,
        5.0,
        "Most STATUSTEXT messages sent per second",
    ),
    real(
        "TELEOP_SCALE",
        "m/s",
        0.0,
        0.5,
        0.1,
        "Tool speed at full joystick deflection",
    ),
    real(
        "TELEOP_DEADBAND",
        "",
        0.0,
        0.5,
        0.05,
        "Joystick dead band, fraction of full deflection",
    ),
    real(
        "TELEOP_TIMEOUT_S",
        "s",
        0.1,
        10.0,
        1.0,
        "Hold when the pilot's input or heartbeat is lost this long",
    ),
    real(
        "CMD_TIMEOUT_S",
        "s",
        1.0,
        600.0,
        120.0,
        "A long command without news from the controller this long fails",
    ),
    real(
        "OWNER_TIMEOUT_S",
        "s",
        1.0,
        60.0,
        3.0,
        "The arm's owner not heard this long loses control, and the arm holds",
    ),
    ParamDef {
        id: "SMC_ROBUST",
        ty: ParamType::Uint8,
        unit: "",
        min: 0.0,
        max: 1.0,
        default: 0.0,
        description: "smc: robust term, 0 boundary layer, 1 super-twisting (applies when a law is selected)",
    },
    ParamDef {
        id: "SMC_ACTUATION",
        ty: ParamType::Uint8,
        unit: "",
        min: 0.0,
        max: 1.0,
        default: 0.0,
        description: "smc: actuation, 0 joint torques (motor currents), 1 velocity-resolved joint velocities (applies when a law is selected)",
    },
    ParamDef {
        id: "SMC_BREAKAWAY",
        ty: ParamType::Uint8,
        unit: "",
        min: 0.0,
        max: 2.0,
        default: 1.0,
        description: "smc: a stuck joint the reference moves gets its breakaway torque: 1 yes (every other cycle while it stays stuck over UDP, where its reading comes a cycle late; every cycle on a serial bus), 2 every cycle, 0 never (only its Coulomb friction) (applies when a law is selected)",
    },
    real(
        "CONTACT_K",
        "N/m",
        0.0,
        1.0e6,
        0.0,
        "smc: stiffness of the surfaces it presses on (0: the law's own, 5000, the seed's wall): the force loop's gains are held to it, and the sensorless estimate is carried on through it while stuck joints hide the force (applies when a law is selected)",
    ),
    ParamDef {
        id: "FORCE_SPRING",
        ty: ParamType::Uint8,
        unit: "",
        min: 0.0,
        max: 1.0,
        default: 1.0,
        description: "smc: in contact, carry the sensorless estimate on through the tool's motion against the surface (at CONTACT_K) while stuck joints hide the force: 1 yes, 0 no (the estimate as the joints show it) (applies when a law is selected)",
    },
    real(
        "GRIP_CURRENT_A",
        "A",
        0.0,
        10.0,
        0.0,
        "Current the jaws grip with (GRAB, HOLD on a grasp), held to the jaw's current_max_a (0: the arm file's grip_current_a, default half the jaw's limit)",
    ),
    ParamDef {
        id: "GRIP_LOSS_ACT",
        ty: ParamType::Uint8,
        unit: "",
        min: 0.0,
        max: 2.0,
        default: 0.0,
        description: "A held grasp lost (the jaws closed further, or their current dropped): 0 a warning only, 1 the task ends and the arm holds where it is, 2 a protective stop",
    },
    ParamDef {
        id: "BASE_STILL",
        ty: ParamType::Uint8,
        unit: "",
        min: 0.0,
        max: 1.0,
        default: 0.0,
        description: "The arm's base is still (a bench, a vehicle on the bottom): 1 takes a surface pushed on as fixed to the base, so the sensorless contact force is carried on through the tool's motion from the joints alone, with no vehicle velocity; 0 as the vehicle's motion says (runtime.base_still = true states it for every run)",
    },
];

/// When a change of a parameter takes effect (what a PARAM_SET can change, and when).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Applies {
    /// Read wherever it is used, at once (rates, timeouts, teleoperation, FORCE_MAX_N).
    Now,
    /// CTRL_KIND: selects the law, as SELECT_CONTROLLER does, in STANDBY or HOLD.
    SelectsLaw,
    /// A gain or rule of the laws: read when a law is built, so a change rebuilds the law in
    /// force (in STANDBY or HOLD).
    Law,
    /// Read once when `mavarm run` starts its cycle (saved for the next start).
    AtStart,
}

impl Applies {
    /// When `id`'s change takes effect ([`Applies::Now`] for an id not in the table).
    pub fn of(id: &str) -> Self {
        match id {
            "CTRL_KIND" => Applies::SelectsLaw,
            "CTRL_PERIOD_S" | "CTRL_STALE_S" => Applies::AtStart,
            "FORCE_KI" | "FORCE_BLIND" | "OBS_LAG_MS" | "SMC_LAMBDA" | "SMC_K" | "SMC_PHI"
            | "IMP_K" | "IMP_D" | "CTPD_KP" | "CTPD_KD" | "JPD_KP" | "JPD_KD" | "SMC_ROBUST"
            | "SMC_ACTUATION" | "SMC_BREAKAWAY" | "CONTACT_K" | "FORCE_SPRING" => Applies::Law,
            _ => Applies::Now,
        }
    }
}

/// The index of a parameter id in [`PARAMS`].
pub fn index_of(id: &str) -> Option<usize> {
    PARAMS.iter().position(|p| p.id == id)
}

/// A refused PARAM_SET.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SetError {
    #[error("no parameter {0:?}")]
    Unknown(String),
    #[error("{id}: {value} is outside [{min}, {max}]")]
    OutOfRange {
        id: &'static str,
        value: f32,
        min: f32,
        max: f32,
    },
    #[error("{id}: {value} is not an integer")]
    NotInteger { id: &'static str, value: f32 },
}

/// The current values, in table order.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamValues(pub Vec<f32>);

impl Default for ParamValues {
    fn default() -> Self {
        Self(PARAMS.iter().map(|p| p.default).collect())
    }
}

impl ParamValues {
    /// The value of `id` (the default if the id is not in the table: callers use ids of the
    /// table, which a test checks).
    pub fn get(&self, id: &str) -> f32 {
        match index_of(id) {
            Some(i) => self.0.get(i).copied().unwrap_or(PARAMS[i].default),
            None => f32::NAN,
        }
    }
}

fn check(def: &ParamDef, value: f32) -> Result<f32, SetError> {
    if !value.is_finite() || value < def.min || value > def.max {
        return Err(SetError::OutOfRange {
            id: def.id,
            value,
            min: def.min,
            max: def.max,
        });
    }
    if def.ty.is_integer() && value.fract() != 0.0 {
        return Err(SetError::NotInteger { id: def.id, value });
    }
    Ok(value)
}

/// Parameter values with their file.
#[derive(Debug)]
pub struct ParamStore {
    values: ParamValues,
    path: Option<PathBuf>,
}

impl ParamStore {
    /// Defaults, not persisted.
    pub fn in_memory() -> Self {
        Self {
            values: ParamValues::default(),
            path: None,
        }
    }

    /// Load from `path` (a missing file is the defaults). Problems (a corrupt file, a value out
    /// of range, an unknown id) are returned as warnings, never as an error: the defaults stand
    /// in for what could not be read.
    pub fn load(path: &Path) -> (Self, Vec<String>) {
        let mut s = Self {
            values: ParamValues::default(),
            path: Some(path.to_owned()),
        };
        let w = s.reload();
        (s, w)
    }

    /// Read the file again (MAV_CMD_PREFLIGHT_STORAGE read); warnings as for [`Self::load`].
    pub fn reload(&mut self) -> Vec<String> {
        let mut warnings = Vec::new();
        let Some(path) = self.path.clone() else {
            return warnings;
        };
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return warnings,
            Err(e) => {
                warnings.push(format!("params {}: {e}; defaults used", path.display()));
                return warnings;
            }
        };
        let map: BTreeMap<String, f64> = match serde_json::from_str(&text) {
            Ok(m) => m,
            Err(e) => {
                warnings.push(format!(
                    "params {} is corrupt ({e}); defaults used",
                    path.display()
                ));
                let aside = path.with_extension("corrupt");
                if std::fs::rename(&path, &aside).is_ok() {
                    warnings.push(format!("corrupt file kept as {}", aside.display()));
                }
                self.values = ParamValues::default();
                return warnings;
            }
        };
        let mut v = ParamValues::default();
        for (id, value) in map {
            match index_of(&id) {
                None => warnings.push(format!("params file: unknown id {id:?} ignored")),
                Some(i) => match check(&PARAMS[i], value as f32) {
                    Ok(x) => v.0[i] = x,
                    Err(e) => warnings.push(format!("params file: {e}; default used")),
                },
            }
        }
        self.values = v;
        warnings
    }

    pub fn values(&self) -> &ParamValues {
        &self.values
    }

    pub fn get(&self, id: &str) -> f32 {
        self.values.get(id)
    }

    pub fn value_at(&self, i: usize) -> Option<(&'static ParamDef, f32)> {
        Some((PARAMS.get(i)?, *self.values.0.get(i)?))
    }

    /// Set `id` to `value` (checked against the table) in memory; returns its index.
    pub fn set(&mut self, id: &str, value: f32) -> Result<usize, SetError> {
        let i = index_of(id).ok_or_else(|| SetError::Unknown(id.to_owned()))?;
        let v = check(&PARAMS[i], value)?;
        self.values.0[i] = v;
        Ok(i)
    }

    pub fn reset_defaults(&mut self) {
        self.values = ParamValues::default();
    }

    /// Write the values to the file atomically: a temporary file in the same folder, fsync,
    /// rename over the old one, fsync of the folder. Without a file this does nothing.
    pub fn persist(&self) -> std::io::Result<()> {
        let Some(path) = &self.path else {
            return Ok(());
        };
        let map: BTreeMap<&str, f64> = PARAMS
            .iter()
            .zip(&self.values.0)
            .map(|(p, v)| (p.id, f64::from(*v)))
            .collect();
        let text = serde_json::to_string_pretty(&map).map_err(std::io::Error::other)?;
        write_atomic(path, text.as_bytes())
    }
}

/// Replace `path` with `data` so that a crash leaves either the old or the new file.
pub fn write_atomic(path: &Path, data: &[u8]) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_owned(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir)?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "params".into());
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(data)?;
        f.sync_all()?;
    }
    if let Err(e) = std::fs::rename(&tmp, path) {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::File::open(&dir)?.sync_all()
}

fn fmt_num(v: f32) -> String {
    format!("{v}")
}

/// The parameter table as text (for `mavarm params`).
pub fn table_text() -> String {
    let mut s = format!(
        "{:<16} {:<6} {:<10} {:>9} {:>9} {:>9}  description\n",
        "id", "type", "unit", "min", "max", "default"
    );
    for p in PARAMS {
        s.push_str(&format!(
            "{:<16} {:<6} {:<10} {:>9} {:>9} {:>9}  {}\n",
            p.id,
            p.ty.as_str(),
            p.unit,
            fmt_num(p.min),
            fmt_num(p.max),
            fmt_num(p.default),
            p.description
        ));
    }
    s
}

/// The parameter table as Markdown (the reference in `docs/parameters.md`).
pub fn table_markdown() -> String {
    let mut s = String::from(
        "| id | type | unit | min | max | default | description |\n|---|---|---|---|---|---|---|\n",
    );
    for p in PARAMS {
        s.push_str(&format!(
            "| `{}` | {} | {} | {} | {} | {} | {} |\n",
            p.id,
            p.ty.as_str(),
            p.unit,
            fmt_num(p.min),
            fmt_num(p.max),
            fmt_num(p.default),
            p.description
        ));
    }
    s
}

/// The document that holds the table, from the repository's root.
pub const DOC: &str = "docs/parameters.md";
pub const DOC_BEGIN: &str = "<!-- params:begin (generated from src/link/params.rs) -->";
pub const DOC_END: &str = "<!-- params:end -->";

/// `doc` with its parameter section replaced by the current table; `None` if the markers are
/// missing.
pub fn with_table(doc: &str) -> Option<String> {
    super::reference::between_markers(doc, DOC_BEGIN, DOC_END, &table_markdown())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("mavarm-params-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d.join("params.json")
    }

    #[test]
    fn the_table_is_well_formed() {
        for (i, p) in PARAMS.iter().enumerate() {
            assert!(!p.id.is_empty() && p.id.len() <= 16, "{}", p.id);
            assert!(p
                .id
                .bytes()
                .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit() || b == b'_'));
            assert!(p.min <= p.default && p.default <= p.max, "{}", p.id);
            assert_eq!(index_of(p.id), Some(i), "duplicate id {}", p.id);
            assert!(check(p, p.default).is_ok());
        }
    }

    #[test]
    fn a_set_survives_a_reload_and_a_bad_one_changes_nothing() {
        let path = tmp("persist");
        let (mut s, w) = ParamStore::load(&path);
        assert!(w.is_empty());
        s.set("FORCE_MAX_N", 80.0).unwrap();
        s.persist().unwrap();
        assert!(matches!(
            s.set("FORCE_MAX_N", 1e6),
            Err(SetError::OutOfRange { .. })
        ));
        assert!(matches!(
            s.set("CTRL_KIND", 1.5),
            Err(SetError::NotInteger { .. })
        ));
        assert!(matches!(s.set("NOPE", 1.0), Err(SetError::Unknown(_))));
        let (s2, w) = ParamStore::load(&path);
        assert!(w.is_empty(), "{w:?}");
        assert_eq!(s2.get("FORCE_MAX_N"), 80.0);
        assert_eq!(s2.get("CTRL_KIND"), 0.0);
    }

    #[test]
    fn a_corrupt_file_is_reported_and_the_defaults_used() {
        let path = tmp("corrupt");
        std::fs::write(&path, b"{\"FORCE_MAX_N\": 12").unwrap();
        let (s, w) = ParamStore::load(&path);
        assert!(w.iter().any(|m| m.contains("corrupt")), "{w:?}");
        assert_eq!(s.values(), &ParamValues::default());
        std::fs::write(
            &path,
            b"{\"FORCE_MAX_N\": 1e9, \"BOGUS\": 1, \"IMP_K\": 10}",
        )
        .unwrap();
        let (s, w) = ParamStore::load(&path);
        assert_eq!(w.len(), 2, "{w:?}");
        assert_eq!(s.get("FORCE_MAX_N"), 50.0);
        assert_eq!(s.get("IMP_K"), 10.0);
    }

    #[test]
    fn the_doc_table_is_current() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(DOC);
        let doc = std::fs::read_to_string(&path).unwrap();
        let want = with_table(&doc).expect("docs/parameters.md lacks the params markers");
        if want != doc {
            if std::env::var_os("MAVARM_BLESS").is_some() {
                std::fs::write(&path, want).unwrap();
            } else {
                panic!(
                    "docs/parameters.md's parameter reference is stale: run \
                     `MAVARM_BLESS=1 cargo test -p mavarm --lib link::params`"
                );
            }
        }
    }
}
