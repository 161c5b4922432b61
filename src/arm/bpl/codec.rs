//! Sans-I/O codec of the Reach Robotics serial protocol ("BPL").
//!
//! A raw packet carries its fields at the end: `DATA[0..n] | PACKET_ID | DEVICE_ID | LENGTH |
//! CRC8` with `LENGTH = n + 4`; it is COBS-encoded and followed by one `00` delimiter. A raw
//! packet is at most [`MAX_PACKET`] bytes. Everything here is pure: fixed-size buffers, no
//! allocation, no clock, no I/O.
//!
//! Units: the protocol speaks mm and mm/s for the jaws, rad and rad/s for rotary joints and mA
//! for currents. The `*_to_si` / `*_from_si` helpers are the only place those are converted.

use core::fmt;

/// Largest raw packet (data + 4 trailer bytes).
pub const MAX_PACKET: usize = 64;
/// Largest payload.
pub const MAX_DATA: usize = MAX_PACKET - 4;
/// Largest COBS-encoded packet, without the delimiter (one overhead byte per 254 data bytes).
pub const MAX_ENCODED: usize = MAX_PACKET + 1;
/// Largest frame on the wire: encoded packet plus the `00` delimiter.
pub const MAX_WIRE: usize = MAX_ENCODED + 1;
/// The broadcast device id (every device answers; never use it for reads on RS-485).
pub const BROADCAST: u8 = 0xFF;
/// Most packet ids one REQUEST (or HEARTBEAT_SET) may carry.
pub const MAX_REQUEST_IDS: usize = 10;

/// A packet id. Unknown ids are representable; [`PacketId::name`] names the known ones.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct PacketId(pub u8);

macro_rules! packet_ids {
    ($($name:ident = $v:expr),* $(,)?) => {
        impl PacketId {
            $(pub const $name: PacketId = PacketId($v);)*
            /// The spec's name of this id, if it is one we know.
            pub const fn name(self) -> Option<&'static str> {
                match self.0 {
                    $($v => Some(stringify!($name)),)*
                    _ => None,
                }
            }
        }
    };
}

packet_ids! {
    MODE = 0x01,
    VELOCITY = 0x02,
    POSITION = 0x03,
    CURRENT = 0x05,
    TORQUE = 0x0B,
    INDEXED_RELATIVE_POSITION = 0x0D,
    RELATIVE_POSITION = 0x0E,
    POSITION_LIMITS = 0x10,
    VELOCITY_LIMITS = 0x11,
    CURRENT_LIMITS = 0x12,
    SAVE = 0x50,
    REQUEST = 0x60,
    SERIAL_NUMBER = 0x61,
    MODEL_NUMBER = 0x62,
    DEVICE_ID = 0x64,
    TEMPERATURE = 0x66,
    HARDWARE_STATUS_FLAGS = 0x68,
    SOFTWARE_VERSION = 0x6C,
    VOLTAGE = 0x90,
    HEARTBEAT_SET = 0x91,
    HEARTBEAT_FREQUENCY = 0x92,
    KM_END_POS = 0xA1,
    KM_END_VEL = 0xA2,
    FORCE_TORQUE = 0xD8,
    RESET = 0xFD,
}

impl fmt::Display for PacketId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.name() {
            Some(n) => write!(f, "{n} ({:#04x})", self.0),
            None => write!(f, "unknown ({:#04x})", self.0),
        }
    }
}

/// Values of the MODE packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Mode {
    Standby = 0x00,
    Disable = 0x01,
    Position = 0x02,
    Velocity = 0x03,
    Current = 0x04,
    ZeroVelocity = 0x15,
    PositionHold = 0x1D,
    Passive = 0x26,
    /// Bravo MKII only.
    Torque = 0x30,
}

impl Mode {
    pub const fn from_u8(v: u8) -> Option<Mode> {
        Some(match v {
            0x00 => Mode::Standby,
            0x01 => Mode::Disable,
            0x02 => Mode::Position,
            0x03 => Mode::Velocity,
            0x04 => Mode::Current,
            0x15 => Mode::ZeroVelocity,
            0x1D => Mode::PositionHold,
            0x26 => Mode::Passive,
            0x30 => Mode::Torque,
            _ => return None,
        })
    }
    /// Modes in which the device ignores control packets.
    pub const fn ignores_control(self) -> bool {
        matches!(self, Mode::Disable | Mode::Passive)
    }
}

