//! Arm model: kinematics, rigid-body and hydrodynamic dynamics. Pure, f64, allocation-free per call.
//!
//! The arm is a kinematic tree of up to [`MAX_DOF`] joints (serial chains are the common case).
//! Joint `i` has a frame fixed in its parent's body frame ([`JointSpec::origin`]); its body frame is
//! `B_i = origin_i · Rz(q_i)` (revolute) or `origin_i · Tz(q_i)` (prismatic). Every pose, twist,
//! Jacobian and wrench at the API is in the BASE frame (the vehicle frame the arm is mounted on)
//! unless a name says otherwise.
//!
//! The equation of motion (seed paper, eq. (1), with the contact written with Jᵀ):
//!
//! ```text
//! M(q) q̈ + C(q, q̇) q̇ + D(q, q̇) q̇ + g(q) + f_f(q̇) = τ − Jᵀ(q) F
//! ```
//!
//! F is the wrench the tool EXERTS on the environment (base frame, force then moment at the tool
//! point), J the tool-point geometric Jacobian (rows linear then angular).
//!
//! Algorithms (Featherstone, *Rigid Body Dynamics Algorithms*, 2008), all in local body frames:
//! - [`Model::mass_matrix`]: CRBA, composite inertias `I_i^c = I_i + Σ_children I_j^c` and
//!   `M_ij = S_iᵀ I_j^c S_j` for i an ancestor of j (seed eqs. (2)-(4)), plus the armature on the
//!   diagonal; with `terms.added_mass` each cylinder's added mass is part of `I_i`.
//! - [`Model::inverse_dynamics`]: RNEA with a moving base. The base's angular velocity, angular
//!   acceleration and linear (classical) acceleration seed the recursion; gravity and buoyancy are
//!   explicit forces on each body (so added mass has no weight); drag uses each strip's velocity
//!   relative to the water (base velocity + body velocity − current).
//! - [`Model::coriolis_matrix`]: `C = Σ_b J_bᵀ (I_b J̇_b + B_b J_b)` with
//!   `B_b = ½ (v_b×* I_b − I_b v_b× + (I_b v_b)×̄*)` (Echeandia & Wensing 2021), which makes
//!   `Ṁ − 2C` skew-symmetric; fixed base, no drag or friction in it.
//! - [`Model::forward_dynamics`]: `q̈ = M⁻¹(τ − Jᵀ F − h)` by an in-place Cholesky factor.
//!
//! Hydrodynamic model: see [`WaterParams`]. Every call takes a `&mut Workspace` for its scratch
//! and writes into caller buffers; nothing allocates after [`Model::workspace`].

// Index loops over joints read better than iterator chains in this numeric code.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

mod build;
mod coriolis;
mod crba;
mod energy;
mod fd;
mod hydro;
mod kinematics;
mod linalg;
mod rnea;
pub mod sample;
mod spatial;
mod types;
mod urdf;

pub use energy::mechanical_energy;
pub use linalg::cholesky_solve;
pub use types::*;
pub use urdf::to_urdf;

use hydro::CylDrag;

use nalgebra::{
    Isometry3, Matrix3, Matrix6, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6,
};
use spatial::{Force, Inertia, Motion, RigidInertia, Xform};

/// Per-joint data derived from the params at build time.
#[derive(Debug, Clone)]
pub(crate) struct JointData {
    kind: JointKind,
    parent: Option<usize>,
    origin: Xform,
    /// Merged rigid inertia at the body origin, body axes (compact and general forms).
    rigid: RigidInertia,
    inertia_rigid: Inertia,
    /// Rigid + added mass of the body's cylinders.
    inertia_total: Inertia,
    mass: f64,
    /// Σ m c (body frame)
    first_moment: Vector3<f64>,
    /// ρ V
    buoy: f64,
    /// ρ Σ V b
    buoy_moment: Vector3<f64>,
    fv: f64,
    fc: f64,
    vs: f64,
    armature: f64,
}

