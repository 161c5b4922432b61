//! Small dense linear algebra on the fixed-size joint matrices.

use super::{JointMatrix, ModelError};

/// In-place Cholesky `M = L Lᵀ` (lower triangle of `m`) and solve `M x = b` into `b`.
pub fn cholesky_solve(m: &mut JointMatrix, n: usize, b: &mut [f64]) -> Result<(), ModelError> {
    for j in 0..n {
        let mut d = m[(j, j)];
        for k in 0..j {
            d -= m[(j, k)] * m[(j, k)];
        }
        if d <= 0.0 || !d.is_finite() {
            return Err(ModelError::NotPositiveDefinite { pivot: j, value: d });
        }
        let l = d.sqrt();
        m[(j, j)] = l;
        for i in (j + 1)..n {
            let mut s = m[(i, j)];
            for k in 0..j {
                s -= m[(i, k)] * m[(j, k)];
            }
            m[(i, j)] = s / l;
        }
    }
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= m[(i, k)] * b[k];
        }
        b[i] = s / m[(i, i)];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in (i + 1)..n {
            s -= m[(k, i)] * b[k];
        }
        b[i] = s / m[(i, i)];
    }
    Ok(())
}
