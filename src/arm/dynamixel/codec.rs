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

use core::fmt;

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

/// X-series control table addresses (and field sizes in bytes).
pub mod addr {
    pub const MODEL_NUMBER: u16 = 0; // 2
    pub const FIRMWARE_VERSION: u16 = 6; // 1
    pub const ID: u16 = 7; // 1
    pub const BAUD_RATE: u16 = 8; // 1
    pub const RETURN_DELAY_TIME: u16 = 9; // 1, 2 µs units
    pub const OPERATING_MODE: u16 = 11; // 1
    pub const CURRENT_LIMIT: u16 = 38; // 2
    pub const VELOCITY_LIMIT: u16 = 44; // 4
    pub const MAX_POSITION_LIMIT: u16 = 48; // 4
    pub const MIN_POSITION_LIMIT: u16 = 52; // 4
    /// First address of the RAM area; everything below is EEPROM.
    pub const RAM_START: u16 = 64;
    pub const TORQUE_ENABLE: u16 = 64; // 1
    pub const STATUS_RETURN_LEVEL: u16 = 68; // 1
    pub const HARDWARE_ERROR_STATUS: u16 = 70; // 1
    pub const GOAL_CURRENT: u16 = 102; // 2
    pub const GOAL_VELOCITY: u16 = 104; // 4
    pub const GOAL_POSITION: u16 = 116; // 4
    pub const PRESENT_CURRENT: u16 = 126; // 2
    pub const PRESENT_VELOCITY: u16 = 128; // 4
    pub const PRESENT_POSITION: u16 = 132; // 4
    pub const PRESENT_INPUT_VOLTAGE: u16 = 144; // 2, 0.1 V
    pub const PRESENT_TEMPERATURE: u16 = 146; // 1, °C
}

/// Operating Mode (address 11) values.
pub mod mode {
    pub const CURRENT: u8 = 0;
    pub const VELOCITY: u8 = 1;
    pub const POSITION: u8 = 3;
    pub const EXTENDED_POSITION: u8 = 4;
    pub const CURRENT_BASED_POSITION: u8 = 5;
    pub const PWM: u8 = 16;
}

/// Hardware Error Status (address 70) bits.
pub mod hw_error {
    pub const INPUT_VOLTAGE: u8 = 0x01;
    pub const OVERHEATING: u8 = 0x04;
    pub const MOTOR_ENCODER: u8 = 0x08;
    pub const ELECTRICAL_SHOCK: u8 = 0x10;
    pub const OVERLOAD: u8 = 0x20;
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

// ---------------------------------------------------------------------------------------------
// CRC-16/BUYPASS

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

// ---------------------------------------------------------------------------------------------
// Encoding

/// Why a packet could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    #[error("packet too long: more than {MAX_PACKET} bytes on the wire")]
    TooLong,
    #[error("id {0} is not a valid id (0-252, or 254 for broadcast)")]
    BadId(u8),
    #[error("servo {id}: {got} data bytes, the packet declares {want}")]
    DataLength { id: u8, got: usize, want: usize },
}

/// One encoded packet in a fixed buffer.
#[derive(Clone)]
pub struct Frame {
    buf: [u8; MAX_PACKET],
    len: usize,
}

impl Frame {
    pub fn as_bytes(&self) -> &[u8] {
        &self.buf[..self.len]
    }
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl fmt::Debug for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Frame(")?;
        for b in self.as_bytes() {
            write!(f, "{b:02X}")?;
        }
        write!(f, ")")
    }
}

/// Builds one packet, stuffing the parameters as they are pushed.
pub struct FrameBuilder {
    frame: Frame,
    /// How much of `FF FF FD` the last unstuffed bytes match (0..=2).
    matched: u8,
    overflow: bool,
}

