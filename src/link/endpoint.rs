//! The component on real connections: `udpout:HOST:PORT`, `udpin:HOST:PORT`, `tcpout:HOST:PORT`
//! (reconnecting with back-off), several at once. mavarm is an endpoint, not a router: what
//! comes in on one link is never forwarded to another; a reply goes back on the link its request
//! came from, and heartbeats and streams go out on every link.
//!
//! A link with a signing key ([`LinkSpec::signing`]) signs every frame it sends and checks every
//! frame it receives (see [`super::signing`]); the outgoing timestamps of all links come from
//! one clock, saved to its files every few seconds and when the endpoint stops. The flight
//! recorder's tap sees outgoing frames before they are signed (one frame goes to several links,
//! each with its own signature) and incoming frames as received.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpStream, UdpSocket};
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;

use super::component::{Component, ComponentConfig, ComponentCounters, ComponentSide, Dest};
use super::frame::{FrameCounters, FrameParser, Inbound};
use super::signing::{LinkSigner, SignClock, SigningError, SigningKey};
pub use crate::config::connection::{Address, AddressError};

/// How often the signing clock is saved while running.
const SAVE_CLOCK_EVERY: Duration = Duration::from_secs(5);

/// One connection: its address and its signing.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LinkSpec {
    pub address: String,
    pub signing: Option<SigningSpec>,
}

impl LinkSpec {
    /// A link without signing.
    pub fn plain(address: impl Into<String>) -> Self {
        Self {
            address: address.into(),
            signing: None,
        }
    }
}

/// MAVLink 2 signing on one link.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SigningSpec {
    pub key: SigningKey,
    /// The link id put in our signatures.
    pub link_id: u8,
    /// Take unsigned (and MAVLink 1) frames in; `false`: drop and count them.
    pub accept_unsigned: bool,
    /// Where the last outgoing timestamp is saved (every signed link's file gets it); `None`:
    /// not saved.
    pub timestamp_file: Option<PathBuf>,
}

/// Where every frame in and out is copied (the flight recorder): one call per whole frame,
/// stamped in microseconds since the Unix epoch; it must not wait.
pub trait FrameTap: Send + Sync {
    fn frame(&self, stamp_us: u64, bytes: &[u8]);
}

fn unix_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

#[derive(Debug, thiserror::Error)]
pub enum EndpointError {
    #[error(transparent)]
    Address(#[from] AddressError),
    #[error("MAVLink signing: {0}")]
    Signing(#[from] SigningError),
    #[error("MAVLink link {address}: {source}")]
    Io {
        address: String,
        #[source]
        source: std::io::Error,
    },
}

/// Counters of one link.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    pub frames: FrameCounters,
    /// Frames not sent: the link was down or its queue full.
    pub unsent: u64,
    pub connects: u64,
    /// Attempts to connect (tcpout) or open (serial) that failed.
    pub connect_failures: u64,
    /// Warnings logged about those failures (at most one every [`WARN_EVERY`]).
    pub warnings: u64,
}

/// How often a link that keeps failing to connect is warned about.
pub const WARN_EVERY: Duration = Duration::from_secs(5);

/// A rate limit for a repeated warning: the first at once, then at most one every `every`
/// while the condition lasts; [`WarnEvery::clear`] when it ends, so the next one is said at once.
#[derive(Debug, Clone, Copy)]
pub struct WarnEvery {
    every: Duration,
    next: Option<Instant>,
    /// Occurrences since the last warning (said in the next one).
    pub(crate) since: u64,
}

impl WarnEvery {
    pub fn new(every: Duration) -> Self {
        Self {
            every,
            next: None,
            since: 0,
        }
    }

    /// One more occurrence at `now`: true if it is to be warned about.
    pub fn due(&mut self, now: Instant) -> bool {
        self.since += 1;
        match self.next {
            Some(t) if now < t => false,
            _ => {
                self.next = Some(now + self.every);
                true
            }
        }
    }

    /// The occurrences since the last warning, reset (after a [`WarnEvery::due`] said true).
    pub fn take_count(&mut self) -> u64 {
        std::mem::take(&mut self.since)
    }

