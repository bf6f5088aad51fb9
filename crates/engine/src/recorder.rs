//! The `recorder` thread: appends the raw stream (every frame with its times, outcome and
//! pose, every tracker sample, every settings change, the worker's merge boundaries) to a
//! session file without ever blocking acquisition.
//!
//! Policy: the pipeline hands records over with `try_send` on a bounded queue of
//! [`RECORD_QUEUE`] records (about 8 s of 256^2 frames at 30 frames/s); when the disk is
//! too slow and the queue is full, the record is dropped *from the recording only* and
//! counted (`dropped`, in the UI and JSON). A write error (disk full) stops writing, keeps
//! everything already written readable and is reported; the scan goes on. The recorder
//! closes an MCAP chunk every [`FLUSH_EVERY`] (so `kill -9` loses at most that much) and
//! asks the disk to store it every [`SYNC_EVERY`] (a power cut).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use acquire::Clock;
use crossbeam_channel::{bounded, Receiver, RecvTimeoutError, Sender, TrySendError};
use formats::session::{
    FrameMeta, RecorderStatus, SessionCompression, SessionWriter, SettingsRecord, TrackerRecord, UpdateBoundary,
};
use serde::Serialize;

use crate::header::SessionHeader;

/// Records the recorder can have waiting.
pub const RECORD_QUEUE: usize = 512;

/// Longest time a record waits in memory before its chunk is closed and written.
pub const FLUSH_EVERY: Duration = Duration::from_millis(250);

/// Longest time between asking the disk to store what was written.
pub const SYNC_EVERY: Duration = Duration::from_secs(1);

/// One record for the recorder.
pub(crate) enum Item {
    Frame(Box<FrameMeta>, Vec<u8>),
    Tracker(TrackerRecord),
    Settings(SettingsRecord),
    Update(UpdateBoundary),
}

/// The recorder's counters, shared with the pipeline.
#[derive(Debug, Default)]
pub(crate) struct Stats {
    written: AtomicU64,
    frames: AtomicU64,
    dropped: AtomicU64,
    bytes: AtomicU64,
    error: Mutex<Option<String>>,
}

/// What a recording has done so far.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RecordingStatus {
    /// The session file.
    pub path: PathBuf,
    /// Seconds since recording began.
    pub elapsed_secs: f64,
    /// Frames written.
    pub frames: u64,
    /// Records written (frames, tracker samples, changes, boundaries).
    pub written: u64,
    /// Records dropped from the recording (queue full: the disk is too slow).
    pub dropped: u64,
    /// Bytes in the file.
    pub bytes: u64,
    /// The write error that stopped recording, if any (what was written stays readable).
    pub error: Option<String>,
}

/// The pipeline's end of a recording: hands records over without waiting.
pub(crate) struct Tap {
    tx: Sender<Item>,
    stats: Arc<Stats>,
}

