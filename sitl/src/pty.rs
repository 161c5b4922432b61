//! A simulated serial device on a pseudo-terminal.
//!
//! The emulator holds the master side; the controller opens the slave through a stable symlink
//! (like a `/dev/serial/by-id/...` path), exactly as it opens a USB adapter. "Unplugging" closes
//! the master (the controller's reads return `Ok(0)`, its writes fail with EIO) and removes the
//! link; "replugging" makes a new pty and points the link at it.

use std::future::Future;
use std::io;
use std::os::fd::{AsRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::pin::Pin;
use std::task::{ready, Context, Poll};
use std::time::Duration;

use nix::fcntl::{fcntl, FcntlArg, OFlag};
use nix::pty::{openpty, OpenptyResult};
use nix::sys::termios::{cfmakeraw, tcgetattr, tcsetattr, SetArg};
use tokio::io::unix::AsyncFd;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};

/// How long to wait before polling again while no client has the slave open (the master then
/// reads EIO / polls as hung up, which would otherwise spin).
const NO_CLIENT_POLL: Duration = Duration::from_millis(5);

/// The master side of a pty, async.
pub struct PtyMaster {
    fd: AsyncFd<OwnedFd>,
    slave_path: PathBuf,
    no_client: Option<Pin<Box<tokio::time::Sleep>>>,
}

impl PtyMaster {
    /// Open a new pty pair in raw mode. The slave fd is closed at once: the client opens it by
    /// path. Must be called inside a tokio runtime.
    pub fn open() -> io::Result<Self> {
        let OpenptyResult { master, slave } = openpty(None, None).map_err(io::Error::from)?;
        let mut t = tcgetattr(&slave).map_err(io::Error::from)?;
        cfmakeraw(&mut t);
        tcsetattr(&slave, SetArg::TCSANOW, &t).map_err(io::Error::from)?;
        let slave_path = std::fs::read_link(format!("/proc/self/fd/{}", slave.as_raw_fd()))?;
        drop(slave);
        let flags = fcntl(master.as_raw_fd(), FcntlArg::F_GETFL).map_err(io::Error::from)?;
        let flags = OFlag::from_bits_truncate(flags) | OFlag::O_NONBLOCK;
        fcntl(master.as_raw_fd(), FcntlArg::F_SETFL(flags)).map_err(io::Error::from)?;
        Ok(Self {
            // SAFETY: `master` is an fd we own and hand over; nothing else closes it while
            // it is registered.
            fd: unsafe { AsyncFd::register(master) }.map_err(|e| e.into_parts().1)?,
            slave_path,
            no_client: None,
        })
    }

    /// The slave device path (`/dev/pts/N`).
    pub fn slave_path(&self) -> &Path {
        &self.slave_path
    }

    fn poll_no_client(&mut self, cx: &mut Context<'_>) -> Poll<()> {
        let sleep = self
            .no_client
            .get_or_insert_with(|| Box::pin(tokio::time::sleep(NO_CLIENT_POLL)));
        ready!(sleep.as_mut().poll(cx));
        self.no_client = None;
        Poll::Ready(())
    }
}

fn is_hangup(e: &io::Error) -> bool {
    e.raw_os_error() == Some(nix::libc::EIO)
}

impl AsyncRead for PtyMaster {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        loop {
            let mut guard = ready!(this.fd.poll_read_ready(cx))?;
            let unfilled = buf.initialize_unfilled();
            match guard
                .try_io(|fd| nix::unistd::read(fd.as_raw_fd(), unfilled).map_err(io::Error::from))
            {
                Ok(Ok(n)) => {
                    buf.advance(n);
                    return Poll::Ready(Ok(()));
                }
                Ok(Err(e)) if is_hangup(&e) => {
                    // No client has the slave open (yet, or any more): wait and look again.
                    guard.clear_ready();
                    drop(guard);
                    ready!(this.poll_no_client(cx));
                }
                Ok(Err(e)) => return Poll::Ready(Err(e)),
                Err(_would_block) => continue,
            }
        }
    }
}

