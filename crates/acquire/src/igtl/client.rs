//! The OpenIGTLink client: a named thread (`igtl-reader`) that connects to a server
//! (PlusServer, 3D Slicer, pyigtl) with a timeout, reads messages, turns IMAGEs into
//! frames and the named TRANSFORM into tracker samples, and reconnects with backoff when
//! the connection drops or a message is bad. It is a [`FrameSource`] for the engine.
//!
//! Policies: a frame waits in a bounded queue of [`FRAME_QUEUE`]; when the engine is
//! behind, the *oldest* waiting frame is dropped and counted (`dropped`), so memory never
//! grows and the picture follows the probe. A message above the size limit, with a bad
//! CRC or malformed fields is counted, logged once per kind of fault and followed by a
//! reconnect (the stream cannot be trusted past it).

use std::io::Read;
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam_channel::{bounded, Receiver, RecvTimeoutError, Sender};

use super::wire::{parse_body, parse_header, Body, WireError, HEADER_SIZE};
use crate::arm::Clock;
use crate::frame::Frame;
use crate::scanner::FrameSource;
use crate::sync::PoseSample;

/// Frames that can wait for the engine (the oldest is dropped beyond): about a second at
/// 30 frames/s, enough to cover the engine's first full render.
pub const FRAME_QUEUE: usize = 32;

/// Default largest message body, bytes (64 MiB: a 4k x 4k float32 frame).
pub const DEFAULT_MAX_MESSAGE_BYTES: u64 = 64 << 20;

/// How to connect and what to take.
#[derive(Clone, Debug)]
pub struct IgtlConfig {
    /// Server address, `HOST:PORT`.
    pub address: String,
    /// Take IMAGEs only from this device (any device when `None`).
    pub image_device: Option<String>,
    /// Pose frames by this TRANSFORM device (ProbeToTracker, matched by time stamp) instead
    /// of the IMAGE's own matrix.
    pub transform_device: Option<String>,
    /// Largest message body accepted, bytes.
    pub max_message_bytes: u64,
    /// Connect timeout.
    pub connect_timeout: Duration,
    /// Longest wait between reconnect attempts (the backoff doubles from 50 ms up to it).
    pub max_backoff: Duration,
}

impl IgtlConfig {
    /// Defaults for `address`: any image device, the IMAGE's own matrix, 64 MiB, 2 s
    /// connect timeout, backoff capped at 500 ms.
    pub fn new(address: impl Into<String>) -> Self {
        IgtlConfig {
            address: address.into(),
            image_device: None,
            transform_device: None,
            max_message_bytes: DEFAULT_MAX_MESSAGE_BYTES,
            connect_timeout: Duration::from_secs(2),
            max_backoff: Duration::from_millis(500),
        }
    }
}

crate::counters::counters! {
    /// What the client saw.
    IgtlCounters => IgtlStats {
        flags {
            /// True while connected.
            connected,
        }
        counts {
            /// Messages read whole (any type).
            messages,
            /// IMAGE messages turned into frames.
            images,
            /// TRANSFORM / POSITION messages of the pose device turned into tracker samples.
            transforms,
            /// STATUS messages.
            statuses,
            /// Messages of types (or devices) not read.
            skipped,
            /// Messages with a bad CRC.
            bad_crc,
            /// Messages with bad fields or sizes (over the limit included).
            malformed,
            /// Frames dropped because the engine was behind (oldest first).
            dropped,
            /// Connections made after the first.
            reconnects,
            /// Bytes read.
            bytes,
        }
    }
}