impl Tap {
    /// Offers a record; a full queue drops it from the recording and counts it.
    pub(crate) fn offer(&self, item: Item) {
        match self.tx.try_send(item) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                self.stats.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// A running recording: the recorder thread and its counters.
pub(crate) struct Recording {
    path: PathBuf,
    started: Instant,
    stats: Arc<Stats>,
    thread: Option<JoinHandle<()>>,
}

impl Recording {
    /// Creates the session file (refusing one that exists), writes `header` and starts
    /// the `recorder` thread; returns it with the tap the pipeline feeds.
    pub(crate) fn start(
        path: &Path,
        header: &SessionHeader,
        compression: SessionCompression,
        clock: Clock,
    ) -> Result<(Recording, Tap), RecordError> {
        let value = serde_json::to_value(header).map_err(|e| RecordError::Header(e.to_string()))?;
        let writer = SessionWriter::create(path, &value, compression)?;
        let stats = Arc::new(Stats::default());
        stats.bytes.store(writer.bytes_written(), Ordering::Relaxed);
        let (tx, rx) = bounded::<Item>(RECORD_QUEUE);
        let s = stats.clone();
        let thread = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || record_loop(writer, rx, &s, clock))
            .map_err(RecordError::Thread)?;
        let rec =
            Recording { path: path.to_path_buf(), started: Instant::now(), stats: stats.clone(), thread: Some(thread) };
        Ok((rec, Tap { tx, stats }))
    }

    /// The counters now.
    pub(crate) fn status(&self) -> RecordingStatus {
        let s = &self.stats;
        RecordingStatus {
            path: self.path.clone(),
            elapsed_secs: self.started.elapsed().as_secs_f64(),
            frames: s.frames.load(Ordering::Relaxed),
            written: s.written.load(Ordering::Relaxed),
            dropped: s.dropped.load(Ordering::Relaxed),
            bytes: s.bytes.load(Ordering::Relaxed),
            error: s.error.lock().unwrap_or_else(std::sync::PoisonError::into_inner).clone(),
        }
    }

    /// Waits for the recorder to write what it has and finish the file (the tap must be
    /// gone); returns the final counters.
    pub(crate) fn finish(mut self) -> RecordingStatus {
        if let Some(t) = self.thread.take() {
            if t.join().is_err() {
                self.set_error("the recorder thread died; what it wrote before is readable".into());
            }
        }
        self.status()
    }

    fn set_error(&self, e: String) {
        *self.stats.error.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = Some(e);
    }
}

/// Why a recording could not start.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be created or written.
    #[error(transparent)]
    File(#[from] formats::FormatError),
    /// The header could not be serialised.
    #[error("session header: {0}")]
    Header(String),
    /// The recorder thread could not be started.
    #[error("starting thread recorder: {0}")]
    Thread(std::io::Error),
    /// A recording is already under way.
    #[error("already recording to {0}")]
    Busy(PathBuf),
}

fn record_loop(mut writer: SessionWriter, rx: Receiver<Item>, stats: &Stats, clock: Clock) {
    let (mut last_flush, mut last_sync) = (Instant::now(), Instant::now());
    let mut failed = false;
    let mut reported_dropped = 0u64;
    let fail = |e: formats::FormatError, failed: &mut bool| {
        if !*failed {
            tracing::error!("recording stopped: {e}");
            *stats.error.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = Some(e.to_string());
        }
        *failed = true;
    };
    loop {
        let item = match rx.recv_timeout(FLUSH_EVERY / 4) {
            Ok(i) => Some(i),
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        if let Some(item) = item {
            if failed {
                stats.dropped.fetch_add(1, Ordering::Relaxed);
                continue;
            }
            let is_frame = matches!(item, Item::Frame(..));
            let r = match item {
                Item::Frame(meta, pixels) => writer.frame(&meta, &pixels),
                Item::Tracker(t) => writer.tracker(&t),
                Item::Settings(s) => writer.settings(&s),
                Item::Update(u) => writer.update(&u),
            };
            match r {
                Ok(()) => {
                    stats.written.fetch_add(1, Ordering::Relaxed);
                    if is_frame {
                        stats.frames.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Err(e) => fail(e, &mut failed),
            }
        }
        if !failed && last_flush.elapsed() >= FLUSH_EVERY {
            let dropped = stats.dropped.load(Ordering::Relaxed);
            let mut r = Ok(());
            if dropped != reported_dropped {
                reported_dropped = dropped;
                r = writer.status(&status_record(stats, clock.now_secs()));
            }
            r = r.and_then(|()| {
                if last_sync.elapsed() >= SYNC_EVERY {
                    last_sync = Instant::now();
                    writer.sync()
                } else {
                    writer.flush()
                }
            });
            if let Err(e) = r {
                fail(e, &mut failed);
            }
            last_flush = Instant::now();
        }
        stats.bytes.store(writer.bytes_written(), Ordering::Relaxed);
    }
    if !failed {
        let r = writer.status(&status_record(stats, clock.now_secs())).and_then(|()| writer.finish());
        match r {
            Ok(bytes) => stats.bytes.store(bytes, Ordering::Relaxed),
            Err(e) => fail(e, &mut failed),
        }
    }
}

fn status_record(stats: &Stats, time_secs: f64) -> RecorderStatus {
    RecorderStatus {
        time_secs,
        written: stats.written.load(Ordering::Relaxed),
        dropped: stats.dropped.load(Ordering::Relaxed),
        error: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::change::SettingsChange;
    use crate::header::{PipelineSettings, SourceInfo};
    use geom::{Grid, Mat4};
    use recon::ReconParams;

    /// A full queue (a disk too slow) drops the record from the recording, counts it, and
    /// never waits: the pipeline's thread goes on at once.
    #[test]
    fn a_full_queue_drops_and_counts_without_waiting() {
        // Nobody reads the queue: an offer that waited for room would wait forever, so the
        // offers run on their own thread and report when they are through.
        let (tx, _rx) = bounded::<Item>(2);
        let stats = Arc::new(Stats::default());
        let tap = Tap { tx, stats: stats.clone() };
        let (done_tx, done_rx) = bounded::<()>(1);
        let offers = std::thread::Builder::new()
            .name("test-offers".into())
            .spawn(move || {
                for k in 0..10 {
                    tap.offer(Item::Update(UpdateBoundary { time_secs: k as f64, frames: vec![k] }));
                }
                let _ = done_tx.send(());
            })
            .expect("thread");
        assert!(done_rx.recv_timeout(Duration::from_secs(180)).is_ok(), "an offer waited for room in the queue");
        offers.join().expect("offers");
        assert_eq!(stats.dropped.load(Ordering::Relaxed), 8);
    }

    /// A recording writes what it was offered and finishes a readable, complete file.
    #[test]
    fn a_recording_writes_what_it_is_offered() {
        let dir = std::env::temp_dir().join(format!("echo3d-recorder-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("r.mcap");
        let grid = Grid::new(geom::Vec3::ZERO, geom::Vec3::new(1.0, 1.0, 1.0), [4, 4, 4]).expect("grid");
        let header = SessionHeader {
            format_version: 0,
            source: SourceInfo::default(),
            created_unix_secs: 0.0,
            started_secs: 0.0,
            inserted_before: 0,
            settings: PipelineSettings {
                grid,
                recon: ReconParams::with_method(recon::Method::BACKWARD, 1),
                render: crate::session::default_render(&grid.bounds(), 8, 8),
                probe_from_image: Mat4::IDENTITY,
                reference_from_tracker: Mat4::IDENTITY,
                latency_secs: 0.0,
                pose_tolerance_secs: 0.05,
                gate_mm: 0.5,
                gate_deg: 0.5,
                geometry: Default::default(),
            },
        };
        let (rec, tap) = Recording::start(&path, &header, SessionCompression::None, Clock::new()).expect("start");
        for k in 0..5u64 {
            let meta = FrameMeta {
                number: k,
                acquired_secs: k as f64,
                received_secs: k as f64,
                width: 2,
                height: 2,
                outcome: formats::session::FrameOutcome::Accepted,
                reference_from_image: Some(Mat4::IDENTITY),
                transforms: vec![],
                image_ok: true,
                fields: vec![],
            };
            tap.offer(Item::Frame(Box::new(meta), vec![k as u8; 4]));
        }
        tap.offer(Item::Settings(SettingsRecord {
            after_frames: 5,
            time_secs: 5.0,
            change: serde_json::to_value(SettingsChange::Reset).expect("json"),
        }));
        drop(tap);
        let status = rec.finish();
        assert_eq!((status.frames, status.dropped, status.error.clone()), (5, 0, None), "{status:?}");
        let s = crate::session::open_session(&path).expect("read");
        assert!(s.session.recovery.complete);
        assert_eq!(s.header, SessionHeader { format_version: 1, ..header });
        assert_eq!(s.session.frames.len(), 5);
        assert_eq!(s.changes(), &[(5, SettingsChange::Reset)]);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
