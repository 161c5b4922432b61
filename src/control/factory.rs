//! Choosing a law by name: [`ControllerKind`] (`smc|impedance|ctpd|jointpd`, serde and
//! `FromStr`) and [`AnyController`], an enum over the laws that implements [`Controller`]
//! itself (no box, no dynamic dispatch, no allocation per update).

use std::str::FromStr;

use crate::joints::JointLimits;
use crate::model::{Model, ModelParams};

use super::ctpd::{Ctpd, CtpdGains};
use super::impedance::{Impedance, ImpedanceGains};
use super::jointpd::{JointPd, JointPdGains};
use super::observer::ForceConfig;
use super::smc::{Actuation, RobustLaw, Smc, SmcGains, SmcStatus};
use super::{ControlError, ControlInput, ControlOutput, Controller, ForceSource};

pub use crate::task::ControllerKind;

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A name that is no law (or no force source).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} `{got}`: choose one of {choices}")]
pub struct UnknownName {
    pub what: &'static str,
    pub got: String,
    pub choices: &'static str,
}

impl FromStr for ControllerKind {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim();
        ControllerKind::ALL
            .into_iter()
            .find(|k| k.as_str().eq_ignore_ascii_case(t))
            .ok_or_else(|| UnknownName {
                what: "controller",
                got: s.to_string(),
                choices: "smc, impedance, ctpd, jointpd",
            })
    }
}

impl FromStr for ForceSource {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim();
        [
            ForceSource::Observer,
            ForceSource::Residual,
            ForceSource::Sensor,
        ]
        .into_iter()
        .find(|k| k.as_str().eq_ignore_ascii_case(t))
        .ok_or_else(|| UnknownName {
            what: "force source",
            got: s.to_string(),
            choices: "observer, residual, sensor",
        })
    }
}

/// What every law's constructor needs besides the nominal model.
#[derive(Debug, Clone, Copy)]
pub struct BuildOptions<'a> {
    /// The loop period the gains are sized for, s.
    pub period_s: f64,
    /// Joint limits, model order (the joint hold sizes its integral limit from them).
    pub limits: &'a [JointLimits],
    /// A posture to size joint-space gains at (model order; empty: all zeros).
    pub q_ref: &'a [f64],
    /// Where the contact force comes from (smc, impedance).
    pub force: ForceConfig,
    /// The operator's overrides of the tuned gains (the MAVLink parameters).
    pub tuning: Tuning,
}

/// How smc gives a stuck joint that the reference moves its breakaway torque
/// ([`SmcGains::breakaway_velocity_rad_s`], [`SmcGains::breakaway_pulsed`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BreakawayRule {
    /// Never: the Coulomb level alone.
    Off,
    /// In every cycle it reads as stuck (right when the readings are fresh).
    EveryCycle,
    /// Every other cycle while it stays stuck (right when the readings come a cycle late).
    Pulsed,
}

/// Gains an operator may set in place of the ones the laws size for the arm and the rate; each
/// `None` keeps the tuned value. Translational gains apply to the tool point's three
/// translations (the rotations keep their tuned values); joint gains to every joint.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Tuning {
    /// smc: λ, 1/s.
    pub smc_lambda: Option<f64>,
    /// smc: K_s, m/s.
    pub smc_k: Option<f64>,
    /// smc: Φ, m/s.
    pub smc_phi: Option<f64>,
    /// smc: the force loop's integral gain, m/(N·s).
    pub force_ki: Option<f64>,
    /// smc: the share of the force integral's rate kept while the estimate is blind, 0..1.
    pub force_blind: Option<f64>,
    /// smc: the stiffness of the surfaces it presses on, N/m (the force loop's design
    /// stiffness and the estimate's contact spring).
    pub contact_stiffness: Option<f64>,
    /// smc: whether the sensorless estimate is carried on through a contact spring
    /// ([`ContactSpring`](super::observer::ContactSpring)) while stuck joints hide the force.
    pub contact_spring: Option<bool>,
    /// smc, impedance: how much later the sensorless estimate takes the measured torque, s
    /// ([`ForceConfig::torque_delay_s`]).
    pub torque_delay_s: Option<f64>,
    /// smc: the robust term (boundary layer or super-twisting).
    pub smc_robust: Option<RobustLaw>,
    /// smc: torques or velocity-resolved joint velocities.
    pub smc_actuation: Option<Actuation>,
    /// smc: how a stuck joint gets its breakaway torque.
    pub smc_breakaway: Option<BreakawayRule>,
    /// impedance: stiffness, N/m.
    pub imp_k: Option<f64>,
    /// impedance: damping, N·s/m.
    pub imp_d: Option<f64>,
    /// ctpd: K_p = ω², 1/s².
    pub ctpd_kp: Option<f64>,
    /// ctpd: K_d = 2ζω, 1/s.
    pub ctpd_kd: Option<f64>,
    /// jointpd: N·m/rad.
    pub jpd_kp: Option<f64>,
    /// jointpd: N·m·s/rad.
    pub jpd_kd: Option<f64>,
}