impl AsyncWrite for PtyMaster {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        data: &[u8],
    ) -> Poll<io::Result<usize>> {
        let this = self.get_mut();
        loop {
            let mut guard = ready!(this.fd.poll_write_ready(cx))?;
            match guard.try_io(|fd| nix::unistd::write(fd.get_ref(), data).map_err(io::Error::from))
            {
                Ok(Ok(n)) => return Poll::Ready(Ok(n)),
                // Nobody listening: the bytes fall on the floor, as on an unconnected wire.
                Ok(Err(e)) if is_hangup(&e) => return Poll::Ready(Ok(data.len())),
                Ok(Err(e)) => return Poll::Ready(Err(e)),
                Err(_would_block) => continue,
            }
        }
    }

    fn poll_flush(self: Pin<&mut Self>, _cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Poll::Ready(Ok(()))
    }

    fn poll_shutdown(self: Pin<&mut Self>, _cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Poll::Ready(Ok(()))
    }
}

/// A pty with a stable symlink to its slave, which can be unplugged and replugged.
pub struct PtyPort {
    link: PathBuf,
}

impl PtyPort {
    /// Make a pty and point `link` at its slave (replacing a stale link). Returns the port
    /// handle and the master to serve the device on.
    pub fn create(link: impl Into<PathBuf>) -> io::Result<(Self, PtyMaster)> {
        let port = Self { link: link.into() };
        let master = port.plug()?;
        Ok((port, master))
    }

    /// The path clients open.
    pub fn link(&self) -> &Path {
        &self.link
    }

    /// Plug in a fresh pty behind the link.
    pub fn plug(&self) -> io::Result<PtyMaster> {
        let master = PtyMaster::open()?;
        if let Some(dir) = self.link.parent() {
            if !dir.as_os_str().is_empty() {
                std::fs::create_dir_all(dir)?;
            }
        }
        let tmp = self.link.with_extension("tmp-link");
        let _ = std::fs::remove_file(&tmp);
        std::os::unix::fs::symlink(master.slave_path(), &tmp)?;
        std::fs::rename(&tmp, &self.link)?;
        Ok(master)
    }

    /// Unplug: drop the master (the client sees EOF/EIO) and remove the link.
    pub fn unplug(&self, master: PtyMaster) {
        drop(master);
        let _ = std::fs::remove_file(&self.link);
    }
}

impl Drop for PtyPort {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.link);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    use tokio_serial::SerialPortBuilderExt;

    #[tokio::test]
    async fn bytes_cross_both_ways_and_unplug_is_seen() {
        let dir = std::env::temp_dir().join(format!("mavarm-pty-{}", std::process::id()));
        let (port, mut master) = PtyPort::create(dir.join("arm")).expect("pty");
        let mut client = tokio_serial::new(port.link().to_string_lossy(), 115_200)
            .open_native_async()
            .expect("open slave");
        AsyncWriteExt::write_all(&mut client, b"ping")
            .await
            .unwrap();
        let mut buf = [0u8; 4];
        tokio::time::timeout(Duration::from_secs(2), master.read_exact(&mut buf))
            .await
            .expect("master read in time")
            .unwrap();
        assert_eq!(&buf, b"ping");
        master.write_all(b"pong").await.unwrap();
        tokio::time::timeout(Duration::from_secs(2), client.read_exact(&mut buf))
            .await
            .expect("client read in time")
            .unwrap();
        assert_eq!(&buf, b"pong");

        port.unplug(master);
        assert!(!port.link().exists());
        let n = tokio::time::timeout(Duration::from_secs(2), client.read(&mut buf))
            .await
            .expect("client sees the unplug in time");
        // EOF or EIO: both are how a real adapter's removal looks.
        assert!(matches!(n, Ok(0) | Err(_)), "got {n:?}");

        let mut master = port.plug().expect("replug");
        drop(client);
        let mut client = tokio_serial::new(port.link().to_string_lossy(), 115_200)
            .open_native_async()
            .expect("reopen after replug");
        AsyncWriteExt::write_all(&mut client, b"back")
            .await
            .unwrap();
        tokio::time::timeout(Duration::from_secs(2), master.read_exact(&mut buf))
            .await
            .expect("read after replug")
            .unwrap();
        assert_eq!(&buf, b"back");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
