//! The Coriolis/centrifugal matrix C(q, q̇) whose `Ṁ − 2C` is skew-symmetric, and `Cᵀ q̇`.

use nalgebra::{Matrix6, Vector3, Vector6};

use super::spatial::{skew, Inertia};
use super::*;

impl Model {
    /// Coriolis/centrifugal matrix C(q, q̇) (fixed base, rigid + added mass if `terms.added_mass`)
    /// with `C q̇` = the RNEA velocity products and `Ṁ − 2C` skew-symmetric.
    pub fn coriolis_matrix(
        &self,
        q: &[f64],
        qd: &[f64],
        terms: Terms,
        ws: &mut Workspace,
        c: &mut JointMatrix,
    ) -> Result<(), ModelError> {
        self.check("q", q.len())?;
        self.check("qd", qd.len())?;
        let n = self.n;
        self.fk_inner(q, ws);
        // Base-frame spatial quantities (angular first).
        let mut vel = [Vector6::<f64>::zeros(); MAX_DOF];
        for (i, j) in self.joints.iter().enumerate() {
            let xb = &ws.x_base[i];
            let z: Vector3<f64> = xb.r.column(2).into_owned();
            let s = match j.kind {
                JointKind::Revolute => {
                    let l = xb.p.cross(&z);
                    Vector6::new(z.x, z.y, z.z, l.x, l.y, l.z)
                }
                JointKind::Prismatic => Vector6::new(0.0, 0.0, 0.0, z.x, z.y, z.z),
            };
            let vp = j.parent.map_or(Vector6::zeros(), |p| vel[p]);
            let v = vp + s * qd[i];
            vel[i] = v;
            ws.s6[i] = s;
            ws.sd6[i] = crm6(&v) * s;
            let inertia = if terms.added_mass {
                &j.inertia_total
            } else {
                &j.inertia_rigid
            };
            let ib = inertia.in_parent(xb);
            let i6 = inertia6(&ib);
            let iv = i6 * v;
            let crf = -crm6(&v).transpose();
            let bb = (crf * i6 - i6 * crm6(&v) + crf_bar6(&iv)) * 0.5;
            ws.i6[i] = i6;
            ws.b6[i] = bb;
        }
        for i in (0..n).rev() {
            if let Some(p) = self.joints[i].parent {
                let (ii, bi) = (ws.i6[i], ws.b6[i]);
                ws.i6[p] += ii;
                ws.b6[p] += bi;
            }
        }
        c.as_mut_slice().fill(0.0);
        for j in 0..n {
            // k = j and its ancestors
            let ic = &ws.i6[j];
            let bc = &ws.b6[j];
            let col_j = ic * ws.sd6[j] + bc * ws.s6[j];
            let mut k = Some(j);
            while let Some(kk) = k {
                c[(kk, j)] = ws.s6[kk].dot(&col_j);
                if kk != j {
                    let col_k = ic * ws.sd6[kk] + bc * ws.s6[kk];
                    c[(j, kk)] = ws.s6[j].dot(&col_k);
                }
                k = self.joints[kk].parent;
            }
        }
        Ok(())
    }

    /// `C(q, q̇)ᵀ q̇` (for a generalised-momentum observer: ṗ = τ + Cᵀq̇ − g − …).
    pub fn coriolis_transpose_qd(
        &self,
        q: &[f64],
        qd: &[f64],
        terms: Terms,
        ws: &mut Workspace,
        out: &mut [f64],
    ) -> Result<(), ModelError> {
        self.check("out", out.len())?;
        let mut c = ws.c;
        self.coriolis_matrix(q, qd, terms, ws, &mut c)?;
        for (i, o) in out.iter_mut().enumerate() {
            *o = (0..self.n).map(|k| c[(k, i)] * qd[k]).sum();
        }
        ws.c = c;
        Ok(())
    }
}

fn inertia6(i: &Inertia) -> Matrix6<f64> {
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&i.ang);
    m.fixed_view_mut::<3, 3>(0, 3).copy_from(&i.cross);
    m.fixed_view_mut::<3, 3>(3, 0)
        .copy_from(&i.cross.transpose());
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(&i.lin);
    m
}

/// Motion cross-product matrix `v×` (angular first).
fn crm6(v: &Vector6<f64>) -> Matrix6<f64> {
    let w = skew(&Vector3::new(v[0], v[1], v[2]));
    let l = skew(&Vector3::new(v[3], v[4], v[5]));
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&w);
    m.fixed_view_mut::<3, 3>(3, 0).copy_from(&l);
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(&w);
    m
}

/// `f ×̄*`: the matrix with `(f ×̄*) m = m ×* f`.
fn crf_bar6(f: &Vector6<f64>) -> Matrix6<f64> {
    let n = skew(&Vector3::new(f[0], f[1], f[2]));
    let ff = skew(&Vector3::new(f[3], f[4], f[5]));
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-n));
    m.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-ff));
    m.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-ff));
    m
}
