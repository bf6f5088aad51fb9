//! The serial reader: a named thread that polls the arm's board at a fixed rate, parses
//! replies robustly (garbage, bad checksums, partial lines, out-of-order sequence numbers),
//! stamps each sample with host time (the midpoint of poll and reply), converts counts to
//! ProbeToTracker and sends it on. It reopens the port when the device disappears.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossbeam_channel::Sender;

use crate::arm::{sleep_unless, Clock};
use crate::calibration::ArmCalibration;
use crate::protocol::{parse_message, Command, LineSplitter, Message, ParseError};
use crate::sync::PoseSample;

/// Opens (or reopens) the port.
pub type PortOpener = Box<dyn FnMut() -> std::io::Result<Box<dyn serialport::SerialPort>> + Send>;

crate::counters::counters! {
    /// What the reader saw.
    ReaderCounters => ReaderStats {
        flags {
        }
        counts {
            /// Valid samples forwarded.
            good,
            /// Lines with a bad checksum.
            bad_checksum,
            /// Lines that were not frames or had bad fields (garbage).
            bad_lines,
            /// Samples with a sequence number at or before the last one (dropped).
            out_of_order,
            /// Sequence numbers skipped (samples the board sent that never arrived intact).
            missing,
            /// Polls with no reply in time.
            timeouts,
            /// Times the port was reopened after failing.
            reconnects,
            /// Error messages from the board.
            board_errors,
            /// Samples the consumer had no room for (never expected).
            overflow,
            /// Bytes read from the port.
            bytes,
            /// Lines framed (`$...*CS`), valid or not.
            lines,
        }
    }
}

/// Reader settings.
#[derive(Clone, Copy, Debug)]
pub struct ReaderConfig {
    /// Polls per second (up to about 800, the board's limit).
    pub rate_hz: f64,
    /// How long to wait for a reply.
    pub reply_timeout: Duration,
}

impl Default for ReaderConfig {
    fn default() -> Self {
        ReaderConfig { rate_hz: 200.0, reply_timeout: Duration::from_millis(20) }
    }
}

fn period_secs(rate_hz: f64) -> f64 {
    1.0 / rate_hz.clamp(1.0, 2000.0)
}

/// At most one message a second (the first at once).
#[derive(Default)]
struct RateLimit {
    last: Option<Instant>,
}

impl RateLimit {
    fn allow(&mut self) -> bool {
        let now = Instant::now();
        let ok = self.last.is_none_or(|t| now.duration_since(t) >= Duration::from_secs(1));
        if ok {
            self.last = Some(now);
        }
        ok
    }
}

/// Half a second without a reply and the line counts as lost (a pty whose other end went
/// away, or a hung board, may read as empty forever instead of failing).
const LOST_AFTER: Duration = Duration::from_millis(500);

/// The reader thread's state besides the port.
struct Reader {
    config: ReaderConfig,
    calibration: ArmCalibration,
    clock: Clock,
    out: Sender<PoseSample>,
    counters: Arc<ReaderCounters>,
    stop: Arc<AtomicBool>,
    last_seq: Option<u32>,
    board_errors_logged: RateLimit,
}

/// How one poll went.
struct Reply {
    /// The board answered it (a sample, or one with a bad checksum).
    got: bool,
    /// The port failed or reached its end.
    failed: bool,
}

/// Starts the reader thread (`arm-reader`).
pub fn spawn_reader(
    open: PortOpener,
    config: ReaderConfig,
    calibration: ArmCalibration,
    clock: Clock,
    out: Sender<PoseSample>,
    counters: Arc<ReaderCounters>,
    stop: Arc<AtomicBool>,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    let reader = Reader {
        config,
        calibration,
        clock,
        out,
        counters,
        stop,
        last_seq: None,
        board_errors_logged: RateLimit::default(),
    };
    std::thread::Builder::new().name("arm-reader".into()).spawn(move || reader.run(open))
}

