//! The sliding-mode law's settings: its gains and their caps for a sampled loop, the choice of
//! robust term and actuation, the status it reports, and the robust term's shape.

use crate::model::Model;

use crate::control::observer::ForceTare;

/// The robust term of the motion law.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RobustLaw {
    /// `K_s sat(s/Φ)`, with the integral `d̂̇ = Γ Φ sat(s/Φ)` (the default).
    #[default]
    BoundaryLayer,
    /// Super-twisting: `K_s √(1+ε) σ/√(|σ|+ε)` with `σ = s/Φ` (a √|s| law, continuous
    /// through zero, equal to the boundary layer's `K_s` at `|s| = Φ` and growing as √|s|
    /// beyond), with the integral `d̂̇ = Γ Φ σ/(|σ|+ε)`: both of the algorithm's signs
    /// smoothed over ε = 1 layer width, which a 200 Hz sampled loop needs (see the module doc).
    SuperTwisting,
}

impl RobustLaw {
    pub fn as_str(&self) -> &'static str {
        match self {
            RobustLaw::BoundaryLayer => "boundary layer",
            RobustLaw::SuperTwisting => "super-twisting",
        }
    }
}

/// What the law commands the joints with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Actuation {
    /// Joint torques (the motion law above; the runtime turns them into motor currents where
    /// the arm takes current). The default.
    #[default]
    Torque,
    /// Joint velocities, velocity-resolved (see the module doc): the same force loop and task
    /// error, `q̇_cmd = J# (ẋ_d + Λ e) + (I − J#J) q̇_posture`, for the device's own velocity
    /// loops to track.
    Velocity,
}

impl Actuation {
    pub fn as_str(&self) -> &'static str {
        match self {
            Actuation::Torque => "torque",
            Actuation::Velocity => "velocity-resolved",
        }
    }
}

/// The smoothing ε of the super-twisting signs, in layer widths.
pub(super) const ST_EPS: f64 = 1.0;

