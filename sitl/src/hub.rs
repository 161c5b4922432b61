//! A MAVLink router like the one BlueOS runs on a vehicle.
//!
//! - a UDP server (default `0.0.0.0:14550`) that answers every client that has sent it a
//!   datagram, each remembered by its address (up to `max_udp_clients`, the least recently
//!   heard one is forgotten first);
//! - a TCP server (default `127.0.0.1:5777`) for components (`tcpout:127.0.0.1:5777`);
//! - internal endpoints ([`HubPort`]) for in-process peers such as the simulated autopilot.
//!
//! Every frame received from any endpoint is forwarded, byte for byte, to every other endpoint.
//! Frames are cut from the byte stream by their header alone (MAVLink 1 and 2, signed frames
//! included), so messages our dialect does not know pass untouched; for the messages it knows
//! the CRC is checked too, and a bad frame is dropped and counted. Each endpoint has its own
//! bounded queue: a slow or stuck client loses frames (counted), it never delays the others.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;

/// Hub configuration.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HubConfig {
    /// UDP server address (`None`: no UDP server).
    pub udp_listen: Option<SocketAddr>,
    /// TCP server address (`None`: no TCP server).
    pub tcp_listen: Option<SocketAddr>,
    /// Frames queued per endpoint before frames to it are dropped.
    pub queue_frames: usize,
    /// UDP clients remembered at most.
    pub max_udp_clients: usize,
}

impl Default for HubConfig {
    fn default() -> Self {
        Self {
            udp_listen: Some(SocketAddr::from(([0, 0, 0, 0], 14550))),
            tcp_listen: Some(SocketAddr::from(([127, 0, 0, 1], 5777))),
            queue_frames: 256,
            max_udp_clients: 32,
        }
    }
}

/// Errors of the hub.
#[derive(Debug, thiserror::Error)]
pub enum HubError {
    /// Binding a server socket failed.
    #[error("hub: cannot bind {what} on {addr}: {source}")]
    Bind {
        /// "UDP" or "TCP".
        what: &'static str,
        /// The address.
        addr: SocketAddr,
        /// The cause.
        source: std::io::Error,
    },
    /// Bad configuration.
    #[error("hub: {0}")]
    Config(String),
}

/// Counters of the hub (monotonic).
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct HubStats {
    /// Frames received from all endpoints.
    pub frames_in: u64,
    /// Frame copies queued to endpoints.
    pub frames_out: u64,
    /// Frame copies dropped because an endpoint's queue was full.
    pub frames_dropped_full: u64,
    /// Byte runs that were not a valid frame (bad CRC of a known message, garbage).
    pub bad_frames: u64,
    /// TCP clients accepted so far.
    pub tcp_clients: u64,
    /// UDP clients seen so far.
    pub udp_clients: u64,
}

#[derive(Default)]
struct Counters {
    frames_in: AtomicU64,
    frames_out: AtomicU64,
    frames_dropped_full: AtomicU64,
    bad_frames: AtomicU64,
    tcp_clients: AtomicU64,
    udp_clients: AtomicU64,
}

type EndpointId = u64;

struct Registry {
    next_id: EndpointId,
    endpoints: HashMap<EndpointId, mpsc::Sender<RawFrame>>,
}

struct Inner {
    registry: Mutex<Registry>,
    counters: Counters,
    queue_frames: usize,
}

impl Inner {
    fn register(&self) -> (EndpointId, mpsc::Receiver<RawFrame>) {
        let (tx, rx) = mpsc::channel(self.queue_frames.max(1));
        let mut reg = self.registry.lock().unwrap_or_else(|p| p.into_inner());
        let id = reg.next_id;
        reg.next_id += 1;
        reg.endpoints.insert(id, tx);
        (id, rx)
    }

    fn unregister(&self, id: EndpointId) {
        let mut reg = self.registry.lock().unwrap_or_else(|p| p.into_inner());
        reg.endpoints.remove(&id);
    }

