//! The component's behaviour as a ground station sees it: frames in, frames out.

use std::time::{Duration, Instant};

use mavlink::{MavHeader, MessageData};

use super::*;
use crate::link::dialect::{self as d, MavCmd, MavMessage, MavResult};
use crate::link::frame::{FrameParser, Inbound};
use crate::task::{Intent, JawAction, OperatingState, Progress, Report, Telemetry, ToolFrame};

pub(super) fn gcs() -> MavHeader {
    MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    }
}

pub(super) fn setup() -> (Component, RuntimeSide, Instant) {
    let (c, r) = channels(8);
    let now = Instant::now();
    let (comp, w) = Component::new(ComponentConfig::default(), c, now);
    assert!(w.is_empty());
    (comp, r, now)
}

pub(super) fn decode(out: Vec<Outgoing>) -> Vec<MavMessage> {
    let mut p = FrameParser::new();
    for o in out {
        p.push(&o.bytes);
    }
    p.drain()
        .into_iter()
        .filter_map(|f| match f {
            Inbound::Message(_, m) => Some(m),
            Inbound::Undecodable { .. } => None,
        })
        .collect()
}

pub(super) fn long(command: MavCmd, p: [f32; 7]) -> Inbound {
    Inbound::Message(
        gcs(),
        MavMessage::COMMAND_LONG(d::COMMAND_LONG_DATA {
            target_system: 1,
            target_component: 25,
            command,
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            confirmation: 0,
        }),
    )
}

pub(super) fn statustexts(out: Vec<Outgoing>) -> Vec<d::STATUSTEXT_DATA> {
    decode(out)
        .into_iter()
        .filter_map(|m| match m {
            MavMessage::STATUSTEXT(t) => Some(t),
            _ => None,
        })
        .collect()
}

pub(super) fn acks(out: Vec<Outgoing>) -> Vec<(MavCmd, MavResult, u8)> {
    decode(out)
        .into_iter()
        .filter_map(|m| match m {
            MavMessage::COMMAND_ACK(a) => Some((a.command, a.result, a.progress)),
            _ => None,
        })
        .collect()
}

#[test]
fn a_command_right_after_enable_is_judged_as_enabled() {
    let (mut c, mut r, t0) = setup();
    r.telemetry.send_replace(Telemetry {
        state: OperatingState::Standby,
        ..Default::default()
    });
    let mv = long(
        MavCmd::MAV_CMD_SPATIAL_USER_1,
        [0.0, f32::NAN, f32::NAN, f32::NAN, 0.3, 0.0, 0.1],
    );
    c.handle(
        0,
        long(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0., 0., 0., 0., 0., 0.],
        ),
        t0,
    );
    // the runtime has not published HOLD yet: the move is still taken, after the enable
    c.handle(0, mv.clone(), t0 + Duration::from_millis(5));
    let a = acks(c.take_outgoing());
    assert_eq!(
        a.last(),
        Some(&(
            MavCmd::MAV_CMD_SPATIAL_USER_1,
            MavResult::MAV_RESULT_IN_PROGRESS,
            0
        )),
        "{a:?}"
    );
    let got: Vec<_> = std::iter::from_fn(|| r.requests.try_recv().ok())
        .map(|q| q.intent)
        .collect();
    assert!(
        matches!(got[..], [Intent::Enable(true), Intent::MoveTool { .. }]),
        "{got:?}"
    );
    // but not for ever: a runtime that never enables gets the move refused again
    c.handle(0, mv, t0 + Duration::from_secs(2));
    assert_eq!(
        acks(c.take_outgoing()).last(),
        Some(&(
            MavCmd::MAV_CMD_SPATIAL_USER_1,
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
            0
        ))
    );
}

#[test]
fn a_long_text_goes_out_in_chunks_a_short_one_whole() {
    let (mut c, _r, t0) = setup();
    c.poll(t0);
    let _ = c.take_outgoing();
    let long_text = "x".repeat(60) + " and the rest of the reason";
    c.text(
        d::MavSeverity::MAV_SEVERITY_WARNING,
        &long_text,
        Dest::All,
        t0,
    );
    c.text(d::MavSeverity::MAV_SEVERITY_INFO, "short", Dest::All, t0);
    let texts = statustexts(c.take_outgoing());
    assert_eq!(texts.len(), 3, "{texts:?}");
    assert!(texts[0].id != 0 && texts[0].id == texts[1].id);
    assert_eq!((texts[0].chunk_seq, texts[1].chunk_seq), (0, 1));
    let joined: Vec<u8> = texts[..2]
        .iter()
        .flat_map(|t| t.text.iter().copied())
        .take_while(|b| *b != 0)
        .collect();
    assert_eq!(String::from_utf8(joined).unwrap(), long_text);
    assert_eq!(texts[2].id, 0);
}