/// A rigid pose (rotation matrix and translation), cheap to produce; `isometry()` converts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Rotation R_parent_frame (its columns are the frame's axes in the parent).
    pub rotation: Matrix3<f64>,
    /// The frame's origin in the parent, m.
    pub translation: Vector3<f64>,
}

impl Pose {
    pub fn identity() -> Self {
        Self {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    pub fn isometry(&self) -> Isometry3<f64> {
        let r = Rotation3::from_matrix_unchecked(self.rotation);
        Isometry3::from_parts(
            Translation3::from(self.translation),
            UnitQuaternion::from_rotation_matrix(&r),
        )
    }
    /// Transform a point given in this frame into the parent frame.
    pub fn transform_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.translation
    }
}

/// Scratch for every computation; build it with [`Model::workspace`]. Fixed-size, no heap.
#[derive(Debug, Clone)]
pub struct Workspace {
    x: [Xform; MAX_DOF],
    x_base: [Xform; MAX_DOF],
    v: [Motion; MAX_DOF],
    a: [Motion; MAX_DOF],
    f: [Force; MAX_DOF],
    g: [Vector3<f64>; MAX_DOF],
    u: [Vector3<f64>; MAX_DOF],
    ic: [Inertia; MAX_DOF],
    icr: [RigidInertia; MAX_DOF],
    // Coriolis scratch (base frame)
    s6: [Vector6<f64>; MAX_DOF],
    sd6: [Vector6<f64>; MAX_DOF],
    i6: [Matrix6<f64>; MAX_DOF],
    b6: [Matrix6<f64>; MAX_DOF],
    m: JointMatrix,
    c: JointMatrix,
    jac: Jacobian,
    h: [f64; MAX_DOF],
    zero: [f64; MAX_DOF],
    fk_valid: bool,
    /// The joint position each `x[i]` was computed at, and the model it was computed for (0:
    /// none): the RNEA, the CRBA and the kinematics of one cycle share one set of transforms.
    xq: [f64; MAX_DOF],
    xq_uid: [u64; MAX_DOF],
}

impl Workspace {
    /// Pose of body `i` in the base frame from the last call that ran forward kinematics
    /// ([`Model::forward_kinematics`], the Jacobian calls, [`Model::forward_dynamics`] with a wrench).
    pub fn body_pose(&self, i: usize) -> Pose {
        let x = &self.x_base[i.min(MAX_DOF - 1)];
        Pose {
            rotation: x.r,
            translation: x.p,
        }
    }
}

/// A validated arm model. Cheap to share (`&Model`); all evaluation state lives in a [`Workspace`].
#[derive(Debug, Clone)]
pub struct Model {
    /// Which model a workspace's cached joint transforms belong to (a clone shares it: the
    /// same parameters give the same transforms).
    uid: u64,
    n: usize,
    joints: Vec<JointData>,
    cylinders: Vec<CylDrag>,
    anc: [u16; MAX_DOF],
    tool_parent: usize,
    tool: Xform,
    params: ModelParams,
}

#[inline(always)]
fn joint_xform(j: &JointData, q: f64) -> Xform {
    match j.kind {
        JointKind::Revolute => {
            let (s, c) = q.sin_cos();
            let r0 = &j.origin.r;
            let c0 = r0.column(0);
            let c1 = r0.column(1);
            let a = c0 * c + c1 * s;
            let b = c1 * c - c0 * s;
            Xform {
                r: Matrix3::from_columns(&[a, b, r0.column(2).into_owned()]),
                p: j.origin.p,
            }
        }
        JointKind::Prismatic => Xform {
            r: j.origin.r,
            p: j.origin.p + j.origin.r.column(2) * q,
        },
    }
}

/// A process-wide count for [`Model`]'s `uid` (0 is never given out).
fn next_model_uid() -> u64 {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
    NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
}

impl Model {
    /// Joint `i`'s transform at `q` into `ws.x[i]` (and returned), unless `ws.x[i]` already
    /// holds this model's transform at exactly this `q`: the sin/cos of a revolute joint were a
    /// tenth of a control update when each model call recomputed them.
    #[inline(always)]
    fn joint_xform_cached(&self, ws: &mut Workspace, i: usize, q: f64) -> Xform {
        if ws.xq_uid[i] == self.uid && ws.xq[i].to_bits() == q.to_bits() {
            return ws.x[i];
        }
        let x = joint_xform(&self.joints[i], q);
        ws.x[i] = x;
        ws.xq[i] = q;
        ws.xq_uid[i] = self.uid;
        x
    }
}

/// `Sᵀ f` for the joint's motion subspace.
#[inline(always)]
fn s_dot(kind: JointKind, f: &Force) -> f64 {
    match kind {
        JointKind::Revolute => f.n.z,
        JointKind::Prismatic => f.f.z,
    }
}

impl Model {
    /// Validate and build. Errors name the offending field (`joints[2] (elbow).bodies[0].mass_kg`).
    pub fn new(params: &ModelParams) -> Result<Model, ModelError> {
        build::build(params)
    }