impl FrameBuilder {
    /// Start a packet to (or, for a status packet, from) `id`.
    pub fn new(id: u8, instruction: u8) -> Result<Self, EncodeError> {
        if id > MAX_ID && id != BROADCAST_ID {
            return Err(EncodeError::BadId(id));
        }
        let mut buf = [0u8; MAX_PACKET];
        buf[..4].copy_from_slice(&HEADER);
        buf[4] = id;
        buf[7] = instruction;
        Ok(Self {
            frame: Frame { buf, len: 8 },
            matched: 0,
            overflow: false,
        })
    }

    fn raw(&mut self, b: u8) {
        // Two bytes stay free for the CRC.
        if self.frame.len + 2 >= MAX_PACKET {
            self.overflow = true;
            return;
        }
        self.frame.buf[self.frame.len] = b;
        self.frame.len += 1;
    }

    /// Push one parameter byte.
    pub fn u8(&mut self, b: u8) -> &mut Self {
        self.raw(b);
        self.matched = match (self.matched, b) {
            (_, 0xFF) => (self.matched + 1).min(2),
            (2, 0xFD) => {
                self.raw(0xFD);
                0
            }
            _ => 0,
        };
        self
    }
    pub fn u16(&mut self, v: u16) -> &mut Self {
        self.bytes(&v.to_le_bytes())
    }
    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.bytes(&v.to_le_bytes())
    }
    pub fn bytes(&mut self, data: &[u8]) -> &mut Self {
        for &b in data {
            self.u8(b);
        }
        self
    }

    /// Fill in the length and the CRC.
    pub fn finish(&mut self) -> Result<Frame, EncodeError> {
        if self.overflow {
            return Err(EncodeError::TooLong);
        }
        let len = (self.frame.len - 7 + 2) as u16;
        self.frame.buf[5..7].copy_from_slice(&len.to_le_bytes());
        let crc = crc16(&self.frame.buf[..self.frame.len]);
        let n = self.frame.len;
        self.frame.buf[n..n + 2].copy_from_slice(&crc.to_le_bytes());
        self.frame.len += 2;
        Ok(self.frame.clone())
    }
}

/// Any packet: `params` unstuffed (for a status packet, ERR first).
pub fn encode(id: u8, instruction: u8, params: &[u8]) -> Result<Frame, EncodeError> {
    FrameBuilder::new(id, instruction)?.bytes(params).finish()
}

pub fn ping(id: u8) -> Result<Frame, EncodeError> {
    encode(id, inst::PING, &[])
}

/// READ `len` bytes from `address`.
pub fn read(id: u8, address: u16, len: u16) -> Result<Frame, EncodeError> {
    FrameBuilder::new(id, inst::READ)?
        .u16(address)
        .u16(len)
        .finish()
}

/// WRITE `data` at `address`.
pub fn write(id: u8, address: u16, data: &[u8]) -> Result<Frame, EncodeError> {
    FrameBuilder::new(id, inst::WRITE)?
        .u16(address)
        .bytes(data)
        .finish()
}

/// REG_WRITE `data` at `address` (applied on ACTION).
pub fn reg_write(id: u8, address: u16, data: &[u8]) -> Result<Frame, EncodeError> {
    FrameBuilder::new(id, inst::REG_WRITE)?
        .u16(address)
        .bytes(data)
        .finish()
}

pub fn action(id: u8) -> Result<Frame, EncodeError> {
    encode(id, inst::ACTION, &[])
}

/// FACTORY_RESET; `option` 0xFF resets all, 0x01 all but the id, 0x02 all but id and baud.
pub fn factory_reset(id: u8, option: u8) -> Result<Frame, EncodeError> {
    encode(id, inst::FACTORY_RESET, &[option])
}

pub fn reboot(id: u8) -> Result<Frame, EncodeError> {
    encode(id, inst::REBOOT, &[])
}

/// CLEAR with its parameters (0x01 + "DXL" clears the multi-turn position).
pub fn clear(id: u8, params: &[u8]) -> Result<Frame, EncodeError> {
    encode(id, inst::CLEAR, params)
}