/// Frames from an OpenIGTLink server.
pub struct IgtlSource {
    pub(super) frames: Receiver<Frame>,
    /// The client's counters (shared with the reader thread).
    pub counters: Arc<IgtlCounters>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

/// Converts sender time stamps to the session clock: the first message fixes the offset,
/// so frames and tracker samples keep their relative timing.
struct TimeBase {
    offset_secs: Option<f64>,
}

impl TimeBase {
    fn session_secs(&mut self, sender_secs: f64, clock: &Clock) -> f64 {
        let now = clock.now_secs();
        // A sender without a clock (0) or an absurd stamp is timed at arrival.
        if !(sender_secs.is_finite() && sender_secs > 0.0) {
            return now;
        }
        let offset = *self.offset_secs.get_or_insert(now - sender_secs);
        let t = sender_secs + offset;
        // More than a minute away from now: the sender's clock jumped; start again.
        if (t - now).abs() > 60.0 {
            self.offset_secs = Some(now - sender_secs);
            return now;
        }
        t
    }
}

impl IgtlSource {
    /// Starts the client thread; `poses` receives the TRANSFORM device's samples (when
    /// `config.transform_device` is set). Connection problems are retried, never fatal.
    pub fn start(config: IgtlConfig, clock: Clock, poses: Option<Sender<PoseSample>>) -> std::io::Result<IgtlSource> {
        let (tx, rx) = bounded(FRAME_QUEUE);
        let counters = Arc::new(IgtlCounters::default());
        let stop = Arc::new(AtomicBool::new(false));
        let (c, s, drain) = (counters.clone(), stop.clone(), rx.clone());
        let thread = std::thread::Builder::new().name("igtl-reader".into()).spawn(move || {
            Link { config: &config, clock, frames: &tx, drain: &drain, poses: poses.as_ref(), counters: &c, stop: &s }
                .run()
        })?;
        Ok(IgtlSource { frames: rx, counters, stop, thread: Some(thread) })
    }
}

impl FrameSource for IgtlSource {
    fn next_frame(&mut self, stop: &AtomicBool) -> Option<Frame> {
        loop {
            if stop.load(Ordering::Relaxed) {
                return None;
            }
            match self.frames.recv_timeout(Duration::from_millis(20)) {
                Ok(f) => return Some(f),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => return None,
            }
        }
    }
}

impl Drop for IgtlSource {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn resolve(address: &str) -> std::io::Result<SocketAddr> {
    address
        .to_socket_addrs()?
        .next()
        .ok_or_else(|| std::io::Error::new(std::io::ErrorKind::NotFound, format!("{address}: no address")))
}

/// Why a connection ended.
enum End {
    /// The engine is stopping.
    Stopped,
    /// The server closed or the network failed.
    Io(std::io::Error),
    /// A message could not be trusted.
    Wire(WireError),
}

/// What the reader thread works with.
struct Link<'a> {
    config: &'a IgtlConfig,
    clock: Clock,
    /// Where frames go, and the same queue's other end (to drop the oldest when full).
    frames: &'a Sender<Frame>,
    drain: &'a Receiver<Frame>,
    poses: Option<&'a Sender<PoseSample>>,
    counters: &'a IgtlCounters,
    stop: &'a AtomicBool,
}

impl Link<'_> {
    /// Connect, read until the connection ends, back off, again; until `stop`.
    fn run(&self) {
        let Link { config, stop, counters, .. } = *self;
        let mut backoff = Duration::from_millis(50);
        let mut connections = 0u64;
        let mut last_problem: Option<String> = None;
        let mut time = TimeBase { offset_secs: None };
        let mut number = 0u64;
        while !stop.load(Ordering::Relaxed) {
            let stream = resolve(&config.address).and_then(|a| TcpStream::connect_timeout(&a, config.connect_timeout));
            let mut stream = match stream {
                Ok(s) => s,
                Err(e) => {
                    let problem = format!("OpenIGTLink {}: {e}", config.address);
                    if last_problem.as_deref() != Some(&problem) {
                        tracing::warn!("{problem}; retrying");
                        last_problem = Some(problem);
                    }
                    crate::arm::sleep_unless(stop, backoff);
                    backoff = (backoff * 2).min(config.max_backoff);
                    continue;
                }
            };
            connections += 1;
            if connections > 1 {
                counters.reconnects.fetch_add(1, Ordering::Relaxed);
            }
            tracing::info!("OpenIGTLink: connected to {}", config.address);
            counters.connected.store(true, Ordering::Relaxed);
            last_problem = None;
            backoff = Duration::from_millis(50);
            let _ = stream.set_read_timeout(Some(Duration::from_millis(100)));
            let _ = stream.set_nodelay(true);
            let end = self.read_messages(&mut stream, &mut time, &mut number);
            counters.connected.store(false, Ordering::Relaxed);
            match end {
                End::Stopped => return,
                End::Io(e) => tracing::warn!("OpenIGTLink: connection to {} lost ({e}); reconnecting", config.address),
                End::Wire(e) => tracing::warn!("OpenIGTLink: {e}; resetting the connection to {}", config.address),
            }
            crate::arm::sleep_unless(stop, backoff);
        }
    }

