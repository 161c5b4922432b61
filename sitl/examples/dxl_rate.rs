//! Achieved control-cycle rate of `DxlBus` against the emulated servos, versus the wire limit.
//!
//! `cargo run --release -p mavarm-sitl --example dxl_rate -- [BAUD] [SERVOS] [SECONDS] [RETURN_DELAY_UNITS] [--no-busy-poll] [--spin-us N]`
//! (defaults 4000000, 7, 3, 2). One cycle = one SYNC_READ of present current+velocity+position
//! for every servo + one SYNC_WRITE of goal current, back to back. The limit is the wire time
//! of those bytes at 10 bits per byte plus every servo's return delay.
//!
//! The emulated servos busy-poll the line, as a servo's MCU polls its UART
//! ([`DxlEmulator::with_busy_poll`]), so that what is measured is the driver, not how fast
//! this host wakes a sleeping emulator thread; `--no-busy-poll` lets them sleep between bytes
//! instead. `--spin-us N`: the driver busy-waits up to N µs for each reply before it sleeps
//! (`bus.reply_spin_s`, off by default in the driver). Each spin costs a core: on a loaded
//! machine they lower the rate.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavarm::arm::dynamixel::{codec, DxlBus};
use mavarm::arm::{ArmBus, ArmMode, ArmState, BusConfig, BusJoint, JointCommand, Protocol};
use mavarm_sitl::dxl_device::DxlEmulator;
use mavarm_sitl::io::{SimArm, SimDevice, WireFaults};
use mavarm_sitl::pty::PtyPort;

fn main() -> anyhow::Result<()> {
    let all: Vec<String> = std::env::args().skip(1).collect();
    let busy_poll = !all.iter().any(|a| a == "--no-busy-poll");
    let spin_us: u64 = all
        .iter()
        .position(|a| a == "--spin-us")
        .and_then(|i| all.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let args: Vec<&String> = all
        .iter()
        .enumerate()
        .filter(|(i, a)| !a.starts_with("--") && (*i == 0 || all[i - 1] != "--spin-us"))
        .map(|(_, a)| a)
        .collect();
    let arg = |i: usize, d: f64| args.get(i).and_then(|s| s.parse().ok()).unwrap_or(d);
    let baud = arg(0, 4_000_000.0) as u32;
    let n = arg(1, 7.0) as usize;
    let seconds = arg(2, 3.0);
    let rdt = arg(3, 2.0) as u8;
    let ids: Vec<u8> = (1..=n as u8).collect();

    let arm = Arc::new(Mutex::new(SimArm {
        devices: ids
            .iter()
            .map(|&id| SimDevice::new(id, format!("j{id}"), false))
            .collect(),
        force_torque: None,
    }));
    let link = std::env::temp_dir().join(format!("mavarm-dxl-rate-{}/bus", std::process::id()));
    // The emulator on its own thread and runtime, as a separate device would be.
    let (tx, rx) = std::sync::mpsc::channel();
    let emu_arm = arm.clone();
    let link2 = link.clone();
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .expect("runtime");
        rt.block_on(async move {
            let (port, master) = PtyPort::create(&link2).expect("pty");
            let mut emu = DxlEmulator::new(emu_arm, baud, WireFaults::default(), 1)
                .with_return_delay(rdt)
                .with_busy_poll(busy_poll);
            tx.send(()).expect("ready");
            let _port = port;
            let _ = emu.serve(master).await;
        });
    });
    rx.recv()?;

    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async move {
        let cfg = BusConfig {
            protocol: Protocol::Dxl,
            port: link.to_string_lossy().into_owned(),
            baud,
            half_duplex: true,
            read_timeout_s: 0.05,
            reconnect_backoff_max_s: 1.0,
            stream_rate_hz: 0.0,
            reply_spin_s: spin_us as f64 * 1e-6,
            safe_mode: ArmMode::Passive,
            joints: ids
                .iter()
                .map(|&id| BusJoint {
                    name: format!("j{id}"),
                    device_id: id,
                    scale: 1.0,
                    offset: 0.0,
                    direction: 1.0,
                    linear: false,
                })
                .collect(),
            ..Default::default()
        };
        let mut bus = DxlBus::open(&cfg)?;
        bus.set_mode(ArmMode::Enabled).await?;
        let cmd = vec![JointCommand::Current(0.05); n];
        bus.write(&cmd).await?; // switches to current mode
        let mut st = ArmState::default();
        // Warm up.
        for _ in 0..50 {
            bus.read_state(&mut st).await?;
            bus.write(&cmd).await?;
        }
        let before = bus.stats();
        let t0 = Instant::now();
        let mut cycles = 0u64;
        let mut stale = 0u64;
        let mut periods = Vec::with_capacity(1 << 16);
        let mut last = t0;
        while t0.elapsed() < Duration::from_secs_f64(seconds) {
            bus.read_state(&mut st).await?;
            bus.write(&cmd).await?;
            let now = Instant::now();
            periods.push((now - last).as_secs_f64());
            last = now;
            stale += st.joints().iter().filter(|j| j.stale).count() as u64;
            cycles += 1;
        }
        let dt = t0.elapsed().as_secs_f64();
        let after = bus.stats();

        let ids_only: Vec<u8> = ids.clone();
        let req = codec::sync_read(codec::addr::PRESENT_CURRENT, 10, &ids_only)?.len();
        let reply = codec::status(1, 0, &[0u8; 10])?.len();
        let data = [0u8; 2];
        let sw = codec::sync_write(
            codec::addr::GOAL_CURRENT,
            2,
            ids_only.iter().map(|&id| (id, &data[..])),
        )?
        .len();
        let bytes = req + n * reply + sw;
        let wire_s = bytes as f64 * 10.0 / baud as f64 + n as f64 * rdt as f64 * 2e-6;
        let limit = 1.0 / wire_s;
        let rate = cycles as f64 / dt;
        periods.sort_unstable_by(f64::total_cmp);
        let median = periods[periods.len() / 2];
        let p90 = periods[periods.len() * 9 / 10];
        let p99 = periods[periods.len() * 99 / 100];
        let slow = periods.iter().filter(|&&p| p > 2e-3).count();
        println!(
            "baud {baud}, {n} servos, return delay {} us, emulator busy-poll {busy_poll}, driver spin {spin_us} us: \
             {cycles} cycles in {dt:.2} s = {rate:.0} Hz; \
             wire limit {limit:.0} Hz ({bytes} bytes + delays = {:.0} us per cycle); {:.1}% of the limit; \
             median cycle {:.0} us ({:.0} Hz, {:.1}% of the limit), p90 cycle {:.0} us, p99 {:.0} us, \
             {:.1}% of cycles over 2 ms; stale joint reads {stale}, timeouts {}, crc {}, rtt p50 {:.0} us p99 {:.0} us max {:.0} us",
            rdt as u32 * 2,
            wire_s * 1e6,
            100.0 * rate / limit,
            median * 1e6,
            1.0 / median,
            100.0 / median / limit,
            p90 * 1e6,
            p99 * 1e6,
            100.0 * slow as f64 / periods.len() as f64,
            after.timeouts - before.timeouts,
            after.crc_errors - before.crc_errors,
            after.rtt_p50_s * 1e6,
            after.rtt_p99_s * 1e6,
            after.rtt_max_s * 1e6,
        );
        anyhow::Ok(())
    })?;
    Ok(())
}
