//! The shipped arm descriptions through the model against the datasheet checks
//! (shared/reference: forward kinematics at three poses per arm, mass and volume totals, and the
//! datasheet's own inertial frames).

use std::path::Path;

use mavarm::config::{to_model, ArmFile};
use mavarm::model::{Model, Terms};
use nalgebra::Vector3;

fn arm(name: &str) -> ArmFile {
    ArmFile::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("config/arms/{name}.toml")))
        .unwrap_or_else(|e| panic!("{e}"))
}

fn model(a: &ArmFile) -> Model {
    Model::new(&to_model::model_params(a, 1000.0).expect("params")).expect("model")
}

/// (q, tool position, tool rotation rows) from the reference's fk_check tables.
type Check = (&'static [f64], [f64; 3], [[f64; 3]; 3]);

const ALPHA5: [Check; 3] = [
    (
        &[0.0, 0.0, 0.0, 0.0],
        [-0.08, 0.0, 0.0809],
        [[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]],
    ),
    (
        &[
            std::f64::consts::PI,
            std::f64::consts::FRAC_PI_2,
            std::f64::consts::FRAC_PI_2,
            0.0,
        ],
        [0.1853, 0.0, 0.2662],
        [[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]],
    ),
    (
        &[0.5, 1.0, 1.5, 0.3],
        [-0.2349517344, -0.1283547175, 0.1497292647],
        [
            [-0.4207354924, -0.230417483, -0.8774334328],
            [-0.2298488471, 0.9627224833, -0.1426005881],
            [0.8775825619, 0.1416799342, -0.4580127108],
        ],
    ),
];

const BRAVO7: [Check; 3] = [
    (
        &[0.0; 6],
        [-0.0245, 0.0, -0.31574],
        [[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]],
    ),
    (
        &[
            std::f64::consts::PI,
            std::f64::consts::FRAC_PI_2,
            std::f64::consts::FRAC_PI_2,
            0.0,
            std::f64::consts::FRAC_PI_2,
            0.0,
        ],
        [0.06011, 0.0, -0.03693],
        [[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]],
    ),
    (
        &[0.5, 1.0, 1.5, 0.3, 2.0, -0.4],
        [0.2340412112, 0.02242154387, -0.09852675866],
        [
            [0.9581392272, 0.2255670043, 0.1763200156],
            [-0.2172338648, 0.1716204035, 0.9609140883],
            [0.1864904, -0.9589921604, 0.2134370329],
        ],
    ),
];

fn check_fk(name: &str, checks: &[Check]) {
    let a = arm(name);
    let m = model(&a);
    let mut ws = m.workspace();
    for (q, p, r) in checks {
        let tool = m.forward_kinematics(q, &mut ws).expect("fk");
        for k in 0..3 {
            assert!(
                (tool.translation[k] - p[k]).abs() < 1e-9,
                "{name} q={q:?}: tool position {:?} vs {p:?}",
                tool.translation
            );
            for c in 0..3 {
                assert!(
                    (tool.rotation[(k, c)] - r[k][c]).abs() < 1e-9,
                    "{name} q={q:?}: rotation {:?} vs {r:?}",
                    tool.rotation
                );
            }
        }
        // and the DH chain itself agrees with the model's tree
        let frames = to_model::dh_frames(&a, q);
        let last = frames.last().expect("frames");
        assert!((last.translation.vector - tool.translation).norm() < 1e-12);
    }
}

#[test]
fn alpha5_forward_kinematics_matches_the_datasheet_checks() {
    check_fk("alpha5", &ALPHA5);
}

#[test]
fn bravo7_forward_kinematics_matches_the_datasheet_checks() {
    check_fk("bravo7", &BRAVO7);
}

#[test]
fn moving_mass_and_volume_match_the_totals() {
    // Totals minus the fixed base link, which the joint dynamics never see.
    for (name, total_kg, total_m3, base_kg, base_m3) in [
        ("alpha5", 1.272, 0.000573, 0.234, 0.000157),
        ("bravo7", 10.95, 0.00562, 1.85, 0.00081),
    ] {
        let m = model(&arm(name));
        assert!(
            (m.total_mass() - (total_kg - base_kg)).abs() < 1e-9,
            "{name} mass {}",
            m.total_mass()
        );
        assert!(
            (m.total_volume() - (total_m3 - base_m3)).abs() < 1e-12,
            "{name} volume {}",
            m.total_volume()
        );
    }
}

#[test]
fn link_data_lands_in_the_datasheet_inertial_frames() {
    // The configs give each link in its distal DH frame; the model's body frame of joint k is
    // the datasheet's F_k. Its COM there must be the datasheet's printed F_k value.
    let a = arm("alpha5");
    let p = to_model::model_params(&a, 1000.0).unwrap();
    let printed = [
        [0.007746, 0.000112, 0.025038],
        [0.073563, -9.1e-5, -0.000734],
        [0.011188, -0.01666, 0.000148],
        [-3.0e-5, -0.001482, -0.100881],
    ];
    for (j, com) in p.joints.iter().zip(printed) {
        let got = j.bodies[0].com_m;
        assert!(
            (got - Vector3::from(com)).norm() < 1e-6,
            "{}: {got:?} vs {com:?}",
            j.name
        );
    }
    let b = arm("bravo7");
    let p = to_model::model_params(&b, 1000.0).unwrap();
    // F2 of the Bravo (upper arm, moved by F): COM (0.176, 0.022, 0.004)
    let got = p.joints[1].bodies[0].com_m;
    assert!(
        (got - Vector3::new(0.176, 0.022, 0.004)).norm() < 1e-6,
        "{got:?}"
    );
    // the closed jaws ride with the wrist-roll body
    assert_eq!(p.joints[5].bodies.len(), 2);
}

#[test]
fn base_axis_points_up_so_the_first_joint_feels_no_gravity() {
    for name in ["alpha5", "bravo7"] {
        let a = arm(name);
        let m = model(&a);
        let g = to_model::gravity_base_level(&a);
        let mut ws = m.workspace();
        let mut tau = vec![0.0; m.dof()];
        let q: Vec<f64> = (0..m.dof()).map(|i| 0.3 + 0.2 * i as f64).collect();
        m.gravity_torques(&q, &g, Terms::all(), &mut ws, &mut tau)
            .unwrap();
        assert!(tau[0].abs() < 1e-9, "{name}: {tau:?}");
        assert!(
            tau[1].abs() > 1e-3,
            "{name}: shoulder should carry the arm: {tau:?}"
        );
    }
}
