//! Control of the arm as two ground stations see it: one owner at a time, taken by the first
//! command or MANIPULATOR_COMMAND_CONTROL, others denied with its name, the protective stop
//! from anyone, the silent owner's control lost and the arm held, the pilot's take-over.

use std::time::{Duration, Instant};

use mavlink::{MavHeader, MessageData};

use super::tests::{acks, decode, gcs, long, setup, statustexts};
use super::*;
use crate::link::dialect::{self as d, MavCmd, MavMessage, MavResult};
use crate::link::frame::Inbound;
use crate::task::{Client, Intent, OperatingState, Telemetry};

const CONTROL: MavCmd = MavCmd::MAV_CMD_SPATIAL_USER_4;
const HOLD: MavCmd = MavCmd::MAV_CMD_WAYPOINT_USER_2;
const STOP: MavCmd = MavCmd::MAV_CMD_WAYPOINT_USER_4;
const TELEOP: MavCmd = MavCmd::MAV_CMD_WAYPOINT_USER_5;

/// A second ground station (a script on another computer).
fn other() -> MavHeader {
    MavHeader {
        system_id: 254,
        component_id: 190,
        sequence: 0,
    }
}

fn from(h: MavHeader, command: MavCmd, p1: f32) -> Inbound {
    let Inbound::Message(_, m) = long(command, [p1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]) else {
        unreachable!()
    };
    Inbound::Message(h, m)
}

/// The STATUSTEXTs in `out`, chunks joined.
fn texts(out: Vec<Outgoing>) -> Vec<String> {
    let mut v: Vec<(u16, String)> = Vec::new();
    for t in statustexts(out) {
        let b: Vec<u8> = t.text.iter().copied().take_while(|c| *c != 0).collect();
        let s = String::from_utf8_lossy(&b).into_owned();
        match v.last_mut() {
            Some((id, text)) if t.id != 0 && *id == t.id && t.chunk_seq > 0 => text.push_str(&s),
            _ => v.push((t.id, s)),
        }
    }
    v.into_iter().map(|(_, s)| s).collect()
}

fn requests(r: &mut RuntimeSide) -> Vec<Intent> {
    std::iter::from_fn(|| r.requests.try_recv().ok())
        .map(|q| q.intent)
        .collect()
}

fn status_owner(c: &Component, now: Instant) -> (d::ManipulatorOwner, u8, u8) {
    match c.stream_message(d::MANIPULATOR_STATUS_DATA::ID, now) {
        Some(MavMessage::MANIPULATOR_STATUS(s)) => (s.owner, s.owner_system, s.owner_component),
        m => panic!("{m:?}"),
    }
}

fn holding() -> (Component, RuntimeSide, Instant) {
    let (mut c, r, t0) = setup();
    r.telemetry.send_replace(Telemetry {
        state: OperatingState::Hold,
        ..Default::default()
    });
    c.poll(t0);
    c.take_outgoing();
    (c, r, t0)
}

