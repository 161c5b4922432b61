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
    /// Power pairing `m · f`.
    #[inline(always)]
    pub fn dot_f(&self, f: &Force) -> f64 {
        self.w.dot(&f.n) + self.v.dot(&f.f)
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

/// Rigid-body spatial inertia at a frame's origin: mass, first moment `h = m c` and the
/// rotational inertia about the origin. Cheaper to apply and to transform than [`Inertia`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct RigidInertia {
    pub m: f64,
    pub h: Vector3<f64>,
    pub i: Matrix3<f64>,
}

impl RigidInertia {
    pub fn zero() -> Self {
        Self {
            m: 0.0,
            h: Vector3::zeros(),
            i: Matrix3::zeros(),
        }
    }
    #[inline(always)]
    pub fn mul(&self, m: &Motion) -> Force {
        Force {
            n: self.i * m.w + self.h.cross(&m.v),
            f: m.v * self.m - self.h.cross(&m.w),
        }
    }
    #[inline(always)]
    pub fn add(&self, o: &RigidInertia) -> RigidInertia {
        RigidInertia {
            m: self.m + o.m,
            h: self.h + o.h,
            i: self.i + o.i,
        }
    }
    /// This inertia (in child frame C) expressed in the parent frame P of `x`.
    #[inline(always)]
    pub fn in_parent(&self, x: &Xform) -> RigidInertia {
        let r = &x.r;
        let p = &x.p;
        let hr = r * self.h;
        // R I Rᵀ − ([hr][p] + [p][hr]) − m [p][p], with [a][b] + [b][a] = b aᵀ + a bᵀ − 2 (a·b) 1
        let mut i = r * self.i * r.transpose();
        let d = 2.0 * p.dot(&hr) + self.m * p.dot(p);
        let mp = p * self.m;
        for a in 0..3 {
            for b in 0..3 {
                i[(a, b)] -= hr[a] * p[b] + p[a] * hr[b] + mp[a] * p[b];
            }
            i[(a, a)] += d;
        }
        RigidInertia {
            m: self.m,
            h: hr + p * self.m,
            i,
        }
    }
    #[cfg(test)]
    pub fn general(&self) -> Inertia {
        Inertia {
            ang: self.i,
            cross: skew(&self.h),
            lin: Matrix3::identity() * self.m,
        }
    }
}
