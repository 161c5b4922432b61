//! The error of a simulated run (the demo, its ground station, the sim-only runner).

use mavarm::control::ControlError;

/// Why a simulated run stopped.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    #[error(transparent)]
    System(#[from] crate::system::SystemError),
    #[error("arm bus: {0}")]
    Bus(#[from] mavarm::arm::BusError),
    #[error("vehicle link: {0}")]
    Link(#[from] mavarm::link::vehicle::LinkError),
    #[error("model: {0}")]
    Model(#[from] mavarm::model::ModelError),
    #[error("report: {0}")]
    Report(#[from] crate::report::ReportError),
    #[error("controller: {0}")]
    Control(#[from] ControlError),
    #[error("scenario: {0}")]
    Scenario(#[from] crate::scenario::ScenarioError),
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{0}")]
    Other(String),
}