/// The sliding-mode law's gains. Task rows are x, y, z (m) then the rotation vector (rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmcGains {
    /// Torques (the default) or velocity-resolved joint velocities.
    pub actuation: Actuation,
    /// The robust term: boundary layer or super-twisting.
    pub robust: RobustLaw,
    /// Surface slope Λ, 1/s.
    pub lambda: [f64; 6],
    /// Robust gain K_s, m/s² (rad/s²).
    pub k_s: [f64; 6],
    /// Boundary-layer width Φ, m/s (rad/s).
    pub phi: [f64; 6],
    /// Adaptation rate Γ of the model-error term d̂, 1/s² (0: off).
    pub adapt_rate: [f64; 6],
    /// |d̂| limit, m/s² (rad/s²).
    pub adapt_limit: [f64; 6],
    /// Posture (null-space) and singular-hold stiffness, 1/s², and damping, 1/s.
    pub posture_kp: f64,
    pub posture_kd: f64,
    /// Force PI: proportional m/N, integral m/(N·s), and the offset's limit, m.
    pub force_kp_m_per_n: f64,
    pub force_ki_m_per_ns: f64,
    pub force_offset_limit_m: f64,
    /// Time constant of the integral's bleed without a force target, s.
    pub force_bleed_s: f64,
    /// The share of the force integral's rate left in contact while the estimate cannot see
    /// the force (every joint that carries it held by its friction:
    /// [`ForceEstimator::visibility`](crate::control::ForceEstimator::visibility)), 0..1; in
    /// between, in proportion. The estimate is then the last one the joints showed, and an
    /// integral running on it would move the reference into (or out of) the surface while the
    /// arm creeps along the joints that still move. Not 0: with the arm wholly stuck a frozen
    /// integral would never press it through its friction. 1: off.
    pub force_blind_rate: f64,
    /// Out of contact with a force target the integral moves the reference at most this
    /// fast, m/s (the speed at which the tool looks for the surface past its target).
    pub force_search_speed_m_s: f64,
    /// The contact stiffness the force loop is designed for, N/m: its gains are kept to
    /// `k_i k_c T ≤ 0.25` and `k_p k_c T ≤ 0.0125` for the loop period T; also the spring
    /// the sensorless estimate is carried on with while stuck joints hide the force
    /// ([`ContactSpring`](crate::control::observer::ContactSpring)).
    pub contact_stiffness_n_per_m: f64,
    /// Time constant of the contact spring
    /// ([`ContactSpring`](crate::control::observer::ContactSpring)), s: in contact a sensorless
    /// estimate's push is carried on through the tool's motion against the surface (at
    /// `contact_stiffness_n_per_m`)
    /// and pulled toward the estimate within this time, at the rate the estimate can see the
    /// force. 0: off (the estimate as the joints show it).
    pub contact_spring_time_s: f64,
    /// The most the contact spring may move the push from the estimate, N (0: no bound).
    pub contact_spring_max_n: f64,
    /// A push above this (or above half the force target, if less) is contact, N.
    pub contact_threshold_n: f64,
    /// Time constant of the low-pass on the push that decides contact (and how much of the
    /// proportional action is in), s: a sensorless estimate's free-motion noise flicks above
    /// the threshold for a cycle or two, and each such cycle ran the integral at its contact
    /// gain (0: the raw push).
    pub contact_filter_s: f64,
    /// Share of the estimated normal contact force cancelled in the equivalent control, 0..1.
    pub contact_compensation: f64,
    /// Largest DLS damping μ_max, and the manipulability threshold w₀ below which it acts
    /// (geometric mean of the singular values of W J, dimensionless).
    pub dls_damping_max: f64,
    pub manipulability_threshold: f64,
    /// Characteristic length L of the weighting W = diag(1/L·I₃, I₃) under which the condition
    /// number and the manipulability are taken, m.
    pub jacobian_length_m: f64,
    /// Time constant of the force tare, s: while there is no force target and no contact
    /// expected, the estimate's offset (model error, sensor bias) is tracked and then
    /// subtracted.
    pub tare_time_s: f64,
    /// Condition number (of W J) above which the DLS damping grows, from 0 here to μ_max
    /// where the condition is infinite: `μ² = μ_max² (1 − (c_d/c)²)`.
    pub damping_condition: f64,
    /// Condition number above which task-space motion stops.
    pub condition_limit: f64,
    /// Width of the smooth sign of the Coulomb friction compensated at the reference velocity,
    /// rad/s (at least the model's own smoothing velocity).
    pub friction_smoothing_rad_s: f64,
    /// A joint slower than this, rad/s, is taken as stuck, and the friction compensated at
    /// the reference velocity rises from its Coulomb level to its breakaway torque (where
    /// the force configuration gives one), so a stuck joint that the reference moves breaks
    /// away at once instead of waiting for the error to build the difference (0: off).
    pub breakaway_velocity_rad_s: f64,
    /// A stuck joint given its breakaway torque in one cycle gets the Coulomb level alone in
    /// the next: where the reading that tells whether it broke away comes a cycle late (over
    /// the Bravo's UDP port each cycle reads the replies to the previous cycle's datagram), an
    /// excess given twice in a row lands on a joint already slipping, a jolt in the force at
    /// every slip. The breakaway is then given every other cycle while the joint stays stuck.
    /// Off by default (fresh readings); `mavarm run` sets it over UDP (`SMC_BREAKAWAY` 1).
    pub breakaway_pulsed: bool,
    /// The sampled-loop caps on the motion law, for the loop period T: `λ T` and
    /// `(K_s/Φ) T` at most these. 0.15 and 0.3 on a friction-dominated arm (the joints settle
    /// on a velocity within a cycle, and the position loop is `ė = −(B̂/B) λ e` with a delay);
    /// [`SmcGains::for_model`] raises them to [`INERTIAL_CAPS`] where every joint's viscous
    /// time constant is several periods (the in-layer loop is then a sampled PD on an inertia).
    pub period_caps: PeriodCaps,
}

/// The largest `λ T` and `(K_s/Φ) T` of the motion law (see [`SmcGains::period_caps`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeriodCaps {
    pub lambda_t: f64,
    pub robust_t: f64,
}

/// The caps on a friction-dominated arm (the defaults).
pub const FRICTION_CAPS: PeriodCaps = PeriodCaps {
    lambda_t: 0.15,
    robust_t: 0.3,
};

/// The caps on an inertia-dominated arm: the in-layer loop `ë + (λ + k) ė + λ k e = 0`
/// (k = K_s/Φ) sampled with a hold, `(λ + k) T` under 0.9 (the impedance law's damping runs at
/// 0.95 at the same rate).
pub const INERTIAL_CAPS: PeriodCaps = PeriodCaps {
    lambda_t: 0.25,
    robust_t: 0.65,
};

