//! `mavarm decode bpl HEX`: the real binary on the protocol's test vectors.

fn decode(hex: &[&str]) -> (i32, Vec<serde_json::Value>, String) {
    let args: Vec<&str> = ["decode", "bpl"].iter().chain(hex).copied().collect();
    let (code, stdout, stderr) = crate::common::mavarm(&args);
    (code, crate::common::json_lines(&stdout), stderr)
}

#[test]
fn position_vector() {
    let (code, f, err) = decode(&["09 9E EF 83 40 03 01 08 B8 00"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(f.len(), 1);
    assert_eq!(f[0]["packet_id"], 3);
    assert_eq!(f[0]["packet_name"], "POSITION");
    assert_eq!(f[0]["device_id"], 1);
    assert_eq!(f[0]["data"], "9EEF8340");
    let v = f[0]["floats"][0].as_f64().unwrap();
    assert!((v - 4.123).abs() < 1e-6, "{v}");
}

#[test]
fn request_vector_and_several_frames() {
    // Hex arguments are joined: the position vector split oddly, then the request vector.
    let (code, f, err) = decode(&[
        "099E",
        "EF83",
        "4003",
        "0108",
        "B800",
        "06 03 60 01 05 52 00",
    ]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(f.len(), 2, "{f:?}");
    assert_eq!(f[0]["packet_name"], "POSITION");
    let req = &f[1];
    assert_eq!(req["packet_name"], "REQUEST");
    assert_eq!(req["packet_id"], 0x60);
    assert_eq!(req["device_id"], 1);
    assert_eq!(req["data"], "03");
    assert!(req["floats"].is_null());
}

#[test]
fn bad_crc_is_an_error_and_the_next_frame_still_decodes() {
    let (code, f, _) = decode(&["09 9E EF 83 40 03 01 08 B9 00 06 03 60 01 05 52 00"]);
    assert_eq!(code, 1);
    assert_eq!(f.len(), 2, "{f:?}");
    let e = f[0]["error"].as_str().unwrap();
    assert!(e.contains("CRC"), "{e}");
    assert_eq!(f[1]["packet_name"], "REQUEST");
    assert!(f[1].get("error").is_none());
}

#[test]
fn length_and_framing_errors_are_named() {
    // LENGTH says 7, the packet has 8 bytes (CRC recomputed so only the length is wrong).
    let mut raw = vec![0x9E, 0xEF, 0x83, 0x40, 0x03, 0x01, 0x07];
    raw.push(mavarm::arm::bpl::codec::crc8(&raw));
    let mut wire = [0u8; 16];
    let n = mavarm::arm::bpl::codec::encode_raw(&raw, &mut wire).unwrap();
    let hex: String = wire[..n].iter().map(|b| format!("{b:02x}")).collect();
    let (code, f, _) = decode(&[&hex, "09 9E EF"]);
    assert_eq!(code, 1);
    assert!(f[0]["error"].as_str().unwrap().contains("LENGTH"), "{f:?}");
    assert!(
        f[1]["error"].as_str().unwrap().contains("truncated"),
        "{f:?}"
    );
}
