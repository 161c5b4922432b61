//! Forward dynamics: the RNEA bias, the CRBA mass matrix and a Cholesky solve.

use super::linalg::cholesky_solve;
use super::*;

impl Model {
    /// terms included), F the wrench the tool exerts on the environment (base frame, force then
    /// moment at the tool point). Cholesky in place; fails if M is not positive definite.
    #[allow(clippy::too_many_arguments)]
    pub fn forward_dynamics(
        &self,
        q: &[f64],
        qd: &[f64],
        tau: &[f64],
        tool_wrench: Option<&Wrench>,
        base: &BaseMotion,
        terms: Terms,
        ws: &mut Workspace,
        qdd: &mut [f64],
    ) -> Result<(), ModelError> {
        self.check("q", q.len())?;
        self.check("qd", qd.len())?;
        self.check("tau", tau.len())?;
        self.check("qdd", qdd.len())?;
        let n = self.n;
        let zero = ws.zero;
        let mut h = ws.h;
        self.rnea_inner(q, qd, &zero[..n], base, terms, ws, &mut h[..n]);
        for i in 0..n {
            qdd[i] = tau[i] - h[i];
        }
        ws.h = h;
        if let Some(w) = tool_wrench {
            let mut jac = ws.jac;
            self.tool_jacobian(q, ws, &mut jac)?;
            for i in 0..n {
                qdd[i] -= jac.column(i).dot(w);
            }
            ws.jac = jac;
        }
        let mut m = ws.m;
        // ws.x holds the joint transforms at q (from the RNEA above).
        self.crba_from_xforms(terms, ws, &mut m);
        let r = cholesky_solve(&mut m, n, qdd);
        ws.m = m;
        r
    }
}