/// Bits of HARDWARE_STATUS_FLAGS (4 bytes, read here as a little-endian u32) that this crate
/// and its emulator use. The spec's full bit table is not among the facts we rely on; the
/// driver passes the raw word on untouched.
pub mod status_flags {
    /// The device is over temperature.
    pub const OVER_TEMPERATURE: u32 = 1 << 0;
    /// The motor is stalled (commanded but not moving against a load).
    pub const STALLED: u32 = 1 << 1;
}

/// Why bytes could not be encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    #[error("payload of {len} bytes exceeds the {MAX_DATA}-byte maximum")]
    TooLong { len: usize },
    #[error("output buffer of {have} bytes is too small, {need} needed")]
    BufferTooSmall { need: usize, have: usize },
    #[error("{what}: {len} ids, 1 to {MAX_REQUEST_IDS} allowed")]
    BadIdList { what: &'static str, len: usize },
}

/// Why a frame (the bytes between two delimiters) was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("COBS framing: {0}")]
    Cobs(CobsError),
    #[error("frame longer than {MAX_ENCODED} encoded bytes before a delimiter")]
    Overlong,
    #[error("packet of {len} bytes is shorter than the 4-byte trailer")]
    TooShort { len: usize },
    #[error("LENGTH field says {field}, packet has {actual} bytes")]
    LengthMismatch { field: u8, actual: usize },
    #[error("CRC mismatch: computed {computed:#04x}, packet carries {received:#04x}")]
    Crc { computed: u8, received: u8 },
}

impl FrameError {
    /// CRC errors and framing errors are counted apart.
    pub fn is_crc(&self) -> bool {
        matches!(self, FrameError::Crc { .. })
    }
}

/// COBS structure errors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CobsError {
    #[error("zero byte inside an encoded frame at offset {0}")]
    ZeroInFrame(usize),
    #[error("code byte at offset {at} runs {over} byte(s) past the frame end")]
    Truncated { at: usize, over: usize },
    #[error("decoded frame does not fit the {0}-byte buffer")]
    Overflow(usize),
    #[error("empty frame")]
    Empty,
}

// ---------------------------------------------------------------------------------------------
// CRC8: width 8, poly 0x4D reflected (0xB2), init 0x00, xor-out 0xFF.

const CRC_POLY_REFLECTED: u8 = 0xB2;

const fn crc_table() -> [u8; 256] {
    let mut t = [0u8; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u8;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ CRC_POLY_REFLECTED
            } else {
                c >> 1
            };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
}

static CRC_TABLE: [u8; 256] = crc_table();

/// The BPL CRC8 of `bytes`.
pub fn crc8(bytes: &[u8]) -> u8 {
    let mut c = 0u8;
    for &b in bytes {
        c = CRC_TABLE[(c ^ b) as usize];
    }
    c ^ 0xFF
}

// ---------------------------------------------------------------------------------------------
// COBS

/// COBS-encode `src` into `out` (no delimiter). Returns the encoded length.
pub fn cobs_encode(src: &[u8], out: &mut [u8]) -> Result<usize, EncodeError> {
    let need = src.len() + src.len() / 254 + 1;
    if out.len() < need {
        return Err(EncodeError::BufferTooSmall {
            need,
            have: out.len(),
        });
    }
    let mut code_at = 0;
    let mut w = 1;
    let mut code: u8 = 1;
    for &b in src {
        if b == 0 {
            out[code_at] = code;
            code_at = w;
            w += 1;
            code = 1;
        } else {
            out[w] = b;
            w += 1;
            code += 1;
            if code == 0xFF {
                out[code_at] = code;
                code_at = w;
                w += 1;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    Ok(w)
}

/// Decode one COBS frame (without its delimiter) into `out`. Returns the decoded length.
pub fn cobs_decode(src: &[u8], out: &mut [u8]) -> Result<usize, CobsError> {
    if src.is_empty() {
        return Err(CobsError::Empty);
    }
    let mut r = 0;
    let mut w = 0;
    while r < src.len() {
        let code = src[r] as usize;
        if code == 0 {
            return Err(CobsError::ZeroInFrame(r));
        }
        let end = r + code;
        if end > src.len() {
            return Err(CobsError::Truncated {
                at: r,
                over: end - src.len(),
            });
        }
        let run = &src[r + 1..end];
        if let Some(z) = run.iter().position(|&b| b == 0) {
            return Err(CobsError::ZeroInFrame(r + 1 + z));
        }
        if w + run.len() > out.len() {
            return Err(CobsError::Overflow(out.len()));
        }
        out[w..w + run.len()].copy_from_slice(run);
        w += run.len();
        r = end;
        if code != 0xFF && r < src.len() {
            if w >= out.len() {
                return Err(CobsError::Overflow(out.len()));
            }
            out[w] = 0;
            w += 1;
        }
    }
    Ok(w)
}

// ---------------------------------------------------------------------------------------------
// Packets

/// One decoded packet. `Copy`, fixed size: decoding never allocates.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Packet {
    pub device_id: u8,
    pub packet_id: PacketId,
    len: u8,
    buf: [u8; MAX_DATA],
}

impl fmt::Debug for Packet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Packet")
            .field("device_id", &self.device_id)
            .field("packet_id", &self.packet_id)
            .field("data", &self.data())
            .finish()
    }
}

