//! Joint-space inertia matrix by the composite-rigid-body algorithm (CRBA).

use super::spatial::Force;
use super::*;

impl Model {
    /// Joint-space inertia matrix M(q) by CRBA (top-left n x n of `m`; the rest zeroed).
    /// `terms.added_mass` folds the cylinders' added mass in; armature is always on the diagonal.
    pub fn mass_matrix(
        &self,
        q: &[f64],
        terms: Terms,
        ws: &mut Workspace,
        m: &mut JointMatrix,
    ) -> Result<(), ModelError> {
        self.check("q", q.len())?;
        self.crba_inner(q, terms, ws, m);
        Ok(())
    }

    /// CRBA in local body frames (Featherstone §6.2): the joint transforms, then from the leaves
    /// up, column i from `F = I_i^c S_i` carried up the chain of ancestors with the force
    /// transforms (`M_ki = S_kᵀ F` in frame k), and `I_i^c` added into the parent's composite.
    #[inline(always)]
    fn crba_inner(&self, q: &[f64], terms: Terms, ws: &mut Workspace, m: &mut JointMatrix) {
        for i in 0..self.joints.len() {
            self.joint_xform_cached(ws, i, q[i]);
        }
        self.crba_from_xforms(terms, ws, m);
    }

    /// The CRBA from the joint transforms already in `ws.x`.
    #[inline(always)]
    pub(super) fn crba_from_xforms(&self, terms: Terms, ws: &mut Workspace, m: &mut JointMatrix) {
        let n = self.n;
        m.as_mut_slice().fill(0.0);
        if terms.added_mass {
            for (i, j) in self.joints.iter().enumerate() {
                ws.ic[i] = j.inertia_total;
            }
            for i in (0..n).rev() {
                let j = &self.joints[i];
                let ic = ws.ic[i];
                let f = ic.mul_ez(j.kind == JointKind::Revolute);
                self.crba_column(i, f, ws, m);
                if let Some(p) = j.parent {
                    let t = ic.in_parent(&ws.x[i]);
                    ws.ic[p] = ws.ic[p].add(&t);
                }
            }
        } else {
            for (i, j) in self.joints.iter().enumerate() {
                ws.icr[i] = j.rigid;
            }
            for i in (0..n).rev() {
                let j = &self.joints[i];
                let ic = ws.icr[i];
                let f = ic.mul_ez(j.kind == JointKind::Revolute);
                self.crba_column(i, f, ws, m);
                if let Some(p) = j.parent {
                    let t = ic.in_parent(&ws.x[i]);
                    ws.icr[p] = ws.icr[p].add(&t);
                }
            }
        }
    }

    /// Column (and row) i of M from `F = I_i^c S_i` in body frame i.
    #[inline(always)]
    fn crba_column(&self, i: usize, mut f: Force, ws: &Workspace, m: &mut JointMatrix) {
        let j = &self.joints[i];
        m[(i, i)] = s_dot(j.kind, &f) + j.armature;
        let mut k = i;
        while let Some(p) = self.joints[k].parent {
            f = ws.x[k].force_to_parent(&f);
            k = p;
            let v = s_dot(self.joints[k].kind, &f);
            m[(i, k)] = v;
            m[(k, i)] = v;
        }
    }
}
