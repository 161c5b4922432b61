//! The emulator's two transports: a pty link that can be unplugged and replugged, and the
//! Bravo's Ethernet port as a UDP server.

use super::*;

type Served = (BplEmulator, io::Result<PtyMaster>);

/// A [`BplEmulator`] serving on a [`PtyPort`] link (a stable path, like
/// `/dev/serial/by-id/...`), which can be unplugged and replugged.
pub struct BplLink {
    port: PtyPort,
    task: Option<(oneshot::Sender<()>, JoinHandle<Served>)>,
    idle: Option<BplEmulator>,
    faults: Arc<Mutex<WireFaults>>,
    stats: Arc<Mutex<EmuStats>>,
}

impl BplLink {
    /// Create the pty behind `link` and start serving. Must be called inside a tokio runtime.
    pub fn start(link: impl Into<PathBuf>, emulator: BplEmulator) -> io::Result<Self> {
        let (port, master) = PtyPort::create(link)?;
        let mut me = Self {
            port,
            task: None,
            faults: emulator.faults(),
            stats: emulator.stats_handle(),
            idle: Some(emulator),
        };
        me.spawn(master);
        Ok(me)
    }

    fn spawn(&mut self, master: PtyMaster) {
        let Some(mut emu) = self.idle.take() else {
            return;
        };
        let (tx, rx) = oneshot::channel();
        let h = tokio::spawn(async move {
            let r = emu
                .serve_until(master, async {
                    let _ = rx.await;
                })
                .await;
            (emu, r)
        });
        self.task = Some((tx, h));
    }

    /// The path a client opens.
    pub fn path(&self) -> &Path {
        self.port.link()
    }

    pub fn faults(&self) -> Arc<Mutex<WireFaults>> {
        self.faults.clone()
    }

    pub fn stats(&self) -> EmuStats {
        *lock(&self.stats)
    }

    /// Stop serving; returns the master if the emulator still had it.
    async fn halt(&mut self) -> io::Result<Option<PtyMaster>> {
        let Some((stop, h)) = self.task.take() else {
            return Ok(None);
        };
        let _ = stop.send(());
        let (emu, r) = h.await.map_err(io::Error::other)?;
        self.idle = Some(emu);
        r.map(Some)
    }

    /// Pull the plug: the client's reads end, its writes fail, the link disappears.
    pub async fn unplug(&mut self) -> io::Result<()> {
        if let Some(master) = self.halt().await? {
            self.port.unplug(master);
        }
        Ok(())
    }

    /// Plug a fresh pty in behind the link and serve it with the same emulator state.
    pub fn replug(&mut self) -> io::Result<()> {
        if self.task.is_some() {
            return Ok(());
        }
        let master = self.port.plug()?;
        self.spawn(master);
        Ok(())
    }

    /// Stop serving and give the emulator back.
    pub async fn stop(mut self) -> io::Result<BplEmulator> {
        self.halt().await?;
        self.idle
            .take()
            .ok_or_else(|| io::Error::other("BPL emulator task lost"))
    }
}

type ServedUdp = (BplEmulator, io::Result<()>);

/// A [`BplEmulator`] answering UDP datagrams on one address (the arm's Ethernet port), which
/// can stop answering (the socket closed: the host sees ICMP port unreachable) and restart.
pub struct BplUdpServer {
    addr: SocketAddr,
    task: Option<(oneshot::Sender<()>, JoinHandle<ServedUdp>)>,
    idle: Option<BplEmulator>,
    faults: Arc<Mutex<WireFaults>>,
    stats: Arc<Mutex<EmuStats>>,
}

impl BplUdpServer {
    /// Bind `addr` (port 0: any free port; see [`BplUdpServer::addr`]) and start serving.
    /// Must be called inside a tokio runtime.
    pub async fn start(addr: SocketAddr, emulator: BplEmulator) -> io::Result<Self> {
        let sock = UdpSocket::bind(addr).await?;
        let mut me = Self {
            addr: sock.local_addr()?,
            task: None,
            faults: emulator.faults(),
            stats: emulator.stats_handle(),
            idle: Some(emulator),
        };
        me.spawn(sock);
        Ok(me)
    }

    fn spawn(&mut self, sock: UdpSocket) {
        let Some(mut emu) = self.idle.take() else {
            return;
        };
        let (tx, rx) = oneshot::channel();
        let h = tokio::spawn(async move {
            let r = emu
                .serve_udp_until(&sock, async {
                    let _ = rx.await;
                })
                .await;
            (emu, r)
        });
        self.task = Some((tx, h));
    }

    /// The address hosts send to.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    pub fn faults(&self) -> Arc<Mutex<WireFaults>> {
        self.faults.clone()
    }

    pub fn stats(&self) -> EmuStats {
        *lock(&self.stats)
    }

    /// Stop serving and close the socket (the arm powered off).
    pub async fn halt(&mut self) -> io::Result<()> {
        let Some((stop, h)) = self.task.take() else {
            return Ok(());
        };
        let _ = stop.send(());
        let (emu, r) = h.await.map_err(io::Error::other)?;
        self.idle = Some(emu);
        r
    }

    /// Bind the same address again and serve it with the same emulator state.
    pub async fn restart(&mut self) -> io::Result<()> {
        if self.task.is_some() {
            return Ok(());
        }
        let sock = UdpSocket::bind(self.addr).await?;
        self.spawn(sock);
        Ok(())
    }

    /// Stop serving and give the emulator back.
    pub async fn stop(mut self) -> io::Result<BplEmulator> {
        self.halt().await?;
        self.idle
            .take()
            .ok_or_else(|| io::Error::other("BPL UDP emulator task lost"))
    }
}

/// Serve a BPL bus for `arm` on a new pty behind `link` until `stop` completes.
pub async fn run_on_link(
    link: impl Into<PathBuf>,
    arm: SharedArm,
    baud: u32,
    faults: WireFaults,
    seed: u64,
    stop: impl Future<Output = ()>,
) -> io::Result<()> {
    let (port, master) = PtyPort::create(link)?;
    let mut emu = BplEmulator::new(arm, baud, faults, seed);
    let master = emu.serve_until(master, stop).await?;
    port.unplug(master);
    Ok(())
}