    /// Queues `frame` to every endpoint but `from`; never waits.
    fn forward(&self, from: EndpointId, frame: &RawFrame) {
        self.counters.frames_in.fetch_add(1, Ordering::Relaxed);
        let reg = self.registry.lock().unwrap_or_else(|p| p.into_inner());
        for (id, tx) in reg.endpoints.iter() {
            if *id == from {
                continue;
            }
            match tx.try_send(*frame) {
                Ok(()) => {
                    self.counters.frames_out.fetch_add(1, Ordering::Relaxed);
                }
                Err(mpsc::error::TrySendError::Full(_)) => {
                    self.counters
                        .frames_dropped_full
                        .fetch_add(1, Ordering::Relaxed);
                }
                // The endpoint is going away; its task unregisters it.
                Err(mpsc::error::TrySendError::Closed(_)) => {}
            }
        }
    }

    fn bad_frame(&self) {
        self.counters.bad_frames.fetch_add(1, Ordering::Relaxed);
    }
}

/// The running router. Dropping it stops its tasks.
pub struct Hub {
    inner: Arc<Inner>,
    udp_addr: Option<SocketAddr>,
    tcp_addr: Option<SocketAddr>,
    tasks: Vec<JoinHandle<()>>,
}

/// Unregisters an endpoint when its last holder goes.
struct Registration {
    id: EndpointId,
    inner: Arc<Inner>,
}

impl Drop for Registration {
    fn drop(&mut self) {
        self.inner.unregister(self.id);
    }
}

/// An in-process endpoint of the hub: send frames to every other endpoint, receive theirs.
pub struct HubPort {
    reg: Arc<Registration>,
    rx: mpsc::Receiver<RawFrame>,
}

impl HubPort {
    /// Sends a frame to every other endpoint (never waits; full queues drop it).
    pub fn send(&self, frame: &RawFrame) {
        self.reg.inner.forward(self.reg.id, frame);
    }

    /// The next frame from another endpoint (`None` once the hub is gone).
    pub async fn recv(&mut self) -> Option<RawFrame> {
        self.rx.recv().await
    }

    /// A frame if one is queued.
    pub fn try_recv(&mut self) -> Option<RawFrame> {
        self.rx.try_recv().ok()
    }

    /// Splits the port into its sending half (cloneable) and its receiver.
    pub fn split(self) -> (HubSender, mpsc::Receiver<RawFrame>) {
        (HubSender { reg: self.reg }, self.rx)
    }
}

/// The sending half of a [`HubPort`].
#[derive(Clone)]
pub struct HubSender {
    reg: Arc<Registration>,
}

impl HubSender {
    /// Sends a frame to every other endpoint (never waits; full queues drop it).
    pub fn send(&self, frame: &RawFrame) {
        self.reg.inner.forward(self.reg.id, frame);
    }
}

impl Hub {
    /// Binds the servers and starts the router.
    pub async fn start(config: &HubConfig) -> Result<Self, HubError> {
        if config.queue_frames == 0 {
            return Err(HubError::Config("queue_frames must be > 0".into()));
        }
        if config.max_udp_clients == 0 {
            return Err(HubError::Config("max_udp_clients must be > 0".into()));
        }
        let inner = Arc::new(Inner {
            registry: Mutex::new(Registry {
                next_id: 1,
                endpoints: HashMap::new(),
            }),
            counters: Counters::default(),
            queue_frames: config.queue_frames,
        });
        let mut tasks = Vec::new();
        let mut udp_addr = None;
        let mut tcp_addr = None;
        if let Some(addr) = config.udp_listen {
            let sock = UdpSocket::bind(addr)
                .await
                .map_err(|source| HubError::Bind {
                    what: "UDP",
                    addr,
                    source,
                })?;
            udp_addr = Some(sock.local_addr().map_err(|source| HubError::Bind {
                what: "UDP",
                addr,
                source,
            })?);
            tasks.push(tokio::spawn(udp_server(
                inner.clone(),
                Arc::new(sock),
                config.max_udp_clients,
            )));
        }
        if let Some(addr) = config.tcp_listen {
            let listener = TcpListener::bind(addr)
                .await
                .map_err(|source| HubError::Bind {
                    what: "TCP",
                    addr,
                    source,
                })?;
            tcp_addr = Some(listener.local_addr().map_err(|source| HubError::Bind {
                what: "TCP",
                addr,
                source,
            })?);
            tasks.push(tokio::spawn(tcp_server(inner.clone(), listener)));
        }
        Ok(Self {
            inner,
            udp_addr,
            tcp_addr,
            tasks,
        })
    }

