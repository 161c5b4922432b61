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
