//! Threads, channels and the worker loop.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use acquire::{Clock, FrameSource, MotionGate, PoseBuffer, PoseSample, RawFrame};
use crossbeam_channel::{bounded, Receiver, RecvTimeoutError, SendTimeoutError, Sender};
use geom::Mat4;
use recon::{Grid, ReconParams, Reconstructor};
use render::{RenderSettings, StageTimings};

use crate::worker::worker_loop;

/// Why the engine could not start.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// The reconstruction grid or parameters are bad.
    #[error(transparent)]
    Recon(#[from] recon::ReconError),
    /// A thread could not be started.
    #[error("starting thread {name}: {source}")]
    Thread {
        /// Thread name.
        name: &'static str,
        /// Cause.
        source: std::io::Error,
    },
}

/// Engine settings.
#[derive(Clone, Debug)]
pub struct EngineConfig {
    /// Reconstruction grid (reference frame).
    pub grid: Grid,
    /// Reconstruction method and policy.
    pub recon: ReconParams,
    /// Renderer.
    pub render: RenderSettings,
    /// ImageToProbe (pixels to probe mm), for tracked sources.
    pub probe_from_image: Mat4,
    /// ReferenceFromTracker (identity when the reference is the tracker).
    pub reference_from_tracker: Mat4,
    /// Frame timestamps lag the tracker's by this much, seconds.
    pub latency_secs: f64,
    /// Largest gap between two tracker samples a frame's pose is interpolated across.
    pub pose_tolerance_secs: f64,
    /// Motion gate: accept a frame only after moving this far, mm ...
    pub gate_mm: f64,
    /// ... or turning this much, degrees.
    pub gate_deg: f64,
    /// Test hook: extra time the worker spends per update (a deliberately slow worker).
    pub worker_delay: Duration,
}

/// Commands to the worker.
#[derive(Clone, Debug)]
pub enum Command {
    /// New render settings (view, TF, shading, mode, clipping, cache): full render.
    Render(Box<RenderSettings>),
    /// New reconstruction settings: the volume is cleared.
    Recon(Box<ReconParams>),
    /// A new grid (another spacing or extent), same settings: the volume is cleared.
    Regrid(Box<Grid>),
    /// Stop or resume inserting frames (they are still counted, and dropped as paused).
    Pause(bool),
    /// Clear the volume.
    Reset,
    /// Compute the undersampling overlay (and keep it up to date) or stop doing so.
    Overlay(bool),
    /// Send a copy of the volume (for export) on this channel.
    Snapshot(Sender<VolumeSnapshot>),
}

/// A copy of the volume as it is now.
#[derive(Clone, Debug)]
pub struct VolumeSnapshot {
    /// The grid.
    pub grid: Grid,
    /// Voxel values, x fastest.
    pub values: Vec<u8>,
    /// How it was reconstructed.
    pub params: ReconParams,
    /// Frames inserted into it.
    pub inserted: u64,
}

/// The frame most recently inserted into the volume, with its pose.
#[derive(Clone, Debug, PartialEq)]
pub struct LiveFrame {
    /// Frame number from the source.
    pub number: u32,
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// 8-bit B-mode pixels, row 0 first.
    pub pixels: Vec<u8>,
    /// Image pixels (x, y, 0, 1) to reference mm.
    pub reference_from_image: Mat4,
}

impl LiveFrame {
    /// The frame's four corners (pixel-centre extremes) in reference mm: top-left,
    /// top-right, bottom-right, bottom-left.
    pub fn corners_mm(&self) -> [geom::Vec3; 4] {
        let (w, h) = ((self.width.max(1) - 1) as f64, (self.height.max(1) - 1) as f64);
        [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)]
            .map(|(x, y)| self.reference_from_image.transform_point(geom::Vec3::new(x, y, 0.0)))
    }
}

