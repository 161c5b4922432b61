//! Minimal spatial algebra (Featherstone), fixed size, in a body's local frame.
//!
//! Motion vectors `(ω, v)` and force vectors `(n, f)` are stored angular first; the linear part of
//! a motion vector and the moment of a force vector refer to the frame's origin.

use nalgebra::{Matrix3, Vector3};

#[inline(always)]
pub(crate) fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Motion vector (angular, linear at the origin).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Motion {
    pub w: Vector3<f64>,
    pub v: Vector3<f64>,
}

/// Force vector (moment about the origin, force).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Force {
    pub n: Vector3<f64>,
    pub f: Vector3<f64>,
}

impl Motion {
    pub const ZERO: Motion = Motion {
        w: Vector3::new(0.0, 0.0, 0.0),
        v: Vector3::new(0.0, 0.0, 0.0),
    };
    /// `self ×* f` (force cross product).
    #[inline(always)]
    pub fn cross_f(&self, f: &Force) -> Force {
        Force {
            n: self.w.cross(&f.n) + self.v.cross(&f.f),
            f: self.w.cross(&f.f),
        }
    }
}

impl Force {
    pub const ZERO: Force = Force {
        n: Vector3::new(0.0, 0.0, 0.0),
        f: Vector3::new(0.0, 0.0, 0.0),
    };
    #[inline(always)]
    pub fn add(&self, o: &Force) -> Force {
        Force {
            n: self.n + o.n,
            f: self.f + o.f,
        }
    }
    #[inline(always)]
    pub fn sub(&self, o: &Force) -> Force {
        Force {
            n: self.n - o.n,
            f: self.f - o.f,
        }
    }
}

/// A rigid transform between a parent frame P and a child frame C: `r` = R_P_C (child axes in
/// parent coordinates) and `p` = the child origin in parent coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Xform {
    pub r: Matrix3<f64>,
    pub p: Vector3<f64>,
}

impl Xform {
    pub const IDENTITY: Xform = Xform {
        r: Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        p: Vector3::new(0.0, 0.0, 0.0),
    };
    /// Parent-frame motion -> child-frame motion.
    #[inline(always)]
    pub fn motion_to_child(&self, m: &Motion) -> Motion {
        Motion {
            w: self.r.tr_mul(&m.w),
            v: self.r.tr_mul(&(m.v + m.w.cross(&self.p))),
        }
    }
    /// Child-frame force -> parent-frame force (the transpose of `motion_to_child`).
    #[inline(always)]
    pub fn force_to_parent(&self, f: &Force) -> Force {
        let fp = self.r * f.f;
        Force {
            n: self.r * f.n + self.p.cross(&fp),
            f: fp,
        }
    }
    /// `self * other` (compose: other is a child of self's child).
    #[inline(always)]
    pub fn compose(&self, o: &Xform) -> Xform {
        Xform {
            r: self.r * o.r,
            p: self.p + self.r * o.p,
        }
    }
}

/// General symmetric 6 x 6 spatial inertia at a frame's origin, in its axes:
/// `n = ang ω + cross v`, `f = crossᵀ ω + lin v`. A rigid body has `ang = I_origin`,
/// `cross = m [c]×`, `lin = m 1`; added mass adds a general symmetric part.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Inertia {
    pub ang: Matrix3<f64>,
    pub cross: Matrix3<f64>,
    pub lin: Matrix3<f64>,
}

impl Inertia {
    pub fn zero() -> Self {
        Self {
            ang: Matrix3::zeros(),
            cross: Matrix3::zeros(),
            lin: Matrix3::zeros(),
        }
    }
    /// Rigid body: mass, COM and inertia about the COM, all in this frame.
    pub fn rigid(m: f64, c: &Vector3<f64>, i_com: &Matrix3<f64>) -> Self {
        let cx = skew(c);
        Self {
            ang: i_com - cx * cx * m,
            cross: cx * m,
            lin: Matrix3::identity() * m,
        }
    }
    #[inline(always)]
    pub fn mul(&self, m: &Motion) -> Force {
        Force {
            n: self.ang * m.w + self.cross * m.v,
            f: self.cross.tr_mul(&m.w) + self.lin * m.v,
        }
    }
    /// `I S` for a revolute (`S = ez` angular) or prismatic (`S = ez` linear) joint axis.
    #[inline(always)]
    pub fn mul_ez(&self, revolute: bool) -> Force {
        if revolute {
            Force {
                n: self.ang.column(2).into_owned(),
                f: self.cross.row(2).transpose(),
            }
        } else {
            Force {
                n: self.cross.column(2).into_owned(),
                f: self.lin.column(2).into_owned(),
            }
        }
    }
    pub fn add(&self, o: &Inertia) -> Inertia {
        Inertia {
            ang: self.ang + o.ang,
            cross: self.cross + o.cross,
            lin: self.lin + o.lin,
        }
    }
    /// This inertia (expressed in child frame C) expressed in the parent frame P of `x`.
    #[inline(always)]
    pub fn in_parent(&self, x: &Xform) -> Inertia {
        let r = &x.r;
        let a = r * self.ang * r.transpose();
        let b = r * self.cross * r.transpose();
        let c = r * self.lin * r.transpose();
        let px = skew(&x.p);
        let pc = px * c;
        let bp = b * px;
        Inertia {
            ang: a - bp - bp.transpose() - pc * px,
            cross: b + pc,
            lin: c,
        }
    }
}

/// Symmetric 3 x 3 matrix stored by its 6 independent entries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Sym3 {
    pub xx: f64,
    pub yy: f64,
    pub zz: f64,
    pub xy: f64,
    pub xz: f64,
    pub yz: f64,
}

