//! Achieved cycle rate of the BPL driver against the emulator, vs the wire-time limit.
//!
//! Alpha 5 (5 devices) at 115200 baud with wire-time pacing. One cycle = read position,
//! velocity and current of every joint, then one CURRENT command per joint. Polled: one
//! REQUEST [POSITION, VELOCITY, CURRENT] per device, all on the wire before the replies
//! (full duplex). Streaming: the devices stream the three packets; the cycle waits for a
//! fresh set.
//!
//! `cargo run --release -p mavarm-sitl --example bpl_rate [seconds]`

use std::sync::{Arc, Mutex};
use std::time::Instant;

use mavarm::arm::bpl::codec::{self, PacketId, MAX_WIRE};
use mavarm::arm::bpl::BplBus;
use mavarm::arm::{ArmBus, ArmMode, ArmState, BusConfig, BusJoint, JointCommand, Protocol};
use mavarm_sitl::bpl_device::{BplEmulator, BplLink};
use mavarm_sitl::io::{SimArm, SimDevice, WireFaults};

const BAUD: u32 = 115_200;
const IDS: [u8; 5] = [5, 4, 3, 2, 1];

fn wire_len(f: impl FnOnce(&mut [u8]) -> Result<usize, codec::EncodeError>) -> usize {
    let mut b = [0u8; MAX_WIRE];
    f(&mut b).expect("encode")
}

fn config(path: &std::path::Path, stream_hz: f64) -> BusConfig {
    BusConfig {
        protocol: Protocol::Bpl,
        port: path.to_string_lossy().into_owned(),
        baud: BAUD,
        half_duplex: false,
        read_timeout_s: 0.05,
        reconnect_backoff_max_s: 1.0,
        stream_rate_hz: stream_hz,
        reply_spin_s: 0.0,
        safe_mode: ArmMode::Hold,
        joints: IDS
            .iter()
            .map(|&id| BusJoint {
                name: format!("j{id}"),
                device_id: id,
                scale: 1.0,
                offset: 0.0,
                direction: 1.0,
                linear: id == 1,
            })
            .collect(),
        ..Default::default()
    }
}

struct Run {
    cycles: u64,
    fresh: u64,
    secs: f64,
}

async fn run(path: &std::path::Path, stream_hz: f64, secs: f64) -> anyhow::Result<Run> {
    let mut bus = BplBus::open(&config(path, stream_hz)).await?;
    bus.set_mode(ArmMode::Enabled).await?;
    let mut s = ArmState::default();
    // Warm up (and let a stream settle).
    for _ in 0..5 {
        bus.read_state(&mut s).await?;
    }
    let cmds = [JointCommand::Current(0.1); 5];
    let t0 = Instant::now();
    let (mut cycles, mut fresh) = (0, 0);
    while t0.elapsed().as_secs_f64() < secs {
        bus.read_state(&mut s).await?;
        bus.write(&cmds).await?;
        cycles += 1;
        fresh += u64::from(s.all_fresh());
    }
    let secs = t0.elapsed().as_secs_f64();
    println!("  driver stats: {:?}", bus.stats());
    Ok(Run {
        cycles,
        fresh,
        secs,
    })
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    let secs: f64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(5.0);
    let mut arm = SimArm::default();
    for id in IDS {
        arm.devices
            .push(SimDevice::new(id, format!("j{id}"), id == 1));
    }
    let arm = Arc::new(Mutex::new(arm));
    let dir = std::env::temp_dir().join(format!("mavarm-bpl-rate-{}", std::process::id()));
    let emu = BplEmulator::new(arm.clone(), BAUD, WireFaults::default(), 1);
    let link = BplLink::start(dir.join("alpha5"), emu)?;

    let n = IDS.len();
    let request = wire_len(|o| codec::encode_request(1, &[PacketId::POSITION; 3], o));
    let reply = wire_len(|o| codec::encode_f32(1, PacketId::POSITION, 1.0, o));
    let command = wire_len(|o| codec::encode_f32(1, PacketId::CURRENT, 100.0, o));
    let (req_b, rep_b, cmd_b) = (n * request, 3 * n * reply, n * command);
    let byte_s = codec::wire_time_s(1, BAUD);
    // Every byte of the cycle one after the other (the bound on a shared line).
    let serial_hz = 1.0 / ((req_b + rep_b + cmd_b) as f64 * byte_s);
    // Full duplex critical path: commands, then the first request, then all the replies.
    let duplex_hz = 1.0 / ((cmd_b + request + rep_b) as f64 * byte_s);
    println!(
        "Alpha 5 at {BAUD} baud, per cycle: requests {req_b} B, replies {rep_b} B, commands {cmd_b} B"
    );
    println!(
        "wire-time limits: all bytes in series {serial_hz:.1} Hz; full-duplex critical path {duplex_hz:.1} Hz"
    );

    println!("polled ({secs} s):");
    let r = run(link.path(), 0.0, secs).await?;
    let hz = r.cycles as f64 / r.secs;
    println!(
        "  {} cycles, {} all fresh, {hz:.1} Hz = {:.1}% of the full-duplex limit, {:.1}% of the serial limit",
        r.cycles,
        r.fresh,
        100.0 * hz / duplex_hz,
        100.0 * hz / serial_hz
    );

    // Streaming: 3 f32 packets per device per beat; the line carries at most this rate.
    let stream_limit = 1.0 / (rep_b as f64 * byte_s);
    let stream_hz = stream_limit.floor().min(255.0);
    println!("streaming at {stream_hz} Hz ({secs} s), line limit {stream_limit:.1} Hz:");
    let r = run(link.path(), stream_hz, secs).await?;
    let hz = r.fresh as f64 / r.secs;
    println!(
        "  {} cycles, {} all fresh: {hz:.1} fresh sets/s = {:.1}% of the line limit",
        r.cycles,
        r.fresh,
        100.0 * hz / stream_limit
    );
    println!("emulator: {:?}", link.stats());
    link.stop().await?;
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
