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
pub mod sample;
mod spatial;
mod types;
mod urdf;

pub use types::*;
pub use urdf::to_urdf;

use nalgebra::{
    Isometry3, Matrix3, Matrix6, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6,
};
use spatial::{skew, Force, Inertia, Motion, RigidInertia, Xform};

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

/// One cylinder's drag data (body frame of `joint`).
#[derive(Debug, Clone)]
pub(crate) struct CylDrag {
    joint: usize,
    center: Vector3<f64>,
    axis: Vector3<f64>,
    /// ½ ρ Cd_n 2 r ds
    k_normal: f64,
    /// ½ ρ Cd_a π r²
    k_axial: f64,
    /// c_lin ds
    k_linear: f64,
    ds: f64,
    length: f64,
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

    #[inline(always)]
    fn fk_inner(&self, q: &[f64], ws: &mut Workspace) {
        for (i, j) in self.joints.iter().enumerate() {
            let x = joint_xform(j, q[i]);
            ws.x[i] = x;
            ws.x_base[i] = match j.parent {
                None => x,
                Some(p) => ws.x_base[p].compose(&x),
            };
        }
        ws.fk_valid = true;
    }

    #[inline(always)]
    fn tool_pose_inner(&self, ws: &Workspace) -> Pose {
        let x = ws.x_base[self.tool_parent].compose(&self.tool);
        Pose {
            rotation: x.r,
            translation: x.p,
        }
    }

    /// Forward kinematics of every body frame (read them with [`Workspace::body_pose`]); returns
    /// the tool pose T_base_tool.
    pub fn forward_kinematics(&self, q: &[f64], ws: &mut Workspace) -> Result<Pose, ModelError> {
        self.check("q", q.len())?;
        self.fk_inner(q, ws);
        Ok(self.tool_pose_inner(ws))
    }

    /// Geometric Jacobian of the tool point in the base frame (rows: linear, angular); returns the
    /// tool pose. Columns of joints that do not move the tool, and past n, are zero.
    pub fn tool_jacobian(
        &self,
        q: &[f64],
        ws: &mut Workspace,
        jac: &mut Jacobian,
    ) -> Result<Pose, ModelError> {
        self.check("q", q.len())?;
        self.fk_inner(q, ws);
        let tool = self.tool_pose_inner(ws);
        let pt = tool.translation;
        jac.as_mut_slice().fill(0.0);
        let mask = self.anc[self.tool_parent];
        for (k, j) in self.joints.iter().enumerate() {
            if mask & (1 << k) == 0 {
                continue;
            }
            let xb = &ws.x_base[k];
            let z: Vector3<f64> = xb.r.column(2).into_owned();
            let (lin, ang) = match j.kind {
                JointKind::Revolute => (z.cross(&(pt - xb.p)), z),
                JointKind::Prismatic => (z, Vector3::zeros()),
            };
            jac.fixed_view_mut::<3, 1>(0, k).copy_from(&lin);
            jac.fixed_view_mut::<3, 1>(3, k).copy_from(&ang);
        }
        Ok(tool)
    }

    /// The tool Jacobian with its rows expressed in a world frame: `diag(R, R) J_base`.
    pub fn tool_jacobian_world(
        &self,
        q: &[f64],
        r_world_base: &Matrix3<f64>,
        ws: &mut Workspace,
        jac: &mut Jacobian,
    ) -> Result<Pose, ModelError> {
        let pose = self.tool_jacobian(q, ws, jac)?;
        for k in 0..self.n {
            let lin: Vector3<f64> = r_world_base * jac.fixed_view::<3, 1>(0, k);
            let ang: Vector3<f64> = r_world_base * jac.fixed_view::<3, 1>(3, k);
            jac.fixed_view_mut::<3, 1>(0, k).copy_from(&lin);
            jac.fixed_view_mut::<3, 1>(3, k).copy_from(&ang);
        }
        Ok(pose)
    }

    /// Twist of the tool point relative to the base, in the base frame: `J q̇` (linear, angular).
    pub fn tool_twist(
        &self,
        q: &[f64],
        qd: &[f64],
        ws: &mut Workspace,
    ) -> Result<Twist, ModelError> {
        self.check("qd", qd.len())?;
        let mut jac = ws.jac;
        self.tool_jacobian(q, ws, &mut jac)?;
        let mut t = Twist::zeros();
        for k in 0..self.n {
            t += jac.column(k) * qd[k];
        }
        ws.jac = jac;
        Ok(t)
    }

