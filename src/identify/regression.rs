//! The least squares over the free motion's windows (see the module doc).

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use nalgebra::{SMatrix, SVector};

use crate::model::{BaseMotion, JointMatrix, Model, Terms, Workspace, MAX_DOF};

use super::{invalid, CalibrationError};

/// How the identification weighs what it sees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdentifierConfig {
    /// The length of one regression window, s.
    pub window_s: f64,
    /// A joint slower than this is stuck or reversing: its window is dropped, rad/s.
    pub min_speed_rad_s: f64,
    /// The prior's standard deviation of each torque-constant ratio κ: the spread of the
    /// motors' torque constants about the datasheet's.
    pub torque_scale_std: f64,
    /// The prior's standard deviation of each link's mass and of its displaced volume, as a
    /// share of the arm file's: how well the arm file knows the links' weight in water.
    pub mass_scale_std: f64,
    pub volume_scale_std: f64,
    /// The prior's standard deviation of each friction coefficient, as a share of the
    /// configured one (at least `friction_std_floor` in its unit).
    pub friction_std: f64,
    pub friction_std_floor: f64,
    /// The standard deviation of one window's torque balance, N·m: how much the prior weighs
    /// against a window.
    pub window_noise_nm: f64,
    /// The fewest windows a joint needs to be identified.
    pub min_windows: u32,
    /// The range a torque-constant ratio must fall in to be believed.
    pub torque_scale_range: [f64; 2],
    /// The range a link's mass or volume scale must fall in to be believed.
    pub link_scale_range: [f64; 2],
    /// The largest standard deviation of κ the motion may leave for κ to be taken; beyond it
    /// κ is held at 1 and the friction alone fitted. On the sitl's Bravo 7 the base joint
    /// (no gravity load: only its inertia tells κ from the friction) comes out with a std of
    /// about 0.05 and 15-20 % off its true value, so the bar sits below that.
    pub torque_scale_std_max: f64,
}

impl Default for IdentifierConfig {
    /// 0.25 s windows of a joint faster than 0.03 rad/s; priors of ±6 % on κ (a motor's
    /// torque constant is specified to about ±10 %), ±15 % on each link's mass and volume and
    /// ±50 % on the friction; at least 40 windows; κ believed within [0.6, 1.6] and when the
    /// motion tells it to ±0.03, a link scale within [0.5, 1.5].
    fn default() -> Self {
        Self {
            window_s: 0.25,
            min_speed_rad_s: 0.03,
            torque_scale_std: 0.06,
            mass_scale_std: 0.15,
            volume_scale_std: 0.15,
            friction_std: 0.5,
            friction_std_floor: 0.1,
            window_noise_nm: 0.5,
            min_windows: 40,
            torque_scale_range: [0.6, 1.6],
            link_scale_range: [0.5, 1.5],
            torque_scale_std_max: 0.03,
        }
    }
}

/// What the identification found for one joint, and for the link it moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointCalibration {
    /// κ: the true torque per ampere over the configured one.
    pub torque_scale: f64,
    /// Coulomb friction, N·m.
    pub coulomb_nm: f64,
    /// Viscous friction, N·m·s/rad.
    pub viscous_nm_s_per_rad: f64,
    /// Standard deviations of the three, from the fit's residual.
    pub std: [f64; 3],
    /// The mass and the displaced volume of the bodies this joint moves (not its children),
    /// over the configured ones; 1 where the motion cannot tell them.
    pub mass_scale: f64,
    pub volume_scale: f64,
    /// Their standard deviations (0 where held at 1).
    pub link_std: [f64; 2],
    /// Windows the fit used.
    pub windows: u32,
    /// RMS of the windows' torque balance with the configured values and with the fitted ones,
    /// N·m.
    pub rms_before_nm: f64,
    pub rms_after_nm: f64,
    /// Whether the joint's values are to be used: enough windows, friction not negative. When
    /// false the three values are the configured ones (the link's scales may still be fitted,
    /// from the joints nearer the base that carry it).
    pub identified: bool,
    /// Why not, when not; or why κ was held at 1 (the motion could not tell it, or told an
    /// unbelievable one) while the friction was fitted.
    pub reason: Option<&'static str>,
}

/// The unknowns a joint's windows touch: its own (κ, f_c, f_v), then the mass and the volume
/// scale of every body (`MAX_DOF` each, in model order).
const LOCAL: usize = 3 + 2 * MAX_DOF;
/// Every unknown: (κ, f_c, f_v) per joint, then the mass scales, then the volume scales.
const GLOBAL: usize = 5 * MAX_DOF;
type LocalMatrix = SMatrix<f64, LOCAL, LOCAL>;
type LocalVector = SVector<f64, LOCAL>;
type GlobalMatrix = SMatrix<f64, GLOBAL, GLOBAL>;
type GlobalVector = SVector<f64, GLOBAL>;

