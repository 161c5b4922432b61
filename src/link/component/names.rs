//! The dialect's names for the arm's states, modes, faults and force sources.

use crate::link::dialect as d;
use crate::task::{ForceSource, OperatingState};

pub(super) fn fault_names(bits: u32) -> String {
    const NAMES: [&str; 10] = [
        "BUS_TIMEOUT",
        "DEVICE",
        "DEADLINE",
        "JOINT_LIMIT",
        "FORCE_LIMIT",
        "VEHICLE_MOTION_STALE",
        "SETPOINT_STALE",
        "GCS_LOST",
        "ESTOP",
        "HOLD_MOTION",
    ];
    let v: Vec<&str> = NAMES
        .iter()
        .enumerate()
        .filter(|(i, _)| bits & (1 << i) != 0)
        .map(|(_, n)| *n)
        .collect();
    if v.is_empty() {
        format!("{bits:#x}")
    } else {
        v.join(",")
    }
}

pub(super) fn manipulator_state(s: OperatingState) -> d::ManipulatorState {
    match s {
        OperatingState::Init => d::ManipulatorState::MANIPULATOR_STATE_INIT,
        OperatingState::Standby => d::ManipulatorState::MANIPULATOR_STATE_STANDBY,
        OperatingState::Hold => d::ManipulatorState::MANIPULATOR_STATE_HOLD,
        OperatingState::Active => d::ManipulatorState::MANIPULATOR_STATE_ACTIVE,
        OperatingState::Fault => d::ManipulatorState::MANIPULATOR_STATE_FAULT,
    }
}

pub(super) fn manipulator_mode(m: u8) -> d::ManipulatorMode {
    use d::ManipulatorMode as M;
    match m {
        1 => M::MANIPULATOR_MODE_JOINT,
        2 => M::MANIPULATOR_MODE_TASK_POSITION,
        3 => M::MANIPULATOR_MODE_TASK_POSITION_FORCE,
        4 => M::MANIPULATOR_MODE_IMPEDANCE,
        _ => M::MANIPULATOR_MODE_NONE,
    }
}

pub(super) fn wrench_source(s: Option<ForceSource>) -> d::ManipulatorWrenchSource {
    use d::ManipulatorWrenchSource as S;
    match s {
        None => S::MANIPULATOR_WRENCH_SOURCE_NONE,
        Some(ForceSource::Observer) => S::MANIPULATOR_WRENCH_SOURCE_OBSERVER,
        Some(ForceSource::Residual) => S::MANIPULATOR_WRENCH_SOURCE_RESIDUAL,
        Some(ForceSource::Sensor) => S::MANIPULATOR_WRENCH_SOURCE_SENSOR,
    }
}
