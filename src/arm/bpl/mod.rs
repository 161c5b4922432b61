//! Reach Robotics serial protocol ("BPL"): Alpha 5, Bravo 5/7.

/// Decode captured wire bytes (one or more COBS frames, each ending in 0x00) into one JSON
/// object per frame: `packet_id`, `packet_name`, `device_id`, `data`, `floats`; or `error`.
pub fn decode_report(bytes: &[u8]) -> Vec<serde_json::Value> {
    let _ = bytes;
    vec![serde_json::json!({"error": "BPL decoder not built yet"})]
}