/// A joint whose viscous time constant (its armature over its viscous friction, a lower bound
/// on its inertia's) is at least this many loop periods is inertia-dominated at that period.
pub const INERTIAL_PERIODS: f64 = 4.0;

impl Default for SmcGains {
    /// For a Bravo 7 class arm at 200 Hz: Φ/λ = 5 mm and 20 mrad, K_s/Φ = 50 /s; the adaptive
    /// term takes the steady error well inside that.
    fn default() -> Self {
        Self {
            actuation: Actuation::Torque,
            robust: RobustLaw::BoundaryLayer,
            lambda: [10.0; 6],
            k_s: [2.5, 2.5, 2.5, 10.0, 10.0, 10.0],
            phi: [0.05, 0.05, 0.05, 0.2, 0.2, 0.2],
            adapt_rate: [200.0; 6],
            adapt_limit: [5.0, 5.0, 5.0, 20.0, 20.0, 20.0],
            posture_kp: 25.0,
            posture_kd: 10.0,
            force_kp_m_per_n: 5e-4,
            force_ki_m_per_ns: 1e-2,
            force_offset_limit_m: 0.05,
            force_bleed_s: 0.5,
            force_blind_rate: 0.2,
            force_search_speed_m_s: 0.01,
            contact_stiffness_n_per_m: 5000.0,
            contact_spring_time_s: 0.05,
            contact_spring_max_n: 6.0,
            contact_threshold_n: 3.0,
            contact_filter_s: 0.05,
            contact_compensation: 1.0,
            dls_damping_max: 0.05,
            manipulability_threshold: 0.1,
            jacobian_length_m: 0.3,
            tare_time_s: ForceTare::TIME_S,
            damping_condition: 20.0,
            condition_limit: 500.0,
            friction_smoothing_rad_s: 0.02,
            breakaway_velocity_rad_s: 0.005,
            breakaway_pulsed: false,
            period_caps: FRICTION_CAPS,
        }
    }
}

impl SmcGains {
    /// The defaults kept inside what a sampled loop of period `period_s` carries:
    /// `(K_s/Φ) T` and `λ T` under [`SmcGains::period_caps`] (chosen here from the model: an
    /// arm whose every joint's viscous time constant is [`INERTIAL_PERIODS`] periods or more
    /// gets [`INERTIAL_CAPS`]), `Γ ≤ (K_s/Φ)²/4` (the adaptive loop critically damped
    /// at most), the posture loop's `ω T ≤ 0.1`, and the force loop's `k_i k_c T ≤ 0.25`,
    /// `k_p k_c T ≤ 0.0125` (k_c the design contact stiffness). The model sets the Jacobian's
    /// characteristic
    /// length to half the arm's reach (its summed link offsets).
    pub fn for_model(model: &Model, period_s: f64) -> Self {
        let t = if period_s.is_finite() && period_s > 0.0 {
            period_s
        } else {
            0.005
        };
        let inertial = model.params().joints.iter().all(|j| {
            j.friction_viscous <= 0.0
                || j.armature_kg_m2 / j.friction_viscous >= INERTIAL_PERIODS * t
        });
        let mut g = Self {
            period_caps: if inertial {
                INERTIAL_CAPS
            } else {
                FRICTION_CAPS
            },
            ..Self::default()
        }
        .capped_for_period(t);
        let reach: f64 = model
            .params()
            .joints
            .iter()
            .map(|j| j.origin.translation.vector.norm())
            .sum::<f64>()
            + model.params().tool_offset.translation.vector.norm();
        if reach.is_finite() && reach > 0.0 {
            g.jacobian_length_m = (0.5 * reach).clamp(0.05, 2.0);
        }
        g
    }
    /// These gains lowered where a loop of period `t` (s, > 0) cannot carry them (the
    /// conditions of [`SmcGains::for_model`]); unchanged where it can. The law applies it
    /// every update with the measured period, so that late cycles (a loaded bus or machine)
    /// do not take the sampled loop past its margins.
    pub fn capped_for_period(mut self, t: f64) -> Self {
        if !(t.is_finite() && t > 0.0) {
            return self;
        }
        // the robust term's steepest slope is K_s/Φ in the boundary layer, √((1+ε)/ε) K_s/Φ
        // (at s = 0) for super-twisting: both held to 0.3/T
        let steep = match self.robust {
            RobustLaw::BoundaryLayer => 1.0,
            RobustLaw::SuperTwisting => ((1.0 + ST_EPS) / ST_EPS).sqrt(),
        };
        let caps = self.period_caps;
        for i in 0..6 {
            let kphi_max = caps.robust_t / (t * steep);
            if self.phi[i] > 0.0 && self.k_s[i] / self.phi[i] > kphi_max {
                self.k_s[i] = kphi_max * self.phi[i];
            }
            self.lambda[i] = self.lambda[i].min(caps.lambda_t / t);
            if self.phi[i] > 0.0 {
                let kphi = self.k_s[i] / self.phi[i];
                self.adapt_rate[i] = self.adapt_rate[i].min(0.25 * kphi * kphi);
            }
        }
        // the force loop closes through the contact: each metre of reference offset is k_c
        // newtons, so its gains scale down with the period (a 44 Hz serial bus takes about a
        // fifth of the 200 Hz gains)
        let kc = if self.contact_stiffness_n_per_m.is_finite() {
            self.contact_stiffness_n_per_m.max(1.0)
        } else {
            5000.0
        };
        let ki = self.force_ki_m_per_ns.min(0.25 / (kc * t));
        // the search ahead of a touch is what the integral must unwind after it: it slows with
        // the integral (at a slow rate the touch comes before the loop can take it back)
        if self.force_ki_m_per_ns > 0.0 && ki < self.force_ki_m_per_ns {
            self.force_search_speed_m_s *= ki / self.force_ki_m_per_ns;
        }
        self.force_ki_m_per_ns = ki;
        self.force_kp_m_per_n = self.force_kp_m_per_n.min(0.0125 / (kc * t));
        let w_max = 0.1 / t;
        if self.posture_kp > w_max * w_max {
            self.posture_kp = w_max * w_max;
            self.posture_kd = self.posture_kd.min(2.0 * w_max);
        }
        self
    }
}

