use nalgebra::{Isometry3, Vector3};

use super::*;
use crate::model::{sample, Cylinder, Model, ModelParams, Pose};

/// A planar arm (revolute about z) of two 0.3 m links, each a 30 mm-radius cylinder.
fn arm() -> (ModelParams, Model) {
    let mut p = sample::planar(&[0.3, 0.3], &[1.0, 1.0]);
    for j in &mut p.joints {
        j.bodies[0].cylinder = Some(Cylinder {
            radius_m: 0.03,
            length_m: 0.3,
            axis: Vector3::x(),
            center_m: Vector3::new(0.15, 0.0, 0.0),
        });
    }
    let m = Model::new(&p).unwrap();
    (p, m)
}

fn poses(m: &Model, q: &[f64]) -> Vec<Pose> {
    let mut ws = m.workspace();
    m.forward_kinematics(q, &mut ws).unwrap();
    (0..q.len()).map(|i| ws.body_pose(i)).collect()
}

/// A box beside the arm: a positive turn of the first joint sweeps the links into it.
fn wall() -> Volume {
    Volume {
        name: "wall".into(),
        shape: VolumeShape::Box {
            half_extents_m: Vector3::new(0.1, 0.05, 0.1),
        },
        t_vehicle_volume: Isometry3::translation(0.45, 0.3, 0.0),
    }
}

fn keepout(p: &ModelParams, m: &Model, volumes: &[Volume]) -> Keepout {
    let r = poses(m, &vec![0.0; p.joints.len()]);
    Keepout::new(
        p,
        volumes,
        &Isometry3::identity(),
        0,
        &r,
        KeepoutConfig::default(),
    )
    .unwrap()
}

#[test]
fn a_link_driven_at_a_box_slows_and_stops_at_the_margin() {
    let (p, m) = arm();
    let k = keepout(&p, &m, &[wall()]);
    let margin = k.config().margin_m;
    let mut q = [0.0, 0.0];
    let dt = 1e-3;
    let mut min_d = f64::INFINITY;
    let mut last = KeepoutReport::default();
    for _ in 0..3000 {
        let ps = poses(&m, &q);
        let mut v = JointVec::from_slice(&[0.5, 0.0]).unwrap();
        last = k.limit_velocity(&ps, &mut v);
        q[0] += v[0] * dt;
        q[1] += v[1] * dt;
        if let Some(n) = k.scan(&poses(&m, &q)).nearest {
            min_d = min_d.min(n.distance_m);
        }
    }
    let n = last.nearest.expect("the wall is near");
    assert_eq!(n.obstacle, Obstacle::Volume(0));
    assert_eq!(k.volume_name(0), "wall");
    // never closer than the margin (a hair for the time step), and it got there
    assert!(min_d > margin - 1e-3, "{min_d}");
    assert!(n.distance_m < margin + 3e-3, "{n:?}");
    assert!(last.limited_pairs >= 1);
    // moving away is not held back
    let ps = poses(&m, &q);
    let mut v = JointVec::from_slice(&[-0.5, 0.0]).unwrap();
    let r = k.limit_velocity(&ps, &mut v);
    assert_eq!((v[0], v[1], r.limited_pairs), (-0.5, 0.0, 0));
}

#[test]
fn far_from_everything_nothing_changes() {
    let (p, m) = arm();
    let k = keepout(&p, &m, &[wall()]);
    let ps = poses(&m, &[-1.0, 0.0]);
    let mut v = JointVec::from_slice(&[0.5, -0.3]).unwrap();
    let r = k.limit_velocity(&ps, &mut v);
    assert_eq!((v[0], v[1]), (0.5, -0.3));
    assert_eq!((r.near_pairs, r.nearest), (0, None));
}