#[test]
fn the_autopilots_motion_is_folded_and_its_streams_asked_for() {
    let (mut c, r, t0) = setup();
    c.poll(t0);
    let asked: Vec<u32> = decode(c.take_outgoing())
        .into_iter()
        .filter_map(|m| match m {
            MavMessage::COMMAND_LONG(l)
                if l.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
                    && (l.target_system, l.target_component) == (1, 1) =>
            {
                Some(l.param1 as u32)
            }
            _ => None,
        })
        .collect();
    assert_eq!(
        asked,
        vec![
            d::ATTITUDE_DATA::ID,
            d::HIGHRES_IMU_DATA::ID,
            d::LOCAL_POSITION_NED_DATA::ID
        ]
    );
    // renewed after 10 s, not before
    c.poll(t0 + Duration::from_secs(5));
    assert!(decode(c.take_outgoing())
        .iter()
        .all(|m| !matches!(m, MavMessage::COMMAND_LONG(_))));
    let attitude = MavMessage::ATTITUDE(d::ATTITUDE_DATA {
        time_boot_ms: 0,
        roll: 0.2,
        pitch: 0.0,
        yaw: 0.0,
        rollspeed: 0.5,
        pitchspeed: 0.0,
        yawspeed: 0.0,
    });
    // from someone else: ignored
    c.handle(0, Inbound::Message(gcs(), attitude.clone()), t0);
    assert_eq!(r.vehicle.borrow().attitude_count, 0);
    let autopilot = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    c.handle(0, Inbound::Message(autopilot, attitude), t0);
    let v = *r.vehicle.borrow();
    assert_eq!(v.attitude_count, 1);
    assert!((v.omega_body.x - 0.5).abs() < 1e-6);
}

#[test]
fn the_autopilots_clock_is_synced_and_its_motion_stamped_with_its_sample_times() {
    let (mut c, r, t0) = setup();
    let autopilot = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    c.poll(t0);
    let _ = c.take_outgoing();
    // the autopilot speaks for the first time: its streams and clock are asked for at once
    let hb = MavMessage::HEARTBEAT(d::HEARTBEAT_DATA::default());
    c.handle(0, Inbound::Message(autopilot, hb), t0);
    c.poll(t0);
    let out = decode(c.take_outgoing());
    assert!(
        out.iter().any(|m| matches!(m, MavMessage::COMMAND_LONG(l)
            if l.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL)),
        "{out:?}"
    );
    let requests: Vec<d::TIMESYNC_DATA> = out
        .into_iter()
        .filter_map(|m| match m {
            MavMessage::TIMESYNC(t) => Some(t),
            _ => None,
        })
        .collect();
    assert_eq!(requests.len(), 1, "{requests:?}");
    let q = &requests[0];
    assert_eq!((q.tc1, q.target_system, q.target_component), (0, 1, 1));
    // the autopilot booted 100 s before us; the answer comes back 2 ms later
    let answer = MavMessage::TIMESYNC(d::TIMESYNC_DATA {
        tc1: q.ts1 + 100_000_000_000 + 1_000_000,
        ts1: q.ts1,
        target_system: 1,
        target_component: 25,
    });
    let t_answer = t0 + Duration::from_nanos(q.ts1 as u64) + Duration::from_millis(2);
    c.handle(0, Inbound::Message(autopilot, answer), t_answer);
    // the answer is not answered
    assert!(decode(c.take_outgoing()).is_empty());
    let (offset, rtt) = c.clock_sync().offset_ns().expect("synced");
    assert_eq!(rtt, 2_000_000);
    assert_eq!(offset, 100_000_000_000);
    // an ATTITUDE sampled at our 1.000 s arrives at our 1.025 s
    let attitude = MavMessage::ATTITUDE(d::ATTITUDE_DATA {
        time_boot_ms: 101_000,
        roll: 0.2,
        ..Default::default()
    });
    let now = t0 + Duration::from_millis(1025);
    c.handle(0, Inbound::Message(autopilot, attitude), now);
    let v = *r.vehicle.borrow();
    assert_eq!(v.time_source, crate::link::vehicle::TimeSource::Timesync);
    assert_eq!(v.attitude_latency, Some(Duration::from_millis(25)));
    assert_eq!(v.attitude_age(now), Some(Duration::from_millis(25)));
    // the next request a second later
    c.poll(t0 + Duration::from_millis(500));
    assert!(!decode(c.take_outgoing())
        .iter()
        .any(|m| matches!(m, MavMessage::TIMESYNC(_))));
    c.poll(t0 + Duration::from_millis(1001));
    assert!(decode(c.take_outgoing())
        .iter()
        .any(|m| matches!(m, MavMessage::TIMESYNC(t) if t.tc1 == 0)));
}

