use super::*;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};

fn hex(s: &str) -> Vec<u8> {
    s.split_whitespace()
        .map(|b| u8::from_str_radix(b, 16).unwrap())
        .collect()
}

fn decode_all(dec: &mut Decoder, bytes: &[u8]) -> Vec<Packet> {
    let mut out = Vec::new();
    let mut rest = bytes;
    while let Some(p) = dec.next_packet(&mut rest) {
        out.push(p);
    }
    out
}

#[test]
fn crc_check_value() {
    assert_eq!(crc8(b"123456789"), 0x7B);
    assert_eq!(crc8(&[]), 0xFF);
}

#[test]
fn cobs_vector() {
    let src = hex("23 00 D4 81 00 FA");
    let mut out = [0u8; 16];
    let n = cobs_encode(&src, &mut out).unwrap();
    assert_eq!(&out[..n], hex("02 23 03 D4 81 02 FA").as_slice());
    let mut back = [0u8; 16];
    let m = cobs_decode(&out[..n], &mut back).unwrap();
    assert_eq!(&back[..m], src.as_slice());
}

#[test]
fn position_vector_encode_and_decode() {
    let wire = hex("09 9E EF 83 40 03 01 08 B8 00");
    let mut out = [0u8; MAX_WIRE];
    let n = encode_f32(0x01, PacketId::POSITION, 4.123, &mut out).unwrap();
    assert_eq!(&out[..n], wire.as_slice());

    let mut dec = Decoder::new();
    let got = decode_all(&mut dec, &wire);
    assert_eq!(got.len(), 1);
    assert_eq!(got[0].device_id, 0x01);
    assert_eq!(got[0].packet_id, PacketId::POSITION);
    assert_eq!(got[0].f32(), Some(4.123));
    assert_eq!(dec.crc_errors() + dec.framing_errors(), 0);
}

/// The vectors of protocols.md, "BPL over UDP" (the first three from Reach's own encoder).
#[test]
fn udp_section_vectors_encode_and_decode() {
    let mut out = [0u8; MAX_WIRE];
    let wire = hex("06 03 60 ff 05 1b 00");
    let n = encode_request(BROADCAST, &[PacketId::POSITION], &mut out).unwrap();
    assert_eq!(&out[..n], wire.as_slice());
    let p = decode_frame(&wire[..wire.len() - 1]).unwrap();
    assert_eq!(
        (p.device_id, p.packet_id, p.data()),
        (0xFF, PacketId::REQUEST, &[0x03][..])
    );

    let wire = hex("06 d8 60 0d 05 ba 00");
    let n = encode_request(0x0D, &[PacketId::FORCE_TORQUE], &mut out).unwrap();
    assert_eq!(&out[..n], wire.as_slice());
    let p = decode_frame(&wire[..wire.len() - 1]).unwrap();
    assert_eq!(
        (p.device_id, p.packet_id, p.data()),
        (0x0D, PacketId::REQUEST, &[0xD8][..])
    );

    let wire = hex("09 cd cc 4c 3e 02 02 08 da 00");
    let n = encode_f32(0x02, PacketId::VELOCITY, 0.2, &mut out).unwrap();
    assert_eq!(&out[..n], wire.as_slice());
    let p = decode_frame(&wire[..wire.len() - 1]).unwrap();
    assert_eq!(
        (p.device_id, p.packet_id, p.f32()),
        (0x02, PacketId::VELOCITY, Some(0.2))
    );

    let wire = hex("09 cd cc cc 3d 03 02 08 e3 00");
    let n = encode_f32(0x02, PacketId::POSITION, 0.1, &mut out).unwrap();
    assert_eq!(&out[..n], wire.as_slice());
    let p = decode_frame(&wire[..wire.len() - 1]).unwrap();
    assert_eq!(
        (p.device_id, p.packet_id, p.f32()),
        (0x02, PacketId::POSITION, Some(0.1))
    );
}

fn split(dec: &mut Decoder, datagram: &[u8]) -> (Vec<Packet>, DatagramTail) {
    let mut got = Vec::new();
    let tail = split_datagram(dec, datagram, |p| got.push(p));
    (got, tail)
}