#[test]
fn torques_pushing_into_a_box_are_damped_and_pushed_back_before_it() {
    let (p, m) = arm();
    let k = keepout(&p, &m, &[wall()]);
    // a unit inertia with some viscous damping, a constant torque toward the wall
    let (mut q, mut qd) = ([0.0f64, 0.0], [0.0f64, 0.0]);
    let dt = 1e-3;
    let mut min_d = f64::INFINITY;
    for _ in 0..4000 {
        let ps = poses(&m, &q);
        let mut tau = JointVec::from_slice(&[0.5, 0.0]).unwrap();
        let qdv = JointVec::from_slice(&qd).unwrap();
        k.limit_torque(&ps, &qdv, &mut tau);
        for i in 0..2 {
            qd[i] += (tau[i] - 2.0 * qd[i]) * dt;
            q[i] += qd[i] * dt;
        }
        if let Some(n) = k.scan(&poses(&m, &q)).nearest {
            min_d = min_d.min(n.distance_m);
        }
    }
    let margin = k.config().margin_m;
    assert!(min_d > margin - 5e-3, "{min_d}");
    assert!(min_d < margin + 5e-3, "it came to the margin: {min_d}");
    // and stays there (it may slide along the wall, the push having no component along it)
    let n = k.scan(&poses(&m, &q)).nearest.unwrap();
    assert!((n.distance_m - margin).abs() < 5e-3, "{n:?}");
}

#[test]
fn a_point_inside_or_at_the_margin_of_a_volume_is_named() {
    let (p, m) = arm();
    let dome = Volume {
        name: "camera dome".into(),
        shape: VolumeShape::Sphere { radius_m: 0.05 },
        t_vehicle_volume: Isometry3::translation(-0.5, 0.0, 0.0),
    };
    let pipe = Volume {
        name: "pipe".into(),
        shape: VolumeShape::Cylinder {
            radius_m: 0.02,
            length_m: 0.4,
        },
        t_vehicle_volume: Isometry3::translation(0.0, -0.5, 0.0),
    };
    let k = keepout(&p, &m, &[wall(), dome, pipe]);
    assert_eq!(k.point_inside(&Vector3::new(0.45, 0.3, 0.0)), Some("wall"));
    assert_eq!(k.point_inside(&Vector3::new(0.45, 0.23, 0.0)), Some("wall"));
    assert_eq!(k.point_inside(&Vector3::new(0.45, 0.21, 0.0)), None);
    assert_eq!(
        k.point_inside(&Vector3::new(-0.5, 0.0, 0.07)),
        Some("camera dome")
    );
    // the cylinder lies along its frame's z: 0.19 m up its axis is inside, 0.19 m across not
    assert_eq!(k.point_inside(&Vector3::new(0.0, -0.5, 0.19)), Some("pipe"));
    assert_eq!(k.point_inside(&Vector3::new(0.19, -0.5, 0.0)), None);
    assert_eq!(
        k.volume_names().collect::<Vec<_>>(),
        ["wall", "camera dome", "pipe"]
    );
}

#[test]
fn adjacent_links_are_not_checked_against_each_other_and_bad_volumes_are_named() {
    let mut p = sample::planar(&[0.3, 0.3, 0.3], &[1.0, 1.0, 1.0]);
    for j in &mut p.joints {
        j.bodies[0].cylinder = Some(Cylinder {
            radius_m: 0.03,
            length_m: 0.3,
            axis: Vector3::x(),
            center_m: Vector3::new(0.15, 0.0, 0.0),
        });
    }
    let m = Model::new(&p).unwrap();
    let k = keepout(&p, &m, &[wall()]);
    // links 0 and 2 only; each link against the wall
    assert_eq!(k.pair_counts(), (3, 1));
    let k = keepout(&p, &m, &[]);
    // folded back on itself, the last link closes on the first: the damper stops it
    let mut q = [0.0, 2.0, 0.0];
    for _ in 0..4000 {
        let ps = poses(&m, &q);
        let mut v = JointVec::from_slice(&[0.0, 0.0, 0.8]).unwrap();
        k.limit_velocity(&ps, &mut v);
        for i in 0..3 {
            q[i] += v[i] * 1e-3;
        }
    }
    let n = k.scan(&poses(&m, &q)).nearest.unwrap();
    assert_eq!(n.obstacle, Obstacle::Link(2));
    assert!(n.distance_m > k.config().margin_m - 1e-3, "{n:?}");
    let bad = Volume {
        name: "lights".into(),
        shape: VolumeShape::Sphere { radius_m: -1.0 },
        t_vehicle_volume: Isometry3::identity(),
    };
    let r = poses(&m, &[0.0; 3]);
    let e = Keepout::new(
        &p,
        &[bad],
        &Isometry3::identity(),
        0,
        &r,
        KeepoutConfig::default(),
    )
    .unwrap_err();
    assert_eq!(
        e.to_string(),
        "keepout volume lights: radius must be finite and > 0"
    );
}
