//! The engine's vocabulary: its settings, the commands the UI sends, what the worker
//! publishes (image, metrics, the last frame, histogram, overlay), and its errors.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use acquire::{Frame, FrameSource, PoseSample};
use crossbeam_channel::{Receiver, Sender};
use formats::session::SessionCompression;
use recon::{Grid, ReconParams, Reconstructor};
use render::{RenderSettings, StageTimings};

pub use crate::change::CommandError;
use crate::change::SettingsChange;
use crate::header::{PipelineSettings, SourceInfo};
use crate::recorder::RecordError;

/// Commands the worker can have waiting; [`Engine::send`](crate::Engine::send) refuses
/// more instead of blocking the caller (the UI thread).
pub const COMMAND_QUEUE: usize = 64;

/// Why the engine could not start.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// The reconstruction grid or parameters are bad.
    #[error(transparent)]
    Recon(#[from] recon::ReconError),
    /// A thread of the pipeline died (panicked); what it had done is lost.
    #[error("thread {name} died: {message}")]
    Died {
        /// Thread name.
        name: &'static str,
        /// Its panic message.
        message: String,
    },
    /// The recording asked for could not start (its cause in the message, not a
    /// `source()`, so that a chain of errors says it once).
    #[error("recording: {0}")]
    Record(RecordError),
    /// A thread could not be started.
    #[error("starting thread {name}: {source}")]
    Thread {
        /// Thread name.
        name: &'static str,
        /// Cause.
        source: std::io::Error,
    },
}

impl From<RecordError> for EngineError {
    fn from(e: RecordError) -> Self {
        EngineError::Record(e)
    }
}

/// Why [`Engine::send`](crate::Engine::send) did not queue a command.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SendError {
    /// The worker is busy (a full render) and already has this many commands waiting;
    /// the command was not queued. Sending again later is safe.
    #[error("the worker is busy: {0} commands are already waiting")]
    Busy(usize),
    /// The worker has stopped.
    #[error("the worker has stopped")]
    Stopped,
}

/// Engine settings.
#[derive(Clone, Debug)]
pub struct EngineConfig {
    /// Grid, reconstruction, render settings, calibration, sync and gate, objects.
    pub settings: PipelineSettings,
    /// Test hook: extra time the worker spends per update (a deliberately slow worker).
    pub worker_delay: Duration,
    /// Where the frames come from (for a session's header).
    pub source: SourceInfo,
    /// Record the session to this file from the first frame on, with this compression.
    pub record: Option<(PathBuf, SessionCompression)>,
}

/// The probe's slice drawn at its depth: the outline's amber, a quarter opaque.
pub const SLICE_RGBA: [f32; 4] = [1.0, 0.82, 0.0, 0.25];

/// Commands to the worker.
#[derive(Clone, Debug)]
pub enum Command {
    /// A settings change (recorded while a recording runs): render settings, a
    /// reconstruction setting or grid (the volume is cleared), pause, reset, objects, the
    /// probe's slice polygon.
    Change(SettingsChange),
    /// Compute the undersampling overlay (and keep it up to date) or stop doing so.
    Overlay(bool),
    /// Send a copy of the volume (for export) on this channel.
    Snapshot(Sender<VolumeSnapshot>),
    /// Keep these slice views up to date (`None`: no slices), published in
    /// [`Output::slices`].
    Slices(Option<crate::slices::SliceViews>),
    /// Answer the 3-D point under pixel (`x`, `y`) of the current image on `reply` (see
    /// [`render::IncrementalRenderer::pick`]).
    Pick {
        /// Column, pixels of the camera's image.
        x: usize,
        /// Row, pixels of the camera's image (0 at the top).
        y: usize,
        /// Where the answer goes.
        reply: Sender<Option<render::Pick>>,
    },
}

impl From<SettingsChange> for Command {
    fn from(change: SettingsChange) -> Self {
        Command::Change(change)
    }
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
    /// Time of the last half-resolution preview, ms.
    pub preview_ms: f64,
    /// Fraction of voxels reached.
    pub coverage: f64,
    /// Time of the last refresh of coverage, histogram and (when on) overlay, ms (done
    /// every 8 updates and after every full render).
    pub refresh_ms: f64,
    /// Time the last update spent keeping the slice views up to date, ms (within its
    /// latency).
    pub slices_ms: f64,
    /// Rays the ray cache did not hold yet when the image was last published (after a
    /// direct cast the worker fills them between frames; 0 once filled or with no cache).
    pub cache_unfilled_rays: usize,
}