/// SYNC_READ `len` bytes from `address` of every servo in `ids` (they answer in this order).
pub fn sync_read(address: u16, len: u16, ids: &[u8]) -> Result<Frame, EncodeError> {
    let mut b = FrameBuilder::new(BROADCAST_ID, inst::SYNC_READ)?;
    b.u16(address).u16(len);
    for &id in ids {
        if id > MAX_ID {
            return Err(EncodeError::BadId(id));
        }
        b.u8(id);
    }
    b.finish()
}

/// SYNC_WRITE `len` bytes at `address`: one `(id, data)` per servo, each `data` `len` long.
pub fn sync_write<'a>(
    address: u16,
    len: u16,
    entries: impl IntoIterator<Item = (u8, &'a [u8])>,
) -> Result<Frame, EncodeError> {
    let mut b = FrameBuilder::new(BROADCAST_ID, inst::SYNC_WRITE)?;
    b.u16(address).u16(len);
    for (id, data) in entries {
        if id > MAX_ID {
            return Err(EncodeError::BadId(id));
        }
        if data.len() != len as usize {
            return Err(EncodeError::DataLength {
                id,
                got: data.len(),
                want: len as usize,
            });
        }
        b.u8(id).bytes(data);
    }
    b.finish()
}

/// BULK_READ: one `(id, address, len)` per servo.
pub fn bulk_read(entries: &[(u8, u16, u16)]) -> Result<Frame, EncodeError> {
    let mut b = FrameBuilder::new(BROADCAST_ID, inst::BULK_READ)?;
    for &(id, address, len) in entries {
        if id > MAX_ID {
            return Err(EncodeError::BadId(id));
        }
        b.u8(id).u16(address).u16(len);
    }
    b.finish()
}

/// BULK_WRITE: one `(id, address, data)` per servo.
pub fn bulk_write<'a>(
    entries: impl IntoIterator<Item = (u8, u16, &'a [u8])>,
) -> Result<Frame, EncodeError> {
    let mut b = FrameBuilder::new(BROADCAST_ID, inst::BULK_WRITE)?;
    for (id, address, data) in entries {
        if id > MAX_ID {
            return Err(EncodeError::BadId(id));
        }
        b.u8(id).u16(address).u16(data.len() as u16).bytes(data);
    }
    b.finish()
}

/// A status packet from `id` with the ERR byte and the data.
pub fn status(id: u8, err: u8, data: &[u8]) -> Result<Frame, EncodeError> {
    FrameBuilder::new(id, inst::STATUS)?
        .u8(err)
        .bytes(data)
        .finish()
}

// ---------------------------------------------------------------------------------------------
// Decoding

/// One decoded packet, parameters unstuffed, in a fixed buffer.
#[derive(Clone)]
pub struct Packet {
    pub id: u8,
    pub instruction: u8,
    len: usize,
    params: [u8; MAX_PARAMS],
    /// True when the sender had not stuffed an `FF FF FD` (the dynamixel-sdk does this).
    pub unstuffed_input: bool,
}

impl Packet {
    /// Every parameter byte, unstuffed (for a status packet, ERR first).
    pub fn params(&self) -> &[u8] {
        &self.params[..self.len]
    }
    pub fn is_status(&self) -> bool {
        self.instruction == inst::STATUS
    }
    /// A status packet's ERR byte.
    pub fn status_error(&self) -> Option<u8> {
        if self.is_status() {
            self.params().first().copied()
        } else {
            None
        }
    }
    /// A status packet's data (the parameters after ERR); an instruction's parameters.
    pub fn data(&self) -> &[u8] {
        if self.is_status() {
            self.params().get(1..).unwrap_or(&[])
        } else {
            self.params()
        }
    }
}

impl PartialEq for Packet {
    fn eq(&self, other: &Self) -> bool {
        self.id == other.id
            && self.instruction == other.instruction
            && self.params() == other.params()
    }
}

