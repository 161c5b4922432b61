//! The simulated wrist force/torque sensor: the plant's reading against the true contact wrench
//! (transformed here, independently of the plant, into the sensor frame), its noise and bias,
//! and the same reading through the BPL emulator and the real driver over a pty.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::plant_common::*;
use mavarm::arm::bpl::BplBus;
use mavarm::arm::{ArmBus, ArmMode, BusConfig, BusJoint, Protocol};
use mavarm_sitl::bpl_device::{BplEmulator, BplLink};
use mavarm_sitl::contact::{ContactFrame, Environment, Obstacle, Shape, SurfaceParams};
use mavarm_sitl::io::{DeviceMode, SharedArm, SimArm, WireFaults};
use mavarm_sitl::plant::{FixedBase, ForceTorqueSpec, Plant, PlantConfig, Truth};
use nalgebra::{Isometry3, Vector3};

const Q0: [f64; 6] = [std::f64::consts::PI, 2.4, 1.0, 0.0, 2.6, 0.0];
/// The sensor origin in the tool frame (the Bravo's wrist flange).
const ORIGIN_TOOL: [f64; 3] = [-0.12, 0.0, 0.0];

/// The base as mounted on a vehicle at rest (roll π, offset): world and base frames differ.
fn base() -> FixedBase {
    FixedBase {
        t_world_base: mount(),
        gravity_world: Vector3::new(0.0, 0.0, mavarm::model::STANDARD_GRAVITY_M_S2),
    }
}

/// The Bravo at `Q0`, a world-fixed wall with an oblique normal 20 mm into the tool point, the
/// joints in position hold, and the sensor as given.
fn plant_in_contact(ft: Option<ForceTorqueSpec>, seed: u64) -> (Plant, SimArm) {
    let mut cfg = PlantConfig::new(bravo_params(), bravo_actuators());
    cfg.q0 = Q0.to_vec();
    cfg.seed = seed;
    cfg.force_torque = ft;
    cfg.log_capacity = 500;
    // where the tool point is, in the world
    let probe = Plant::new(cfg.clone()).unwrap();
    let mut ws = probe.model().workspace();
    let tool_base = probe.model().forward_kinematics(&Q0, &mut ws).unwrap();
    let p_world = mount() * nalgebra::Point3::from(tool_base.translation);
    let normal = Vector3::new(-1.0, 0.4, 0.3).normalize();
    cfg.environment = Environment::new(vec![Obstacle {
        name: "wall".into(),
        frame: ContactFrame::World,
        shape: Shape::Plane {
            point: p_world.coords + normal * 0.02,
            normal,
        },
        surface: SurfaceParams {
            stiffness_n_per_m: 1000.0,
            damping_n_s_per_m: 50.0,
            friction_coefficient: 0.3,
            stick_velocity_m_s: 0.005,
        },
    }]);
    let plant = Plant::new(cfg).unwrap();
    let mut arm = plant.make_sim_arm(&[7, 6, 5, 4, 3, 2], None).unwrap();
    for d in &mut arm.devices {
        d.mode = DeviceMode::Hold;
    }
    (plant, arm)
}

/// The wrench the sensor should read for this truth: the contact force on the tool and its
/// moment about the sensor origin, in the tool frame's axes.
fn expected(tr: &Truth) -> [f64; 6] {
    let r_wb = tr.t_world_base.rotation.to_rotation_matrix().into_inner();
    let r_bt = tr.t_base_tool.rotation.to_rotation_matrix().into_inner();
    let f_base = r_wb.transpose() * tr.contact.force_on_tool_world;
    let p_tool = tr.t_base_tool.translation.vector;
    let p_sensor = p_tool + r_bt * Vector3::from(ORIGIN_TOOL);
    let m_base = (p_tool - p_sensor).cross(&f_base);
    let f = r_bt.transpose() * f_base;
    let m = r_bt.transpose() * m_base;
    [f.x, f.y, f.z, m.x, m.y, m.z]
}

fn spec(force_std: f64, torque_std: f64, bias: [f64; 6]) -> ForceTorqueSpec {
    ForceTorqueSpec {
        t_tool_sensor: Isometry3::translation(ORIGIN_TOOL[0], ORIGIN_TOOL[1], ORIGIN_TOOL[2]),
        force_noise_std_n: force_std,
        torque_noise_std_nm: torque_std,
        bias,
    }
}

