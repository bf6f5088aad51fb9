//! The virtual tracking arm (`echo3d arm-sim`): a thread that answers the A/D board
//! protocol on a serial port (a pseudo-terminal), reporting the counts a real arm would
//! give while following a scripted trajectory, with optional injected faults.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::calibration::ArmCalibration;
use crate::protocol::{parse_command, Command, LineSplitter, Message};

/// Wrist x, y (mm) and heading (rad) at time t (seconds since the clock's start).
pub type Trajectory = Arc<dyn Fn(f64) -> (f64, f64, f64) + Send + Sync>;

/// The shared time base: wall-clock seconds since a fixed epoch (2023-11-14), so that a
/// virtual arm in one process (`echo3d arm-sim`) and a simulated scanner in another agree
/// on where the probe is at a given instant. Differences are taken from a monotonic clock.
#[derive(Clone, Copy, Debug)]
pub struct Clock {
    start: Instant,
    start_secs: f64,
}

/// Seconds of the epoch the clock counts from (Unix time).
const EPOCH_UNIX_SECS: f64 = 1_700_000_000.0;

impl Clock {
    /// The clock.
    pub fn new() -> Self {
        let unix =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0);
        Clock { start: Instant::now(), start_secs: unix - EPOCH_UNIX_SECS }
    }
    /// Seconds since the epoch (monotonic within a process).
    pub fn now_secs(&self) -> f64 {
        self.start_secs + self.start.elapsed().as_secs_f64()
    }
}

impl Default for Clock {
    fn default() -> Self {
        Self::new()
    }
}

/// Faults the virtual arm injects (all off by default).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Faults {
    /// Garbage bytes written before every reply.
    pub garbage_bytes_per_reply: usize,
    /// Every n-th sample gets a corrupted checksum (0 = never).
    pub bad_checksum_every: u64,
    /// Every n-th poll gets no answer (0 = never).
    pub drop_every: u64,
}

/// Counters of what the virtual arm sent.
#[derive(Debug, Default)]
pub struct ArmStats {
    /// Polls received.
    pub polls: AtomicU64,
    /// Good samples sent.
    pub good_samples: AtomicU64,
    /// Samples sent with a bad checksum.
    pub bad_samples: AtomicU64,
    /// Polls left unanswered.
    pub dropped: AtomicU64,
    /// Garbage bytes sent.
    pub garbage_bytes: AtomicU64,
}

/// The arm's state across reconnects: sequence numbers and board time go on.
pub struct VirtualArm {
    /// Calibration (counts from the trajectory's pose).
    pub calibration: ArmCalibration,
    /// The scripted motion.
    pub trajectory: Trajectory,
    /// Session clock.
    pub clock: Clock,
    /// Faults.
    pub faults: Faults,
    /// What was sent.
    pub stats: Arc<ArmStats>,
    seq: u32,
    rng: u64,
}

impl VirtualArm {
    /// A virtual arm.
    pub fn new(calibration: ArmCalibration, trajectory: Trajectory, clock: Clock, faults: Faults) -> Self {
        VirtualArm {
            calibration,
            trajectory,
            clock,
            faults,
            stats: Arc::new(ArmStats::default()),
            seq: 0,
            rng: 0x9e37_79b9_7f4a_7c15,
        }
    }

    fn next_rand(&mut self) -> u64 {
        self.rng ^= self.rng << 13;
        self.rng ^= self.rng >> 7;
        self.rng ^= self.rng << 17;
        self.rng
    }

    /// The counts the arm reads now.
    pub fn counts_now(&self) -> [u16; 3] {
        let (x, y, h) = (self.trajectory)(self.clock.now_secs());
        let a = self.calibration.inverse(x, y, h).unwrap_or([0.0; 3]);
        self.calibration.counts(a)
    }

    /// Serves the protocol on `port` until it fails (device gone) or `stop` is set.
    pub fn serve(&mut self, port: &mut dyn serialport::SerialPort, stop: &AtomicBool) -> std::io::Result<()> {
        self.serve_for(port, stop, Duration::MAX)
    }

