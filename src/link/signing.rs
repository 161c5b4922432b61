//! MAVLink 2 message signing, without I/O but for the key and timestamp files.
//!
//! A signed frame has the incompatibility flag 0x01 and 13 more bytes after its CRC: the link
//! id (1 byte), a timestamp (6 bytes, little-endian, 10 µs units since 2015-01-01 00:00 UTC) and
//! the signature: the first 6 bytes of SHA-256 over the 32-byte secret key followed by the
//! frame from its start byte up to and including the link id and timestamp.
//!
//! A [`LinkSigner`] belongs to one connection: it signs what goes out on it and checks what
//! comes in (bad signature, replay, unsigned where refused). The outgoing timestamps of every
//! link come from one [`SignClock`], which never goes backwards, not even across restarts: its
//! last value is saved (atomically) in a timestamp file and the next run starts past it.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use sha2::{Digest, Sha256};

use mavlink::Message;

use super::dialect::MavMessage;
pub use crate::config::connection::{KeyError, SigningKey};

/// MAVLink 2 incompatibility flag: the frame carries a signature.
pub const IFLAG_SIGNED: u8 = 0x01;
/// Link id, timestamp and signature.
pub const SIGNATURE_LEN: usize = 13;
/// 2015-01-01 00:00:00 UTC in seconds since the Unix epoch.
const EPOCH_2015_S: u64 = 1_420_070_400;
/// One minute in timestamp units (10 µs).
pub const ONE_MINUTE: u64 = 6_000_000;
/// How far past the saved timestamp a new run starts: more than the time between two saves,
/// so that the frames signed after the last save are never signed again with the same stamp.
pub const RESTART_MARGIN: u64 = 30 * 100_000;

#[derive(Debug, thiserror::Error)]
pub enum SigningError {
    #[error(transparent)]
    Key(#[from] KeyError),
    #[error("signing timestamp file {path}: {source}")]
    Timestamp {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// The 6-byte signature of `signed_part`: a frame from its start byte up to and including the
/// link id and timestamp.
pub fn signature(key: &SigningKey, signed_part: &[u8]) -> [u8; 6] {
    let mut h = Sha256::new();
    h.update(key.0);
    h.update(signed_part);
    let d = h.finalize();
    let mut s = [0u8; 6];
    s.copy_from_slice(&d[..6]);
    s
}

/// Now in signing units (10 µs since 2015-01-01 UTC); 0 when the clock is before 2015.
pub fn wall_now() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| {
        (d.as_micros() as u64 / 10).saturating_sub(EPOCH_2015_S * 100_000)
    })
}

/// The outgoing timestamp source shared by every signed link: strictly increasing, at least the
/// wall clock, and advancing in real time from where the last run stopped when the wall clock
/// is behind (a companion computer without a battery-backed clock).
#[derive(Debug)]
pub struct SignClock {
    last: AtomicU64,
    /// Timestamp at `start` that the monotonic clock advances from.
    base: u64,
    start: Instant,
    /// Last value written to the files.
    saved: AtomicU64,
    files: Vec<PathBuf>,
}

impl SignClock {
    /// A clock that starts past every timestamp saved in `files` (missing files are fine: a
    /// first run), and saves to all of them.
    pub fn open(files: Vec<PathBuf>) -> Result<Arc<Self>, SigningError> {
        let mut saved = 0u64;
        for f in &files {
            match std::fs::read_to_string(f) {
                Ok(s) => {
                    let v: u64 = s.trim().parse().map_err(|_| SigningError::Timestamp {
                        path: f.clone(),
                        source: std::io::Error::new(
                            std::io::ErrorKind::InvalidData,
                            format!("not a timestamp: {:?}", s.trim()),
                        ),
                    })?;
                    saved = saved.max(v);
                }
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(source) => {
                    return Err(SigningError::Timestamp {
                        path: f.clone(),
                        source,
                    })
                }
            }
        }
        let base = if saved == 0 {
            wall_now()
        } else {
            wall_now().max(saved + RESTART_MARGIN)
        };
        let c = Arc::new(Self::with_base(base, files));
        // saved at once: a crash loop still moves forward by the margin at every start
        c.save()?;
        Ok(c)
    }

    /// A clock starting at `base`, saving to `files` (tests).
    pub fn with_base(base: u64, files: Vec<PathBuf>) -> Self {
        Self {
            last: AtomicU64::new(base.saturating_sub(1)),
            base,
            start: Instant::now(),
            saved: AtomicU64::new(0),
            files,
        }
    }

    /// The next outgoing timestamp: after every one handed out or seen, and not behind the wall
    /// clock nor the monotonic time since the start.
    pub fn next(&self) -> u64 {
        let elapsed = self.start.elapsed().as_micros() as u64 / 10;
        let floor = wall_now().max(self.base + elapsed);
        let mut cur = self.last.load(Ordering::Relaxed);
        loop {
            let want = floor.max(cur + 1);
            match self
                .last
                .compare_exchange_weak(cur, want, Ordering::AcqRel, Ordering::Relaxed)
            {
                Ok(_) => return want,
                Err(c) => cur = c,
            }
        }
    }

