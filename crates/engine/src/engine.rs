//! The running pipeline: starts the named threads (`worker`, `frame-source`, `sync`) on
//! bounded channels, hands commands to the worker and the latest output to the UI.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use acquire::{Clock, Frame};
use crossbeam_channel::{bounded, SendTimeoutError, Sender, TrySendError};
use formats::session::SessionCompression;

use crate::change::SettingsChange;
use crate::header::{PipelineSettings, SessionHeader};
use crate::recorder::{RecordError, Recording, RecordingStatus};
use crate::shared::{lock, Queued, Shared};
use crate::sync::sync_loop;
use crate::types::{Command, EngineConfig, EngineError, Output, SendError, Sources, WorkerResult, COMMAND_QUEUE};
use crate::worker::worker_loop;

/// Why [`Engine::wait`] returned.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WaitEnd {
    /// The frames asked for were inserted.
    Frames,
    /// The time limit passed.
    Seconds,
    /// The source ended and every frame it delivered was counted.
    SourceEnded,
    /// The worker ended before any of these (a pipeline thread died: [`Engine::stop`]
    /// names it).
    WorkerEnded,
}

impl WaitEnd {
    /// The name `acquire --json` reports (`frames`, `seconds`, `source_ended`,
    /// `worker_ended`).
    pub fn name(self) -> &'static str {
        match self {
            WaitEnd::Frames => "frames",
            WaitEnd::Seconds => "seconds",
            WaitEnd::SourceEnded => "source_ended",
            WaitEnd::WorkerEnded => "worker_ended",
        }
    }
}

/// The running pipeline.
pub struct Engine {
    stop: Arc<AtomicBool>,
    commands: Sender<Command>,
    output: Arc<Mutex<Output>>,
    threads: Vec<(&'static str, JoinHandle<()>)>,
    worker: Option<JoinHandle<WorkerResult>>,
    pub(crate) shared: Arc<Shared>,
    config: EngineConfig,
    clock: Clock,
    recording: Mutex<Option<Recording>>,
}

fn spawn(name: &'static str, f: impl FnOnce() + Send + 'static) -> Result<(&'static str, JoinHandle<()>), EngineError> {
    let t = std::thread::Builder::new()
        .name(name.into())
        .spawn(f)
        .map_err(|source| EngineError::Thread { name, source })?;
    Ok((name, t))
}

/// Sets its flag when dropped (also while a panic unwinds).
struct Finished<'a>(&'a AtomicBool);

impl Drop for Finished<'_> {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// A panic's message.
fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "(no message)".into())
}

impl Engine {
    /// Starts the threads. `on_update` is called after every new image (the UI's
    /// `request_repaint`).
    pub fn start(
        config: EngineConfig,
        sources: Sources,
        clock: Clock,
        on_update: Box<dyn Fn() + Send>,
    ) -> Result<Engine, EngineError> {
        let stop = Arc::new(AtomicBool::new(false));
        let shared = Arc::new(Shared::default());
        let (raw_tx, raw_rx) = bounded::<Frame>(64);
        let (work_tx, work_rx) = bounded::<Queued>(256);
        let (cmd_tx, cmd_rx) = bounded::<Command>(COMMAND_QUEUE);
        let output = Arc::new(Mutex::new(Output::default()));
        let mut threads = Vec::new();

        // The worker first renders the empty volume; sources start once it is ready, so
        // the first frames do not queue behind the initial full render.
        let (ready_tx, ready_rx) = bounded::<()>(1);
        let (s, out) = (stop.clone(), output.clone());
        let recon = recon::Reconstructor::<u8>::new(config.settings.grid, config.settings.recon)?;
        let sh = shared.clone();
        let worker_cfg = config.clone();
        let engine_cfg = config.clone();
        let worker = std::thread::Builder::new()
            .name("worker".into())
            .spawn(move || worker_loop(worker_cfg, recon, work_rx, cmd_rx, out, &s, &sh, clock, on_update, ready_tx))
            .map_err(|source| EngineError::Thread { name: "worker", source })?;
        let _ = ready_rx.recv_timeout(Duration::from_secs(60));
        let mut engine = Engine {
            stop: stop.clone(),
            commands: cmd_tx,
            output,
            threads: Vec::new(),
            worker: Some(worker),
            shared: shared.clone(),
            config: engine_cfg,
            clock,
            recording: Mutex::new(None),
        };
        // Recording starts before the first frame, so the session holds the whole volume.
        if let Some((path, compression)) = &config.record {
            engine.start_recording(path, *compression)?;
        }

        let (s, sh) = (stop.clone(), shared.clone());
        let mut frames = sources.frames;
        threads.push(spawn("frame-source", move || {
            // Set even when the source panics, so nobody waits for frames that never come.
            let _finished = Finished(&sh.source_finished);
            let waits = frames.can_wait();
            while let Some(f) = frames.next_frame(&s) {
                sh.acquired.fetch_add(1, Ordering::Relaxed);
                if !waits {
                    if raw_tx.try_send(f).is_err() {
                        sh.overflow.fetch_add(1, Ordering::Relaxed);
                    }
                    continue;
                }
                // A recorded source waits for room (until the engine stops).
                let mut f = f;
                loop {
                    match raw_tx.send_timeout(f, Duration::from_millis(50)) {
                        Ok(()) => break,
                        Err(SendTimeoutError::Timeout(back)) if !s.load(Ordering::Relaxed) => f = back,
                        Err(_) => {
                            sh.overflow.fetch_add(1, Ordering::Relaxed);
                            break;
                        }
                    }
                }
            }
        })?);

        let (s, sh) = (stop.clone(), shared.clone());
        let poses = sources.poses;
        threads.push(spawn("sync", move || sync_loop(clock, config, raw_rx, poses, work_tx, &s, &sh))?);
        engine.threads = threads;
        Ok(engine)
    }

