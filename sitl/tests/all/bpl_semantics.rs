//! The BPL emulator's real-arm semantics at the wire, beyond what the drivers' tests show:
//! a REQUEST to the broadcast id collides on a half-duplex (RS-485) line, as the protocol warns,
//! and is answered device by device on a full-duplex one.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use mavarm::arm::bpl::codec::{self, Decoder, PacketId, BROADCAST};
use mavarm_sitl::bpl_device::{BplEmulator, BplLink};
use mavarm_sitl::io::{SharedArm, SimArm, SimDevice, WireFaults};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_serial::SerialPortBuilderExt;

/// Alpha 5: E=5, D=4, C=3, B=2, jaws A=1.
fn alpha5() -> SharedArm {
    let mut arm = SimArm::default();
    for (id, name) in [(5, "E"), (4, "D"), (3, "C"), (2, "B")] {
        arm.devices.push(SimDevice::new(id, name, false));
    }
    arm.devices.push(SimDevice::new(1, "jaw", true));
    Arc::new(Mutex::new(arm))
}

/// A broadcast REQUEST for POSITION on a line `half_duplex` or not: the good packets and the
/// bad frames (a failed CRC, or framing that a flipped bit broke) within 300 ms, and the
/// emulator's collision count.
async fn broadcast_read(name: &str, half_duplex: bool) -> (Vec<u8>, u64, u64) {
    let path = std::env::temp_dir()
        .join(format!("mavarm-bpl-semantics-{}", std::process::id()))
        .join(name);
    let mut e =
        BplEmulator::new(alpha5(), 115_200, WireFaults::default(), 3).with_precise_timing(false);
    if half_duplex {
        e = e.with_half_duplex(Duration::from_micros(200));
    }
    let link = BplLink::start(path, e).unwrap();
    let mut port = tokio_serial::new(link.path().to_string_lossy(), 115_200)
        .open_native_async()
        .unwrap();
    let mut out = [0u8; 64];
    let n = codec::encode_request(BROADCAST, &[PacketId::POSITION], &mut out).unwrap();
    AsyncWriteExt::write_all(&mut port, &out[..n])
        .await
        .unwrap();
    let mut dec = Decoder::new();
    let mut good = Vec::new();
    let mut buf = [0u8; 512];
    let end = tokio::time::Instant::now() + Duration::from_millis(300);
    while let Ok(Ok(n)) = tokio::time::timeout_at(end, port.read(&mut buf)).await {
        let mut rest = &buf[..n];
        while let Some(ev) = dec.next_event(&mut rest) {
            if let Ok(p) = ev {
                good.push(p.device_id);
            }
        }
    }
    let stats = link.stats();
    (
        good,
        dec.crc_errors() + dec.framing_errors(),
        stats.collided,
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_broadcast_read_collides_on_rs485_and_is_answered_in_turn_on_full_duplex() {
    let _rt = crate::realtime::timed();
    let (good, bad, collided) = broadcast_read("rs485", true).await;
    assert!(
        good.is_empty(),
        "replies that collided read as good: {good:?}"
    );
    assert_eq!(bad, 5, "every device's reply garbled");
    assert_eq!(collided, 5);
    let (mut good, bad, collided) = broadcast_read("full", false).await;
    good.sort_unstable();
    assert_eq!(good, [1, 2, 3, 4, 5], "every device answers once");
    assert_eq!((bad, collided), (0, 0));
}