#[test]
fn noise_free_reading_is_the_contact_wrench_in_the_sensor_frame_plus_bias() {
    let _rt = crate::realtime::shared();
    let bias = [0.5, -0.25, 1.0, 0.01, -0.02, 0.03];
    let (mut p, mut arm) = plant_in_contact(Some(spec(0.0, 0.0, bias)), 3);
    assert_eq!(
        arm.force_torque,
        Some(bias),
        "before contact: the bias alone"
    );
    let mut b = base();
    let (mut checked, mut big_torque) = (0, 0);
    let mut max_fm = (0.0f64, 0.0f64);
    for _ in 0..2000 {
        p.step(&mut arm, &mut b).unwrap();
        let tr = *p.truth();
        let got = arm.force_torque.unwrap();
        let want = expected(&tr);
        for k in 0..6 {
            assert!(
                (got[k] - bias[k] - want[k]).abs() < 1e-9,
                "t {:.4} axis {k}: read {:?}, expected {:?} + bias",
                tr.t_s,
                got,
                want
            );
        }
        if tr.contact.active {
            checked += 1;
            let f = Vector3::new(want[0], want[1], want[2]).norm();
            let m = Vector3::new(want[3], want[4], want[5]).norm();
            // the moment of the force about the flange, 0.12 m away: |m| ≤ 0.12 |f|, and the
            // oblique wall makes it large
            assert!(m <= 0.12 * f + 1e-9);
            if f > 5.0 && m > 0.1 {
                big_torque += 1;
            }
            max_fm = (max_fm.0.max(f), max_fm.1.max(m));
        }
    }
    assert!(checked > 1000, "the tool must stay in contact: {checked}");
    assert!(
        big_torque > 100 && max_fm.1 > 1.0,
        "a real force and moment: {big_torque} steps, largest |f| {} N, |m| {} N·m",
        max_fm.0,
        max_fm.1
    );
}

#[test]
fn noisy_reading_has_the_configured_noise_and_bias_and_its_own_seeded_stream() {
    let _rt = crate::realtime::shared();
    let (fs, ts) = (0.2, 0.01);
    let bias = [1.0, 0.0, -2.0, 0.0, 0.05, 0.0];
    let run = |ft: Option<ForceTorqueSpec>, seed: u64| {
        let (mut p, mut arm) = plant_in_contact(ft, seed);
        let mut b = base();
        let mut resid = Vec::new();
        let mut readings = Vec::new();
        for _ in 0..4000 {
            p.step(&mut arm, &mut b).unwrap();
            if let Some(got) = arm.force_torque {
                let want = expected(p.truth());
                resid.push(std::array::from_fn::<f64, 6, _>(|k| got[k] - want[k]));
                readings.push(got);
            }
        }
        (resid, readings, p.take_log())
    };
    let (resid, readings, log_on) = run(Some(spec(fs, ts, bias)), 5);
    let n = resid.len() as f64;
    assert_eq!(resid.len(), 4000);
    for k in 0..6 {
        let mean = resid.iter().map(|r| r[k]).sum::<f64>() / n;
        let var = resid.iter().map(|r| (r[k] - mean).powi(2)).sum::<f64>() / (n - 1.0);
        let std = if k < 3 { fs } else { ts };
        assert!(
            (mean - bias[k]).abs() < 4.0 * std / n.sqrt(),
            "axis {k}: mean residual {mean} vs bias {}",
            bias[k]
        );
        assert!(
            (var.sqrt() / std - 1.0).abs() < 0.06,
            "axis {k}: noise std {} vs {std}",
            var.sqrt()
        );
    }
    // seeded: the same seed reads the same, another seed differently
    let (_, again, _) = run(Some(spec(fs, ts, bias)), 5);
    assert!(again == readings);
    let (_, other, _) = run(Some(spec(fs, ts, bias)), 6);
    assert!(other != readings);
    // the sensor's noise is its own stream: the truth is the same with the sensor off
    let (none, _, log_off) = run(None, 5);
    assert!(none.is_empty(), "no sensor, no reading");
    assert!(!log_on.is_empty() && log_on == log_off);
}

#[test]
fn scenario_sensor_reaches_the_plant_config() {
    let _rt = crate::realtime::shared();
    let s = mavarm_sitl::scenario::Scenario::load(&scenario_path("contact.toml")).unwrap();
    assert!(
        s.sensors.force_torque,
        "contact.toml fits the Bravo's F/T sensor"
    );
    let setup = bravo_setup();
    let cfg = s
        .plant_config(
            setup.nominal.clone(),
            setup.actuators.clone(),
            None,
            Vec::new(),
        )
        .unwrap();
    let ft = cfg.force_torque.unwrap();
    assert_eq!(
        ft.t_tool_sensor.translation.vector,
        Vector3::from(ORIGIN_TOOL)
    );
    assert_eq!(ft.force_noise_std_n, s.sensors.ft_force_noise_std_n);
    assert!(ft.force_noise_std_n > 0.0);
    let text = std::fs::read_to_string(scenario_path("contact.toml")).unwrap();
    let off = text.replace("force_torque = true", "force_torque = false");
    let s_off = mavarm_sitl::scenario::Scenario::parse(&off).unwrap();
    let cfg_off = s_off
        .plant_config(setup.nominal, setup.actuators, None, Vec::new())
        .unwrap();
    assert!(cfg_off.force_torque.is_none());
}