impl fmt::Debug for Packet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "Packet {{ id: {}, {} ({:#04x}), params: ",
            self.id,
            inst::name(self.instruction),
            self.instruction
        )?;
        for b in self.params() {
            write!(f, "{b:02X}")?;
        }
        write!(f, " }}")
    }
}

/// What was wrong with the bytes the decoder dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameErrorKind {
    /// Header, id and length looked right; the CRC did not match.
    Crc { id: u8, got: u16, computed: u16 },
    /// The length field is below 3 or above what a packet can hold.
    Length { id: u8, len: u16 },
    /// Bytes that are not part of any packet (garbage, a truncated packet's remains), or, in
    /// strict mode, an unstuffed `FF FF FD`.
    Framing { skipped: usize },
}

impl fmt::Display for FrameErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FrameErrorKind::Crc { id, got, computed } => write!(
                f,
                "CRC mismatch in a packet from/to id {id}: received {got:#06x}, computed {computed:#06x}"
            ),
            FrameErrorKind::Length { id, len } => write!(
                f,
                "length field {len} of a packet from/to id {id} is outside 3..={}",
                MAX_PACKET - 7
            ),
            FrameErrorKind::Framing { skipped } => {
                write!(f, "{skipped} byte(s) outside any valid packet dropped")
            }
        }
    }
}

/// Counters of one decoder.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecoderStats {
    pub packets: u64,
    pub crc_errors: u64,
    /// Length errors, runs of dropped bytes and (strict) stuffing errors.
    pub framing_errors: u64,
    pub bytes_dropped: u64,
    /// Packets accepted although the sender had not stuffed them.
    pub unstuffed_packets: u64,
}

/// One thing the decoder found in the byte stream.
// The packet is carried inline on purpose: boxing it would allocate per frame.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    Packet(Packet),
    Error(FrameErrorKind),
}

const BUF: usize = 2 * MAX_PACKET;

/// Streaming decoder: feed it chunks of any size, take whole packets out.
///
/// It searches for the header, reads the length, waits for the whole packet and checks the
/// CRC. After a CRC or length error it drops only the first header byte and searches again, so
/// a good packet that a truncated or corrupted one swallowed is still found. While it waits for
/// the rest of a packet it also looks further on: a complete packet with a good CRC that starts
/// later in its buffer shows that the one it waits for was cut short, which it then drops (a
/// stuffed packet cannot contain a header, so this never splits a good packet).
#[derive(Clone)]
pub struct Decoder {
    buf: [u8; BUF],
    start: usize,
    end: usize,
    /// Bytes dropped since the last event, reported as one framing error.
    skipped: usize,
    /// Bytes of a packet already reported as bad, dropped without a second report.
    quiet: usize,
    strict: bool,
    stats: DecoderStats,
}

impl Default for Decoder {
    fn default() -> Self {
        Self::new()
    }
}

#[allow(clippy::large_enum_variant)]
enum Parse {
    /// A packet, `n` bytes long, at the start.
    Packet(Packet, usize),
    /// A header at the start but the bytes are bad: drop one byte.
    Bad(FrameErrorKind),
    /// A header at the start, more bytes needed.
    Incomplete,
}

impl Decoder {
    /// A lenient decoder (accepts unstuffed `FF FF FD` from senders that do not stuff).
    pub fn new() -> Self {
        Self {
            buf: [0; BUF],
            start: 0,
            end: 0,
            skipped: 0,
            quiet: 0,
            strict: false,
            stats: DecoderStats::default(),
        }
    }

    /// A decoder that treats an unstuffed `FF FF FD` as a framing error.
    pub fn strict() -> Self {
        Self {
            strict: true,
            ..Self::new()
        }
    }

    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Bytes buffered and not yet decoded.
    pub fn pending(&self) -> usize {
        self.end - self.start
    }