#[test]
fn the_first_commander_has_the_arm_and_a_second_station_is_denied_with_its_name() {
    let (mut c, mut r, t0) = holding();
    assert_eq!(
        status_owner(&c, t0),
        (d::ManipulatorOwner::MANIPULATOR_OWNER_NONE, 0, 0)
    );
    c.handle(0, from(gcs(), HOLD, 0.0), t0);
    let out = c.take_outgoing();
    assert!(acks(out.clone()).contains(&(HOLD, MavResult::MAV_RESULT_ACCEPTED, 0)));
    // the change is told to every link
    let told: Vec<_> = out
        .iter()
        .filter(|o| o.dest == Dest::All)
        .cloned()
        .collect();
    assert_eq!(
        texts(told),
        vec!["control: MAVLink 255/190 has the arm (first command)"]
    );
    assert_eq!(requests(&mut r), vec![Intent::Hold]);
    assert_eq!(
        status_owner(&c, t0),
        (d::ManipulatorOwner::MANIPULATOR_OWNER_MAVLINK, 255, 190)
    );
    assert_eq!(c.owner(), Some(Client::mavlink((255, 190))));

    // the other station: its hold DENIED with the owner's name, nothing reaches the runtime
    c.handle(0, from(other(), HOLD, 0.0), t0);
    let out = c.take_outgoing();
    assert_eq!(
        acks(out.clone()),
        vec![(HOLD, MavResult::MAV_RESULT_DENIED, 0)]
    );
    assert_eq!(
        texts(out),
        vec!["HOLD: MAVLink 255/190 has control of the arm"]
    );
    // nor may it take control, or release the owner's
    for p1 in [1.0, 0.0] {
        c.handle(0, from(other(), CONTROL, p1), t0);
        assert_eq!(
            acks(c.take_outgoing()),
            vec![(CONTROL, MavResult::MAV_RESULT_DENIED, 0)]
        );
    }
    assert!(requests(&mut r).is_empty());
    assert_eq!(c.counters.not_owner, 3);
    // its setpoints are dropped
    let sp = MavMessage::MANIPULATOR_JOINT_SETPOINT(d::MANIPULATOR_JOINT_SETPOINT_DATA {
        target_system: 1,
        target_component: 25,
        position: [
            0.1,
            f32::NAN,
            f32::NAN,
            f32::NAN,
            f32::NAN,
            f32::NAN,
            f32::NAN,
            f32::NAN,
        ],
        ..Default::default()
    });
    c.handle(0, Inbound::Message(other(), sp.clone()), t0);
    assert!(requests(&mut r).is_empty());
    c.handle(0, Inbound::Message(gcs(), sp), t0);
    assert!(matches!(
        requests(&mut r)[..],
        [Intent::JointSetpoint { .. }]
    ));
    // reading is open to all: a REQUEST_MESSAGE is answered
    c.handle(
        0,
        from(
            other(),
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            d::MANIPULATOR_STATUS_DATA::ID as f32,
        ),
        t0,
    );
    assert!(decode(c.take_outgoing())
        .iter()
        .any(|m| matches!(m, MavMessage::MANIPULATOR_STATUS(_))));
}

#[test]
fn the_protective_stop_is_taken_from_anyone() {
    let (mut c, mut r, t0) = holding();
    c.handle(0, from(gcs(), CONTROL, 1.0), t0);
    assert_eq!(
        acks(c.take_outgoing()),
        vec![(CONTROL, MavResult::MAV_RESULT_ACCEPTED, 0)]
    );
    c.handle(0, from(other(), STOP, 0.0), t0);
    assert_eq!(
        acks(c.take_outgoing()),
        vec![(STOP, MavResult::MAV_RESULT_ACCEPTED, 0)]
    );
    assert_eq!(requests(&mut r), vec![Intent::ProtectiveStop]);
    assert_eq!(c.owner(), Some(Client::mavlink((255, 190))));
}

#[test]
fn released_control_passes_to_the_next_who_takes_it() {
    let (mut c, mut r, t0) = holding();
    c.handle(0, from(gcs(), CONTROL, 1.0), t0);
    c.handle(0, from(gcs(), CONTROL, 0.0), t0);
    let out = c.take_outgoing();
    assert_eq!(
        acks(out.clone()),
        vec![
            (CONTROL, MavResult::MAV_RESULT_ACCEPTED, 0),
            (CONTROL, MavResult::MAV_RESULT_ACCEPTED, 0)
        ]
    );
    assert_eq!(
        texts(out),
        vec![
            "control: MAVLink 255/190 took the arm",
            "control: MAVLink 255/190 released the arm"
        ]
    );
    c.handle(0, from(other(), CONTROL, 1.0), t0);
    c.handle(0, from(gcs(), HOLD, 0.0), t0);
    assert_eq!(
        acks(c.take_outgoing()),
        vec![
            (CONTROL, MavResult::MAV_RESULT_ACCEPTED, 0),
            (HOLD, MavResult::MAV_RESULT_DENIED, 0)
        ]
    );
    assert!(requests(&mut r).is_empty());
    // a bad param1 is DENIED as any bad param
    c.handle(0, from(other(), CONTROL, 2.0), t0);
    assert_eq!(
        acks(c.take_outgoing()),
        vec![(CONTROL, MavResult::MAV_RESULT_DENIED, 0)]
    );
    assert_eq!(c.owner(), Some(Client::mavlink((254, 190))));
}