    /// The bound UDP address (with the actual port when 0 was asked).
    pub fn udp_local_addr(&self) -> Option<SocketAddr> {
        self.udp_addr
    }

    /// The bound TCP address.
    pub fn tcp_local_addr(&self) -> Option<SocketAddr> {
        self.tcp_addr
    }

    /// A new in-process endpoint.
    pub fn attach(&self) -> HubPort {
        let (id, rx) = self.inner.register();
        HubPort {
            reg: Arc::new(Registration {
                id,
                inner: self.inner.clone(),
            }),
            rx,
        }
    }

    /// The counters.
    pub fn stats(&self) -> HubStats {
        let c = &self.inner.counters;
        HubStats {
            frames_in: c.frames_in.load(Ordering::Relaxed),
            frames_out: c.frames_out.load(Ordering::Relaxed),
            frames_dropped_full: c.frames_dropped_full.load(Ordering::Relaxed),
            bad_frames: c.bad_frames.load(Ordering::Relaxed),
            tcp_clients: c.tcp_clients.load(Ordering::Relaxed),
            udp_clients: c.udp_clients.load(Ordering::Relaxed),
        }
    }
}

impl Drop for Hub {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

struct UdpClient {
    id: EndpointId,
    last_heard: Instant,
    writer: JoinHandle<()>,
}

async fn udp_server(inner: Arc<Inner>, sock: Arc<UdpSocket>, max_clients: usize) {
    let mut clients: HashMap<SocketAddr, UdpClient> = HashMap::new();
    let mut buf = [0u8; 65536];
    let mut framer = Framer::new();
    loop {
        let (n, from) = match sock.recv_from(&mut buf).await {
            Ok(x) => x,
            Err(e) => {
                // e.g. ICMP port unreachable reported on Linux: keep serving.
                log::debug!("hub: UDP receive error: {e}");
                // Do not spin if the error persists.
                tokio::time::sleep(std::time::Duration::from_millis(1)).await;
                continue;
            }
        };
        let id = match clients.get_mut(&from) {
            Some(c) => {
                c.last_heard = Instant::now();
                c.id
            }
            None => {
                if clients.len() >= max_clients {
                    if let Some(oldest) = clients
                        .iter()
                        .min_by_key(|(_, c)| c.last_heard)
                        .map(|(a, _)| *a)
                    {
                        if let Some(old) = clients.remove(&oldest) {
                            old.writer.abort();
                            inner.unregister(old.id);
                            log::info!("hub: forgetting UDP client {oldest}");
                        }
                    }
                }
                let (id, rx) = inner.register();
                inner.counters.udp_clients.fetch_add(1, Ordering::Relaxed);
                log::info!("hub: new UDP client {from}");
                let writer = tokio::spawn(udp_writer(sock.clone(), from, rx));
                clients.insert(
                    from,
                    UdpClient {
                        id,
                        last_heard: Instant::now(),
                        writer,
                    },
                );
                id
            }
        };
        // A datagram holds whole frames: frame it on its own.
        framer.reset();
        framer.push(&buf[..n], |r| match r {
            Ok(frame) => inner.forward(id, frame),
            Err(_) => inner.bad_frame(),
        });
        if framer.pending() > 0 {
            inner.bad_frame();
        }
    }
}

async fn udp_writer(sock: Arc<UdpSocket>, to: SocketAddr, mut rx: mpsc::Receiver<RawFrame>) {
    while let Some(frame) = rx.recv().await {
        if let Err(e) = sock.send_to(frame.as_bytes(), to).await {
            log::debug!("hub: UDP send to {to} failed: {e}");
        }
    }
}

async fn tcp_server(inner: Arc<Inner>, listener: TcpListener) {
    loop {
        match listener.accept().await {
            Ok((stream, peer)) => {
                inner.counters.tcp_clients.fetch_add(1, Ordering::Relaxed);
                log::info!("hub: TCP client {peer} connected");
                let _ = stream.set_nodelay(true);
                tokio::spawn(tcp_client(inner.clone(), stream, peer));
            }
            Err(e) => {
                log::warn!("hub: TCP accept failed: {e}");
                tokio::time::sleep(std::time::Duration::from_millis(100)).await;
            }
        }
    }
}

async fn tcp_client(inner: Arc<Inner>, stream: TcpStream, peer: SocketAddr) {
    let (id, mut rx) = inner.register();
    let (mut rd, mut wr) = stream.into_split();
    let writer = tokio::spawn(async move {
        while let Some(frame) = rx.recv().await {
            if let Err(e) = wr.write_all(frame.as_bytes()).await {
                log::debug!("hub: TCP write to {peer} failed: {e}");
                break;
            }
        }
    });
    let mut framer = Framer::new();
    let mut buf = [0u8; 4096];
    loop {
        match rd.read(&mut buf).await {
            Ok(0) => break,
            Ok(n) => framer.push(&buf[..n], |r| match r {
                Ok(frame) => inner.forward(id, frame),
                Err(_) => inner.bad_frame(),
            }),
            Err(e) => {
                log::debug!("hub: TCP read from {peer} failed: {e}");
                break;
            }
        }
        if writer.is_finished() {
            break;
        }
    }
    inner.unregister(id);
    writer.abort();
    log::info!("hub: TCP client {peer} disconnected");
}

// ---------------------------------------------------------------------------------------------
// Framing (sans-I/O)
// ---------------------------------------------------------------------------------------------

use mavarm::link::dialect::MavMessage;
use mavlink::{MavHeader, MavlinkVersion, Message};

/// Largest MAVLink frame: MAVLink 2 header 10 + payload 255 + CRC 2 + signature 13.
pub const MAX_FRAME_LEN: usize = 280;
const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
const INCOMPAT_SIGNED: u8 = 0x01;

/// One raw MAVLink frame (v1 or v2, signed or not), in a fixed buffer.
#[derive(Clone, Copy)]
pub struct RawFrame {
    buf: [u8; MAX_FRAME_LEN],
    len: u16,
}

impl std::fmt::Debug for RawFrame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RawFrame")
            .field("version", &self.version())
            .field("msg_id", &self.msg_id())
            .field("sys_id", &self.sys_id())
            .field("comp_id", &self.comp_id())
            .field("len", &self.len)
            .finish()
    }
}