    /// Starts recording the session to `path` (a new file): the header holds the settings
    /// in effect now; from now on every frame, tracker sample, settings change and merge
    /// boundary is appended by the `recorder` thread, which never blocks the pipeline.
    pub fn start_recording(&self, path: &Path, compression: SessionCompression) -> Result<(), RecordError> {
        let mut slot = self.recording.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some(r) = slot.as_ref() {
            return Err(RecordError::Busy(r.status().path));
        }
        let o = self.output();
        let c = &self.config;
        let header = SessionHeader {
            format_version: 0,
            source: c.source.clone(),
            created_unix_secs: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
            started_secs: self.clock.now_secs(),
            inserted_before: o.metrics.inserted,
            settings: PipelineSettings {
                grid: o.grid.unwrap_or(c.settings.grid),
                recon: o.recon.unwrap_or(c.settings.recon),
                render: o.settings.unwrap_or_else(|| c.settings.render.clone()),
                probe_from_image: c.settings.probe_from_image,
                reference_from_tracker: c.settings.reference_from_tracker,
                latency_secs: c.settings.latency_secs,
                pose_tolerance_secs: c.settings.pose_tolerance_secs,
                gate_mm: c.settings.gate_mm,
                gate_deg: c.settings.gate_deg,
                geometry: o.geometry.clone(),
            },
        };
        let (recording, tap) = Recording::start(path, &header, compression, self.clock)?;
        *self.shared.recorder.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = Some(tap);
        *slot = Some(recording);
        tracing::info!("recording to {}", path.display());
        Ok(())
    }

    /// Stops the recording under way (its file is finished and synced) and returns its
    /// final counters; `None` when none runs.
    pub fn stop_recording(&self) -> Option<RecordingStatus> {
        let recording = self.recording.lock().unwrap_or_else(std::sync::PoisonError::into_inner).take()?;
        // Dropping the tap disconnects the queue: the recorder writes what waits and ends.
        self.shared.recorder.lock().unwrap_or_else(std::sync::PoisonError::into_inner).take();
        Some(recording.finish())
    }

    /// [`stop_recording`](Self::stop_recording) without waiting: the file is finished on
    /// a `recording-finish` thread, whose final counters arrive on the channel (the UI
    /// thread never waits on the disk).
    pub fn stop_recording_in_background(&self) -> Option<crossbeam_channel::Receiver<RecordingStatus>> {
        let recording = self.recording.lock().unwrap_or_else(std::sync::PoisonError::into_inner).take()?;
        self.shared.recorder.lock().unwrap_or_else(std::sync::PoisonError::into_inner).take();
        let (tx, rx) = bounded(1);
        let spawned = std::thread::Builder::new().name("recording-finish".into()).spawn(move || {
            let _ = tx.send(recording.finish());
        });
        if let Err(e) = spawned {
            tracing::error!("starting thread recording-finish: {e}");
        }
        Some(rx)
    }

    /// The recording under way, if any: elapsed time, frames, bytes, drops, error.
    pub fn recording(&self) -> Option<RecordingStatus> {
        self.recording.lock().unwrap_or_else(std::sync::PoisonError::into_inner).as_ref().map(Recording::status)
    }

    /// Queues a command for the worker without waiting: when [`COMMAND_QUEUE`] commands
    /// already wait (the worker is in a long full render) the command is refused with
    /// [`SendError::Busy`], so the UI thread never blocks on the worker.
    pub fn send(&self, c: impl Into<Command>) -> Result<(), SendError> {
        let c = c.into();
        if matches!(c, Command::Change(SettingsChange::Render(_))) {
            // Before the send: a worker that clears the flag after this still finds the
            // command waiting and renders it next.
            self.shared.cancel.store(true, Ordering::Relaxed);
        }
        self.commands.try_send(c).map_err(|e| match e {
            TrySendError::Full(_) => SendError::Busy(self.commands.len()),
            TrySendError::Disconnected(_) => SendError::Stopped,
        })
    }

    /// The calibration frames are posed with now: the last `SettingsChange::Calibration`
    /// the worker took, else the config's (Image -> Probe, latency s).
    pub fn calibration(&self) -> (geom::Mat4, f64) {
        self.shared
            .calibration_since(0)
            .map_or((self.config.settings.probe_from_image, self.config.settings.latency_secs), |(_, c)| c)
    }

