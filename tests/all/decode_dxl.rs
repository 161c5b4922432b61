//! `mavarm decode dxl HEX`: the real binary on captured bytes.

fn decode(args: &[&str]) -> (i32, Vec<serde_json::Value>) {
    let args: Vec<&str> = ["decode", "dxl"].iter().chain(args).copied().collect();
    let (code, stdout, _) = crate::common::mavarm(&args);
    (code, crate::common::json_lines(&stdout))
}

#[test]
fn decodes_the_reference_vectors() {
    let (code, v) = decode(&[
        "FF FF FD 00 01 03 00 01 19 4E",
        "FF FF FD 00 01 07 00 55 00 06 04 26 65 5D",
        "FFFFFD0001070002840004001D15",
        "FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0",
        "FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89",
    ]);
    assert_eq!(code, 0, "{v:?}");
    assert_eq!(v.len(), 5);
    assert_eq!(
        (v[0]["id"].as_u64(), v[0]["instruction"].as_u64()),
        (Some(1), Some(1))
    );
    assert_eq!(v[1]["instruction"], 0x55);
    assert_eq!(v[1]["status_error"], 0);
    assert_eq!(v[1]["params"], "060426");
    assert_eq!(v[2]["instruction"], 2);
    assert_eq!(v[2]["params"], "84000400");
    assert_eq!(v[3]["params"], "A6000000");
    assert_eq!(v[4]["instruction"], 3);
    assert_eq!(v[4]["params"], "740000020000");
}

#[test]
fn a_bad_packet_is_reported_and_the_rest_still_decode() {
    // Bad CRC on the PING, then a good READ.
    let (code, v) = decode(&[
        "FF FF FD 00 01 03 00 01 19 4F",
        "FF FF FD 00 01 07 00 02 84 00 04 00 1D 15",
    ]);
    assert_eq!(code, 1);
    assert_eq!(v.len(), 2, "{v:?}");
    assert_eq!(v[0]["error"], "crc");
    assert_eq!(v[1]["instruction"], 2);
    // A stuffed parameter comes out unstuffed; a status with an error code shows it.
    let f = mavarm::arm::dynamixel::codec::write(1, 116, &[0xFF, 0xFF, 0xFD, 0x00]).unwrap();
    let hex: String = f.as_bytes().iter().map(|b| format!("{b:02X}")).collect();
    assert!(hex.contains("FFFFFDFD"), "{hex}");
    let (code, v) = decode(&[&hex]);
    assert_eq!(code, 0, "{v:?}");
    assert_eq!(v[0]["params"], "7400FFFFFD00");
    let frame = mavarm::arm::dynamixel::codec::status(2, 0x87, &[]).unwrap();
    let hex: String = frame
        .as_bytes()
        .iter()
        .map(|b| format!("{b:02X}"))
        .collect();
    let (_, v) = decode(&[&hex]);
    assert_eq!(v[0]["status_error"], 0x87);
    assert_eq!(v[0]["status_error_text"], "access error + hardware alert");
}