/// One update of the worker, for logs and benchmarks.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct UpdateRecord {
    /// Frame numbers inserted in this update (more than one when merged).
    pub frames: Vec<u64>,
    /// Reconstruction of all of them, ms.
    pub recon_ms: f64,
    /// Render stages.
    pub stages: StageTimings,
    /// Whole update, ms.
    pub total_ms: f64,
    /// Arrival at the engine -> image ready, per frame, ms: the sum of `sync_ms`,
    /// `queue_ms` and `update_ms`.
    pub latency_ms: Vec<f64>,
    /// Per frame: arrival -> pose resolved (waiting for the tracker to pass the frame's
    /// time), ms.
    pub sync_ms: Vec<f64>,
    /// Per frame: pose resolved -> this update began (queued behind earlier updates), ms.
    pub queue_ms: Vec<f64>,
    /// This update began -> its image was ready, ms (`total_ms` and the worker's own
    /// bookkeeping).
    pub update_ms: f64,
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
    /// The cutaways, highlights and polygons asked for (without the probe's slice).
    pub geometry: render::geometry::Geometry,
    /// The reconstruction settings in effect.
    pub recon: Option<ReconParams>,
    /// The reconstruction grid in effect.
    pub grid: Option<Grid>,
    /// The frame last inserted, with its pose (the worker's own, shared).
    pub frame: Option<Arc<Frame>>,
    /// Histogram (256 bins) of the values of the voxels some frame reached; refreshed with
    /// the coverage.
    pub histogram: Arc<Vec<u64>>,
    /// The undersampling overlay, while asked for.
    pub overlay: Option<Arc<Overlay>>,
    /// The slice views asked for ([`Command::Slices`]), as of this output.
    pub slices: Vec<crate::slices::SliceImage>,
    /// The probe plane resliced from the volume after the newest frame's insert, when
    /// asked for ([`crate::SliceViews::probe`]).
    pub probe_slice: Option<crate::slices::SliceImage>,
    /// True while the worker is doing a full render for new settings (this image is the
    /// previous one).
    pub rendering: bool,
    /// True when this image is a reduced-resolution preview of `settings` (shown while
    /// the user drags; the full-quality image follows unless newer settings arrive).
    pub preview: bool,
    /// Frames inserted while paused are dropped; true while paused.
    pub paused: bool,
    /// The last command the worker could not carry out, and why.
    pub error: Option<CommandError>,
    /// Increases with every new image.
    pub version: u64,
    /// The pixels that changed since the output was last taken with
    /// [`Engine::take_output_if_newer`](crate::Engine::take_output_if_newer), as columns
    /// `x0..x1` and rows `y0..y1` (`[x0, y0, x1, y1]`; empty when nothing changed), so that
    /// the UI uploads only those; `None`: all of it (a new size, a preview, the first).
    pub changed: Option<[usize; 4]>,
}

/// Columns `x0..x1` and rows `y0..y1` (`[x0, y0, x1, y1]`) of the RGBA8 pixels in which
/// `old` and `new`, both `width` pixels wide, differ (an empty rect when none does).
pub fn changed_rect(old: &[u8], new: &[u8], width: usize) -> [usize; 4] {
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    let row_bytes = width * 4;
    for (y, (a, b)) in old.chunks_exact(row_bytes.max(1)).zip(new.chunks_exact(row_bytes.max(1))).enumerate() {
        if a == b {
            continue;
        }
        let first = a.chunks_exact(4).zip(b.chunks_exact(4)).position(|(p, q)| p != q).unwrap_or(0);
        let last = a.chunks_exact(4).zip(b.chunks_exact(4)).rposition(|(p, q)| p != q).unwrap_or(0);
        (x0, x1) = (x0.min(first), x1.max(last + 1));
        (y0, y1) = (y0.min(y), y + 1);
    }
    if y0 == usize::MAX {
        [0, 0, 0, 0]
    } else {
        [x0, y0, x1, y1]
    }
}

/// The smallest rect holding both (`None`, all pixels, holds everything).
pub fn union_rect(a: Option<[usize; 4]>, b: Option<[usize; 4]>) -> Option<[usize; 4]> {
    let empty = |r: &[usize; 4]| r[0] >= r[2] || r[1] >= r[3];
    match (a?, b?) {
        (a, b) if empty(&a) => Some(b),
        (a, b) if empty(&b) => Some(a),
        (a, b) => Some([a[0].min(b[0]), a[1].min(b[1]), a[2].max(b[2]), a[3].max(b[3])]),
    }
}

/// Where frames and poses come from.
pub struct Sources {
    /// Frames.
    pub frames: Box<dyn FrameSource>,
    /// Tracker samples (from the arm reader), unless frames carry their own poses.
    pub poses: Option<Receiver<PoseSample>>,
}