#[test]
fn a_datagram_of_several_packets_and_one_of_one() {
    let a = hex("09 cd cc 4c 3e 02 02 08 da 00");
    let b = hex("09 cd cc cc 3d 03 02 08 e3 00");
    let c = hex("06 03 60 ff 05 1b 00");
    let mut dec = Decoder::new();
    let many: Vec<u8> = [a.clone(), b.clone(), c.clone()].concat();
    let (got, tail) = split(&mut dec, &many);
    let ids: Vec<_> = got.iter().map(|p| p.packet_id).collect();
    assert_eq!(
        ids,
        [PacketId::VELOCITY, PacketId::POSITION, PacketId::REQUEST]
    );
    assert_eq!(
        tail,
        DatagramTail {
            packets: 3,
            rejected: 0,
            truncated: 0
        }
    );
    let (got, tail) = split(&mut dec, &b);
    assert_eq!(got.len(), 1);
    assert_eq!(got[0].f32(), Some(0.1));
    assert_eq!(tail.packets, 1);
    assert_eq!(dec.crc_errors() + dec.framing_errors(), 0);
}

#[test]
fn garbage_between_packets_yields_exactly_the_good_packets() {
    let a = hex("09 cd cc 4c 3e 02 02 08 da 00");
    let b = hex("09 cd cc cc 3d 03 02 08 e3 00");
    let mut bad_crc = b.clone();
    bad_crc[8] ^= 0x01;
    let datagram: Vec<u8> = [
        hex("13 37 42 00"), // junk ending in a delimiter
        a.clone(),
        hex("00 00"), // idle delimiters
        bad_crc,
        hex("ff fe fd"), // junk glued to the front of the next frame
        b.clone(),
        hex("05 01 02"), // a partial packet at the end
    ]
    .concat();
    let mut dec = Decoder::new();
    let (got, tail) = split(&mut dec, &datagram);
    let vals: Vec<_> = got.iter().map(|p| (p.packet_id, p.f32())).collect();
    assert_eq!(
        vals,
        [
            (PacketId::VELOCITY, Some(0.2)),
            (PacketId::POSITION, Some(0.1))
        ]
    );
    assert_eq!(tail.truncated, 3);
    assert!(tail.rejected >= 3, "{tail:?}");
    assert!(dec.crc_errors() >= 1);
    // The partial tail is not carried over: the rest of its packet in the next datagram is
    // junk on its own, and a good packet after it still comes out.
    let rest: Vec<u8> = [hex("03 60 ff 05 1b 00"), a].concat();
    let (got, tail) = split(&mut dec, &rest);
    assert_eq!(got.len(), 1, "{got:?}");
    assert_eq!(got[0].packet_id, PacketId::VELOCITY);
    assert_eq!(tail.truncated, 0);
}

#[test]
fn torque_mode_and_packet_are_named() {
    assert_eq!(Mode::from_u8(0x30), Some(Mode::Torque));
    assert_eq!(PacketId::TORQUE.name(), Some("TORQUE"));
    assert_eq!(PacketId(0x0B), PacketId::TORQUE);
}

#[test]
fn request_vector_encode_and_decode() {
    let wire = hex("06 03 60 01 05 52 00");
    let mut out = [0u8; MAX_WIRE];
    let n = encode_request(0x01, &[PacketId::POSITION], &mut out).unwrap();
    assert_eq!(&out[..n], wire.as_slice());
    let p = decode_frame(&wire[..wire.len() - 1]).unwrap();
    assert_eq!(p.device_id, 1);
    assert_eq!(p.packet_id, PacketId::REQUEST);
    assert_eq!(p.data(), &[0x03]);
}

#[test]
fn names_and_modes() {
    assert_eq!(PacketId::REQUEST.name(), Some("REQUEST"));
    assert_eq!(PacketId(0xD8).name(), Some("FORCE_TORQUE"));
    assert_eq!(PacketId(0x77).name(), None);
    assert_eq!(Mode::from_u8(0x1D), Some(Mode::PositionHold));
    assert_eq!(Mode::from_u8(0x26), Some(Mode::Passive));
    assert_eq!(Mode::from_u8(0x05), None);
    assert!(Mode::Passive.ignores_control() && Mode::Disable.ignores_control());
    assert!(!Mode::PositionHold.ignores_control());
}