    /// The condition ended.
    pub fn clear(&mut self) {
        self.next = None;
        self.since = 0;
    }
}

/// Counters of the whole endpoint.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct EndpointStats {
    pub links: Vec<LinkStats>,
    pub component: ComponentCounters,
}

impl EndpointStats {
    /// Every link's frame counters added up.
    pub fn frames(&self) -> FrameCounters {
        let mut t = FrameCounters::default();
        for l in &self.links {
            t.add(&l.frames);
        }
        t
    }

    /// One line: what was taken in and every cause of refusal, for the log at exit.
    pub fn summary(&self) -> String {
        let f = self.frames();
        let c = &self.component;
        format!(
            "MAVLink frames in: {} ({} signed and verified); refused: {} CRC, {} bad signature, \
             {} replay, {} unsigned, {} unknown id, {} bad flags, {} truncated, {} bad payload, \
             {} junk bytes; {} not for us, {} from systems not allowed; {} unsent",
            f.frames_ok,
            f.signed_ok,
            f.crc,
            f.signature,
            f.replay,
            f.unsigned,
            f.unknown_id,
            f.flags,
            f.truncated,
            f.payload,
            f.junk_bytes,
            c.not_for_us,
            c.not_allowed,
            self.links.iter().map(|l| l.unsent).sum::<u64>(),
        )
    }
}

/// A running component; stop it with [`Running::stop`] (or drop it).
pub struct Running {
    stop: watch::Sender<bool>,
    stats: Arc<Mutex<EndpointStats>>,
    tasks: Vec<JoinHandle<()>>,
    /// Local addresses of the UDP links, in link order (`None` for TCP links).
    pub local_addrs: Vec<Option<SocketAddr>>,
    /// Warnings from loading the parameters.
    pub warnings: Vec<String>,
    clock: Option<Arc<SignClock>>,
}