/// What a fit holds at the prior's value, by unknown.
type Pinned = [bool; GLOBAL];

/// The free-motion identification of the torque constants, friction and link weights (see the
/// module doc). Feed it every control cycle of the excitation with [`Identifier::push`]; read
/// the result with [`Identifier::solve`].
#[derive(Debug, Clone)]
pub struct Identifier {
    model: Model,
    ws: Workspace,
    n: usize,
    cfg: IdentifierConfig,
    mass: JointMatrix,
    mass_prev: JointMatrix,
    weight: JointMatrix,
    buoyancy: JointMatrix,
    have_prev: bool,
    /// The model's friction: the prior's centre, and the width of its smooth sign.
    coulomb: [f64; MAX_DOF],
    viscous: [f64; MAX_DOF],
    sign_width: [f64; MAX_DOF],
    // the open window of each joint
    open: [bool; MAX_DOF],
    win_t: [f64; MAX_DOF],
    p0: [f64; MAX_DOF],
    q0: [f64; MAX_DOF],
    int_u: [f64; MAX_DOF],
    int_tau: [f64; MAX_DOF],
    int_sgn: [f64; MAX_DOF],
    int_weight: [[f64; MAX_DOF]; MAX_DOF],
    int_buoyancy: [[f64; MAX_DOF]; MAX_DOF],
    // the normal equations of each joint's windows, over the unknowns they touch
    ata: [LocalMatrix; MAX_DOF],
    atb: [LocalVector; MAX_DOF],
    yty: [f64; MAX_DOF],
    windows: [u32; MAX_DOF],
}