    /// Forget buffered bytes (after a reconnect); counters stay.
    pub fn reset(&mut self) {
        self.start = 0;
        self.end = 0;
        self.skipped = 0;
        self.quiet = 0;
    }

    /// Copy as much of `data` in as fits; returns how many bytes were taken. Take events out
    /// with [`Decoder::next_event`] until it returns `None`, then feed the rest.
    pub fn feed(&mut self, data: &[u8]) -> usize {
        if self.start > 0 && self.end + data.len() > BUF {
            self.buf.copy_within(self.start..self.end, 0);
            self.end -= self.start;
            self.start = 0;
        }
        let n = data.len().min(BUF - self.end);
        self.buf[self.end..self.end + n].copy_from_slice(&data[..n]);
        self.end += n;
        n
    }

    /// Feed `data` whole and hand every event to `f`.
    pub fn push(&mut self, mut data: &[u8], mut f: impl FnMut(Event)) {
        loop {
            let n = self.feed(data);
            data = &data[n..];
            while let Some(ev) = self.next_event() {
                f(ev);
            }
            if data.is_empty() {
                break;
            }
        }
    }

    /// The end of the stream (or a pause long enough that nothing more belongs to what is
    /// buffered): give up on a partial packet and decode what follows it. Hands every event to
    /// `f`; afterwards the buffer is empty.
    pub fn flush(&mut self, mut f: impl FnMut(Event)) {
        loop {
            while let Some(ev) = self.next_event() {
                f(ev);
            }
            if self.pending() == 0 {
                break;
            }
            // A partial packet (or part of a header) is at the start: drop one byte.
            self.drop_bytes(1);
        }
        if let Some(ev) = self.take_skipped() {
            f(ev);
        }
    }

    fn drop_bytes(&mut self, n: usize) {
        self.start += n;
        let silent = n.min(self.quiet);
        self.quiet -= silent;
        self.skipped += n - silent;
        self.stats.bytes_dropped += n as u64;
    }

    fn take_skipped(&mut self) -> Option<Event> {
        if self.skipped == 0 {
            return None;
        }
        let skipped = core::mem::take(&mut self.skipped);
        self.stats.framing_errors += 1;
        Some(Event::Error(FrameErrorKind::Framing { skipped }))
    }

    /// The next packet or error, `None` when more bytes are needed.
    pub fn next_event(&mut self) -> Option<Event> {
        loop {
            let avail = &self.buf[self.start..self.end];
            // Find a (possibly partial) header.
            let pos = find_header_or_prefix(avail);
            if pos > 0 {
                self.drop_bytes(pos);
                continue;
            }
            if avail.len() < 4 || avail[..4] != HEADER {
                // A partial header at the very end, or nothing at all.
                return None;
            }
            match parse_at(avail, self.strict) {
                Parse::Packet(p, n) => {
                    // Garbage before the packet is reported first, the packet next time.
                    if let Some(ev) = self.take_skipped() {
                        return Some(ev);
                    }
                    self.start += n;
                    self.quiet = 0;
                    self.stats.packets += 1;
                    if p.unstuffed_input {
                        self.stats.unstuffed_packets += 1;
                    }
                    return Some(Event::Packet(p));
                }
                Parse::Bad(kind) => {
                    let claimed = u16::from_le_bytes([avail[5], avail[6]]) as usize;
                    if let Some(ev) = self.take_skipped() {
                        return Some(ev);
                    }
                    self.quiet = match kind {
                        FrameErrorKind::Length { .. } => {
                            self.stats.framing_errors += 1;
                            6
                        }
                        FrameErrorKind::Crc { .. } => {
                            self.stats.crc_errors += 1;
                            claimed + 6
                        }
                        FrameErrorKind::Framing { .. } => {
                            self.stats.framing_errors += 1;
                            claimed + 6
                        }
                    };
                    self.start += 1;
                    self.stats.bytes_dropped += 1;
                    return Some(Event::Error(kind));
                }
                Parse::Incomplete => {
                    // Is there a whole good packet further on? Then this one was cut short.
                    if let Some(skip) = good_packet_after(avail, self.strict) {
                        self.drop_bytes(skip);
                        continue;
                    }
                    // Still waiting for the rest. If the buffer is full, it cannot come.
                    if self.start == 0 && self.end == BUF {
                        self.drop_bytes(1);
                        continue;
                    }
                    if self.end == BUF {
                        self.buf.copy_within(self.start..self.end, 0);
                        self.end -= self.start;
                        self.start = 0;
                    }
                    return None;
                }
            }
        }
    }
}