/// What the law reports about its last update.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SmcStatus {
    /// 6 (pose) or 3 (position); 0 before the first update.
    pub task_dim: usize,
    /// The condition number exceeded its limit: task-space motion stopped, posture held.
    pub singular: bool,
    pub condition_number: f64,
    /// det(JJᵀ)^(1/2m).
    pub manipulability: f64,
    /// The DLS damping μ used.
    pub damping: f64,
    /// The sliding variable s (task rows; rows past `task_dim` zero).
    pub s: [f64; 6],
    /// V = ½ sᵀ Λ s.
    pub lyapunov: f64,
    /// The task error e = x_c − x (m, rad).
    pub error: [f64; 6],
    /// The model-error estimate d̂.
    pub adaptive: [f64; 6],
    /// The estimated push along the force direction, N (0 without a force target).
    pub push_force_n: f64,
    /// The force loop's reference offset x_F along the direction, m.
    pub force_offset_m: f64,
    pub in_contact: bool,
    /// How much of the force along the direction the estimate could see, 0..1
    /// ([`ForceEstimator::visibility`](crate::control::ForceEstimator::visibility); 1 without a
    /// force target).
    pub estimate_visibility: f64,
    /// How far the contact spring moved the push from what the joints showed, N (0 while it
    /// is off: out of contact, with the sensor, the surface unknown).
    pub spring_n: f64,
    /// The input was not finite: zero torques were output.
    pub invalid_input: bool,
}

/// The robust term's shape at `σ = s/Φ`, and the sign its integral takes (both in units of
/// K_s and of Γ Φ): `(sat σ, sat σ)` for the boundary layer, `(√(1+ε) σ/√(|σ|+ε), σ/(|σ|+ε))`
/// for super-twisting. A non-finite σ gives zeros.
pub fn robust_term(law: RobustLaw, sigma: f64) -> (f64, f64) {
    if !sigma.is_finite() {
        return (0.0, 0.0);
    }
    match law {
        RobustLaw::BoundaryLayer => {
            let sat = sigma.clamp(-1.0, 1.0);
            (sat, sat)
        }
        RobustLaw::SuperTwisting => {
            let a = sigma.abs();
            (
                (1.0 + ST_EPS).sqrt() * sigma / (a + ST_EPS).sqrt(),
                sigma / (a + ST_EPS),
            )
        }
    }
}