    /// Number of joints n.
    pub fn dof(&self) -> usize {
        self.n
    }

    /// The parameters this model was built from.
    pub fn params(&self) -> &ModelParams {
        &self.params
    }

    /// Joint whose body carries the tool.
    pub fn tool_parent(&self) -> usize {
        self.tool_parent
    }

    /// True if joint `k` is `i` or an ancestor of `i`.
    pub fn is_ancestor(&self, k: usize, i: usize) -> bool {
        k < MAX_DOF && i < MAX_DOF && self.anc[i] & (1 << k) != 0
    }

    /// Total mass of the arm, kg.
    pub fn total_mass(&self) -> f64 {
        self.joints.iter().map(|j| j.mass).sum()
    }

    /// Total displaced volume of the arm, m³.
    pub fn total_volume(&self) -> f64 {
        let rho = self.params.water.density_kg_m3;
        if rho > 0.0 {
            self.joints.iter().map(|j| j.buoy).sum::<f64>() / rho
        } else {
            self.params
                .joints
                .iter()
                .flat_map(|j| j.bodies.iter())
                .map(|b| b.volume_m3)
                .sum()
        }
    }

    /// A fresh workspace for this model.
    pub fn workspace(&self) -> Workspace {
        Workspace {
            x: [Xform::IDENTITY; MAX_DOF],
            x_base: [Xform::IDENTITY; MAX_DOF],
            v: [Motion::ZERO; MAX_DOF],
            a: [Motion::ZERO; MAX_DOF],
            f: [Force::ZERO; MAX_DOF],
            g: [Vector3::zeros(); MAX_DOF],
            u: [Vector3::zeros(); MAX_DOF],
            ic: [Inertia::zero(); MAX_DOF],
            icr: [RigidInertia::zero(); MAX_DOF],
            s6: [Vector6::zeros(); MAX_DOF],
            sd6: [Vector6::zeros(); MAX_DOF],
            i6: [Matrix6::zeros(); MAX_DOF],
            b6: [Matrix6::zeros(); MAX_DOF],
            m: JointMatrix::zeros(),
            c: JointMatrix::zeros(),
            jac: Jacobian::zeros(),
            h: [0.0; MAX_DOF],
            zero: [0.0; MAX_DOF],
            fk_valid: false,
            xq: [0.0; MAX_DOF],
            xq_uid: [0; MAX_DOF],
        }
    }

    #[inline]
    fn check(&self, what: &'static str, len: usize) -> Result<(), ModelError> {
        if len != self.n {
            Err(ModelError::Dimension {
                what,
                expected: self.n,
                got: len,
            })
        } else {
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests;
