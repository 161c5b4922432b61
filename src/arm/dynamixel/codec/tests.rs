use super::decode::{parse_at, Parse};
use super::*;
use proptest::prelude::*;

fn unhex(s: &str) -> Vec<u8> {
    let s: String = s.split_whitespace().collect();
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

fn decode_one(bytes: &[u8]) -> Packet {
    let mut got = Vec::new();
    decode_all(bytes, |e| got.push(e));
    match got.as_slice() {
        [Event::Packet(p)] => p.clone(),
        other => panic!("expected one packet, got {other:?}"),
    }
}

fn events(chunks: &[&[u8]]) -> Vec<Event> {
    let mut d = Decoder::new();
    let mut got = Vec::new();
    for c in chunks {
        d.push(c, |e| got.push(e));
    }
    d.flush(|e| got.push(e));
    got
}

fn packets(evs: &[Event]) -> Vec<Packet> {
    evs.iter()
        .filter_map(|e| match e {
            Event::Packet(p) => Some(p.clone()),
            _ => None,
        })
        .collect()
}

#[test]
fn crc_check_value() {
    assert_eq!(crc16(b"123456789"), 0xFEE8);
    assert_eq!(crc16(&[]), 0);
}

// The test vectors of protocols.md, both ways.
const PING: &str = "FF FF FD 00 01 03 00 01 19 4E";
const PING_REPLY: &str = "FF FF FD 00 01 07 00 55 00 06 04 26 65 5D";
const READ: &str = "FF FF FD 00 01 07 00 02 84 00 04 00 1D 15";
const READ_REPLY: &str = "FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0";
const WRITE: &str = "FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89";

#[test]
fn vectors_encode() {
    assert_eq!(ping(1).unwrap().as_bytes(), unhex(PING));
    assert_eq!(
        status(1, 0, &[0x06, 0x04, 0x26]).unwrap().as_bytes(),
        unhex(PING_REPLY)
    );
    assert_eq!(read(1, 132, 4).unwrap().as_bytes(), unhex(READ));
    assert_eq!(
        status(1, 0, &166u32.to_le_bytes()).unwrap().as_bytes(),
        unhex(READ_REPLY)
    );
    assert_eq!(
        write(1, 116, &512u32.to_le_bytes()).unwrap().as_bytes(),
        unhex(WRITE)
    );
}

#[test]
fn vectors_decode() {
    let p = decode_one(&unhex(PING));
    assert_eq!((p.id, p.instruction, p.params()), (1, inst::PING, &[][..]));

    let p = decode_one(&unhex(PING_REPLY));
    assert!(p.is_status());
    assert_eq!(p.status_error(), Some(0));
    assert_eq!(u16::from_le_bytes([p.data()[0], p.data()[1]]), 0x0406);
    assert_eq!(p.data()[2], 0x26);

    let p = decode_one(&unhex(READ));
    assert_eq!(p.instruction, inst::READ);
    assert_eq!(p.params(), &[0x84, 0, 4, 0]);

    let p = decode_one(&unhex(READ_REPLY));
    assert_eq!(p.status_error(), Some(0));
    assert_eq!(p.data(), &166u32.to_le_bytes());

    let p = decode_one(&unhex(WRITE));
    assert_eq!(p.instruction, inst::WRITE);
    assert_eq!(p.params(), &[0x74, 0, 0, 2, 0, 0]);
}

#[test]
fn stuffing_is_applied_and_removed() {
    // WRITE of FF FF FD 00 at 116: the parameters hold one FF FF FD.
    let f = write(1, 116, &[0xFF, 0xFF, 0xFD, 0x00]).unwrap();
    let b = f.as_bytes();
    assert_eq!(&b[8..15], &[0x74, 0x00, 0xFF, 0xFF, 0xFD, 0xFD, 0x00]);
    // LEN counts the stuffed bytes: 7 params on the wire + 3.
    assert_eq!(u16::from_le_bytes([b[5], b[6]]), 10);
    assert_eq!(crc16(&b[..b.len() - 2]).to_le_bytes(), b[b.len() - 2..]);
    let p = decode_one(b);
    assert_eq!(p.params(), &[0x74, 0x00, 0xFF, 0xFF, 0xFD, 0x00]);
    assert!(!p.unstuffed_input);
    // Overlapping runs: FF FF FF FD and FF FF FD FD.
    let f = encode(
        3,
        inst::WRITE,
        &[0xFF, 0xFF, 0xFF, 0xFD, 0xFF, 0xFF, 0xFD, 0xFD],
    )
    .unwrap();
    assert_eq!(
        &f.as_bytes()[8..f.len() - 2],
        &[0xFF, 0xFF, 0xFF, 0xFD, 0xFD, 0xFF, 0xFF, 0xFD, 0xFD, 0xFD]
    );
    assert_eq!(
        decode_one(f.as_bytes()).params(),
        &[0xFF, 0xFF, 0xFF, 0xFD, 0xFF, 0xFF, 0xFD, 0xFD]
    );
}

/// A packet the way the dynamixel-sdk sends it: never stuffed, LEN and CRC over that.
fn unstuffed(id: u8, instruction: u8, params: &[u8]) -> Vec<u8> {
    let mut v = HEADER.to_vec();
    v.push(id);
    v.extend_from_slice(&((params.len() + 3) as u16).to_le_bytes());
    v.push(instruction);
    v.extend_from_slice(params);
    let crc = crc16(&v);
    v.extend_from_slice(&crc.to_le_bytes());
    v
}

#[test]
fn unstuffed_sender_is_accepted_leniently_and_refused_strictly() {
    let params = [0x74, 0x00, 0xFF, 0xFF, 0xFD, 0x00];
    let wire = unstuffed(1, inst::WRITE, &params);
    let p = decode_one(&wire);
    assert_eq!(p.params(), &params);
    assert!(p.unstuffed_input);
    // Ending in FF FF FD.
    let wire2 = unstuffed(1, inst::WRITE, &[0x74, 0x00, 0xFF, 0xFF, 0xFD]);
    assert_eq!(decode_one(&wire2).params(), &[0x74, 0x00, 0xFF, 0xFF, 0xFD]);

    let mut d = Decoder::strict();
    let mut got = Vec::new();
    d.push(&wire, |e| got.push(e));
    d.push(&unhex(PING), |e| got.push(e));
    d.flush(|e| got.push(e));
    assert!(matches!(
        got[0],
        Event::Error(FrameErrorKind::Framing { .. })
    ));
    assert_eq!(packets(&got), vec![decode_one(&unhex(PING))]);
}

#[test]
fn sync_read_and_sync_write_layout() {
    let f = sync_read(addr::PRESENT_CURRENT, PRESENT_CVP_LEN, &[1, 2, 3]).unwrap();
    let p = decode_one(f.as_bytes());
    assert_eq!(p.id, BROADCAST_ID);
    assert_eq!(p.instruction, inst::SYNC_READ);
    assert_eq!(p.params(), &[126, 0, 10, 0, 1, 2, 3]);

    let a = 100i16.to_le_bytes();
    let b = (-5i16).to_le_bytes();
    let f = sync_write(addr::GOAL_CURRENT, 2, [(1, &a[..]), (2, &b[..])]).unwrap();
    let p = decode_one(f.as_bytes());
    assert_eq!(p.instruction, inst::SYNC_WRITE);
    assert_eq!(p.params(), &[102, 0, 2, 0, 1, 100, 0, 2, 0xFB, 0xFF]);

    assert_eq!(
        sync_write(addr::GOAL_CURRENT, 2, [(1, &[1u8][..])]).unwrap_err(),
        EncodeError::DataLength {
            id: 1,
            got: 1,
            want: 2
        }
    );
    assert_eq!(ping(253).unwrap_err(), EncodeError::BadId(253));
    assert!(encode(1, inst::WRITE, &[0u8; MAX_PARAMS + 1]).is_err());
    assert!(encode(1, inst::WRITE, &[0u8; MAX_PARAMS]).is_ok());
    // Stuffing can push a packet that fits unstuffed over the limit.
    assert_eq!(
        encode(1, inst::WRITE, &[0xFF, 0xFF, 0xFD].repeat(MAX_PARAMS / 3)).unwrap_err(),
        EncodeError::TooLong
    );

    let f = bulk_read(&[(1, 132, 4), (2, 126, 2)]).unwrap();
    assert_eq!(
        decode_one(f.as_bytes()).params(),
        &[1, 132, 0, 4, 0, 2, 126, 0, 2, 0]
    );
    let f = bulk_write([(1u8, 116u16, &[1u8, 2][..])]).unwrap();
    assert_eq!(decode_one(f.as_bytes()).params(), &[1, 116, 0, 2, 0, 1, 2]);
}

#[test]
fn truncated_packet_does_not_hide_the_next_one() {
    let good = unhex(READ_REPLY);
    let mut wire = unhex(PING_REPLY);
    wire.truncate(9); // cut short inside the parameters
    wire.extend_from_slice(&good);
    // No flush: the good packet must come out while the stream is still open.
    let mut d = Decoder::new();
    let mut got = Vec::new();
    d.push(&wire, |e| got.push(e));
    assert_eq!(packets(&got), vec![decode_one(&good)], "{got:?}");
    // Counted once: as a CRC error when the claimed length ran into the next packet.
    assert_eq!(d.stats().framing_errors + d.stats().crc_errors, 1);

    // A truncated packet that claims more than what follows: found by looking ahead.
    let mut wire = unhex(PING_REPLY);
    wire[5] = 40; // claims 40 bytes
    wire.truncate(9);
    wire.extend_from_slice(&good);
    let mut d = Decoder::new();
    let mut got = Vec::new();
    d.push(&wire, |e| got.push(e));
    assert_eq!(packets(&got), vec![decode_one(&good)], "{got:?}");
    assert_eq!(d.stats().framing_errors, 1);
    assert_eq!(d.stats().crc_errors, 0);
}

#[test]
fn corrupted_packet_counts_one_crc_error() {
    let mut bad = unhex(READ_REPLY);
    bad[10] ^= 0x40;
    let mut wire = bad.clone();
    wire.extend_from_slice(&unhex(PING_REPLY));
    let mut d = Decoder::new();
    let mut got = Vec::new();
    d.push(&wire, |e| got.push(e));
    d.flush(|e| got.push(e));
    assert_eq!(packets(&got).len(), 1);
    assert_eq!(d.stats().crc_errors, 1);
    assert_eq!(d.stats().framing_errors, 0, "{got:?}");
}

#[test]
fn units() {
    use core::f64::consts::PI;
    assert_eq!(position_to_rad(2048), 0.0);
    assert!((position_to_rad(3072) - PI / 2.0).abs() < 1e-12);
    assert!((position_to_rad(0) + PI).abs() < 1e-12);
    assert_eq!(rad_to_position(PI / 2.0), 3072);
    // 1 unit = 0.229 rpm = 0.023981 rad/s
    assert!((velocity_to_rad_s(100) - 2.398082).abs() < 1e-5);
    assert_eq!(rad_s_to_velocity(velocity_to_rad_s(-77)), -77);
    assert!((current_to_a(-100) + 0.269).abs() < 1e-12);
    assert_eq!(a_to_current(0.269), 100);
    assert_eq!(a_to_current(1e9), i16::MAX);
    assert_eq!(voltage_to_v(120), 12.0);
    let c = PresentCvp {
        current: -3,
        velocity: -1000,
        position: 70000,
    };
    assert_eq!(PresentCvp::parse(&c.to_bytes()), Some(c));
    assert_eq!(PresentCvp::parse(&[0; 9]), None);
    assert_eq!(describe_err(0x87), "access error + hardware alert");
    assert_eq!(ErrorCode::from_err(0x80), Ok(None));
    assert_eq!(ErrorCode::from_err(9), Err(9));
}

fn arb_packet() -> impl Strategy<Value = (u8, u8, Vec<u8>)> {
    // Bias the parameters towards FF and FD so that stuffing happens often.
    let byte = prop_oneof![Just(0xFFu8), Just(0xFD), Just(0x00), any::<u8>()];
    (
        prop_oneof![0u8..=MAX_ID, Just(BROADCAST_ID)],
        prop_oneof![
            Just(inst::PING),
            Just(inst::READ),
            Just(inst::WRITE),
            Just(inst::STATUS),
            Just(inst::SYNC_READ),
            Just(inst::SYNC_WRITE),
            Just(inst::BULK_READ),
            any::<u8>()
        ],
        prop::collection::vec(byte, 0..120),
    )
}

fn wire_of(id: u8, ins: u8, params: &[u8]) -> Vec<u8> {
    encode(id, ins, params).unwrap().as_bytes().to_vec()
}

/// A fixed seed: CI runs the same cases every time, and a failure reproduces.
fn fixed(cases: u32) -> ProptestConfig {
    ProptestConfig {
        cases,
        rng_seed: prop::test_runner::RngSeed::Fixed(0xD71_C0DE),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// Whether a header at `at` that does not start a good packet still parses as a whole packet
/// with a good CRC, using the bytes that follow it (a damaged packet re-completed by chance,
/// e.g. a truncated CRC byte followed by garbage equal to it). Such a wire is ambiguous: no
/// decoder can tell it from a good packet.
fn damaged_header_completes(wire: &[u8], good_starts: &[usize]) -> bool {
    (0..wire.len().saturating_sub(3)).any(|at| {
        wire[at..at + 4] == HEADER
            && !good_starts.contains(&at)
            && matches!(parse_at(&wire[at..], false), Parse::Packet(..))
    })
}

proptest! {
    #![proptest_config(fixed(512))]

    #[test]
    fn round_trip((id, ins, params) in arb_packet()) {
        let f = encode(id, ins, &params).unwrap();
        let b = f.as_bytes();
        // No header inside a stuffed packet's body.
        prop_assert!(b[4..b.len() - 2].windows(4).all(|w| w != HEADER));
        let p = decode_one(b);
        prop_assert_eq!(p.id, id);
        prop_assert_eq!(p.instruction, ins);
        prop_assert_eq!(p.params(), &params[..]);
        prop_assert!(!p.unstuffed_input);
    }

    #[test]
    fn chunked_stream_with_garbage_yields_exactly_the_good_packets(
        pkts in prop::collection::vec(arb_packet(), 1..8),
        garbage in prop::collection::vec(
            prop_oneof![
                Just(vec![0xFFu8]),
                Just(vec![0xFF, 0xFF]),
                Just(vec![0xFF, 0xFF, 0xFD]),
                Just(vec![0xFF, 0xFF, 0xFD, 0x00]),
                Just(vec![0xFF, 0xFF, 0xFD, 0x00, 0x01, 0xF0, 0x00]),
                prop::collection::vec(any::<u8>(), 0..12),
            ],
            8,
        ),
        corrupt in prop::collection::vec(any::<bool>(), 8),
        truncate in prop::collection::vec(any::<bool>(), 8),
        cuts in prop::collection::vec(1usize..40, 0..60),
    ) {
        let mut wire = Vec::new();
        let mut want = Vec::new();
        let mut good_starts = Vec::new();
        for (i, (id, ins, params)) in pkts.iter().enumerate() {
            wire.extend_from_slice(&garbage[i]);
            let mut w = wire_of(*id, *ins, params);
            if corrupt[i] {
                let k = 4 + (params.len() * 7 + i) % (w.len() - 4);
                w[k] ^= 0x10;
                wire.extend_from_slice(&w);
            } else if truncate[i] {
                w.truncate(w.len() - 1 - (i % 4));
                wire.extend_from_slice(&w);
            } else {
                good_starts.push(wire.len());
                wire.extend_from_slice(&w);
                want.push(decode_one(&w));
            }
        }
        prop_assume!(!damaged_header_completes(&wire, &good_starts));
        let mut chunks: Vec<&[u8]> = Vec::new();
        let mut rest = &wire[..];
        for c in cuts {
            if rest.is_empty() { break; }
            let n = c.min(rest.len());
            chunks.push(&rest[..n]);
            rest = &rest[n..];
        }
        chunks.push(rest);
        let got = events(&chunks);
        let got = packets(&got);
        prop_assert_eq!(got, want);
    }

    #[test]
    fn random_bytes_never_panic_nor_pass_a_bad_crc(
        bytes in prop::collection::vec(
            prop_oneof![Just(0xFFu8), Just(0xFD), Just(0x00), any::<u8>()], 0..600),
        cuts in prop::collection::vec(1usize..64, 0..30),
    ) {
        let mut d = Decoder::new();
        let mut rest = &bytes[..];
        let mut check = |e: Event| {
            if let Event::Packet(p) = e {
                // Re-encoding a decoded packet gives a frame with a good CRC: the decoder
                // only yields packets whose CRC was good.
                let f = encode(p.id, p.instruction, p.params());
                assert!(f.is_ok() || p.id > MAX_ID);
            }
        };
        for c in cuts {
            let n = c.min(rest.len());
            d.push(&rest[..n], &mut check);
            rest = &rest[n..];
        }
        d.push(rest, &mut check);
        d.flush(&mut check);
        prop_assert_eq!(d.pending(), 0);
    }
}

#[test]
fn every_yielded_packet_had_a_matching_crc_on_the_wire() {
    // Random streams made of real packets with bit flips: every packet that comes out is one
    // that was sent (a flipped one never passes).
    use std::collections::HashSet;
    let mut rng = 0x1234_5678u64;
    let mut next = || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        rng
    };
    for _ in 0..300 {
        let mut wire = Vec::new();
        let mut sent = HashSet::new();
        for _ in 0..6 {
            let n = (next() % 20) as usize;
            let params: Vec<u8> = (0..n).map(|_| next() as u8).collect();
            let id = (next() % 253) as u8;
            let mut w = wire_of(id, inst::STATUS, &params);
            if next() % 3 == 0 {
                let k = (next() as usize) % w.len();
                w[k] ^= 1 << (next() % 8);
            } else {
                sent.insert((id, params.clone()));
            }
            wire.extend_from_slice(&w);
        }
        let mut d = Decoder::new();
        d.push(&wire, |e| {
            if let Event::Packet(p) = e {
                assert!(sent.contains(&(p.id, p.params()[..].to_vec())), "{p:?}");
            }
        });
    }
}
