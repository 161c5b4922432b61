//! MAVLink framing without I/O: bytes in, checked frames (or a counted reason for dropping
//! them) out; and the encoders for what the component sends.
//!
//! The parser finds frames in a byte stream (a TCP stream, or one UDP datagram at a time),
//! checks the length, the message id against our dialect and the CRC (with the message's
//! CRC_EXTRA), and decodes the payload. A frame whose payload the typed decoder rejects (an
//! enum value our dialect does not know) is still returned as [`Inbound::Undecodable`] with its
//! raw payload, so that a COMMAND_LONG carrying an unknown command can be answered.
//!
//! On a link with a signing key ([`FrameParser::with_signing`]) every frame that passed its CRC
//! is also checked by the link's [`LinkSigner`]: a bad signature, a replay, or an unsigned
//! frame where those are refused is dropped whole and counted.

use mavlink::{MavHeader, MavlinkVersion, Message};

use super::dialect::MavMessage;
use super::signing::{LinkSigner, Refusal, IFLAG_SIGNED, SIGNATURE_LEN};

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
/// Bytes kept at most while waiting for the rest of a frame.
const MAX_BUFFER: usize = 4096;

/// Why an inbound frame (or some bytes) was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reject {
    /// Bytes that were not the start of a frame.
    Junk,
    /// The checksum did not match (with our CRC_EXTRA for the message id).
    Crc,
    /// A message id our dialect does not have.
    UnknownId,
    /// MAVLink 2 incompatibility flags we do not implement.
    Flags,
    /// A frame cut short (the end of a datagram, or a closed stream).
    Truncated,
    /// The payload did not decode (and it is no command we could still answer).
    Payload,
    /// A signature that does not match the link's key.
    Signature,
    /// A signed frame not newer than the last of its stream, or more than a minute old.
    Replay,
    /// An unsigned (or MAVLink 1) frame on a link that refuses them.
    Unsigned,
}

impl From<Refusal> for Reject {
    fn from(r: Refusal) -> Self {
        match r {
            Refusal::Signature => Self::Signature,
            Refusal::Replay => Self::Replay,
            Refusal::Unsigned => Self::Unsigned,
        }
    }
}

/// Counters of dropped input, by cause, and of what was taken in.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameCounters {
    pub frames_ok: u64,
    pub junk_bytes: u64,
    pub crc: u64,
    pub unknown_id: u64,
    pub flags: u64,
    pub truncated: u64,
    pub payload: u64,
    /// Bad signatures, replays, and unsigned frames where they are refused.
    pub signature: u64,
    pub replay: u64,
    pub unsigned: u64,
    /// Signed frames taken in with a valid signature (on a link with a key).
    pub signed_ok: u64,
    /// Signed frames taken in unchecked (on a link without a key, as the spec has it).
    pub signed_unverified: u64,
}

impl FrameCounters {
    pub fn count(&mut self, r: Reject, n: usize) {
        let n = n as u64;
        match r {
            Reject::Junk => self.junk_bytes += n,
            Reject::Crc => self.crc += 1,
            Reject::UnknownId => self.unknown_id += 1,
            Reject::Flags => self.flags += 1,
            Reject::Truncated => self.truncated += 1,
            Reject::Payload => self.payload += 1,
            Reject::Signature => self.signature += 1,
            Reject::Replay => self.replay += 1,
            Reject::Unsigned => self.unsigned += 1,
        }
    }

    /// Frames dropped (junk bytes not included).
    pub fn rejected_frames(&self) -> u64 {
        self.crc
            + self.unknown_id
            + self.flags
            + self.truncated
            + self.payload
            + self.signature
            + self.replay
            + self.unsigned
    }

    pub fn add(&mut self, o: &FrameCounters) {
        self.frames_ok += o.frames_ok;
        self.junk_bytes += o.junk_bytes;
        self.crc += o.crc;
        self.unknown_id += o.unknown_id;
        self.flags += o.flags;
        self.truncated += o.truncated;
        self.payload += o.payload;
        self.signature += o.signature;
        self.replay += o.replay;
        self.unsigned += o.unsigned;
        self.signed_ok += o.signed_ok;
        self.signed_unverified += o.signed_unverified;
    }
}

/// One checked inbound frame. (Moved once per frame: not boxed, which would allocate.)
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Inbound {
    Message(MavHeader, MavMessage),
    /// The CRC matched but the typed decoder refused the payload (e.g. an unknown enum value).
    /// `payload` is zero-extended to the message's full length.
    Undecodable {
        header: MavHeader,
        msg_id: u32,
        payload: Vec<u8>,
    },
}

