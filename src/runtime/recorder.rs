//! The flight recorder: every MAVLink frame in and out, in the standard telemetry-log form
//! (`.tlog`: each frame's raw bytes after its 64-bit big-endian timestamp in microseconds since
//! the Unix epoch), which pymavlink's `mavlogdump.py` and MAVExplorer read.
//!
//! Recording never blocks its caller: frames go through a bounded queue to a writer thread.
//! A full queue drops the frame and counts it; a write error (a full disk) stops the recording
//! with one warning, and the controller carries on.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{SystemTime, UNIX_EPOCH};

/// Largest MAVLink 2 frame (header, 255 payload bytes, CRC, signature).
pub const MAX_FRAME: usize = 280;

/// One frame waiting to be written.
struct Entry {
    stamp_us: u64,
    len: u16,
    bytes: [u8; MAX_FRAME],
}

/// Counters of a recording.
#[derive(Debug, Default)]
pub struct RecorderStats {
    pub written: AtomicU64,
    pub dropped: AtomicU64,
    /// Set when a write failed and the recording stopped.
    pub failed: AtomicBool,
}

/// Errors opening a recording.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    #[error("flight recorder: cannot create {path}: {source}")]
    Create {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// A running recording; dropping it (or [`Recorder::finish`]) flushes the file.
pub struct Recorder {
    tx: Option<SyncSender<Entry>>,
    stats: Arc<RecorderStats>,
    path: PathBuf,
    writer: Option<JoinHandle<()>>,
}

/// Microseconds since the Unix epoch, now.
pub fn unix_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

impl Recorder {
    /// A new file `mavarm-YYYYmmdd-HHMMSS-<pid>.tlog`-like (named by the Unix time and the
    /// process id) in `dir`, created if needed; `queue` frames may wait for the writer.
    pub fn create_in(dir: &Path, queue: usize) -> Result<Self, RecorderError> {
        std::fs::create_dir_all(dir).map_err(|source| RecorderError::Create {
            path: dir.to_owned(),
            source,
        })?;
        let secs = unix_us() / 1_000_000;
        let path = dir.join(format!("mavarm-{secs}-{}.tlog", std::process::id()));
        Self::create(&path, queue)
    }

    /// Record into `path` (truncated).
    pub fn create(path: &Path, queue: usize) -> Result<Self, RecorderError> {
        let file = File::create(path).map_err(|source| RecorderError::Create {
            path: path.to_owned(),
            source,
        })?;
        let (tx, rx) = sync_channel(queue.max(1));
        let stats = Arc::new(RecorderStats::default());
        let st = stats.clone();
        let shown = path.display().to_string();
        let writer = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || write_loop(rx, BufWriter::new(file), &st, &shown))
            .map_err(|source| RecorderError::Create {
                path: path.to_owned(),
                source,
            })?;
        Ok(Self {
            tx: Some(tx),
            stats,
            path: path.to_owned(),
            writer: Some(writer),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
    pub fn stats(&self) -> &RecorderStats {
        &self.stats
    }

    /// Queue one frame stamped `stamp_us`; never waits. False when it was dropped (the queue
    /// is full, the frame too long, or the recording has stopped).
    pub fn record(&self, stamp_us: u64, frame: &[u8]) -> bool {
        let Some(tx) = &self.tx else { return false };
        if frame.len() > MAX_FRAME || self.stats.failed.load(Ordering::Relaxed) {
            self.stats.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        let mut e = Entry {
            stamp_us,
            len: frame.len() as u16,
            bytes: [0; MAX_FRAME],
        };
        e.bytes[..frame.len()].copy_from_slice(frame);
        match tx.try_send(e) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                self.stats.dropped.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }

    /// Write what is queued, flush and close the file; the frames written and dropped.
    pub fn finish(mut self) -> (u64, u64) {
        self.close();
        (
            self.stats.written.load(Ordering::Relaxed),
            self.stats.dropped.load(Ordering::Relaxed),
        )
    }

    fn close(&mut self) {
        self.tx.take();
        if let Some(w) = self.writer.take() {
            let _ = w.join();
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.close();
    }
}

fn write_loop<W: Write>(rx: Receiver<Entry>, mut out: W, stats: &RecorderStats, path: &str) {
    let mut result: std::io::Result<()> = Ok(());
    while let Ok(e) = rx.recv() {
        result = out
            .write_all(&e.stamp_us.to_be_bytes())
            .and_then(|()| out.write_all(&e.bytes[..e.len as usize]));
        if result.is_err() {
            break;
        }
        stats.written.fetch_add(1, Ordering::Relaxed);
    }
    if result.is_ok() {
        result = out.flush();
    }
    if let Err(e) = result {
        stats.failed.store(true, Ordering::Relaxed);
        log::warn!(
            "flight recorder: writing {path} failed ({e}): recording stopped, control goes on"
        );
        // keep draining so that senders never see a full queue for long
        while rx.recv().is_ok() {
            stats.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

impl crate::link::endpoint::FrameTap for Recorder {
    fn frame(&self, stamp_us: u64, bytes: &[u8]) {
        self.record(stamp_us, bytes);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_are_written_after_their_big_endian_stamp() {
        let dir = std::env::temp_dir().join(format!("mavarm-rec-{}", std::process::id()));
        let path = dir.join("t.tlog");
        std::fs::create_dir_all(&dir).unwrap();
        let r = Recorder::create(&path, 16).unwrap();
        assert!(r.record(0x0102_0304_0506_0708, &[0xFD, 1, 2]));
        assert!(r.record(9, &[0xFE, 7]));
        assert!(!r.record(10, &[0u8; MAX_FRAME + 1]));
        r.finish();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(
            bytes,
            [1, 2, 3, 4, 5, 6, 7, 8, 0xFD, 1, 2, 0, 0, 0, 0, 0, 0, 0, 9, 0xFE, 7]
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_failing_disk_stops_the_recording_without_blocking() {
        struct Full;
        impl Write for Full {
            fn write(&mut self, _: &[u8]) -> std::io::Result<usize> {
                Err(std::io::Error::other("no space left on device"))
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let (tx, rx) = sync_channel(4);
        let stats = RecorderStats::default();
        let e = || Entry {
            stamp_us: 1,
            len: 1,
            bytes: [0; MAX_FRAME],
        };
        for _ in 0..3 {
            assert!(tx.try_send(e()).is_ok());
        }
        drop(tx);
        write_loop(rx, Full, &stats, "full");
        assert!(stats.failed.load(Ordering::Relaxed));
        assert_eq!(stats.written.load(Ordering::Relaxed), 0);
        assert_eq!(stats.dropped.load(Ordering::Relaxed), 2);
    }
}
