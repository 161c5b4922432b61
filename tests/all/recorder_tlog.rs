//! The flight recorder's .tlog is read by pymavlink (the reader under mavlogdump.py and
//! MAVExplorer): every frame comes back, in order, with its timestamp.

use std::path::PathBuf;

use mavarm::link::dialect::{self as d, MavMessage};
use mavarm::runtime::Recorder;
use mavlink::{MavHeader, MavlinkVersion};

fn python() -> PathBuf {
    if let Ok(p) = std::env::var("MAVARM_PYTHON") {
        return PathBuf::from(p);
    }
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    assert!(
        p.exists(),
        "no Python interpreter: set MAVARM_PYTHON or run scripts/setup-python (looked for {})",
        p.display()
    );
    p
}

#[test]
fn pymavlink_reads_every_recorded_frame_with_its_time() {
    let dir = std::env::temp_dir().join(format!("mavarm-tlog-{}", std::process::id()));
    let rec = Recorder::create_in(&dir, 1024).unwrap();
    let path = rec.path().to_owned();
    let t0_us: u64 = 1_765_000_000_000_000; // a December 2025 epoch time
    for k in 0..100u32 {
        let msg = if k % 2 == 0 {
            MavMessage::HEARTBEAT(d::HEARTBEAT_DATA {
                custom_mode: k,
                mavtype: d::MavType::MAV_TYPE_GENERIC,
                autopilot: d::MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: d::MavModeFlag::empty(),
                system_status: d::MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            })
        } else {
            MavMessage::ATTITUDE(d::ATTITUDE_DATA {
                time_boot_ms: k,
                roll: 0.01 * k as f32,
                ..Default::default()
            })
        };
        let header = MavHeader {
            system_id: 1,
            component_id: 25,
            sequence: k as u8,
        };
        let mut frame = Vec::new();
        mavlink::write_versioned_msg(&mut frame, MavlinkVersion::V2, header, &msg).unwrap();
        assert!(rec.record(t0_us + 10_000 * k as u64, &frame));
    }
    rec.finish();
    let script = r#"
import sys
from pymavlink import mavutil
m = mavutil.mavlink_connection(sys.argv[1])
n = 0
while True:
    msg = m.recv_match()
    if msg is None:
        break
    if msg.get_type() == 'BAD_DATA':
        print('bad', flush=True)
        continue
    print(msg.get_type(), int(round(msg._timestamp * 1e6)), getattr(msg, 'custom_mode', getattr(msg, 'time_boot_ms', -1)))
"#;
    let out = std::process::Command::new(python())
        .arg("-c")
        .arg(script)
        .arg(&path)
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 100, "{text}");
    for (k, l) in lines.iter().enumerate() {
        let f: Vec<&str> = l.split_whitespace().collect();
        let want = if k % 2 == 0 { "HEARTBEAT" } else { "ATTITUDE" };
        assert_eq!(f[0], want, "{l}");
        let t: u64 = f[1].parse().unwrap();
        let expect = t0_us + 10_000 * k as u64;
        assert!(t.abs_diff(expect) <= 2, "{l}: {t} vs {expect}");
        assert_eq!(f[2], k.to_string(), "{l}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
