//! `Model::new`: validation of `ModelParams` and merging of the bodies into per-joint quantities.

use nalgebra::{Matrix3, Vector3};

use super::spatial::{Inertia, RigidInertia, Sym3, Xform};
use super::types::*;
use super::{next_model_uid, CylDrag, JointData, Model};

const TOL_SYM: f64 = 1e-9;
const TOL_UNIT: f64 = 1e-6;

fn finite(field: impl FnOnce() -> String, v: f64) -> Result<(), ModelError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(ModelError::NotFinite {
            field: field(),
            value: v,
        })
    }
}

fn non_negative(field: impl Fn() -> String, v: f64) -> Result<(), ModelError> {
    finite(&field, v)?;
    if v < 0.0 {
        return Err(ModelError::Invalid {
            field: field(),
            reason: format!("must be >= 0, got {v}"),
        });
    }
    Ok(())
}

fn finite_vec(field: impl Fn() -> String, v: &Vector3<f64>) -> Result<(), ModelError> {
    for (k, x) in v.iter().enumerate() {
        finite(|| format!("{}[{k}]", field()), *x)?;
    }
    Ok(())
}

/// Symmetric, positive semi-definite, principal moments satisfy the triangle inequality.
fn check_inertia(
    field: impl Fn() -> String,
    mass: f64,
    i: &Matrix3<f64>,
) -> Result<(), ModelError> {
    for r in 0..3 {
        for c in 0..3 {
            finite(|| format!("{}[{r}][{c}]", field()), i[(r, c)])?;
        }
    }
    let scale = i.abs().max().max(1e-12);
    if (i - i.transpose()).abs().max() > TOL_SYM * scale.max(1.0) {
        return Err(ModelError::Invalid {
            field: field(),
            reason: "inertia is not symmetric".into(),
        });
    }
    let sym = (i + i.transpose()) * 0.5;
    let eig = sym.symmetric_eigenvalues();
    let tol = 1e-9 * scale;
    let (a, b, c) = (eig[0], eig[1], eig[2]);
    if a < -tol || b < -tol || c < -tol {
        return Err(ModelError::Invalid {
            field: field(),
            reason: format!(
                "inertia is not positive semi-definite (principal moments {a}, {b}, {c})"
            ),
        });
    }
    if a + b < c - tol || b + c < a - tol || a + c < b - tol {
        return Err(ModelError::Invalid {
            field: field(),
            reason: format!("principal moments {a}, {b}, {c} violate the triangle inequality"),
        });
    }
    if mass == 0.0 && scale > 1e-12 && i.abs().max() > 0.0 {
        return Err(ModelError::Invalid {
            field: field(),
            reason: "non-zero inertia on a massless body".into(),
        });
    }
    Ok(())
}

pub(super) fn build(p: &ModelParams) -> Result<Model, ModelError> {
    let n = p.joints.len();
    if n == 0 || n > MAX_DOF {
        return Err(ModelError::DofCount(n));
    }
    if p.tool_parent >= n {
        return Err(ModelError::ToolParent(p.tool_parent));
    }
    check_water_and_tool(p)?;
    let w = &p.water;
    let rho = w.density_kg_m3;

    let mut joints = Vec::with_capacity(n);
    let mut cylinders = Vec::new();
    for (ji, js) in p.joints.iter().enumerate() {
        let jf = |s: &str| format!("joints[{ji}] ({}).{s}", js.name);
        check_joint(ji, js)?;

        let mut rigid = Inertia::zero();
        let mut added = Inertia::zero();
        let mut mass = 0.0;
        let mut first_moment = Vector3::zeros();
        let mut volume = 0.0;
        let mut vol_moment = Vector3::zeros();
        for (bi, b) in js.bodies.iter().enumerate() {
            let bf = |s: &str| jf(&format!("bodies[{bi}].{s}"));
            non_negative(|| bf("mass_kg"), b.mass_kg)?;
            finite_vec(|| bf("com_m"), &b.com_m)?;
            check_inertia(|| bf("inertia_com_kg_m2"), b.mass_kg, &b.inertia_com_kg_m2)?;
            non_negative(|| bf("volume_m3"), b.volume_m3)?;
            finite_vec(|| bf("cob_m"), &b.cob_m)?;
            let i_sym = (b.inertia_com_kg_m2 + b.inertia_com_kg_m2.transpose()) * 0.5;
            rigid = rigid.add(&Inertia::rigid(b.mass_kg, &b.com_m, &i_sym));
            mass += b.mass_kg;
            first_moment += b.com_m * b.mass_kg;
            volume += b.volume_m3;
            vol_moment += b.cob_m * b.volume_m3;
            if let Some(c) = &b.cylinder {
                let (at_center, drag) = cylinder(ji, c, w, |f| bf(f))?;
                added = added.add(&at_center);
                cylinders.push(drag);
            }
        }
        let total = rigid.add(&added);
        let r0 = js.origin.rotation.to_rotation_matrix().into_inner();
        joints.push(JointData {
            kind: js.kind,
            parent: js.parent,
            origin: Xform {
                r: r0,
                p: js.origin.translation.vector,
            },
            rigid: RigidInertia {
                m: mass,
                h: first_moment,
                i: Sym3::from_matrix(&rigid.ang),
            },
            inertia_rigid: rigid,
            inertia_total: total,
            mass,
            first_moment,
            buoy: rho * volume,
            buoy_moment: vol_moment * rho,
            fv: js.friction_viscous,
            fc: js.friction_coulomb,
            vs: js.friction_smoothing_velocity,
            armature: js.armature_kg_m2,
        });
    }
    // ancestor masks (bit k set in anc[i] <=> k is i or an ancestor of i)
    let mut anc = [0u16; MAX_DOF];
    for i in 0..n {
        anc[i] = (1 << i) | joints[i].parent.map_or(0, |p| anc[p]);
    }
    let t = &p.tool_offset;
    Ok(Model {
        uid: next_model_uid(),
        n,
        joints,
        cylinders,
        anc,
        tool_parent: p.tool_parent,
        tool: Xform {
            r: t.rotation.to_rotation_matrix().into_inner(),
            p: t.translation.vector,
        },
        params: p.clone(),
    })
}

