//! CRC-16/BUYPASS, the checksum of Protocol 2.0 packets.

const fn crc_table() -> [u16; 256] {
    let mut table = [0u16; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = (i as u16) << 8;
        let mut b = 0;
        while b < 8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x8005
            } else {
                crc << 1
            };
            b += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
}

static CRC_TABLE: [u16; 256] = crc_table();

/// Continue a CRC-16/BUYPASS (poly 0x8005, not reflected, no xor-out) over `data`.
pub fn crc16_update(mut crc: u16, data: &[u8]) -> u16 {
    for &b in data {
        crc = (crc << 8) ^ CRC_TABLE[(((crc >> 8) as u8) ^ b) as usize];
    }
    crc
}

/// CRC-16/BUYPASS (init 0) of `data`.
pub fn crc16(data: &[u8]) -> u16 {
    crc16_update(0, data)
}
