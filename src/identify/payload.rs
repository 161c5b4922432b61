//! The payload the jaws hold, identified from the joint torques it adds.
//!
//! A payload held at the tool point needs the force `f = m a − W ĝ` from the tool (base frame):
//! `m` its inertial mass (with its added mass, in water), `a` the tool point's acceleration, `W`
//! its weight less its buoyancy (N, positive when it sinks) and `ĝ` the unit direction of
//! gravity. Its centre `d` along the tool's x axis adds the moment `d x̂ × f`. The joints carry
//! `Δτ = J_vᵀ f + J_ωᵀ (x̂ × f) d`, the torques measured with the payload less those the model
//! expects without it, which is linear in `(m, W, c = W d)` once the moment's inertial part is
//! left out (slow motion):
//!
//! ```text
//! Δτ = m (J_vᵀ a) − W (J_vᵀ ĝ) − c (J_ωᵀ (x̂ × ĝ))
//! ```
//!
//! [`PayloadEstimator`] sums the normal equations of these rows over a window (no allocation per
//! sample) and solves them: the net weight `W` and the centre `d = c / W` need only slow motion
//! in two or more postures; the mass `m` needs the tool to accelerate (without it the estimate
//! gives `W` and `d` and no mass). The buoyancy is then `m g₀ − W`.

use nalgebra::{Matrix3, Vector3};

use crate::model::{Jacobian, STANDARD_GRAVITY_M_S2};

/// What the estimator found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PayloadEstimate {
    /// Weight less buoyancy, N (positive: it sinks).
    pub net_weight_n: f64,
    /// Its centre along the tool's x axis from the tool point, m (none for a payload too light
    /// to tell).
    pub centre_m: Option<f64>,
    /// Its inertial mass (added mass included), kg, when the motion excited it.
    pub mass_kg: Option<f64>,
    /// Samples in the window.
    pub samples: usize,
}

impl PayloadEstimate {
    /// Its buoyancy, N, when its mass is known.
    pub fn buoyancy_n(&self) -> Option<f64> {
        self.mass_kg
            .map(|m| m * STANDARD_GRAVITY_M_S2 - self.net_weight_n)
    }
}

/// Least squares of `Δτ` on `(m, W, c)` over a window (see the module's doc).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PayloadEstimator {
    ata: Matrix3<f64>,
    atb: Vector3<f64>,
    samples: usize,
}

/// Below this the normal equations' direction is not excited (relative to the largest).
const EXCITED: f64 = 1e-6;

impl PayloadEstimator {
    pub fn new() -> Self {
        Self::default()
    }

    /// Start a new window.
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// One sample: the tool Jacobian `jac` (base frame, linear rows first) of `n` joints, the
    /// tool's x axis `x_tool`, gravity's direction `g_dir` and the tool point's acceleration
    /// `a_tool` (base frame), and `dtau` the joints' torques less the model's without the
    /// payload, N·m.
    pub fn push(
        &mut self,
        jac: &Jacobian,
        n: usize,
        x_tool: &Vector3<f64>,
        g_dir: &Vector3<f64>,
        a_tool: &Vector3<f64>,
        dtau: &[f64],
    ) {
        let g = g_dir.normalize();
        let moment = x_tool.cross(&g);
        for i in 0..n.min(dtau.len()) {
            let jv = Vector3::new(jac[(0, i)], jac[(1, i)], jac[(2, i)]);
            let jw = Vector3::new(jac[(3, i)], jac[(4, i)], jac[(5, i)]);
            let row = Vector3::new(jv.dot(a_tool), -jv.dot(&g), -jw.dot(&moment));
            self.ata += row * row.transpose();
            self.atb += row * dtau[i];
        }
        self.samples += 1;
    }