#[test]
fn a_silent_owner_loses_control_and_the_arm_holds() {
    let (mut c, mut r, t0) = holding();
    c.handle(0, from(gcs(), TELEOP, 1.0), t0);
    assert_eq!(requests(&mut r), vec![Intent::Teleop(true)]);
    let beat = MavMessage::HEARTBEAT(d::HEARTBEAT_DATA {
        mavtype: d::MavType::MAV_TYPE_GCS,
        ..Default::default()
    });
    let manual = MavMessage::MANUAL_CONTROL(d::MANUAL_CONTROL_DATA {
        target: 1,
        ..Default::default()
    });
    // heard every 0.5 s for 2 s (its joystick, then its heartbeat): still the owner
    for k in 1..=4 {
        let t = t0 + Duration::from_millis(500 * k);
        c.handle(0, Inbound::Message(gcs(), manual.clone()), t);
        c.handle(0, Inbound::Message(gcs(), beat.clone()), t);
        c.poll(t);
    }
    requests(&mut r);
    c.take_outgoing();
    // the other station's messages keep nobody alive
    c.handle(
        0,
        Inbound::Message(other(), beat),
        t0 + Duration::from_secs(4),
    );
    // OWNER_TIMEOUT_S (3 s) after the last: control lost, teleoperation ended, the arm held
    c.poll(t0 + Duration::from_millis(4900));
    assert_eq!(c.owner(), Some(Client::mavlink((255, 190))));
    c.take_outgoing();
    let lost = t0 + Duration::from_millis(5100);
    c.poll(lost);
    assert_eq!(c.owner(), None);
    assert!(requests(&mut r).contains(&Intent::Hold));
    assert!(texts(c.take_outgoing())
        .iter()
        .any(|t| t == "control: MAVLink 255/190 silent, control lost, holding"));
    assert_eq!(
        status_owner(&c, lost),
        (d::ManipulatorOwner::MANIPULATOR_OWNER_NONE, 0, 0)
    );
    // the other station may now command
    c.handle(0, from(other(), HOLD, 0.0), lost);
    assert_eq!(
        acks(c.take_outgoing()),
        vec![(HOLD, MavResult::MAV_RESULT_ACCEPTED, 0)]
    );
}

#[test]
fn the_pilot_takes_over_when_configured() {
    for pilot_takes_control in [true, false] {
        let (cs, r) = channels(8);
        let t0 = Instant::now();
        let cfg = ComponentConfig {
            pilot_takes_control,
            ..Default::default()
        };
        let (mut c, _) = Component::new(cfg, cs, t0);
        r.telemetry.send_replace(Telemetry {
            state: OperatingState::Hold,
            ..Default::default()
        });
        // a script has the arm; the pilot's joystick (255/190) is heard
        c.handle(0, from(other(), CONTROL, 1.0), t0);
        let manual = MavMessage::MANUAL_CONTROL(d::MANUAL_CONTROL_DATA {
            target: 1,
            x: 900,
            ..Default::default()
        });
        c.handle(0, Inbound::Message(gcs(), manual), t0);
        c.take_outgoing();
        c.handle(0, from(gcs(), CONTROL, 1.0), t0);
        let out = c.take_outgoing();
        if pilot_takes_control {
            assert_eq!(
                acks(out.clone()),
                vec![(CONTROL, MavResult::MAV_RESULT_ACCEPTED, 0)]
            );
            assert_eq!(
                texts(out),
                vec!["control: MAVLink 255/190 (pilot) took the arm from MAVLink 254/190"]
            );
            assert_eq!(c.owner(), Some(Client::mavlink((255, 190))));
        } else {
            assert_eq!(acks(out), vec![(CONTROL, MavResult::MAV_RESULT_DENIED, 0)]);
            assert_eq!(c.owner(), Some(Client::mavlink((254, 190))));
        }
    }
}

#[test]
fn only_the_owners_joystick_drives_teleoperation() {
    let (mut c, mut r, t0) = holding();
    c.handle(0, from(other(), TELEOP, 1.0), t0);
    assert_eq!(requests(&mut r), vec![Intent::Teleop(true)]);
    let manual = |x| {
        MavMessage::MANUAL_CONTROL(d::MANUAL_CONTROL_DATA {
            target: 1,
            x,
            z: 500,
            ..Default::default()
        })
    };
    c.handle(0, Inbound::Message(gcs(), manual(1000)), t0);
    assert!(requests(&mut r).is_empty(), "not the owner's sticks");
    c.handle(0, Inbound::Message(other(), manual(1000)), t0);
    assert!(matches!(
        requests(&mut r)[..],
        [Intent::TeleopVelocity { v_vehicle_m_s }] if v_vehicle_m_s.x > 0.05
    ));
}
