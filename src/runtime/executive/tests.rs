//! The executive driven cycle by cycle on the Bravo 7 model, the arm following its
//! reference exactly unless a test says otherwise.

use super::contact::APPROACH_LEASH_M;
use super::*;
use crate::config::{to_model, ArmFile};
use crate::control::limiter::flags as limit_flags;
use crate::task::{ControlMode, GripConfig, GripTelemetry, JawAction, JawReading, ToolFrame};
use std::path::Path;

/// The Bravo 7's executive, with every report collected; the arm follows the reference
/// exactly (measured = the last setpoint) unless a test says otherwise.
struct Rig {
    misses: u64,
    exec: Executive,
    reports: Vec<Report>,
    order: Order,
    t: f64,
    q: JointVec,
    force: Option<Vector3<f64>>,
    cycle_fault: Option<u32>,
    vehicle: VehicleMotion,
    vehicle_age: Option<f64>,
    follow: bool,
    qd: JointVec,
    flags: [u8; MAX_JOINTS],
    guard: Option<GuardReading>,
    /// The jaws as read, and where they stall closing (an object's width, or closed).
    jaw: JawReading,
    jaw_stop_m: f64,
}

fn rig(law: ControllerKind) -> Rig {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let arm = ArmFile::load(&root.join("config/arms/bravo7.toml")).unwrap();
    let params = to_model::model_params(&arm, 1025.0).unwrap();
    let model = Model::new(&params).unwrap();
    let n = model.dof();
    let mut limits = [JointLimits::default(); MAX_JOINTS];
    for l in limits.iter_mut().take(n) {
        *l = JointLimits::default().with_position(-0.2, 6.2);
    }
    let cfg = ExecConfig {
        limits,
        jaw_range_m: Some((0.0, 0.01)),
        grip: Some(GripConfig::new(0.0, 0.01, 0.5, 1.0, 0.003)),
        stow_q: None,
        t_body_base: Isometry3::identity(),
        force_max_n: 50.0,
        joint_speed_rad_s: 0.4,
        tool_speed_m_s: 0.1,
        orientation: true,
        overrun_hold_fraction: 0.5,
        safe_mode_holds: false,
    };
    let q = JointVec::from_slice(&[std::f64::consts::PI, 2.4, 1.0, 0.0, 2.6, 0.0]).unwrap();
    Rig {
        exec: Executive::new(model, cfg, law),
        reports: Vec::new(),
        order: Order {
            active: false,
            setpoint: Setpoint::hold(q),
            jaw: JointCommand::None,
            vehicle: VehicleMotion::default(),
        },
        t: 0.0,
        q,
        force: None,
        cycle_fault: None,
        vehicle: VehicleMotion::default(),
        vehicle_age: None,
        follow: true,
        misses: 0,
        qd: JointVec::zeros(6),
        flags: [0; MAX_JOINTS],
        guard: None,
        jaw: JawReading {
            position_m: 0.01,
            velocity_m_s: 0.0,
            current_a: 0.0,
        },
        jaw_stop_m: 0.0,
    }
}

/// A rig past its first cycle, enabled and holding.
fn enabled(law: ControllerKind) -> Rig {
    let mut r = rig(law);
    r.step(0.01);
    r.ask(1, Intent::Enable(true));
    r.step(0.01);
    r
}

impl Rig {
    fn step(&mut self, dt: f64) {
        self.t += dt;
        self.move_jaws(dt);
        let zeros = JointVec::zeros(self.q.len());
        let obs = Observed {
            t_s: self.t,
            fresh: true,
            q: &self.q,
            qd: &self.qd,
            current_a: &zeros,
            torque_nm: &zeros,
            torque_setpoint_nm: None,
            limit_flags: &self.flags,
            cycle_fault: self.cycle_fault,
            force_estimate_n: self.force,
            guard: self.guard,
            force_source: self.force.map(|_| ForceSource::Observer),
            period_s: dt,
            deadline_misses: self.misses,
            compute_s: 1e-5,
            jaw: Some(self.jaw),
        };
        let reports = &mut self.reports;
        self.exec.update(
            &obs,
            &self.vehicle,
            self.vehicle_age,
            &mut self.order,
            &mut |r| reports.push(r),
        );
        if self.follow && self.order.active {
            self.q = self.order.setpoint.q;
        }
    }
    /// The jaws at 20 mm/s toward a position target, or closing under a squeezing current
    /// until they stall at `jaw_stop_m`.
    fn move_jaws(&mut self, dt: f64) {
        let x = self.jaw.position_m;
        let (dx, i) = match self.order.jaw {
            JointCommand::Position(p) => ((p - x).clamp(-0.02 * dt, 0.02 * dt), 0.0),
            JointCommand::Current(i) if i < 0.0 => {
                ((self.jaw_stop_m - x).clamp(-0.02 * dt, 0.0), i)
            }
            _ => (0.0, 0.0),
        };
        self.jaw = JawReading {
            position_m: x + dx,
            velocity_m_s: dx / dt,
            current_a: i,
        };
    }
    fn run(&mut self, seconds: f64) {
        for _ in 0..(seconds / 0.01).round() as usize {
            self.step(0.01);
        }
    }
    fn ask(&mut self, ticket: u64, intent: Intent) {
        let reports = &mut self.reports;
        let vehicle = self.vehicle;
        self.exec.on_request(
            Request {
                ticket,
                intent,
                received: None,
            },
            self.t,
            &vehicle,
            &mut |r| reports.push(r),
        );
    }
    fn last(&self, ticket: u64) -> Option<&Progress> {
        self.reports
            .iter()
            .rev()
            .find(|r| r.ticket == ticket)
            .map(|r| &r.progress)
    }
    /// The last note of request `ticket`.
    fn note(&self, ticket: u64) -> Option<&str> {
        self.reports.iter().rev().find_map(|r| match &r.progress {
            Progress::Note(n) if r.ticket == ticket => Some(n.as_str()),
            _ => None,
        })
    }
}

#[test]
fn starts_in_standby_enables_to_hold_where_the_arm_is() {
    let mut r = rig(ControllerKind::JointPd);
    assert_eq!(r.exec.state(), OperatingState::Init);
    r.ask(1, Intent::Enable(true));
    assert!(
        matches!(r.last(1), Some(Progress::Denied(_))),
        "refused while starting"
    );
    r.step(0.01);
    assert_eq!(r.exec.state(), OperatingState::Standby);
    assert!(!r.order.active);
    r.ask(2, Intent::Enable(true));
    r.step(0.01);
    assert_eq!(r.exec.state(), OperatingState::Hold);
    assert!(r.order.active);
    assert_eq!(r.order.setpoint.q, r.q);
    assert!(r.order.setpoint.tool.is_some_and(|t| t.rotation.is_some()));
    assert_eq!(r.exec.telemetry().state, OperatingState::Hold);
}