impl Packet {
    /// A packet with `data` (at most [`MAX_DATA`] bytes).
    pub fn new(device_id: u8, packet_id: PacketId, data: &[u8]) -> Result<Self, EncodeError> {
        if data.len() > MAX_DATA {
            return Err(EncodeError::TooLong { len: data.len() });
        }
        let mut buf = [0u8; MAX_DATA];
        buf[..data.len()].copy_from_slice(data);
        Ok(Self {
            device_id,
            packet_id,
            len: data.len() as u8,
            buf,
        })
    }
    pub fn data(&self) -> &[u8] {
        &self.buf[..self.len as usize]
    }
    /// Wire bytes (delimiter included) into `out`.
    pub fn encode(&self, out: &mut [u8]) -> Result<usize, EncodeError> {
        encode_packet(self.device_id, self.packet_id, self.data(), out)
    }
    /// The payload as one f32, if it is exactly 4 bytes.
    pub fn f32(&self) -> Option<f32> {
        parse_f32(self.data())
    }
}

/// Build the raw packet (trailer and CRC) into `raw`; returns its length.
pub fn build_raw(
    device_id: u8,
    packet_id: PacketId,
    data: &[u8],
    raw: &mut [u8; MAX_PACKET],
) -> Result<usize, EncodeError> {
    if data.len() > MAX_DATA {
        return Err(EncodeError::TooLong { len: data.len() });
    }
    let n = data.len();
    raw[..n].copy_from_slice(data);
    raw[n] = packet_id.0;
    raw[n + 1] = device_id;
    raw[n + 2] = (n + 4) as u8;
    raw[n + 3] = crc8(&raw[..n + 3]);
    Ok(n + 4)
}

/// Encode one packet as wire bytes, the `00` delimiter included. Returns the byte count.
pub fn encode_packet(
    device_id: u8,
    packet_id: PacketId,
    data: &[u8],
    out: &mut [u8],
) -> Result<usize, EncodeError> {
    let mut raw = [0u8; MAX_PACKET];
    let n = build_raw(device_id, packet_id, data, &mut raw)?;
    encode_raw(&raw[..n], out)
}

/// COBS-encode a raw packet and append the delimiter.
pub fn encode_raw(raw: &[u8], out: &mut [u8]) -> Result<usize, EncodeError> {
    let need = raw.len() + raw.len() / 254 + 2;
    if out.len() < need {
        return Err(EncodeError::BufferTooSmall {
            need,
            have: out.len(),
        });
    }
    let n = cobs_encode(raw, out)?;
    out[n] = 0;
    Ok(n + 1)
}

/// Check a raw (COBS-decoded) packet: length field and CRC.
pub fn parse_raw(raw: &[u8]) -> Result<Packet, FrameError> {
    let n = raw.len();
    if n < 4 {
        return Err(FrameError::TooShort { len: n });
    }
    if n > MAX_PACKET || raw[n - 2] as usize != n {
        return Err(FrameError::LengthMismatch {
            field: raw[n - 2],
            actual: n,
        });
    }
    let computed = crc8(&raw[..n - 1]);
    if computed != raw[n - 1] {
        return Err(FrameError::Crc {
            computed,
            received: raw[n - 1],
        });
    }
    let mut buf = [0u8; MAX_DATA];
    buf[..n - 4].copy_from_slice(&raw[..n - 4]);
    Ok(Packet {
        device_id: raw[n - 3],
        packet_id: PacketId(raw[n - 4]),
        len: (n - 4) as u8,
        buf,
    })
}

/// Decode one frame: the encoded bytes between two delimiters (the delimiter excluded).
pub fn decode_frame(encoded: &[u8]) -> Result<Packet, FrameError> {
    if encoded.len() > MAX_ENCODED {
        return Err(FrameError::Overlong);
    }
    let mut raw = [0u8; MAX_ENCODED];
    let n = cobs_decode(encoded, &mut raw).map_err(FrameError::Cobs)?;
    parse_raw(&raw[..n])
}

