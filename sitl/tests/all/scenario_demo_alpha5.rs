//! `contact.toml` on the Alpha 5 through the whole system (what `mavarm-sitl demo --arm alpha5`
//! runs once the binary loads with `Scenario::load_for_arm`): the simulator with the Alpha 5's
//! override, the controller over BPL on a pty and MAVLink, in real time for the approach, with
//! the controller's bus joints listed in reverse order.

use mavarm_sitl::demo::{self, DemoOptions};
use mavarm_sitl::scenario::{ArmName, Scenario};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn contact_on_the_alpha5_runs_through_the_real_protocols() {
    let _rt = crate::realtime::lock();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let scn = Scenario::load_for_arm(
        &root.join("sitl/scenarios/contact.toml"),
        Some(ArmName::Alpha5),
    )
    .unwrap();
    let arm = mavarm::config::ArmFile::load(&root.join("config/arms/alpha5.toml")).unwrap();
    let opts = DemoOptions {
        report_dir: None,
        seconds: Some(5.5),
        link: demo::temp_link("alpha5-contact"),
        progress_every_s: 0.0,
        // the bus lists the jaws first and the joints tip to base: the joint map must put each
        // back in its place, or the approach below goes nowhere near its target
        reverse_bus: true,
        ..DemoOptions::new(demo::temp_link("alpha5-contact"))
    };
    let rep = tokio::time::timeout(
        std::time::Duration::from_secs(120),
        demo::run(scn, arm, &opts),
    )
    .await
    .expect("the demo finishes in 120 s")
    .unwrap();
    assert_eq!(rep.arm, "alpha5");
    assert_eq!(rep.scenario, "contact");
    let approach = &rep.phases[0];
    assert_eq!(approach.phase, "approach");
    let err = approach.position_max_error_m.expect("tool target scored");
    assert!(err < 0.3, "approach error {err} m");
    // a joint driven in another joint's place would not track the approach to a few cm
    let rms = approach.position_rms_error_m.expect("tool target scored");
    assert!(rms < 0.03, "approach RMS error {rms} m");
    assert_eq!(approach.peak_force_n, 0.0, "no contact in free space");
    // position-first targets are not scored on their orientation
    assert!(approach.orientation_rms_error_rad.is_none());
}
