//! `mavarm model urdf` and `mavarm model eval`: the arm model, inspectable from the shell.

use anyhow::{bail, Context, Result};
use mavarm::config::{arm_path, to_model, ArmFile};
use mavarm::model::{
    BaseMotion, Jacobian, JointLimit, JointMatrix, Model, Terms, SEA_WATER_DENSITY_KG_M3,
};
use nalgebra::Vector3;

/// Sea water unless told otherwise.
const DEFAULT_DENSITY: f64 = SEA_WATER_DENSITY_KG_M3;

pub fn load_arm(name_or_file: &str) -> Result<ArmFile> {
    let path = arm_path(name_or_file);
    Ok(ArmFile::load(&path)?)
}

fn params(arm: &ArmFile, density: f64) -> Result<mavarm::model::ModelParams> {
    to_model::model_params(arm, density)
        .map_err(|e| anyhow::anyhow!("{}: {}", e.field, e.message))
        .context("building the model")
}

pub fn parse_list(what: &str, s: &str) -> Result<Vec<f64>> {
    s.split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse::<f64>()
                .with_context(|| format!("--{what}: {t:?} is not a number"))
                .and_then(|v| {
                    if v.is_finite() {
                        Ok(v)
                    } else {
                        bail!("--{what}: {t:?} is not finite")
                    }
                })
        })
        .collect()
}

pub fn urdf(arm_name: &str) -> Result<String> {
    let arm = load_arm(arm_name)?;
    let p = params(&arm, DEFAULT_DENSITY)?;
    let limits: Vec<JointLimit> = arm
        .joint
        .iter()
        .map(|j| JointLimit {
            lower: j.position_min_rad.unwrap_or(-std::f64::consts::PI * 2.0),
            upper: j.position_max_rad.unwrap_or(std::f64::consts::PI * 2.0),
            velocity: j.velocity_max_rad_s,
            effort: j.effort_max_nm,
        })
        .collect();
    Ok(mavarm::model::to_urdf(&p, &arm.name, Some(&limits)))
}

pub struct EvalArgs<'a> {
    pub arm: &'a str,
    pub q: &'a str,
    pub qd: Option<&'a str>,
    pub qdd: Option<&'a str>,
    pub gravity: Option<&'a str>,
    pub no_hydro: bool,
    pub density: Option<f64>,
}

fn rows(m: &JointMatrix, n: usize) -> Vec<Vec<f64>> {
    (0..n)
        .map(|i| (0..n).map(|k| m[(i, k)]).collect())
        .collect()
}

pub fn eval(a: &EvalArgs) -> Result<serde_json::Value> {
    let arm = load_arm(a.arm)?;
    let p = params(&arm, a.density.unwrap_or(DEFAULT_DENSITY))?;
    let model = Model::new(&p).context("building the model")?;
    let n = model.dof();
    let names: Vec<&str> = arm.joint_names().collect();
    let get = |what: &str, s: Option<&str>| -> Result<Vec<f64>> {
        let v = match s {
            Some(s) => parse_list(what, s)?,
            None => vec![0.0; n],
        };
        if v.len() != n {
            bail!(
                "--{what}: {} values given, the arm {} has {n} joints ({}, base to tip, jaws excluded)",
                v.len(),
                arm.name,
                names.join(", ")
            );
        }
        Ok(v)
    };
    let q = get("q", Some(a.q))?;
    let qd = get("qd", a.qd)?;
    let qdd = get("qdd", a.qdd)?;
    let gravity = match a.gravity {
        Some(s) => {
            let g = parse_list("gravity", s)?;
            if g.len() != 3 {
                bail!(
                    "--gravity: 3 values (gx,gy,gz in the base frame) expected, got {}",
                    g.len()
                );
            }
            Vector3::new(g[0], g[1], g[2])
        }
        None => p.gravity_base_default,
    };
    let terms = if a.no_hydro {
        Terms::dry()
    } else {
        Terms::all()
    };
    let mut ws = model.workspace();
    let mut jac = Jacobian::zeros();
    let tool = model.tool_jacobian(&q, &mut ws, &mut jac)?;
    let mut m = JointMatrix::zeros();
    model.mass_matrix(&q, terms, &mut ws, &mut m)?;
    let mut g = vec![0.0; n];
    model.gravity_torques(&q, &gravity, terms, &mut ws, &mut g)?;
    let mut tau = vec![0.0; n];
    model.inverse_dynamics(
        &q,
        &qd,
        &qdd,
        &BaseMotion::fixed(gravity),
        terms,
        &mut ws,
        &mut tau,
    )?;
    let jrows: Vec<Vec<f64>> = (0..6)
        .map(|r| (0..n).map(|c| jac[(r, c)]).collect())
        .collect();
    let rot: Vec<Vec<f64>> = (0..3)
        .map(|r| (0..3).map(|c| tool.rotation[(r, c)]).collect())
        .collect();
    Ok(serde_json::json!({
        "arm": arm.name,
        "joints": names,
        "frame": "base (DH frame {0})",
        "hydrodynamics": !a.no_hydro,
        "q": q,
        "qd": qd,
        "qdd": qdd,
        "gravity_base": [gravity.x, gravity.y, gravity.z],
        "ee_position": [tool.translation.x, tool.translation.y, tool.translation.z],
        "ee_rotation": rot,
        "jacobian": jrows,
        "mass_matrix": rows(&m, n),
        "gravity": g,
        "tau": tau,
    }))
}

/// A human-readable rendering of `eval`'s JSON.
pub fn eval_text(v: &serde_json::Value) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let f = |x: &serde_json::Value| x.as_f64().unwrap_or(f64::NAN);
    let vec_line = |x: &serde_json::Value| -> String {
        x.as_array()
            .map(|a| {
                a.iter()
                    .map(|e| format!("{:>11.5}", f(e)))
                    .collect::<Vec<_>>()
                    .join(" ")
            })
            .unwrap_or_default()
    };
    let _ = writeln!(
        s,
        "arm {}  joints {}",
        v["arm"].as_str().unwrap_or(""),
        v["joints"]
    );
    for key in ["ee_position", "gravity", "tau"] {
        let _ = writeln!(s, "{key:<12} {}", vec_line(&v[key]));
    }
    for key in ["ee_rotation", "jacobian", "mass_matrix"] {
        let _ = writeln!(s, "{key}:");
        if let Some(rows) = v[key].as_array() {
            for r in rows {
                let _ = writeln!(s, "  {}", vec_line(r));
            }
        }
    }
    s
}