#[test]
fn typed_helpers() {
    let mut out = [0u8; MAX_WIRE];
    let n = encode_heartbeat_set(3, &[PacketId::POSITION, PacketId::VELOCITY], &mut out).unwrap();
    let p = decode_frame(&out[..n - 1]).unwrap();
    assert_eq!(p.data(), &[3, 2, 0, 0, 0, 0, 0, 0, 0, 0]);
    assert!(encode_request(1, &[], &mut out).is_err());
    assert!(encode_request(1, &[PacketId::MODE; 11], &mut out).is_err());
    let n = encode_limits(2, PacketId::CURRENT_LIMITS, 1500.0, -1500.0, &mut out).unwrap();
    let p = decode_frame(&out[..n - 1]).unwrap();
    assert_eq!(parse_limits(p.data()), Some((1500.0, -1500.0)));
    let ft = [1.0, -2.0, 3.5, 0.25, -0.5, 9.0];
    let n = encode_f32s(0x0D, PacketId::FORCE_TORQUE, &ft, &mut out).unwrap();
    let p = decode_frame(&out[..n - 1]).unwrap();
    assert_eq!(parse_force_torque(p.data()), Some(ft));
    assert_eq!(parse_number(&1234.0f32.to_le_bytes()), Some(1234));
    assert_eq!(parse_status_flags(&[3, 0, 0, 0]), Some(3));
    assert_eq!(parse_software_version(&[1, 12, 5]), Some([1, 12, 5]));
    // units
    assert!((motion_to_si(25.0, true) - 0.025).abs() < 1e-12);
    assert_eq!(motion_to_si(1.5, false), 1.5);
    assert_eq!(motion_from_si(0.025, true), 25.0);
    assert!((current_to_si(1500.0) - 1.5).abs() < 1e-12);
    assert_eq!(current_from_si(-0.25), -250.0);
    assert!(encode_packet(1, PacketId::MODE, &[0; MAX_DATA + 1], &mut out).is_err());
    let mut small = [0u8; 4];
    assert!(encode_f32(1, PacketId::POSITION, 1.0, &mut small).is_err());
}

#[test]
fn specific_errors_are_named() {
    // CRC flipped on the position vector.
    let mut wire = hex("09 9E EF 83 40 03 01 08 B9");
    assert!(matches!(
        decode_frame(&wire),
        Err(FrameError::Crc {
            computed: 0xB8,
            received: 0xB9
        })
    ));
    wire[8] = 0xB8;
    wire[7] = 0x07; // LENGTH
    assert!(matches!(
        decode_frame(&wire),
        Err(FrameError::LengthMismatch {
            field: 7,
            actual: 8
        })
    ));
    assert!(matches!(
        decode_frame(&hex("09 9E EF")),
        Err(FrameError::Cobs(CobsError::Truncated { .. }))
    ));
    assert!(matches!(
        decode_frame(&hex("02 01 02 02")),
        Err(FrameError::TooShort { len: 3 })
    ));
}

#[test]
fn truncated_frame_does_not_eat_the_next_one() {
    let good = hex("09 9E EF 83 40 03 01 08 B8 00");
    let mut bytes = hex("09 9E EF 83"); // lost tail and delimiter
    bytes.extend_from_slice(&good);
    let mut dec = Decoder::new();
    let mut rest = bytes.as_slice();
    let first = dec.next_event(&mut rest).unwrap();
    assert!(first.is_err());
    let second = dec.next_event(&mut rest).unwrap().unwrap();
    assert_eq!(second.f32(), Some(4.123));
    assert!(dec.next_event(&mut rest).is_none());
    assert_eq!(dec.framing_errors() + dec.crc_errors(), 1);
}

#[test]
fn long_garbage_slides_and_the_next_frame_survives() {
    let mut bytes = vec![0x5Au8; 500];
    bytes.extend_from_slice(&hex("09 9E EF 83 40 03 01 08 B8 00"));
    let mut dec = Decoder::new();
    let got = decode_all(&mut dec, &bytes);
    assert_eq!(got.len(), 1);
    assert_eq!(got[0].f32(), Some(4.123));
    assert_eq!(dec.framing_errors(), 1);
}

fn arb_packet() -> impl Strategy<Value = Packet> {
    (
        any::<u8>(),
        any::<u8>(),
        prop::collection::vec(prop_oneof![Just(0u8), any::<u8>()], 0..=MAX_DATA),
    )
        .prop_map(|(d, id, data)| Packet::new(d, PacketId(id), &data).unwrap())
}

fn wire_of(p: &Packet) -> Vec<u8> {
    let mut out = [0u8; MAX_WIRE];
    let n = p.encode(&mut out).unwrap();
    out[..n].to_vec()
}

/// Junk placed between good frames; each kind provably yields no packet of its own.
#[derive(Debug, Clone)]
enum Junk {
    /// 1 to 4 non-zero bytes and a delimiter: too short to be a packet.
    Short(Vec<u8>),
    /// The head of a frame whose tail and delimiter were lost.
    Truncated(Packet, usize),
    /// A whole frame with one bit flipped in its raw packet (the CRC always catches it).
    Flipped(Packet, usize, u8),
    /// A long run of non-zero bytes without a delimiter.
    Run(Vec<u8>),
}

fn arb_junk() -> impl Strategy<Value = Junk> {
    prop_oneof![
        prop::collection::vec(1u8..=255, 1..=4).prop_map(Junk::Short),
        (arb_packet(), any::<usize>()).prop_map(|(p, k)| Junk::Truncated(p, k)),
        (arb_packet(), any::<usize>(), 0u8..8).prop_map(|(p, k, b)| Junk::Flipped(p, k, b)),
        prop::collection::vec(1u8..=255, 1..300).prop_map(Junk::Run),
    ]
}

