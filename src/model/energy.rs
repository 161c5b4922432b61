//! Mechanical energy of the arm on a fixed base, for energy-balance checks and diagnostics.

use nalgebra::Vector3;

use super::{JointMatrix, Model, ModelError, Terms, Workspace};

/// Energy of the arm relative to a fixed base (kinetic with the model's inertia, including added
/// mass when `terms.added_mass`, and the potential of gravity and buoyancy), J. For tests and
/// diagnostics.
pub fn mechanical_energy(
    model: &Model,
    q: &[f64],
    qd: &[f64],
    gravity_base: &Vector3<f64>,
    terms: Terms,
    ws: &mut Workspace,
) -> Result<f64, ModelError> {
    model.check("qd", qd.len())?;
    let n = model.dof();
    let mut m = JointMatrix::zeros();
    model.mass_matrix(q, terms, ws, &mut m)?;
    let mut ke = 0.0;
    for r in 0..n {
        for c in 0..n {
            ke += 0.5 * qd[r] * m[(r, c)] * qd[c];
        }
    }
    model.forward_kinematics(q, ws)?;
    let p = model.params();
    let rho = p.water.density_kg_m3;
    let mut pe = 0.0;
    for (i, j) in p.joints.iter().enumerate() {
        let pose = ws.body_pose(i);
        for b in &j.bodies {
            if terms.gravity {
                let c = pose.transform_point(&b.com_m);
                pe -= b.mass_kg * gravity_base.dot(&c);
            }
            if terms.buoyancy {
                let c = pose.transform_point(&b.cob_m);
                pe += rho * b.volume_m3 * gravity_base.dot(&c);
            }
        }
    }
    Ok(ke + pe)
}