    /// The newest timestamp handed out or accepted.
    pub fn last(&self) -> u64 {
        self.last.load(Ordering::Acquire)
    }

    /// A verified incoming timestamp: our next ones follow it (as the MAVLink spec asks).
    pub fn observe(&self, ts: u64) {
        self.last.fetch_max(ts, Ordering::AcqRel);
    }

    /// Write the last timestamp to every file (write a temporary file, then rename), unless
    /// it has not changed since the last save.
    pub fn save(&self) -> Result<(), SigningError> {
        let v = self.last();
        if v == self.saved.load(Ordering::Acquire) {
            return Ok(());
        }
        for f in &self.files {
            let tmp = f.with_extension("tmp");
            let err = |source| SigningError::Timestamp {
                path: f.clone(),
                source,
            };
            std::fs::write(&tmp, format!("{v}\n")).map_err(err)?;
            std::fs::rename(&tmp, f).map_err(err)?;
        }
        self.saved.store(v, Ordering::Release);
        Ok(())
    }
}

/// Why a frame was refused by the signing checks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// The signature does not match our key.
    Signature,
    /// Not newer than the last frame of its stream, or more than a minute behind the newest.
    Replay,
    /// Unsigned (or MAVLink 1) on a link that refuses unsigned frames.
    Unsigned,
}

/// Signing on one connection.
#[derive(Debug)]
pub struct LinkSigner {
    key: SigningKey,
    link_id: u8,
    accept_unsigned: bool,
    clock: Arc<SignClock>,
    /// Last accepted timestamp per (system, component, link id).
    streams: HashMap<(u8, u8, u8), u64>,
}

/// Streams remembered at most (a flood of made-up sources cannot grow the table without end;
/// only frames with a valid signature get in at all).
const MAX_STREAMS: usize = 256;

impl LinkSigner {
    pub fn new(key: SigningKey, link_id: u8, accept_unsigned: bool, clock: Arc<SignClock>) -> Self {
        Self {
            key,
            link_id,
            accept_unsigned,
            clock,
            streams: HashMap::new(),
        }
    }

    /// Sign an unsigned MAVLink 2 frame in place: set the flag, recompute the CRC (the flags
    /// are under it), append link id, timestamp and signature. MAVLink 1 frames and frames
    /// already signed are left alone.
    pub fn sign(&self, frame: &mut Vec<u8>) {
        if frame.len() < 12 || frame[0] != 0xFD || frame[2] & IFLAG_SIGNED != 0 {
            return;
        }
        let len = frame[1] as usize;
        let crc_end = 10 + len;
        if frame.len() != crc_end + 2 {
            return;
        }
        let id = u32::from_le_bytes([frame[7], frame[8], frame[9], 0]);
        frame[2] |= IFLAG_SIGNED;
        let crc = mavlink::calculate_crc(&frame[1..crc_end], MavMessage::extra_crc(id));
        frame[crc_end..crc_end + 2].copy_from_slice(&crc.to_le_bytes());
        let ts = self.clock.next();
        frame.push(self.link_id);
        frame.extend_from_slice(&ts.to_le_bytes()[..6]);
        let sig = signature(&self.key, frame);
        frame.extend_from_slice(&sig);
    }

