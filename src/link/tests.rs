//! Round trips of our dialect's messages through the MAVLink 2 wire format.

use super::dialect::{self as d, MavMessage};
use mavlink::{MavHeader, MavlinkVersion, Message, MessageData};

fn round_trip(msg: &MavMessage) -> MavMessage {
    let header = MavHeader {
        system_id: 1,
        component_id: 25,
        sequence: 3,
    };
    let mut buf = Vec::new();
    let n = mavlink::write_v2_msg(&mut buf, header, msg).unwrap();
    assert_eq!(n, buf.len());
    let mut reader = mavlink::MavlinkReader::new(&buf[..]);
    let (h, parsed) = reader
        .read_message::<MavMessage>(MavlinkVersion::V2)
        .unwrap();
    assert_eq!(h, header);
    parsed
}

fn status() -> MavMessage {
    MavMessage::MANIPULATOR_STATUS(d::MANIPULATOR_STATUS_DATA {
        time_boot_ms: 123_456,
        state: d::ManipulatorState::MANIPULATOR_STATE_ACTIVE,
        mode: d::ManipulatorMode::MANIPULATOR_MODE_TASK_POSITION_FORCE,
        fault_flags: d::ManipulatorFault::MANIPULATOR_FAULT_DEADLINE
            | d::ManipulatorFault::MANIPULATOR_FAULT_FORCE_LIMIT,
        x: 0.31,
        y: -0.02,
        z: 0.15,
        q: [0.5, 0.5, -0.5, 0.5],
        force: [1.0, -2.5, 12.25],
        torque: [0.0, 0.125, f32::NAN],
        force_setpoint: 10.0,
        cycle_rate: 499.5,
        deadline_misses: 3,
        grip_flags: d::ManipulatorGrip::MANIPULATOR_GRIP_GRASPED,
        jaw_opening: 0.007,
        grasp_width: 0.007,
        force_blind_time: 1.5,
        owner: d::ManipulatorOwner::MANIPULATOR_OWNER_MAVLINK,
        owner_system: 255,
        owner_component: 190,
    })
}

#[test]
fn our_messages_round_trip() {
    // NaN != NaN: compare the status through its bits.
    match round_trip(&status()) {
        MavMessage::MANIPULATOR_STATUS(s) => {
            let MavMessage::MANIPULATOR_STATUS(orig) = status() else {
                unreachable!()
            };
            assert_eq!(s.torque[2].to_bits(), f32::NAN.to_bits());
            let mut a = s.clone();
            let mut b = orig.clone();
            a.torque[2] = 0.0;
            b.torque[2] = 0.0;
            assert_eq!(a, b);
        }
        other => panic!("parsed {other:?}"),
    }

    let joints = MavMessage::MANIPULATOR_JOINT_STATE(d::MANIPULATOR_JOINT_STATE_DATA {
        time_usec: 9_876_543_210,
        count: 5,
        position: [0.1, 0.2, 0.3, 0.4, 0.005, 0.0, 0.0, 0.0],
        velocity: [-0.1, 0.0, 0.5, 1.0, -0.002, 0.0, 0.0, 0.0],
        current: [0.2, 0.3, 0.4, 0.5, 0.6, 0.0, 0.0, 0.0],
        torque: [10.0, -20.0, 3.5, 0.0, 1.0, 0.0, 0.0, 0.0],
        torque_setpoint: [9.5, -19.0, 3.0, 0.0, 1.0, 0.0, 0.0, 0.0],
        limit_flags: [0, 4, 1, 0, 8, 0, 0, 0],
    });
    assert_eq!(round_trip(&joints), joints);
    // The torques and flags are MAVLink 2 extensions: the message's CRC_EXTRA is that of
    // dialect version 2 (203, from its base fields), so peers with the older dialect still
    // take it, and a sender without them reads as zeros here.
    assert_eq!(
        MavMessage::extra_crc(d::MANIPULATOR_JOINT_STATE_DATA::ID),
        203
    );
    if let MavMessage::MANIPULATOR_JOINT_STATE(mut old) = joints.clone() {
        old.torque = [0.0; 8];
        old.torque_setpoint = [0.0; 8];
        old.limit_flags = [0; 8];
        let old = MavMessage::MANIPULATOR_JOINT_STATE(old);
        let mut buf = Vec::new();
        mavlink::write_v2_msg(&mut buf, MavHeader::default(), &old).unwrap();
        // header 10 + the base fields' 105 bytes (trailing zero bytes cut) + CRC 2
        assert!(buf.len() <= 10 + 105 + 2, "{} bytes", buf.len());
        assert_eq!(round_trip(&old), old);
    }

    // The limiter's flags are the dialect's bits.
    use crate::control::limiter::flags;
    use d::ManipulatorJointLimit as L;
    for (ours, theirs) in [
        (flags::POSITION_MIN, L::MANIPULATOR_JOINT_LIMIT_POSITION_MIN),
        (flags::POSITION_MAX, L::MANIPULATOR_JOINT_LIMIT_POSITION_MAX),
        (flags::VELOCITY, L::MANIPULATOR_JOINT_LIMIT_VELOCITY),
        (flags::EFFORT, L::MANIPULATOR_JOINT_LIMIT_EFFORT),
        (flags::TASK, L::MANIPULATOR_JOINT_LIMIT_TASK),
        (flags::NON_FINITE, L::MANIPULATOR_JOINT_LIMIT_NON_FINITE),
    ] {
        assert_eq!(u32::from(ours), theirs.bits() as u32);
    }

    let stats = MavMessage::MANIPULATOR_LINK_STATS(d::MANIPULATOR_LINK_STATS_DATA {
        time_boot_ms: 1000,
        frames_ok: 100_000,
        junk_bytes: 12,
        crc: 3,
        truncated: 4,
        not_for_us: 5,
        ..Default::default()
    });
    assert_eq!(round_trip(&stats), stats);

    let setpoint = MavMessage::MANIPULATOR_SETPOINT(d::MANIPULATOR_SETPOINT_DATA {
        time_boot_ms: 42,
        target_system: 1,
        target_component: 25,
        frame: d::ManipulatorFrame::MANIPULATOR_FRAME_LOCAL_NED,
        type_mask:
            d::ManipulatorSetpointTypeMask::MANIPULATOR_SETPOINT_TYPE_MASK_ANGULAR_VELOCITY_IGNORE,
        x: 0.4,
        y: 0.0,
        z: 0.2,
        q: [1.0, 0.0, 0.0, 0.0],
        vx: 0.01,
        vy: 0.02,
        vz: -0.03,
        wx: 0.0,
        wy: 0.0,
        wz: 0.1,
        force_normal: 15.0,
    });
    assert_eq!(round_trip(&setpoint), setpoint);
    assert_eq!(setpoint.target_system_id(), Some(1));
    assert_eq!(setpoint.target_component_id(), Some(25));

    let force = MavMessage::MANIPULATOR_FORCE_SETPOINT(d::MANIPULATOR_FORCE_SETPOINT_DATA {
        time_boot_ms: 7,
        target_system: 1,
        target_component: 25,
        frame: d::ManipulatorFrame::MANIPULATOR_FRAME_BASE,
        force: [0.0, 0.0, 20.0],
        torque: [0.0; 3],
        approach_speed: 0.02,
        max_force: 40.0,
    });
    assert_eq!(round_trip(&force), force);
}