/// Errors of framing and of decoding a frame.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum FrameError {
    /// Bytes before a start marker.
    #[error("{0} bytes of garbage before a frame")]
    Garbage(usize),
    /// A frame of a known message whose CRC does not match.
    #[error("bad CRC on message id {msg_id}")]
    BadCrc {
        /// The message id.
        msg_id: u32,
    },
    /// The buffer does not hold one whole frame.
    #[error("not one whole MAVLink frame ({0} bytes)")]
    Incomplete(usize),
    /// The message could not be decoded with our dialect.
    #[error("cannot decode message id {msg_id}: {reason}")]
    Decode {
        /// The message id.
        msg_id: u32,
        /// The parser's message.
        reason: String,
    },
    /// Encoding failed.
    #[error("cannot encode: {0}")]
    Encode(String),
}

/// Total length of the frame starting at `b[0]` (a start marker), if the header says enough.
fn frame_len(b: &[u8]) -> Option<usize> {
    match *b.first()? {
        STX_V1 => Some(*b.get(1)? as usize + 8),
        STX_V2 => {
            let len = *b.get(1)? as usize;
            let signed = *b.get(2)? & INCOMPAT_SIGNED != 0;
            Some(len + 12 + if signed { 13 } else { 0 })
        }
        _ => None,
    }
}

/// X.25 CRC (CRC-16/MCRF4XX) accumulation, as MAVLink uses it.
fn crc_accumulate(crc: u16, byte: u8) -> u16 {
    let mut tmp = byte ^ (crc & 0xFF) as u8;
    tmp ^= tmp << 4;
    let t = tmp as u16;
    (crc >> 8) ^ (t << 8) ^ (t << 3) ^ (t >> 4)
}

/// The CRC extra of a message id our dialect knows, `None` otherwise.
fn known_extra_crc(msg_id: u32) -> Option<u8> {
    MavMessage::default_message_from_id(msg_id).map(|_| MavMessage::extra_crc(msg_id))
}