#[test]
fn a_joint_move_reports_progress_and_ends_at_its_goal_in_hold() {
    let mut r = enabled(ControllerKind::JointPd);
    let mut positions = [None; 6];
    positions[1] = Some(2.0);
    r.ask(
        7,
        Intent::MoveJoints {
            positions,
            duration_s: Some(2.0),
        },
    );
    assert_eq!(r.last(7), Some(&Progress::InProgress(0)));
    r.run(1.0);
    assert_eq!(r.exec.state(), OperatingState::Active);
    assert!(matches!(r.last(7), Some(Progress::InProgress(p)) if (30..=70).contains(p)));
    // halfway along a minimum-jerk path, joint 2 is halfway
    assert!(
        (r.order.setpoint.q[1] - 2.2).abs() < 0.02,
        "{:?}",
        r.order.setpoint.q
    );
    r.run(1.2);
    assert_eq!(r.last(7), Some(&Progress::Done));
    assert_eq!(r.exec.state(), OperatingState::Hold);
    assert!((r.order.setpoint.q[1] - 2.0).abs() < 1e-9);
    assert!(
        (r.order.setpoint.q[2] - 1.0).abs() < 1e-9,
        "the other joints stay"
    );
}

#[test]
fn a_move_the_arm_cannot_follow_fails_with_the_error_and_holds() {
    let mut r = enabled(ControllerKind::JointPd);
    r.follow = false; // the arm is stuck
    let mut positions = [None; 6];
    positions[2] = Some(1.5);
    r.ask(
        2,
        Intent::MoveJoints {
            positions,
            duration_s: Some(3.0),
        },
    );
    r.run(9.0);
    match r.last(2) {
        Some(Progress::Failed(why)) => assert!(why.contains("did not reach"), "{why}"),
        other => panic!("{other:?}"),
    }
    assert_eq!(r.exec.state(), OperatingState::Hold);
}

#[test]
fn targets_outside_the_limits_are_denied_and_change_nothing() {
    let mut r = enabled(ControllerKind::JointPd);
    let q_before = r.order.setpoint.q;
    let mut positions = [None; 6];
    positions[0] = Some(7.0);
    r.ask(
        3,
        Intent::MoveJoints {
            positions,
            duration_s: None,
        },
    );
    match r.last(3) {
        Some(Progress::Denied(why)) => assert!(why.contains("joint 1"), "{why}"),
        other => panic!("{other:?}"),
    }
    r.step(0.01);
    assert_eq!(r.order.setpoint.q, q_before);
    assert_eq!(r.exec.state(), OperatingState::Hold);
    // and a stow without a configured posture
    r.ask(4, Intent::Stow { duration_s: None });
    assert!(matches!(r.last(4), Some(Progress::Denied(w)) if w.contains("stow_rad")));
}

#[test]
fn a_tool_move_solves_the_goal_and_the_tool_gets_there() {
    let mut r = enabled(ControllerKind::Smc);
    let p0 = r.order.setpoint.tool.unwrap().position_m;
    let goal = p0 + Vector3::new(0.05, 0.0, 0.02);
    r.ask(
        5,
        Intent::MoveTool {
            frame: ToolFrame::Base,
            position_m: goal,
            rpy_rad: None,
            duration_s: Some(2.0),
        },
    );
    assert_eq!(r.last(5), Some(&Progress::InProgress(0)));
    r.run(2.5);
    assert_eq!(r.last(5), Some(&Progress::Done));
    let tool = r.order.setpoint.tool.unwrap();
    assert!(
        (tool.position_m - goal).norm() < 1e-3,
        "{}",
        tool.position_m
    );
    // out of reach: denied with the distance
    r.ask(
        6,
        Intent::MoveTool {
            frame: ToolFrame::Base,
            position_m: Vector3::new(3.0, 0.0, 0.0),
            rpy_rad: None,
            duration_s: None,
        },
    );
    assert!(matches!(r.last(6), Some(Progress::Denied(w)) if w.contains("out of reach")));
    // a world-frame goal without the vehicle's position
    r.ask(
        7,
        Intent::MoveTool {
            frame: ToolFrame::WorldNed,
            position_m: goal,
            rpy_rad: None,
            duration_s: None,
        },
    );
    assert!(matches!(r.last(7), Some(Progress::Denied(w)) if w.contains("LOCAL_POSITION_NED")));
}

fn contact(force_n: f64) -> Intent {
    Intent::Contact {
        direction: Vector3::x(),
        force_n,
        approach_speed_m_s: 0.05,
        max_travel_m: 0.1,
    }
}

#[test]
fn contact_needs_a_law_with_a_force_estimate() {
    let mut r = enabled(ControllerKind::Ctpd);
    r.ask(2, contact(10.0));
    assert!(matches!(r.last(2), Some(Progress::Denied(w)) if w.contains("smc or impedance")));
    let mut r = enabled(ControllerKind::Smc);
    r.ask(3, contact(80.0));
    assert!(matches!(r.last(3), Some(Progress::Denied(w)) if w.contains("FORCE_MAX_N")));
}

#[test]
fn contact_approaches_then_pushes_with_the_force_target_and_reports_when_settled() {
    let mut r = enabled(ControllerKind::Smc);
    let p0 = r.order.setpoint.tool.unwrap().position_m;
    r.ask(2, contact(10.0));
    r.run(0.5);
    let p = r.order.setpoint.tool.unwrap().position_m;
    // 0.5 s at 0.05 m/s along +x
    assert!(((p - p0).x - 0.025).abs() < 2e-3, "{}", p - p0);
    assert!((p - p0).yz().norm() < 1e-3);
    assert!(
        r.order.setpoint.force.is_none(),
        "no force target before contact"
    );
    assert!(
        !r.order.setpoint.contact_expected,
        "the tool follows: the tare tracks"
    );
    // the wall: the environment pushes back along -x
    r.force = Some(Vector3::new(-10.0, 0.0, 0.0));
    r.run(0.1);
    assert!(
        r.order.setpoint.force.is_none(),
        "one noisy tenth of a second is no contact"
    );
    r.run(0.2);
    let f = r.order.setpoint.force.expect("a force target in contact");
    assert_eq!(f.force_n, 10.0);
    assert!((f.direction - Vector3::x()).norm() < 1e-12);
    // the pilot is told where it touched and that the estimate showed it
    let note = r.note(2).expect("a note at contact");
    assert!(note.starts_with("contact: touched after 2"), "{note}");
    assert!(
        note.ends_with("(10.0 N estimated); pushing 10.0 N"),
        "{note}"
    );
    assert!(!r.order.setpoint.contact_expected);
    assert_eq!(
        r.exec.telemetry().mode,
        ControlMode::TaskPositionForce as u8
    );
    r.run(0.7);
    assert_eq!(r.last(2), Some(&Progress::Done));
    assert_eq!(
        r.exec.state(),
        OperatingState::Active,
        "it keeps pushing until told to hold"
    );
    r.ask(3, Intent::Hold);
    r.step(0.01);
    assert!(r.order.setpoint.force.is_none());
    assert_eq!(r.exec.state(), OperatingState::Hold);
}

/// A push past twice the threshold is contact without the confirmation, once the tool
/// has slowed; one cycle of it while the tool still moves at the approach speed (a
/// sensorless estimate's transient as a joint breaks away), or at rest as the approach
/// sets off, is not.
#[test]
fn a_clear_hit_needs_no_confirmation_but_a_transient_in_free_motion_is_no_hit() {
    let mut r = enabled(ControllerKind::Smc);
    r.ask(2, contact(10.0));
    // at rest as the approach sets off
    r.force = Some(Vector3::new(-12.0, 0.0, 0.0));
    r.step(0.01);
    r.force = Some(Vector3::zeros());
    r.run(0.5);
    assert!(r.order.setpoint.force.is_none(), "a transient at the start");
    // moving on at the approach speed
    r.force = Some(Vector3::new(-12.0, 0.0, 0.0));
    r.step(0.01);
    r.force = Some(Vector3::zeros());
    r.run(0.1);
    assert!(
        r.order.setpoint.force.is_none(),
        "a transient is no contact"
    );
    // the tool stops (the reference waits while the push is above the threshold) and
    // the hit is taken within a tenth of a second, not the quarter of the confirmation
    r.force = Some(Vector3::new(-12.0, 0.0, 0.0));
    r.run(0.1);
    assert!(r.order.setpoint.force.is_some(), "a clear hit");
}