    /// `J̇ q̇`: the tool point's classical acceleration (linear, angular; base frame, relative to
    /// the base) when q̈ = 0, so that `ẍ = J q̈ + J̇ q̇`.
    pub fn tool_jdot_qdot(
        &self,
        q: &[f64],
        qd: &[f64],
        ws: &mut Workspace,
    ) -> Result<Twist, ModelError> {
        self.check("q", q.len())?;
        self.check("qd", qd.len())?;
        self.fk_inner(q, ws);
        for (i, j) in self.joints.iter().enumerate() {
            let x = ws.x[i];
            let (vp, ap) = match j.parent {
                None => (Motion::ZERO, Motion::ZERO),
                Some(p) => (ws.v[p], ws.a[p]),
            };
            let mut v = x.motion_to_child(&vp);
            let mut a = x.motion_to_child(&ap);
            let qdi = qd[i];
            match j.kind {
                JointKind::Revolute => {
                    v.w.z += qdi;
                    a.w.x += v.w.y * qdi;
                    a.w.y -= v.w.x * qdi;
                    a.v.x += v.v.y * qdi;
                    a.v.y -= v.v.x * qdi;
                }
                JointKind::Prismatic => {
                    v.v.z += qdi;
                    a.v.x += v.w.y * qdi;
                    a.v.y -= v.w.x * qdi;
                }
            }
            ws.v[i] = v;
            ws.a[i] = a;
        }
        let b = self.tool_parent;
        let (v, a) = (ws.v[b], ws.a[b]);
        let p = self.tool.p;
        let v_pt = v.v + v.w.cross(&p);
        let a_lin = a.v + a.w.cross(&p) + v.w.cross(&v_pt);
        let r = &ws.x_base[b].r;
        let lin = r * a_lin;
        let ang = r * a.w;
        Ok(Twist::new(lin.x, lin.y, lin.z, ang.x, ang.y, ang.z))
    }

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
        for (i, j) in self.joints.iter().enumerate() {
            ws.x[i] = joint_xform(j, q[i]);
        }
        self.crba_from_xforms(terms, ws, m);
    }

    /// The CRBA from the joint transforms already in `ws.x`.
    #[inline(always)]
    fn crba_from_xforms(&self, terms: Terms, ws: &mut Workspace, m: &mut JointMatrix) {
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

    /// Inverse dynamics with a moving base:
    /// `τ = M q̈ + C q̇ + D q̇ + g + f_f` (+ the base-motion terms), selected by `terms`.
    pub fn inverse_dynamics(
        &self,
        q: &[f64],
        qd: &[f64],
        qdd: &[f64],
        base: &BaseMotion,
        terms: Terms,
        ws: &mut Workspace,
        tau: &mut [f64],
    ) -> Result<(), ModelError> {
        self.check("q", q.len())?;
        self.check("qd", qd.len())?;
        self.check("qdd", qdd.len())?;
        self.check("tau", tau.len())?;
        self.rnea_inner(q, qd, qdd, base, terms, ws, tau);
        Ok(())
    }

    /// Bias `h(q, q̇) = C q̇ + D q̇ + g + f_f` (+ base-motion terms): RNEA with q̈ = 0.
    pub fn bias(
        &self,
        q: &[f64],
        qd: &[f64],
        base: &BaseMotion,
        terms: Terms,
        ws: &mut Workspace,
        h: &mut [f64],
    ) -> Result<(), ModelError> {
        self.check("q", q.len())?;
        self.check("qd", qd.len())?;
        self.check("h", h.len())?;
        let zero = ws.zero;
        self.rnea_inner(q, qd, &zero[..self.n], base, terms, ws, h);
        Ok(())
    }

    /// Restoring torques g(q): gravity (`terms.gravity`) and buoyancy (`terms.buoyancy`) only,
    /// for gravity `gravity_base` in the base frame.
    pub fn gravity_torques(
        &self,
        q: &[f64],
        gravity_base: &Vector3<f64>,
        terms: Terms,
        ws: &mut Workspace,
        g: &mut [f64],
    ) -> Result<(), ModelError> {
        self.check("q", q.len())?;
        self.check("g", g.len())?;
        let t = Terms {
            gravity: terms.gravity,
            buoyancy: terms.buoyancy,
            ..Terms::none()
        };
        let zero = ws.zero;
        let z = &zero[..self.n];
        self.rnea_inner(q, z, z, &BaseMotion::fixed(*gravity_base), t, ws, g);
        Ok(())
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn rnea_inner(
        &self,
        q: &[f64],
        qd: &[f64],
        qdd: &[f64],
        base: &BaseMotion,
        terms: Terms,
        ws: &mut Workspace,
        tau: &mut [f64],
    ) {
        let n = self.n;
        let v0 = Motion {
            w: base.omega,
            v: Vector3::zeros(),
        };
        // With the base origin's velocity taken out of the rigid recursion (it changes no inertial
        // force), spatial and classical accelerations of the base origin coincide.
        let a0 = Motion {
            w: base.domega,
            v: base.linear_acceleration,
        };
        let u0 = base.linear_velocity - base.water_velocity;
        let wg = if terms.gravity { 1.0 } else { 0.0 };
        let wb = if terms.buoyancy { 1.0 } else { 0.0 };
        let restoring = terms.gravity || terms.buoyancy;
        for (i, j) in self.joints.iter().enumerate() {
            let x = joint_xform(j, q[i]);
            ws.x[i] = x;
            let (vp, ap, gp, up) = match j.parent {
                None => (&v0, &a0, &base.gravity, &u0),
                Some(p) => (&ws.v[p], &ws.a[p], &ws.g[p], &ws.u[p]),
            };
            let mut v = x.motion_to_child(vp);
            let mut a = x.motion_to_child(ap);
            let gi = x.r.tr_mul(gp);
            let ui = x.r.tr_mul(up);
            let (qdi, qddi) = (qd[i], qdd[i]);
            match j.kind {
                JointKind::Revolute => {
                    v.w.z += qdi;
                    a.w.z += qddi;
                    // v × (ez q̇)
                    a.w.x += v.w.y * qdi;
                    a.w.y -= v.w.x * qdi;
                    a.v.x += v.v.y * qdi;
                    a.v.y -= v.v.x * qdi;
                }
                JointKind::Prismatic => {
                    v.v.z += qdi;
                    a.v.z += qddi;
                    a.v.x += v.w.y * qdi;
                    a.v.y -= v.w.x * qdi;
                }
            }
            let mut f = if terms.added_mass {
                let iv = j.inertia_total.mul(&v);
                j.inertia_total.mul(&a).add(&v.cross_f(&iv))
            } else {
                let iv = j.rigid.mul(&v);
                j.rigid.mul(&a).add(&v.cross_f(&iv))
            };
            if restoring {
                let w = wg * j.mass - wb * j.buoy;
                let h = j.first_moment * wg - j.buoy_moment * wb;
                f.f -= gi * w;
                f.n -= h.cross(&gi);
            }
            ws.v[i] = v;
            ws.a[i] = a;
            ws.g[i] = gi;
            ws.u[i] = ui;
            ws.f[i] = f;
        }
        if terms.drag {
            for c in &self.cylinders {
                let d = drag_wrench(c, &ws.v[c.joint], &ws.u[c.joint]);
                ws.f[c.joint] = ws.f[c.joint].sub(&d);
            }
        }
        for i in (0..n).rev() {
            let j = &self.joints[i];
            let f = ws.f[i];
            let mut t = s_dot(j.kind, &f) + j.armature * qdd[i];
            if terms.friction {
                t += j.fv * qd[i];
                if j.fc > 0.0 {
                    t += j.fc * (qd[i] / j.vs).tanh();
                }
            }
            tau[i] = t;
            if let Some(p) = j.parent {
                let fp = ws.x[i].force_to_parent(&f);
                ws.f[p] = ws.f[p].add(&fp);
            }
        }
    }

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

    /// Forward dynamics: `q̈ = M⁻¹ (τ − Jᵀ F − h(q, q̇))` with h from the RNEA (all base-motion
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

/// Drag wrench (moment about the body origin, force; body frame) on one cylinder of a body moving
/// with spatial velocity `v` (body frame), `u` = (base velocity − current) in the body frame.
#[inline(always)]
fn drag_wrench(c: &CylDrag, v: &Motion, u: &Vector3<f64>) -> Force {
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

#[cfg(test)]
mod tests;
