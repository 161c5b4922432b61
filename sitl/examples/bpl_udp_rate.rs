//! Achieved cycle rate of the BPL driver over UDP against the emulator on loopback.
//!
//! Bravo 7 (7 devices). One cycle = one datagram out (7 CURRENT commands + one REQUEST to
//! 0xFF for POSITION, VELOCITY, CURRENT), then the 21 replies (one datagram each) until every
//! joint is fresh, then the read. Run with the emulator's turnaround model on (the default
//! 2.5 ms: the limit is 1 / 2.5 ms = 400 cycles/s) and off (how fast the driver and the
//! emulator go by themselves). The command latency is from just before `write` to the moment
//! the emulator received that datagram.
//!
//! `cargo run --release -p mavarm-sitl --example bpl_udp_rate [seconds]`

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavarm::arm::bpl::BplUdpBus;
use mavarm::arm::{ArmBus, ArmMode, ArmState, BusConfig, BusJoint, JointCommand};
use mavarm_sitl::bpl_device::{BplEmulator, BplUdpServer, EmuStats, UDP_TURNAROUND};
use mavarm_sitl::io::{SimArm, SimDevice, WireFaults};

const IDS: [u8; 7] = [7, 6, 5, 4, 3, 2, 1];

struct Run {
    cycles: u64,
    fresh: u64,
    secs: f64,
    latency: Vec<f64>,
}

fn pct(v: &mut [f64], p: usize) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_unstable_by(f64::total_cmp);
    v[((v.len() - 1) * p + 50) / 100]
}

async fn run(turnaround: Duration, secs: f64) -> anyhow::Result<Run> {
    let mut arm = SimArm::default();
    for id in IDS {
        arm.devices
            .push(SimDevice::new(id, format!("j{id}"), id == 1));
    }
    let arm = Arc::new(Mutex::new(arm));
    let emu =
        BplEmulator::new(arm, 115_200, WireFaults::default(), 1).with_udp_turnaround(turnaround);
    let server = BplUdpServer::start("127.0.0.1:0".parse()?, emu).await?;
    let mut cfg = BusConfig::udp(server.addr().to_string());
    cfg.bind = "127.0.0.1:0".into();
    cfg.read_timeout_s = 0.05;
    for id in IDS {
        cfg.joints.push(if id == 1 {
            BusJoint::jaw(1)
        } else {
            BusJoint::new(&format!("j{id}"), id)
        });
    }
    let mut bus = BplUdpBus::open(&cfg).await?;
    bus.set_mode(ArmMode::Enabled).await?;
    let mut s = ArmState::default();
    for _ in 0..5 {
        bus.read_state(&mut s).await?;
    }
    let cmds = [JointCommand::Current(0.1); 7];
    let stats = |srv: &BplUdpServer| -> EmuStats { srv.stats() };
    let mut latency = Vec::new();
    let t0 = Instant::now();
    let (mut cycles, mut fresh) = (0u64, 0u64);
    while t0.elapsed().as_secs_f64() < secs {
        let before = stats(&server).last_command_at;
        let w = Instant::now();
        bus.write(&cmds).await?;
        bus.settle().await?;
        bus.read_state(&mut s).await?;
        // The settle waited for the replies, so the emulator has long seen the commands.
        if let Some(at) = stats(&server).last_command_at {
            if Some(at) != before && at >= w {
                latency.push((at - w).as_secs_f64());
            }
        }
        cycles += 1;
        fresh += u64::from(s.all_fresh());
    }
    let secs = t0.elapsed().as_secs_f64();
    println!("  driver stats: {:?}", bus.stats());
    println!("  emulator: {:?}", server.stats());
    drop(bus);
    server.stop().await?;
    Ok(Run {
        cycles,
        fresh,
        secs,
        latency,
    })
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    let secs: f64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(5.0);
    for (label, t) in [
        ("turnaround model on", UDP_TURNAROUND),
        ("turnaround model off", Duration::ZERO),
    ] {
        println!("Bravo 7 over UDP loopback, {label} ({:?}), {secs} s:", t);
        let mut r = run(t, secs).await?;
        let hz = r.fresh as f64 / r.secs;
        let limit = if t.is_zero() {
            String::new()
        } else {
            let l = 1.0 / t.as_secs_f64();
            format!(" = {:.1}% of the model's limit {l:.0} Hz", 100.0 * hz / l)
        };
        let (p50, p99) = (pct(&mut r.latency, 50), pct(&mut r.latency, 99));
        println!(
            "  {} cycles, {} with every joint fresh: {hz:.1} fresh cycles/s{limit}",
            r.cycles, r.fresh
        );
        println!(
            "  command written -> emulator received: p50 {:.1} us, p99 {:.1} us ({} samples)",
            p50 * 1e6,
            p99 * 1e6,
            r.latency.len()
        );
    }
    Ok(())
}