impl RawFrame {
    /// Wraps one whole frame (checks only its length against its header).
    pub fn from_bytes(b: &[u8]) -> Result<Self, FrameError> {
        match frame_len(b) {
            Some(n) if n == b.len() && n <= MAX_FRAME_LEN => {
                let mut buf = [0u8; MAX_FRAME_LEN];
                buf[..n].copy_from_slice(b);
                Ok(Self { buf, len: n as u16 })
            }
            _ => Err(FrameError::Incomplete(b.len())),
        }
    }

    /// Serializes a message of our dialect into a MAVLink 2 frame (unsigned).
    pub fn encode_v2(header: MavHeader, msg: &MavMessage) -> Result<Self, FrameError> {
        let mut buf = [0u8; MAX_FRAME_LEN];
        let mut w: &mut [u8] = &mut buf;
        let n = mavlink::write_v2_msg(&mut w, header, msg)
            .map_err(|e| FrameError::Encode(e.to_string()))?;
        Ok(Self { buf, len: n as u16 })
    }

    /// Serializes a message of our dialect into a MAVLink 1 frame (ids up to 255 only).
    pub fn encode_v1(header: MavHeader, msg: &MavMessage) -> Result<Self, FrameError> {
        let mut buf = [0u8; MAX_FRAME_LEN];
        let mut w: &mut [u8] = &mut buf;
        let n = mavlink::write_v1_msg(&mut w, header, msg)
            .map_err(|e| FrameError::Encode(e.to_string()))?;
        Ok(Self { buf, len: n as u16 })
    }

    /// The frame's bytes, as on the wire.
    pub fn as_bytes(&self) -> &[u8] {
        &self.buf[..self.len as usize]
    }

    /// MAVLink version of the frame.
    pub fn version(&self) -> MavlinkVersion {
        if self.buf[0] == STX_V1 {
            MavlinkVersion::V1
        } else {
            MavlinkVersion::V2
        }
    }

    fn header_len(&self) -> usize {
        if self.buf[0] == STX_V1 {
            6
        } else {
            10
        }
    }

    /// Payload length.
    pub fn payload_len(&self) -> usize {
        self.buf[1] as usize
    }

    /// Payload bytes.
    pub fn payload(&self) -> &[u8] {
        let h = self.header_len();
        &self.buf[h..h + self.payload_len()]
    }

    /// Whether the frame carries a MAVLink 2 signature.
    pub fn is_signed(&self) -> bool {
        self.buf[0] == STX_V2 && self.buf[2] & INCOMPAT_SIGNED != 0
    }

    /// Message id.
    pub fn msg_id(&self) -> u32 {
        if self.buf[0] == STX_V1 {
            self.buf[5] as u32
        } else {
            u32::from_le_bytes([self.buf[7], self.buf[8], self.buf[9], 0])
        }
    }

    /// Sender system id.
    pub fn sys_id(&self) -> u8 {
        if self.buf[0] == STX_V1 {
            self.buf[3]
        } else {
            self.buf[5]
        }
    }

    /// Sender component id.
    pub fn comp_id(&self) -> u8 {
        if self.buf[0] == STX_V1 {
            self.buf[4]
        } else {
            self.buf[6]
        }
    }

    /// Sequence number.
    pub fn sequence(&self) -> u8 {
        if self.buf[0] == STX_V1 {
            self.buf[2]
        } else {
            self.buf[4]
        }
    }

    /// The CRC in the frame matches the one computed with `extra_crc`.
    pub fn crc_ok(&self, extra_crc: u8) -> bool {
        let end = self.header_len() + self.payload_len();
        let mut crc = 0xFFFFu16;
        for &b in &self.buf[1..end] {
            crc = crc_accumulate(crc, b);
        }
        crc = crc_accumulate(crc, extra_crc);
        crc == u16::from_le_bytes([self.buf[end], self.buf[end + 1]])
    }

    /// Decodes the message with our dialect (CRC checked).
    pub fn decode(&self) -> Result<(MavHeader, MavMessage), FrameError> {
        let msg_id = self.msg_id();
        let extra = known_extra_crc(msg_id).ok_or(FrameError::Decode {
            msg_id,
            reason: "unknown message id".into(),
        })?;
        if !self.crc_ok(extra) {
            return Err(FrameError::BadCrc { msg_id });
        }
        let msg = MavMessage::parse(self.version(), msg_id, self.payload()).map_err(|e| {
            FrameError::Decode {
                msg_id,
                reason: e.to_string(),
            }
        })?;
        let header = MavHeader {
            system_id: self.sys_id() as u32,
            component_id: self.comp_id(),
            sequence: self.sequence(),
        };
        Ok((header, msg))
    }
}