impl Sym3 {
    pub const ZERO: Sym3 = Sym3 {
        xx: 0.0,
        yy: 0.0,
        zz: 0.0,
        xy: 0.0,
        xz: 0.0,
        yz: 0.0,
    };
    /// The symmetric part of `m`.
    pub fn from_matrix(m: &Matrix3<f64>) -> Sym3 {
        Sym3 {
            xx: m[(0, 0)],
            yy: m[(1, 1)],
            zz: m[(2, 2)],
            xy: 0.5 * (m[(0, 1)] + m[(1, 0)]),
            xz: 0.5 * (m[(0, 2)] + m[(2, 0)]),
            yz: 0.5 * (m[(1, 2)] + m[(2, 1)]),
        }
    }
    #[cfg(test)]
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(
            self.xx, self.xy, self.xz, self.xy, self.yy, self.yz, self.xz, self.yz, self.zz,
        )
    }
    #[inline(always)]
    pub fn mul(&self, w: &Vector3<f64>) -> Vector3<f64> {
        Vector3::new(
            self.xx * w.x + self.xy * w.y + self.xz * w.z,
            self.xy * w.x + self.yy * w.y + self.yz * w.z,
            self.xz * w.x + self.yz * w.y + self.zz * w.z,
        )
    }
    #[inline(always)]
    pub fn add(&self, o: &Sym3) -> Sym3 {
        Sym3 {
            xx: self.xx + o.xx,
            yy: self.yy + o.yy,
            zz: self.zz + o.zz,
            xy: self.xy + o.xy,
            xz: self.xz + o.xz,
            yz: self.yz + o.yz,
        }
    }
    /// `R S Rᵀ`: with `t_a = S r_a` for the rows `r_a` of R, entry (a, b) is `t_a · r_b`.
    #[inline(always)]
    pub fn rotate(&self, r: &Matrix3<f64>) -> Sym3 {
        let r0 = Vector3::new(r[(0, 0)], r[(0, 1)], r[(0, 2)]);
        let r1 = Vector3::new(r[(1, 0)], r[(1, 1)], r[(1, 2)]);
        let r2 = Vector3::new(r[(2, 0)], r[(2, 1)], r[(2, 2)]);
        let t0 = self.mul(&r0);
        let t1 = self.mul(&r1);
        let t2 = self.mul(&r2);
        Sym3 {
            xx: t0.dot(&r0),
            yy: t1.dot(&r1),
            zz: t2.dot(&r2),
            xy: t0.dot(&r1),
            xz: t0.dot(&r2),
            yz: t1.dot(&r2),
        }
    }
}

/// Rigid-body spatial inertia at a frame's origin: mass, first moment `h = m c` and the
/// rotational inertia about the origin. Cheaper to apply and to transform than [`Inertia`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct RigidInertia {
    pub m: f64,
    pub h: Vector3<f64>,
    pub i: Sym3,
}

impl RigidInertia {
    pub fn zero() -> Self {
        Self {
            m: 0.0,
            h: Vector3::zeros(),
            i: Sym3::ZERO,
        }
    }
    #[inline(always)]
    pub fn mul(&self, m: &Motion) -> Force {
        Force {
            n: self.i.mul(&m.w) + self.h.cross(&m.v),
            f: m.v * self.m - self.h.cross(&m.w),
        }
    }
    #[inline(always)]
    pub fn add(&self, o: &RigidInertia) -> RigidInertia {
        RigidInertia {
            m: self.m + o.m,
            h: self.h + o.h,
            i: self.i.add(&o.i),
        }
    }
    /// This inertia (in child frame C) expressed in the parent frame P of `x`.
    #[inline(always)]
    pub fn in_parent(&self, x: &Xform) -> RigidInertia {
        let p = &x.p;
        let hr = x.r * self.h;
        // R I Rᵀ − ([hr][p] + [p][hr]) − m [p][p]; with u = hr + (m/2) p and
        // [a][b] + [b][a] = b aᵀ + a bᵀ − 2 (a·b) 1 the correction is 2 (u·p) 1 − (u pᵀ + p uᵀ).
        let ri = self.i.rotate(&x.r);
        let u = hr + p * (0.5 * self.m);
        let d = 2.0 * u.dot(p);
        RigidInertia {
            m: self.m,
            h: hr + p * self.m,
            i: Sym3 {
                xx: ri.xx + d - 2.0 * u.x * p.x,
                yy: ri.yy + d - 2.0 * u.y * p.y,
                zz: ri.zz + d - 2.0 * u.z * p.z,
                xy: ri.xy - (u.x * p.y + p.x * u.y),
                xz: ri.xz - (u.x * p.z + p.x * u.z),
                yz: ri.yz - (u.y * p.z + p.y * u.z),
            },
        }
    }
    /// `I S` for a revolute (`S = ez` angular) or prismatic (`S = ez` linear) joint axis.
    #[inline(always)]
    pub fn mul_ez(&self, revolute: bool) -> Force {
        if revolute {
            Force {
                n: Vector3::new(self.i.xz, self.i.yz, self.i.zz),
                f: Vector3::new(-self.h.y, self.h.x, 0.0),
            }
        } else {
            Force {
                n: Vector3::new(self.h.y, -self.h.x, 0.0),
                f: Vector3::new(0.0, 0.0, self.m),
            }
        }
    }
    #[cfg(test)]
    pub fn general(&self) -> Inertia {
        Inertia {
            ang: self.i.matrix(),
            cross: skew(&self.h),
            lin: Matrix3::identity() * self.m,
        }
    }
}
