//! Dynamixel codec: encoding and decoding the cycle's SYNC_READ / SYNC_WRITE traffic.

use criterion::{black_box, criterion_group, criterion_main, Criterion, Throughput};
use mavarm::arm::dynamixel::codec::{self, addr, Decoder, Event};

fn bench(c: &mut Criterion) {
    let ids = [1u8, 2, 3, 4, 5, 6, 7];
    let cur: Vec<[u8; 2]> = (0..7i16).map(|i| (i * 37 - 100).to_le_bytes()).collect();

    c.bench_function("dxl encode SYNC_READ 7 servos", |b| {
        b.iter(|| codec::sync_read(addr::PRESENT_CURRENT, 10, black_box(&ids)).unwrap())
    });
    c.bench_function("dxl encode SYNC_WRITE goal current 7 servos", |b| {
        b.iter(|| {
            codec::sync_write(
                addr::GOAL_CURRENT,
                2,
                black_box(&ids)
                    .iter()
                    .zip(cur.iter())
                    .map(|(&id, d)| (id, &d[..])),
            )
            .unwrap()
        })
    });

    // The seven status replies of one SYNC_READ, as they arrive.
    let mut replies = Vec::new();
    for (k, &id) in ids.iter().enumerate() {
        let cvp = codec::PresentCvp {
            current: k as i16 * 11,
            velocity: -(k as i32) * 5,
            position: 2048 + k as i32 * 100,
        };
        replies.extend_from_slice(codec::status(id, 0, &cvp.to_bytes()).unwrap().as_bytes());
    }
    let mut g = c.benchmark_group("dxl decode");
    g.throughput(Throughput::Bytes(replies.len() as u64));
    g.bench_function("7 SYNC_READ replies (147 B)", |b| {
        let mut d = Decoder::new();
        b.iter(|| {
            let mut n = 0;
            d.push(black_box(&replies), |e| {
                if let Event::Packet(p) = e {
                    n += codec::PresentCvp::parse(p.data()).map_or(0, |_| 1);
                }
            });
            assert_eq!(n, 7);
        })
    });
    let sw = codec::sync_write(
        addr::GOAL_CURRENT,
        2,
        ids.iter().zip(cur.iter()).map(|(&id, d)| (id, &d[..])),
    )
    .unwrap();
    let sw = sw.as_bytes().to_vec();
    g.throughput(Throughput::Bytes(sw.len() as u64));
    g.bench_function("SYNC_WRITE goal current 7 servos", |b| {
        let mut d = Decoder::new();
        b.iter(|| {
            let mut n = 0;
            d.push(black_box(&sw), |e| {
                n += matches!(e, Event::Packet(_)) as usize
            });
            assert_eq!(n, 1);
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