/// The tool stopped by a surface, the reference a lag ahead of it: once the estimate
/// shows the push, the reference waits where it is (not back at the tool, which let the
/// surface push the tool off before the contact was confirmed), and a push that then
/// hovers under the threshold (above half of it) still counts toward the confirmation.
#[test]
fn a_push_the_estimate_shows_stops_the_reference_where_it_is_and_is_confirmed() {
    let mut r = enabled(ControllerKind::Smc);
    r.ask(2, contact(10.0));
    r.run(0.3);
    let p_tool = r.order.setpoint.tool.unwrap().position_m;
    // stopped against the surface, whose push the estimate does not show yet
    r.follow = false;
    r.run(0.2);
    let p_ref = r.order.setpoint.tool.unwrap().position_m;
    let lead = (p_ref - p_tool).x;
    assert!((0.008..=APPROACH_LEASH_M).contains(&lead), "{lead}");
    // the threshold is 5 N
    r.force = Some(Vector3::new(-6.0, 0.0, 0.0));
    r.run(0.1);
    let p = r.order.setpoint.tool.unwrap().position_m;
    assert!((p - p_ref).norm() < 1e-9, "moved {}", p - p_ref);
    assert!(r.order.setpoint.force.is_none(), "not yet confirmed");
    r.force = Some(Vector3::new(-3.5, 0.0, 0.0));
    r.run(0.1);
    assert!(r.order.setpoint.force.is_none(), "not yet confirmed");
    let p = r.order.setpoint.tool.unwrap().position_m;
    assert!((p - p_ref).norm() < 1e-9, "moved {}", p - p_ref);
    r.run(0.1);
    let f = r
        .order
        .setpoint
        .force
        .expect("confirmed 0.25 s after the push showed");
    assert_eq!(f.force_n, 10.0);
    // under half the threshold the evidence is gone: the confirmation starts afresh
    let mut r = enabled(ControllerKind::Smc);
    r.ask(2, contact(10.0));
    r.run(0.3);
    r.force = Some(Vector3::new(-6.0, 0.0, 0.0));
    r.run(0.15);
    r.force = Some(Vector3::new(-2.0, 0.0, 0.0));
    r.step(0.01);
    r.force = Some(Vector3::new(-6.0, 0.0, 0.0));
    r.run(0.15);
    assert!(r.order.setpoint.force.is_none(), "the evidence was lost");
    r.run(0.15);
    assert!(r.order.setpoint.force.is_some());
}

/// Once the approach has been held back (here by a push the estimate showed, too short
/// to confirm), the tare stays kept until the tool has moved on a leash past where it
/// was held: a tool that bounces on a surface as the vehicle rolls keeps the force it
/// presses with in the estimate, instead of the tare taking it in between the bounces.
#[test]
fn a_held_back_approach_keeps_the_tare_until_the_tool_moves_on_a_leash() {
    let mut r = enabled(ControllerKind::Smc);
    let p0 = r.order.setpoint.tool.unwrap().position_m;
    r.ask(2, contact(10.0));
    r.run(0.3);
    assert!(!r.order.setpoint.contact_expected, "moving freely");
    r.force = Some(Vector3::new(-6.0, 0.0, 0.0));
    r.run(0.1);
    assert!(r.order.setpoint.contact_expected, "held back");
    let held = (r.order.setpoint.tool.unwrap().position_m - p0).x;
    r.force = Some(Vector3::zeros());
    let mut released = None;
    for _ in 0..100 {
        r.step(0.01);
        let along = (r.order.setpoint.tool.unwrap().position_m - p0).x;
        if !r.order.setpoint.contact_expected {
            released = Some(along - held);
            break;
        }
    }
    assert!(r.order.setpoint.force.is_none(), "no contact");
    let past = released.expect("released once the tool moved on");
    assert!(
        (APPROACH_LEASH_M..APPROACH_LEASH_M + 0.002).contains(&past),
        "released {past} m past where it was held"
    );
}

#[test]
fn a_contact_task_stays_put_in_the_world_while_the_vehicle_moves() {
    let mut r = enabled(ControllerKind::Smc);
    r.vehicle.position_ned = Some(Vector3::new(0.0, 0.0, 5.0));
    r.vehicle.attitude_stamp = Some(std::time::Instant::now());
    r.step(0.01);
    let p0 = r.order.setpoint.tool.unwrap().position_m;
    r.ask(2, contact(10.0));
    r.run(0.2); // 10 mm along base x, the vehicle still
    let p1 = r.order.setpoint.tool.unwrap().position_m;
    // the vehicle surges 30 mm forward (north, its body = the base frame here): the
    // reference moves 30 mm back in the base frame, the approach goes on in the world
    r.vehicle.position_ned = Some(Vector3::new(0.03, 0.0, 5.0));
    r.run(0.2);
    let p2 = r.order.setpoint.tool.unwrap().position_m;
    assert!(((p1 - p0).x - 0.01).abs() < 1.5e-3, "{}", p1 - p0);
    assert!(((p2 - p1).x - (0.01 - 0.03)).abs() < 1.5e-3, "{}", p2 - p1);
    // in contact, the touch point is held in the world too
    r.force = Some(Vector3::new(-10.0, 0.0, 0.0));
    r.run(0.3);
    assert!(r.order.setpoint.force.is_some());
    let held = r.order.setpoint.tool.unwrap().position_m;
    r.vehicle.position_ned = Some(Vector3::new(0.05, 0.0, 5.0));
    r.run(0.05);
    let moved = r.order.setpoint.tool.unwrap().position_m;
    assert!(((moved - held).x + 0.02).abs() < 1e-3, "{}", moved - held);
}

/// The law is told the surface is fixed to the earth (so that smc's contact spring may add
/// the vehicle's motion to the tool's) only for a task held in the world and while the
/// vehicle's velocity is known and fresh; a contact task begun without the vehicle's
/// position is held in the base frame and says nothing of the surface.
#[test]
fn the_surface_is_taken_as_fixed_to_the_earth_only_for_a_world_task_with_the_velocity() {
    let surface = |position: bool, velocity: bool, age: f64| {
        let mut r = enabled(ControllerKind::Smc);
        if position {
            r.vehicle.position_ned = Some(Vector3::new(0.0, 0.0, 5.0));
        }
        if velocity {
            r.vehicle.velocity_ned = Some(Vector3::new(0.1, 0.0, 0.0));
        }
        r.vehicle.attitude_stamp = Some(std::time::Instant::now());
        r.step(0.01);
        r.ask(2, contact(10.0));
        r.run(0.2);
        r.force = Some(Vector3::new(-10.0, 0.0, 0.0));
        r.run(0.3);
        r.vehicle_age = Some(age);
        r.step(0.01);
        r.order.setpoint.force.expect("in contact").surface
    };
    assert_eq!(surface(true, true, 0.1), SurfaceFrame::Earth);
    assert_eq!(
        surface(true, false, 0.1),
        SurfaceFrame::Unknown,
        "no velocity"
    );
    assert_eq!(surface(true, true, 1.0), SurfaceFrame::Unknown, "stale");
    assert_eq!(
        surface(false, true, 0.1),
        SurfaceFrame::Unknown,
        "a base-frame task"
    );
}