/// Where the volume is undersampled, seen from the camera: per pixel of a half-resolution
/// image, the fraction of the ray's samples inside the grid that fall on voxels no frame
/// reached (or, for the kernel method, reached only by kernel tails).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Overlay {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Undersampled fraction per pixel, 0..255 (0 also where the ray misses the grid).
    pub fraction: Vec<u8>,
}

/// Counters and latencies.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Metrics {
    /// Frames the source delivered.
    pub acquired: u64,
    /// Frames that passed the motion gate.
    pub accepted: u64,
    /// Frames the gate held back (not moved enough).
    pub gated: u64,
    /// Frames with no pose (tracker gap) or a bad pose.
    pub rejected: u64,
    /// Frames inserted into the volume.
    pub inserted: u64,
    /// Frames merged into another frame's update (the worker was behind).
    pub merged: u64,
    /// Updates rendered.
    pub updates: u64,
    /// Frames lost to a full source queue (should stay 0).
    pub overflow: u64,
    /// Tracker samples received.
    pub pose_samples: u64,
    /// Arrival at the engine -> image ready, for the most recent frames (up to 256), ms.
    pub recent_latency_ms: VecDeque<f64>,
    /// Stage timings of the last update.
    pub last: StageTimings,
    /// Reconstruction time of the last update, ms.
    pub last_recon_ms: f64,
    /// Time of the last full render, ms.
    pub full_render_ms: f64,
    /// Fraction of voxels reached.
    pub coverage: f64,
    /// Time of the last refresh of coverage, histogram and (when on) overlay, ms (done
    /// every 8 updates and after every full render).
    pub refresh_ms: f64,
}

/// One update of the worker, for logs and benchmarks.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct UpdateRecord {
    /// Frame numbers inserted in this update (more than one when merged).
    pub frames: Vec<u32>,
    /// Reconstruction of all of them, ms.
    pub recon_ms: f64,
    /// Render stages.
    pub stages: StageTimings,
    /// Whole update, ms.
    pub total_ms: f64,
    /// Arrival at the engine -> image ready, per frame, ms.
    pub latency_ms: Vec<f64>,
}

/// What the worker leaves when it stops.
pub struct WorkerResult {
    /// The volume.
    pub recon: Reconstructor<u8>,
    /// Every update (capped at 100 000).
    pub records: Vec<UpdateRecord>,
}

/// What the UI reads.
#[derive(Clone, Debug, Default)]
pub struct Output {
    /// RGBA8, row 0 at the top.
    pub image: Vec<u8>,
    /// Image size.
    pub width: usize,
    /// Image size.
    pub height: usize,
    /// Metrics at this image.
    pub metrics: Metrics,
    /// The render settings this image was made with.
    pub settings: Option<RenderSettings>,
    /// The reconstruction settings in effect.
    pub recon: Option<ReconParams>,
    /// The reconstruction grid in effect.
    pub grid: Option<Grid>,
    /// The frame last inserted, with its pose.
    pub frame: Option<Arc<LiveFrame>>,
    /// Histogram (256 bins) of the values of the voxels some frame reached; refreshed with
    /// the coverage.
    pub histogram: Arc<Vec<u64>>,
    /// The undersampling overlay, while asked for.
    pub overlay: Option<Arc<Overlay>>,
    /// True while the worker is doing a full render for new settings (this image is the
    /// previous one).
    pub rendering: bool,
    /// Frames inserted while paused are dropped; true while paused.
    pub paused: bool,
    /// The last command the worker could not carry out, and why.
    pub error: Option<String>,
    /// Increases with every new image.
    pub version: u64,
}

/// Where frames and poses come from.
pub struct Sources {
    /// Frames.
    pub frames: Box<dyn FrameSource>,
    /// Tracker samples (from the arm reader), unless frames carry their own poses.
    pub poses: Option<Receiver<PoseSample>>,
}