#[test]
fn heartbeat_once_a_second_with_our_identity() {
    let (mut c, _r, t0) = setup();
    let mut beats = 0;
    for k in 0..300 {
        c.poll(t0 + Duration::from_millis(10 * k));
        beats += decode(c.take_outgoing())
            .iter()
            .filter(|m| matches!(m, MavMessage::HEARTBEAT(h) if h.autopilot == d::MavAutopilot::MAV_AUTOPILOT_INVALID))
            .count();
    }
    assert_eq!(beats, 3);
}

#[test]
fn a_move_while_disabled_is_rejected_and_accepted_once_enabled_then_completes() {
    let (mut c, mut r, t0) = setup();
    r.telemetry.send_replace(Telemetry {
        state: OperatingState::Standby,
        ..Default::default()
    });
    let mv = long(
        MavCmd::MAV_CMD_SPATIAL_USER_1,
        [0.0, f32::NAN, f32::NAN, f32::NAN, 0.3, 0.0, 0.1],
    );
    c.handle(0, mv.clone(), t0);
    assert_eq!(
        acks(c.take_outgoing()),
        vec![(
            MavCmd::MAV_CMD_SPATIAL_USER_1,
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
            0
        )]
    );
    assert!(r.requests.try_recv().is_err());
    r.telemetry.send_replace(Telemetry {
        state: OperatingState::Hold,
        ..Default::default()
    });
    c.handle(0, mv, t0);
    assert_eq!(
        acks(c.take_outgoing()),
        vec![(
            MavCmd::MAV_CMD_SPATIAL_USER_1,
            MavResult::MAV_RESULT_IN_PROGRESS,
            0
        )]
    );
    let req = r.requests.try_recv().unwrap();
    assert!(matches!(
        req.intent,
        Intent::MoveTool {
            frame: ToolFrame::Base,
            rpy_rad: None,
            ..
        }
    ));
    let note = "contact: touched after 152 mm (6.4 N estimated); pushing 10.0 N";
    for p in [
        Progress::InProgress(40),
        Progress::Note(note.into()),
        Progress::Done,
    ] {
        r.reports
            .try_send(Report {
                ticket: req.ticket,
                progress: p,
            })
            .unwrap();
    }
    c.poll(t0);
    let out = c.take_outgoing();
    // the note: a STATUSTEXT at info severity, the command still running
    let texts = statustexts(out.clone());
    assert!(
        texts
            .iter()
            .all(|t| t.severity == d::MavSeverity::MAV_SEVERITY_INFO),
        "{texts:?}"
    );
    let said: Vec<u8> = texts
        .iter()
        .flat_map(|t| t.text.iter().copied().take_while(|b| *b != 0))
        .collect();
    assert_eq!(String::from_utf8(said).unwrap(), note);
    let a = acks(out);
    assert_eq!(
        a,
        vec![
            (
                MavCmd::MAV_CMD_SPATIAL_USER_1,
                MavResult::MAV_RESULT_IN_PROGRESS,
                40
            ),
            (
                MavCmd::MAV_CMD_SPATIAL_USER_1,
                MavResult::MAV_RESULT_ACCEPTED,
                100
            )
        ]
    );
}

