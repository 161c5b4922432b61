//! The configured Reach arms (config/arms/alpha5.toml, bravo7.toml) through `mavarm::config`
//! into the model: forward kinematics against the reference checks (shared/reference/README.md
//! "Checks" and the `[[*.fk_check]]` entries of reach_arms.toml, copied here), and the mass,
//! volume, COM and COB totals (`[*.mass_check]`).

use std::path::Path;

use mavarm::config::{to_model, ArmFile};
use mavarm::model::*;
use nalgebra::{Matrix3, Vector3};

struct FkCheck {
    q: &'static [f64],
    tool_position: [f64; 3],
    tool_rotation: [[f64; 3]; 3],
    frame_origins: &'static [[f64; 3]],
}

const PI: f64 = std::f64::consts::PI;
const H: f64 = std::f64::consts::FRAC_PI_2;

const ALPHA_FK: &[FkCheck] = &[
    FkCheck {
        q: &[0.0, 0.0, 0.0, 0.0],
        tool_position: [-0.08, 0.0, 0.0809],
        tool_rotation: [[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]],
        frame_origins: &[
            [0.0, 0.0, 0.0],
            [-0.02, 0.0, 0.0462],
            [-0.06, 0.0, -0.0991],
            [-0.08, 0.0, -0.0991],
            [-0.08, 0.0, 0.0809],
            [-0.08, 0.0, 0.0809],
        ],
    },
    FkCheck {
        q: &[PI, H, H, 0.0],
        tool_position: [0.1853, 0.0, 0.2662],
        tool_rotation: [[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]],
        frame_origins: &[
            [0.0, 0.0, 0.0],
            [0.02, 0.0, 0.0462],
            [0.1653, 0.0, 0.0862],
            [0.1853, 0.0, 0.0862],
            [0.1853, 0.0, 0.2662],
            [0.1853, 0.0, 0.2662],
        ],
    },
    FkCheck {
        q: &[0.5, 1.0, 1.5, 0.3],
        tool_position: [-0.2349517344, -0.1283547175, 0.1497292647],
        tool_rotation: [
            [-0.4207354924, -0.230417483, -0.8774334328],
            [-0.2298488471, 0.9627224833, -0.1426005881],
            [0.8775825619, 0.1416799342, -0.4580127108],
        ],
        frame_origins: &[
            [0.0, 0.0, 0.0],
            [-0.01755165124, -0.009588510772, 0.0462],
            [-0.1438163227, -0.07856721515, 0.00135291435],
            [-0.1592193457, -0.086981925, -0.008235596422],
            [-0.2349517344, -0.1283547175, 0.1497292647],
            [-0.2349517344, -0.1283547175, 0.1497292647],
        ],
    },
];

const BRAVO_FK: &[FkCheck] = &[
    FkCheck {
        q: &[0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        tool_position: [-0.0245, 0.0, -0.31574],
        tool_rotation: [[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]],
        frame_origins: &[
            [0.0, 0.0, 0.0],
            [0.0675, 0.0, 0.04145],
            [0.0215, 0.0, 0.15893],
            [0.0163, 0.0, -0.13184],
            [0.0571, 0.0, -0.13184],
            [0.0163, 0.0, 0.02842],
            [-0.0245, 0.0, 0.02842],
            [-0.0245, 0.0, -0.19574],
            [-0.0245, 0.0, -0.31574],
        ],
    },
    FkCheck {
        q: &[PI, H, H, 0.0, H, 0.0],
        tool_position: [0.06011, 0.0, -0.03693],
        tool_rotation: [[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]],
        frame_origins: &[
            [0.0, 0.0, 0.0],
            [0.0675, 0.0, 0.04145],
            [0.1135, 0.0, 0.15893],
            [0.40427, 0.0, 0.16413],
            [0.44507, 0.0, 0.16413],
            [0.40427, 0.0, 0.00387],
            [0.40427, 0.0, -0.03693],
            [0.18011, 0.0, -0.03693],
            [0.06011, 0.0, -0.03693],
        ],
    },
    FkCheck {
        q: &[0.5, 1.0, 1.5, 0.3, 2.0, -0.4],
        tool_position: [0.2340412112, 0.02242154387, -0.09852675866],
        tool_rotation: [
            [0.9581392272, 0.2255670043, 0.1763200156],
            [-0.2172338648, 0.1716204035, 0.9609140883],
            [0.1864904, -0.9589921604, 0.2134370329],
        ],
        frame_origins: &[
            [0.0, 0.0, 0.0],
            [0.0675, 0.0, 0.04145],
            [0.02713120215, 0.02205357478, 0.15893],
            [-0.1900565198, 0.140703768, 0.006201947644],
            [-0.2187417622, 0.1563745874, -0.01821571584],
            [-0.1013872131, 0.106002639, -0.1232799068],
            [-0.09571198523, 0.09718475077, -0.1627092947],
            [0.1190645039, 0.04848960764, -0.1209056067],
            [0.2340412112, 0.02242154387, -0.09852675866],
        ],
    },
];

fn load(name: &str) -> (ArmFile, ModelParams, Model) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config/arms")
        .join(format!("{name}.toml"));
    let arm = ArmFile::load(&path).unwrap();
    let params = to_model::model_params(&arm, 1000.0).unwrap();
    let model = Model::new(&params).unwrap();
    (arm, params, model)
}

