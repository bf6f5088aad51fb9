//! The serial reader: a named thread that polls the arm's board at a fixed rate, parses
//! replies robustly (garbage, bad checksums, partial lines, out-of-order sequence numbers),
//! stamps each sample with host time (the midpoint of poll and reply), converts counts to
//! ProbeToTracker and sends it on. It reopens the port when the device disappears.

use std::io::{Read, Write};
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

/// Starts the reader thread (`arm-reader`).
pub fn spawn_reader(
    mut open: PortOpener,
    config: ReaderConfig,
    calibration: ArmCalibration,
    clock: Clock,
    out: Sender<PoseSample>,
    counters: Arc<ReaderCounters>,
    stop: Arc<AtomicBool>,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new().name("arm-reader".into()).spawn(move || {
        let period = Duration::from_secs_f64(period_secs(config.rate_hz));
        let mut port: Option<Box<dyn serialport::SerialPort>> = None;
        let mut was_connected = false;
        // Reopen attempts back off from 20 ms to at most 500 ms, so a port that comes back
        // is found within about half a second; each state change is logged once.
        let mut backoff = Duration::from_millis(20);
        let mut said_unavailable = false;
        // Half a second without a reply and the line counts as lost (a pty whose other end
        // went away, or a hung board, may read as empty forever instead of failing).
        let mut last_reply = Instant::now();
        const LOST_AFTER: Duration = Duration::from_millis(500);
        let mut board_errors_logged = RateLimit::default();
        let mut lost_logged = RateLimit::default();
        let mut last_seq: Option<u32> = None;
        let mut split = LineSplitter::default();
        let mut next = Instant::now();
        let mut buf = [0u8; 512];
        while !stop.load(Ordering::Relaxed) {
            if port.is_none() {
                match open() {
                    Ok(mut p) => {
                        let _ = p.set_timeout(Duration::from_millis(2));
                        if was_connected {
                            counters.reconnects.fetch_add(1, Ordering::Relaxed);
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
                        sleep_unless(&stop, backoff);
                        backoff = (backoff * 2).min(Duration::from_millis(500));
                        continue;
                    }
                }
            }
            let Some(p) = port.as_mut() else { continue };
            let t_poll = clock.now_secs();
            if p.write_all(Command::Poll.encode().as_bytes()).is_err() {
                port = None;
                continue;
            }
            let deadline = Instant::now() + config.reply_timeout;
            let mut got = false;
            let mut failed = false;
            while !got && Instant::now() < deadline {
                match p.read(&mut buf) {
                    // End of file: the other end has gone.
                    Ok(0) => {
                        failed = true;
                        break;
                    }
                    Ok(n) => {
                        let t_reply = clock.now_secs();
                        counters.bytes.fetch_add(n as u64, Ordering::Relaxed);
                        let mut msgs = Vec::new();
                        split.feed(&buf[..n], |line| msgs.push(parse_message(line)));
                        counters.lines.fetch_add(msgs.len() as u64, Ordering::Relaxed);
                        for m in msgs {
                            match m {
                                Ok(Message::Sample { seq, counts, .. }) => {
                                    got = true;
                                    if let Some(l) = last_seq {
                                        let d = seq.wrapping_sub(l);
                                        if d == 0 || d > u32::MAX / 2 {
                                            counters.out_of_order.fetch_add(1, Ordering::Relaxed);
                                            continue;
                                        }
                                        counters.missing.fetch_add(u64::from(d - 1), Ordering::Relaxed);
                                    }
                                    last_seq = Some(seq);
                                    let sample = PoseSample {
                                        time_secs: 0.5 * (t_poll + t_reply),
                                        tracker_from_probe: calibration.tracker_from_probe(counts),
                                        raw_counts: Some(counts),
                                    };
                                    if out.try_send(sample).is_ok() {
                                        counters.good.fetch_add(1, Ordering::Relaxed);
                                    } else {
                                        counters.overflow.fetch_add(1, Ordering::Relaxed);
                                    }
                                }
                                Ok(Message::Error { code, text }) => {
                                    let n = counters.board_errors.fetch_add(1, Ordering::Relaxed) + 1;
                                    if board_errors_logged.allow() {
                                        tracing::warn!("arm board error {code}: {text} ({n} so far)");
                                    }
                                }
                                Ok(Message::Ident { .. }) => {}
                                Err(ParseError::Checksum { .. }) => {
                                    got = true;
                                    counters.bad_checksum.fetch_add(1, Ordering::Relaxed);
                                }
                                Err(_) => {
                                    counters.bad_lines.fetch_add(1, Ordering::Relaxed);
                                }
                            }
                        }
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                    Err(e) => {
                        tracing::debug!("arm port read failed: {e}");
                        failed = true;
                        break;
                    }
                }
            }
            if got {
                last_reply = Instant::now();
            } else if !failed {
                counters.timeouts.fetch_add(1, Ordering::Relaxed);
                failed = last_reply.elapsed() >= LOST_AFTER;
            }
            if failed {
                if lost_logged.allow() {
                    tracing::warn!("arm port lost; reconnecting");
                }
                port = None;
                continue;
            }
            next += period;
            let now = Instant::now();
            if next > now {
                sleep_unless(&stop, next - now);
            } else {
                next = now;
            }
        }
    })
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
