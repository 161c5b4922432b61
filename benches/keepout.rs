//! One cycle's keep-out checks for the configured Bravo 7 on the BlueROV2 Heavy template
//! (config/vehicles/bluerov2_heavy.toml): every link capsule against every volume and the
//! non-adjacent links, with the velocity damper applied, at a pose reaching back toward the
//! vehicle (links near the frame and the camera dome) and at a working pose ahead of it.
//! `cargo bench --bench keepout -- --quick`. Times are the thread's CPU time.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use mavarm::control::keepout::Keepout;
use mavarm::joints::JointVec;
use mavarm::model::{Model, Pose};
use nalgebra::Isometry3;

mod common;
use common::{configured, cpu_criterion, CpuTime};

fn poses(model: &Model, q: &[f64]) -> Vec<Pose> {
    let mut ws = model.workspace();
    model.forward_kinematics(q, &mut ws).expect("fk");
    (0..model.dof()).map(|i| ws.body_pose(i)).collect()
}

fn bench_keepout(c: &mut Criterion<CpuTime>) {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let arm = mavarm::config::ArmFile::load(&root.join("config/arms/bravo7.toml")).expect("arm");
    let vehicle = mavarm::config::vehicle::VehicleFile::load(
        &root.join("config/vehicles/bluerov2_heavy.toml"),
    )
    .expect("vehicle");
    let p = configured("bravo7", 1025.0);
    let model = Model::new(&p).expect("valid arm");
    let n = model.dof();
    let t_vehicle_base: Isometry3<f64> = mavarm::config::to_model::mount_pose(&arm);
    let zero = poses(&model, &vec![0.0; n]);
    let k = Keepout::new(
        &p,
        &vehicle.volumes(),
        &t_vehicle_base,
        1,
        &zero,
        vehicle.keepout_config(),
    )
    .expect("keepout");
    let (vp, sp) = k.pair_counts();
    eprintln!(
        "keepout bench: {n} joints, {} volumes, {vp} link-volume and {sp} link-link pairs",
        k.volume_names().count()
    );
    let v0 = JointVec::from_slice(&[0.3, -0.4, 0.5, 0.2, -0.3, 0.4, 0.0, 0.0][..n]).unwrap();
    for (label, q) in [
        ("reaching back", [3.0, 1.2, 0.4, 0.0, 1.5, 0.0, 0.0, 0.0]),
        ("working ahead", [0.1, 0.6, 2.0, 1.0, 1.3, 0.1, 0.0, 0.0]),
    ] {
        let ps = poses(&model, &q[..n]);
        let r = k.scan(&ps);
        eprintln!(
            "  {label}: {} pairs near, nearest {:?}",
            r.near_pairs, r.nearest
        );
        c.bench_function(&format!("keepout/limit_velocity ({label})"), |b| {
            b.iter(|| {
                let mut v = v0;
                black_box(k.limit_velocity(black_box(&ps), &mut v));
                v
            })
        });
    }
}

criterion_group! {
    name = benches;
    config = cpu_criterion();
    targets = bench_keepout
}
criterion_main!(benches);
