//! The law as the parameters tune it: the gains a ground station set, smc's robust term,
//! actuation and breakaway, the limiter's force limit, and the cycle's period.

use crate::config::Config;
use crate::control::{
    Actuation, AnyController, BreakawayRule, BuildOptions, ControlError, ControllerKind,
    ForceConfig, LimiterConfig, RobustLaw, Tuning,
};
use crate::joints::{JointLimits, JointVec, MAX_JOINTS};
use crate::link::ParamValues;
use crate::model::ModelParams;

/// A law that could not be built.
#[derive(Debug, thiserror::Error)]
#[error("{kind}: {source}")]
pub struct LawError {
    pub kind: ControllerKind,
    #[source]
    pub source: ControlError,
}

/// What the law's constructor needs, kept to build another law when one is selected.
pub(super) struct LawInputs {
    pub(super) params: ModelParams,
    pub(super) period_s: f64,
    pub(super) limits: [JointLimits; MAX_JOINTS],
    pub(super) force: ForceConfig,
    /// The bus hands each cycle the joints' readings of the cycle before (see [`tuning`]).
    pub(super) reads_late: bool,
}

impl LawInputs {
    /// `kind` at `q_ref`, with the gains the parameters set (0: the law's own).
    pub(super) fn build(
        &self,
        kind: ControllerKind,
        q_ref: &JointVec,
        params: &ParamValues,
    ) -> Result<AnyController, LawError> {
        let n = q_ref.len();
        let opts = BuildOptions {
            period_s: self.period_s,
            limits: &self.limits[..n],
            q_ref,
            force: self.force,
            tuning: tuning(params, self.reads_late),
        };
        AnyController::build(kind, &self.params, &opts).map_err(|source| LawError { kind, source })
    }
}

/// The law's name, with smc's robust term (and its actuation when velocity-resolved).
pub(super) fn law_summary(law: &AnyController) -> String {
    match law {
        AnyController::Smc(s) => match s.gains().actuation {
            Actuation::Torque => format!("smc ({} robust term)", s.gains().robust.as_str()),
            Actuation::Velocity => format!(
                "smc (velocity-resolved, {} robust term)",
                s.gains().robust.as_str()
            ),
        },
        other => crate::control::Controller::name(other).to_owned(),
    }
}

/// The gain parameters a user set (a positive value; 0 keeps the law's own), and smc's robust
/// term, actuation and breakaway rule, as the law's tuning. `reads_late`: each cycle reads the
/// joints as they were a cycle before (BPL over UDP: the replies to the previous cycle's
/// datagram), so the breakaway is pulsed (`SMC_BREAKAWAY` 1).
pub fn tuning(p: &ParamValues, reads_late: bool) -> Tuning {
    let get = |id: &str| {
        let v = f64::from(p.get(id));
        (v.is_finite() && v > 0.0).then_some(v)
    };
    Tuning {
        smc_lambda: get("SMC_LAMBDA"),
        smc_k: get("SMC_K"),
        smc_phi: get("SMC_PHI"),
        force_ki: get("FORCE_KI"),
        force_blind: get("FORCE_BLIND"),
        contact_stiffness: get("CONTACT_K"),
        contact_spring: Some(p.get("FORCE_SPRING") >= 0.5),
        torque_delay_s: get("OBS_LAG_MS").map(|ms| ms / 1000.0),
        smc_robust: match p.get("SMC_ROBUST") {
            v if v >= 0.5 => Some(RobustLaw::SuperTwisting),
            _ => None,
        },
        smc_actuation: match p.get("SMC_ACTUATION") {
            v if v >= 0.5 => Some(Actuation::Velocity),
            _ => None,
        },
        smc_breakaway: Some(match p.get("SMC_BREAKAWAY") {
            v if v < 0.5 => BreakawayRule::Off,
            v if v < 1.5 && reads_late => BreakawayRule::Pulsed,
            _ => BreakawayRule::EveryCycle,
        }),
        imp_k: get("IMP_K"),
        imp_d: get("IMP_D"),
        ctpd_kp: get("CTPD_KP"),
        ctpd_kd: get("CTPD_KD"),
        jpd_kp: get("JPD_KP"),
        jpd_kd: get("JPD_KD"),
    }
}

/// The cycle's period: CTRL_PERIOD_S (`param_period_s`, a parameter a ground station may
/// set; 0: unset) over `runtime.period_s`, never shorter than one cycle on the wire
/// (`bus_period_s`, measured with its margin); with neither, the wire's pace, at most 200 Hz.
pub(crate) fn choose_period(cfg: &Config, param_period_s: f64, bus_period_s: f64) -> f64 {
    let configured = if param_period_s > 0.0 {
        Some(param_period_s)
    } else {
        cfg.runtime.period_s
    };
    match configured {
        // a period the wire cannot carry would miss every deadline (and the overrun
        // failsafe would hold the arm for good): run at the wire's pace instead, and say so
        Some(p) if bus_period_s > p => {
            log::warn!(
                "the configured period {p} s ({:.0} Hz) is shorter than one cycle on {}, {:.1} ms: \
                 running at {:.1} Hz",
                1.0 / p,
                cfg.bus.endpoint(),
                bus_period_s / 1.15 * 1e3,
                1.0 / bus_period_s
            );
            bus_period_s
        }
        Some(p) => p,
        None => bus_period_s.max(0.005),
    }
}

/// The cycle's limiter for the force limit `force_max_n` (FORCE_MAX_N): the last line of
/// defence, past the executive's own back-off at that force, holds 10 % above it (the margin
/// the safety tests allow, less their 2 N).
pub fn cycle_limiter(force_max_n: f64) -> LimiterConfig {
    LimiterConfig {
        max_contact_force_n: limiter_force_n(force_max_n),
        ..LimiterConfig::default()
    }
}

/// The limiter's contact-force limit for FORCE_MAX_N.
pub fn limiter_force_n(force_max_n: f64) -> f64 {
    1.1 * force_max_n.max(1.0)
}
