//! The arm taken for one process: an exclusive flock on a file named after the arm's bus, so
//! that two programs (`mavarm run`, `mavarm calibrate`) never command one arm at once.

use std::path::{Path, PathBuf};

use crate::config::{Config, Transport};

use super::ProgramError;

/// The arm taken for this process: an exclusive lock (flock) on a file named after the arm's
/// bus, held until dropped, so that a second `mavarm run` (or `mavarm calibrate`) on the same
/// arm refuses to start instead of fighting the first one for it.
#[derive(Debug)]
pub struct ArmLock {
    _file: std::fs::File,
    pub path: PathBuf,
}

/// Where the arm locks live: /run/lock where it can be written, else the temporary directory.
fn lock_dir() -> PathBuf {
    let run = Path::new("/run/lock");
    let probe = run.join(format!(".mavarm-probe-{}", std::process::id()));
    if std::fs::write(&probe, b"").is_ok() {
        let _ = std::fs::remove_file(&probe);
        return run.to_owned();
    }
    std::env::temp_dir()
}

/// The lock file of the arm on `cfg.bus`: keyed by the serial device (its resolved path, so
/// that a symlink and its target are one arm) or by the arm's UDP endpoint.
pub fn arm_lock_path(cfg: &Config, dir: &Path) -> PathBuf {
    let key = match cfg.bus.transport {
        Transport::Serial => std::fs::canonicalize(&cfg.bus.port)
            .unwrap_or_else(|_| PathBuf::from(&cfg.bus.port))
            .display()
            .to_string(),
        Transport::Udp => cfg.bus.endpoint(),
    };
    let safe: String = key
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect();
    dir.join(format!("mavarm-arm{safe}.lock"))
}

/// An exclusive flock on `file` without waiting: false if another open file holds it.
fn try_flock(file: &std::fs::File) -> std::io::Result<bool> {
    use std::os::fd::AsRawFd;
    // SAFETY: flock on a file descriptor this `File` owns and keeps open; no memory passed.
    let r = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if r == 0 {
        return Ok(true);
    }
    let e = std::io::Error::last_os_error();
    if e.kind() == std::io::ErrorKind::WouldBlock {
        Ok(false)
    } else {
        Err(e)
    }
}

/// Take the arm on `cfg.bus` for this process (see [`ArmLock`]), in `dir` (`None`: /run/lock
/// or the temporary directory). Fails, naming the arm, the lock and the holder's pid, when
/// another process holds it.
pub fn lock_arm(cfg: &Config, dir: Option<&Path>) -> Result<ArmLock, ProgramError> {
    use std::io::{Read, Seek, Write};
    let dir = dir.map_or_else(lock_dir, Path::to_owned);
    let path = arm_lock_path(cfg, &dir);
    let io = |what: &'static str, source: std::io::Error| ProgramError::Lock {
        path: path.clone(),
        what,
        source,
    };
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(|e| io("cannot open", e))?;
    match try_flock(&file) {
        Ok(true) => {}
        Ok(false) => {
            let mut holder = String::new();
            let _ = file.read_to_string(&mut holder);
            let holder = holder.trim();
            return Err(ProgramError::ArmInUse {
                arm: cfg.bus.endpoint(),
                lock: path.clone(),
                holder: if holder.is_empty() {
                    "another process".to_owned()
                } else {
                    format!("process {holder}")
                },
            });
        }
        Err(e) => return Err(io("cannot lock", e)),
    }
    // the holder's pid, for the message of the next one
    let _ = file.set_len(0);
    let _ = file.rewind();
    let _ = write!(file, "{}", std::process::id());
    Ok(ArmLock { _file: file, path })
}
