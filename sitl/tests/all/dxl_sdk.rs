//! The official dynamixel-sdk (Python) as the master against the emulator, over a pty.
//! Fails (never skips) when the interpreter or the module is missing.

use crate::peers::python;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavarm::arm::dynamixel::codec;
use mavarm_sitl::dxl_device::DxlEmulator;
use mavarm_sitl::io::{DeviceMode, SharedArm, SimArm, SimDevice, WireFaults};
use mavarm_sitl::pty::PtyPort;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn official_sdk_pings_reads_writes_and_syncs() {
    let _rt = crate::realtime::lock();
    let py = python();
    assert!(
        py.exists(),
        "Python interpreter {} not found: run scripts/setup-python or set MAVARM_PYTHON",
        py.display()
    );
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/py/dxl_sdk_master.py");
    let ids = [1u8, 2, 3];
    let positions = [0.5, -1.0, 2.0];
    let arm: SharedArm = Arc::new(Mutex::new(SimArm {
        devices: ids
            .iter()
            .zip(positions)
            .map(|(&id, p)| {
                let mut d = SimDevice::new(id, format!("j{id}"), false);
                d.position = p;
                d.current_a = -0.1 * id as f64;
                d
            })
            .collect(),
        force_torque: None,
    }));
    let dir = std::env::temp_dir().join(format!("mavarm-dxl-sdk-{}", std::process::id()));
    let (port, master) = PtyPort::create(dir.join("bus")).unwrap();
    let mut emu = DxlEmulator::new(arm.clone(), 1_000_000, WireFaults::default(), 3);
    let emu_stats = emu.stats();
    let server = tokio::spawn(async move { emu.serve(master).await });

    let mut child = Command::new(&py)
        .arg(&script)
        .arg(port.link())
        .arg("1000000")
        .args(ids.iter().map(|i| i.to_string()))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", py.display()));
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            panic!("the dynamixel-sdk script did not finish within 60 s");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(status.success(), "script failed: {stderr}\n{stdout}");
    let v: serde_json::Value = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("bad output {stdout:?}: {e}; stderr {stderr}"));

    for (k, id) in ids.iter().enumerate() {
        let key = id.to_string();
        assert_eq!(v["ping"][&key], 1020, "{v}");
        assert_eq!(v["mode"][&key], 3);
        assert_eq!(
            v["present_position"][&key],
            codec::rad_to_position(positions[k]) as i64
        );
        assert_eq!(
            v["present_current"][&key],
            codec::a_to_current(-0.1 * *id as f64) as i64
        );
    }
    // Access error for the EEPROM write with the torque on.
    assert_eq!(v["eeprom_with_torque_on"]["comm"], 0);
    assert_eq!(v["eeprom_with_torque_on"]["error"], 7);
    // The SYNC_WRITE reached the plant (servos 2 and 3 are still in current mode, torque on).
    let a = arm.lock().unwrap().clone();
    assert_eq!(
        a.devices[1].mode,
        DeviceMode::Current(codec::current_to_a(-200))
    );
    assert_eq!(
        a.devices[2].mode,
        DeviceMode::Current(codec::current_to_a(300))
    );
    assert_eq!(a.devices[0].mode, DeviceMode::Off);
    // The unstuffed FF FF FD payload was understood and read back (stuffed) correctly.
    assert_eq!(v["goal_position_roundtrip"], 0x00FD_FFFF);
    let st = *emu_stats.lock().unwrap();
    assert!(st.unstuffed_packets >= 1, "{st:?}");
    assert_eq!(st.crc_errors, 0);
    server.abort();
    drop(port);
    let _ = std::fs::remove_dir_all(&dir);
}