/// A tool that does not follow its approach (against a surface whose push the estimate
/// does not show): the reference stays within the leash of the tool instead of running on
/// into the surface, the tare is kept, and a tool held back at the end of the leash for
/// CONTACT_STALL_S is in contact.
#[test]
fn an_approach_held_back_keeps_its_reference_on_a_leash_and_stops_in_contact() {
    let mut r = enabled(ControllerKind::Smc);
    let p0 = r.order.setpoint.tool.unwrap().position_m;
    r.follow = false;
    r.ask(2, contact(10.0));
    // 18 mm (0.9 of the leash) at 0.05 m/s: 0.36 s; then the stall's 0.75 s
    r.run(1.0);
    let p = r.order.setpoint.tool.unwrap().position_m;
    // 1 s at 0.05 m/s would be 50 mm
    assert!(((p - p0).x - APPROACH_LEASH_M).abs() < 1e-3, "{}", p - p0);
    assert_eq!(r.last(2), Some(&Progress::InProgress(10)));
    assert!(
        r.order.setpoint.contact_expected,
        "held back: the tare kept"
    );
    assert!(r.order.setpoint.force.is_none());
    r.run(0.2);
    let f = r.order.setpoint.force.expect("in contact by the stall");
    assert_eq!(f.force_n, 10.0);
    let note = r.note(2).expect("a note at contact");
    assert!(
        note.contains("(the tool stopped, 0.0 N estimated, under the 5.0 N threshold)"),
        "{note}"
    );
    assert!(!r.order.setpoint.contact_expected);
    // held where the tool stopped, not at the end of the leash
    let p = r.order.setpoint.tool.unwrap().position_m;
    assert!((p - p0).norm() < 1e-3, "{}", p - p0);
}

#[test]
fn no_contact_within_the_travel_fails_and_holds() {
    let mut r = enabled(ControllerKind::Impedance);
    r.ask(2, contact(10.0));
    r.run(4.0);
    assert!(
        matches!(r.last(2), Some(Progress::Failed(w)) if w.contains("no contact within 100 mm"))
    );
    assert_eq!(r.exec.state(), OperatingState::Hold);
}

#[test]
fn a_force_above_the_limit_backs_off_to_where_the_approach_began() {
    let mut r = enabled(ControllerKind::Smc);
    let q_start = r.order.setpoint.q;
    r.ask(2, contact(10.0));
    r.run(0.5);
    r.force = Some(Vector3::new(-80.0, 0.0, 0.0));
    r.run(0.05);
    assert!(matches!(r.last(2), Some(Progress::Failed(w)) if w.contains("above the limit")));
    assert!(r.exec.telemetry().fault_flags & fault_bits::FORCE_LIMIT != 0);
    assert!(r.order.setpoint.force.is_none());
    r.force = Some(Vector3::zeros());
    // the flag shows for as long as the back-off lasts, the force gone or not
    r.run(0.1);
    assert_eq!(r.exec.state(), OperatingState::Active, "backing off");
    assert!(r.exec.telemetry().fault_flags & fault_bits::FORCE_LIMIT != 0);
    r.run(1.9);
    assert!((r.order.setpoint.q.max_abs() - q_start.max_abs()).abs() < 1e-9);
    for k in 0..6 {
        assert!((r.order.setpoint.q[k] - q_start[k]).abs() < 1e-9);
    }
    assert_eq!(r.exec.state(), OperatingState::Hold);
    assert_eq!(r.exec.telemetry().fault_flags & fault_bits::FORCE_LIMIT, 0);
}

#[test]
fn a_force_above_the_limit_again_while_backing_off_keeps_backing_off() {
    let mut r = enabled(ControllerKind::Smc);
    let q_start = r.order.setpoint.q;
    r.ask(2, contact(10.0));
    r.run(0.5);
    r.force = Some(Vector3::new(-80.0, 0.0, 0.0));
    r.run(0.05);
    assert!(matches!(r.last(2), Some(Progress::Failed(w)) if w.contains("above the limit")));
    // the estimate dips under the limit, then crosses it again on the way back
    r.force = Some(Vector3::zeros());
    r.run(0.2);
    r.force = Some(Vector3::new(-80.0, 0.0, 0.0));
    r.run(0.1);
    assert!(r.exec.telemetry().fault_flags & fault_bits::FORCE_LIMIT != 0);
    assert_eq!(r.exec.state(), OperatingState::Active, "still backing off");
    r.force = Some(Vector3::zeros());
    r.run(2.0);
    for k in 0..6 {
        assert!(
            (r.order.setpoint.q[k] - q_start[k]).abs() < 1e-9,
            "joint {k}"
        );
    }
    assert_eq!(r.exec.state(), OperatingState::Hold);
}

#[test]
fn streamed_setpoints_move_the_tool_at_a_capped_speed_and_stop_when_they_stop() {
    let mut r = enabled(ControllerKind::Smc);
    let p0 = r.order.setpoint.tool.unwrap().position_m;
    let target = p0 + Vector3::new(0.0, 0.0, 0.2);
    for _ in 0..30 {
        r.ask(
            0,
            Intent::ToolSetpoint {
                frame: 0,
                position_m: Some(target),
                q_frame_tool: None,
                velocity_m_s: None,
                angular_velocity_rad_s: None,
                force_normal_n: None,
            },
        );
        r.step(0.01);
    }
    let p = r.order.setpoint.tool.unwrap().position_m;
    // 0.3 s at 0.1 m/s, not the 0.2 m jump
    assert!(((p - p0).z - 0.03).abs() < 2e-3, "{}", p - p0);
    assert_eq!(r.exec.state(), OperatingState::Active);
    r.run(0.6);
    assert_eq!(r.exec.state(), OperatingState::Hold);
    // a stream that ends is a hold, said at info severity, not a fault
    assert_eq!(r.exec.telemetry().fault_flags, 0);
    assert!(r.reports.iter().any(|x| x.ticket == 0
        && matches!(&x.progress, Progress::Note(t) if t.contains("streamed setpoints ended"))));
}

/// Two streams interleaved, one target in reach and one 2 m away: the operator is told the
/// far one is out of reach once, not at every message that alternates between them.
#[test]
fn a_stream_out_of_reach_is_said_once_even_interleaved_with_one_in_reach() {
    let mut r = enabled(ControllerKind::Smc);
    let p0 = r.order.setpoint.tool.unwrap().position_m;
    let near = p0 + Vector3::new(0.0, 0.0, 0.01);
    let far = Vector3::new(2.0, 0.0, 0.0);
    for k in 0..100 {
        r.ask(
            0,
            Intent::ToolSetpoint {
                frame: 0,
                position_m: Some(if k % 2 == 0 { near } else { far }),
                q_frame_tool: None,
                velocity_m_s: None,
                angular_velocity_rad_s: None,
                force_normal_n: None,
            },
        );
        r.step(0.01);
    }
    let told = r
        .reports
        .iter()
        .filter(|x| matches!(&x.progress, Progress::Failed(t) if t.contains("out of reach")))
        .count();
    assert_eq!(told, 1);
}

