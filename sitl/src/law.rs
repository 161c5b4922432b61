//! The law a simulated run builds: the library's factory fed as `mavarm run` feeds it (the
//! ground station's parameters, the bus's timing), for the live demo ([`crate::demo`]) and the
//! sim-only runner ([`crate::scenario::run_offline`]) alike.

use mavarm::control::factory::ControllerKind;
use mavarm::control::{Actuation, ForceSource, RobustLaw};
use mavarm::joints::JointLimits;
use mavarm::model::{Model, ModelParams};

use crate::error::DemoError;

/// What a law is built from: the controller's (nominal) arm, the posture it starts in, the
/// joint limits, the cycle period it runs at and the force-estimate source asked for.
#[derive(Debug, Clone, Copy)]
pub struct ControllerSpec<'a> {
    pub params: &'a ModelParams,
    pub model: &'a Model,
    pub q_ref: &'a [f64],
    pub limits: &'a [JointLimits],
    pub period_s: f64,
    pub force_source: ForceSource,
    /// smc's robust term.
    pub robust: RobustLaw,
    /// smc's actuation: torques or velocity-resolved joint velocities.
    pub actuation: Actuation,
    /// Parameters a ground station would set (gains), as `mavarm run` turns them into the
    /// law's tuning.
    pub mavlink_params: &'a [(&'static str, f32)],
    /// The joints' breakaway torques as the arm file gives them (0: not identified), N·m.
    pub static_friction_nm: [f64; mavarm::model::MAX_DOF],
    /// Each cycle reads the joints a cycle late (`--read-latency-cycles`), as over UDP.
    pub reads_late: bool,
    /// How long after the last command reached the joints their readings are taken, s (0:
    /// before it, as over a serial bus and in the sim-only runner by default).
    pub sample_after_command_s: f64,
}

/// A law chosen at run time (the library's [`mavarm::control::AnyController`]), with what the
/// report says of it.
pub struct ChosenLaw {
    pub law: mavarm::control::AnyController,
    /// The report's `controller`: the law's name first, then how it was set up.
    pub description: String,
}

/// Build the law `kind` for this arm and rate through the library's factory: the one place a
/// name becomes a law.
pub fn make_controller(
    kind: ControllerKind,
    spec: &ControllerSpec<'_>,
) -> Result<ChosenLaw, DemoError> {
    let opts = mavarm::control::BuildOptions {
        period_s: spec.period_s,
        limits: spec.limits,
        q_ref: spec.q_ref,
        force: mavarm::control::ForceConfig {
            static_friction_nm: spec.static_friction_nm,
            // the runtime's own delay for the bus's timing
            torque_delay_s: mavarm::control::observer::default_torque_delay_s(
                spec.sample_after_command_s,
            ),
            ..mavarm::control::ForceConfig::with_source(spec.force_source)
        },
        tuning: mavarm::control::Tuning {
            smc_robust: Some(spec.robust),
            smc_actuation: Some(spec.actuation),
            ..mavarm::runtime::program::tuning(&param_values(spec.mavlink_params)?, spec.reads_late)
        },
    };
    let law = mavarm::control::AnyController::build(kind, spec.params, &opts)?;
    let description = law_description(kind, spec.force_source, spec.robust, spec.actuation);
    let _ = spec.model;
    Ok(ChosenLaw { law, description })
}

/// The parameter table with `params` set (each checked against its range, by name).
fn param_values(
    params: &[(&'static str, f32)],
) -> Result<mavarm::link::params::ParamValues, DemoError> {
    let mut store = mavarm::link::params::ParamStore::in_memory();
    for (id, v) in params {
        store
            .set(id, *v)
            .map_err(|e| DemoError::Other(format!("--param {id}={v}: {e}")))?;
    }
    Ok(store.values().clone())
}

/// The parameters the ground station sets for smc's options (none at their defaults).
pub(crate) fn smc_params(
    kind: ControllerKind,
    robust: RobustLaw,
    actuation: Actuation,
) -> Vec<(&'static str, f32)> {
    let mut p = Vec::new();
    if kind == ControllerKind::Smc {
        if robust == RobustLaw::SuperTwisting {
            p.push(("SMC_ROBUST", 1.0));
        }
        if actuation == Actuation::Velocity {
            p.push(("SMC_ACTUATION", 1.0));
        }
    }
    p
}

/// What the report says of the law.
pub(crate) fn law_description(
    kind: ControllerKind,
    source: ForceSource,
    robust: RobustLaw,
    actuation: Actuation,
) -> String {
    match kind {
        ControllerKind::Smc => format!(
            "smc (the seed's parallel position/force sliding-mode law in operational space, \
             {} robust term, {}{}, force from the {})",
            robust.as_str(),
            actuation.as_str(),
            match actuation {
                Actuation::Torque => " actuation",
                Actuation::Velocity => " joint velocities",
            },
            source.as_str()
        ),
        ControllerKind::Impedance => format!(
            "impedance (operational-space impedance, force from the {})",
            source.as_str()
        ),
        ControllerKind::Ctpd => "ctpd (computed torque with joint PD; no force estimate)".into(),
        ControllerKind::JointPd => "jointpd (mavarm's joint-space PD hold with gravity and \
                                    buoyancy compensation, gains for the cycle period; no force \
                                    estimate)"
            .into(),
    }
}
