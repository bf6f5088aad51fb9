//! The worker thread: applies commands, inserts every waiting frame into the volume (a
//! merge when it fell behind) through the [`Incremental`] core, and publishes the image,
//! the metrics, the latest frame, the histogram and the undersampling overlay.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use acquire::{Clock, Frame};
use crossbeam_channel::{Receiver, RecvTimeoutError, Sender};
use formats::session::{SettingsRecord, UpdateBoundary};
use recon::{Method, Reconstructor};

use crate::change::{apply, Redraw, Scene, SettingsChange};
use crate::compute_pool::Awake;
use crate::incremental::Incremental;
use crate::overlay::{undersampling, BrickHistogram, WEAK_WEIGHT};
use crate::recorder::Item;
use crate::shared::{lock, Queued, Shared};
use crate::slices::LiveSlices;
use crate::types::{
    Command, CommandError, EngineConfig, Metrics, Output, Overlay, UpdateRecord, VolumeSnapshot, WorkerResult,
};

/// Coverage, histogram and overlay are refreshed every this many updates (the histogram
/// reads only the bricks the updates since the last refresh changed).
const REFRESH_EVERY: u64 = 8;

/// Rays one idle step of a live worker fills into the ray cache: at W2 (rays of ~200
/// samples) well under a millisecond, the most a frame arriving meanwhile waits.
const IDLE_FILL_RAYS: usize = 1024;

/// Images of at least this many pixels get a half-resolution preview before the
/// full-quality render of new settings (smaller ones render at once).
const PREVIEW_MIN_PIXELS: usize = 256 * 256;

/// What a publish shows.
enum Shown {
    /// The renderer's image.
    Image,
    /// The image already out (a full render is under way).
    Previous,
    /// A preview of the renderer's coming settings: RGBA8, width, height.
    Preview(Vec<u8>, usize, usize, Box<render::RenderSettings>),
}

/// Everything the worker owns.
struct Worker {
    core: Incremental,
    metrics: Metrics,
    out: Arc<Mutex<Output>>,
    on_update: Box<dyn Fn() + Send>,
    version: u64,
    frame: Option<Arc<Frame>>,
    histogram: Arc<Vec<u64>>,
    /// The histogram per brick, read again where updates changed the volume.
    bricks: BrickHistogram,
    /// The image before the last publish (swapped with the one out).
    scratch: Vec<u8>,
    overlay_on: bool,
    overlay: Option<Arc<Overlay>>,
    error: Option<CommandError>,
    /// Frames handed to the reconstruction so far (inserted or refused): where a
    /// recorded settings change took effect.
    processed: u64,
    /// The settings asked for, the objects (the probe's slice is added to them when
    /// drawn), the slice's colour, pause.
    scene: Scene,
    /// The slice views kept up to date.
    slices: LiveSlices,
}

impl Worker {
    /// The objects, and the probe's current slice as a polygon when asked for, to the
    /// renderer: only the pixels they change are recomposited (its cost goes into the
    /// last update's clip and composite stages).
    fn apply_geometry(&mut self) {
        let corners = self.frame.as_ref().and_then(|f| f.corners_mm());
        self.apply_geometry_at(corners);
    }

    /// [`Worker::apply_geometry`] with the slice at `corners` (the newest frame's).
    fn apply_geometry_at(&mut self, corners: Option<[geom::Vec3; 4]>) {
        let mut g = self.scene.objects.clone();
        if let (Some(rgba), Some(corners)) = (self.scene.slice_rgba, corners) {
            let mut slice = render::geometry::Object::polygon(corners.to_vec(), rgba);
            slice.name = "probe slice".into();
            g.objects.push(slice);
        }
        let t = self.core.set_geometry(g);
        self.metrics.last.clip_ms += t.clip_ms;
        self.metrics.last.composite_ms += t.composite_ms;
    }

    /// Offers a recording (when one runs) the change just applied.
    fn record_change(&self, sh: &Shared, clock: &Clock, change: impl FnOnce() -> SettingsChange) {
        if sh.recording() {
            let (after_frames, time_secs) = (self.processed, clock.now_secs());
            sh.record(|| {
                Item::Settings(SettingsRecord {
                    after_frames,
                    time_secs,
                    change: serde_json::to_value(change()).unwrap_or(serde_json::Value::Null),
                })
            });
        }
    }

    fn weak_weight(&self) -> Option<f32> {
        matches!(self.core.recon().params().method, Method::Octahedral(_)).then_some(WEAK_WEIGHT)
    }

