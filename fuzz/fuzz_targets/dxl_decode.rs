//! Fuzz the Dynamixel streaming decoder: arbitrary bytes in arbitrary chunks never panic, every
//! packet that comes out re-encodes to a frame with a good CRC that decodes to the same packet,
//! and the report builder copes with anything.
#![no_main]

use libfuzzer_sys::fuzz_target;
use mavarm::arm::dynamixel::codec::{self, Decoder, Event};

fuzz_target!(|data: &[u8]| {
    let (cuts, bytes) = data.split_at(data.len().min(8));
    let mut d = Decoder::new();
    let mut rest = bytes;
    let mut check = |e: Event| {
        if let Event::Packet(p) = e {
            if p.id <= codec::MAX_ID || p.id == codec::BROADCAST_ID {
                if let Ok(f) = codec::encode(p.id, p.instruction, p.params()) {
                    let mut again = None;
                    codec::decode_all(f.as_bytes(), |e| {
                        if let Event::Packet(q) = e {
                            again = Some(q)
                        }
                    });
                    assert_eq!(again.as_ref(), Some(&p));
                }
            }
        }
    };
    for &c in cuts {
        let n = (c as usize % 64 + 1).min(rest.len());
        d.push(&rest[..n], &mut check);
        rest = &rest[n..];
    }
    d.push(rest, &mut check);
    d.flush(&mut check);
    assert_eq!(d.pending(), 0);
    let _ = mavarm::arm::dynamixel::decode_report(bytes);
});
