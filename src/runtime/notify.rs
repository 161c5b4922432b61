//! systemd's service notification (`sd_notify`): `READY=1` once the arm is under control,
//! `WATCHDOG=1` from the cycle at half the unit's `WatchdogSec`, `STOPPING=1` on the way out.
//! The protocol is one datagram to the unix socket named by `$NOTIFY_SOCKET` (a leading `@`
//! names an abstract socket); without that variable (not started by systemd) every call is a
//! no-op.

use std::os::unix::net::UnixDatagram;
use std::path::PathBuf;
use std::time::Duration;

/// Where notifications go, if anywhere.
#[derive(Debug)]
pub struct Notifier {
    target: Option<(UnixDatagram, PathBuf)>,
    /// Half of `$WATCHDOG_USEC`, when systemd set a watchdog for this process.
    watchdog_every: Option<Duration>,
}

impl Notifier {
    /// From `$NOTIFY_SOCKET` and `$WATCHDOG_USEC` / `$WATCHDOG_PID`.
    pub fn from_env() -> Self {
        let socket = std::env::var_os("NOTIFY_SOCKET").map(PathBuf::from);
        let usec = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|v| v.parse::<u64>().ok());
        let for_us = std::env::var("WATCHDOG_PID")
            .ok()
            .and_then(|v| v.parse::<u32>().ok())
            .is_none_or(|pid| pid == std::process::id());
        Self::at(socket, usec.filter(|_| for_us))
    }

    /// To the socket at `path` (None: nowhere), with a watchdog of `watchdog_usec`.
    pub fn at(path: Option<PathBuf>, watchdog_usec: Option<u64>) -> Self {
        let target = path.and_then(|p| {
            // abstract sockets (`@name`) are not reachable through a path; say so once
            if p.to_string_lossy().starts_with('@') {
                log::warn!(
                    "systemd: abstract NOTIFY_SOCKET {} is not supported",
                    p.display()
                );
                return None;
            }
            match UnixDatagram::unbound() {
                Ok(s) => Some((s, p)),
                Err(e) => {
                    log::warn!("systemd: cannot open a socket for notifications: {e}");
                    None
                }
            }
        });
        Self {
            target,
            watchdog_every: watchdog_usec
                .filter(|u| *u > 0)
                .map(|u| Duration::from_micros(u / 2)),
        }
    }

    /// How often to send `WATCHDOG=1` (half the unit's interval), if systemd watches us.
    pub fn watchdog_every(&self) -> Option<Duration> {
        self.watchdog_every
    }

    fn send(&self, what: &str) {
        if let Some((s, p)) = &self.target {
            if let Err(e) = s.send_to(what.as_bytes(), p) {
                log::debug!("systemd: notify {what:?} failed: {e}");
            }
        }
    }

    pub fn ready(&self) {
        self.send("READY=1");
    }
    pub fn watchdog(&self) {
        self.send("WATCHDOG=1");
    }
    pub fn stopping(&self) {
        self.send("STOPPING=1");
    }
    /// A one-line status for `systemctl status`.
    pub fn status(&self, text: &str) {
        let mut line = String::with_capacity(7 + text.len());
        line.push_str("STATUS=");
        line.push_str(text);
        self.send(&line);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn notifications_reach_the_socket_and_the_watchdog_is_halved() {
        let dir = std::env::temp_dir().join(format!("mavarm-notify-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("notify.sock");
        let _ = std::fs::remove_file(&path);
        let server = UnixDatagram::bind(&path).unwrap();
        server
            .set_read_timeout(Some(Duration::from_secs(2)))
            .unwrap();
        let n = Notifier::at(Some(path.clone()), Some(4_000_000));
        assert_eq!(n.watchdog_every(), Some(Duration::from_secs(2)));
        n.ready();
        n.watchdog();
        n.status("holding");
        let mut buf = [0u8; 64];
        let mut got = Vec::new();
        for _ in 0..3 {
            let k = server.recv(&mut buf).unwrap();
            got.push(String::from_utf8_lossy(&buf[..k]).into_owned());
        }
        assert_eq!(got, ["READY=1", "WATCHDOG=1", "STATUS=holding"]);
        // not under systemd: silent no-ops
        let none = Notifier::at(None, None);
        assert_eq!(none.watchdog_every(), None);
        none.ready();
        let _ = std::fs::remove_dir_all(&dir);
    }
}