/// DH row index of each model joint (the moving rows, in order).
fn joint_rows(arm: &ArmFile) -> Vec<usize> {
    arm.dh
        .iter()
        .enumerate()
        .filter(|(_, r)| r.kind != mavarm::config::DhKind::Fixed)
        .map(|(i, _)| i)
        .collect()
}

fn check_fk(name: &str, checks: &[FkCheck], dof: usize) {
    let (arm, _, model) = load(name);
    assert_eq!(model.dof(), dof, "{name}: dof");
    let rows = joint_rows(&arm);
    let mut ws = model.workspace();
    for (k, c) in checks.iter().enumerate() {
        let tool = model.forward_kinematics(c.q, &mut ws).unwrap();
        let tp = Vector3::from(c.tool_position);
        assert!(
            (tool.translation - tp).norm() < 1e-9,
            "{name} check {k}: tool {:?} vs {tp:?}",
            tool.translation
        );
        let r = Matrix3::from_fn(|i, j| c.tool_rotation[i][j]);
        assert!(
            (tool.rotation - r).abs().max() < 1e-9,
            "{name} check {k}: tool rotation {} vs {r}",
            tool.rotation
        );
        assert!((c.frame_origins.last().map(|p| Vector3::from(*p)).unwrap() - tp).norm() < 1e-12);
        // every joint frame's origin is the origin of its DH frame; its z axis is the joint axis
        for (j, &row) in rows.iter().enumerate() {
            let o = Vector3::from(c.frame_origins[row]);
            let bp = ws.body_pose(j);
            assert!(
                (bp.translation - o).norm() < 1e-9,
                "{name} check {k}: joint {j} origin {:?} vs {o:?}",
                bp.translation
            );
        }
        // the Jacobian's tool pose agrees with FK
        let mut jac = Jacobian::zeros();
        let tj = model.tool_jacobian(c.q, &mut ws, &mut jac).unwrap();
        assert!((tj.translation - tp).norm() < 1e-9);
    }
}

#[test]
fn alpha5_forward_kinematics_matches_reference() {
    check_fk("alpha5", ALPHA_FK, 4);
}

#[test]
fn bravo7_forward_kinematics_matches_reference() {
    check_fk("bravo7", BRAVO_FK, 6);
}