fn bravo_bus(path: &std::path::Path) -> BusConfig {
    let j = |name: &str, id: u8, linear: bool| BusJoint {
        name: name.into(),
        device_id: id,
        scale: 1.0,
        offset: 0.0,
        direction: 1.0,
        linear,
    };
    BusConfig {
        protocol: Protocol::Bpl,
        port: path.to_string_lossy().into_owned(),
        baud: 115_200,
        half_duplex: false,
        read_timeout_s: 0.1,
        reconnect_backoff_max_s: 0.2,
        stream_rate_hz: 0.0,
        reply_spin_s: 0.0,
        safe_mode: ArmMode::Hold,
        joints: ["G", "F", "E", "D", "C", "B"]
            .iter()
            .zip([7u8, 6, 5, 4, 3, 2])
            .map(|(n, id)| j(n, id, false))
            .collect(),
        ..Default::default()
    }
}

/// The driver asks device 0x0D for FORCE_TORQUE over the pty and gets the plant's reading.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn driver_reads_the_plant_wrench_over_the_bpl_pty() {
    let _rt = crate::realtime::shared();
    let bias = [0.3, -0.1, 0.2, 0.0, 0.01, -0.01];
    let (mut p, local) = plant_in_contact(Some(spec(0.0, 0.0, bias)), 9);
    let arm: SharedArm = Arc::new(Mutex::new(local));
    let link_path = std::env::temp_dir()
        .join(format!("mavarm-ft-{}", std::process::id()))
        .join("bravo");
    let emu =
        BplEmulator::new(arm.clone(), 115_200, WireFaults::default(), 7).with_precise_timing(false);
    let link = BplLink::start(&link_path, emu).unwrap();
    let t = Duration::from_secs(5);
    let mut bus = tokio::time::timeout(t, BplBus::open(&bravo_bus(link.path())))
        .await
        .unwrap()
        .unwrap();
    let mut b = base();
    for round in 0..2 {
        // step the plant (0.3 s each round), then freeze it while the driver reads
        for _ in 0..600 {
            let mut g = arm.lock().unwrap();
            p.step(&mut g, &mut b).unwrap();
        }
        let tr = *p.truth();
        assert!(tr.contact.active && tr.contact.normal_force_n > 1.0);
        let want = expected(&tr);
        let shared = arm.lock().unwrap().force_torque.unwrap();
        let h = tokio::time::timeout(t, bus.health())
            .await
            .unwrap()
            .unwrap();
        let w = h
            .force_torque
            .unwrap_or_else(|| panic!("round {round}: no F/T reading"));
        let got = [
            w.force_n[0],
            w.force_n[1],
            w.force_n[2],
            w.torque_nm[0],
            w.torque_nm[1],
            w.torque_nm[2],
        ];
        for k in 0..6 {
            // f32 on the wire
            let tol = 1e-6 * (1.0 + want[k].abs());
            assert!(
                (got[k] - shared[k]).abs() < tol && (got[k] - bias[k] - want[k]).abs() < tol,
                "round {round} axis {k}: driver {:?}, plant {:?}, expected {:?} + bias",
                got,
                shared,
                want
            );
        }
    }
}

/// What the controller makes of the reading (`mavarm::runtime::tool_wrench_from_sensor`, the
/// demo's and the offline runner's path to `ControlInput::sensor_wrench`) is the contact force
/// on the tool in the base frame with no moment at the tool point, and the tare removes a bias:
/// the sensor's convention and the library's agree.
#[test]
fn the_reading_moved_to_the_tool_point_is_the_contact_force_in_the_base_frame() {
    let _rt = crate::realtime::shared();
    use nalgebra::UnitQuaternion;
    let bias = [0.4, -0.3, 0.2, 0.02, -0.01, 0.03];
    let s = spec(0.0, 0.0, bias);
    let t_base_tool = Isometry3::from_parts(
        nalgebra::Translation3::new(0.55, -0.05, 0.1),
        UnitQuaternion::from_euler_angles(-1.2, 0.4, 2.0),
    );
    let f = Vector3::new(-9.0, 1.5, -2.0);
    let ideal = s.ideal_reading(&t_base_tool, &f);
    let w = |r: [f64; 6]| mavarm::arm::Wrench {
        force_n: [r[0], r[1], r[2]],
        torque_nm: [r[3], r[4], r[5]],
        stamp: None,
    };
    let biased: Vec<f64> = ideal.iter().zip(bias).map(|(a, b)| a + b).collect();
    let mut b6 = [0.0; 6];
    b6.copy_from_slice(&biased);
    let at_tool = mavarm::runtime::tool_wrench_from_sensor(
        &w(b6),
        Some(&w(bias)),
        &t_base_tool,
        &s.t_tool_sensor,
    );
    assert!((at_tool.force_n - f).norm() < 1e-9, "{:?}", at_tool.force_n);
    assert!(at_tool.moment_nm.norm() < 1e-9, "{:?}", at_tool.moment_nm);
    // without the tare the bias stays in
    let raw =
        mavarm::runtime::tool_wrench_from_sensor(&w(b6), None, &t_base_tool, &s.t_tool_sensor);
    assert!((raw.force_n - f).norm() > 0.3);
}