/// Streaming decoder: feed it arbitrary chunks of received bytes, get whole packets out.
///
/// It resynchronises on every delimiter. When the bytes before a delimiter do not form a good
/// packet (garbage, a frame that lost its tail and its delimiter and so ran into the next one,
/// a corrupted byte), the error is counted and reported, and the decoder then looks for a good
/// packet that ends at that delimiter (a good frame preceded by junk), so the next good frame
/// is not lost. Bytes beyond [`MAX_ENCODED`] without a delimiter slide out of a fixed window.
#[derive(Clone)]
pub struct Decoder {
    buf: [u8; MAX_ENCODED],
    len: usize,
    /// Bytes were discarded from the front of the window since the last delimiter.
    slid: bool,
    pending: Option<Packet>,
    crc_errors: u64,
    framing_errors: u64,
    packets: u64,
}

impl Default for Decoder {
    fn default() -> Self {
        Self::new()
    }
}

impl fmt::Debug for Decoder {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Decoder")
            .field("buffered", &self.len)
            .field("crc_errors", &self.crc_errors)
            .field("framing_errors", &self.framing_errors)
            .field("packets", &self.packets)
            .finish()
    }
}

impl Decoder {
    pub const fn new() -> Self {
        Self {
            buf: [0; MAX_ENCODED],
            len: 0,
            slid: false,
            pending: None,
            crc_errors: 0,
            framing_errors: 0,
            packets: 0,
        }
    }

    /// Frames rejected for their CRC.
    pub fn crc_errors(&self) -> u64 {
        self.crc_errors
    }
    /// Frames rejected for their structure (COBS, length, overlong).
    pub fn framing_errors(&self) -> u64 {
        self.framing_errors
    }
    /// Good packets yielded.
    pub fn packets(&self) -> u64 {
        self.packets
    }
    /// Bytes of an unfinished frame held since the last delimiter.
    pub fn buffered(&self) -> usize {
        self.len
    }
    /// Forget any partial frame (e.g. after reopening the port). Counters are kept.
    pub fn clear(&mut self) {
        self.len = 0;
        self.slid = false;
        self.pending = None;
    }

    fn count(&mut self, e: &FrameError) {
        if e.is_crc() {
            self.crc_errors += 1;
        } else {
            self.framing_errors += 1;
        }
    }

    /// Consume bytes from the front of `input` until a packet or an error comes out, or the
    /// input is used up (`None`). Call again until `None`: one delimiter can give an error and
    /// then the good packet found behind it.
    pub fn next_event(&mut self, input: &mut &[u8]) -> Option<Result<Packet, FrameError>> {
        if let Some(p) = self.pending.take() {
            self.packets += 1;
            return Some(Ok(p));
        }
        while !input.is_empty() {
            // Take the bytes up to the next delimiter in bulk.
            let (body, found) = match input.iter().position(|&b| b == 0) {
                Some(z) => (&input[..z], true),
                None => (*input, false),
            };
            *input = &input[body.len() + usize::from(found)..];
            self.append(body);
            if !found {
                break;
            }
            // A delimiter.
            let len = core::mem::replace(&mut self.len, 0);
            let slid = core::mem::replace(&mut self.slid, false);
            if len == 0 {
                continue; // idle delimiters
            }
            let whole = if slid {
                Err(FrameError::Overlong)
            } else {
                decode_frame(&self.buf[..len])
            };
            match whole {
                Ok(p) => {
                    self.packets += 1;
                    return Some(Ok(p));
                }
                Err(e) => {
                    self.count(&e);
                    // After a slide the whole window may itself be the good frame.
                    self.pending = self.recover(usize::from(!slid), len);
                    return Some(Err(e));
                }
            }
        }
        None
    }

    /// Append non-zero bytes; beyond the window, the oldest slide out.
    fn append(&mut self, body: &[u8]) {
        if self.len + body.len() <= MAX_ENCODED {
            self.buf[self.len..self.len + body.len()].copy_from_slice(body);
            self.len += body.len();
            return;
        }
        self.slid = true;
        if body.len() >= MAX_ENCODED {
            self.buf.copy_from_slice(&body[body.len() - MAX_ENCODED..]);
        } else {
            let keep = MAX_ENCODED - body.len();
            self.buf.copy_within(self.len - keep..self.len, 0);
            self.buf[keep..].copy_from_slice(body);
        }
        self.len = MAX_ENCODED;
    }

