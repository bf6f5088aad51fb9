//! The worker thread: applies commands, inserts every waiting frame into the volume (a
//! merge when it fell behind), renders the change incrementally and publishes the image,
//! the metrics, the latest frame, the histogram and the undersampling overlay.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use acquire::Clock;
use crossbeam_channel::{Receiver, RecvTimeoutError, Sender};
use geom::VoxelBox;
use recon::{Frame, Method, Reconstructor};
use render::{IncrementalRenderer, VolumeChange};

use crate::glue::volume_view;
use crate::overlay::{histogram, undersampling, WEAK_WEIGHT};
use crate::pipeline::{
    Command, EngineConfig, LiveFrame, Metrics, Output, Shared, TrackedFrame, UpdateRecord, VolumeSnapshot, WorkerResult,
};

/// Coverage, histogram and overlay are refreshed every this many updates.
const REFRESH_EVERY: u64 = 8;

/// Everything the worker owns.
struct Worker {
    recon: Reconstructor<u8>,
    renderer: IncrementalRenderer,
    metrics: Metrics,
    out: Arc<Mutex<Output>>,
    on_update: Box<dyn Fn() + Send>,
    version: u64,
    frame: Option<Arc<LiveFrame>>,
    histogram: Arc<Vec<u64>>,
    overlay_on: bool,
    overlay: Option<Arc<crate::Overlay>>,
    paused: bool,
    error: Option<String>,
    progress: Arc<render::Progress>,
}

impl Worker {
    fn weak_weight(&self) -> Option<f32> {
        matches!(self.recon.params().method, Method::Octahedral(_)).then_some(WEAK_WEIGHT)
    }

    /// Coverage, histogram and (when on) the overlay.
    fn refresh(&mut self) {
        let t0 = Instant::now();
        self.metrics.coverage = self.recon.buffer().coverage().fraction();
        self.histogram = Arc::new(histogram(self.recon.buffer()));
        self.overlay = self.overlay_on.then(|| {
            Arc::new(undersampling(&self.renderer.settings().camera, self.recon.buffer(), self.weak_weight(), 2))
        });
        self.metrics.refresh_ms = t0.elapsed().as_secs_f64() * 1e3;
    }

    fn publish(&mut self, rendering: bool) {
        self.version += 1;
        if let Ok(mut o) = self.out.lock() {
            let r = &self.renderer;
            if !rendering {
                o.image = r.image_rgba8();
                o.width = r.settings().camera.width;
                o.height = r.settings().camera.height;
                o.settings = Some(r.settings().clone());
            }
            o.metrics = self.metrics.clone();
            o.recon = Some(*self.recon.params());
            o.grid = Some(*self.recon.grid());
            o.frame = self.frame.clone();
            o.histogram = self.histogram.clone();
            o.overlay = self.overlay.clone();
            o.rendering = rendering;
            o.paused = self.paused;
            o.error = self.error.clone();
            o.version = self.version;
        }
        (self.on_update)();
    }

    /// A new renderer for `settings` and a full render (the UI is told first, so it can
    /// show that a full render is under way).
    fn rebuild(&mut self, settings: render::RenderSettings) {
        self.publish(true);
        let t0 = Instant::now();
        self.renderer = IncrementalRenderer::new(settings, &volume_view(self.recon.buffer()));
        self.renderer.set_progress(self.progress.clone());
        self.renderer.full(&volume_view(self.recon.buffer()));
        self.metrics.full_render_ms = t0.elapsed().as_secs_f64() * 1e3;
        self.refresh();
        self.publish(false);
    }

    /// New render settings: without re-shading when only the view, compositing, clipping
    /// or cache changed, else a new renderer.
    fn reconfigure(&mut self, settings: render::RenderSettings) {
        self.publish(true);
        let t0 = Instant::now();
        if self.renderer.reconfigure(&settings, &volume_view(self.recon.buffer())).is_none() {
            self.renderer = IncrementalRenderer::new(settings, &volume_view(self.recon.buffer()));
            self.renderer.set_progress(self.progress.clone());
            self.renderer.full(&volume_view(self.recon.buffer()));
        }
        self.metrics.full_render_ms = t0.elapsed().as_secs_f64() * 1e3;
        if self.overlay_on {
            self.refresh();
        }
        self.publish(false);
    }

    /// Applies the waiting commands; says what must be rendered again.
    fn commands(&mut self, commands: &Receiver<Command>, settings: &mut render::RenderSettings) -> Redo {
        let mut redo = Redo::Nothing;
        let mut rebuild = false;
        for c in commands.try_iter() {
            match c {
                Command::Render(s) => {
                    *settings = *s;
                    redo = Redo::Settings;
                }
                Command::Recon(p) => match Reconstructor::new(*self.recon.grid(), *p) {
                    Ok(r) => {
                        self.recon = r;
                        self.frame = None;
                        self.error = None;
                        rebuild = true;
                    }
                    Err(e) => self.error = Some(format!("reconstruction settings: {e}")),
                },
                Command::Regrid(g) => match Reconstructor::new(*g, *self.recon.params()) {
                    Ok(r) => {
                        self.recon = r;
                        self.frame = None;
                        self.error = None;
                        rebuild = true;
                    }
                    Err(e) => self.error = Some(format!("grid: {e}")),
                },
                Command::Pause(p) => {
                    self.paused = p;
                    self.publish(false);
                }
                Command::Reset => {
                    self.recon.reset();
                    self.frame = None;
                    rebuild = true;
                }
                Command::Overlay(on) => {
                    self.overlay_on = on;
                    self.refresh();
                    self.publish(false);
                }
                Command::Snapshot(reply) => {
                    let _ = reply.try_send(snapshot(&self.recon));
                }
            }
        }
        if rebuild {
            Redo::Volume
        } else {
            redo
        }
    }
}