    /// Reads exactly `buf.len()` bytes, retrying read timeouts until `stop`.
    fn read_full(
        stream: &mut TcpStream,
        buf: &mut [u8],
        stop: &AtomicBool,
        counters: &IgtlCounters,
    ) -> Result<(), End> {
        let mut got = 0;
        while got < buf.len() {
            if stop.load(Ordering::Relaxed) {
                return Err(End::Stopped);
            }
            match stream.read(&mut buf[got..]) {
                Ok(0) => return Err(End::Io(std::io::Error::new(std::io::ErrorKind::UnexpectedEof, "server closed"))),
                Ok(n) => {
                    got += n;
                    counters.bytes.fetch_add(n as u64, Ordering::Relaxed);
                }
                Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(End::Io(e)),
            }
        }
        Ok(())
    }

    fn read_messages(&self, stream: &mut TcpStream, time: &mut TimeBase, number: &mut u64) -> End {
        let Link { config, clock, frames, drain, poses, counters, stop } = *self;
        let mut head = [0u8; HEADER_SIZE];
        let mut body = Vec::new();
        loop {
            if let Err(e) = Self::read_full(stream, &mut head, stop, counters) {
                return e;
            }
            let h = match parse_header(&head, config.max_message_bytes) {
                Ok(h) => h,
                Err(e) => {
                    counters.malformed.fetch_add(1, Ordering::Relaxed);
                    return End::Wire(e);
                }
            };
            // The size is within the limit: safe to allocate.
            body.resize(h.body_size as usize, 0);
            if let Err(e) = Self::read_full(stream, &mut body, stop, counters) {
                return e;
            }
            counters.messages.fetch_add(1, Ordering::Relaxed);
            let parsed = match parse_body(&h, &body) {
                Ok(b) => b,
                Err(e) => {
                    let c = if matches!(e, WireError::Crc { .. }) { &counters.bad_crc } else { &counters.malformed };
                    c.fetch_add(1, Ordering::Relaxed);
                    return End::Wire(e);
                }
            };
            let t = time.session_secs(h.timestamp_secs, &clock);
            match parsed {
                Body::Image(im) if config.image_device.as_deref().is_none_or(|d| d == h.device) => {
                    counters.images.fetch_add(1, Ordering::Relaxed);
                    let frame = Frame {
                        number: *number,
                        time_secs: t,
                        width: im.width,
                        height: im.height,
                        pixels: im.pixels,
                        // With a pose device, sync finds the pose at the frame's time.
                        reference_from_image: config.transform_device.is_none().then_some(im.reference_from_image),
                    };
                    *number += 1;
                    offer(frames, drain, frame, counters);
                }
                Body::Transform(m) | Body::Position(m)
                    if config.transform_device.as_deref() == Some(h.device.as_str()) =>
                {
                    counters.transforms.fetch_add(1, Ordering::Relaxed);
                    if let Some(p) = poses {
                        let _ = p.try_send(PoseSample { time_secs: t, tracker_from_probe: m, raw_counts: None });
                    }
                }
                Body::Status { code, name, message, .. } => {
                    counters.statuses.fetch_add(1, Ordering::Relaxed);
                    if code == 1 {
                        tracing::debug!("OpenIGTLink STATUS from {}: OK {message}", h.device);
                    } else {
                        tracing::info!("OpenIGTLink STATUS from {}: code {code} {name}: {message}", h.device);
                    }
                }
                _ => {
                    counters.skipped.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }
}

/// Queues `frame`, dropping the oldest waiting frame when the queue is full.
fn offer(frames: &Sender<Frame>, drain: &Receiver<Frame>, frame: Frame, counters: &IgtlCounters) {
    let mut frame = frame;
    loop {
        match frames.try_send(frame) {
            Ok(()) => return,
            Err(crossbeam_channel::TrySendError::Full(back)) => {
                frame = back;
                if drain.try_recv().is_ok() {
                    counters.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
            Err(crossbeam_channel::TrySendError::Disconnected(_)) => return,
        }
    }
}

/// A loopback server for the tests and the benchmark: accepts clients on a free port; the
/// caller writes messages ([`super::wire::encode`]) to each.
pub struct TestServer {
    /// Where it listens, `127.0.0.1:PORT`.
    pub address: String,
    listener: std::net::TcpListener,
}

impl TestServer {
    /// Listens on a free loopback port.
    pub fn new() -> std::io::Result<TestServer> {
        let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
        Ok(TestServer { address: listener.local_addr()?.to_string(), listener })
    }

    /// Waits for the next client.
    pub fn accept(&self) -> std::io::Result<TcpStream> {
        let (s, _) = self.listener.accept()?;
        s.set_nodelay(true)?;
        Ok(s)
    }
}