/// A frame splitter over a byte stream.
#[derive(Debug, Default)]
pub struct FrameParser {
    buf: Vec<u8>,
    /// The raw bytes of the frame [`Self::next_frame`] returned last.
    last: Vec<u8>,
    pub counters: FrameCounters,
    /// The link's signing checks; `None`: signatures are not checked, unsigned frames taken.
    signer: Option<LinkSigner>,
}

fn known_id(id: u32) -> bool {
    MavMessage::default_message_from_id(id).is_some()
}

impl FrameParser {
    pub fn new() -> Self {
        Self::default()
    }

    /// A parser that checks every frame with `signer` (signature, replay, unsigned).
    pub fn with_signing(signer: Option<LinkSigner>) -> Self {
        Self {
            signer,
            ..Self::default()
        }
    }

    /// Append received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        if self.buf.len() + bytes.len() > MAX_BUFFER {
            // Never grows without bound: what cannot be a frame start is junk anyway.
            let n = self.buf.len();
            self.counters.count(Reject::Junk, n);
            self.buf.clear();
        }
        self.buf.extend_from_slice(bytes);
    }

    /// The end of a datagram or of a stream: whatever is left is a truncated frame (or junk).
    pub fn finish(&mut self) {
        if self.buf.is_empty() {
            return;
        }
        if matches!(self.buf[0], STX_V1 | STX_V2) {
            self.counters.count(Reject::Truncated, 1);
        } else {
            let n = self.buf.len();
            self.counters.count(Reject::Junk, n);
        }
        self.buf.clear();
    }

    /// Parse everything buffered; the frames found in order. Rejected frames are counted.
    pub fn drain(&mut self) -> Vec<Inbound> {
        let mut out = Vec::new();
        while let Some(r) = self.next_frame() {
            out.push(r);
        }
        out
    }

    /// The link's signing, if it has a key.
    pub fn signer(&self) -> Option<&LinkSigner> {
        self.signer.as_ref()
    }

    /// The raw bytes (header to CRC, and the signature if any) of the last frame returned.
    pub fn last_frame(&self) -> &[u8] {
        &self.last
    }

    /// The next frame, or `None` when more bytes are needed.
    pub fn next_frame(&mut self) -> Option<Inbound> {
        loop {
            let start = self.buf.iter().position(|&b| b == STX_V1 || b == STX_V2);
            match start {
                None => {
                    let n = self.buf.len();
                    self.counters.count(Reject::Junk, n);
                    self.buf.clear();
                    return None;
                }
                Some(0) => {}
                Some(k) => {
                    self.counters.count(Reject::Junk, k);
                    self.buf.drain(..k);
                }
            }
            match self.try_frame() {
                Step::NeedMore => return None,
                Step::Skip(r) => {
                    // Resynchronise one byte further.
                    self.counters.count(r, 1);
                    self.buf.drain(..1);
                }
                Step::Drop(r, len) => {
                    self.counters.count(r, 1);
                    self.buf.drain(..len.min(self.buf.len()));
                }
                Step::Frame(f, len) => {
                    self.last.clear();
                    self.last.extend_from_slice(&self.buf[..len]);
                    self.buf.drain(..len);
                    self.counters.frames_ok += 1;
                    return Some(f);
                }
            }
        }
    }

    fn try_frame(&mut self) -> Step {
        let b = &self.buf;
        let v2 = b[0] == STX_V2;
        let hdr = if v2 { 10 } else { 6 };
        if b.len() < hdr {
            return Step::NeedMore;
        }
        let len = b[1] as usize;
        let (flags, seq, sys, comp, id) = if v2 {
            (
                b[2],
                b[4],
                b[5],
                b[6],
                u32::from_le_bytes([b[7], b[8], b[9], 0]),
            )
        } else {
            (0, b[2], b[3], b[4], u32::from(b[5]))
        };
        let signed = flags & IFLAG_SIGNED != 0;
        let total = hdr + len + 2 + if signed { SIGNATURE_LEN } else { 0 };
        if b.len() < total {
            return Step::NeedMore;
        }
        if flags & !IFLAG_SIGNED != 0 {
            return Step::Skip(Reject::Flags);
        }
        if !known_id(id) {
            // Another dialect's message (its CRC cannot be checked without its CRC_EXTRA): the
            // whole frame goes, as a router would skip it, so that its payload is not searched
            // for frame starts.
            return Step::Drop(Reject::UnknownId, total);
        }
        let crc_end = hdr + len;
        let crc = mavlink::calculate_crc(&b[1..crc_end], MavMessage::extra_crc(id));
        if crc != u16::from_le_bytes([b[crc_end], b[crc_end + 1]]) {
            return Step::Skip(Reject::Crc);
        }
        if let Some(s) = self.signer.as_mut() {
            if let Err(r) = s.check(&b[..total]) {
                // a whole frame (its CRC matched): none of it is searched for frame starts
                return Step::Drop(r.into(), total);
            }
            if signed {
                self.counters.signed_ok += 1;
            }
        } else if signed {
            self.counters.signed_unverified += 1;
        }
        let header = MavHeader {
            system_id: u32::from(sys),
            component_id: comp,
            sequence: seq,
        };
        let version = if v2 {
            MavlinkVersion::V2
        } else {
            MavlinkVersion::V1
        };
        let payload = &b[hdr..crc_end];
        match MavMessage::parse(version, id, payload) {
            Ok(m) => Step::Frame(Inbound::Message(header, m), total),
            Err(_) => {
                let mut p = payload.to_vec();
                p.resize(255, 0);
                Step::Frame(
                    Inbound::Undecodable {
                        header,
                        msg_id: id,
                        payload: p,
                    },
                    total,
                )
            }
        }
    }
}

