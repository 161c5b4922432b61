//! Codec throughput: BPL frame decoding (streaming decoder) and encoding.

use criterion::{black_box, criterion_group, criterion_main, Criterion, Throughput};
use mavarm::arm::bpl::codec::{self, Decoder, PacketId, MAX_WIRE};

/// A capture-like stream: float replies of 5 devices, some 6-float and request frames.
fn bpl_stream(frames: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(frames * 14);
    let mut buf = [0u8; MAX_WIRE];
    for i in 0..frames {
        let dev = 1 + (i % 5) as u8;
        let n = match i % 8 {
            0 => codec::encode_f32s(
                0x0D,
                PacketId::FORCE_TORQUE,
                &[1.0, 2.0, 0.0, -1.5, 0.25, 3.0],
                &mut buf,
            ),
            1 => codec::encode_request(
                dev,
                &[PacketId::POSITION, PacketId::VELOCITY, PacketId::CURRENT],
                &mut buf,
            ),
            k => codec::encode_f32(dev, PacketId(k as u8 % 3 + 2), i as f32 * 0.001, &mut buf),
        }
        .expect("encode");
        out.extend_from_slice(&buf[..n]);
    }
    out
}

fn decode(c: &mut Criterion) {
    let stream = bpl_stream(10_000);
    let mut g = c.benchmark_group("bpl_decode");
    g.throughput(Throughput::Bytes(stream.len() as u64));
    g.bench_function("stream", |b| {
        b.iter(|| {
            let mut dec = Decoder::new();
            let mut rest = black_box(stream.as_slice());
            let mut n = 0usize;
            while let Some(p) = dec.next_packet(&mut rest) {
                n += p.data().len();
            }
            black_box(n)
        })
    });
    g.finish();
}

fn encode(c: &mut Criterion) {
    let mut g = c.benchmark_group("bpl_encode");
    g.throughput(Throughput::Elements(1));
    let mut buf = [0u8; MAX_WIRE];
    g.bench_function("position_f32", |b| {
        b.iter(|| {
            codec::encode_f32(black_box(3), PacketId::POSITION, black_box(1.234), &mut buf)
                .expect("encode")
        })
    });
    g.bench_function("request_3_ids", |b| {
        b.iter(|| {
            codec::encode_request(
                black_box(3),
                &[PacketId::POSITION, PacketId::VELOCITY, PacketId::CURRENT],
                &mut buf,
            )
            .expect("encode")
        })
    });
    g.finish();
}

criterion_group!(benches, decode, encode);
criterion_main!(benches);