impl Identifier {
    /// On the configured model (its friction is the prior's centre, κ = 1).
    pub fn new(model: &Model, cfg: IdentifierConfig) -> Result<Self, CalibrationError> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(cfg.window_s)
            || !positive(cfg.torque_scale_std)
            || !positive(cfg.mass_scale_std)
            || !positive(cfg.volume_scale_std)
            || !positive(cfg.friction_std)
            || !positive(cfg.friction_std_floor)
            || !positive(cfg.window_noise_nm)
            || !positive(cfg.torque_scale_std_max)
            || !(cfg.min_speed_rad_s.is_finite() && cfg.min_speed_rad_s >= 0.0)
        {
            return Err(invalid(
                "identifier",
                "window, priors and noise must be > 0, the minimum speed >= 0",
            ));
        }
        for (field, [lo, hi]) in [
            ("torque_scale_range", cfg.torque_scale_range),
            ("link_scale_range", cfg.link_scale_range),
        ] {
            if !(positive(lo) && hi.is_finite() && lo < 1.0 && hi > 1.0) {
                return Err(invalid(
                    field,
                    format!("must hold 1 between two positive bounds, got [{lo}, {hi}]"),
                ));
            }
        }
        let mut coulomb = [0.0; MAX_DOF];
        let mut viscous = [0.0; MAX_DOF];
        let mut sign_width = [1.0; MAX_DOF];
        for (i, j) in model.params().joints.iter().enumerate().take(MAX_DOF) {
            coulomb[i] = j.friction_coulomb;
            viscous[i] = j.friction_viscous;
            sign_width[i] = j.friction_smoothing_velocity.max(1e-6);
        }
        Ok(Self {
            model: model.clone(),
            ws: model.workspace(),
            n: model.dof(),
            cfg,
            mass: JointMatrix::zeros(),
            mass_prev: JointMatrix::zeros(),
            weight: JointMatrix::zeros(),
            buoyancy: JointMatrix::zeros(),
            have_prev: false,
            coulomb,
            viscous,
            sign_width,
            open: [false; MAX_DOF],
            win_t: [0.0; MAX_DOF],
            p0: [0.0; MAX_DOF],
            q0: [0.0; MAX_DOF],
            int_u: [0.0; MAX_DOF],
            int_tau: [0.0; MAX_DOF],
            int_sgn: [0.0; MAX_DOF],
            int_weight: [[0.0; MAX_DOF]; MAX_DOF],
            int_buoyancy: [[0.0; MAX_DOF]; MAX_DOF],
            ata: [LocalMatrix::zeros(); MAX_DOF],
            atb: [LocalVector::zeros(); MAX_DOF],
            yty: [0.0; MAX_DOF],
            windows: [0; MAX_DOF],
        })
    }

    /// Forget the open windows (the next sample starts new ones); what was accumulated stays.
    /// Call it when the samples stop being consecutive (a missed cycle, a pause).
    pub fn break_windows(&mut self) {
        self.have_prev = false;
        self.open = [false; MAX_DOF];
    }

    /// One control cycle: measured positions, velocities and torques (from the currents with
    /// the configured torque constants), the base's motion, and the time since the last push.
    pub fn push(
        &mut self,
        q: &[f64],
        qd: &[f64],
        tau_measured: &[f64],
        base: &BaseMotion,
        dt_s: f64,
    ) -> Result<(), CalibrationError> {
        let n = self.n;
        for (what, got) in [
            ("q", q.len()),
            ("qd", qd.len()),
            ("tau", tau_measured.len()),
        ] {
            if got != n {
                return Err(CalibrationError::Dimension {
                    what,
                    expected: n,
                    got,
                });
            }
        }
        let finite = q
            .iter()
            .chain(qd)
            .chain(tau_measured)
            .all(|x| x.is_finite());
        if !finite {
            self.break_windows();
            return Ok(());
        }
        let no_friction = Terms {
            friction: false,
            ..Terms::all()
        };
        self.model
            .mass_matrix(q, Terms::all(), &mut self.ws, &mut self.mass)?;
        let mut h = [0.0; MAX_DOF];
        self.model
            .bias(q, qd, base, no_friction, &mut self.ws, &mut h[..n])?;
        self.model.restoring_torques_by_body(
            q,
            &base.gravity,
            &mut self.ws,
            &mut self.weight,
            &mut self.buoyancy,
        )?;
        let consecutive = self.have_prev && dt_s.is_finite() && dt_s > 0.0;
        let mut p = [0.0; MAX_DOF];
        let mut mdq = [0.0; MAX_DOF];
        for i in 0..n {
            for k in 0..n {
                p[i] += self.mass[(i, k)] * qd[k];
                if consecutive {
                    mdq[i] += (self.mass[(i, k)] - self.mass_prev[(i, k)]) * qd[k];
                }
            }
            if consecutive {
                mdq[i] /= dt_s;
            }
        }
        self.mass_prev = self.mass;
        self.have_prev = true;
        for i in 0..n {
            if qd[i].abs() < self.cfg.min_speed_rad_s || !consecutive {
                self.open[i] = false;
                if qd[i].abs() >= self.cfg.min_speed_rad_s {
                    self.start_window(i, p[i], q[i]);
                }
                continue;
            }
            if !self.open[i] {
                self.start_window(i, p[i], q[i]);
                continue;
            }
            self.int_u[i] += dt_s * (mdq[i] - h[i]);
            self.int_tau[i] += dt_s * tau_measured[i];
            self.int_sgn[i] += dt_s * (qd[i] / self.sign_width[i]).tanh();
            for b in 0..n {
                self.int_weight[i][b] += dt_s * self.weight[(i, b)];
                self.int_buoyancy[i][b] += dt_s * self.buoyancy[(i, b)];
            }
            self.win_t[i] += dt_s;
            if self.win_t[i] >= self.cfg.window_s {
                let t = self.win_t[i];
                let y = (p[i] - self.p0[i] - self.int_u[i]) / t;
                // the link scales enter as (s − 1): the configured weight is in h already
                let mut phi = LocalVector::zeros();
                phi[0] = self.int_tau[i] / t;
                phi[1] = -self.int_sgn[i] / t;
                phi[2] = -(q[i] - self.q0[i]) / t;
                for b in 0..n {
                    phi[3 + b] = -self.int_weight[i][b] / t;
                    phi[3 + MAX_DOF + b] = -self.int_buoyancy[i][b] / t;
                }
                self.ata[i] += phi * phi.transpose();
                self.atb[i] += phi * y;
                self.yty[i] += y * y;
                self.windows[i] += 1;
                self.start_window(i, p[i], q[i]);
            }
        }
        Ok(())
    }

    fn start_window(&mut self, i: usize, p: f64, q: f64) {
        self.open[i] = true;
        self.win_t[i] = 0.0;
        self.p0[i] = p;
        self.q0[i] = q;
        self.int_u[i] = 0.0;
        self.int_tau[i] = 0.0;
        self.int_sgn[i] = 0.0;
        self.int_weight[i] = [0.0; MAX_DOF];
        self.int_buoyancy[i] = [0.0; MAX_DOF];
    }

    /// Windows accumulated per joint so far.
    pub fn windows(&self) -> &[u32] {
        &self.windows[..self.n]
    }

    /// Where joint `i`'s local unknown `l` sits among all of them (`None`: past n).
    fn global_index(&self, i: usize, l: usize) -> Option<usize> {
        let n = self.n;
        match l {
            0..=2 => Some(3 * i + l),
            _ if l < 3 + MAX_DOF => (l - 3 < n).then(|| 3 * n + l - 3),
            _ => (l - 3 - MAX_DOF < n).then(|| 4 * n + l - 3 - MAX_DOF),
        }
    }

    /// Joint `i`'s unknowns out of all of them.
    fn local(&self, i: usize, theta: &GlobalVector) -> LocalVector {
        LocalVector::from_fn(|l, _| self.global_index(i, l).map_or(0.0, |g| theta[g]))
    }

    /// Joint `i`'s RMS torque balance, N·m, with the unknowns `theta`.
    fn rms(&self, i: usize, theta: &GlobalVector) -> f64 {
        let th = self.local(i, theta);
        let ss = self.yty[i] - 2.0 * th.dot(&self.atb[i]) + th.dot(&(self.ata[i] * th));
        let m = self.windows[i];
        if m > 0 {
            (ss.max(0.0) / f64::from(m)).sqrt()
        } else {
            0.0
        }
    }

    /// The prior: its centre (the configured values) and standard deviations.
    fn prior(&self) -> (GlobalVector, GlobalVector) {
        let (c, n) = (&self.cfg, self.n);
        let mut centre = GlobalVector::zeros();
        let mut std = GlobalVector::repeat(1.0);
        for i in 0..n {
            centre[3 * i] = 1.0;
            centre[3 * i + 1] = self.coulomb[i];
            centre[3 * i + 2] = self.viscous[i];
            std[3 * i] = c.torque_scale_std;
            std[3 * i + 1] = (c.friction_std * self.coulomb[i]).max(c.friction_std_floor);
            std[3 * i + 2] = (c.friction_std * self.viscous[i]).max(c.friction_std_floor);
            std[3 * n + i] = c.mass_scale_std;
            std[4 * n + i] = c.volume_scale_std;
        }
        (centre, std)
    }

    /// The prior-weighted least squares over every joint's windows, with what `pinned` says
    /// held at the prior's centre; the unknowns and their standard deviations (from each
    /// joint's own residual), or `None` if singular or not finite.
    fn fit(&self, pinned: &Pinned) -> Option<(GlobalVector, GlobalVector)> {
        let (centre, std) = self.prior();
        let prior = GlobalVector::from_fn(|g, _| 1.0 / (std[g] * std[g]));
        let gather = |weights: &[f64; MAX_DOF]| {
            let mut a = GlobalMatrix::from_diagonal(&prior);
            let mut b = prior.component_mul(&centre);
            for i in 0..self.n {
                let w = weights[i];
                for l in 0..LOCAL {
                    let Some(gl) = self.global_index(i, l) else {
                        continue;
                    };
                    b[gl] += w * self.atb[i][l];
                    for k in 0..LOCAL {
                        if let Some(gk) = self.global_index(i, k) {
                            a[(gl, gk)] += w * self.ata[i][(l, k)];
                        }
                    }
                }
            }
            // what is pinned is held at the prior's centre exactly: moved to the right-hand
            // side and its row and column replaced by the identity (a merely tight prior gave
            // way to windows of wild torques)
            for g in 0..GLOBAL {
                if pinned[g] {
                    for k in 0..GLOBAL {
                        if !pinned[k] {
                            b[k] -= a[(k, g)] * centre[g];
                        }
                    }
                    a.row_mut(g).fill(0.0);
                    a.column_mut(g).fill(0.0);
                    a[(g, g)] = 1.0;
                    b[g] = centre[g];
                }
            }
            (a, b)
        };
        let w = 1.0 / (self.cfg.window_noise_nm * self.cfg.window_noise_nm);
        let (a, b) = gather(&[w; MAX_DOF]);
        let theta = a.cholesky()?.solve(&b);
        if !theta.iter().all(|x| x.is_finite()) {
            return None;
        }
        // the standard deviations with the noise this fit leaves on each joint
        let mut noise = [0.0; MAX_DOF];
        for (i, v) in noise.iter_mut().enumerate().take(self.n) {
            let sigma = self.rms(i, &theta).max(1e-9);
            *v = 1.0 / (sigma * sigma);
        }
        let (a, _) = gather(&noise);
        let sd = a
            .try_inverse()
            .map_or(GlobalVector::repeat(f64::NAN), |cov| {
                GlobalVector::from_fn(|g, _| if pinned[g] { 0.0 } else { cov[(g, g)].sqrt() })
            });
        Some((theta, sd))
    }

    /// The fit of every joint and of the link it moves (model order). Joints with too few
    /// windows keep their configured values; then, until nothing changes, a joint whose
    /// friction came out negative is kept too, a κ out of its range or not told by the motion
    /// is held at 1 (the friction then predicts the joint's torque as `f/κ` would), and a link
    /// scale out of its range, or of a link no identified joint carries, is held at 1.
    pub fn solve(&self) -> Vec<JointCalibration> {
        let (n, c) = (self.n, &self.cfg);
        let (centre, std0) = self.prior();
        let mut pinned: Pinned = [false; GLOBAL];
        let mut reasons: [Option<&'static str>; MAX_DOF] = [None; MAX_DOF];
        let mut kept = [false; MAX_DOF];
        for i in 0..n {
            if self.windows[i] < c.min_windows {
                kept[i] = true;
                reasons[i] = Some("too few windows of motion (the joint did not move enough)");
            }
        }
        let mut result = None;
        for _ in 0..=2 * n + 1 {
            for i in 0..n {
                if kept[i] {
                    pinned[3 * i..3 * i + 3].fill(true);
                }
                // a link's weight is taken only from joints that are: that carry it and moved
                let carried = (0..n).any(|j| !kept[j] && self.model.is_ancestor(j, i));
                if !carried {
                    pinned[3 * n + i] = true;
                    pinned[4 * n + i] = true;
                }
            }
            let Some((theta, sd)) = self.fit(&pinned) else {
                break;
            };
            let mut changed = false;
            // a NaN std (the covariance would not invert) tells nothing either
            let told = |std: f64| std <= c.torque_scale_std_max;
            for i in 0..n {
                if kept[i] {
                    continue;
                }
                let (k, fc, fv) = (theta[3 * i], theta[3 * i + 1], theta[3 * i + 2]);
                let [lo, hi] = c.torque_scale_range;
                if fc < 0.0 || fv < 0.0 {
                    kept[i] = true;
                    reasons[i] = Some("a friction coefficient came out negative");
                    changed = true;
                } else if !pinned[3 * i] && !(lo..=hi).contains(&k) {
                    pinned[3 * i] = true;
                    reasons[i] = Some("the torque-constant ratio came out of its believable range: kept at 1, friction fitted");
                    changed = true;
                } else if !pinned[3 * i] && !told(sd[3 * i]) {
                    pinned[3 * i] = true;
                    reasons[i] = Some("the motion does not tell the torque constant from the friction: kept at 1, friction fitted");
                    changed = true;
                }
            }
            let [lo, hi] = c.link_scale_range;
            for g in 3 * n..5 * n {
                if !pinned[g] && !(lo..=hi).contains(&(1.0 + theta[g])) {
                    pinned[g] = true;
                    changed = true;
                }
            }
            result = Some((theta, sd));
            if !changed {
                break;
            }
        }
        (0..n)
            .map(|i| {
                let windows = self.windows[i];
                let rms_before = self.rms(i, &centre);
                let Some((theta, sd)) = result.as_ref() else {
                    return JointCalibration {
                        torque_scale: 1.0,
                        coulomb_nm: self.coulomb[i],
                        viscous_nm_s_per_rad: self.viscous[i],
                        std: [std0[3 * i], std0[3 * i + 1], std0[3 * i + 2]],
                        mass_scale: 1.0,
                        volume_scale: 1.0,
                        link_std: [0.0; 2],
                        windows,
                        rms_before_nm: rms_before,
                        rms_after_nm: rms_before,
                        identified: false,
                        reason: Some("the fit's equations are singular"),
                    };
                };
                let (m, v) = (3 * n + i, 4 * n + i);
                let link = |g: usize| if pinned[g] { 1.0 } else { 1.0 + theta[g] };
                let own = |k: usize| {
                    if kept[i] {
                        centre[3 * i + k]
                    } else {
                        theta[3 * i + k]
                    }
                };
                JointCalibration {
                    torque_scale: own(0),
                    coulomb_nm: own(1),
                    viscous_nm_s_per_rad: own(2),
                    std: if kept[i] {
                        [std0[3 * i], std0[3 * i + 1], std0[3 * i + 2]]
                    } else {
                        [sd[3 * i], sd[3 * i + 1], sd[3 * i + 2]]
                    },
                    mass_scale: link(m),
                    volume_scale: link(v),
                    link_std: [sd[m], sd[v]],
                    windows,
                    rms_before_nm: rms_before,
                    rms_after_nm: self.rms(i, theta),
                    identified: !kept[i],
                    reason: reasons[i],
                }
            })
            .collect()
    }
}