/// Where a complete packet with a good CRC starts in `b` after its first byte, if one does.
fn good_packet_after(b: &[u8], strict: bool) -> Option<usize> {
    let mut off = 1;
    while off + 4 <= b.len() {
        let rest = &b[off..];
        let p = find_header_or_prefix(rest);
        if p + 4 > rest.len() {
            return None;
        }
        if let Parse::Packet(..) = parse_at(&rest[p..], strict) {
            return Some(off + p);
        }
        off += p + 1;
    }
    None
}

/// Index of the first header in `b`, or of a header prefix that runs to the end of `b`, or
/// `b.len()`.
fn find_header_or_prefix(b: &[u8]) -> usize {
    let mut i = 0;
    while i < b.len() {
        if b[i] == 0xFF {
            let tail = &b[i..];
            let k = tail.len().min(4);
            if tail[..k] == HEADER[..k] {
                return i;
            }
        }
        i += 1;
    }
    b.len()
}

/// Parse a packet at the start of `b`, which starts with a header.
fn parse_at(b: &[u8], strict: bool) -> Parse {
    if b.len() < 7 {
        return Parse::Incomplete;
    }
    let id = b[4];
    let len = u16::from_le_bytes([b[5], b[6]]);
    if len < 3 || len as usize > MAX_PACKET - 7 {
        return Parse::Bad(FrameErrorKind::Length { id, len });
    }
    let total = 7 + len as usize;
    if b.len() < total {
        return Parse::Incomplete;
    }
    let computed = crc16(&b[..total - 2]);
    let got = u16::from_le_bytes([b[total - 2], b[total - 1]]);
    if computed != got {
        return Parse::Bad(FrameErrorKind::Crc { id, got, computed });
    }
    let body = &b[8..total - 2];
    let mut p = Packet {
        id,
        instruction: b[7],
        len: 0,
        params: [0; MAX_PARAMS],
        unstuffed_input: false,
    };
    // Remove the stuffing. `matched` tracks how much of FF FF FD the unstuffed output ends in,
    // counting from INST (INST itself is never FF).
    let mut matched = 0u8;
    let mut i = 0;
    while i < body.len() {
        let c = body[i];
        p.params[p.len] = c;
        p.len += 1;
        i += 1;
        matched = match (matched, c) {
            (_, 0xFF) => (matched + 1).min(2),
            (2, 0xFD) => {
                if body.get(i) == Some(&0xFD) {
                    i += 1;
                } else {
                    if strict {
                        return Parse::Bad(FrameErrorKind::Framing { skipped: 1 });
                    }
                    p.unstuffed_input = true;
                }
                0
            }
            _ => 0,
        };
    }
    Parse::Packet(p, total)
}

/// Decode every packet in `bytes` (a whole capture); the stream's end flushes a partial one.
pub fn decode_all(bytes: &[u8], mut f: impl FnMut(Event)) {
    let mut d = Decoder::new();
    d.push(bytes, &mut f);
    d.flush(&mut f);
}

// ---------------------------------------------------------------------------------------------
// Units (X series). Protocol units stay here; everything outside is SI.

