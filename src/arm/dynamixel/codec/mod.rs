//! Sans-I/O codec for ROBOTIS Dynamixel Protocol 2.0.
//!
//! Wire format (little-endian fields):
//!
//! ```text
//! instruction: FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAMS      | CRC_L CRC_H
//! status:      FF FF FD 00 | ID | LEN_L LEN_H | 55   | ERR PARAMS  | CRC_L CRC_H
//! ```
//!
//! `LEN` counts the bytes after it (INST, parameters, CRC) on the *stuffed* packet. The CRC is
//! CRC-16/BUYPASS over every byte from the header to the last parameter, after stuffing. From
//! INST to the last parameter every `FF FF FD` is sent as `FF FF FD FD`.
//!
//! Everything here is pure: no I/O, no clock, no heap. Frames are built in a fixed
//! [`MAX_PACKET`]-byte buffer; the [`Decoder`] keeps a fixed buffer of twice that.
//!
//! ## Unstuffed senders
//!
//! The official `dynamixel-sdk` (Python, 3.7.x) does not stuff what it sends. The decoder
//! checks the CRC over the bytes exactly as received (which is right for both kinds of sender)
//! and then removes stuffing leniently: `FF FF FD FD` becomes `FF FF FD`, and an `FF FF FD`
//! followed by anything else, or ending the parameters, is kept as it is (a correct sender
//! never produces it, so it can only come from a sender that did not stuff). The one
//! ambiguous case, payload data that really contains `FF FF FD FD` sent unstuffed, is read the
//! way the specification says (as stuffed); such a packet then has one byte less than its
//! sender meant and is rejected by the length checks of the instruction that carries it.
//! [`Decoder::strict`] makes an unstuffed `FF FF FD` a framing error instead.

mod crc;
mod decode;
mod encode;
mod tables;
mod units;

pub use self::crc::{crc16, crc16_update};
pub use self::decode::*;
pub use self::encode::*;
pub use self::tables::{addr, hw_error, mode, model_name};
pub use self::units::*;

/// Packet header.
pub const HEADER: [u8; 4] = [0xFF, 0xFF, 0xFD, 0x00];
/// Largest packet on the wire (header to CRC, stuffed), bytes. Fits a SYNC_WRITE of 4-byte
/// values to 8 servos (54 bytes) or a SYNC_READ of 8 servos many times over, and a READ of the
/// whole X-series RAM area up to Present Temperature.
pub const MAX_PACKET: usize = 256;
/// Bytes of a packet besides the parameters: header 4, id 1, length 2, instruction 1, CRC 2.
pub const OVERHEAD: usize = 10;
/// Most parameter bytes (unstuffed) a packet carries.
pub const MAX_PARAMS: usize = MAX_PACKET - OVERHEAD;
/// The broadcast id.
pub const BROADCAST_ID: u8 = 0xFE;
/// Largest unicast id.
pub const MAX_ID: u8 = 252;

/// Instruction codes.
pub mod inst {
    pub const PING: u8 = 0x01;
    pub const READ: u8 = 0x02;
    pub const WRITE: u8 = 0x03;
    pub const REG_WRITE: u8 = 0x04;
    pub const ACTION: u8 = 0x05;
    pub const FACTORY_RESET: u8 = 0x06;
    pub const REBOOT: u8 = 0x08;
    pub const CLEAR: u8 = 0x10;
    pub const STATUS: u8 = 0x55;
    pub const SYNC_READ: u8 = 0x82;
    pub const SYNC_WRITE: u8 = 0x83;
    pub const BULK_READ: u8 = 0x92;
    pub const BULK_WRITE: u8 = 0x93;

    /// The instruction's name, for reports.
    pub fn name(code: u8) -> &'static str {
        match code {
            PING => "PING",
            READ => "READ",
            WRITE => "WRITE",
            REG_WRITE => "REG_WRITE",
            ACTION => "ACTION",
            FACTORY_RESET => "FACTORY_RESET",
            REBOOT => "REBOOT",
            CLEAR => "CLEAR",
            STATUS => "STATUS",
            SYNC_READ => "SYNC_READ",
            SYNC_WRITE => "SYNC_WRITE",
            BULK_READ => "BULK_READ",
            BULK_WRITE => "BULK_WRITE",
            _ => "UNKNOWN",
        }
    }
}

/// ERR byte of a status packet: bit 7 hardware alert, bits 0..6 an [`ErrorCode`].
pub const ERR_ALERT: u8 = 0x80;

/// The error code in a status packet's ERR byte (bits 0..6).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorCode {
    ResultFail = 1,
    Instruction = 2,
    Crc = 3,
    DataRange = 4,
    DataLength = 5,
    DataLimit = 6,
    Access = 7,
}

impl ErrorCode {
    /// The code of an ERR byte, `None` for 0 (success) and `Err(raw)` for an undefined code.
    pub fn from_err(err: u8) -> Result<Option<ErrorCode>, u8> {
        Ok(Some(match err & 0x7F {
            0 => return Ok(None),
            1 => ErrorCode::ResultFail,
            2 => ErrorCode::Instruction,
            3 => ErrorCode::Crc,
            4 => ErrorCode::DataRange,
            5 => ErrorCode::DataLength,
            6 => ErrorCode::DataLimit,
            7 => ErrorCode::Access,
            other => return Err(other),
        }))
    }
    pub fn name(self) -> &'static str {
        match self {
            ErrorCode::ResultFail => "result fail",
            ErrorCode::Instruction => "instruction error",
            ErrorCode::Crc => "CRC error",
            ErrorCode::DataRange => "data range error",
            ErrorCode::DataLength => "data length error",
            ErrorCode::DataLimit => "data limit error",
            ErrorCode::Access => "access error",
        }
    }
}

/// A readable description of an ERR byte ("ok", "access error + hardware alert", ...).
pub fn describe_err(err: u8) -> String {
    let code = match ErrorCode::from_err(err) {
        Ok(None) => "ok".to_string(),
        Ok(Some(c)) => c.name().to_string(),
        Err(raw) => format!("undefined error code {raw}"),
    };
    if err & ERR_ALERT != 0 {
        format!("{code} + hardware alert")
    } else {
        code
    }
}

#[cfg(test)]
mod tests;