    /// Coverage, histogram and (when on) the overlay.
    fn refresh(&mut self) {
        let t0 = Instant::now();
        let buffer = self.core.recon().buffer();
        let h = self.bricks.refresh(buffer);
        // The histogram counts the reached voxels: its sum is the coverage.
        self.metrics.coverage = h.iter().sum::<u64>() as f64 / buffer.values.len().max(1) as f64;
        self.histogram = Arc::new(h.to_vec());
        self.overlay = self
            .overlay_on
            .then(|| Arc::new(undersampling(&self.core.renderer().settings().camera, buffer, self.weak_weight(), 2)));
        self.metrics.refresh_ms = t0.elapsed().as_secs_f64() * 1e3;
    }

    fn publish(&mut self, rendering: bool) {
        self.show(if rendering { Shown::Previous } else { Shown::Image });
    }

    fn show(&mut self, shown: Shown) {
        self.version += 1;
        {
            let mut o = lock(&self.out);
            let r = self.core.renderer();
            let rendering = matches!(shown, Shown::Previous);
            match shown {
                Shown::Image => {
                    let (w, h) = (r.settings().camera.width, r.settings().camera.height);
                    // The same size and not a preview: say which pixels changed.
                    let same = o.width == w && o.height == h && !o.preview && o.image.len() == w * h * 4;
                    r.write_rgba8(&mut self.scratch);
                    let rect = same.then(|| crate::types::changed_rect(&o.image, &self.scratch, w));
                    o.changed = crate::types::union_rect(o.changed, rect);
                    // Swap buffers: no allocation per update.
                    std::mem::swap(&mut o.image, &mut self.scratch);
                    o.width = w;
                    o.height = h;
                    o.settings = Some(r.settings().clone());
                    o.preview = false;
                }
                Shown::Previous => {}
                Shown::Preview(image, w, h, s) => {
                    o.image = image;
                    o.changed = None;
                    o.width = w;
                    o.height = h;
                    o.settings = Some(*s);
                    o.preview = true;
                }
            }
            self.metrics.cache_unfilled_rays = r.cache_unfilled();
            o.metrics = self.metrics.clone();
            o.recon = Some(*self.core.recon().params());
            o.grid = Some(*self.core.recon().grid());
            o.frame = self.frame.clone();
            o.histogram = self.histogram.clone();
            o.overlay = self.overlay.clone();
            o.slices = self.slices.images.clone();
            o.probe_slice = self.slices.probe_image.clone();
            o.rendering = rendering;
            o.paused = self.scene.paused;
            o.error = self.error.clone();
            o.version = self.version;
        }
        (self.on_update)();
    }

    /// Runs `render` (a full render or a reconfiguration), telling the UI first so it can
    /// show that a full render is under way (unless a preview of it is out), then
    /// publishes the new image. A render cancelled by newer settings publishes nothing
    /// and returns false.
    fn full_render(&mut self, previewed: bool, refresh: bool, render: impl FnOnce(&mut Incremental)) -> bool {
        if !previewed {
            self.publish(true);
        }
        let t0 = Instant::now();
        render(&mut self.core);
        if !self.core.renderer().is_complete() {
            return false;
        }
        self.metrics.full_render_ms = t0.elapsed().as_secs_f64() * 1e3;
        if refresh {
            self.refresh();
        }
        self.publish(false);
        true
    }

    /// Publishes a half-resolution preview of `s` when the renderer can make one (the
    /// scalar path, a large image); says whether it did.
    fn preview(&mut self, s: &render::RenderSettings) -> bool {
        let (w, h) = (s.camera.width, s.camera.height);
        if w * h < PREVIEW_MIN_PIXELS {
            return false;
        }
        let mut half = s.clone();
        half.camera.width = w.div_ceil(2);
        half.camera.height = h.div_ceil(2);
        let t0 = Instant::now();
        let Some(img) = self.core.preview(&half) else { return false };
        self.metrics.preview_ms = t0.elapsed().as_secs_f64() * 1e3;
        let rgba = img.iter().flat_map(|p| render::composite::to_rgba8(*p)).collect();
        self.show(Shown::Preview(rgba, half.camera.width, half.camera.height, Box::new(s.clone())));
        true
    }

