//! Reach Robotics serial protocol ("BPL"): Alpha 5, Bravo 5/7.
//!
//! [`codec`] is the sans-I/O packet codec; `protocol` the state both transports share (what
//! the devices last said, and the packets that go out); [`driver`] is the
//! [`crate::arm::ArmBus`] on tokio-serial, [`udp`] the same over UDP datagrams (the Bravo's
//! Ethernet port).

pub mod codec;
pub mod driver;
mod protocol;
pub mod udp;

pub use driver::BplBus;
pub use udp::BplUdpBus;

use codec::{Decoder, PacketId};
use serde_json::{json, Value};

/// Decode captured wire bytes (one or more COBS frames, each ending in 0x00) into one JSON
/// object per frame: `packet_id`, `packet_name`, `device_id`, `data` (upper-case hex digits without
/// separators, as `decode dxl` prints its `params`), `floats`; or `error`.
///
/// A bad frame gives `{"error": ...}` saying why (CRC, length, COBS framing) and decoding goes
/// on with the next frame. Bytes left after the last delimiter give a truncation error.
pub fn decode_report(bytes: &[u8]) -> Vec<Value> {
    let mut dec = Decoder::new();
    let mut out = Vec::new();
    let mut rest = bytes;
    while let Some(ev) = dec.next_event(&mut rest) {
        out.push(match ev {
            Ok(p) => packet_json(&p),
            Err(e) => {
                let kind = if e.is_crc() { "crc" } else { "framing" };
                json!({ "error": e.to_string(), "error_kind": kind })
            }
        });
    }
    if dec.buffered() > 0 {
        out.push(json!({
            "error": format!(
                "truncated: {} byte(s) after the last frame without a 00 delimiter",
                dec.buffered()
            ),
            "error_kind": "framing",
        }));
    }
    out
}

fn packet_json(p: &codec::Packet) -> Value {
    let data = p.data();
    let floats: Value = if !data.is_empty() && data.len() % 4 == 0 {
        data.chunks_exact(4)
            .map(|c| {
                let f = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
                // JSON has no NaN/inf: those become null.
                serde_json::Number::from_f64(f as f64).map_or(Value::Null, Value::Number)
            })
            .collect::<Vec<_>>()
            .into()
    } else {
        Value::Null
    };
    let PacketId(id) = p.packet_id;
    json!({
        "packet_id": id,
        "packet_name": p.packet_id.name().unwrap_or("UNKNOWN"),
        "device_id": p.device_id,
        "data": crate::arm::hex_string(data),
        "floats": floats,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn report_decodes_vectors_and_survives_a_bad_frame() {
        let bytes = [
            0x09, 0x9E, 0xEF, 0x83, 0x40, 0x03, 0x01, 0x08, 0xB8, 0x00, // POSITION 4.123
            0x06, 0x03, 0x60, 0x01, 0x05, 0x53, 0x00, // REQUEST with a bad CRC
            0x06, 0x03, 0x60, 0x01, 0x05, 0x52, 0x00, // REQUEST [POSITION]
            0x03, 0x11, // truncated tail
        ];
        let r = decode_report(&bytes);
        assert_eq!(r.len(), 4, "{r:?}");
        assert_eq!(r[0]["packet_name"], "POSITION");
        assert_eq!(r[0]["packet_id"], 3);
        assert_eq!(r[0]["device_id"], 1);
        let f = r[0]["floats"][0].as_f64().unwrap();
        assert!((f - 4.123).abs() < 1e-6);
        assert!(r[1]["error"].as_str().unwrap().contains("CRC"), "{}", r[1]);
        assert_eq!(r[1]["error_kind"], "crc");
        assert_eq!(r[2]["packet_name"], "REQUEST");
        assert_eq!(r[2]["data"], "03");
        assert!(r[2]["floats"].is_null());
        assert!(r[3]["error"].as_str().unwrap().contains("truncated"));
    }
}