/// What the commands require.
enum Redo {
    /// Nothing to render.
    Nothing,
    /// New render settings.
    Settings,
    /// A new volume (cleared or regridded): a new renderer and a full render.
    Volume,
}

fn snapshot(recon: &Reconstructor<u8>) -> VolumeSnapshot {
    VolumeSnapshot {
        grid: *recon.grid(),
        values: recon.buffer().values.clone(),
        params: *recon.params(),
        inserted: recon.inserted(),
    }
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn worker_loop(
    cfg: EngineConfig,
    recon: Reconstructor<u8>,
    work: Receiver<TrackedFrame>,
    commands: Receiver<Command>,
    out: Arc<Mutex<Output>>,
    stop: &AtomicBool,
    sh: &Shared,
    clock: Clock,
    on_update: Box<dyn Fn() + Send>,
    ready: Sender<()>,
) -> WorkerResult {
    let mut records: Vec<UpdateRecord> = Vec::new();
    let mut settings = cfg.render.clone();
    let renderer = IncrementalRenderer::new(settings.clone(), &volume_view(recon.buffer()));
    let mut w = Worker {
        recon,
        renderer,
        metrics: Metrics::default(),
        out,
        on_update,
        version: 0,
        frame: None,
        histogram: Arc::new(vec![0; 256]),
        overlay_on: false,
        overlay: None,
        paused: false,
        error: None,
        progress: sh.progress.clone(),
    };
    let mut bad_pose = 0u64;
    let mut source_ended = false;
    w.rebuild(settings.clone());
    let _ = ready.try_send(());
    loop {
        match w.commands(&commands, &mut settings) {
            Redo::Nothing => {}
            Redo::Settings => w.reconfigure(settings.clone()),
            Redo::Volume => w.rebuild(settings.clone()),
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
        let first = match work.recv_timeout(Duration::from_millis(10)) {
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
        // Take everything that waits: one merged update.
        let mut batch = vec![first];
        batch.extend(work.try_iter());
        if w.paused {
            continue;
        }
        let t0 = Instant::now();
        let mut voxels = VoxelBox::EMPTY;
        let mut slabs = Vec::new();
        let mut reach = 0f64;
        let mut times = Vec::with_capacity(batch.len());
        let mut last_inserted = None;
        for (i, f) in batch.iter().enumerate() {
            let frame = Frame {
                number: f.number,
                width: f.width,
                height: f.height,
                pixels: &f.pixels,
                reference_from_image: f.reference_from_image,
            };
            match w.recon.insert(&frame) {
                Ok(o) => {
                    w.metrics.inserted += 1;
                    times.push(f.arrived_secs);
                    last_inserted = Some(i);
                    if let Some(d) = o.dirty {
                        voxels = voxels.union(&d.voxels);
                        slabs.push(d.slab);
                        reach = reach.max(d.reach_mm);
                    }
                }
                Err(e) => {
                    tracing::warn!("frame {}: {e}", f.number);
                    bad_pose += 1;
                }
            }
        }
        w.metrics.merged += batch.len().saturating_sub(1) as u64;
        w.metrics.last_recon_ms = t0.elapsed().as_secs_f64() * 1e3;
        if !slabs.is_empty() {
            let change = VolumeChange { voxels, slabs, reach_mm: reach };
            w.metrics.last = w.renderer.update(&volume_view(w.recon.buffer()), &change);
        }
        if !cfg.worker_delay.is_zero() {
            std::thread::sleep(cfg.worker_delay);
        }
        w.metrics.updates += 1;
        let now = clock.now_secs();
        let latency: Vec<f64> = times.iter().map(|t| (now - t) * 1e3).collect();
        for l in &latency {
            if w.metrics.recent_latency_ms.len() == 256 {
                w.metrics.recent_latency_ms.pop_front();
            }
            w.metrics.recent_latency_ms.push_back(*l);
        }
        let frames: Vec<u32> = batch.iter().map(|f| f.number).collect();
        if records.len() < 100_000 {
            records.push(UpdateRecord {
                frames,
                recon_ms: w.metrics.last_recon_ms,
                stages: w.metrics.last,
                total_ms: t0.elapsed().as_secs_f64() * 1e3,
                latency_ms: latency,
            });
        }
        if let Some(f) = last_inserted.and_then(|i| batch.into_iter().nth(i)) {
            w.frame = Some(Arc::new(LiveFrame {
                number: f.number,
                width: f.width,
                height: f.height,
                pixels: f.pixels,
                reference_from_image: f.reference_from_image,
            }));
        }
        sh.fill(&mut w.metrics, bad_pose);
        if w.metrics.updates.is_multiple_of(REFRESH_EVERY) {
            w.refresh();
        }
        w.publish(false);
    }
    sh.fill(&mut w.metrics, bad_pose);
    w.refresh();
    w.publish(false);
    WorkerResult { recon: w.recon, records }
}