#[test]
fn ids_are_in_our_range_and_common_is_reachable() {
    for id in [
        d::MANIPULATOR_STATUS_DATA::ID,
        d::MANIPULATOR_JOINT_STATE_DATA::ID,
        d::MANIPULATOR_SETPOINT_DATA::ID,
        d::MANIPULATOR_FORCE_SETPOINT_DATA::ID,
    ] {
        assert!((61000..61100).contains(&id), "id {id}");
        assert!(MavMessage::default_message_from_id(id).is_some());
    }
    assert_eq!(d::MANIPULATOR_STATUS_DATA::ID, 61000);
    assert_eq!(d::MANIPULATOR_FORCE_SETPOINT_DATA::ID, 61003);
    // The common messages live in the same enum.
    assert_eq!(d::HEARTBEAT_DATA::ID, 0);
    assert_eq!(d::ATTITUDE_DATA::ID, 30);
    assert_eq!(d::HIGHRES_IMU_DATA::ID, 105);
    assert_eq!(d::COMMAND_LONG_DATA::ID, 76);
    // Our commands are the MAV_CMD_USER_n values.
    assert_eq!(
        d::ManipulatorCommand::MANIPULATOR_COMMAND_SET_MODE as u32,
        d::MavCmd::MAV_CMD_USER_1 as u32
    );
    assert_eq!(
        d::ManipulatorCommand::MANIPULATOR_COMMAND_TARE_FORCE as u32,
        d::MavCmd::MAV_CMD_USER_4 as u32
    );
    let att = MavMessage::ATTITUDE(d::ATTITUDE_DATA {
        time_boot_ms: 5,
        roll: 0.1,
        pitch: -0.2,
        yaw: 3.0,
        ..Default::default()
    });
    assert_eq!(round_trip(&att), att);
}

#[test]
fn corrupted_frame_is_rejected() {
    let mut buf = Vec::new();
    mavlink::write_v2_msg(&mut buf, MavHeader::default(), &status()).unwrap();
    buf[14] ^= 0x40;
    let mut reader = mavlink::MavlinkReader::new(&buf[..]);
    assert!(reader
        .read_message::<MavMessage>(MavlinkVersion::V2)
        .is_err());
}