/// Mass, volume, COM and COB totals at q = 0 in DH{0}: the model's moving bodies plus the links
/// fixed to the base (which the model leaves out: they load the vehicle, not the joints).
fn check_mass(name: &str, mass: f64, volume: f64, com: [f64; 3], cob: [f64; 3], base_mass: f64) {
    let (arm, params, model) = load(name);
    let n = model.dof();
    let mut ws = model.workspace();
    model.forward_kinematics(&vec![0.0; n], &mut ws).unwrap();
    let (mut m, mut v, mut mc, mut vb) = (0.0, 0.0, Vector3::zeros(), Vector3::zeros());
    for (i, j) in params.joints.iter().enumerate() {
        let pose = ws.body_pose(i);
        for b in &j.bodies {
            m += b.mass_kg;
            v += b.volume_m3;
            mc += pose.transform_point(&b.com_m) * b.mass_kg;
            vb += pose.transform_point(&b.cob_m) * b.volume_m3;
        }
    }
    assert!((model.total_mass() - m).abs() < 1e-12);
    assert!((model.total_volume() - v).abs() < 1e-12);
    assert!(
        (m - (mass - base_mass)).abs() < 1e-9,
        "{name}: moving mass {m} vs {}",
        mass - base_mass
    );
    // the base links, from their DH frames at q = 0
    let frames = to_model::dh_frames(&arm, &vec![0.0; n]);
    let first_moving = joint_rows(&arm)[0];
    for l in arm.link.iter().filter(|l| l.dh_frame <= first_moving) {
        let t = frames[l.dh_frame];
        m += l.mass_kg;
        v += l.volume_m3;
        mc += t.transform_point(&Vector3::from(l.com_m).into()).coords * l.mass_kg;
        vb += t.transform_point(&Vector3::from(l.cob_m).into()).coords * l.volume_m3;
    }
    assert!((m - mass).abs() < 1e-9, "{name}: total mass {m} vs {mass}");
    assert!(
        (v - volume).abs() < 1e-9,
        "{name}: total volume {v} vs {volume}"
    );
    let (c, b) = (mc / m, vb / v);
    assert!(
        (c - Vector3::from(com)).norm() < 1e-6,
        "{name}: COM {c:?} vs {com:?}"
    );
    assert!(
        (b - Vector3::from(cob)).norm() < 1e-6,
        "{name}: COB {b:?} vs {cob:?}"
    );
}

#[test]
fn alpha5_mass_totals() {
    check_mass(
        "alpha5",
        1.272,
        0.000573,
        [-0.05309396177, -0.001568158805, -0.01293731636],
        [-0.05208805628, -0.002598603839, -0.01464530508],
        0.234,
    );
}

#[test]
fn bravo7_mass_totals() {
    check_mass(
        "bravo7",
        10.95,
        0.00562,
        [0.01797706053, 0.002646575342, -0.006211515341],
        [0.009102842395, 0.0008914590747, 0.002444678999],
        1.85,
    );
}

#[test]
fn configured_arms_have_spd_mass_matrix_and_consistent_dynamics() {
    for name in ["alpha5", "bravo7"] {
        let (_, params, model) = load(name);
        let n = model.dof();
        let mut ws = model.workspace();
        let q: Vec<f64> = (0..n).map(|i| 0.3 * i as f64 - 0.5).collect();
        let qd: Vec<f64> = (0..n).map(|i| 0.2 - 0.1 * i as f64).collect();
        let qdd: Vec<f64> = (0..n).map(|i| 1.0 - 0.4 * i as f64).collect();
        let mut m = JointMatrix::zeros();
        model
            .mass_matrix(&q, Terms::all(), &mut ws, &mut m)
            .unwrap();
        let e = m.view((0, 0), (n, n)).into_owned().symmetric_eigenvalues();
        assert!(e.min() > 0.0, "{name}: M eigenvalues {e}");
        let base = BaseMotion::fixed(params.gravity_base_default);
        let (mut tau, mut h) = (vec![0.0; n], vec![0.0; n]);
        model
            .inverse_dynamics(&q, &qd, &qdd, &base, Terms::all(), &mut ws, &mut tau)
            .unwrap();
        model
            .bias(&q, &qd, &base, Terms::all(), &mut ws, &mut h)
            .unwrap();
        for i in 0..n {
            let mq: f64 = (0..n).map(|k| m[(i, k)] * qdd[k]).sum();
            assert!((tau[i] - mq - h[i]).abs() < 1e-9, "{name} joint {i}");
        }
        // the URDF lists every joint and link
        let urdf = to_urdf(&params, name, None);
        assert_eq!(urdf.matches("<inertial>").count(), n);
        for j in &params.joints {
            assert!(urdf.contains(&format!("<joint name=\"{}\"", j.name)));
        }
    }
}