#[test]
fn unknown_commands_and_bad_params_get_an_answer() {
    let (mut c, _r, t0) = setup();
    c.handle(0, long(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]), t0);
    c.handle(
        0,
        long(MavCmd::MAV_CMD_USER_5, [7.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        t0,
    );
    let a = acks(c.take_outgoing());
    assert_eq!(a[0].1, MavResult::MAV_RESULT_UNSUPPORTED);
    assert_eq!(a[1].1, MavResult::MAV_RESULT_DENIED);
}

#[test]
fn do_gripper_grabs_releases_and_holds_and_refuses_other_actions() {
    let (mut c, mut r, t0) = setup();
    r.telemetry.send_replace(Telemetry {
        state: OperatingState::Hold,
        ..Default::default()
    });
    for (action, want) in [
        (1.0, JawAction::Close),
        (0.0, JawAction::Open),
        (2.0, JawAction::Hold),
    ] {
        let cmd = long(
            MavCmd::MAV_CMD_DO_GRIPPER,
            [1.0, action, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        c.handle(0, cmd, t0);
        assert_eq!(r.requests.try_recv().unwrap().intent, Intent::Jaws(want));
        assert_eq!(
            acks(c.take_outgoing()),
            vec![(
                MavCmd::MAV_CMD_DO_GRIPPER,
                MavResult::MAV_RESULT_ACCEPTED,
                0
            )]
        );
    }
    // ours past GRIPPER_ACTIONS: 3 toggle, 4 open, wait param3 s, grab (a long one)
    c.handle(
        0,
        long(
            MavCmd::MAV_CMD_DO_GRIPPER,
            [1.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ),
        t0,
    );
    assert_eq!(
        r.requests.try_recv().unwrap().intent,
        Intent::Jaws(JawAction::Toggle)
    );
    assert_eq!(acks(c.take_outgoing())[0].1, MavResult::MAV_RESULT_ACCEPTED);
    c.handle(
        0,
        long(
            MavCmd::MAV_CMD_DO_GRIPPER,
            [1.0, 4.0, 2.5, 0.0, 0.0, 0.0, 0.0],
        ),
        t0,
    );
    assert_eq!(
        r.requests.try_recv().unwrap().intent,
        Intent::Jaws(JawAction::OpenWaitClose { wait_ms: 2500 })
    );
    assert_eq!(
        acks(c.take_outgoing())[0].1,
        MavResult::MAV_RESULT_IN_PROGRESS
    );
    for bad in [[1.0, 5.0, 0.0], [1.0, 4.0, 90.0], [1.0, 4.0, f32::NAN]] {
        let cmd = long(
            MavCmd::MAV_CMD_DO_GRIPPER,
            [bad[0], bad[1], bad[2], 0.0, 0.0, 0.0, 0.0],
        );
        c.handle(0, cmd, t0);
        assert!(r.requests.try_recv().is_err());
        let a = acks(c.take_outgoing());
        assert_eq!(a[0].1, MavResult::MAV_RESULT_DENIED, "{bad:?}");
    }
}

#[test]
fn a_long_command_the_runtime_forgets_fails() {
    let (mut c, r, t0) = setup();
    r.telemetry.send_replace(Telemetry {
        state: OperatingState::Hold,
        ..Default::default()
    });
    c.handle(0, long(MavCmd::MAV_CMD_WAYPOINT_USER_3, [0.0; 7]), t0);
    let _ = c.take_outgoing();
    c.poll(t0 + Duration::from_secs(121));
    let a = acks(c.take_outgoing());
    assert_eq!(
        a,
        vec![(
            MavCmd::MAV_CMD_WAYPOINT_USER_3,
            MavResult::MAV_RESULT_FAILED,
            0
        )]
    );
}

#[test]
fn joystick_drives_the_tool_while_teleop_is_on_and_loss_of_input_holds() {
    let (mut c, mut r, t0) = setup();
    r.telemetry.send_replace(Telemetry {
        state: OperatingState::Hold,
        ..Default::default()
    });
    let mc = |x: i16, z: i16| {
        Inbound::Message(
            gcs(),
            MavMessage::MANUAL_CONTROL(d::MANUAL_CONTROL_DATA {
                x,
                y: 20,
                z,
                target: 1,
                ..Default::default()
            }),
        )
    };
    c.handle(0, mc(1000, 500), t0);
    assert!(r.requests.try_recv().is_err(), "teleop is off");
    c.handle(
        0,
        long(
            MavCmd::MAV_CMD_WAYPOINT_USER_5,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ),
        t0,
    );
    assert_eq!(r.requests.try_recv().unwrap().intent, Intent::Teleop(true));
    c.handle(0, mc(1000, 1000), t0);
    let Intent::TeleopVelocity { v_vehicle_m_s: v } = r.requests.try_recv().unwrap().intent else {
        panic!()
    };
    // full forward, y inside the dead band, full up (z = 1000)
    assert!(
        (v.x - 0.1).abs() < 1e-6 && v.y == 0.0 && (v.z + 0.1).abs() < 1e-6,
        "{v}"
    );
    c.poll(t0 + Duration::from_millis(500));
    assert!(r.requests.try_recv().is_err());
    c.poll(t0 + Duration::from_millis(1100));
    assert_eq!(r.requests.try_recv().unwrap().intent, Intent::Hold);
    c.handle(0, mc(1000, 500), t0 + Duration::from_millis(1200));
    assert!(r.requests.try_recv().is_err(), "teleop stopped");
}

#[test]
fn the_dead_band_rescales() {
    assert_eq!(stick(0.04, 0.05), 0.0);
    assert!((stick(1.0, 0.05) - 1.0).abs() < 1e-12);
    assert!((stick(-0.525, 0.05) + 0.5).abs() < 1e-12);
}

#[test]
fn joint_setpoint_messages_become_intents_and_bad_ones_are_counted() {
    let (mut c, mut r, t0) = setup();
    r.telemetry.send_replace(Telemetry {
        state: OperatingState::Active,
        ..Default::default()
    });
    let mut js = d::MANIPULATOR_JOINT_SETPOINT_DATA {
        target_system: 1,
        target_component: 25,
        position: [f32::NAN; 8],
        velocity: [f32::NAN; 8],
        ..Default::default()
    };
    js.position[1] = 1.25;
    js.velocity[1] = 0.5;
    c.handle(
        0,
        Inbound::Message(gcs(), MavMessage::MANIPULATOR_JOINT_SETPOINT(js.clone())),
        t0,
    );
    let Intent::JointSetpoint {
        positions,
        velocities,
        timeout_s,
    } = r.requests.try_recv().unwrap().intent
    else {
        panic!()
    };
    assert_eq!(positions[..3], [None, Some(1.25), None]);
    assert_eq!(velocities[..3], [0.0, 0.5, 0.0]);
    assert_eq!(timeout_s, 0.5, "0 ms: the default");
    // an infinite target, nothing to move, a timeout past 5 s: refused and counted
    let mut inf = js.clone();
    inf.position[0] = f32::INFINITY;
    let mut none = js.clone();
    none.position = [f32::NAN; 8];
    let mut long = js.clone();
    long.timeout_ms = 6000;
    for bad in [inf, none, long] {
        let m = Inbound::Message(gcs(), MavMessage::MANIPULATOR_JOINT_SETPOINT(bad));
        c.handle(0, m, t0);
    }
    assert!(r.requests.try_recv().is_err());
    assert_eq!(c.counters.setpoints_rejected, 3);
    // to someone else
    let mut other = js;
    other.target_component = 26;
    let m = Inbound::Message(gcs(), MavMessage::MANIPULATOR_JOINT_SETPOINT(other));
    c.handle(0, m, t0);
    assert!(r.requests.try_recv().is_err());
}

#[test]
fn setpoint_messages_become_intents_while_enabled() {
    let (mut c, mut r, t0) = setup();
    let sp = d::MANIPULATOR_SETPOINT_DATA {
        target_system: 1,
        target_component: 25,
        frame: d::ManipulatorFrame::MANIPULATOR_FRAME_BASE,
        type_mask:
            d::ManipulatorSetpointTypeMask::MANIPULATOR_SETPOINT_TYPE_MASK_ANGULAR_VELOCITY_IGNORE,
        x: 0.3,
        q: [2.0, 0.0, 0.0, 0.0],
        force_normal: 5.0,
        ..Default::default()
    };
    let msg = Inbound::Message(gcs(), MavMessage::MANIPULATOR_SETPOINT(sp.clone()));
    c.handle(0, msg.clone(), t0);
    assert!(r.requests.try_recv().is_err(), "dropped while INIT");
    assert_eq!(c.counters.setpoints_rejected, 1);
    r.telemetry.send_replace(Telemetry {
        state: OperatingState::Active,
        ..Default::default()
    });
    c.handle(0, msg, t0);
    let Intent::ToolSetpoint {
        position_m,
        q_frame_tool,
        angular_velocity_rad_s,
        force_normal_n,
        ..
    } = r.requests.try_recv().unwrap().intent
    else {
        panic!()
    };
    assert!((position_m.unwrap().x - 0.3).abs() < 1e-6);
    assert_eq!(q_frame_tool, Some([1.0, 0.0, 0.0, 0.0]));
    assert_eq!(angular_velocity_rad_s, None);
    assert_eq!(force_normal_n, Some(5.0));
    assert!(c.take_outgoing().iter().all(|o| !decode(vec![o.clone()])
        .iter()
        .any(|m| matches!(m, MavMessage::COMMAND_ACK(_)))));
    let too_strong = d::MANIPULATOR_FORCE_SETPOINT_DATA {
        target_system: 1,
        target_component: 25,
        force: [0.0, 0.0, 500.0],
        ..Default::default()
    };
    c.handle(
        0,
        Inbound::Message(gcs(), MavMessage::MANIPULATOR_FORCE_SETPOINT(too_strong)),
        t0,
    );
    assert!(r.requests.try_recv().is_err());
    assert_eq!(c.counters.setpoints_rejected, 2);
}

#[test]
fn autopilot_outputs_and_do_set_actuator_drive_the_configured_actions() {
    let (cs, mut r) = channels(8);
    let t0 = Instant::now();
    let cfg = ComponentConfig {
        servo_actions: vec![(9, OutputAction::Jaws), (10, OutputAction::Stow)],
        actuator_actions: [
            Some(OutputAction::Hold),
            Some(OutputAction::Jaws),
            None,
            None,
            None,
            None,
        ],
        ..Default::default()
    };
    let (mut c, _) = Component::new(cfg, cs, t0);
    r.telemetry.send_replace(Telemetry {
        state: OperatingState::Hold,
        ..Default::default()
    });
    c.poll(t0);
    // the servo outputs are asked for with the vehicle's streams
    assert!(decode(c.take_outgoing()).iter().any(|m| matches!(m,
        MavMessage::COMMAND_LONG(l) if l.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
            && l.param1 as u32 == d::SERVO_OUTPUT_RAW_DATA::ID)));
    let autopilot = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let servo = |ch9: u16, ch10: u16| {
        Inbound::Message(
            autopilot,
            MavMessage::SERVO_OUTPUT_RAW(d::SERVO_OUTPUT_RAW_DATA {
                servo9_raw: ch9,
                servo10_raw: ch10,
                ..Default::default()
            }),
        )
    };
    let requests = |r: &mut RuntimeSide| {
        let mut v = Vec::new();
        while let Ok(q) = r.requests.try_recv() {
            v.push(q.intent);
        }
        v
    };
    // the pilot's joystick is heard (ArduSub's buttons are the pilot's): the outputs' actions
    // are the pilot's, as the ground station's DO_SET_ACTUATOR is
    let manual = MavMessage::MANUAL_CONTROL(d::MANUAL_CONTROL_DATA {
        target: 1,
        ..Default::default()
    });
    c.handle(0, Inbound::Message(gcs(), manual), t0);
    // the first reading sets the levels, high or not: no action
    c.handle(0, servo(1900, 1500), t0);
    assert!(requests(&mut r).is_empty());
    // channel 9 low: open; then high: close; channel 10 high: stow; held high: nothing more
    c.handle(0, servo(1100, 1500), t0);
    c.handle(0, servo(1900, 1900), t0);
    c.handle(0, servo(1900, 1900), t0);
    assert_eq!(
        requests(&mut r),
        vec![
            Intent::Jaws(JawAction::Open),
            Intent::Jaws(JawAction::Close),
            Intent::Stow { duration_s: None },
        ]
    );
    // from anyone but the autopilot: ignored
    c.handle(
        0,
        Inbound::Message(
            gcs(),
            MavMessage::SERVO_OUTPUT_RAW(d::SERVO_OUTPUT_RAW_DATA {
                servo9_raw: 1100,
                ..Default::default()
            }),
        ),
        t0,
    );
    assert!(requests(&mut r).is_empty());
    // DO_SET_ACTUATOR: param1 hold, param2 -1 opens the jaws
    c.handle(
        0,
        long(
            MavCmd::MAV_CMD_DO_SET_ACTUATOR,
            [1.0, -1.0, f32::NAN, 0.0, 0.0, 0.0, 0.0],
        ),
        t0,
    );
    let got = requests(&mut r);
    assert!(
        got.contains(&Intent::Hold) && got.contains(&Intent::Jaws(JawAction::Open)),
        "{got:?}"
    );
    // nothing configured for param3: denied with the reason
    c.take_outgoing();
    c.handle(
        0,
        long(
            MavCmd::MAV_CMD_DO_SET_ACTUATOR,
            [f32::NAN, f32::NAN, 1.0, 0.0, 0.0, 0.0, 0.0],
        ),
        t0,
    );
    assert!(decode(c.take_outgoing()).iter().any(|m| matches!(m,
        MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_DO_SET_ACTUATOR
            && a.result == MavResult::MAV_RESULT_DENIED)));
    // in standby the jaws are refused, with a STATUSTEXT
    r.telemetry.send_replace(Telemetry {
        state: OperatingState::Standby,
        ..Default::default()
    });
    c.handle(0, servo(1100, 1900), t0 + Duration::from_secs(2));
    assert!(requests(&mut r).is_empty());
    assert!(decode(c.take_outgoing())
        .iter()
        .any(|m| matches!(m, MavMessage::STATUSTEXT(_))));
}

#[test]
fn a_system_not_allowed_is_denied_commands_and_its_streams_dropped() {
    let (cs, mut r) = channels(8);
    let t0 = Instant::now();
    let cfg = ComponentConfig {
        allowed_system_ids: vec![200],
        ..Default::default()
    };
    let (mut c, _) = Component::new(cfg, cs, t0);
    r.telemetry.send_replace(Telemetry {
        state: OperatingState::Hold,
        ..Default::default()
    });
    c.poll(t0);
    c.take_outgoing();
    // from 255 (not in the list): DENIED with a reason, nothing reaches the runtime
    c.handle(0, long(MavCmd::MAV_CMD_WAYPOINT_USER_2, [0.0; 7]), t0);
    let out = c.take_outgoing();
    assert!(out.iter().all(|o| o.dest == Dest::Link(0)));
    let msgs = decode(out);
    assert!(msgs.iter().any(|m| matches!(m, MavMessage::COMMAND_ACK(a)
        if a.command == MavCmd::MAV_CMD_WAYPOINT_USER_2
            && a.result == MavResult::MAV_RESULT_DENIED)));
    assert!(
        msgs.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(t)
            if String::from_utf8_lossy(&t.text.iter().copied().collect::<Vec<u8>>()).contains("system 255 is not in"))),
        "{msgs:?}"
    );
    let manual = MavMessage::MANUAL_CONTROL(d::MANUAL_CONTROL_DATA {
        target: 1,
        x: 500,
        ..Default::default()
    });
    c.handle(0, Inbound::Message(gcs(), manual.clone()), t0);
    let set = MavMessage::PARAM_SET(d::PARAM_SET_DATA {
        param_value: 80.0,
        target_system: 1,
        target_component: 25,
        param_id: {
            let mut id = [0u8; 16];
            id[..11].copy_from_slice(b"FORCE_MAX_N");
            id.into()
        },
        param_type: d::MavParamType::MAV_PARAM_TYPE_REAL32,
    });
    c.handle(0, Inbound::Message(gcs(), set.clone()), t0);
    assert_ne!(c.params().get("FORCE_MAX_N"), 80.0, "the set was refused");
    assert_eq!(c.counters.not_allowed, 3);
    assert_eq!(c.counters.commands, 0);
    assert!(r.requests.try_recv().is_err(), "nothing for the runtime");
    // the summary STATUSTEXT goes to every link
    c.take_outgoing();
    c.poll(t0 + Duration::from_millis(10));
    let summary = decode(c.take_outgoing());
    assert!(
        summary.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(t)
            if String::from_utf8_lossy(&t.text.iter().copied().collect::<Vec<u8>>()).contains("3 not allowed"))),
        "{summary:?}"
    );
    // from 200 (in the list): taken
    let ok = MavHeader {
        system_id: 200,
        ..gcs()
    };
    c.handle(0, Inbound::Message(ok, set), t0);
    assert_eq!(c.params().get("FORCE_MAX_N"), 80.0);
    let Inbound::Message(_, hold) = long(MavCmd::MAV_CMD_WAYPOINT_USER_2, [0.0; 7]) else {
        unreachable!()
    };
    c.handle(0, Inbound::Message(ok, hold), t0);
    assert!(matches!(
        r.requests.try_recv().map(|q| q.intent),
        Ok(Intent::Hold)
    ));
    assert_eq!(c.counters.not_allowed, 3);
}