    /// The estimate over the window so far; none before the net weight is excited.
    pub fn solve(&self) -> Option<PayloadEstimate> {
        let scale = self.ata.diagonal().max();
        if scale.is_nan() || scale <= 0.0 {
            return None;
        }
        let excited = |k: usize| self.ata[(k, k)] > EXCITED * scale;
        if !excited(1) {
            return None;
        }
        // solve for the excited unknowns only (a still tool gives no mass)
        let idx: Vec<usize> = (0..3).filter(|k| excited(*k)).collect();
        let m = idx.len();
        let mut a = nalgebra::DMatrix::<f64>::zeros(m, m);
        let mut b = nalgebra::DVector::<f64>::zeros(m);
        for (r, &i) in idx.iter().enumerate() {
            b[r] = self.atb[i];
            for (c, &j) in idx.iter().enumerate() {
                a[(r, c)] = self.ata[(i, j)];
            }
        }
        let x = a.lu().solve(&b)?;
        let get = |k: usize| idx.iter().position(|i| *i == k).map(|p| x[p]);
        let net_weight_n = get(1)?;
        Some(PayloadEstimate {
            net_weight_n,
            centre_m: get(2)
                .filter(|_| net_weight_n.abs() > 0.05)
                .map(|c| c / net_weight_n),
            mass_kg: get(0),
            samples: self.samples,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic pseudo-random stream in [-1, 1).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        }
    }

    /// The torques a payload of `mass`, `net_w`, centre `d` adds at a random posture.
    fn sample(
        rng: &mut Lcg,
        mass: f64,
        net_w: f64,
        d: f64,
        accel: f64,
    ) -> (Jacobian, Vector3<f64>, Vector3<f64>, Vector3<f64>, [f64; 6]) {
        let mut jac = Jacobian::zeros();
        for r in 0..6 {
            for c in 0..6 {
                jac[(r, c)] = rng.next() * if r < 3 { 0.5 } else { 1.0 };
            }
        }
        let x_tool = Vector3::new(rng.next(), rng.next(), rng.next()).normalize();
        let g = Vector3::new(0.0, 0.0, -1.0);
        let a = Vector3::new(rng.next(), rng.next(), rng.next()) * accel;
        let f = mass * a - net_w * g;
        let moment = x_tool.cross(&(-net_w * g)) * d;
        let mut dtau = [0.0; 6];
        for (i, t) in dtau.iter_mut().enumerate() {
            let jv = Vector3::new(jac[(0, i)], jac[(1, i)], jac[(2, i)]);
            let jw = Vector3::new(jac[(3, i)], jac[(4, i)], jac[(5, i)]);
            *t = jv.dot(&f) + jw.dot(&moment);
        }
        (jac, x_tool, g, a, dtau)
    }

    #[test]
    fn mass_net_weight_and_centre_come_back_from_the_torques() {
        let mut rng = Lcg(7);
        let mut est = PayloadEstimator::new();
        assert_eq!(est.solve(), None, "nothing yet");
        // 2 kg, 1 L in sea water: 19.6 N of weight, 10.1 N of buoyancy
        let (m, v) = (2.0, 0.001);
        let w = (m - 1025.0 * v) * STANDARD_GRAVITY_M_S2;
        for _ in 0..200 {
            let (jac, x, g, a, dtau) = sample(&mut rng, m, w, 0.03, 0.5);
            est.push(&jac, 6, &x, &g, &a, &dtau);
        }
        let e = est.solve().unwrap();
        assert!((e.net_weight_n - w).abs() < 1e-9, "{e:?}");
        assert!(e.centre_m.is_some_and(|d| (d - 0.03).abs() < 1e-9), "{e:?}");
        assert!(e.mass_kg.is_some_and(|x| (x - m).abs() < 1e-9), "{e:?}");
        let b = e.buoyancy_n().unwrap();
        assert!((b - 1025.0 * v * STANDARD_GRAVITY_M_S2).abs() < 1e-6);
        assert_eq!(e.samples, 200);
    }

    #[test]
    fn a_still_tool_gives_the_net_weight_and_no_mass_and_noise_stays_small() {
        let mut rng = Lcg(11);
        let mut est = PayloadEstimator::new();
        for _ in 0..200 {
            let (jac, x, g, a, mut dtau) = sample(&mut rng, 1.0, 5.0, 0.0, 0.0);
            for t in dtau.iter_mut() {
                *t += 0.05 * rng.next();
            }
            est.push(&jac, 6, &x, &g, &a, &dtau);
        }
        let e = est.solve().unwrap();
        assert_eq!(e.mass_kg, None);
        assert!((e.net_weight_n - 5.0).abs() < 0.05, "{e:?}");
        assert!(e.centre_m.is_some_and(|d| d.abs() < 0.01), "{e:?}");
        est.reset();
        assert_eq!(est.solve(), None);
    }
}