impl Running {
    pub fn stats(&self) -> EndpointStats {
        self.stats.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// The signing clock's last timestamp (0 without signed links).
    pub fn signing_timestamp(&self) -> u64 {
        self.clock.as_ref().map_or(0, |c| c.last())
    }

    /// Stop every task, save the signing clock; the final counters.
    pub async fn stop(mut self) -> EndpointStats {
        let _ = self.stop.send(true);
        for t in self.tasks.drain(..) {
            let _ = tokio::time::timeout(Duration::from_secs(2), t).await;
        }
        self.save_clock();
        self.stats()
    }

    fn save_clock(&self) {
        if let Some(c) = &self.clock {
            if let Err(e) = c.save() {
                log::error!("{e}");
            }
        }
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.stop.send(true);
        for t in &self.tasks {
            t.abort();
        }
        self.save_clock();
    }
}

const LINK_QUEUE: usize = 1024;
const MAX_UDP_PEERS: usize = 8;

fn bump(stats: &Arc<Mutex<EndpointStats>>, link: usize, f: impl FnOnce(&mut LinkStats)) {
    if let Ok(mut s) = stats.lock() {
        if let Some(l) = s.links.get_mut(link) {
            f(l);
        }
    }
}

/// Start the component on `addresses`. UDP sockets are bound before this returns; TCP links
/// connect (and reconnect) in the background.
pub async fn start(
    cfg: ComponentConfig,
    addresses: &[String],
    side: ComponentSide,
) -> Result<Running, EndpointError> {
    start_tapped(cfg, addresses, side, None).await
}

/// [`start`], with every frame in and out copied to `tap` (the flight recorder).
pub async fn start_tapped(
    cfg: ComponentConfig,
    addresses: &[String],
    side: ComponentSide,
    tap: Option<Arc<dyn FrameTap>>,
) -> Result<Running, EndpointError> {
    let links: Vec<LinkSpec> = addresses.iter().map(LinkSpec::plain).collect();
    start_links(cfg, &links, side, tap).await
}

/// [`start_tapped`] on links that may sign ([`LinkSpec::signing`]).
pub async fn start_links(
    cfg: ComponentConfig,
    links: &[LinkSpec],
    side: ComponentSide,
    tap: Option<Arc<dyn FrameTap>>,
) -> Result<Running, EndpointError> {
    let parsed: Vec<Address> = links
        .iter()
        .map(|l| Address::parse(&l.address))
        .collect::<Result<_, _>>()?;
    let clock = if links.iter().any(|l| l.signing.is_some()) {
        let mut files: Vec<PathBuf> = Vec::new();
        for f in links
            .iter()
            .filter_map(|l| l.signing.as_ref()?.timestamp_file.clone())
        {
            if !files.contains(&f) {
                files.push(f);
            }
        }
        Some(SignClock::open(files)?)
    } else {
        None
    };
    let (stop_tx, stop_rx) = watch::channel(false);
    let stats = Arc::new(Mutex::new(EndpointStats {
        links: vec![LinkStats::default(); parsed.len()],
        component: ComponentCounters::default(),
    }));
    let (in_tx, in_rx) = mpsc::channel::<(usize, Inbound)>(1024);
    let mut outs = Vec::new();
    let mut tasks = Vec::new();
    let mut local_addrs = Vec::new();
    for (i, a) in parsed.iter().enumerate() {
        let (out_tx, out_rx) = mpsc::channel::<Vec<u8>>(LINK_QUEUE);
        outs.push(out_tx);
        let signer = match (&links[i].signing, &clock) {
            (Some(s), Some(c)) => Some(LinkSigner::new(
                s.key.clone(),
                s.link_id,
                s.accept_unsigned,
                c.clone(),
            )),
            _ => None,
        };
        let ctx = LinkCtx {
            index: i,
            signer,
            inbound: in_tx.clone(),
            outbound: out_rx,
            stats: stats.clone(),
            stop: stop_rx.clone(),
            tap: tap.clone(),
        };
        match a {
            Address::UdpOut(hp) | Address::UdpIn(hp) => {
                let io = |source| EndpointError::Io {
                    address: hp.clone(),
                    source,
                };
                let target: SocketAddr = tokio::net::lookup_host(hp.as_str())
                    .await
                    .map_err(io)?
                    .next()
                    .ok_or_else(|| EndpointError::Address(AddressError(hp.clone())))?;
                let (sock, peer) = if matches!(a, Address::UdpOut(_)) {
                    let any: SocketAddr = if target.is_ipv4() {
                        SocketAddr::from(([0, 0, 0, 0], 0))
                    } else {
                        SocketAddr::from((std::net::Ipv6Addr::UNSPECIFIED, 0))
                    };
                    (UdpSocket::bind(any).await.map_err(io)?, Some(target))
                } else {
                    (UdpSocket::bind(target).await.map_err(io)?, None)
                };
                local_addrs.push(sock.local_addr().ok());
                tasks.push(tokio::spawn(run_udp(ctx, sock, peer)));
            }
            Address::TcpOut(hp) => {
                local_addrs.push(None);
                tasks.push(tokio::spawn(run_tcp(ctx, hp.clone())));
            }
            Address::TcpIn(hp) => {
                let io = |source| EndpointError::Io {
                    address: hp.clone(),
                    source,
                };
                let listener = tokio::net::TcpListener::bind(hp.as_str())
                    .await
                    .map_err(io)?;
                local_addrs.push(listener.local_addr().ok());
                tasks.push(tokio::spawn(run_tcp_in(ctx, listener)));
            }
            Address::Serial { device, baud } => {
                local_addrs.push(None);
                tasks.push(tokio::spawn(run_serial(ctx, device.clone(), *baud)));
            }
        }
    }
    drop(in_tx);
    if let Some(c) = &clock {
        tasks.push(tokio::spawn(save_clock_regularly(
            c.clone(),
            stop_rx.clone(),
        )));
    }
    let (component, warnings) = Component::new(cfg, side, Instant::now());
    tasks.push(tokio::spawn(run_component(
        component,
        in_rx,
        outs,
        stats.clone(),
        stop_rx,
        tap,
    )));
    Ok(Running {
        stop: stop_tx,
        stats,
        tasks,
        local_addrs,
        warnings,
        clock,
    })
}

async fn save_clock_regularly(clock: Arc<SignClock>, mut stop: watch::Receiver<bool>) {
    let mut failing = false;
    loop {
        tokio::select! {
            _ = stop.changed() => {
                if *stop.borrow() { return; }
            }
            _ = tokio::time::sleep(SAVE_CLOCK_EVERY) => {
                match clock.save() {
                    Ok(()) => failing = false,
                    // once per run of failures, not every 5 s
                    Err(e) if !failing => {
                        failing = true;
                        log::error!("{e}");
                    }
                    Err(_) => {}
                }
            }
        }
    }
}

async fn run_component(
    mut c: Component,
    mut inbound: mpsc::Receiver<(usize, Inbound)>,
    outs: Vec<mpsc::Sender<Vec<u8>>>,
    stats: Arc<Mutex<EndpointStats>>,
    mut stop: watch::Receiver<bool>,
    tap: Option<Arc<dyn FrameTap>>,
) {
    loop {
        let now = Instant::now();
        c.poll(now);
        for o in c.take_outgoing() {
            if let Some(t) = &tap {
                t.frame(unix_us(), &o.bytes);
            }
            let targets: Vec<usize> = match o.dest {
                Dest::All => (0..outs.len()).collect(),
                Dest::Link(l) => vec![l],
            };
            for l in targets {
                if let Some(tx) = outs.get(l) {
                    if tx.try_send(o.bytes.clone()).is_err() {
                        bump(&stats, l, |s| s.unsent += 1);
                    }
                }
            }
        }
        if let Ok(mut s) = stats.lock() {
            c.counters.frames = s.frames();
            s.component = c.counters;
        }
        let deadline = tokio::time::Instant::from_std(c.next_deadline(Instant::now()));
        tokio::select! {
            _ = stop.changed() => {
                if *stop.borrow() { return; }
            }
            got = inbound.recv() => match got {
                Some((link, f)) => c.handle(link, f, Instant::now()),
                None => return,
            },
            _ = tokio::time::sleep_until(deadline) => {}
        }
    }
}

struct LinkCtx {
    index: usize,
    /// Taken by the link's parser when the link starts.
    signer: Option<LinkSigner>,
    inbound: mpsc::Sender<(usize, Inbound)>,
    outbound: mpsc::Receiver<Vec<u8>>,
    stats: Arc<Mutex<EndpointStats>>,
    stop: watch::Receiver<bool>,
    tap: Option<Arc<dyn FrameTap>>,
}

impl LinkCtx {
    /// Hand what the parser found to the component (and to the tap); account for the
    /// parser's counters.
    async fn deliver(&self, parser: &mut FrameParser) {
        while let Some(f) = parser.next_frame() {
            if let Some(t) = &self.tap {
                t.frame(unix_us(), parser.last_frame());
            }
            if self.inbound.send((self.index, f)).await.is_err() {
                return;
            }
        }
        self.account(parser);
    }