    /// Applies the waiting commands; says what must be rendered again.
    fn commands(&mut self, commands: &Receiver<Command>, sh: &Shared, clock: &Clock) -> Redraw {
        let mut redo = Redraw::Nothing;
        let mut rebuild = false;
        for c in commands.try_iter() {
            let change = match c {
                Command::Change(change) => change,
                Command::Overlay(on) => {
                    self.overlay_on = on;
                    self.refresh();
                    self.publish(false);
                    continue;
                }
                Command::Snapshot(reply) => {
                    let _ = reply.try_send(snapshot(self.core.recon()));
                    continue;
                }
                Command::Slices(views) => {
                    self.slices.set(views, self.core.recon().buffer());
                    self.publish(false);
                    continue;
                }
                Command::Pick { x, y, reply } => {
                    let _ = reply.try_send(self.core.renderer().pick(x, y, &self.core.view()));
                    continue;
                }
            };
            let redraw = match apply(&change, &mut self.core, &mut self.scene) {
                Ok(r) => r,
                Err(e) => {
                    // Refused (a reconstruction setting or grid): the old volume stays.
                    self.error = Some(e);
                    self.publish(false);
                    continue;
                }
            };
            if let SettingsChange::Calibration { probe_from_image, latency_secs } = &change {
                sh.set_calibration(*probe_from_image, *latency_secs);
            }
            self.record_change(sh, clock, || change);
            match redraw {
                Redraw::Nothing => self.publish(false),
                Redraw::Settings => redo = Redraw::Settings,
                Redraw::Volume => {
                    self.frame = None;
                    self.error = None;
                    self.bricks.mark_all();
                    rebuild = true;
                }
                Redraw::Geometry => {
                    lock(&self.out).geometry = self.scene.objects.clone();
                    self.apply_geometry();
                    self.publish(false);
                }
            }
        }
        if rebuild {
            Redraw::Volume
        } else {
            redo
        }
    }
}

/// Whether new settings `s` are a transfer-function edit that the ray cache answers in
/// place with at most a quarter of the rays left to cast (those it does not hold yet):
/// that costs about what the half-resolution preview costs (a quarter of the rays), so
/// no preview goes first. Any other edit is previewed: one the cache cannot answer (the
/// new function shows values the old one hid, Phong, no cache: a full cast), and one
/// made soon after a view change, while the cache holds few rays yet.
pub(crate) fn tf_edit_in_place(r: &render::IncrementalRenderer, s: &render::RenderSettings) -> bool {
    let rays = r.spans().count.iter().filter(|&&c| c > 0).count();
    r.cache_bytes() > 0 && r.cache_unfilled() * 4 <= rays && r.recomposites_tf_edit(s)
}

fn snapshot(recon: &Reconstructor<u8>) -> VolumeSnapshot {
    VolumeSnapshot {
        grid: *recon.grid(),
        values: recon.buffer().values.clone(),
        params: *recon.params(),
        inserted: recon.inserted(),
    }
}

/// What a redraw left the loop to do.
enum Redrawn {
    /// Drawn (or nothing to draw): go on to the frames.
    Done,
    /// Not drawn (a newer command waits, or the render was cancelled): back to the
    /// commands, drawing this again when none is newer.
    Again(Option<Redraw>),
}

impl Worker {
    /// The worker for `recon`, rendered with the configuration's settings and objects.
    fn new(
        cfg: &EngineConfig,
        recon: Reconstructor<u8>,
        out: Arc<Mutex<Output>>,
        on_update: Box<dyn Fn() + Send>,
        sh: &Shared,
    ) -> Self {
        let dims = recon.grid().dims;
        let mut core = Incremental::new(recon, cfg.settings.render.clone());
        core.keep_geometry(cfg.settings.geometry.clone());
        core.set_progress(sh.progress.clone());
        core.set_cancel(sh.cancel.clone());
        lock(&out).geometry = cfg.settings.geometry.clone();
        Worker {
            core,
            metrics: Metrics::default(),
            out,
            on_update,
            version: 0,
            frame: None,
            histogram: Arc::new(vec![0; 256]),
            bricks: BrickHistogram::new(dims),
            scratch: Vec::new(),
            overlay_on: false,
            overlay: None,
            error: None,
            processed: 0,
            scene: Scene {
                settings: cfg.settings.render.clone(),
                objects: cfg.settings.geometry.clone(),
                slice_rgba: None,
                paused: false,
                rulers: Vec::new(),
            },
            slices: LiveSlices::default(),
        }
    }