    /// Check a whole frame (CRC already checked): `Ok` to take it in.
    pub fn check(&mut self, frame: &[u8]) -> Result<(), Refusal> {
        let signed = frame.first() == Some(&0xFD)
            && frame.get(2).is_some_and(|f| f & IFLAG_SIGNED != 0)
            && frame.len() >= 12 + SIGNATURE_LEN;
        if !signed {
            return if self.accept_unsigned {
                Ok(())
            } else {
                Err(Refusal::Unsigned)
            };
        }
        let n = frame.len();
        let (signed_part, sig) = frame.split_at(n - 6);
        if signature(&self.key, signed_part) != sig {
            return Err(Refusal::Signature);
        }
        let link_id = frame[n - SIGNATURE_LEN];
        let mut t = [0u8; 8];
        t[..6].copy_from_slice(&frame[n - 12..n - 6]);
        let ts = u64::from_le_bytes(t);
        let key = (frame[5], frame[6], link_id);
        match self.streams.get(&key) {
            Some(&last) if ts <= last => return Err(Refusal::Replay),
            _ => {}
        }
        if ts + ONE_MINUTE < self.clock.last() {
            return Err(Refusal::Replay);
        }
        if self.streams.len() >= MAX_STREAMS && !self.streams.contains_key(&key) {
            // forget the stalest stream
            if let Some(k) = self
                .streams
                .iter()
                .min_by_key(|(_, v)| **v)
                .map(|(k, _)| *k)
            {
                self.streams.remove(&k);
            }
        }
        self.streams.insert(key, ts);
        self.clock.observe(ts);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Produced offline with pymavlink 2 (dialects.v20.common): MAVLink(srcSystem=1,
    /// srcComponent=25), seq = 7, signing.secret_key = bytes(range(32)), link_id = 3,
    /// timestamp = 0x0123456789AB, sign_outgoing = True;
    /// MAVLink_heartbeat_message(18, 8, 0, 0, 3, 3).pack(mav).hex().
    const PYMAVLINK_SIGNED_HEARTBEAT: &str =
        "fd090100070119000000000000001208000303032d03ab896745230131de3bdb9bf4";

    fn hex(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    }

    fn key() -> SigningKey {
        SigningKey(std::array::from_fn(|i| i as u8))
    }

    fn clock(base: u64) -> Arc<SignClock> {
        Arc::new(SignClock::with_base(base, Vec::new()))
    }

    #[test]
    fn our_signature_matches_pymavlinks_vector() {
        let f = hex(PYMAVLINK_SIGNED_HEARTBEAT);
        assert_eq!(f.len(), 34);
        let sig = signature(&key(), &f[..f.len() - 6]);
        assert_eq!(&sig[..], &f[f.len() - 6..]);
        // The same frame unsigned, signed by us: the same flags and CRC (the stamp is ours:
        // at least the wall clock), link id 3, and a signature over what we sent.
        let mut unsigned = f[..f.len() - SIGNATURE_LEN].to_vec();
        unsigned[2] = 0;
        let s = LinkSigner::new(key(), 3, true, clock(0x0123_4567_89AB));
        s.sign(&mut unsigned);
        let n = unsigned.len();
        assert_eq!(n, f.len());
        assert_eq!(
            unsigned[..n - SIGNATURE_LEN],
            f[..n - SIGNATURE_LEN],
            "flags and CRC"
        );
        assert_eq!(unsigned[n - SIGNATURE_LEN], 3, "link id");
        let sig = signature(&key(), &unsigned[..n - 6]);
        assert_eq!(&unsigned[n - 6..], &sig[..]);
    }

    #[test]
    fn the_pymavlink_frame_verifies_once_and_is_a_replay_after() {
        let f = hex(PYMAVLINK_SIGNED_HEARTBEAT);
        let mut s = LinkSigner::new(key(), 0, false, clock(0x0123_4567_89AB));
        assert_eq!(s.check(&f), Ok(()));
        assert_eq!(s.check(&f), Err(Refusal::Replay));
        let mut bad = f.clone();
        let k = bad.len() - 1;
        bad[k] ^= 1;
        assert_eq!(s.check(&bad), Err(Refusal::Signature));
        let mut other = LinkSigner::new(SigningKey([7; 32]), 0, true, clock(0));
        assert_eq!(other.check(&f), Err(Refusal::Signature));
        let unsigned = f[..f.len() - SIGNATURE_LEN].to_vec();
        assert_eq!(s.check(&unsigned), Err(Refusal::Unsigned));
        assert_eq!(other.check(&unsigned), Ok(()));
    }

    #[test]
    fn a_new_stream_more_than_a_minute_behind_is_refused() {
        let f = hex(PYMAVLINK_SIGNED_HEARTBEAT);
        let c = clock(0x0123_4567_89AB + ONE_MINUTE + 2);
        c.next();
        let mut s = LinkSigner::new(key(), 0, true, c);
        assert_eq!(s.check(&f), Err(Refusal::Replay));
    }

    #[test]
    fn keys_parse_as_hex_or_raw() {
        let k = key();
        let h: String = k.0.iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(
            SigningKey::parse(format!("{h}\n").as_bytes()),
            Some(k.clone())
        );
        assert_eq!(
            SigningKey::parse(h.to_uppercase().as_bytes()),
            Some(k.clone())
        );
        assert_eq!(SigningKey::parse(&k.0), Some(k));
        assert_eq!(SigningKey::parse(b"abc"), None);
        assert_eq!(SigningKey::parse(&[0u8; 31]), None);
        assert_eq!(SigningKey::parse(&h.as_bytes()[..63]), None);
    }

    #[test]
    fn the_clock_never_goes_back_across_restarts() {
        let dir = std::env::temp_dir().join(format!("mavarm-signclock-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("key.timestamp");
        // a stamp far in the future of this machine's clock, as after a run with a good
        // clock followed by a boot with a stale one
        let future = wall_now() + 1_000 * ONE_MINUTE;
        std::fs::write(&f, format!("{future}\n")).unwrap();
        let c = SignClock::open(vec![f.clone()]).unwrap();
        let a = c.next();
        assert!(a >= future + RESTART_MARGIN, "{a} after {future}");
        let b = c.next();
        assert!(b > a);
        c.save().unwrap();
        let saved: u64 = std::fs::read_to_string(&f).unwrap().trim().parse().unwrap();
        assert_eq!(saved, b);
        drop(c);
        let c2 = SignClock::open(vec![f.clone()]).unwrap();
        assert!(c2.next() > b + RESTART_MARGIN - 1);
        std::fs::write(&f, "garbage").unwrap();
        assert!(SignClock::open(vec![f]).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