/// Cuts MAVLink frames out of a byte stream, with a fixed buffer.
pub struct Framer {
    buf: [u8; 2 * MAX_FRAME_LEN],
    len: usize,
}

impl Default for Framer {
    fn default() -> Self {
        Self::new()
    }
}

impl Framer {
    /// An empty framer.
    pub fn new() -> Self {
        Self {
            buf: [0; 2 * MAX_FRAME_LEN],
            len: 0,
        }
    }

    /// Forgets buffered bytes.
    pub fn reset(&mut self) {
        self.len = 0;
    }

    /// Bytes buffered (a partial frame).
    pub fn pending(&self) -> usize {
        self.len
    }

    /// Feeds bytes; calls `on` with each whole frame, or with an error for each run of bytes
    /// that is not a frame.
    pub fn push(&mut self, mut data: &[u8], mut on: impl FnMut(Result<&RawFrame, FrameError>)) {
        while !data.is_empty() {
            let room = self.buf.len() - self.len;
            let n = room.min(data.len());
            self.buf[self.len..self.len + n].copy_from_slice(&data[..n]);
            self.len += n;
            data = &data[n..];
            self.drain(&mut on);
        }
    }

    fn consume(&mut self, n: usize) {
        self.buf.copy_within(n..self.len, 0);
        self.len -= n;
    }

