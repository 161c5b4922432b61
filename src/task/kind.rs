//! The names an operator picks among: the control law ([`ControllerKind`]) and where the
//! contact force comes from ([`ForceSource`]). One enum each, numbered as the dialect numbers
//! them (MANIPULATOR_CONTROLLER and the parameter CTRL_KIND; MANIPULATOR_WRENCH_SOURCE), named
//! as the configuration and the command line spell them.

/// The control laws.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum ControllerKind {
    /// The parallel position/force sliding-mode law (the default).
    #[default]
    Smc = 0,
    Impedance = 1,
    Ctpd = 2,
    #[serde(rename = "jointpd")]
    JointPd = 3,
}

impl ControllerKind {
    pub const ALL: [ControllerKind; 4] = [
        ControllerKind::Smc,
        ControllerKind::Impedance,
        ControllerKind::Ctpd,
        ControllerKind::JointPd,
    ];

    /// The law a MANIPULATOR_CONTROLLER number (or CTRL_KIND's value) names.
    pub fn from_number(v: f32) -> Option<Self> {
        Self::ALL.into_iter().find(|k| *k as u8 as f32 == v)
    }

    /// The law's name (`smc`, `impedance`, `ctpd`, `jointpd`).
    pub fn as_str(&self) -> &'static str {
        match self {
            ControllerKind::Smc => "smc",
            ControllerKind::Impedance => "impedance",
            ControllerKind::Ctpd => "ctpd",
            ControllerKind::JointPd => "jointpd",
        }
    }

    /// Whether the law works in operational space and estimates the contact force (the
    /// tasks that push need it).
    pub fn has_force_estimate(&self) -> bool {
        matches!(self, ControllerKind::Smc | ControllerKind::Impedance)
    }
}

/// Where a contact-force estimate comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ForceSource {
    /// The generalised-momentum observer on the model (no sensor).
    Observer = 1,
    /// Measured torque (motor current) minus the model's torque (no sensor).
    Residual = 2,
    /// The wrist force/torque sensor.
    Sensor = 3,
}

impl ForceSource {
    pub fn as_str(&self) -> &'static str {
        match self {
            ForceSource::Observer => "observer",
            ForceSource::Residual => "residual",
            ForceSource::Sensor => "sensor",
        }
    }
}