impl Tuning {
    fn smc(&self, mut g: SmcGains) -> SmcGains {
        for i in 0..3 {
            if let Some(v) = self.smc_lambda {
                g.lambda[i] = v;
            }
            if let Some(v) = self.smc_k {
                g.k_s[i] = v;
            }
            if let Some(v) = self.smc_phi {
                g.phi[i] = v;
            }
        }
        if let Some(v) = self.force_ki {
            g.force_ki_m_per_ns = v;
        }
        if let Some(v) = self.force_blind {
            g.force_blind_rate = v.clamp(0.0, 1.0);
        }
        if let Some(k) = self.contact_stiffness {
            g.contact_stiffness_n_per_m = k.max(1.0);
        }
        if self.contact_spring == Some(false) {
            g.contact_spring_time_s = 0.0;
        }
        if let Some(r) = self.smc_robust {
            g.robust = r;
        }
        if let Some(a) = self.smc_actuation {
            g.actuation = a;
        }
        match self.smc_breakaway {
            Some(BreakawayRule::Off) => g.breakaway_velocity_rad_s = 0.0,
            Some(BreakawayRule::EveryCycle) => g.breakaway_pulsed = false,
            Some(BreakawayRule::Pulsed) => g.breakaway_pulsed = true,
            None => {}
        }
        g
    }

    fn impedance(&self, mut g: ImpedanceGains) -> ImpedanceGains {
        for i in 0..3 {
            if let Some(v) = self.imp_k {
                g.stiffness[i] = v;
            }
            if let Some(v) = self.imp_d {
                g.damping[i] = v;
            }
        }
        g
    }

    fn ctpd(&self, mut g: CtpdGains) -> CtpdGains {
        for i in 0..g.omega_rad_s.len() {
            let w = self.ctpd_kp.map_or(g.omega_rad_s[i], f64::sqrt);
            let kd = self.ctpd_kd.unwrap_or(2.0 * g.zeta[i] * g.omega_rad_s[i]);
            g.omega_rad_s[i] = w;
            g.zeta[i] = if w > 0.0 { kd / (2.0 * w) } else { g.zeta[i] };
        }
        g
    }

    fn jointpd(&self, mut g: JointPdGains) -> JointPdGains {
        for i in 0..g.kp.len() {
            if let Some(v) = self.jpd_kp {
                g.kp[i] = v;
            }
            if let Some(v) = self.jpd_kd {
                g.kd[i] = v;
            }
        }
        g
    }
}

impl<'a> BuildOptions<'a> {
    /// `period_s`, no limits, gains sized at q = 0, the momentum observer.
    pub fn new(period_s: f64) -> Self {
        Self {
            period_s,
            limits: &[],
            q_ref: &[],
            force: ForceConfig::default(),
            tuning: Tuning::default(),
        }
    }
}

/// Any of the laws, behind one [`Controller`].
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)]
pub enum AnyController {
    Smc(Smc),
    Impedance(Impedance),
    Ctpd(Ctpd),
    JointPd(JointPd),
}

impl AnyController {
    /// Build `kind` on the nominal model with gains sized for `opts.period_s`.
    pub fn build(
        kind: ControllerKind,
        nominal: &ModelParams,
        opts: &BuildOptions<'_>,
    ) -> Result<Self, ControlError> {
        let model = Model::new(nominal)?;
        let mut force = opts.force;
        if let Some(d) = opts.tuning.torque_delay_s.filter(|d| d.is_finite()) {
            force.torque_delay_s = d.max(0.0);
        }
        Ok(match kind {
            ControllerKind::Smc => AnyController::Smc(Smc::new(
                nominal,
                opts.tuning.smc(SmcGains::for_model(&model, opts.period_s)),
                force,
            )?),
            ControllerKind::Impedance => AnyController::Impedance(Impedance::new(
                nominal,
                opts.tuning.impedance(ImpedanceGains::default()),
                force,
            )?),
            ControllerKind::Ctpd => {
                let g = opts.tuning.ctpd(CtpdGains::for_period(opts.period_s));
                AnyController::Ctpd(Ctpd::new(nominal, g)?)
            }
            ControllerKind::JointPd => {
                let n = model.dof();
                let mut q = [0.0; crate::model::MAX_DOF];
                if opts.q_ref.len() == n {
                    q[..n].copy_from_slice(opts.q_ref);
                }
                let mut ws = model.workspace();
                let g = JointPdGains::for_period(
                    &model,
                    &mut ws,
                    &q[..n],
                    opts.limits,
                    opts.period_s.max(1e-4),
                )?;
                AnyController::JointPd(JointPd::new(nominal, opts.tuning.jointpd(g))?)
            }
        })
    }

    pub fn kind(&self) -> ControllerKind {
        match self {
            AnyController::Smc(_) => ControllerKind::Smc,
            AnyController::Impedance(_) => ControllerKind::Impedance,
            AnyController::Ctpd(_) => ControllerKind::Ctpd,
            AnyController::JointPd(_) => ControllerKind::JointPd,
        }
    }