    fn drain(&mut self, on: &mut impl FnMut(Result<&RawFrame, FrameError>)) {
        loop {
            let start = self.buf[..self.len]
                .iter()
                .position(|&b| b == STX_V1 || b == STX_V2);
            match start {
                None => {
                    if self.len > 0 {
                        on(Err(FrameError::Garbage(self.len)));
                    }
                    self.len = 0;
                    return;
                }
                Some(0) => {}
                Some(k) => {
                    on(Err(FrameError::Garbage(k)));
                    self.consume(k);
                }
            }
            let Some(total) = frame_len(&self.buf[..self.len]) else {
                return; // header incomplete
            };
            if self.len < total {
                return;
            }
            let mut frame = RawFrame {
                buf: [0; MAX_FRAME_LEN],
                len: total as u16,
            };
            frame.buf[..total].copy_from_slice(&self.buf[..total]);
            let msg_id = frame.msg_id();
            match known_extra_crc(msg_id) {
                Some(extra) if !frame.crc_ok(extra) => {
                    // Not a frame after all: skip the marker and look for the next one.
                    on(Err(FrameError::BadCrc { msg_id }));
                    self.consume(1);
                }
                _ => {
                    on(Ok(&frame));
                    self.consume(total);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavarm::link::dialect::{self as d};

    fn hb() -> MavMessage {
        MavMessage::HEARTBEAT(d::HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: d::MavType::MAV_TYPE_SUBMARINE,
            autopilot: d::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: d::MavModeFlag::empty(),
            system_status: d::MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn header() -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 7,
        }
    }

    fn collect(framer: &mut Framer, bytes: &[u8]) -> (Vec<Vec<u8>>, usize) {
        let mut frames = Vec::new();
        let mut errors = 0;
        framer.push(bytes, |r| match r {
            Ok(f) => frames.push(f.as_bytes().to_vec()),
            Err(FrameError::Garbage(n)) => errors += n,
            Err(_) => errors += 1000,
        });
        (frames, errors)
    }

    #[test]
    fn frames_v1_v2_signed_and_unknown_across_chunks() {
        let v2 = RawFrame::encode_v2(header(), &hb()).unwrap();
        let v1 = RawFrame::encode_v1(header(), &hb()).unwrap();
        assert_eq!(v1.as_bytes()[0], 0xFE);
        assert_eq!(v1.as_bytes().len(), 9 + 8);
        // An unknown message id (42424) with a made-up CRC, and a signed frame (fake signature:
        // the hub does not check signatures, the endpoints do).
        let mut unknown = vec![
            0xFD, 3, 0, 0, 9, 5, 6, 0xB8, 0xA5, 0x00, 1, 2, 3, 0x12, 0x34,
        ];
        assert_eq!(
            u32::from_le_bytes([unknown[7], unknown[8], unknown[9], 0]),
            42424
        );
        let mut signed = v2.as_bytes().to_vec();
        signed[2] |= INCOMPAT_SIGNED;
        // The incompat flags are covered by the CRC: recompute it.
        let end = signed.len() - 2;
        let mut crc = 0xFFFFu16;
        for &b in &signed[1..end] {
            crc = crc_accumulate(crc, b);
        }
        crc = crc_accumulate(crc, MavMessage::extra_crc(0));
        signed[end..].copy_from_slice(&crc.to_le_bytes());
        signed.extend_from_slice(&[0xAA; 13]);

        let mut stream = vec![0x00, 0x11]; // garbage first
        stream.extend_from_slice(v2.as_bytes());
        stream.extend_from_slice(&unknown);
        stream.extend_from_slice(v1.as_bytes());
        stream.extend_from_slice(&signed);
        for chunk in [1usize, 3, 7, 64, 1000] {
            let mut f = Framer::new();
            let mut frames = Vec::new();
            let mut errors = 0;
            for c in stream.chunks(chunk) {
                let (fr, e) = collect(&mut f, c);
                frames.extend(fr);
                errors += e;
            }
            assert_eq!(errors, 2, "two garbage bytes, nothing else, chunk {chunk}");
            assert_eq!(frames.len(), 4, "chunk {chunk}");
            assert_eq!(frames[0], v2.as_bytes());
            assert_eq!(frames[1], unknown);
            assert_eq!(frames[2], v1.as_bytes());
            assert_eq!(frames[3], signed);
            assert_eq!(f.pending(), 0);
        }
        let s = RawFrame::from_bytes(&signed).unwrap();
        assert!(s.is_signed());
        assert_eq!(s.decode().unwrap().1, hb());
        unknown.push(0);
        assert!(RawFrame::from_bytes(&unknown).is_err());
    }

    #[test]
    fn bad_crc_of_known_message_is_dropped_and_resyncs() {
        let v2 = RawFrame::encode_v2(header(), &hb()).unwrap();
        let mut bad = v2.as_bytes().to_vec();
        bad[12] ^= 0xFF; // payload byte
        let mut stream = bad.clone();
        stream.extend_from_slice(v2.as_bytes());
        let mut f = Framer::new();
        let (frames, errors) = collect(&mut f, &stream);
        assert_eq!(frames, vec![v2.as_bytes().to_vec()]);
        assert!(errors >= 1);
        assert!(matches!(
            RawFrame::from_bytes(&bad).unwrap().decode(),
            Err(FrameError::BadCrc { msg_id: 0 })
        ));
    }

    #[test]
    fn decode_round_trip_and_header() {
        let f = RawFrame::encode_v2(header(), &hb()).unwrap();
        let (h, m) = f.decode().unwrap();
        assert_eq!((h.system_id, h.component_id, h.sequence), (1, 1, 7));
        assert_eq!((f.sys_id(), f.comp_id(), f.msg_id()), (1, 1, 0));
        assert_eq!(m, hb());
    }

    #[tokio::test]
    async fn internal_ports_forward_to_each_other_not_to_self() {
        let hub = Hub::start(&HubConfig {
            udp_listen: None,
            tcp_listen: None,
            queue_frames: 4,
            max_udp_clients: 1,
        })
        .await
        .unwrap();
        let mut a = hub.attach();
        let mut b = hub.attach();
        let f = RawFrame::encode_v2(header(), &hb()).unwrap();
        a.send(&f);
        let got = tokio::time::timeout(std::time::Duration::from_secs(1), b.recv())
            .await
            .unwrap()
            .unwrap();
        assert_eq!(got.as_bytes(), f.as_bytes());
        assert!(a.try_recv().is_none());
        // b never reads: its queue of 4 fills, the rest is dropped, a is unaffected.
        let c = hub.attach();
        for _ in 0..10 {
            c.send(&f);
        }
        let stats = hub.stats();
        assert_eq!(stats.frames_dropped_full, 12); // 6 for a, 6 for b
        let mut n = 0;
        while a.try_recv().is_some() {
            n += 1;
        }
        assert_eq!(n, 4);
    }
}
