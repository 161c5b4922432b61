//! The contact spring.

/// The push along a contact normal carried on through the tool's motion while the joints
/// cannot show it: a complementary filter of a sensorless estimate and a spring model of the
/// contact.
///
/// A joint held by its friction hides any change of its share of the contact's torque (the
/// stiction rule keeps what it last showed,
/// [`ForceEstimator::visibility`](super::ForceEstimator::visibility)), but the tool still
/// moves against the surface while joints are stuck: the free joints slip, and the vehicle
/// carries the base. Through a contact of stiffness k that motion is a force, `ṗ = k d·v`
/// (v the tool's velocity relative to the surface, d the normal into it). The filter carries
/// the push on with it and pulls it toward the estimate at the rate the estimate can see:
///
/// ```text
/// p_k = p_{k−1} + k d·v T,    p_k ← p_k + (T/τ) s (p̂ − p_k)
/// ```
///
/// with s the visibility (0..1), p̂ the estimate's push and τ the time constant. Seen (s = 1),
/// p follows p̂ within τ and takes only its high frequencies from the motion (a 50 ms τ is a
/// few observer time constants); blind (s = 0), it is the spring model alone, started from the
/// last push the joints showed. A wrong k is only wrong while blind, and only by the share of
/// the motion it mis-scales. The spring stays within `max_offset_n` of the estimate: what
/// stuck joints hide is a few newtons, and a
/// bias of the vehicle's velocity (5 mm/s is 25 N/s into a 5 kN/m wall) must not run it
/// away. Never below zero: a surface does not pull.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ContactSpring {
    push: Option<f64>,
}

/// The contact spring's figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpringParams {
    /// The contact's stiffness, N/m.
    pub stiffness_n_per_m: f64,
    /// The time constant of the pull toward the estimate, s (0: off, the estimate as it is).
    pub time_s: f64,
    /// The most the spring may differ from the estimate, N (0: no bound).
    pub max_offset_n: f64,
}

impl ContactSpring {
    /// The push this step, N, given the estimate's push `estimate_n`, the tool's velocity into
    /// the surface `rate_m_s` (relative to the surface, along its normal) and the estimate's
    /// visibility. The first step after a reset returns the estimate.
    pub fn update(
        &mut self,
        estimate_n: f64,
        rate_m_s: f64,
        visibility: f64,
        params: &SpringParams,
        dt_s: f64,
    ) -> f64 {
        let SpringParams {
            stiffness_n_per_m,
            time_s,
            max_offset_n,
        } = *params;
        let inputs = [
            estimate_n,
            rate_m_s,
            visibility,
            stiffness_n_per_m,
            time_s,
            max_offset_n,
            dt_s,
        ];
        if inputs.iter().any(|x| !x.is_finite()) || time_s <= 0.0 {
            self.push = None;
            return estimate_n;
        }
        let carried = match self.push {
            Some(p) => p + stiffness_n_per_m.max(0.0) * rate_m_s * dt_s.max(0.0),
            None => estimate_n,
        };
        let a = (dt_s.max(0.0) / time_s).min(1.0) * visibility.clamp(0.0, 1.0);
        let mut p = carried + a * (estimate_n - carried);
        if max_offset_n > 0.0 {
            p = p.clamp(estimate_n - max_offset_n, estimate_n + max_offset_n);
        }
        let p = p.max(0.0);
        self.push = Some(p);
        p
    }
    /// Out of contact: the next step starts from the estimate again.
    pub fn reset(&mut self) {
        self.push = None;
    }
}
