//! Damped least squares on a tool Jacobian's task rows, with the condition number and the
//! manipulability that decide its damping; shared by the operational-space laws and the
//! executive's tool moves.

use nalgebra::{Matrix6, Vector6};

use crate::model::Jacobian;

/// Damped least squares on the active task rows: solves `(J Jᵀ + μ² I) y = b` and reports
/// the condition number and the manipulability of J. `m` is 3 or 6.
#[derive(Debug, Clone)]
pub(crate) struct Dls {
    pub chol: Option<nalgebra::Cholesky<f64, nalgebra::Const<6>>>,
    pub condition: f64,
    pub manipulability: f64,
    pub damping: f64,
}

/// `warm`: the previous call's extreme eigenvectors (updated here), so that a few iterations
/// suffice while J changes little from one cycle to the next; `None` skips the condition
/// number and the manipulability (reported as 0) and damps with `mu_max`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn dls_factor(
    jac: &Jacobian,
    n: usize,
    m: usize,
    mu_max: f64,
    w0: f64,
    cond_damp: f64,
    length_m: f64,
    warm: Option<&mut [Vector6<f64>; 2]>,
) -> Dls {
    let mut a = Matrix6::<f64>::identity();
    for r in 0..m {
        for c in 0..m {
            a[(r, c)] = (0..n).map(|k| jac[(r, k)] * jac[(c, k)]).sum();
        }
    }
    // the condition and the manipulability on W J, W = diag(1/L, 1/L, 1/L, 1, 1, 1): linear
    // rows per characteristic length, so m and rad weigh alike
    let l = if length_m.is_finite() && length_m > 0.0 {
        length_m
    } else {
        1.0
    };
    let mut aw = a;
    for r in 0..m {
        for c in 0..m {
            let wr = if r < 3 { 1.0 / l } else { 1.0 };
            let wc = if c < 3 { 1.0 / l } else { 1.0 };
            aw[(r, c)] *= wr * wc;
        }
    }
    let Some(warm) = warm else {
        for r in 0..m {
            a[(r, r)] += mu_max * mu_max;
        }
        return Dls {
            chol: a.cholesky(),
            condition: 0.0,
            manipulability: 0.0,
            damping: mu_max,
        };
    };
    let (lo, hi, det) = extreme_eigenvalues(&aw, m, warm);
    let lo = lo.max(0.0);
    let condition = if lo > 0.0 {
        (hi / lo).sqrt()
    } else {
        f64::INFINITY
    };
    let manipulability = det.max(0.0).powf(0.5 / m as f64);
    let mu_w = if manipulability < w0 && w0 > 0.0 {
        mu_max * (1.0 - manipulability / w0)
    } else {
        0.0
    };
    // the condition's share: a single small singular value barely moves the manipulability
    // (a geometric mean), but it is the direction J# blows up in
    let mu_c = if condition > cond_damp && cond_damp > 0.0 {
        let r = cond_damp / condition;
        mu_max * (1.0 - r * r).max(0.0).sqrt()
    } else {
        0.0
    };
    let mu = mu_w.max(mu_c);
    for r in 0..m {
        a[(r, r)] += mu * mu;
    }
    Dls {
        chol: a.cholesky(),
        condition: if condition.is_finite() {
            condition
        } else {
            f64::MAX
        },
        manipulability: if manipulability.is_finite() {
            manipulability
        } else {
            0.0
        },
        damping: mu,
    }
}

/// The smallest and largest eigenvalues and the determinant of the symmetric positive
/// semi-definite top-left m x m block of `a`, cheaply: the determinant from a Cholesky factor,
/// the largest eigenvalue by power iteration and the smallest by inverse iteration on that
/// factor (both with Rayleigh quotients, which converge fast for a symmetric matrix; 16
/// iterations, within a few per cent when the two top or bottom eigenvalues are close). A block
/// that is not positive definite reports a zero smallest eigenvalue.
pub(crate) fn extreme_eigenvalues(
    a: &Matrix6<f64>,
    m: usize,
    warm: &mut [Vector6<f64>; 2],
) -> (f64, f64, f64) {
    let mut b = Matrix6::<f64>::identity();
    for r in 0..m {
        for c in 0..m {
            b[(r, c)] = a[(r, c)];
        }
    }
    let mut start: Vector6<f64> = Vector6::new(1.0, 0.83, 0.71, 0.62, 0.55, 0.49);
    for i in m..6 {
        start[i] = 0.0;
    }
    start /= start.norm();
    // a warm start needs few iterations; a cold one more
    let prepare = |w: &Vector6<f64>| -> (Vector6<f64>, usize) {
        let mut x = *w;
        for i in m..6 {
            x[i] = 0.0;
        }
        let nx = x.norm();
        if nx > 1e-6 && nx.is_finite() {
            (x / nx, 4)
        } else {
            (start, 16)
        }
    };
    let (mut x, iters) = prepare(&warm[0]);
    let mut hi: f64 = 0.0;
    for _ in 0..iters {
        let y: Vector6<f64> = b * x;
        let ny = y.norm();
        if !(ny > 0.0 && ny.is_finite()) {
            break;
        }
        hi = x.dot(&y);
        x = y / ny;
    }
    warm[0] = x;
    let Some(ch) = b.cholesky() else {
        warm[1] = Vector6::zeros();
        return (0.0, hi.max(0.0), 0.0);
    };
    let l = ch.l_dirty();
    let mut det = 1.0;
    for i in 0..m {
        det *= l[(i, i)] * l[(i, i)];
    }
    let (mut x, iters) = prepare(&warm[1]);
    let mut lo: f64 = f64::INFINITY;
    for _ in 0..iters {
        let mut y = ch.solve(&x);
        for i in m..6 {
            y[i] = 0.0;
        }
        let ny = y.norm();
        if !(ny > 0.0 && ny.is_finite()) {
            break;
        }
        // Rayleigh quotient of b at y: xᵀ y / yᵀ y, since b y = x
        lo = x.dot(&y) / (ny * ny);
        x = y / ny;
    }
    warm[1] = x;
    (lo.max(0.0), hi.max(0.0), det)
}