fn junk_bytes(j: &Junk) -> Vec<u8> {
    match j {
        Junk::Short(v) => {
            let mut v = v.clone();
            v.push(0);
            v
        }
        Junk::Truncated(p, k) => {
            let w = wire_of(p);
            let keep = 1 + k % (w.len() - 2); // 1 ..= encoded len - 1
            w[..keep].to_vec()
        }
        Junk::Flipped(p, k, bit) => {
            let mut raw = [0u8; MAX_PACKET];
            let n = build_raw(p.device_id, p.packet_id, p.data(), &mut raw).unwrap();
            raw[k % n] ^= 1 << bit;
            let mut out = [0u8; MAX_WIRE];
            let m = encode_raw(&raw[..n], &mut out).unwrap();
            out[..m].to_vec()
        }
        Junk::Run(v) => v.clone(),
    }
}

fn chunked(bytes: &[u8], cuts: &[usize]) -> Vec<Vec<u8>> {
    let mut chunks = Vec::new();
    let mut at = 0;
    for c in cuts {
        if at >= bytes.len() {
            break;
        }
        let n = 1 + c % 70;
        let end = (at + n).min(bytes.len());
        chunks.push(bytes[at..end].to_vec());
        at = end;
    }
    if at < bytes.len() {
        chunks.push(bytes[at..].to_vec());
    }
    chunks
}

fn fixed(cases: u32) -> Config {
    Config {
        cases,
        rng_seed: RngSeed::Fixed(0xB91_C0DE),
        failure_persistence: None,
        ..Config::default()
    }
}

proptest! {
    #![proptest_config(fixed(512))]

    #[test]
    fn round_trip(p in arb_packet()) {
        let w = wire_of(&p);
        prop_assert_eq!(*w.last().unwrap(), 0);
        prop_assert!(w[..w.len() - 1].iter().all(|&b| b != 0));
        prop_assert!(w.len() <= MAX_WIRE);
        let q = decode_frame(&w[..w.len() - 1]).unwrap();
        prop_assert_eq!(q, p);
        let mut dec = Decoder::new();
        prop_assert_eq!(decode_all(&mut dec, &w), vec![p]);
    }

    #[test]
    fn stream_with_junk_yields_exactly_the_good_frames(
        items in prop::collection::vec((arb_packet(), prop::option::of(arb_junk())), 1..12),
        cuts in prop::collection::vec(any::<usize>(), 0..80),
    ) {
        let mut bytes = Vec::new();
        let mut expected = Vec::new();
        let mut junk_count = 0u64;
        for (p, junk) in &items {
            if let Some(j) = junk {
                bytes.extend(junk_bytes(j));
                junk_count += 1;
            }
            bytes.extend(wire_of(p));
            expected.push(*p);
        }
        let mut dec = Decoder::new();
        let mut got = Vec::new();
        for c in chunked(&bytes, &cuts) {
            got.extend(decode_all(&mut dec, &c));
        }
        prop_assert_eq!(&got, &expected);
        // Every junk item is reported once (a run of junk glued to a frame counts once).
        prop_assert!(dec.crc_errors() + dec.framing_errors() <= junk_count);
        prop_assert_eq!(dec.packets(), expected.len() as u64);
        for (_, j) in &items {
            if let Some(Junk::Flipped(..)) = j {
                prop_assert!(dec.crc_errors() + dec.framing_errors() >= 1);
            }
        }
    }

    #[test]
    fn random_bytes_never_panic_nor_yield_bad_frames(
        bytes in prop::collection::vec(prop_oneof![3 => any::<u8>(), 1 => Just(0u8)], 0..2000),
        cuts in prop::collection::vec(any::<usize>(), 0..40),
    ) {
        let mut dec = Decoder::new();
        for c in chunked(&bytes, &cuts) {
            let mut rest = c.as_slice();
            while let Some(ev) = dec.next_event(&mut rest) {
                if let Ok(p) = ev {
                    // A packet only comes out if its exact frame (good CRC, good length) and a
                    // delimiter were on the wire.
                    let w = wire_of(&p);
                    prop_assert!(bytes.windows(w.len()).any(|win| win == w.as_slice()));
                    let mut raw = [0u8; MAX_PACKET];
                    let n = build_raw(p.device_id, p.packet_id, p.data(), &mut raw).unwrap();
                    prop_assert_eq!(parse_raw(&raw[..n]), Ok(p));
                }
            }
        }
    }
}
