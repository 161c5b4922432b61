//! The streaming [`Decoder`]: header search, length and CRC checks, lenient or strict
//! unstuffing, and resynchronisation after bad bytes.

use core::fmt;

use super::crc::crc16;
use super::*;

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
pub(super) enum Parse {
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
pub(super) fn parse_at(b: &[u8], strict: bool) -> Parse {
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