    /// The longest proper suffix of the window that is a good packet: a good frame whose start
    /// was glued to junk because a delimiter was lost.
    fn recover(&self, first: usize, len: usize) -> Option<Packet> {
        // A packet has at least 4 raw bytes, so at least 5 encoded ones.
        (first..len.saturating_sub(4)).find_map(|s| decode_frame(&self.buf[s..len]).ok())
    }

    /// Like [`Decoder::next_event`], skipping (but counting) errors.
    pub fn next_packet(&mut self, input: &mut &[u8]) -> Option<Packet> {
        loop {
            match self.next_event(input)? {
                Ok(p) => return Some(p),
                Err(_) => continue,
            }
        }
    }
}

/// What [`split_datagram`] found in one datagram besides its good packets.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DatagramTail {
    /// Good packets handed on.
    pub packets: usize,
    /// Frames rejected (CRC or framing), as `dec` also counts them.
    pub rejected: usize,
    /// Bytes after the last delimiter: a partial packet, dropped (and counted by `dec` as a
    /// framing error), never carried into the next datagram.
    pub truncated: usize,
}

/// Split one UDP datagram into packets: every good packet goes to `each` in order; junk
/// between delimiters and bad frames are counted by `dec` and skipped. The datagram stands
/// alone: `dec` starts empty and a tail without its delimiter is dropped as a framing error,
/// since a packet never spans two datagrams.
pub fn split_datagram(
    dec: &mut Decoder,
    datagram: &[u8],
    mut each: impl FnMut(Packet),
) -> DatagramTail {
    dec.clear();
    let mut tail = DatagramTail::default();
    let mut rest = datagram;
    while let Some(ev) = dec.next_event(&mut rest) {
        match ev {
            Ok(p) => {
                tail.packets += 1;
                each(p);
            }
            Err(_) => tail.rejected += 1,
        }
    }
    tail.truncated = dec.buffered();
    if tail.truncated > 0 {
        dec.framing_errors += 1;
        dec.clear();
    }
    tail
}

// ---------------------------------------------------------------------------------------------
// Typed payloads

/// One little-endian f32 payload.
pub fn parse_f32(data: &[u8]) -> Option<f32> {
    let b: [u8; 4] = data.try_into().ok()?;
    Some(f32::from_le_bytes(b))
}

/// `N` little-endian f32s, when the payload is exactly `4 N` bytes.
pub fn parse_f32s<const N: usize>(data: &[u8]) -> Option<[f32; N]> {
    if data.len() != 4 * N {
        return None;
    }
    let mut out = [0f32; N];
    for (o, c) in out.iter_mut().zip(data.chunks_exact(4)) {
        *o = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
    }
    Some(out)
}

/// Write `values` as little-endian f32s into `buf`; returns the byte count.
pub fn put_f32s(values: &[f32], buf: &mut [u8]) -> usize {
    for (c, v) in buf.chunks_exact_mut(4).zip(values) {
        c.copy_from_slice(&v.to_le_bytes());
    }
    4 * values.len().min(buf.len() / 4)
}

/// A packet of f32 values (POSITION, *_LIMITS, FORCE_TORQUE, ...).
pub fn encode_f32s(
    device_id: u8,
    packet_id: PacketId,
    values: &[f32],
    out: &mut [u8],
) -> Result<usize, EncodeError> {
    if values.len() * 4 > MAX_DATA {
        return Err(EncodeError::TooLong {
            len: values.len() * 4,
        });
    }
    let mut data = [0u8; MAX_DATA];
    let n = put_f32s(values, &mut data);
    encode_packet(device_id, packet_id, &data[..n], out)
}

pub fn encode_f32(
    device_id: u8,
    packet_id: PacketId,
    value: f32,
    out: &mut [u8],
) -> Result<usize, EncodeError> {
    encode_packet(device_id, packet_id, &value.to_le_bytes(), out)
}

pub fn encode_mode(device_id: u8, mode: Mode, out: &mut [u8]) -> Result<usize, EncodeError> {
    encode_packet(device_id, PacketId::MODE, &[mode as u8], out)
}