/// Setpoints on a straight path at 20 mm/s, sent every 20 ms but arriving 0 or 5 ms late
/// in turn (as over a loaded link): the tool reference's velocity is the stream's in every
/// cycle, where the change of the reference over a cycle jumps by 20 mm/s at each arrival,
/// and the joints' reference velocity moves the tool at it (within the solve's damping).
/// For a world point while the vehicle heaves at 0.1 m/s, it is the heave's, reversed.
#[test]
fn streamed_setpoints_give_the_stream_s_velocity_whatever_their_arrival_jitter() {
    let mut r = enabled(ControllerKind::Smc);
    let p0 = r.order.setpoint.tool.unwrap().position_m;
    let v = Vector3::new(0.02, 0.0, 0.0);
    let setpoint = |p: Vector3<f64>, frame: u8, v: Vector3<f64>| Intent::ToolSetpoint {
        frame,
        position_m: Some(p),
        q_frame_tool: None,
        velocity_m_s: Some(v),
        angular_velocity_rad_s: None,
        force_normal_n: None,
    };
    let (dt, t0) = (0.005, r.t);
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let arm = ArmFile::load(&root.join("config/arms/bravo7.toml")).unwrap();
    let model = Model::new(&to_model::model_params(&arm, 1025.0).unwrap()).unwrap();
    let (mut ws, mut jac) = (model.workspace(), Jacobian::zeros());
    let (mut worst, mut worst_joints): (f64, f64) = (0.0, 0.0);
    for k in 0..120 {
        // sent at 20 ms steps, every other one a cycle late
        if k % 4 == (k / 4) % 2 {
            let sent = t0 + 0.02 * (k / 4) as f64;
            r.ask(0, setpoint(p0 + v * (sent - t0), 0, v));
        }
        r.step(dt);
        if k >= 8 {
            let sp = r.order.setpoint;
            worst = worst.max((sp.tool.unwrap().velocity_m_s - v).norm());
            // the joints' reference velocity moves the tool at the stream's velocity too
            model.tool_jacobian(&sp.q, &mut ws, &mut jac).unwrap();
            let mut twist = [0.0; 6];
            for (row, t) in twist.iter_mut().enumerate() {
                *t = (0..6).map(|j| jac[(row, j)] * sp.qd[j]).sum();
            }
            let lin = Vector3::new(twist[0], twist[1], twist[2]);
            let ang = Vector3::new(twist[3], twist[4], twist[5]);
            worst_joints = worst_joints.max((lin - v).norm() + ang.norm() * 0.1);
        }
    }
    assert!(
        worst < 1e-9,
        "the reference's velocity strays {worst} m/s from the stream's"
    );
    assert!(
        worst_joints < 0.1 * v.norm(),
        "the joints' reference velocity moves the tool {worst_joints} m/s off the stream"
    );
    let p = r.order.setpoint.tool.unwrap().position_m;
    assert!(((p - p0).x - 0.02 * 0.6).abs() < 1.5e-4, "{}", p - p0);
    // a world point, the vehicle heaving down at 0.1 m/s (base = body = NED axes here)
    let mut w = enabled(ControllerKind::Smc);
    let p0 = w.order.setpoint.tool.unwrap().position_m;
    let heave = Vector3::new(0.0, 0.0, 0.1);
    w.vehicle = VehicleMotion {
        position_ned: Some(Vector3::new(0.0, 0.0, 5.0)),
        velocity_ned: Some(heave),
        attitude_stamp: Some(std::time::Instant::now()),
        ..VehicleMotion::default()
    };
    w.vehicle_age = Some(0.0);
    let world = p0 + Vector3::new(0.0, 0.0, 5.0);
    for k in 0..20 {
        w.vehicle.position_ned = Some(Vector3::new(0.0, 0.0, 5.0) + heave * (k as f64 * dt));
        w.ask(0, setpoint(world, 2, Vector3::zeros()));
        w.step(dt);
    }
    let tool = w.order.setpoint.tool.unwrap();
    assert!(
        (tool.velocity_m_s + heave).norm() < 1e-9,
        "{}",
        tool.velocity_m_s
    );
}

#[test]
fn streamed_joint_setpoints_walk_at_the_joint_speed_and_hold_after_their_timeout() {
    let mut r = enabled(ControllerKind::JointPd);
    let q0 = r.order.setpoint.q;
    let mut positions = [None; MAX_JOINTS];
    positions[1] = Some(q0[1] + 0.5);
    let js = Intent::JointSetpoint {
        positions,
        velocities: [0.0; MAX_JOINTS],
        timeout_s: 0.2,
    };
    for _ in 0..50 {
        r.ask(0, js.clone());
        r.step(0.01);
    }
    let q = r.order.setpoint.q;
    // 0.5 s at 0.4 rad/s: 0.2 rad of the 0.5, the others kept
    assert!(((q[1] - q0[1]) - 0.2).abs() < 0.011, "{:?}", q[1] - q0[1]);
    assert!((r.order.setpoint.qd[1] - 0.4).abs() < 1e-9);
    assert_eq!(q[0], q0[0]);
    assert_eq!(r.exec.state(), OperatingState::Active);
    // a target outside a joint's limits refuses the setpoint, the stream goes on
    let mut bad = [None; MAX_JOINTS];
    bad[2] = Some(7.0);
    r.ask(
        9,
        Intent::JointSetpoint {
            positions: bad,
            velocities: [0.0; MAX_JOINTS],
            timeout_s: 0.2,
        },
    );
    assert!(
        matches!(r.last(9), Some(Progress::Denied(_))),
        "{:?}",
        r.last(9)
    );
    // silent for more than its 0.2 s: hold, and say why
    r.run(0.1);
    assert_eq!(r.exec.state(), OperatingState::Active);
    r.run(0.15);
    assert_eq!(r.exec.state(), OperatingState::Hold);
    assert_eq!(r.exec.telemetry().fault_flags, 0);
    assert!(r.reports.iter().any(|x| x.ticket == 0
        && matches!(&x.progress, Progress::Note(t) if t.contains("joint setpoints ended"))));
}

#[test]
fn a_world_frame_stream_stays_put_in_the_world_while_the_vehicle_moves() {
    let mut r = enabled(ControllerKind::Smc);
    r.vehicle = VehicleMotion {
        position_ned: Some(Vector3::new(0.0, 0.0, 5.0)),
        velocity_ned: Some(Vector3::zeros()),
        attitude_stamp: Some(std::time::Instant::now()),
        ..VehicleMotion::default()
    };
    r.vehicle_age = Some(0.0);
    let p0 = r.order.setpoint.tool.unwrap().position_m;
    // the tool where it is, in the world (base = body = NED axes here, vehicle at 5 m)
    let world = p0 + Vector3::new(0.0, 0.0, 5.0);
    let stream = |r: &mut Rig| {
        r.ask(
            0,
            Intent::ToolSetpoint {
                frame: 2,
                position_m: Some(world),
                q_frame_tool: None,
                velocity_m_s: None,
                angular_velocity_rad_s: None,
                force_normal_n: None,
            },
        )
    };
    stream(&mut r);
    r.step(0.01);
    let p = r.order.setpoint.tool.unwrap().position_m;
    assert!((p - p0).norm() < 1e-6, "{}", p - p0);
    // the vehicle heaves 0.3 m down within 0.1 s: faster than the 0.1 m/s cap on the
    // operator's motion, and the reference follows it at once, so that the tool stays
    // where it was in the world
    for k in 1..=10 {
        r.vehicle.position_ned = Some(Vector3::new(0.0, 0.0, 5.0 + 0.03 * k as f64));
        stream(&mut r);
        r.step(0.01);
    }
    let p = r.order.setpoint.tool.unwrap().position_m;
    assert!(
        (p - (p0 - Vector3::new(0.0, 0.0, 0.3))).norm() < 1e-6,
        "{}",
        p - p0
    );
    assert_eq!(r.exec.state(), OperatingState::Active);
    // a base-frame stream at the same numbers is not compensated
    let mut b = enabled(ControllerKind::Smc);
    b.vehicle = r.vehicle;
    b.ask(
        0,
        Intent::ToolSetpoint {
            frame: 0,
            position_m: Some(p0),
            q_frame_tool: None,
            velocity_m_s: None,
            angular_velocity_rad_s: None,
            force_normal_n: None,
        },
    );
    b.step(0.01);
    let pb = b.order.setpoint.tool.unwrap().position_m;
    assert!((pb - p0).norm() < 1e-6, "{}", pb - p0);
}

