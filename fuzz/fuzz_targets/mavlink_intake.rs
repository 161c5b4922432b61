//! Fuzz the MAVLink intake: arbitrary bytes in arbitrary chunks through the frame parser (with
//! or without a signing key), every frame it finds handed to the component, the component
//! polled. Never a panic; the parser accounts for every frame it returns; every frame returned
//! was on the wire; and everything the component sends back parses as a good frame.
#![no_main]

use std::sync::Arc;
use std::time::{Duration, Instant};

use libfuzzer_sys::fuzz_target;
use mavarm::link::component::{channels, Component, ComponentConfig};
use mavarm::link::frame::FrameParser;
use mavarm::link::signing::{LinkSigner, SignClock, SigningKey};

fuzz_target!(|input: &[u8]| {
    let Some((&mode, bytes)) = input.split_first() else {
        return;
    };
    let step = 1 + (mode & 0x3f) as usize * 5;
    let datagrams = mode & 0x40 != 0;
    let signer = (mode & 0x80 != 0).then(|| {
        let clock = Arc::new(SignClock::with_base(1, Vec::new()));
        LinkSigner::new(SigningKey([7; 32]), 1, mode & 1 != 0, clock)
    });
    let mut parser = FrameParser::with_signing(signer);
    let (side, _runtime) = channels(8);
    let t0 = Instant::now();
    let (mut c, _) = Component::new(ComponentConfig::default(), side, t0);
    let mut returned = 0u64;
    for (i, chunk) in bytes.chunks(step).enumerate() {
        let now = t0 + Duration::from_millis(i as u64 * 7);
        parser.push(chunk);
        while let Some(f) = parser.next_frame() {
            returned += 1;
            let raw = parser.last_frame();
            assert!(bytes.windows(raw.len()).any(|w| w == raw));
            c.handle(0, f, now);
        }
        if datagrams {
            parser.finish();
        }
        c.poll(now);
        for o in c.take_outgoing() {
            let mut back = FrameParser::new();
            back.push(&o.bytes);
            // one whole frame with a good CRC (an ACK of a command our dialect does not know
            // is undecodable to our own typed parser, but well formed)
            let frames = back.drain();
            back.finish();
            assert_eq!(frames.len(), 1, "{:?}", back.counters);
            assert_eq!(back.counters.rejected_frames(), 0, "{:?}", back.counters);
            assert_eq!(back.counters.junk_bytes, 0, "{:?}", back.counters);
        }
    }
    assert_eq!(parser.counters.frames_ok, returned);
});
