//! Achieved cycle rate of the BPL driver over UDP against the emulator on loopback.
//!
//! Bravo 7 (7 devices). One cycle = one datagram out (7 CURRENT commands + one REQUEST to
//! 0xFF for POSITION, VELOCITY, CURRENT) and the 21 replies (one datagram each) in. Three runs:
//! - clocked, as the runtime drives the bus: read, write, sleep to the next absolute deadline
//!   (the runtime's [`Pacer`] and [`sleep_until_fine`]), at 400, 390 and 380 Hz against the
//!   emulator's turnaround model (2.5 ms per request: at most 400 requests/s, the rate Reach
//!   measured on real arms). A cycle counts when its read finds every joint fresh (answered
//!   since the last read);
//! - lock-step with the model on: write, wait for all 21 replies, read; each cycle pays the
//!   turnaround and the transport both ways, so it stays below the model's limit;
//! - lock-step with the model off: how fast the driver and the emulator go by themselves.
//!
//! The command latency is from just before `write` to the moment the emulator received that
//! datagram (lock-step runs).
//!
//! `cargo run --release -p mavarm-sitl --example bpl_udp_rate [seconds]`

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavarm::arm::bpl::BplUdpBus;
use mavarm::arm::{ArmBus, ArmMode, ArmState, BusConfig, BusJoint, JointCommand};
use mavarm::runtime::{sleep_until_fine, Clock, MonotonicClock, Pacer};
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

/// `clocked`: `Some(period)` paces the cycles as the runtime does; `None` runs lock-step.
/// The emulator serves on `emu` (a runtime of its own, as the arm is another machine); the
/// driver runs on the caller's current-thread runtime, as `mavarm run`'s cycle does.
async fn run(
    emu: &tokio::runtime::Handle,
    turnaround: Duration,
    clocked: Option<Duration>,
    secs: f64,
) -> anyhow::Result<Run> {
    let mut arm = SimArm::default();
    for id in IDS {
        arm.devices
            .push(SimDevice::new(id, format!("j{id}"), id == 1));
    }
    let arm = Arc::new(Mutex::new(arm));
    let emu_rt = emu;
    let emulator =
        BplEmulator::new(arm, 115_200, WireFaults::default(), 1).with_udp_turnaround(turnaround);
    let addr = "127.0.0.1:0".parse()?;
    let server = emu_rt
        .spawn(async move { BplUdpServer::start(addr, emulator).await })
        .await??;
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
    if let Some(period) = clocked {
        let clock = MonotonicClock::new();
        let mut pacer = Pacer::new(clock.now_s(), period.as_secs_f64());
        bus.write(&cmds).await?;
        while t0.elapsed().as_secs_f64() < secs {
            let next = pacer.next_deadline(clock.now_s());
            sleep_until_fine(&clock, next).await;
            bus.read_state(&mut s).await?;
            bus.write(&cmds).await?;
            cycles += 1;
            fresh += u64::from(s.all_fresh());
        }
        println!("  deadline misses: {}", pacer.missed());
    }
    while clocked.is_none() && t0.elapsed().as_secs_f64() < secs {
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

fn main() -> anyhow::Result<()> {
    let emu = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let driver = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    driver.block_on(bench(emu.handle()))
}

async fn bench(emu: &tokio::runtime::Handle) -> anyhow::Result<()> {
    let secs: f64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(5.0);
    // clocked at the model's limit (400 Hz) and just under it: at the limit the emulator's
    // service time equals the period and the transport's tens of microseconds pile up
    // (replies come later each cycle until one misses its read); a few percent under it the
    // loop keeps up indefinitely
    let clocked_at = |hz: f64| Some(Duration::from_secs_f64(1.0 / hz));
    for (label, t, clocked) in [
        ("clocked at 400 Hz", UDP_TURNAROUND, clocked_at(400.0)),
        ("clocked at 390 Hz", UDP_TURNAROUND, clocked_at(390.0)),
        ("clocked at 380 Hz", UDP_TURNAROUND, clocked_at(380.0)),
        ("lock-step, turnaround model on", UDP_TURNAROUND, None),
        ("lock-step, turnaround model off", Duration::ZERO, None),
    ] {
        println!("Bravo 7 over UDP loopback, {label} ({:?}), {secs} s:", t);
        let mut r = run(emu, t, clocked, secs).await?;
        let hz = r.fresh as f64 / r.secs;
        let limit = if t.is_zero() {
            String::new()
        } else {
            let l = 1.0 / t.as_secs_f64();
            format!(" = {:.1}% of the model's limit {l:.0} Hz", 100.0 * hz / l)
        };
        let (p50, p99) = (pct(&mut r.latency, 50), pct(&mut r.latency, 99));
        println!(
            "  {} cycles, {} with every joint fresh ({:.1}%): {hz:.1} fresh cycles/s{limit}",
            r.cycles,
            r.fresh,
            100.0 * r.fresh as f64 / r.cycles.max(1) as f64
        );
        if clocked.is_some() {
            continue;
        }
        println!(
            "  command written -> emulator received: p50 {:.1} us, p99 {:.1} us ({} samples)",
            p50 * 1e6,
            p99 * 1e6,
            r.latency.len()
        );
    }
    Ok(())
}