#[test]
fn a_protective_stop_latches_until_cleared() {
    let mut r = enabled(ControllerKind::JointPd);
    r.ask(2, Intent::ProtectiveStop);
    r.step(0.01);
    assert_eq!(r.exec.state(), OperatingState::Fault);
    assert!(!r.order.active);
    assert!(r.exec.telemetry().fault_flags & fault_bits::ESTOP != 0);
    r.ask(3, Intent::Enable(true));
    assert!(matches!(r.last(3), Some(Progress::Denied(w)) if w.contains("clear faults")));
    r.ask(4, Intent::ClearFaults);
    assert_eq!(r.last(4), Some(&Progress::Done));
    r.step(0.01);
    assert_eq!(r.exec.state(), OperatingState::Standby);
    assert_eq!(r.exec.telemetry().fault_flags & fault_bits::ESTOP, 0);
}

#[test]
fn a_bus_fault_fails_the_move_and_the_arm_holds_where_it_is_once_back() {
    let mut r = enabled(ControllerKind::JointPd);
    let mut positions = [None; 6];
    positions[1] = Some(2.0);
    r.ask(
        2,
        Intent::MoveJoints {
            positions,
            duration_s: Some(2.0),
        },
    );
    r.run(0.5);
    r.cycle_fault = Some(fault_bits::BUS_TIMEOUT);
    r.step(0.01);
    assert!(matches!(r.last(2), Some(Progress::Failed(w)) if w.contains("bus")));
    assert_eq!(r.exec.state(), OperatingState::Fault);
    r.ask(3, Intent::ClearFaults);
    assert!(matches!(r.last(3), Some(Progress::Denied(w)) if w.contains("still")));
    r.cycle_fault = None;
    r.q[1] = 2.3; // where the arm is now
    r.step(0.01);
    assert_eq!(r.exec.state(), OperatingState::Hold);
    assert!((r.order.setpoint.q[1] - 2.3).abs() < 1e-12);
}

#[test]
fn stale_vehicle_motion_fades_the_compensation_out() {
    let mut r = rig(ControllerKind::JointPd);
    r.vehicle.omega_body = Vector3::new(0.4, 0.0, 0.0);
    r.vehicle.specific_force_body = Some(Vector3::new(0.0, 0.0, -9.81));
    r.vehicle_age = Some(0.1);
    r.step(0.01);
    assert_eq!(r.order.vehicle.omega_body.x, 0.4);
    assert!(r.order.vehicle.specific_force_body.is_some());
    r.vehicle_age = Some(1.0);
    r.step(0.01);
    assert!((r.order.vehicle.omega_body.x - 0.2).abs() < 1e-9);
    assert!(r.order.vehicle.specific_force_body.is_none());
    assert!(r.exec.telemetry().fault_flags & fault_bits::VEHICLE_MOTION_STALE != 0);
    r.vehicle_age = Some(2.0);
    r.step(0.01);
    assert_eq!(r.order.vehicle.omega_body.x, 0.0);
}

#[test]
fn overruns_on_most_cycles_of_a_second_degrade_a_move_to_hold() {
    let mut r = enabled(ControllerKind::JointPd);
    let mut positions = [None; 6];
    positions[1] = Some(1.5);
    r.ask(
        2,
        Intent::MoveJoints {
            positions,
            duration_s: Some(5.0),
        },
    );
    // a third of the cycles late: tolerated
    for k in 0..150 {
        if k % 3 == 0 {
            r.misses += 1;
        }
        r.step(0.01);
    }
    assert_eq!(r.exec.state(), OperatingState::Active);
    // then three of every four (the cycle at a quarter of its rate)
    for _ in 0..120 {
        r.misses += 3;
        r.step(0.01);
    }
    assert!(matches!(r.last(2), Some(Progress::Failed(w)) if w.contains("deadlines missed")));
    assert_eq!(r.exec.state(), OperatingState::Hold);
    assert!(r.exec.telemetry().fault_flags & fault_bits::DEADLINE != 0);
}

#[test]
fn jaws_go_to_the_ends_of_their_travel_or_hold_where_they_are() {
    let mut r = rig(ControllerKind::JointPd);
    r.step(0.01);
    r.ask(1, Intent::Enable(true));
    r.ask(2, Intent::Jaws(JawAction::Open));
    r.step(0.01);
    assert_eq!(r.order.jaw, JointCommand::Position(0.01));
    r.ask(3, Intent::Jaws(JawAction::Close));
    r.step(0.01);
    // squeezing with the grip current
    assert_eq!(r.order.jaw, JointCommand::Current(-0.5));
    r.ask(4, Intent::Jaws(JawAction::Hold));
    r.step(0.01);
    assert_eq!(r.order.jaw, JointCommand::Velocity(0.0));
    // and the hold stays until the next jaw command
    r.run(0.5);
    assert_eq!(r.order.jaw, JointCommand::Velocity(0.0));
}

#[test]
fn a_grab_on_an_object_is_told_with_its_width_and_its_loss_holds_the_arm() {
    let mut r = enabled(ControllerKind::JointPd);
    r.exec.set_grip(0.3, GripLossAction::Hold);
    r.jaw_stop_m = 0.004;
    r.ask(2, Intent::Jaws(JawAction::Close));
    r.step(0.01);
    assert_eq!(r.order.jaw, JointCommand::Current(-0.3));
    r.run(1.0);
    let grasp = r.note(0).expect("a grasp note");
    assert!(grasp.contains("4.0 mm"), "{grasp}");
    assert!(r
        .exec
        .grasp_width_m()
        .is_some_and(|w| (w - 0.004).abs() < 1e-6));
    let g = r.exec.telemetry().grip;
    assert_eq!(g.flags, GripTelemetry::SQUEEZING | GripTelemetry::GRASPED);
    assert!(g.grasp_width_m.is_some_and(|w| (w - 0.004).abs() < 1e-6));
    assert!(g.opening_m.is_some_and(|o| (o - 0.004).abs() < 1e-6));
    // no loss yet, and the arm moves on
    assert!(!r
        .reports
        .iter()
        .any(|p| matches!(&p.progress, Progress::Failed(_))));
    r.ask(
        3,
        Intent::MoveJoints {
            positions: [Some(3.0), None, None, None, None, None],
            duration_s: Some(3.0),
        },
    );
    r.run(0.5);
    assert_eq!(r.exec.state(), OperatingState::Active);
    // the object slips out: the jaws close on, the warning, the move ends, the arm holds
    r.jaw_stop_m = 0.0;
    r.run(0.3);
    let lost: Vec<_> = r
        .reports
        .iter()
        .filter(|p| p.ticket == 0 && matches!(&p.progress, Progress::Failed(_)))
        .collect();
    assert_eq!(lost.len(), 1, "{lost:?}");
    assert!(
        matches!(&lost[0].progress, Progress::Failed(w) if w.contains("grasp lost") && w.contains("4.0 mm") && w.contains("holding")),
        "{lost:?}"
    );
    assert!(matches!(r.last(3), Some(Progress::Failed(w)) if w.contains("grasp was lost")));
    assert_eq!(r.exec.state(), OperatingState::Hold);
    assert_eq!(r.exec.grasp_width_m(), None);
    let g = r.exec.telemetry().grip;
    assert_eq!(
        g.flags & (GripTelemetry::LOST | GripTelemetry::GRASPED),
        GripTelemetry::LOST
    );
    assert_eq!(g.grasp_width_m, None);
}