    fn account(&self, parser: &mut FrameParser) {
        let c = std::mem::take(&mut parser.counters);
        bump(&self.stats, self.index, |s| s.frames.add(&c));
    }
}

async fn run_udp(mut ctx: LinkCtx, sock: UdpSocket, fixed_peer: Option<SocketAddr>) {
    let mut peers: Vec<SocketAddr> = fixed_peer.into_iter().collect();
    let mut buf = vec![0u8; 65536];
    let mut parser = FrameParser::with_signing(ctx.signer.take());
    loop {
        tokio::select! {
            _ = ctx.stop.changed() => {
                if *ctx.stop.borrow() { return; }
            }
            got = sock.recv_from(&mut buf) => match got {
                Ok((n, from)) => {
                    if fixed_peer.is_none() && !peers.contains(&from) {
                        if peers.len() >= MAX_UDP_PEERS {
                            peers.remove(0);
                        }
                        peers.push(from);
                    }
                    // One datagram holds whole frames: what is left at its end is dropped.
                    parser.push(&buf[..n]);
                    ctx.deliver(&mut parser).await;
                    parser.finish();
                    ctx.account(&mut parser);
                }
                Err(e) => {
                    // ICMP port unreachable from a peer that went away, and the like.
                    log::debug!("UDP link {}: {e}", ctx.index);
                    tokio::time::sleep(Duration::from_millis(5)).await;
                }
            },
            out = ctx.outbound.recv() => match out {
                Some(mut bytes) => {
                    if let Some(s) = parser.signer() {
                        s.sign(&mut bytes);
                    }
                    if peers.is_empty() {
                        bump(&ctx.stats, ctx.index, |s| s.unsent += 1);
                    }
                    for p in &peers {
                        if sock.send_to(&bytes, p).await.is_err() {
                            bump(&ctx.stats, ctx.index, |s| s.unsent += 1);
                        }
                    }
                }
                None => return,
            },
        }
    }
}

async fn run_tcp(mut ctx: LinkCtx, address: String) {
    let mut backoff = Duration::from_millis(250);
    // one parser for every connection: the signing state (replay stamps) outlives a reconnect
    let mut parser = FrameParser::with_signing(ctx.signer.take());
    let mut warn = WarnEvery::new(WARN_EVERY);
    loop {
        if *ctx.stop.borrow() {
            return;
        }
        let conn = tokio::time::timeout(Duration::from_secs(3), TcpStream::connect(&address)).await;
        let stream = match conn {
            Ok(Ok(s)) => s,
            failed => {
                let why = match failed {
                    Ok(Err(e)) => e.to_string(),
                    _ => "no answer within 3 s".to_owned(),
                };
                bump(&ctx.stats, ctx.index, |s| s.connect_failures += 1);
                if warn.due(Instant::now()) {
                    let n = warn.take_count();
                    bump(&ctx.stats, ctx.index, |s| s.warnings += 1);
                    log::warn!(
                        "MAVLink tcpout:{address}: cannot connect: {why} ({n} attempt{} since \
                         the last warning); retrying (is the router or the autopilot listening \
                         there?)",
                        if n == 1 { "" } else { "s" }
                    );
                }
                // Drop what queued up while down, then wait.
                drain_unsent(&mut ctx);
                tokio::select! {
                    _ = ctx.stop.changed() => {}
                    _ = tokio::time::sleep(backoff) => {}
                }
                backoff = (backoff * 2).min(Duration::from_secs(5));
                continue;
            }
        };
        let _ = stream.set_nodelay(true);
        backoff = Duration::from_millis(250);
        warn.clear();
        bump(&ctx.stats, ctx.index, |s| s.connects += 1);
        log::info!("MAVLink tcpout:{address} connected");
        let (rd, wr) = stream.into_split();
        if serve_stream(&mut ctx, &mut parser, rd, wr).await == Served::Stop {
            return;
        }
        log::warn!("MAVLink tcpout:{address} disconnected; reconnecting");
    }
}

/// How a byte stream's service ended.
#[derive(Debug, PartialEq, Eq)]
enum Served {
    /// The endpoint is stopping.
    Stop,
    /// The stream closed or failed (its last partial frame counted).
    Closed,
}

/// Serve one byte stream (a TCP connection, a serial port) until it closes or the endpoint
/// stops: frames in to the component, the component's frames out (signed on a signed link).
async fn serve_stream<R, W>(
    ctx: &mut LinkCtx,
    parser: &mut FrameParser,
    mut rd: R,
    mut wr: W,
) -> Served
where
    R: tokio::io::AsyncRead + Unpin,
    W: tokio::io::AsyncWrite + Unpin,
{
    let mut buf = vec![0u8; 8192];
    let end = loop {
        tokio::select! {
            _ = ctx.stop.changed() => {
                if *ctx.stop.borrow() { return Served::Stop; }
            }
            got = rd.read(&mut buf) => match got {
                Ok(0) | Err(_) => break Served::Closed,
                Ok(n) => {
                    parser.push(&buf[..n]);
                    ctx.deliver(parser).await;
                }
            },
            out = ctx.outbound.recv() => match out {
                Some(mut bytes) => {
                    if let Some(s) = parser.signer() {
                        s.sign(&mut bytes);
                    }
                    let w = tokio::time::timeout(Duration::from_secs(1), wr.write_all(&bytes)).await;
                    if !matches!(w, Ok(Ok(()))) {
                        bump(&ctx.stats, ctx.index, |s| s.unsent += 1);
                        break Served::Closed;
                    }
                }
                None => return Served::Stop,
            },
        }
    };
    parser.finish();
    ctx.account(parser);
    end
}

/// Drop what queued up for a link that is down.
fn drain_unsent(ctx: &mut LinkCtx) {
    while ctx.outbound.try_recv().is_ok() {
        bump(&ctx.stats, ctx.index, |s| s.unsent += 1);
    }
}

async fn run_tcp_in(mut ctx: LinkCtx, listener: tokio::net::TcpListener) {
    let mut parser = FrameParser::with_signing(ctx.signer.take());
    loop {
        let accepted = tokio::select! {
            _ = ctx.stop.changed() => {
                if *ctx.stop.borrow() { return; }
                continue;
            }
            a = listener.accept() => a,
            // nobody to send to yet
            out = ctx.outbound.recv() => {
                if out.is_none() { return; }
                bump(&ctx.stats, ctx.index, |s| s.unsent += 1);
                continue;
            }
        };
        let (stream, peer) = match accepted {
            Ok(x) => x,
            Err(e) => {
                log::warn!("MAVLink tcpin: accept: {e}");
                tokio::time::sleep(Duration::from_millis(100)).await;
                continue;
            }
        };
        let _ = stream.set_nodelay(true);
        bump(&ctx.stats, ctx.index, |s| s.connects += 1);
        log::info!("MAVLink tcpin: {peer} connected");
        let (rd, wr) = stream.into_split();
        if serve_stream(&mut ctx, &mut parser, rd, wr).await == Served::Stop {
            return;
        }
        log::info!("MAVLink tcpin: {peer} disconnected");
        drain_unsent(&mut ctx);
    }
}

async fn run_serial(mut ctx: LinkCtx, device: String, baud: u32) {
    use tokio_serial::SerialPortBuilderExt;
    let mut backoff = Duration::from_millis(250);
    let mut parser = FrameParser::with_signing(ctx.signer.take());
    let mut warn = WarnEvery::new(WARN_EVERY);
    loop {
        if *ctx.stop.borrow() {
            return;
        }
        let port = match tokio_serial::new(&device, baud).open_native_async() {
            Ok(p) => p,
            Err(e) => {
                bump(&ctx.stats, ctx.index, |s| s.connect_failures += 1);
                if warn.due(Instant::now()) {
                    warn.take_count();
                    bump(&ctx.stats, ctx.index, |s| s.warnings += 1);
                    log::warn!("MAVLink serial:{device}:{baud}: {e}; retrying");
                }
                drain_unsent(&mut ctx);
                tokio::select! {
                    _ = ctx.stop.changed() => {}
                    _ = tokio::time::sleep(backoff) => {}
                }
                backoff = (backoff * 2).min(Duration::from_secs(5));
                continue;
            }
        };
        warn.clear();
        backoff = Duration::from_millis(250);
        bump(&ctx.stats, ctx.index, |s| s.connects += 1);
        log::info!("MAVLink serial:{device}:{baud} open");
        let (rd, wr) = tokio::io::split(port);
        if serve_stream(&mut ctx, &mut parser, rd, wr).await == Served::Stop {
            return;
        }
        log::warn!("MAVLink serial:{device}:{baud} lost; reopening");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_parse() {
        assert_eq!(
            Address::parse("tcpout:127.0.0.1:5777").unwrap(),
            Address::TcpOut("127.0.0.1:5777".into())
        );
        assert_eq!(
            Address::parse("udpin:0.0.0.0:14550").unwrap(),
            Address::UdpIn("0.0.0.0:14550".into())
        );
        assert_eq!(
            Address::parse("tcpin:0.0.0.0:5760").unwrap(),
            Address::TcpIn("0.0.0.0:5760".into())
        );
        assert_eq!(
            Address::parse("serial:/dev/ttyUSB0:57600").unwrap(),
            Address::Serial {
                device: "/dev/ttyUSB0".into(),
                baud: 57600
            }
        );
        for bad in [
            "serial",
            "udpout:host",
            "foo:1.2.3.4:5",
            "udpin::5",
            "serial:/dev/ttyUSB0",
            "serial::57600",
            "serial:/dev/ttyUSB0:fast",
            "udpbcast:1.2.3.4:5",
        ] {
            assert!(Address::parse(bad).is_err(), "{bad}");
        }
    }

    /// Read from `rd` until a HEARTBEAT from 1/25 is parsed, or 5 s pass.
    async fn heartbeat_from<R: tokio::io::AsyncRead + Unpin>(mut rd: R) -> bool {
        let mut parser = FrameParser::new();
        let mut buf = [0u8; 1024];
        let until = tokio::time::Instant::now() + Duration::from_secs(5);
        while tokio::time::Instant::now() < until {
            let Ok(Ok(n)) = tokio::time::timeout_at(until, rd.read(&mut buf)).await else {
                return false;
            };
            if n == 0 {
                return false;
            }
            parser.push(&buf[..n]);
            while let Some(f) = parser.next_frame() {
                if let Inbound::Message(h, super::super::dialect::MavMessage::HEARTBEAT(_)) = f {
                    if h.system_id == 1 && h.component_id == 25 {
                        return true;
                    }
                }
            }
        }
        false
    }

    #[tokio::test]
    async fn a_tcpin_link_serves_a_ground_station_that_connects_and_the_next_one() {
        let (cside, _rside) = super::super::channels(16);
        let running = start(
            ComponentConfig::default(),
            &["tcpin:127.0.0.1:0".to_string()],
            cside,
        )
        .await
        .expect("listening");
        let addr = running.local_addrs[0].expect("the listening address");
        for _ in 0..2 {
            let s = TcpStream::connect(addr).await.expect("connect");
            assert!(heartbeat_from(s).await, "a heartbeat on tcpin");
        }
        let stats = running.stop().await;
        assert!(stats.links[0].connects >= 2, "{stats:?}");
    }

    #[test]
    fn a_repeated_warning_is_said_at_once_then_every_period_and_again_after_a_clear() {
        let t0 = Instant::now();
        let mut w = WarnEvery::new(Duration::from_secs(5));
        assert!(w.due(t0));
        assert_eq!(w.take_count(), 1);
        assert!(!w.due(t0 + Duration::from_secs(1)));
        assert!(!w.due(t0 + Duration::from_millis(4900)));
        assert!(w.due(t0 + Duration::from_secs(5)));
        assert_eq!(w.take_count(), 3);
        w.clear();
        assert!(
            w.due(t0 + Duration::from_secs(6)),
            "a new failure is said at once"
        );
    }

    #[tokio::test]
    async fn a_tcpout_to_a_port_where_nothing_listens_is_warned_about() {
        // a port that was free a moment ago: nothing listens there
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .expect("a free port")
            .port();
        let (cside, _rside) = super::super::channels(16);
        let running = start(
            ComponentConfig::default(),
            &[format!("tcpout:127.0.0.1:{port}")],
            cside,
        )
        .await
        .expect("started");
        // attempts at 0, 0.25, 0.75 s (the back-off doubles)
        tokio::time::sleep(Duration::from_millis(1000)).await;
        let stats = running.stop().await;
        let l = stats.links[0];
        assert_eq!(l.connects, 0, "{stats:?}");
        assert!(l.connect_failures >= 2, "{stats:?}");
        assert_eq!(
            l.warnings, 1,
            "warned at once, then rate-limited: {stats:?}"
        );
    }

    #[tokio::test]
    async fn a_serial_link_speaks_on_the_port() {
        // a pty pair: the endpoint opens the slave side as a serial port, we read the master
        let (mut master, mut slave) = (0, 0);
        // SAFETY: openpty writes the two descriptors; no name, termios or window size given.
        let rc = unsafe {
            libc::openpty(
                &mut master,
                &mut slave,
                std::ptr::null_mut(),
                std::ptr::null(),
                std::ptr::null(),
            )
        };
        assert_eq!(rc, 0, "openpty: {}", std::io::Error::last_os_error());
        let path = std::fs::read_link(format!("/proc/self/fd/{slave}")).expect("the pty's name");
        // SAFETY: `master` is an open descriptor we own from here on.
        let master = unsafe { <std::fs::File as std::os::fd::FromRawFd>::from_raw_fd(master) };
        let (cside, _rside) = super::super::channels(16);
        let running = start(
            ComponentConfig::default(),
            &[format!("serial:{}:115200", path.display())],
            cside,
        )
        .await
        .expect("the serial link starts");
        let rd = tokio::fs::File::from_std(master);
        assert!(heartbeat_from(rd).await, "a heartbeat on the serial link");
        let stats = running.stop().await;
        assert!(stats.links[0].connects >= 1, "{stats:?}");
        // SAFETY: `slave` is ours and no longer needed (the port opened its own descriptor).
        unsafe { libc::close(slave) };
    }
}