/// Position ticks per turn.
pub const TICKS_PER_TURN: f64 = 4096.0;
/// The tick that is 0 rad: the centre of the single-turn range.
pub const POSITION_CENTRE: i32 = 2048;
/// One velocity unit, rpm.
pub const VELOCITY_UNIT_RPM: f64 = 0.229;
/// One current unit, A (XM430).
pub const CURRENT_UNIT_A: f64 = 0.00269;
/// One input-voltage unit, V.
pub const VOLTAGE_UNIT_V: f64 = 0.1;

/// Present/Goal Position ticks to rad (2048 = 0 rad; 4096 ticks per turn).
pub fn position_to_rad(ticks: i32) -> f64 {
    (ticks as f64 - POSITION_CENTRE as f64) * core::f64::consts::TAU / TICKS_PER_TURN
}
/// rad to the nearest position tick (saturating).
pub fn rad_to_position(rad: f64) -> i32 {
    let t = (rad * TICKS_PER_TURN / core::f64::consts::TAU).round() + POSITION_CENTRE as f64;
    t.clamp(i32::MIN as f64, i32::MAX as f64) as i32
}
/// Velocity units (0.229 rpm) to rad/s.
pub fn velocity_to_rad_s(units: i32) -> f64 {
    units as f64 * VELOCITY_UNIT_RPM * core::f64::consts::TAU / 60.0
}
/// rad/s to the nearest velocity unit (saturating).
pub fn rad_s_to_velocity(rad_s: f64) -> i32 {
    let u = (rad_s * 60.0 / (core::f64::consts::TAU * VELOCITY_UNIT_RPM)).round();
    u.clamp(i32::MIN as f64, i32::MAX as f64) as i32
}
/// Current units (2.69 mA) to A.
pub fn current_to_a(units: i16) -> f64 {
    units as f64 * CURRENT_UNIT_A
}
/// A to the nearest current unit (saturating).
pub fn a_to_current(a: f64) -> i16 {
    (a / CURRENT_UNIT_A)
        .round()
        .clamp(i16::MIN as f64, i16::MAX as f64) as i16
}
/// Present Input Voltage units (0.1 V) to V.
pub fn voltage_to_v(units: u16) -> f64 {
    units as f64 / 10.0
}
pub fn v_to_voltage(v: f64) -> u16 {
    (v / VOLTAGE_UNIT_V).round().clamp(0.0, u16::MAX as f64) as u16
}

/// Present current, velocity and position, as one SYNC_READ of addresses 126..136 returns them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PresentCvp {
    pub current: i16,
    pub velocity: i32,
    pub position: i32,
}

/// Bytes of [`PresentCvp`] on the wire.
pub const PRESENT_CVP_LEN: u16 = 10;

impl PresentCvp {
    pub fn parse(data: &[u8]) -> Option<Self> {
        if data.len() != PRESENT_CVP_LEN as usize {
            return None;
        }
        Some(Self {
            current: i16::from_le_bytes([data[0], data[1]]),
            velocity: i32::from_le_bytes([data[2], data[3], data[4], data[5]]),
            position: i32::from_le_bytes([data[6], data[7], data[8], data[9]]),
        })
    }
    pub fn to_bytes(self) -> [u8; 10] {
        let mut b = [0u8; 10];
        b[0..2].copy_from_slice(&self.current.to_le_bytes());
        b[2..6].copy_from_slice(&self.velocity.to_le_bytes());
        b[6..10].copy_from_slice(&self.position.to_le_bytes());
        b
    }
}

/// A model number's name, where known.
pub fn model_name(model: u16) -> Option<&'static str> {
    Some(match model {
        1000 => "XH430-W350",
        1010 => "XH430-W210",
        1020 => "XM430-W350",
        1030 => "XM430-W210",
        1060 => "XL430-W250",
        1070 => "XC430-W150",
        1080 => "XC430-W240",
        1100 => "XH540-W270",
        1110 => "XH540-W150",
        1120 => "XM540-W270",
        1130 => "XM540-W150",
        1190 => "XL330-M077",
        1200 => "XL330-M288",
        _ => return None,
    })
}

#[cfg(test)]
mod tests;