/// REQUEST: ask `device_id` for 1 to 10 packets; it answers one packet per id.
pub fn encode_request(
    device_id: u8,
    ids: &[PacketId],
    out: &mut [u8],
) -> Result<usize, EncodeError> {
    if ids.is_empty() || ids.len() > MAX_REQUEST_IDS {
        return Err(EncodeError::BadIdList {
            what: "REQUEST",
            len: ids.len(),
        });
    }
    let mut data = [0u8; MAX_REQUEST_IDS];
    for (d, id) in data.iter_mut().zip(ids) {
        *d = id.0;
    }
    encode_packet(device_id, PacketId::REQUEST, &data[..ids.len()], out)
}

/// HEARTBEAT_SET: the packets a device streams, exactly 10 id bytes, zero padded.
pub fn encode_heartbeat_set(
    device_id: u8,
    ids: &[PacketId],
    out: &mut [u8],
) -> Result<usize, EncodeError> {
    if ids.len() > MAX_REQUEST_IDS {
        return Err(EncodeError::BadIdList {
            what: "HEARTBEAT_SET",
            len: ids.len(),
        });
    }
    let mut data = [0u8; MAX_REQUEST_IDS];
    for (d, id) in data.iter_mut().zip(ids) {
        *d = id.0;
    }
    encode_packet(device_id, PacketId::HEARTBEAT_SET, &data, out)
}

/// HEARTBEAT_FREQUENCY in Hz (0 stops the stream).
pub fn encode_heartbeat_frequency(
    device_id: u8,
    hz: u8,
    out: &mut [u8],
) -> Result<usize, EncodeError> {
    encode_packet(device_id, PacketId::HEARTBEAT_FREQUENCY, &[hz], out)
}

/// *_LIMITS payload: (max, min).
pub fn parse_limits(data: &[u8]) -> Option<(f32, f32)> {
    parse_f32s::<2>(data).map(|[max, min]| (max, min))
}

pub fn encode_limits(
    device_id: u8,
    packet_id: PacketId,
    max: f32,
    min: f32,
    out: &mut [u8],
) -> Result<usize, EncodeError> {
    encode_f32s(device_id, packet_id, &[max, min], out)
}

/// HARDWARE_STATUS_FLAGS: 4 bytes, as a little-endian word.
pub fn parse_status_flags(data: &[u8]) -> Option<u32> {
    let b: [u8; 4] = data.try_into().ok()?;
    Some(u32::from_le_bytes(b))
}

/// SOFTWARE_VERSION: 3 bytes, major.minor.patch.
pub fn parse_software_version(data: &[u8]) -> Option<[u8; 3]> {
    data.try_into().ok()
}

/// SERIAL_NUMBER and MODEL_NUMBER are sent as one f32 holding an integer value; other
/// payload lengths are read as a little-endian unsigned integer (up to 8 bytes).
pub fn parse_number(data: &[u8]) -> Option<u64> {
    if let Some(f) = parse_f32(data) {
        return (f.is_finite() && f >= 0.0).then_some(f as u64);
    }
    if data.is_empty() || data.len() > 8 {
        return None;
    }
    let mut b = [0u8; 8];
    b[..data.len()].copy_from_slice(data);
    Some(u64::from_le_bytes(b))
}

/// FORCE_TORQUE: fx, fy, fz (N), tx, ty, tz (N·m).
pub fn parse_force_torque(data: &[u8]) -> Option<[f32; 6]> {
    parse_f32s::<6>(data)
}

// ---------------------------------------------------------------------------------------------
// Units: protocol <-> SI. The only place protocol units are converted.

const MM_PER_M: f64 = 1000.0;
const MA_PER_A: f64 = 1000.0;

/// POSITION/VELOCITY payload to SI: mm -> m (jaws, `linear`), rad stays rad.
pub fn motion_to_si(protocol: f32, linear: bool) -> f64 {
    if linear {
        protocol as f64 / MM_PER_M
    } else {
        protocol as f64
    }
}

/// SI position/velocity to the POSITION/VELOCITY payload: m -> mm for the jaws.
pub fn motion_from_si(si: f64, linear: bool) -> f32 {
    if linear {
        (si * MM_PER_M) as f32
    } else {
        si as f32
    }
}

/// CURRENT payload (mA) to A.
pub fn current_to_si(ma: f32) -> f64 {
    ma as f64 / MA_PER_A
}

/// A to the CURRENT payload (mA).
pub fn current_from_si(a: f64) -> f32 {
    (a * MA_PER_A) as f32
}

/// Seconds on the wire for `bytes` at `baud`, 8N1 (10 bits per byte).
pub fn wire_time_s(bytes: usize, baud: u32) -> f64 {
    bytes as f64 * 10.0 / baud.max(1) as f64
}

#[cfg(test)]
mod tests;
