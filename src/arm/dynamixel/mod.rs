//! ROBOTIS Dynamixel Protocol 2.0 (X series).

/// Decode captured wire bytes (one or more packets) into one JSON object per packet: `id`,
/// `instruction`, `params` (unstuffed), `status_error` for status packets; or `error`.
pub fn decode_report(bytes: &[u8]) -> Vec<serde_json::Value> {
    let _ = bytes;
    vec![serde_json::json!({"error": "Dynamixel decoder not built yet"})]
}
