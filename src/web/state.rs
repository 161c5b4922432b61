//! The telemetry snapshot as the page reads it (`GET /api/state`, the WebSocket): names and
//! words rather than numbers and bits.

use serde_json::{json, Value};

use crate::task::{fault_bits as f, Telemetry};

/// Each MANIPULATOR_FAULT bit: its name and what it means to the pilot.
pub const FAULTS: &[(u32, &str, &str)] = &[
    (
        f::BUS_TIMEOUT,
        "BUS_TIMEOUT",
        "the arm's bus stopped answering: the arm is in its safe mode",
    ),
    (
        f::DEVICE,
        "DEVICE",
        "a joint's device reports a fault of its own",
    ),
    (
        f::DEADLINE,
        "DEADLINE",
        "the control cycle missed its deadlines",
    ),
    (
        f::JOINT_LIMIT,
        "JOINT_LIMIT",
        "a joint moved far over its speed limit: safe mode until cleared",
    ),
    (
        f::FORCE_LIMIT,
        "FORCE_LIMIT",
        "the contact force went over its limit: the arm backed off",
    ),
    (
        f::VEHICLE_MOTION_STALE,
        "VEHICLE_MOTION_STALE",
        "the autopilot's attitude is stale: no motion compensation",
    ),
    (
        f::SETPOINT_STALE,
        "SETPOINT_STALE",
        "the streamed setpoints stopped: the arm holds",
    ),
    (128, "GCS_LOST", "the ground station is not heard"),
    (
        f::ESTOP,
        "ESTOP",
        "protective stop: clear faults to enable again",
    ),
    (
        f::HOLD_MOTION,
        "HOLD_MOTION",
        "the arm moved while told to hold still: safe mode until cleared",
    ),
];

/// The faults set in `bits`, each with its meaning.
pub fn faults(bits: u32) -> Vec<Value> {
    let mut out: Vec<Value> = FAULTS
        .iter()
        .filter(|(b, _, _)| bits & b != 0)
        .map(|(_, name, meaning)| json!({"name": name, "meaning": meaning}))
        .collect();
    let known: u32 = FAULTS.iter().map(|(b, _, _)| b).sum();
    if bits & !known != 0 {
        out.push(
            json!({"name": format!("{:#x}", bits & !known), "meaning": "an unnamed fault bit"}),
        );
    }
    out
}

/// MANIPULATOR_MODE's name.
pub fn mode_name(mode: u8) -> &'static str {
    match mode {
        0 => "NONE",
        1 => "JOINT",
        2 => "TASK_POSITION",
        3 => "TASK_POSITION_FORCE",
        4 => "IMPEDANCE",
        _ => "UNKNOWN",
    }
}

/// The snapshot `t`, the arm bus's trouble and the feed's count, as JSON.
pub fn state_json(t: &Telemetry, bus: Option<&str>, feed_seq: u64) -> Value {
    let n = usize::from(t.joints.count).min(8);
    let j = &t.joints;
    let w = &t.wrench;
    let normal = w.force_n.iter().map(|v| v * v).sum::<f32>().sqrt();
    json!({
        "state": t.state.as_str(),
        "enabled": t.state.enabled(),
        "mode": mode_name(t.mode),
        "law": t.controller.map(|k| k.as_str()),
        "fault_flags": t.fault_flags,
        "faults": faults(t.fault_flags),
        "teleop": t.teleop,
        "joints": {
            "t_s": j.t_s,
            "position": &j.position[..n],
            "velocity": &j.velocity[..n],
            "current_a": &j.current_a[..n],
            "torque_nm": &j.torque_nm[..n],
            "torque_setpoint_nm": &j.torque_setpoint_nm[..n],
            "limit_flags": &j.limit_flags[..n],
        },
        "tool": {
            "t_s": t.tool.t_s,
            "position_base_m": t.tool.position_base_m,
            "q_base_tool": t.tool.q_base_tool,
            "velocity_base_m_s": t.tool.velocity_base_m_s,
            "position_ned_m": t.tool.position_ned_m,
        },
        "force": {
            "t_s": w.t_s,
            "source": w.source.map(|s| s.as_str()),
            "force_n": w.force_n,
            "magnitude_n": normal,
            "setpoint_n": w.force_setpoint_n,
            "limit_n": w.force_limit_n,
            "guard_force_n": w.guard_force_n,
            "guard_uncertainty_n": w.guard_uncertainty_n,
            "guard_source": w.guard_source.map(|s| s.as_str()),
        },
        "link": {
            "bus": bus.unwrap_or("ok"),
            "cycle_rate_hz": t.timing.cycle_rate_hz,
            "deadline_misses": t.timing.deadline_misses,
            "jitter_p99_s": t.timing.jitter_p99_s,
            "compute_p99_s": t.timing.compute_p99_s,
            "bus_p99_s": t.timing.bus_p99_s,
            "vehicle_motion_stale": t.fault_flags & f::VEHICLE_MOTION_STALE != 0,
        },
        "feed_seq": feed_seq,
    })
}