    /// The sliding-mode law's status (singularity flag, s, V), when this is it.
    pub fn smc_status(&self) -> Option<&SmcStatus> {
        match self {
            AnyController::Smc(c) => Some(c.status()),
            _ => None,
        }
    }

    /// The tool Jacobian of the last update (base frame), for the limiter's contact-force and
    /// tool-speed clamps; `None` for the joint-space laws.
    pub fn jacobian(&self) -> Option<&crate::model::Jacobian> {
        match self {
            AnyController::Smc(c) => Some(c.jacobian()),
            AnyController::Impedance(c) => Some(c.jacobian()),
            _ => None,
        }
    }

    fn inner(&mut self) -> &mut dyn Controller {
        match self {
            AnyController::Smc(c) => c,
            AnyController::Impedance(c) => c,
            AnyController::Ctpd(c) => c,
            AnyController::JointPd(c) => c,
        }
    }
}

/// [`AnyController::build`] from a name (`smc|impedance|ctpd|jointpd`).
pub fn build(
    name: &str,
    nominal: &ModelParams,
    opts: &BuildOptions<'_>,
) -> Result<AnyController, ControlError> {
    let kind: ControllerKind = name.parse()?;
    AnyController::build(kind, nominal, opts)
}

impl Controller for AnyController {
    fn name(&self) -> &'static str {
        self.kind().as_str()
    }
    fn reset(&mut self) {
        self.inner().reset()
    }
    fn update(
        &mut self,
        input: &ControlInput<'_>,
        out: &mut ControlOutput,
    ) -> Result<(), ControlError> {
        self.inner().update(input, out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::sample::bravo_like;

    #[test]
    fn names_parse_and_every_law_builds() {
        for k in ControllerKind::ALL {
            assert_eq!(k.as_str().parse::<ControllerKind>().unwrap(), k);
            let json = serde_json::to_string(&k).unwrap();
            assert_eq!(json, format!("\"{}\"", k.as_str()));
            let c = build(k.as_str(), &bravo_like(), &BuildOptions::new(0.005)).unwrap();
            assert_eq!(c.name(), k.as_str());
        }
        let e = "pid".parse::<ControllerKind>().unwrap_err().to_string();
        assert!(e.contains("smc, impedance, ctpd, jointpd"), "{e}");
        assert!(build("pid", &bravo_like(), &BuildOptions::new(0.005)).is_err());
        assert_eq!(
            "sensor".parse::<ForceSource>().unwrap(),
            ForceSource::Sensor
        );
        assert!("magic".parse::<ForceSource>().is_err());
    }

    #[test]
    fn the_operators_gains_replace_the_tuned_ones_and_only_those() {
        let p = bravo_like();
        let tuned =
            AnyController::build(ControllerKind::Smc, &p, &BuildOptions::new(0.005)).unwrap();
        let opts = BuildOptions {
            tuning: Tuning {
                smc_lambda: Some(3.0),
                force_ki: Some(0.002),
                force_blind: Some(0.7),
                contact_stiffness: Some(20_000.0),
                contact_spring: Some(false),
                ..Tuning::default()
            },
            ..BuildOptions::new(0.005)
        };
        let set = AnyController::build(ControllerKind::Smc, &p, &opts).unwrap();
        let (AnyController::Smc(a), AnyController::Smc(b)) = (&tuned, &set) else {
            panic!("not smc");
        };
        let (ga, gb) = (a.gains(), b.gains());
        assert_eq!(&gb.lambda[..3], &[3.0; 3]);
        assert_eq!(&gb.lambda[3..], &ga.lambda[3..]);
        assert_eq!(gb.k_s, ga.k_s);
        assert_eq!(gb.force_ki_m_per_ns, 0.002);
        assert_eq!((ga.force_blind_rate, gb.force_blind_rate), (0.2, 0.7));
        assert_eq!(
            (ga.contact_stiffness_n_per_m, gb.contact_stiffness_n_per_m),
            (5000.0, 20_000.0)
        );
        assert_eq!(
            (ga.contact_spring_time_s, gb.contact_spring_time_s),
            (0.05, 0.0)
        );
        // ctpd: K_p = ω², K_d = 2ζω
        let g = Tuning {
            ctpd_kp: Some(400.0),
            ctpd_kd: Some(30.0),
            ..Tuning::default()
        }
        .ctpd(CtpdGains::for_period(0.005));
        assert_eq!(g.omega_rad_s[0], 20.0);
        assert!((g.zeta[0] - 0.75).abs() < 1e-12);
        let j = Tuning {
            jpd_kd: Some(4.0),
            ..Tuning::default()
        }
        .jointpd(JointPdGains {
            kp: [7.0; crate::model::MAX_DOF],
            kd: [1.0; crate::model::MAX_DOF],
            ki: [0.0; crate::model::MAX_DOF],
            integral_limit_nm: [0.0; crate::model::MAX_DOF],
        });
        assert_eq!((j.kp[2], j.kd[2]), (7.0, 4.0));
    }
}
