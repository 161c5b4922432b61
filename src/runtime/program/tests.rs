use std::path::Path;

use super::tuning::{law_summary, LawInputs};
use super::*;
use crate::control::{Actuation, AnyController, ControllerKind, ForceConfig, RobustLaw};
use crate::joints::{JointLimits, JointVec, MAX_JOINTS};
use crate::link::params::index_of;
use crate::link::ParamValues;
use crate::model::sample::bravo_like;

/// SMC_ROBUST = 1 makes the next smc super-twisting, SMC_ACTUATION = 1 velocity-resolved;
/// 0 keeps the boundary layer and torques.
#[test]
fn the_robust_term_and_actuation_parameters_reach_the_law() {
    let inputs = LawInputs {
        params: bravo_like(),
        period_s: 0.005,
        limits: [JointLimits::default(); MAX_JOINTS],
        force: ForceConfig::default(),
        reads_late: false,
    };
    let q = JointVec::zeros(6);
    let gains = |p: &ParamValues| match inputs.build(ControllerKind::Smc, &q, p) {
        Ok(AnyController::Smc(s)) => *s.gains(),
        _ => panic!("no smc"),
    };
    let mut p = ParamValues::default();
    assert_eq!(gains(&p).robust, RobustLaw::BoundaryLayer);
    assert_eq!(gains(&p).actuation, Actuation::Torque);
    let i = index_of("SMC_ROBUST").expect("SMC_ROBUST in the table");
    p.0[i] = 1.0;
    assert_eq!(gains(&p).robust, RobustLaw::SuperTwisting);
    let law = inputs.build(ControllerKind::Smc, &q, &p).unwrap();
    assert_eq!(law_summary(&law), "smc (super-twisting robust term)");
    let mut p = ParamValues::default();
    let i = index_of("SMC_ACTUATION").expect("SMC_ACTUATION in the table");
    p.0[i] = 1.0;
    assert_eq!(gains(&p).actuation, Actuation::Velocity);
    let law = inputs.build(ControllerKind::Smc, &q, &p).unwrap();
    assert_eq!(
        law_summary(&law),
        "smc (velocity-resolved, boundary layer robust term)"
    );
}

/// SMC_BREAKAWAY: 1 (the default) pulses the breakaway where the bus reads the joints a
/// cycle late (UDP) and gives it every cycle otherwise; 2 every cycle; 0 never.
#[test]
fn the_breakaway_is_pulsed_where_the_readings_come_a_cycle_late() {
    let i = index_of("SMC_BREAKAWAY").expect("SMC_BREAKAWAY in the table");
    let q = JointVec::zeros(6);
    let gains = |reads_late: bool, v: f32| {
        let inputs = LawInputs {
            params: bravo_like(),
            period_s: 0.005,
            limits: [JointLimits::default(); MAX_JOINTS],
            force: ForceConfig::default(),
            reads_late,
        };
        let mut p = ParamValues::default();
        p.0[i] = v;
        match inputs.build(ControllerKind::Smc, &q, &p) {
            Ok(AnyController::Smc(s)) => *s.gains(),
            _ => panic!("no smc"),
        }
    };
    let default = ParamValues::default().get("SMC_BREAKAWAY");
    assert_eq!(default, 1.0);
    assert!(gains(true, default).breakaway_pulsed);
    assert!(!gains(false, default).breakaway_pulsed);
    assert!(!gains(true, 2.0).breakaway_pulsed);
    assert!(gains(true, 2.0).breakaway_velocity_rad_s > 0.0);
    assert_eq!(gains(true, 0.0).breakaway_velocity_rad_s, 0.0);
}

/// The parameters the laws are built from are the ones a PARAM_SET rebuilds the law for
/// (`Applies::Law`): a gain the component took as live would change nothing.
#[test]
fn the_laws_parameters_are_the_ones_that_rebuild_the_law() {
    use crate::link::params::{Applies, PARAMS};
    let base = ParamValues::default();
    for (i, def) in PARAMS.iter().enumerate() {
        let mut p = base.clone();
        p.0[i] = if def.max != def.default {
            def.max
        } else {
            def.min
        };
        let read = [false, true]
            .iter()
            .any(|late| tuning(&p, *late) != tuning(&base, *late));
        assert_eq!(
            read,
            Applies::of(def.id) == Applies::Law,
            "{}: read by the laws: {read}, Applies {:?}",
            def.id,
            Applies::of(def.id)
        );
    }
}

/// A second taker of the same arm is refused, naming the arm and the holder; the lock is
/// free again once dropped; another arm is another lock. Serial (a symlink and its target
/// are one arm) and UDP (keyed by the arm's endpoint).
#[test]
fn a_second_taker_of_the_same_arm_is_refused_until_the_first_lets_go() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = std::env::temp_dir().join(format!("mavarm-lock-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let udp = Config::load(&root.join("config/sitl-udp.toml")).expect("sitl-udp.toml");
    let first = lock_arm(&udp, Some(&dir)).expect("the first takes the arm");
    let err = lock_arm(&udp, Some(&dir)).expect_err("the second is refused");
    let msg = err.to_string();
    assert!(msg.contains("udp://127.0.0.1:6789"), "{msg}");
    assert!(
        msg.contains(&format!("process {}", std::process::id())),
        "{msg}"
    );
    let mut other = udp.clone();
    other.bus.address = Some("127.0.0.1:6790".into());
    let _other = lock_arm(&other, Some(&dir)).expect("another arm, another lock");
    drop(first);
    let _again = lock_arm(&udp, Some(&dir)).expect("free once the first let go");

    let mut serial = Config::load(&root.join("config/sitl.toml")).expect("sitl.toml");
    let dev = dir.join("ttyFAKE");
    std::fs::write(&dev, b"").unwrap();
    let link = dir.join("arm-link");
    std::os::unix::fs::symlink(&dev, &link).unwrap();
    serial.bus.port = dev.display().to_string();
    let _held = lock_arm(&serial, Some(&dir)).expect("the serial arm");
    serial.bus.port = link.display().to_string();
    let err = lock_arm(&serial, Some(&dir)).expect_err("the same device by its symlink");
    assert!(err.to_string().contains("is in use by process"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
