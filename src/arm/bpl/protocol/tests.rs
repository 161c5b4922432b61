use super::*;
use crate::arm::Protocol;

#[test]
fn modes_map_to_protocol() {
    assert_eq!(protocol_mode(ArmMode::Hold), Mode::PositionHold);
    assert_eq!(protocol_mode(ArmMode::Passive), Mode::Passive);
    assert_eq!(protocol_mode(ArmMode::Disabled), Mode::Disable);
}

#[test]
fn commands_convert_to_protocol_units() {
    let jaw = BusJoint {
        name: "jaw".into(),
        device_id: 1,
        scale: 1.0,
        offset: 0.0,
        direction: 1.0,
        linear: true,
    };
    let mut tx = Tx::new();
    command_packet(&jaw, JointCommand::Position(0.012), &mut tx).unwrap();
    command_packet(&jaw, JointCommand::Current(-0.5), &mut tx).unwrap();
    assert!(command_packet(&jaw, JointCommand::Velocity(f64::NAN), &mut tx).is_err());
    let mut dec = Decoder::new();
    let mut rest = tx.bytes();
    let p = dec.next_packet(&mut rest).unwrap();
    assert_eq!(p.packet_id, PacketId::POSITION);
    assert!((p.f32().unwrap() - 12.0).abs() < 1e-4);
    let p = dec.next_packet(&mut rest).unwrap();
    assert_eq!(p.packet_id, PacketId::CURRENT);
    assert_eq!(p.f32(), Some(-500.0));
}

fn decoded(tx: &Tx) -> Vec<Packet> {
    let mut dec = Decoder::new();
    let mut rest = tx.bytes();
    std::iter::from_fn(|| dec.next_packet(&mut rest)).collect()
}

#[test]
fn torque_commands_go_out_as_torque_after_mode_0x30_and_only_where_configured() {
    let mut cfg = BusConfig::new(Protocol::Bpl, "/dev/null", 115200)
        .joint(BusJoint::new("G", 7))
        .joint(BusJoint {
            direction: -1.0,
            ..BusJoint::new("F", 6)
        })
        .joint(BusJoint::jaw(1));
    let cmds = [
        JointCommand::Torque(2.5),
        JointCommand::Torque(1.25),
        JointCommand::Position(0.01),
    ];
    // current interface: refused, nothing pushed
    let mut armed = [false; MAX_JOINTS];
    let mut tx = Tx::new();
    let e = push_commands(&cfg, &cmds, &mut armed, &mut tx).unwrap_err();
    assert!(e.to_string().contains("torque_interface"), "{e}");
    assert_eq!(tx.len, 0);
    assert!(!bpl_command_kinds(&cfg).torque);

    cfg.torque_interface = TorqueInterface::Torque;
    assert!(bpl_command_kinds(&cfg).torque);
    push_commands(&cfg, &cmds, &mut armed, &mut tx).unwrap();
    let got: Vec<(u8, PacketId, Vec<u8>)> = decoded(&tx)
        .iter()
        .map(|p| (p.device_id, p.packet_id, p.data().to_vec()))
        .collect();
    let f = |v: f32| v.to_le_bytes().to_vec();
    assert_eq!(
        got,
        vec![
            (7, PacketId::MODE, vec![0x30]),
            (7, PacketId::TORQUE, f(2.5)),
            (6, PacketId::MODE, vec![0x30]),
            (6, PacketId::TORQUE, f(-1.25)), // F is reversed on the bus
            (1, PacketId::POSITION, f(10.0)),
        ]
    );
    assert_eq!(&armed[..3], &[true, true, false]);
    // once in torque mode, no MODE again; another kind of command takes a joint out
    let mut tx = Tx::new();
    let cmds2 = [
        JointCommand::Torque(-3.0),
        JointCommand::Current(0.1),
        JointCommand::None,
    ];
    push_commands(&cfg, &cmds2, &mut armed, &mut tx).unwrap();
    let ids: Vec<(u8, PacketId)> = decoded(&tx)
        .iter()
        .map(|p| (p.device_id, p.packet_id))
        .collect();
    assert_eq!(ids, [(7, PacketId::TORQUE), (6, PacketId::CURRENT)]);
    assert_eq!(&armed[..2], &[true, false]);
    // never to the jaws
    let mut tx = Tx::new();
    let e = push_commands(
        &cfg,
        &[
            JointCommand::None,
            JointCommand::None,
            JointCommand::Torque(1.0),
        ],
        &mut armed,
        &mut tx,
    )
    .unwrap_err();
    assert!(
        matches!(e, BusError::Unsupported { ref joint, .. } if joint == "jaw"),
        "{e}"
    );
    assert_eq!(tx.len, 0);
}
