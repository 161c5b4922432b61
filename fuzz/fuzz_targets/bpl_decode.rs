//! Fuzz the BPL streaming decoder and the report decoder with arbitrary bytes and chunkings.
#![no_main]

use libfuzzer_sys::fuzz_target;
use mavarm::arm::bpl::codec::{self, Decoder, MAX_DATA, MAX_PACKET, MAX_WIRE};

fuzz_target!(|input: &[u8]| {
    let Some((&split, bytes)) = input.split_first() else {
        return;
    };
    let step = 1 + split as usize % 64;
    let mut dec = Decoder::new();
    let mut events = 0u64;
    for chunk in bytes.chunks(step) {
        let mut rest = chunk;
        while let Some(ev) = dec.next_event(&mut rest) {
            events += 1;
            if let Ok(p) = ev {
                assert!(p.data().len() <= MAX_DATA);
                // Only frames that were really on the wire come out, with a good CRC.
                let mut w = [0u8; MAX_WIRE];
                let n = p.encode(&mut w).expect("re-encode");
                assert!(bytes.windows(n).any(|win| win == &w[..n]));
                let mut raw = [0u8; MAX_PACKET];
                let m =
                    codec::build_raw(p.device_id, p.packet_id, p.data(), &mut raw).expect("raw");
                assert_eq!(codec::parse_raw(&raw[..m]), Ok(p));
            }
        }
    }
    assert!(dec.packets() + dec.crc_errors() + dec.framing_errors() <= events);
    let report = mavarm::arm::bpl::decode_report(bytes);
    assert!(report.len() as u64 <= events + 1);
});