    /// Draws what the commands left: new settings (previewed first unless the ray cache
    /// answers them) or a new volume, as full renders that newer settings cancel.
    fn redraw(&mut self, redo: Redraw, commands: &Receiver<Command>, sh: &Shared) -> Redrawn {
        match redo {
            Redraw::Nothing | Redraw::Geometry => Redrawn::Done,
            _ if !sh.begin_full_render() => Redrawn::Again(None),
            Redraw::Settings => {
                let refresh = self.overlay_on;
                let s = self.scene.settings.clone();
                // A transfer-function edit the ray cache answers recomposites from it
                // (faster than a preview and the refinement together): no preview then.
                let previewed = !tf_edit_in_place(self.core.renderer(), &s) && self.preview(&s);
                if previewed && !commands.is_empty() {
                    // Newer settings wait: skip this refinement.
                    return Redrawn::Again(Some(Redraw::Settings));
                }
                if self.full_render(previewed, refresh, |c| {
                    c.reconfigure(s);
                }) {
                    Redrawn::Done
                } else {
                    Redrawn::Again(Some(Redraw::Settings))
                }
            }
            Redraw::Volume => {
                self.bricks.mark_all();
                self.slices.refresh_all(self.core.recon().buffer());
                let s = self.scene.settings.clone();
                if self.full_render(false, true, |c| {
                    c.rebuild(s);
                }) {
                    Redrawn::Done
                } else {
                    Redrawn::Again(Some(Redraw::Settings))
                }
            }
        }
    }

    /// One merged update: inserts every frame of `batch`, redraws the probe's slice when
    /// it is drawn, keeps the update's record and publishes; returns the frames refused.
    fn update(
        &mut self,
        batch: Vec<Queued>,
        began_secs: f64,
        cx: &UpdateContext<'_>,
        records: &mut Vec<UpdateRecord>,
    ) -> u64 {
        cx.sh.updates_begun.fetch_add(1, Ordering::SeqCst);
        let views: Vec<recon::Frame<'_, u8>> = batch
            .iter()
            .filter_map(|q| {
                let f = &q.frame;
                f.reference_from_image.map(|m| recon::Frame {
                    number: f.number,
                    width: f.width,
                    height: f.height,
                    pixels: &f.pixels,
                    reference_from_image: m,
                })
            })
            .collect();
        // Sync gives every frame it hands on a pose; one without is refused, as a bad pose.
        let mut bad_pose = (batch.len() - views.len()) as u64;
        let outcome = self.core.insert_all(&views);
        drop(views);
        self.processed += batch.len() as u64;
        for (number, e) in &outcome.rejected {
            tracing::warn!("frame {number}: {e}");
        }
        bad_pose += outcome.rejected.len() as u64;
        self.metrics.inserted += outcome.inserted as u64;
        self.bricks.mark(&outcome.voxels);
        self.metrics.merged += batch.len().saturating_sub(1) as u64;
        self.metrics.last_recon_ms = outcome.timings.recon_ms;
        self.metrics.last = outcome.timings.stages;
        let refused = |q: &Queued| {
            q.frame.reference_from_image.is_none() || outcome.rejected.iter().any(|(n, _)| *n == q.frame.number)
        };
        // The slice views follow every frame, before the latency is taken.
        self.metrics.slices_ms = self.slices.update(self.core.recon().buffer(), &outcome.voxels);
        if let Some(q) = batch.iter().rev().find(|q| !refused(q)) {
            self.metrics.slices_ms += self.slices.update_probe(self.core.recon().buffer(), &q.frame);
        }
        let mut slice_ms = self.metrics.slices_ms;
        if self.scene.slice_rgba.is_some() {
            // The probe's slice moves with every frame: redrawn before the latency is taken.
            let corners = batch.iter().rev().find(|q| !refused(q)).and_then(|q| q.frame.corners_mm());
            if corners.is_some() {
                let t0 = std::time::Instant::now();
                self.apply_geometry_at(corners);
                slice_ms += t0.elapsed().as_secs_f64() * 1e3;
            }
        }
        if !cx.worker_delay.is_zero() {
            std::thread::sleep(cx.worker_delay);
        }
        self.metrics.updates += 1;
        let now = cx.clock.now_secs();
        let kept = || batch.iter().filter(|q| !refused(q));
        let latency: Vec<f64> = kept().map(|q| (now - q.arrived_secs) * 1e3).collect();
        let sync_ms: Vec<f64> = kept().map(|q| (q.resolved_secs - q.arrived_secs) * 1e3).collect();
        let queue_ms: Vec<f64> = kept().map(|q| (began_secs - q.resolved_secs) * 1e3).collect();
        for l in &latency {
            if self.metrics.recent_latency_ms.len() == 256 {
                self.metrics.recent_latency_ms.pop_front();
            }
            self.metrics.recent_latency_ms.push_back(*l);
        }
        if records.len() < MAX_RECORDS {
            records.push(UpdateRecord {
                frames: batch.iter().map(|q| q.frame.number).collect(),
                recon_ms: outcome.timings.recon_ms,
                stages: self.metrics.last,
                total_ms: outcome.timings.total_ms + slice_ms + cx.worker_delay.as_secs_f64() * 1e3,
                latency_ms: latency,
                sync_ms,
                queue_ms,
                update_ms: (now - began_secs) * 1e3,
            });
        }
        cx.sh.record(|| {
            Item::Update(UpdateBoundary { time_secs: now, frames: batch.iter().map(|q| q.frame.number).collect() })
        });
        if let Some(q) = batch.into_iter().rev().find(|q| !refused(q)) {
            self.frame = Some(Arc::new(q.frame));
        }
        bad_pose
    }
}

