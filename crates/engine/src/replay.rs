//! Replays through the incremental core, without the live threads: a PLUS sequence one
//! slice at a time ([`replay_sequence`]), and a recorded session in the live run's merge
//! boundaries with its settings changes applied where they took effect
//! ([`replay_session`], through the same [`apply`] as the live
//! worker). Each update is handed to the caller (who prints it or writes its image); the
//! report and the core at the end come back.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use formats::{ElementType, PlusConfig};
use recon::{MethodKind, Reconstructor};
use render::geometry::Geometry;
use render::{RenderSettings, Scalars, TransferFunction, ViewSpec};

use crate::change::{apply, on_threads, redraw_now, Scene, SettingsChange};
use crate::incremental::{Incremental, UpdateTimings};
use crate::session::{LoadedSession, Step};
use crate::stats::{available_threads, Quantiles};

/// Why a replay could not run.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// A file could not be read.
    #[error(transparent)]
    Format(#[from] formats::FormatError),
    /// PLUS's grid could not be formed.
    #[error(transparent)]
    Plus(#[from] plus::PlusError),
    /// The reconstruction settings or grid are unusable.
    #[error(transparent)]
    Recon(#[from] recon::ReconError),
    /// The view is unusable or over the memory budget.
    #[error(transparent)]
    Render(#[from] render::RenderError),
    /// A recorded change was refused.
    #[error(transparent)]
    Change(#[from] crate::change::CommandError),
    /// The input cannot be replayed as asked.
    #[error("{path}: {message}")]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// Why not.
        message: String,
    },
    /// A replay option is out of range.
    #[error("{0}")]
    Option(String),
}

/// One update of a replay, as it is handed to the caller.
pub struct Update<'a> {
    /// The frame numbers merged in it.
    pub slices: &'a [u64],
    /// Its reconstruction and render times.
    pub timings: UpdateTimings,
    /// Updates so far, this one included.
    pub count: usize,
    /// The core after it (its image, settings and volume).
    pub core: &'a Incremental,
}

/// The reconstruction core for a replay: `grid` and `params`, `settings`, `geometry`,
/// rendered in full; with the time that full render took, ms.
fn start_core(recon: Reconstructor<u8>, settings: RenderSettings, geometry: Geometry) -> (Incremental, f64) {
    let mut core = Incremental::new(recon, settings);
    core.keep_geometry(geometry);
    let t0 = Instant::now();
    core.full();
    (core, t0.elapsed().as_secs_f64() * 1e3)
}

/// A PLUS sequence replayed with its config.
pub struct SequenceReplay<'a> {
    /// The sequence (`.igs.mha`, `.igs.nrrd`).
    pub seq: &'a Path,
    /// Its PLUS config.
    pub config: &'a Path,
    /// The reconstruction method (default: the config's).
    pub method: Option<MethodKind>,
    /// The view.
    pub view: &'a ViewSpec,
    /// Fit the transfer function to the frames' values (the volume is made of them).
    pub tf_auto: bool,
    /// Cutaways, highlights and polygons drawn with the volume.
    pub geometry: Geometry,
}

/// What a sequence replay did.
#[derive(Clone, Debug)]
pub struct SequenceReport {
    /// Frames in the sequence.
    pub frames: usize,
    /// Frames inserted.
    pub inserted: usize,
    /// Frames left out (PLUS's reasons) or refused by the reconstruction.
    pub rejected: u64,
    /// The first full render, ms.
    pub full_render_ms: f64,
    /// Update times (each one slice), ms.
    pub latency_ms: Quantiles,
    /// The last frame with a pose (its image is the last one a replay shows).
    pub last_posed: Option<u64>,
}

/// Replays a PLUS sequence one slice at a time (PLUS's poses and grid, the config's skip
/// interval), handing each update to `on_update`.
pub fn replay_sequence<E: From<ReplayError>>(
    o: &SequenceReplay<'_>,
    mut on_update: impl FnMut(&Update<'_>) -> Result<(), E>,
) -> Result<(SequenceReport, Incremental), E> {
    let config = PlusConfig::read(o.config).map_err(ReplayError::from)?;
    let seq = formats::read_sequence(o.seq).map_err(ReplayError::from)?;
    if seq.element != ElementType::U8 || seq.channels != 1 {
        return Err(ReplayError::Unsupported {
            path: o.seq.to_path_buf(),
            message: "replay renders 8-bit single-channel frames".into(),
        }
        .into());
    }
    let mut skips = plus::SkipCounts::default();
    let mut warnings = config.warnings.clone();
    let poses = plus::frame_poses(&config, &seq, &mut skips, &mut warnings);
    for w in &warnings {
        tracing::warn!("{w}");
    }
    let grid = plus::output_grid(&config, seq.width, seq.height, &poses).map_err(ReplayError::from)?;
    let mut settings = o.view.to_settings_within_budget(&grid, true).map_err(ReplayError::from)?;
    if o.tf_auto {
        settings.tf = TransferFunction::auto_for(&Scalars::U8(&seq.pixels));
    }
    render::budget::check_geometry_budget(&settings, &o.geometry).map_err(ReplayError::from)?;
    let params = plus::recon_params(&config, o.method, available_threads());
    let recon = Reconstructor::new(grid, params).map_err(ReplayError::from)?;
    let (mut core, full_render_ms) = start_core(recon, settings, o.geometry.clone());
    let skip = config.volume_reconstruction.skip_interval.max(1);
    let (mut latencies, mut inserted, mut rejected) = (Vec::new(), 0usize, skips.total());
    for frame in plus::posed_frames(&seq, &seq.pixels, &poses, skip) {
        let timings = match core.insert(&frame) {
            Ok(t) => t,
            Err(e) => {
                tracing::warn!("{}: {e}", o.seq.display());
                rejected += 1;
                continue;
            }
        };
        inserted += 1;
        latencies.push(timings.total_ms);
        on_update(&Update { slices: &[frame.number], timings, count: inserted, core: &core })?;
    }
    let report = SequenceReport {
        frames: seq.frames.len(),
        inserted,
        rejected,
        full_render_ms,
        latency_ms: Quantiles::of(&latencies),
        last_posed: poses.iter().rev().find(|p| p.reference_from_image.is_some()).map(|p| p.number),
    };
    Ok((report, core))
}

/// Slowest replay speed (a thousandth of the recorded pace).
pub const MIN_SPEED: f64 = 1e-3;

/// Fastest replay speed (beyond it, ask for no pacing: as fast as possible).
pub const MAX_SPEED: f64 = 1e6;

/// How a session is replayed.
#[derive(Clone, Debug, Default)]
pub struct SessionReplay {
    /// Render with these settings instead of the recorded ones (and their changes).
    pub render: Option<RenderSettings>,
    /// Draw these objects instead of the recorded ones (and their changes).
    pub geometry: Option<Geometry>,
    /// Recorded pace times this factor; `None`: as fast as possible.
    pub speed: Option<f64>,
    /// Start here: the steps before it are merged into one update (a seek) ...
    pub from_frame: Option<u64>,
    /// ... or at this many seconds into the session.
    pub from_secs: Option<f64>,
}

/// What a session replay did.
#[derive(Clone, Debug)]
pub struct SessionReport {
    /// Frames replayed (inserted or refused).
    pub frames: usize,
    /// Frames refused (no pose, or by the reconstruction).
    pub rejected: usize,
    /// Updates.
    pub updates: usize,
    /// Frames the live run inserted that the recording lacks.
    pub missing: usize,
    /// The first full render, ms.
    pub full_render_ms: f64,
    /// Seconds from the first update on.
    pub elapsed_secs: f64,
    /// Update times, ms.
    pub latency_ms: Quantiles,
    /// The newest frame of the last update.
    pub last_number: Option<u64>,
}

/// The step a seek starts at: the first insert holding a frame at or after the start
/// point (0 without one).
fn seek_step(s: &LoadedSession, steps: &[Step<'_>], o: &SessionReplay) -> usize {
    if o.from_frame.is_none() && o.from_secs.is_none() {
        return 0;
    }
    let start_secs = o.from_secs.map(|t| s.header.started_secs + t);
    let starts_here = |st: &Step<'_>| match st {
        Step::Insert(b) => {
            o.from_frame.is_some_and(|n| b.iter().any(|f| f.meta.number >= n))
                || start_secs.is_some_and(|t| b.iter().any(|f| f.meta.acquired_secs >= t))
        }
        Step::Change(_) => false,
    };
    steps.iter().position(starts_here).unwrap_or(steps.len())
}

/// Whether a replay applies a recorded change: not the render settings or objects it was
/// given its own of, and never the probe's slice (a replay does not redraw it).
fn replays(change: &SettingsChange, o: &SessionReplay) -> bool {
    match change {
        SettingsChange::Render(_) => o.render.is_none(),
        SettingsChange::Geometry(_) => o.geometry.is_none(),
        SettingsChange::SlicePolygon(_) => false,
        _ => true,
    }
}

/// A session replay under way: the core, the scene the recorded changes act on, the
/// frames merged but not yet inserted, and the counts.
struct SessionRun<'s> {
    core: Incremental,
    scene: Scene,
    pending: Vec<recon::Frame<'s, u8>>,
    frames: usize,
    rejected: usize,
}

impl<'s> SessionRun<'s> {
    /// Inserts the pending frames in one update (an update even when none is pending: a
    /// batch of frames without poses); returns its times and its newest frame (0: none).
    fn update(&mut self) -> (UpdateTimings, u64) {
        let out = self.core.insert_all(&self.pending);
        let number = self.pending.last().map_or(0, |f| f.number);
        self.rejected += out.rejected.len();
        self.frames += self.pending.len();
        self.pending.clear();
        (out.timings, number)
    }

    /// Inserts the pending frames, if any (before a change, and at the end).
    fn flush(&mut self) {
        if !self.pending.is_empty() {
            self.update();
        }
    }

    /// Queues a batch's frames (a frame without a pose is refused, as the live worker does).
    fn queue(&mut self, batch: &[&'s formats::session::SessionFrame]) {
        for f in batch {
            let Some(m) = f.meta.reference_from_image else {
                self.rejected += 1;
                self.frames += 1;
                continue;
            };
            self.pending.push(recon::Frame {
                number: f.meta.number,
                width: f.meta.width,
                height: f.meta.height,
                pixels: &f.pixels,
                reference_from_image: m,
            });
        }
    }
}

/// Replays a session through the incremental core in the live run's merge boundaries,
/// with its settings changes applied where they took effect, handing each update to
/// `on_update`.
pub fn replay_session<E: From<ReplayError>>(
    s: &LoadedSession,
    o: &SessionReplay,
    mut on_update: impl FnMut(&Update<'_>) -> Result<(), E>,
) -> Result<(SessionReport, Incremental), E> {
    if let Some(v) = o.speed.filter(|v| !(MIN_SPEED..=MAX_SPEED).contains(v)) {
        let m = format!("speed must be a factor in {MIN_SPEED}..{MAX_SPEED} (or none: as fast as possible), got {v}");
        return Err(ReplayError::Option(m).into());
    }
    let threads = available_threads();
    let grid = s.header.settings.grid;
    let settings = o.render.clone().unwrap_or_else(|| s.header.settings.render.clone());
    render::budget::check_budget(&settings, &grid, true).map_err(ReplayError::from)?;
    let objects = o.geometry.clone().unwrap_or_else(|| s.header.settings.geometry.clone());
    render::budget::check_geometry_budget(&settings, &objects).map_err(ReplayError::from)?;
    let recon = Reconstructor::new(grid, s.recon_params(threads)).map_err(ReplayError::from)?;
    let (core, full_render_ms) = start_core(recon, settings.clone(), objects.clone());
    let scene = Scene { settings, objects, slice_rgba: None, paused: false, rulers: Vec::new() };
    let mut run = SessionRun { core, scene, pending: Vec::new(), frames: 0, rejected: 0 };
    let (steps, missing) = s.plan();
    let seek_to = seek_step(s, &steps, o);
    let (mut latencies, mut updates, mut last_number) = (Vec::new(), 0usize, None);
    let started = Instant::now();
    let mut first_secs = None;
    for (i, st) in steps.iter().enumerate() {
        match st {
            Step::Change(c) => {
                // Pending merged frames go in first, as they did live.
                run.flush();
                if replays(c, o) {
                    let c = on_threads(c, threads);
                    let redraw = apply(&c, &mut run.core, &mut run.scene).map_err(ReplayError::from)?;
                    redraw_now(redraw, &mut run.core, &run.scene);
                }
            }
            Step::Insert(batch) => {
                run.queue(batch);
                if i + 1 < seek_to {
                    continue;
                }
                if let Some(speed) = o.speed {
                    // Recorded pace: wait until this update's last frame is due.
                    let t = batch.last().map_or(0.0, |f| f.meta.acquired_secs);
                    let t_first = *first_secs.get_or_insert(t);
                    // Bounded: recorded times are finite and the speed is at least MIN_SPEED.
                    let due = Duration::try_from_secs_f64(((t - t_first) / speed).max(0.0)).unwrap_or(Duration::ZERO);
                    if let Some(wait) = due.checked_sub(started.elapsed()) {
                        std::thread::sleep(wait);
                    }
                }
                let (timings, number) = run.update();
                updates += 1;
                latencies.push(timings.total_ms);
                last_number = Some(number);
                let slices: Vec<u64> = batch.iter().map(|f| f.meta.number).collect();
                on_update(&Update { slices: &slices, timings, count: updates, core: &run.core })?;
            }
        }
    }
    run.flush();
    let report = SessionReport {
        frames: run.frames,
        rejected: run.rejected,
        updates,
        missing,
        full_render_ms,
        elapsed_secs: started.elapsed().as_secs_f64(),
        latency_ms: Quantiles::of(&latencies),
        last_number,
    };
    Ok((report, run.core))
}