/// A frame ready for the worker.
pub(crate) struct TrackedFrame {
    pub(crate) number: u32,
    /// When the frame reached the engine (latency is measured from here).
    pub(crate) arrived_secs: f64,
    pub(crate) width: usize,
    pub(crate) height: usize,
    pub(crate) pixels: Vec<u8>,
    pub(crate) reference_from_image: Mat4,
}

#[derive(Default)]
pub(crate) struct Shared {
    /// The worker's full renders report here.
    pub(crate) progress: Arc<render::Progress>,
    source_finished: AtomicBool,
    acquired: AtomicU64,
    overflow: AtomicU64,
    accepted: AtomicU64,
    gated: AtomicU64,
    rejected: AtomicU64,
    pose_samples: AtomicU64,
}

impl Shared {
    /// Copies the acquisition-side counters into `m` (`bad_pose`: frames the
    /// reconstruction refused, counted as rejected too).
    pub(crate) fn fill(&self, m: &mut Metrics, bad_pose: u64) {
        m.acquired = self.acquired.load(Ordering::Relaxed);
        m.accepted = self.accepted.load(Ordering::Relaxed);
        m.gated = self.gated.load(Ordering::Relaxed);
        m.rejected = self.rejected.load(Ordering::Relaxed) + bad_pose;
        m.overflow = self.overflow.load(Ordering::Relaxed);
        m.pose_samples = self.pose_samples.load(Ordering::Relaxed);
    }
}

/// The running pipeline.
pub struct Engine {
    stop: Arc<AtomicBool>,
    commands: Sender<Command>,
    output: Arc<Mutex<Output>>,
    threads: Vec<JoinHandle<()>>,
    worker: Option<JoinHandle<WorkerResult>>,
    shared: Arc<Shared>,
}

fn spawn(name: &'static str, f: impl FnOnce() + Send + 'static) -> Result<JoinHandle<()>, EngineError> {
    std::thread::Builder::new().name(name.into()).spawn(f).map_err(|source| EngineError::Thread { name, source })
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
        let (raw_tx, raw_rx) = bounded::<RawFrame>(64);
        let (work_tx, work_rx) = bounded::<TrackedFrame>(256);
        let (cmd_tx, cmd_rx) = bounded::<Command>(64);
        let output = Arc::new(Mutex::new(Output::default()));
        let mut threads = Vec::new();

        // The worker first renders the empty volume; sources start once it is ready, so
        // the first frames do not queue behind the initial full render.
        let (ready_tx, ready_rx) = bounded::<()>(1);
        let (s, out) = (stop.clone(), output.clone());
        let recon = Reconstructor::<u8>::new(config.grid, config.recon)?;
        let sh = shared.clone();
        let worker_cfg = config.clone();
        let worker = std::thread::Builder::new()
            .name("worker".into())
            .spawn(move || worker_loop(worker_cfg, recon, work_rx, cmd_rx, out, &s, &sh, clock, on_update, ready_tx))
            .map_err(|source| EngineError::Thread { name: "worker", source })?;
        let _ = ready_rx.recv_timeout(Duration::from_secs(60));

        let (s, sh) = (stop.clone(), shared.clone());
        let mut frames = sources.frames;
        threads.push(spawn("frame-source", move || {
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
            sh.source_finished.store(true, Ordering::Relaxed);
        })?);

        let (s, sh) = (stop.clone(), shared.clone());
        let poses = sources.poses;
        threads.push(spawn("sync", move || sync_loop(clock, config, raw_rx, poses, work_tx, &s, &sh))?);
        Ok(Engine { stop, commands: cmd_tx, output, threads, worker: Some(worker), shared })
    }

    /// Sends a command to the worker (waits if 64 are already queued).
    pub fn send(&self, c: Command) {
        let _ = self.commands.send(c);
    }

    /// The latest image and metrics.
    pub fn output(&self) -> Output {
        self.output.lock().map(|o| o.clone()).unwrap_or_default()
    }

    /// The latest output if its version is newer than `version` (no copy otherwise: the
    /// UI calls this every frame).
    pub fn output_if_newer(&self, version: u64) -> Option<Output> {
        self.output.lock().ok().filter(|o| o.version != version).map(|o| o.clone())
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
    pub fn stop(mut self) -> (Output, Option<WorkerResult>) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        let recon = self.worker.take().and_then(|w| w.join().ok());
        (self.output(), recon)
    }
}