#[test]
fn open_wait_close_reports_its_progress_and_ends_on_the_grasp() {
    let mut r = enabled(ControllerKind::JointPd);
    r.jaw = JawReading {
        position_m: 0.0,
        velocity_m_s: 0.0,
        current_a: 0.0,
    };
    r.jaw_stop_m = 0.006;
    let wait = Intent::Jaws(JawAction::OpenWaitClose { wait_ms: 300 });
    assert!(wait.is_long());
    r.ask(2, wait);
    r.run(0.2);
    assert_eq!(r.last(2), Some(&Progress::InProgress(0)));
    assert_eq!(r.order.jaw, JointCommand::Position(0.01));
    r.run(2.0);
    let news: Vec<_> = r
        .reports
        .iter()
        .filter(|p| p.ticket == 2)
        .map(|p| p.progress.clone())
        .collect();
    assert_eq!(
        news,
        vec![
            Progress::InProgress(0),
            Progress::InProgress(33),
            Progress::InProgress(67),
            Progress::Done
        ]
    );
    assert!(r
        .exec
        .grasp_width_m()
        .is_some_and(|w| (w - 0.006).abs() < 1e-6));
    // a sequence a new action interrupts fails
    r.ask(3, Intent::Jaws(JawAction::OpenWaitClose { wait_ms: 5000 }));
    r.run(0.1);
    r.ask(4, Intent::Jaws(JawAction::Open));
    assert!(matches!(r.last(3), Some(Progress::Failed(_))));
}

#[test]
fn an_over_speed_joint_move_is_stretched_to_the_joint_speed_and_said_so() {
    let mut r = enabled(ControllerKind::JointPd);
    let mut positions = [None; 6];
    positions[0] = Some(std::f64::consts::PI + 2.86);
    r.ask(
        3,
        Intent::MoveJoints {
            positions,
            duration_s: Some(1.0),
        },
    );
    assert!(r
        .reports
        .iter()
        .any(|x| x.ticket == 3
            && matches!(&x.progress, Progress::Note(t) if t.contains("1.0 s asked"))));
    let mut fastest = 0.0f64;
    for _ in 0..1500 {
        r.step(0.01);
        for k in 0..6 {
            fastest = fastest.max(r.order.setpoint.qd[k].abs());
        }
    }
    assert!(fastest <= 0.4 + 1e-6, "{fastest}");
    assert_eq!(r.last(3), Some(&Progress::Done));
}

#[test]
fn clearing_faults_with_none_latched_changes_nothing() {
    let mut r = enabled(ControllerKind::JointPd);
    let mut positions = [None; 6];
    positions[2] = Some(1.3);
    r.ask(
        2,
        Intent::MoveJoints {
            positions,
            duration_s: None,
        },
    );
    r.run(0.3);
    r.ask(4, Intent::ClearFaults);
    assert_eq!(r.last(4), Some(&Progress::Done));
    assert_eq!(r.exec.state(), OperatingState::Active);
    r.run(3.0);
    assert_eq!(
        r.last(2),
        Some(&Progress::Done),
        "the move went on to its end"
    );
}

#[test]
fn a_hold_that_moves_puts_the_arm_in_its_safe_mode_with_a_fault() {
    let mut r = enabled(ControllerKind::JointPd);
    r.follow = false;
    // settling: moving in the first second of a hold is allowed
    r.qd[1] = 0.2;
    r.run(0.5);
    r.qd[1] = 0.0;
    r.run(1.0);
    assert_eq!(r.exec.state(), OperatingState::Hold);
    assert_eq!(r.exec.telemetry().fault_flags & fault_bits::HOLD_MOTION, 0);
    // past it, a joint creeping at 0.1 rad/s
    r.qd[1] = 0.1;
    r.run(0.2);
    assert_eq!(r.exec.state(), OperatingState::Standby);
    assert_ne!(r.exec.telemetry().fault_flags & fault_bits::HOLD_MOTION, 0);
    assert!(r.reports.iter().any(|x| x.ticket == 0
        && matches!(&x.progress, Progress::Failed(t) if t.contains("HOLD_MOTION"))));
    // latched until cleared
    r.qd[1] = 0.0;
    r.ask(5, Intent::ClearFaults);
    r.step(0.01);
    assert_eq!(r.exec.telemetry().fault_flags & fault_bits::HOLD_MOTION, 0);
}

#[test]
fn a_joint_far_over_its_speed_limit_in_any_task_puts_the_arm_in_its_safe_mode() {
    let mut r = enabled(ControllerKind::Smc);
    r.ask(2, contact(10.0));
    r.run(0.3);
    r.follow = false;
    let limit = 0.5;
    r.exec.cfg.limits[2] = r.exec.cfg.limits[2].with_velocity(limit);
    // a tracking transient a little over the limit is the limiter's, not a fault
    r.qd[2] = 1.3 * limit;
    r.run(0.5);
    assert_eq!(r.exec.state(), OperatingState::Active);
    // far over it, the arm goes to its safe mode within the failsafe's 0.1 s
    r.qd[2] = 3.0 * limit;
    r.run(0.15);
    assert_eq!(r.exec.state(), OperatingState::Standby);
    assert_ne!(r.exec.telemetry().fault_flags & fault_bits::JOINT_LIMIT, 0);
    assert!(matches!(r.last(2), Some(Progress::Failed(w)) if w.contains("JOINT_LIMIT")));
    // latched until cleared
    r.qd[2] = 0.0;
    r.run(0.2);
    assert_ne!(r.exec.telemetry().fault_flags & fault_bits::JOINT_LIMIT, 0);
    r.ask(5, Intent::ClearFaults);
    r.step(0.01);
    assert_eq!(r.exec.telemetry().fault_flags & fault_bits::JOINT_LIMIT, 0);
}

