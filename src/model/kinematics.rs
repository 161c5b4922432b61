//! Forward kinematics, the tool Jacobians, the tool twist and `J̇ q̇`.

use nalgebra::{Matrix3, Vector3};

use super::spatial::Motion;
use super::*;

impl Model {
    #[inline(always)]
    pub(super) fn fk_inner(&self, q: &[f64], ws: &mut Workspace) {
        for (i, j) in self.joints.iter().enumerate() {
            let x = self.joint_xform_cached(ws, i, q[i]);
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
}