impl Drop for Engine {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}

fn sync_loop(
    clock: Clock,
    cfg: EngineConfig,
    raw: Receiver<RawFrame>,
    poses: Option<Receiver<PoseSample>>,
    work: Sender<TrackedFrame>,
    stop: &AtomicBool,
    sh: &Shared,
) {
    let mut buffer = PoseBuffer::new(8192);
    let mut gate = MotionGate::new(cfg.gate_mm, cfg.gate_deg);
    // Frames waiting for the tracker, with their arrival time.
    let mut waiting: VecDeque<(RawFrame, f64)> = VecDeque::new();
    let mut backlog: VecDeque<TrackedFrame> = VecDeque::new();
    let mut source_done = false;
    loop {
        if let Some(p) = &poses {
            for s in p.try_iter() {
                buffer.push(s);
                sh.pose_samples.fetch_add(1, Ordering::Relaxed);
            }
        }
        match raw.recv_timeout(Duration::from_millis(2)) {
            Ok(f) => waiting.push_back((f, clock.now_secs())),
            Err(RecvTimeoutError::Disconnected) => source_done = true,
            Err(RecvTimeoutError::Timeout) => {}
        }
        // Resolve frames whose pose time the tracker has passed (or that carry a pose).
        while let Some((f, _)) = waiting.front() {
            let t = f.time_secs - cfg.latency_secs;
            let pose = match (f.reference_from_image, &poses) {
                (Some(m), _) => Some(m),
                (None, None) => None,
                (None, Some(_)) => {
                    let newest = buffer.newest_secs().unwrap_or(f64::MIN);
                    let stale = (f.time_secs - newest) < -1.0 || source_done || stop.load(Ordering::Relaxed);
                    if newest < t && !stale && waiting.len() < 256 {
                        break; // wait for the tracker to catch up
                    }
                    buffer.at(t, cfg.pose_tolerance_secs).map(|tracker_from_probe| {
                        cfg.reference_from_tracker.mul_mat(&tracker_from_probe).mul_mat(&cfg.probe_from_image)
                    })
                }
            };
            let Some((f, arrived_secs)) = waiting.pop_front() else { break };
            match pose {
                None => {
                    sh.rejected.fetch_add(1, Ordering::Relaxed);
                }
                Some(m) => {
                    if gate.accept(&m) {
                        sh.accepted.fetch_add(1, Ordering::Relaxed);
                        backlog.push_back(TrackedFrame {
                            number: f.index as u32,
                            arrived_secs,
                            width: f.width,
                            height: f.height,
                            pixels: f.pixels,
                            reference_from_image: m,
                        });
                    } else {
                        sh.gated.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        }
        // Hand accepted frames on; never drop one (the backlog waits for room).
        while let Some(tf) = backlog.pop_front() {
            match work.try_send(tf) {
                Ok(()) => {}
                Err(crossbeam_channel::TrySendError::Full(tf)) => {
                    backlog.push_front(tf);
                    break;
                }
                Err(crossbeam_channel::TrySendError::Disconnected(_)) => return,
            }
        }
        // Finish only when the source has ended (it stops on `stop`) and every frame it
        // delivered has been resolved and handed on, so the counters add up.
        let drained = waiting.is_empty() && backlog.is_empty();
        if source_done && drained {
            return;
        }
        if stop.load(Ordering::Relaxed) && !backlog.is_empty() {
            // Stopping: give the worker the rest, blocking is fine now.
            for tf in backlog.drain(..) {
                if work.send(tf).is_err() {
                    return;
                }
            }
        }
    }
}