/// The water's coefficients and the tool offset: finite, and not negative where a negative
/// value has no meaning.
fn check_water_and_tool(p: &ModelParams) -> Result<(), ModelError> {
    let w = &p.water;
    non_negative(|| "water.density_kg_m3".into(), w.density_kg_m3)?;
    non_negative(
        || "water.drag_coefficient_normal".into(),
        w.drag_coefficient_normal,
    )?;
    non_negative(
        || "water.drag_coefficient_axial".into(),
        w.drag_coefficient_axial,
    )?;
    non_negative(
        || "water.linear_drag_n_s_per_m2".into(),
        w.linear_drag_n_s_per_m2,
    )?;
    non_negative(
        || "water.added_mass_coefficient".into(),
        w.added_mass_coefficient,
    )?;
    finite_vec(|| "gravity_base_default".into(), &p.gravity_base_default)?;
    finite_vec(
        || "tool_offset.translation".into(),
        &p.tool_offset.translation.vector,
    )?;
    for x in p.tool_offset.rotation.coords.iter() {
        finite(|| "tool_offset.rotation".into(), *x)?;
    }
    Ok(())
}

/// One joint's own fields: its parent before it, a unit origin rotation, friction and
/// armature not negative, a smoothing velocity where there is Coulomb friction.
fn check_joint(ji: usize, js: &JointSpec) -> Result<(), ModelError> {
    let jf = |s: &str| format!("joints[{ji}] ({}).{s}", js.name);
    if let Some(par) = js.parent {
        if par >= ji {
            return Err(ModelError::ParentOrder {
                joint: ji,
                name: js.name.clone(),
                parent: par,
            });
        }
    }
    finite_vec(|| jf("origin.translation"), &js.origin.translation.vector)?;
    for x in js.origin.rotation.coords.iter() {
        finite(|| jf("origin.rotation"), *x)?;
    }
    let qn = js.origin.rotation.coords.norm();
    if (qn - 1.0).abs() > TOL_UNIT {
        return Err(ModelError::Invalid {
            field: jf("origin.rotation"),
            reason: format!("quaternion norm {qn} != 1"),
        });
    }
    non_negative(|| jf("friction_viscous"), js.friction_viscous)?;
    non_negative(|| jf("friction_coulomb"), js.friction_coulomb)?;
    non_negative(
        || jf("friction_smoothing_velocity"),
        js.friction_smoothing_velocity,
    )?;
    non_negative(|| jf("armature_kg_m2"), js.armature_kg_m2)?;
    if js.friction_coulomb > 0.0 && js.friction_smoothing_velocity <= 0.0 {
        return Err(ModelError::Invalid {
            field: jf("friction_smoothing_velocity"),
            reason: "must be > 0 when friction_coulomb > 0".into(),
        });
    }
    Ok(())
}

/// A link cylinder's added mass (in the joint's frame) and its drag strips, for water `w`.
fn cylinder(
    ji: usize,
    c: &Cylinder,
    w: &WaterParams,
    bf: impl Fn(&str) -> String,
) -> Result<(Inertia, CylDrag), ModelError> {
    let rho = w.density_kg_m3;
    non_negative(|| bf("cylinder.radius_m"), c.radius_m)?;
    non_negative(|| bf("cylinder.length_m"), c.length_m)?;
    finite_vec(|| bf("cylinder.axis"), &c.axis)?;
    finite_vec(|| bf("cylinder.center_m"), &c.center_m)?;
    let an = c.axis.norm();
    if (an - 1.0).abs() > TOL_UNIT {
        return Err(ModelError::Invalid {
            field: bf("cylinder.axis"),
            reason: format!("must be a unit vector (norm {an})"),
        });
    }
    let axis = c.axis / an;
    let (r, l) = (c.radius_m, c.length_m);
    // Added mass (see WaterParams): in cylinder-aligned terms about the centre.
    let m_n = w.added_mass_coefficient * rho * std::f64::consts::PI * r * r * l;
    let m_a = 0.5 * rho * (4.0 / 3.0) * std::f64::consts::PI * r * r * r;
    let i_t = m_n * l * l / 12.0;
    let aat = axis * axis.transpose();
    let perp = Matrix3::identity() - aat;
    let at_center = Inertia {
        ang: perp * i_t,
        cross: Matrix3::zeros(),
        lin: perp * m_n + aat * m_a,
    };
    let shift = Xform {
        r: Matrix3::identity(),
        p: c.center_m,
    };
    let at_center = at_center.in_parent(&shift);
    let ds = l / DRAG_STRIPS as f64;
    let drag = CylDrag {
        joint: ji,
        center: c.center_m,
        axis,
        k_normal: 0.5 * rho * w.drag_coefficient_normal * 2.0 * r * ds,
        k_axial: 0.5 * rho * w.drag_coefficient_axial * std::f64::consts::PI * r * r,
        k_linear: w.linear_drag_n_s_per_m2 * ds,
        ds,
        length: l,
    };
    Ok((at_center, drag))
}
