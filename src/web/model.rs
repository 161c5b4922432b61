//! `GET /api/model`: the arm as the page draws it: the kinematic chain (each joint's frame in
//! its parent's at q = 0, rotating or sliding about its z axis), each body's hydrodynamic
//! cylinder, the joints' limits and the tool frame.

use nalgebra::Isometry3;
use serde_json::{json, Value};

use crate::config::Config;
use crate::model::{JointKind, ModelParams};

fn pose(p: &Isometry3<f64>) -> Value {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    json!({"xyz_m": [t.x, t.y, t.z], "q_wxyz": [q.w, q.i, q.j, q.k]})
}

/// The model `params` with the joints' limits of `cfg` (model order).
pub fn model_json(params: &ModelParams, cfg: &Config) -> Value {
    let joints: Vec<Value> = params
        .joints
        .iter()
        .enumerate()
        .map(|(k, j)| {
            let cylinders: Vec<Value> = j
                .bodies
                .iter()
                .filter_map(|b| b.cylinder.as_ref())
                .map(|c| {
                    json!({
                        "radius_m": c.radius_m,
                        "length_m": c.length_m,
                        "axis": [c.axis.x, c.axis.y, c.axis.z],
                        "center_m": [c.center_m.x, c.center_m.y, c.center_m.z],
                    })
                })
                .collect();
            let limits = (k < cfg.joint_map.dof()).then(|| {
                let l = cfg.joint_map.model_joint(k).limits;
                json!({
                    "continuous": l.continuous,
                    "min": l.has_position_limits.then_some(l.min_position),
                    "max": l.has_position_limits.then_some(l.max_position),
                    "max_velocity": l.has_velocity_limits.then_some(l.max_velocity),
                    "max_current_a": l.has_current_limits.then_some(l.max_current),
                })
            });
            json!({
                "name": j.name,
                "kind": match j.kind { JointKind::Revolute => "revolute", JointKind::Prismatic => "prismatic" },
                "parent": j.parent,
                "origin": pose(&j.origin),
                "cylinders": cylinders,
                "limits": limits,
            })
        })
        .collect();
    json!({
        "joints": joints,
        "tool": {"parent": params.tool_parent, "offset": pose(&params.tool_offset)},
        "stow_rad": cfg.runtime.stow_rad,
    })
}