/// Update records a worker keeps (the run's report); later updates are not recorded.
const MAX_RECORDS: usize = 100_000;

/// The longest pause between a stream's frames over which the compute workers are kept
/// busy ([`Awake`]): a stream of 10 frames/s or more.
const STREAM_GAP: Duration = Duration::from_millis(100);

/// What an update needs besides the worker.
struct UpdateContext<'a> {
    sh: &'a Shared,
    clock: &'a Clock,
    worker_delay: Duration,
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn worker_loop(
    cfg: EngineConfig,
    recon: Reconstructor<u8>,
    work: Receiver<Queued>,
    commands: Receiver<Command>,
    out: Arc<Mutex<Output>>,
    stop: &AtomicBool,
    sh: &Shared,
    clock: Clock,
    on_update: Box<dyn Fn() + Send>,
    ready: Sender<()>,
) -> WorkerResult {
    let mut records: Vec<UpdateRecord> = Vec::new();
    let mut w = Worker::new(&cfg, recon, out, on_update, sh);
    let cx = UpdateContext { sh, clock: &clock, worker_delay: cfg.worker_delay };
    let mut bad_pose = 0u64;
    let mut source_ended = false;
    if sh.begin_full_render() {
        w.full_render(false, true, |c| {
            c.full();
        });
    }
    let _ = ready.try_send(());
    // The last full render was cancelled: render the settings again even when no newer
    // command waits (a cancel can outrun its command).
    let mut redo_cancelled = None;
    let mut last_frame: Option<Instant> = None;
    loop {
        if sh.is_abandoned() {
            return WorkerResult { recon: w.core.into_recon(), records };
        }
        let redo = match (w.commands(&commands, sh, &clock), redo_cancelled.take()) {
            (Redraw::Nothing, Some(r)) => r,
            (r, _) => r,
        };
        if let Redrawn::Again(r) = w.redraw(redo, &commands, sh) {
            redo_cancelled = r;
            continue;
        }
        if source_ended || w.scene.paused {
            // Nothing arrives to insert: make the ray cache while idle, so that the next
            // transfer-function edit recomposites instead of casting (a newer command
            // stops it).
            if commands.is_empty() {
                w.core.prepare_cache();
            }
        }
        if source_ended {
            // Nothing more will arrive: keep serving commands (a finished replay can
            // still be viewed and re-rendered) until the engine stops.
            if stop.load(Ordering::Relaxed) {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
            continue;
        }
        if work.is_empty() && commands.is_empty() && w.core.fill_cache_step(IDLE_FILL_RAYS) {
            // No frame waits: a short step of filling the ray cache (after a direct cast
            // it holds only the rays updates sampled), so that updates sample only their
            // slab and a transfer-function edit recomposites.
            continue;
        }
        // While a stream runs, the compute workers stay busy until its next frame.
        let awake = last_frame.is_some_and(|t| t.elapsed() < STREAM_GAP).then(|| Awake::begin(STREAM_GAP)).flatten();
        let received = work.recv_timeout(Duration::from_millis(10));
        drop(awake);
        let first = match received {
            Ok(f) => f,
            Err(RecvTimeoutError::Timeout) => continue,
            // Sync has ended (it does once the source stops and every frame it delivered
            // is resolved) and everything it sent is inserted: the counters add up.
            Err(RecvTimeoutError::Disconnected) => {
                source_ended = true;
                sh.fill(&mut w.metrics, bad_pose);
                w.refresh();
                w.publish(false);
                continue;
            }
        };
        last_frame = Some(Instant::now());
        // Take everything that waits: one merged update.
        let mut batch = vec![first];
        batch.extend(work.try_iter());
        // Every frame of the batch was resolved (and sent) before this.
        let began_secs = clock.now_secs();
        if w.scene.paused {
            continue;
        }
        bad_pose += w.update(batch, began_secs, &cx, &mut records);
        sh.fill(&mut w.metrics, bad_pose);
        if w.metrics.updates.is_multiple_of(REFRESH_EVERY) {
            w.refresh();
        }
        w.publish(false);
    }
    sh.fill(&mut w.metrics, bad_pose);
    w.refresh();
    w.publish(false);
    WorkerResult { recon: w.core.into_recon(), records }
}
