//! Hydrodynamic loads specific to the underwater arm: the per-cylinder drag data and the strip
//! drag wrench.

use nalgebra::Vector3;

use super::spatial::{Force, Motion};
use super::DRAG_STRIPS;

/// One cylinder's drag data (body frame of `joint`).
#[derive(Debug, Clone)]
pub(crate) struct CylDrag {
    pub(super) joint: usize,
    pub(super) center: Vector3<f64>,
    pub(super) axis: Vector3<f64>,
    /// ½ ρ Cd_n 2 r ds
    pub(super) k_normal: f64,
    /// ½ ρ Cd_a π r²
    pub(super) k_axial: f64,
    /// c_lin ds
    pub(super) k_linear: f64,
    pub(super) ds: f64,
    pub(super) length: f64,
}

/// Drag wrench (moment about the body origin, force; body frame) on one cylinder of a body moving
/// with spatial velocity `v` (body frame), `u` = (base velocity − current) in the body frame.
#[inline(always)]
pub(super) fn drag_wrench(c: &CylDrag, v: &Motion, u: &Vector3<f64>) -> Force {
    let ax = c.axis;
    let vc = v.v + u + v.w.cross(&c.center);
    let va = vc.dot(&ax);
    let wa = v.w.cross(&ax); // velocity change per metre along the axis
    let fa = ax * (-c.k_axial * va.abs() * va);
    let mut force = fa;
    let mut moment = c.center.cross(&fa);
    let half = 0.5 * c.length;
    for k in 0..DRAG_STRIPS {
        let s = -half + (k as f64 + 0.5) * c.ds;
        let vp = vc + wa * s;
        let vn = vp - ax * va;
        let df = vn * (-c.k_normal * vn.norm()) - vp * c.k_linear;
        let p = c.center + ax * s;
        force += df;
        moment += p.cross(&df);
    }
    Force {
        n: moment,
        f: force,
    }
}