#[test]
fn a_joint_at_its_limit_that_stops_the_approach_is_no_contact() {
    let mut r = enabled(ControllerKind::Smc);
    r.follow = false;
    r.flags[2] = limit_flags::POSITION_MAX;
    r.ask(6, contact(10.0));
    r.run(3.0);
    match r.last(6) {
        Some(Progress::Failed(why)) => {
            assert!(why.contains("joint 3 is at its position limit"), "{why}")
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(r.exec.state(), OperatingState::Hold);
}

#[test]
fn the_force_limit_judges_the_guard_not_the_law_s_estimate() {
    let mut r = enabled(ControllerKind::Smc);
    let stream = Intent::ToolSetpoint {
        frame: 0,
        position_m: Some(Vector3::new(0.5, 0.0, 0.0)),
        q_frame_tool: None,
        velocity_m_s: None,
        angular_velocity_rad_s: None,
        force_normal_n: None,
    };
    r.ask(0, stream.clone());
    r.step(0.01);
    // the law's estimate tared down to 1 N while the guard surely sees 65 N
    r.force = Some(Vector3::new(-1.0, 0.0, 0.0));
    r.guard = Some(GuardReading {
        force_n: Vector3::new(-65.0, 0.0, 0.0),
        uncertainty_n: 5.0,
        source: crate::control::ForceSource::Observer,
        blind: false,
    });
    for _ in 0..5 {
        r.ask(0, stream.clone());
        r.step(0.01);
    }
    assert_ne!(r.exec.telemetry().fault_flags & fault_bits::FORCE_LIMIT, 0);
    // backing off, away from the surface (along the force on the tool)
    let p0 = r.order.setpoint.tool.unwrap().position_m;
    r.guard = None;
    r.force = None;
    r.run(2.0);
    let p1 = r.order.setpoint.tool.unwrap().position_m;
    assert!((p1 - p0).x < -0.015, "{}", p1 - p0);
    assert_eq!(r.exec.state(), OperatingState::Hold);
    // a law estimate above the limit with the guard below it is no trip
    let mut q = enabled(ControllerKind::Smc);
    q.force = Some(Vector3::new(-80.0, 0.0, 0.0));
    q.guard = Some(GuardReading {
        force_n: Vector3::new(-40.0, 0.0, 0.0),
        uncertainty_n: 5.0,
        source: crate::control::ForceSource::Observer,
        blind: false,
    });
    q.run(0.5);
    assert_eq!(q.exec.telemetry().fault_flags & fault_bits::FORCE_LIMIT, 0);
}

#[test]
fn no_task_moves_the_joint_reference_faster_than_the_joints_may_go() {
    let mut r = enabled(ControllerKind::Smc);
    for l in r.exec.cfg.limits.iter_mut().take(6) {
        *l = l.with_velocity(0.5);
    }
    r.vehicle = VehicleMotion {
        position_ned: Some(Vector3::new(0.0, 0.0, 5.0)),
        velocity_ned: Some(Vector3::zeros()),
        attitude_stamp: Some(std::time::Instant::now()),
        ..VehicleMotion::default()
    };
    r.vehicle_age = Some(0.0);
    let world = r.order.setpoint.tool.unwrap().position_m + Vector3::new(0.0, 0.0, 5.0);
    let mut fastest = 0.0f64;
    // the vehicle heaves 0.3 m in 0.1 s: compensating it would need several rad/s
    for k in 1..=30 {
        let z = 5.0 + 0.03 * (k.min(10)) as f64;
        r.vehicle.position_ned = Some(Vector3::new(0.0, 0.0, z));
        r.ask(
            0,
            Intent::ToolSetpoint {
                frame: 2,
                position_m: Some(world),
                q_frame_tool: None,
                velocity_m_s: None,
                angular_velocity_rad_s: None,
                force_normal_n: None,
            },
        );
        let q0 = r.order.setpoint.q;
        r.step(0.01);
        for j in 0..6 {
            fastest = fastest.max((r.order.setpoint.q[j] - q0[j]).abs() / 0.01);
            assert!(r.order.setpoint.qd[j].abs() <= 0.45 + 1e-9);
        }
    }
    assert!(fastest <= 0.45 + 1e-9, "{fastest}");
    assert!(
        fastest > 0.4,
        "the reference did move at its cap: {fastest}"
    );
}

/// The README's state table, between its `<!-- states:begin -->` and `<!-- states:end -->`
/// markers, is the one [`transitions_markdown`] makes (`MAVARM_BLESS=1` writes it there).
#[test]
fn the_readme_has_the_state_table() {
    const BEGIN: &str = "<!-- states:begin -->";
    const END: &str = "<!-- states:end -->";
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md");
    let readme = std::fs::read_to_string(&path).unwrap();
    let span = readme
        .find(BEGIN)
        .map(|a| a + BEGIN.len())
        .zip(readme.find(END))
        .filter(|(a, b)| a <= b);
    let Some((a, b)) = span else {
        panic!("README.md has no `{BEGIN}` ... `{END}` markers around its state table");
    };
    let table = format!("\n{}", transitions_markdown());
    if readme[a..b] == table {
        return;
    }
    if std::env::var_os("MAVARM_BLESS").is_some() {
        let updated = format!("{}{}{}", &readme[..a], table, &readme[b..]);
        std::fs::write(&path, updated).unwrap();
        return;
    }
    panic!(
        "README.md's state table is stale: run MAVARM_BLESS=1 cargo test --lib \
         the_readme_has_the_state_table"
    );
}

/// A blind force guard (a non-backdrivable arm held still against a surface) is said to the
/// operator once per spell, after half a second, and its duration is kept for the telemetry;
/// in standby nothing is said.
#[test]
fn a_blind_force_guard_is_said_once_per_spell_and_timed() {
    let notes = |r: &Rig| {
        r.reports
            .iter()
            .filter(|x| matches!(&x.progress, Progress::Note(m) if m.contains("blind")))
            .count()
    };
    let blind = GuardReading {
        force_n: Vector3::new(-3.0, 0.0, 0.0),
        uncertainty_n: 20.0,
        source: crate::control::ForceSource::Observer,
        blind: true,
    };
    let mut r = enabled(ControllerKind::Smc);
    r.guard = Some(blind);
    r.run(0.3);
    assert_eq!(notes(&r), 0, "not before half a second");
    r.run(2.0);
    assert_eq!(notes(&r), 1, "{:?}", r.reports);
    let t = r.exec.guard_blind_s(r.t).expect("blind");
    assert!((t - 2.29).abs() < 0.02, "{t}");
    // it sees again, then is blind again within the repeat time: not said twice
    r.guard = Some(GuardReading {
        blind: false,
        ..blind
    });
    r.run(0.1);
    assert_eq!(r.exec.guard_blind_s(r.t), None);
    r.guard = Some(blind);
    r.run(2.0);
    assert_eq!(notes(&r), 1);
    // in standby the guard's blindness is nobody's concern
    let mut s = rig(ControllerKind::Smc);
    s.guard = Some(blind);
    s.run(2.0);
    assert_eq!(notes(&s), 0);
    assert_eq!(s.exec.guard_blind_s(s.t), None);
}

/// A base the pilot states still (BASE_STILL, `runtime.base_still`): a surface pushed on is
/// fixed to the base, with no vehicle velocity or position needed.
#[test]
fn a_base_stated_still_fixes_the_surface_to_the_base() {
    let mut r = enabled(ControllerKind::Smc);
    r.exec.set_base_still(true);
    r.ask(2, contact(10.0));
    r.run(0.2);
    r.force = Some(Vector3::new(-10.0, 0.0, 0.0));
    r.run(0.3);
    r.step(0.01);
    let f = r.order.setpoint.force.expect("in contact");
    assert_eq!(f.surface, SurfaceFrame::Base);
    r.exec.set_base_still(false);
    r.step(0.01);
    let f = r.order.setpoint.force.expect("in contact");
    assert_eq!(f.surface, SurfaceFrame::Unknown);
}