    /// [`VirtualArm::serve`] for at most `duration`.
    pub fn serve_for(
        &mut self,
        port: &mut dyn serialport::SerialPort,
        stop: &AtomicBool,
        duration: Duration,
    ) -> std::io::Result<()> {
        let mut split = LineSplitter::default();
        let mut buf = [0u8; 256];
        let end = Instant::now().checked_add(duration);
        while !stop.load(Ordering::Relaxed) && end.is_none_or(|e| Instant::now() < e) {
            let n = match port.read(&mut buf) {
                Ok(0) => return Ok(()),
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
                Err(e) => return Err(e),
            };
            let mut commands = Vec::new();
            split.feed(&buf[..n], |line| commands.push(parse_command(line)));
            for c in commands {
                let reply = match c {
                    Ok(Command::Poll) => self.poll_reply(),
                    Ok(Command::Identify) => Some(
                        Message::Ident {
                            model: "ECHO3D-VARM".into(),
                            version: env!("CARGO_PKG_VERSION").into(),
                            channels: 3,
                            bits: 12,
                        }
                        .encode(),
                    ),
                    Err(e) => Some(Message::Error { code: 1, text: format!("bad command: {e}") }.encode()),
                };
                if let Some(r) = reply {
                    let mut out = Vec::new();
                    for _ in 0..self.faults.garbage_bytes_per_reply {
                        out.push((self.next_rand() % 256) as u8);
                    }
                    self.stats.garbage_bytes.fetch_add(self.faults.garbage_bytes_per_reply as u64, Ordering::Relaxed);
                    out.extend_from_slice(r.as_bytes());
                    port.write_all(&out)?;
                }
            }
        }
        Ok(())
    }

    fn poll_reply(&mut self) -> Option<String> {
        let polls = self.stats.polls.fetch_add(1, Ordering::Relaxed) + 1;
        if self.faults.drop_every > 0 && polls.is_multiple_of(self.faults.drop_every) {
            self.stats.dropped.fetch_add(1, Ordering::Relaxed);
            return None;
        }
        self.seq = self.seq.wrapping_add(1);
        let board_us = (self.clock.now_secs() * 1e6) as u64;
        let mut line = Message::Sample { seq: self.seq, board_us, counts: self.counts_now() }.encode();
        if self.faults.bad_checksum_every > 0 && u64::from(self.seq).is_multiple_of(self.faults.bad_checksum_every) {
            // Corrupt one checksum digit.
            let star = line.rfind('*').unwrap_or(0);
            let digit = line.as_bytes()[star + 1];
            let swapped = if digit == b'0' { '1' } else { '0' };
            line.replace_range(star + 1..star + 2, &swapped.to_string());
            self.stats.bad_samples.fetch_add(1, Ordering::Relaxed);
        } else {
            self.stats.good_samples.fetch_add(1, Ordering::Relaxed);
        }
        Some(line)
    }
}

/// A sweep over the live scene: the wrist at x = 300 mm moves along y = 100 +- 90 mm
/// and back (`period_secs` per round trip), heading 0, with a slight hand-like wobble.
pub fn default_sweep(period_secs: f64) -> Trajectory {
    Arc::new(move |t: f64| {
        let phase = 2.0 * std::f64::consts::PI * t / period_secs;
        (300.0 + 1.5 * (3.1 * phase).sin(), 100.0 - 90.0 * phase.cos(), 0.02 * (1.7 * phase).sin())
    })
}

/// Sleeps in small steps until `stop` or `d` passes.
pub fn sleep_unless(stop: &AtomicBool, d: Duration) {
    // A duration past what an Instant can hold sleeps until `stop`.
    let now = Instant::now();
    let end = now.checked_add(d).unwrap_or_else(|| now + Duration::from_secs(365 * 24 * 3600));
    while !stop.load(Ordering::Relaxed) && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(1).min(end.saturating_duration_since(Instant::now())));
    }
}