impl Reader {
    /// Polls at the configured rate until stopped, reconnecting a port that fails or stops
    /// answering: reopen attempts back off from 20 ms to at most 500 ms, so a port that
    /// comes back is found within about half a second; each state change is logged once.
    fn run(mut self, mut open: PortOpener) {
        let period = Duration::from_secs_f64(period_secs(self.config.rate_hz));
        let mut port: Option<Box<dyn serialport::SerialPort>> = None;
        let mut was_connected = false;
        let mut backoff = Duration::from_millis(20);
        let mut said_unavailable = false;
        let mut last_reply = Instant::now();
        let mut lost_logged = RateLimit::default();
        let mut split = LineSplitter::default();
        let mut next = Instant::now();
        while !self.stop.load(Ordering::Relaxed) {
            if port.is_none() {
                match open() {
                    Ok(mut p) => {
                        let _ = p.set_timeout(Duration::from_millis(2));
                        if was_connected {
                            self.counters.reconnects.fetch_add(1, Ordering::Relaxed);
                            tracing::info!("arm port reconnected");
                        } else {
                            tracing::info!("arm port connected");
                        }
                        was_connected = true;
                        said_unavailable = false;
                        backoff = Duration::from_millis(20);
                        last_reply = Instant::now();
                        split = LineSplitter::default();
                        port = Some(p);
                    }
                    Err(e) => {
                        if !said_unavailable {
                            tracing::warn!("arm port not available ({e}); retrying");
                            said_unavailable = true;
                        }
                        sleep_unless(&self.stop, backoff);
                        backoff = (backoff * 2).min(Duration::from_millis(500));
                        continue;
                    }
                }
            }
            let Some(p) = port.as_mut() else { continue };
            let mut reply = self.poll(p.as_mut(), &mut split);
            if reply.got {
                last_reply = Instant::now();
            } else if !reply.failed {
                self.counters.timeouts.fetch_add(1, Ordering::Relaxed);
                reply.failed = last_reply.elapsed() >= LOST_AFTER;
            }
            if reply.failed {
                if lost_logged.allow() {
                    tracing::warn!("arm port lost; reconnecting");
                }
                port = None;
                continue;
            }
            next += period;
            let now = Instant::now();
            if next > now {
                sleep_unless(&self.stop, next - now);
            } else {
                next = now;
            }
        }
    }

    /// Sends one poll and reads until its reply or the reply timeout.
    fn poll(&mut self, p: &mut dyn serialport::SerialPort, split: &mut LineSplitter) -> Reply {
        let mut buf = [0u8; 512];
        let t_poll = self.clock.now_secs();
        if p.write_all(Command::Poll.encode().as_bytes()).is_err() {
            return Reply { got: false, failed: true };
        }
        let deadline = Instant::now() + self.config.reply_timeout;
        let mut got = false;
        while !got && Instant::now() < deadline {
            match p.read(&mut buf) {
                // End of file: the other end has gone.
                Ok(0) => return Reply { got, failed: true },
                Ok(n) => {
                    let t_reply = self.clock.now_secs();
                    self.counters.bytes.fetch_add(n as u64, Ordering::Relaxed);
                    let mut msgs = Vec::new();
                    split.feed(&buf[..n], |line| msgs.push(parse_message(line)));
                    self.counters.lines.fetch_add(msgs.len() as u64, Ordering::Relaxed);
                    for m in msgs {
                        got |= self.take(m, 0.5 * (t_poll + t_reply));
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(e) => {
                    tracing::debug!("arm port read failed: {e}");
                    return Reply { got, failed: true };
                }
            }
        }
        Reply { got, failed: false }
    }

    /// One message of a reply, counted (a sample is posed at `time_secs` and handed on);
    /// true when it answers the poll.
    fn take(&mut self, m: Result<Message, ParseError>, time_secs: f64) -> bool {
        let c = &self.counters;
        match m {
            Ok(Message::Sample { seq, counts, .. }) => {
                if let Some(l) = self.last_seq {
                    let d = seq.wrapping_sub(l);
                    if d == 0 || d > u32::MAX / 2 {
                        c.out_of_order.fetch_add(1, Ordering::Relaxed);
                        return true;
                    }
                    c.missing.fetch_add(u64::from(d - 1), Ordering::Relaxed);
                }
                self.last_seq = Some(seq);
                let sample = PoseSample {
                    time_secs,
                    tracker_from_probe: self.calibration.tracker_from_probe(counts),
                    raw_counts: Some(counts),
                };
                if self.out.try_send(sample).is_ok() {
                    c.good.fetch_add(1, Ordering::Relaxed);
                } else {
                    c.overflow.fetch_add(1, Ordering::Relaxed);
                }
                true
            }
            Ok(Message::Error { code, text }) => {
                let n = c.board_errors.fetch_add(1, Ordering::Relaxed) + 1;
                if self.board_errors_logged.allow() {
                    tracing::warn!("arm board error {code}: {text} ({n} so far)");
                }
                false
            }
            Ok(Message::Ident { .. }) => false,
            Err(ParseError::Checksum { .. }) => {
                c.bad_checksum.fetch_add(1, Ordering::Relaxed);
                true
            }
            Err(_) => {
                c.bad_lines.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Board error lines (`$E`) used to flood the log (479 lines in 10 s): one a second now.
    #[test]
    fn warnings_are_rate_limited_to_one_a_second() {
        let mut r = RateLimit::default();
        assert!(r.allow(), "the first passes");
        assert!((0..1000).all(|_| !r.allow()), "the rest of the second is quiet");
        r.last = Instant::now().checked_sub(Duration::from_millis(1100));
        assert!(r.allow(), "a second later one more passes");
    }
}
