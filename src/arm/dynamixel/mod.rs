//! ROBOTIS Dynamixel Protocol 2.0 (X series).
//!
//! [`codec`] is the sans-I/O packet layer (framing, stuffing, CRC, the instructions, the
//! control-table addresses and the unit conversions); [`driver`] is [`DxlBus`], the
//! [`crate::arm::ArmBus`] on tokio-serial.

pub mod codec;
pub mod driver;

pub use driver::DxlBus;

use codec::{Event, FrameErrorKind};

/// Decode captured wire bytes (one or more packets) into one JSON object per packet: `id`,
/// `instruction` (its code), `instruction_name`, `params` (upper-case hex digits without separators, unstuffed; for a status packet
/// the bytes after ERR), and for status packets `status_error` (the ERR byte) and
/// `status_error_text`; or, for bytes that are not a good packet, `error` ("crc", "length" or
/// "framing") with `detail`. A bad packet does not hide the ones after it.
pub fn decode_report(bytes: &[u8]) -> Vec<serde_json::Value> {
    let mut out = Vec::new();
    codec::decode_all(bytes, |ev| {
        out.push(match ev {
            Event::Packet(p) => {
                let mut v = serde_json::json!({
                    "id": p.id,
                    "instruction": p.instruction,
                    "instruction_name": codec::inst::name(p.instruction),
                    "params": crate::arm::hex_string(p.data()),
                });
                if let Some(err) = p.status_error() {
                    v["status_error"] = err.into();
                    v["status_error_text"] = codec::describe_err(err).into();
                }
                if p.unstuffed_input {
                    v["unstuffed_input"] = true.into();
                }
                v
            }
            Event::Error(kind) => {
                let (name, id) = match kind {
                    FrameErrorKind::Crc { id, .. } => ("crc", Some(id)),
                    FrameErrorKind::Length { id, .. } => ("length", Some(id)),
                    FrameErrorKind::Framing { .. } => ("framing", None),
                };
                let mut v = serde_json::json!({"error": name, "detail": kind.to_string()});
                if let Some(id) = id {
                    v["id"] = id.into();
                }
                v
            }
        })
    });
    if out.is_empty() {
        out.push(serde_json::json!({"error": "framing", "detail": "no bytes"}));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unhex(s: &str) -> Vec<u8> {
        let s: String = s.split_whitespace().collect();
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    }

    #[test]
    fn report_of_ping_and_its_reply() {
        let r = decode_report(&unhex(
            "FF FF FD 00 01 03 00 01 19 4E FF FF FD 00 01 07 00 55 00 06 04 26 65 5D",
        ));
        assert_eq!(r.len(), 2, "{r:?}");
        assert_eq!(r[0]["id"], 1);
        assert_eq!(r[0]["instruction"], 1);
        assert_eq!(r[0]["params"], "");
        assert!(r[0].get("status_error").is_none());
        assert_eq!(r[1]["instruction"], 0x55);
        assert_eq!(r[1]["status_error"], 0);
        assert_eq!(r[1]["params"], "060426");
    }

    #[test]
    fn bad_crc_then_good_packet() {
        let r = decode_report(&unhex(
            "FF FF FD 00 01 03 00 01 19 4F FF FF FD 00 01 07 00 02 84 00 04 00 1D 15",
        ));
        assert_eq!(r.len(), 2, "{r:?}");
        assert_eq!(r[0]["error"], "crc");
        assert_eq!(r[0]["id"], 1);
        assert_eq!(r[1]["instruction"], 2);
        assert_eq!(r[1]["params"], "84000400");
    }

    #[test]
    fn garbage_and_bad_length_are_reported() {
        let r = decode_report(&unhex(
            "12 34 FF FF FD 00 01 01 00 99 FF FF FD 00 01 03 00 01 19 4E",
        ));
        let kinds: Vec<_> = r
            .iter()
            .map(|v| v.get("error").and_then(|e| e.as_str()).unwrap_or("ok"))
            .collect();
        assert_eq!(kinds, ["framing", "length", "framing", "ok"], "{r:?}");
        assert!(decode_report(&[])[0].get("error").is_some());
    }
}