#[allow(clippy::large_enum_variant)]
enum Step {
    NeedMore,
    /// Not a frame here: resynchronise one byte further.
    Skip(Reject),
    /// A whole frame we cannot use (another dialect's message): drop all of it.
    Drop(Reject, usize),
    Frame(Inbound, usize),
}

/// Encode a message as a MAVLink 2 frame (unsigned, trailing zeros of the payload trimmed).
pub fn encode_v2(header: MavHeader, msg: &MavMessage) -> Vec<u8> {
    let mut payload = [0u8; 255];
    let n = msg.ser(MavlinkVersion::V2, &mut payload);
    frame_v2(header, msg.message_id(), &payload[..n])
}

/// Build a MAVLink 2 frame around a payload (trailing zeros trimmed, as MAVLink 2 allows).
pub fn frame_v2(header: MavHeader, msg_id: u32, payload: &[u8]) -> Vec<u8> {
    let mut n = payload.len().min(255);
    while n > 1 && payload[n - 1] == 0 {
        n -= 1;
    }
    let id = msg_id.to_le_bytes();
    let mut out = Vec::with_capacity(12 + n);
    out.extend_from_slice(&[
        STX_V2,
        n as u8,
        0,
        0,
        header.sequence,
        header.system_id as u8,
        header.component_id,
        id[0],
        id[1],
        id[2],
    ]);
    out.extend_from_slice(&payload[..n]);
    let crc = mavlink::calculate_crc(&out[1..], MavMessage::extra_crc(msg_id));
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// The COMMAND_ACK for a command id our dialect's `MavCmd` may not have (built by hand: the
/// typed struct cannot hold such a value).
pub fn raw_command_ack_payload(
    command: u16,
    result: u8,
    target_system: u8,
    target_component: u8,
) -> [u8; 10] {
    let c = command.to_le_bytes();
    // base fields: command (u16), result (u8); extensions: progress (u8), result_param2 (i32),
    // target_system, target_component.
    [
        c[0],
        c[1],
        result,
        0,
        0,
        0,
        0,
        0,
        target_system,
        target_component,
    ]
}

/// Command id, target system and component read from the raw payload of a COMMAND_LONG or
/// COMMAND_INT (`payload` zero-extended to full length).
pub fn raw_command_fields(msg_id: u32, payload: &[u8]) -> Option<(u16, u8, u8)> {
    use super::dialect::{COMMAND_INT_DATA, COMMAND_LONG_DATA};
    use mavlink::MessageData;
    // COMMAND_LONG: 7 f32, then command u16, target_system, target_component, confirmation.
    // COMMAND_INT: 4 f32, x i32, y i32, z f32, then command u16, target_system, ...
    let at = match msg_id {
        COMMAND_LONG_DATA::ID | COMMAND_INT_DATA::ID => 28,
        _ => return None,
    };
    let p = payload.get(at..at + 4)?;
    Some((u16::from_le_bytes([p[0], p[1]]), p[2], p[3]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::dialect as d;
    use mavlink::MessageData;

    fn hb() -> MavMessage {
        MavMessage::HEARTBEAT(d::HEARTBEAT_DATA::default())
    }

    fn h() -> MavHeader {
        MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 7,
        }
    }

    #[test]
    fn our_encoding_is_read_by_the_mavlink_crate_and_by_our_parser() {
        let f = encode_v2(h(), &hb());
        let mut r = mavlink::MavlinkReader::new(&f[..]);
        let (hh, m) = r.read_message::<MavMessage>(MavlinkVersion::V2).unwrap();
        assert_eq!((hh, m), (h(), hb()));
        let mut p = FrameParser::new();
        p.push(&f);
        assert_eq!(p.drain(), vec![Inbound::Message(h(), hb())]);
    }

    #[test]
    fn junk_crc_and_truncation_are_counted_and_the_next_frame_is_found() {
        let good = encode_v2(h(), &hb());
        let mut bad = good.clone();
        let k = bad.len() - 3;
        bad[k] ^= 0x55;
        let mut p = FrameParser::new();
        p.push(&[1, 2, 3]);
        p.push(&bad);
        p.push(&good);
        p.push(&good[..5]);
        let got = p.drain();
        p.finish();
        assert_eq!(got, vec![Inbound::Message(h(), hb())]);
        assert_eq!(p.counters.crc, 1);
        assert_eq!(p.counters.truncated, 1);
        assert!(p.counters.junk_bytes >= 3);
        assert_eq!(p.counters.frames_ok, 1);
    }

    #[test]
    fn a_command_long_with_an_unknown_command_keeps_its_id() {
        let cmd = MavMessage::COMMAND_LONG(d::COMMAND_LONG_DATA {
            target_system: 1,
            target_component: 25,
            command: d::MavCmd::MAV_CMD_USER_1,
            ..Default::default()
        });
        let mut payload = [0u8; 255];
        let n = cmd.ser(MavlinkVersion::V2, &mut payload);
        payload[28..30].copy_from_slice(&4242u16.to_le_bytes());
        let f = frame_v2(h(), d::COMMAND_LONG_DATA::ID, &payload[..n]);
        let mut p = FrameParser::new();
        p.push(&f);
        let got = p.drain();
        let [Inbound::Undecodable {
            msg_id, payload, ..
        }] = &got[..]
        else {
            panic!("{got:?}")
        };
        assert_eq!(raw_command_fields(*msg_id, payload), Some((4242, 1, 25)));
    }

    #[test]
    fn a_message_of_another_dialect_is_skipped_whole() {
        // id 42424 (in no dialect of ours), payload holding what looks like a frame start
        let mut unknown = vec![STX_V2, 4, 0, 0, 9, 1, 25, 0xB8, 0xA5, 0x00, STX_V2, 1, 2, 3];
        unknown.extend_from_slice(&[0x12, 0x34]);
        let good = encode_v2(h(), &hb());
        let mut p = FrameParser::new();
        p.push(&unknown);
        p.push(&good);
        assert_eq!(p.drain(), vec![Inbound::Message(h(), hb())]);
        assert_eq!(p.counters.unknown_id, 1);
        assert_eq!(p.counters.junk_bytes, 0);
        assert_eq!(p.counters.rejected_frames(), 1);
    }

    #[test]
    fn a_signing_parser_takes_signed_frames_once_and_drops_the_rest_by_cause() {
        use crate::link::signing::{LinkSigner, SignClock, SigningKey};
        use std::sync::Arc;
        let key = SigningKey([0x5A; 32]);
        let clock = Arc::new(SignClock::with_base(1_000, Vec::new()));
        let peer = LinkSigner::new(key.clone(), 2, true, clock.clone());
        let stranger = LinkSigner::new(SigningKey([0xA5; 32]), 2, true, clock.clone());
        let mut signed = encode_v2(h(), &hb());
        peer.sign(&mut signed);
        let mut later = encode_v2(h(), &hb());
        peer.sign(&mut later);
        let mut forged = encode_v2(h(), &hb());
        stranger.sign(&mut forged);
        let unsigned = encode_v2(h(), &hb());
        // the mavlink crate reads our signed frame (its CRC covers the signed flag)
        let mut r = mavlink::MavlinkReader::new(&signed[..]);
        assert!(r.read_message::<MavMessage>(MavlinkVersion::V2).is_ok());

        let mine = LinkSigner::new(key, 0, false, clock);
        let mut p = FrameParser::with_signing(Some(mine));
        for f in [&signed, &signed, &forged, &unsigned, &later] {
            p.push(f);
        }
        let got = p.drain();
        assert_eq!(got.len(), 2, "{got:?}");
        assert_eq!(p.counters.signed_ok, 2);
        assert_eq!(p.counters.replay, 1);
        assert_eq!(p.counters.signature, 1);
        assert_eq!(p.counters.unsigned, 1);
        assert_eq!(p.counters.junk_bytes, 0, "refused frames are dropped whole");
        assert_eq!(p.counters.rejected_frames(), 3);

        // without a key: every frame is taken, the signed ones unchecked
        let mut open = FrameParser::new();
        open.push(&forged);
        open.push(&unsigned);
        assert_eq!(open.drain().len(), 2);
        assert_eq!(open.counters.signed_unverified, 1);
    }

    #[test]
    fn random_bytes_never_panic() {
        let mut x: u32 = 12345;
        let mut p = FrameParser::new();
        for _ in 0..2000 {
            let mut chunk = [0u8; 64];
            for b in chunk.iter_mut() {
                x = x.wrapping_mul(1_103_515_245).wrapping_add(12345);
                *b = (x >> 16) as u8;
                if *b < 8 {
                    *b = STX_V2;
                }
            }
            p.push(&chunk);
            let _ = p.drain();
        }
    }
}