    /// The latest image and metrics. Were the worker to panic while publishing, the last
    /// output it published whole is still returned (the lock is taken back), not a
    /// blank one.
    pub fn output(&self) -> Output {
        lock(&self.output).clone()
    }

    /// The latest output if its version is newer than `version` (no copy otherwise: the
    /// UI calls this every frame).
    pub fn output_if_newer(&self, version: u64) -> Option<Output> {
        let o = lock(&self.output);
        (o.version != version).then(|| o.clone())
    }

    /// [`output_if_newer`](Self::output_if_newer) for the one consumer that uploads what
    /// changed (the UI): the output's `changed` rect then counts from this call on.
    pub fn take_output_if_newer(&self, version: u64) -> Option<Output> {
        let mut o = lock(&self.output);
        let out = (o.version != version).then(|| o.clone());
        if out.is_some() {
            o.changed = Some([0; 4]);
        }
        out
    }

    /// Waits until `frames` frames were inserted, `seconds` passed, or the source ended
    /// and every frame it delivered was counted (whichever comes first; with neither
    /// limit, 10 s at most), or the worker ended before that (a thread died, and no more
    /// frames will be counted), and says which it was.
    pub fn wait(&self, frames: Option<u64>, seconds: Option<f64>) -> WaitEnd {
        let t0 = std::time::Instant::now();
        let limit_secs = match (frames, seconds) {
            (None, None) => Some(10.0),
            (_, s) => s,
        };
        loop {
            std::thread::sleep(Duration::from_millis(20));
            // Read before the metrics: a worker that ended has published its last.
            let worker_ended = self.worker.as_ref().is_none_or(JoinHandle::is_finished);
            let m = self.output().metrics;
            if frames.is_some_and(|n| m.inserted >= n) {
                return WaitEnd::Frames;
            }
            if self.source_finished() && m.inserted + m.rejected + m.gated + m.overflow >= self.acquired() {
                return WaitEnd::SourceEnded;
            }
            if limit_secs.is_some_and(|s| t0.elapsed().as_secs_f64() >= s) {
                return WaitEnd::Seconds;
            }
            if worker_ended {
                return WaitEnd::WorkerEnded;
            }
        }
    }

    /// The output's shared slot (tests poison it).
    #[cfg(test)]
    pub(crate) fn output_handle(&self) -> Arc<Mutex<Output>> {
        self.output.clone()
    }

    /// Frames acquired so far (cheap; no lock).
    pub fn acquired(&self) -> u64 {
        self.shared.acquired.load(Ordering::Relaxed)
    }

    /// How far the full render under way is (0..1), `None` while it shades; meaningful
    /// while the output says `rendering`.
    pub fn render_progress(&self) -> Option<f64> {
        self.shared.progress.fraction()
    }

    /// True once the frame source has ended (a replay reached its last frame).
    pub fn source_finished(&self) -> bool {
        self.shared.source_finished.load(Ordering::Relaxed)
    }

    /// Stops every thread (the worker first finishes every accepted frame) and returns
    /// the final output and what the worker leaves.
    /// A thread that died (panicked) is an error naming it and its panic message.
    pub fn stop(self) -> (Output, Result<WorkerResult, EngineError>) {
        let (o, r, _) = self.stop_all();
        (o, r)
    }

    /// [`stop`](Self::stop), and the recording's final counters when one ran (it is
    /// finished after the threads, so it holds every frame they handled).
    pub fn stop_all(mut self) -> (Output, Result<WorkerResult, EngineError>, Option<RecordingStatus>) {
        self.stop.store(true, Ordering::Relaxed);
        self.finish_threads()
    }

    /// Joins every thread, then finishes the recording (it has every record by then).
    fn finish_threads(&mut self) -> (Output, Result<WorkerResult, EngineError>, Option<RecordingStatus>) {
        let mut died = None;
        for (name, t) in self.threads.drain(..) {
            if let Err(p) = t.join() {
                let message = panic_message(p.as_ref());
                tracing::error!("thread {name} died: {message}");
                died.get_or_insert(EngineError::Died { name, message });
            }
        }
        let worker = match self.worker.take().map(JoinHandle::join) {
            Some(Ok(r)) => Ok(r),
            Some(Err(p)) => Err(EngineError::Died { name: "worker", message: panic_message(p.as_ref()) }),
            None => Err(EngineError::Died { name: "worker", message: "already stopped".into() }),
        };
        let recording = self.stop_recording();
        if let Some(r) = &recording {
            tracing::info!("recorded {} frames ({} bytes) to {}", r.frames, r.bytes, r.path.display());
        }
        let result = match died {
            Some(e) => Err(e),
            None => worker,
        };
        (self.output(), result, recording)
    }
}

impl Drop for Engine {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        // A full render or a cache made ahead of need stops at its next check instead of
        // finishing first, and is not redone (nothing it would publish is read any more).
        self.shared.abandoned.store(true, Ordering::SeqCst);
        self.shared.cancel.store(true, Ordering::SeqCst);
        for (_, t) in self.threads.drain(..) {
            let _ = t.join();
        }
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
        let _ = self.stop_recording();
    }
}
