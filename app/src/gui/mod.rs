//! The live desktop app (egui/eframe on wgpu): the engine on a source (simulated rig by
//! default, a serial arm, or a PLUS replay), the 3-D view updating as slices arrive (orbit /
//! zoom / pan; a view change is a full render), the live B-mode frame and the probe's slice,
//! every renderer and reconstruction setting applied live through the engine's command
//! enum, the transfer-function editor over the histogram, exports, and the acquisition
//! counters. The UI thread only reads the engine's latest output and sends commands; all
//! heavy work stays on the worker and on named helper threads.

mod actions;
pub mod calibration;
mod central;
mod controls;
pub mod files;
mod measured;
mod objects;
pub mod prefs;
pub mod slices;
pub mod tf_editor;
pub mod view3d;

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use crossbeam_channel::{bounded, Receiver};
use eframe::egui;
use engine::{Command, Engine, Output, SettingsChange, VolumeSnapshot};
use recon::ReconParams;
use render::RenderSettings;

use engine::{SourceGuard, SourceOptions, SourceSpec};

use files::{FileDialog, Pending};
use prefs::Prefs;
use render::ViewSpec;
use tf_editor::TfEditor;
use view3d::ViewTextures;

/// Transfer-function presets shipped in `assets/tf`.
const PRESETS: [(&str, &str); 3] = [
    ("B-mode", include_str!("../../../assets/tf/bmode.json")),
    ("MIP grey", include_str!("../../../assets/tf/mip-gray.json")),
    ("X-ray", include_str!("../../../assets/tf/xray.json")),
];

/// Where the app takes frames from, and how it starts.
#[derive(Clone, Debug)]
pub struct StartOptions {
    /// The source.
    pub source: SourceSpec,
    /// PLUS config (replay).
    pub config: Option<PathBuf>,
    /// Camera and renderer at start.
    pub view: ViewSpec,
    /// Cutaways, highlights and polygons at start.
    pub objects: render::geometry::Geometry,
    /// Apply the settings stored by the last run (plain `echo3d`; `echo3d gui` starts from
    /// its flags).
    pub use_stored: bool,
    /// Record the first source's session to this new file from its first frame.
    pub record: Option<PathBuf>,
    /// The layout to start in, and whether the 3-D image follows its view's pixel size
    /// (`None`: the stored or default choices).
    pub layout: Option<(slices::Layout, bool)>,
}

impl StartOptions {
    /// The simulated rig with `view`.
    pub fn sim(view: &ViewSpec) -> Self {
        StartOptions {
            source: SourceSpec::Sim,
            config: None,
            view: view.clone(),
            objects: Default::default(),
            use_stored: false,
            record: None,
            layout: None,
        }
    }
}

type Started = anyhow::Result<(Engine, SourceGuard)>;

/// The app.
pub struct EchoApp {
    engine: Option<Engine>,
    guard: Option<SourceGuard>,
    starting: Option<Receiver<Started>>,
    start: StartOptions,
    tex: ViewTextures,
    output: Output,
    /// The render settings the UI wants (sent when the worker has caught up).
    render: Option<RenderSettings>,
    render_dirty: bool,
    last_sent: Option<(RenderSettings, Instant)>,
    /// The reconstruction settings the UI edits.
    recon: Option<ReconParams>,
    /// The reconstruction settings last sent to (or first received from) the worker.
    recon_sent: Option<ReconParams>,
    prefs: Prefs,
    stored_pending: bool,
    tf_editor: TfEditor,
    preset: Option<usize>,
    error: Option<String>,
    message: Option<(String, bool)>,
    dialog: Option<FileDialog>,
    replay_seq: Option<PathBuf>,
    pending: Vec<Pending>,
    snapshot: Option<(PathBuf, Receiver<VolumeSnapshot>)>,
    serial_path: String,
    igtl_address: String,
    /// OpenIGTLink image device, transform device and config (for the transform's
    /// calibration), as typed in the Source menu; empty = not used.
    igtl_fields: [String; 3],
    serial_ports: Option<Vec<String>>,
    rate: VecDeque<(Instant, u64, u64)>,
    screenshot: Option<Screenshot>,
    report: Option<LatencyReport>,
    /// Window frames drawn so far.
    painted: u64,
    /// Cutaways and highlights (the `--cutaway`/`--highlight`/`--polygons` flags' to begin
    /// with), kept across source changes.
    objects: render::geometry::Geometry,
    /// The probe's slice composited at its depth.
    slice_at_depth: bool,
    /// The box handles drawn last frame: (object, axis, max side, screen position).
    handles: Vec<(usize, usize, bool, egui::Pos2)>,
    /// A recording being finished in the background, and what it reports.
    finishing: Option<Receiver<engine::recorder::RecordingStatus>>,
    /// The next replay opens at this frame (a seek on the timeline).
    start_at: usize,
    /// The timeline position while the user drags it.
    seek_drag: Option<usize>,
    /// Figures measured in time (rates, latency, render times) are shown as a dash.
    timings_hidden: bool,
    /// The slice views: crosshair, window/level, textures.
    slices: slices::SliceState,
    /// The Calibrate menu: its files, a calibration running, its results.
    pub calibration: calibration::CalibrationState,
}

/// `--screenshot OUT.png --after-frames N`: save the window after N inserted slices, exit.
#[derive(Clone, Debug)]
pub struct Screenshot {
    /// Where the PNG goes.
    pub path: PathBuf,
    /// Slices to wait for.
    pub after_frames: u64,
    requested: bool,
}

impl Screenshot {
    /// A screenshot request.
    pub fn new(path: PathBuf, after_frames: u64) -> Self {
        Screenshot { path, after_frames, requested: false }
    }
}

/// `--latency-json --after-frames N`: after N inserted slices, print the live latency
/// with the window open (one JSON line), then exit.
#[derive(Clone, Debug)]
pub struct LatencyReport {
    /// Slices to wait for.
    pub after_frames: u64,
    started: Instant,
    painted_at_start: u64,
    printed: bool,
}

impl LatencyReport {
    /// A report after `after_frames` inserted slices.
    pub fn new(after_frames: u64) -> Self {
        LatencyReport { after_frames, started: Instant::now(), painted_at_start: 0, printed: false }
    }
}

fn save_window_png(path: &std::path::Path, image: &egui::ColorImage) -> anyhow::Result<()> {
    let rgba: Vec<u8> = image.pixels.iter().flat_map(|c| c.to_array()).collect();
    image::save_buffer(path, &rgba, image.size[0] as u32, image.size[1] as u32, image::ColorType::Rgba8)?;
    Ok(())
}

impl EchoApp {
    /// The app on the simulated rig with `view` (what the tests build).
    pub fn new(ctx: &egui::Context, view: &ViewSpec) -> Self {
        Self::with_options(ctx, StartOptions::sim(view), None)
    }

    /// The app on `start`'s source; `storage` holds the settings of the last run.
    pub fn with_options(ctx: &egui::Context, start: StartOptions, storage: Option<&dyn eframe::Storage>) -> Self {
        let mut prefs = match storage.and_then(|s| s.get_string(prefs::KEY)) {
            Some(text) if start.use_stored => Prefs::from_json(&text),
            _ => Prefs::default(),
        };
        if let Some((layout, fit_view)) = start.layout {
            (prefs.layout, prefs.fit_view) = (layout, fit_view);
        }
        let mut app = EchoApp {
            engine: None,
            guard: None,
            starting: None,
            stored_pending: start.use_stored,
            start: start.clone(),
            tex: ViewTextures::default(),
            output: Output::default(),
            render: None,
            render_dirty: false,
            last_sent: None,
            recon: None,
            recon_sent: None,
            prefs,
            tf_editor: TfEditor::default(),
            preset: Some(0),
            error: None,
            message: None,
            dialog: None,
            replay_seq: None,
            pending: Vec::new(),
            snapshot: None,
            serial_path: String::new(),
            igtl_address: "localhost:18944".into(),
            igtl_fields: Default::default(),
            serial_ports: None,
            rate: VecDeque::new(),
            screenshot: None,
            report: None,
            timings_hidden: false,
            painted: 0,
            finishing: None,
            start_at: 0,
            seek_drag: None,
            objects: Default::default(),
            slice_at_depth: false,
            handles: Vec::new(),
            slices: Default::default(),
            calibration: Default::default(),
        };
        app.objects = start.objects.clone();
        app.open(ctx, start.source, start.config);
        app
    }

    /// Asks for the latency report after `after_frames` inserted slices (then the app
    /// closes).
    pub fn with_latency_report(mut self, report: Option<LatencyReport>) -> Self {
        self.report = report.map(|r| LatencyReport { started: Instant::now(), painted_at_start: self.painted, ..r });
        self
    }

    /// Shows the figures measured in time (rates, latency, render times) as a dash, so
    /// that the window is the same picture on every run (snapshot tests).
    pub fn with_timings_hidden(mut self, hidden: bool) -> Self {
        self.timings_hidden = hidden;
        self
    }

    /// Asks for a screenshot after `after_frames` inserted slices (then the app closes).
    pub fn with_screenshot(mut self, shot: Option<Screenshot>) -> Self {
        self.screenshot = shot;
        self
    }

    /// The calibration the settings keep (the one applied last).
    pub fn prefs_calibration(&self) -> Option<(geom::Mat4, f64)> {
        self.prefs.calibration
    }

    /// The calibration the running pipeline poses frames with (Image -> Probe, latency s).
    pub fn calibration_in_use(&self) -> Option<(geom::Mat4, f64)> {
        self.engine.as_ref().map(Engine::calibration)
    }

    /// The latest engine output the UI has taken.
    pub fn output(&self) -> &Output {
        &self.output
    }

    /// The render settings the UI wants (after the engine's first image).
    pub fn applied_settings(&self) -> Option<&RenderSettings> {
        self.render.as_ref()
    }

    /// The folder file dialogs and recordings start in.
    pub fn set_folder(&mut self, dir: PathBuf) {
        self.prefs.folder = Some(dir);
    }

    /// The recording under way, if any.
    pub fn recording(&self) -> Option<engine::recorder::RecordingStatus> {
        self.engine.as_ref().and_then(|e| e.recording())
    }

    /// The replay's timeline (pause, speed, position), for a replayed sequence or session.
    pub fn replay_control(&self) -> Option<&acquire::ReplayControl> {
        self.guard.as_ref().and_then(|g| g.replay())
    }

    /// The last status line (`true` = an error).
    pub fn message(&self) -> Option<&(String, bool)> {
        self.message.as_ref()
    }

    /// Why the last source could not be opened.
    pub fn error(&self) -> Option<&str> {
        self.error.as_deref()
    }

    /// True once the source has delivered its last frame (a replay reached its end).
    pub fn source_finished(&self) -> bool {
        self.engine.as_ref().is_some_and(|e| e.source_finished())
    }

    /// True while a source is being opened.
    pub fn is_starting(&self) -> bool {
        self.starting.is_some()
    }

    /// Switches to `source` (what the Source menu does): the current engine stops, the new
    /// one starts with the user's current render and reconstruction choices.
    pub fn open_source(&mut self, ctx: &egui::Context, source: SourceSpec, config: Option<PathBuf>) {
        self.open(ctx, source, config);
    }

    /// Opens `source` on a helper thread (the old engine is stopped there too), so the UI
    /// never waits for a file to load or a port to open.
    fn open(&mut self, ctx: &egui::Context, source: SourceSpec, config: Option<PathBuf>) {
        // The next source starts with the choices made on this one.
        if let Some(s) = &self.render {
            self.prefs.set_render(s);
            self.stored_pending = true;
        }
        if !matches!(self.start.source, SourceSpec::Replay(_)) {
            if let Some(p) = &self.recon {
                self.prefs.set_recon(p);
            }
            if let Some(g) = &self.output.grid {
                self.prefs.spacing_mm = g.spacing_mm.x;
            }
        }
        let old = (self.engine.take(), self.guard.take());
        let options = if source.is_live() {
            SourceOptions {
                config: config.clone(),
                spacing_mm: self.prefs.spacing_mm,
                method: Some(self.prefs.method),
                ..SourceOptions::default()
            }
        } else {
            SourceOptions {
                config: config.clone(),
                start_at: std::mem::take(&mut self.start_at),
                ..SourceOptions::default()
            }
        };
        let view = self.start.view.clone();
        let objects = self.objects.clone();
        // `--record` applies to the source the app starts on.
        let record = self.start.record.take().map(|p| (p, formats::session::SessionCompression::default()));
        self.start.source = source.clone();
        self.start.config = config.clone();
        let (tx, rx) = bounded(1);
        let repaint = ctx.clone();
        let spawned = std::thread::Builder::new().name("engine-start".into()).spawn(move || {
            drop(old);
            let wake = repaint.clone();
            let started = (|| -> Started {
                let mut opened = engine::sources::open(&source, &options)?;
                opened.record = record;
                opened.geometry = objects;
                let render = view.to_settings_within_budget(&opened.grid, true)?;
                Ok(opened.start(render, Box::new(move || wake.request_repaint()))?)
            })();
            let _ = tx.send(started);
            repaint.request_repaint();
        });
        match spawned {
            Ok(_) => self.starting = Some(rx),
            Err(e) => self.error = Some(format!("starting thread engine-start: {e}")),
        }
        self.output = Output::default();
        self.tex = ViewTextures::default();
        self.slices.reset();
        self.render = None;
        self.recon = None;
        self.recon_sent = None;
        self.last_sent = None;
        self.render_dirty = false;
        self.rate.clear();
    }

    /// Sends `c` to the worker; a refusal (the worker is busy with a long full render
    /// and 64 commands already wait) is shown in the status line, never waited out.
    fn send(&mut self, c: impl Into<Command>) {
        if let Some(Err(e)) = self.engine.as_ref().map(|e| e.send(c)) {
            self.message = Some((format!("{e}; try again when the render has finished"), true));
        }
    }

    /// Takes a started engine, the newest image, finished writes.
    fn drain(&mut self, ctx: &egui::Context) {
        self.calibration.poll();
        if self.calibration.running() {
            ctx.request_repaint_after(Duration::from_millis(50));
        }
        if let Some(rx) = &self.starting {
            match rx.try_recv() {
                Ok(Ok((engine, guard))) => {
                    if let Some(n) = guard.notice() {
                        self.message = Some((n.to_string(), true));
                    }
                    if !guard.rulers().is_empty() {
                        // A replayed session's measurements.
                        self.slices.set_rulers(guard.rulers().to_vec());
                    }
                    self.engine = Some(engine);
                    self.guard = Some(guard);
                    self.error = None;
                    self.starting = None;
                    if self.slice_at_depth {
                        self.send(engine::SettingsChange::SlicePolygon(Some(engine::SLICE_RGBA)));
                    }
                }
                Ok(Err(e)) => {
                    self.error = Some(format!("{e:#}"));
                    self.starting = None;
                }
                Err(crossbeam_channel::TryRecvError::Disconnected) => {
                    self.error = Some("the source could not be opened (its start-up thread ended)".into());
                    self.starting = None;
                }
                Err(crossbeam_channel::TryRecvError::Empty) => {}
            }
        }
        let mut waiting = Vec::new();
        for rx in self.pending.drain(..) {
            match rx.try_recv() {
                Ok(Ok(m)) => self.message = Some((m, false)),
                Ok(Err(e)) => self.message = Some((e, true)),
                Err(crossbeam_channel::TryRecvError::Empty) => waiting.push(rx),
                Err(crossbeam_channel::TryRecvError::Disconnected) => {}
            }
        }
        self.pending = waiting;
        if let Some(rx) = &self.finishing {
            match rx.try_recv() {
                Ok(r) => {
                    self.message = Some(match &r.error {
                        Some(e) => (format!("recording {} stopped with an error: {e}", r.path.display()), true),
                        None => (
                            format!(
                                "recorded {} frames ({:.1} MB, {:.1} s) to {}{}",
                                r.frames,
                                r.bytes as f64 / 1e6,
                                r.elapsed_secs,
                                r.path.display(),
                                if r.dropped > 0 {
                                    format!("; {} records dropped (disk too slow)", r.dropped)
                                } else {
                                    String::new()
                                }
                            ),
                            r.dropped > 0,
                        ),
                    });
                    if r.error.is_none() {
                        // A sweep just recorded is what a temporal calibration takes next.
                        self.calibration.inputs[calibration::SESSION] = Some(r.path.clone());
                    }
                    self.finishing = None;
                }
                Err(crossbeam_channel::TryRecvError::Disconnected) => self.finishing = None,
                Err(crossbeam_channel::TryRecvError::Empty) => {}
            }
        }
        if let Some((path, rx)) = &self.snapshot {
            match rx.try_recv() {
                Ok(snap) => {
                    self.pending.push(files::export_volume(path.clone(), snap));
                    self.snapshot = None;
                }
                Err(crossbeam_channel::TryRecvError::Disconnected) => {
                    self.message = Some(("export: the engine stopped before sending the volume".into(), true));
                    self.snapshot = None;
                }
                Err(crossbeam_channel::TryRecvError::Empty) => {}
            }
        }
        let Some(engine) = &self.engine else { return };
        // Clone the output only when the worker published a new one.
        let Some(out) = engine.take_output_if_newer(self.output.version) else { return };
        if out.width > 0 && out.version != 0 && !out.image.is_empty() {
            self.tex.set_volume(ctx, &out);
        }
        let now = Instant::now();
        self.rate.push_back((now, out.metrics.acquired, out.metrics.inserted));
        while self.rate.front().is_some_and(|(t, _, _)| now.duration_since(*t) > Duration::from_secs(2)) {
            self.rate.pop_front();
        }
        self.output = out;
        if self.render.is_none() {
            self.render = self.output.settings.clone();
        }
        if self.recon.is_none() {
            self.recon = self.output.recon;
            self.recon_sent = self.output.recon;
        }
        if self.stored_pending && self.output.settings.is_some() {
            self.stored_pending = false;
            self.apply_stored();
        }
    }

    /// The stored settings of the last run, applied once the engine runs.
    fn apply_stored(&mut self) {
        if let Some(s) = &self.render {
            let wanted = self.prefs.apply_render(s);
            if &wanted != s {
                self.render = Some(wanted);
                self.render_dirty = true;
            }
        }
        if self.prefs.overlay {
            self.send(Command::Overlay(true));
        }
        if !matches!(self.start.source, SourceSpec::Replay(_)) {
            if let Some(p) = self.recon {
                let wanted = self.prefs.apply_recon(&p);
                if wanted != p {
                    self.recon = Some(wanted);
                    self.recon_sent = Some(wanted);
                    self.send(SettingsChange::Recon(Box::new(wanted)));
                }
            }
        }
    }

    /// Sends the wanted render settings once the worker has caught up with the last ones
    /// (a drag produces many views; only the newest is rendered).
    fn flush_render(&mut self) {
        if !self.render_dirty {
            return;
        }
        let Some(s) = self.render.clone() else { return };
        let caught_up = match &self.last_sent {
            None => true,
            Some((sent, t)) => {
                (self.output.settings.as_ref() == Some(sent) && !self.output.rendering)
                    || t.elapsed() > Duration::from_secs(2)
            }
        };
        if caught_up && self.engine.is_some() {
            self.send(SettingsChange::Render(Box::new(s.clone())));
            self.last_sent = Some((s, Instant::now()));
            self.render_dirty = false;
        }
    }

    fn rendering(&self) -> bool {
        self.output.rendering
            || self.render_dirty
            || self.last_sent.as_ref().is_some_and(|(s, _)| self.output.settings.as_ref() != Some(s))
    }

    fn set_render(&mut self, s: RenderSettings) {
        if self.render.as_ref() != Some(&s) {
            self.render = Some(s);
            self.render_dirty = true;
        }
    }
}

impl EchoApp {
    /// One frame of the whole window (what eframe's `App::ui` does; the GUI tests call it
    /// from their harness).
    pub fn show(&mut self, ui: &mut egui::Ui) {
        let ctx = ui.ctx().clone();
        self.drain(&ctx);
        self.shortcuts(&ctx);
        self.painted += 1;
        self.take_screenshot(&ctx);
        self.latency_report(&ctx);
        egui::Panel::top("menu").show(ui, |ui| self.menu_bar(ui));
        egui::Panel::bottom("status").show(ui, |ui| self.status_bar(ui));
        egui::Panel::left("controls").default_size(290.0).show(ui, |ui| {
            egui::ScrollArea::vertical().show(ui, |ui| {
                ui.add_space(4.0);
                if let Some(e) = &self.error {
                    ui.colored_label(egui::Color32::LIGHT_RED, e);
                    ui.separator();
                }
                self.status(ui);
                ui.separator();
                self.render_controls(ui);
                ui.separator();
                self.recon_controls(ui);
                ui.separator();
                self.objects_panel(ui);
            });
        });
        egui::Panel::right("frame").default_size(300.0).show(ui, |ui| {
            egui::ScrollArea::vertical().show(ui, |ui| {
                ui.heading("B-mode frame");
                let w = ui.available_width();
                view3d::frame_view(ui, &mut self.tex, &self.output, w);
                if self.prefs.probe_plane {
                    self.slices.show_probe(ui, &self.output, w);
                }
                ui.separator();
                self.tf_panel(ui);
            });
        });
        egui::CentralPanel::default().show(ui, |ui| self.central(ui));
        if self.calibration.open {
            let mut open = true;
            egui::Window::new("Calibration")
                .open(&mut open)
                .resizable(false)
                .show(&ctx, |ui| self.calibration_panel(ui));
            self.calibration.open &= open;
        }
        if let Some(mut d) = self.dialog.take() {
            let mut open = true;
            match d.show(&ctx, &mut open) {
                Some(path) => {
                    let purpose = d.purpose.clone();
                    self.chosen(&ctx, purpose, path);
                }
                None if open => self.dialog = Some(d),
                None => {}
            }
        }
        self.flush_render();
        if self.starting.is_some() || !self.pending.is_empty() || self.snapshot.is_some() || self.render_dirty {
            ctx.request_repaint_after(Duration::from_millis(50));
        }
    }
}

impl eframe::App for EchoApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        self.show(ui);
    }

    fn save(&mut self, storage: &mut dyn eframe::Storage) {
        if let Some(s) = &self.render {
            self.prefs.set_render(s);
        }
        if let Some(p) = &self.recon {
            self.prefs.set_recon(p);
        }
        if !matches!(self.start.source, SourceSpec::Replay(_)) {
            if let Some(g) = &self.output.grid {
                self.prefs.spacing_mm = g.spacing_mm.x;
            }
        }
        storage.set_string(prefs::KEY, self.prefs.to_json());
    }
}

/// Runs the GUI until the window is closed (or the screenshot is taken).
pub fn run(start: StartOptions, screenshot: Option<Screenshot>, report: Option<LatencyReport>) -> anyhow::Result<()> {
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default().with_inner_size([1240.0, 780.0]).with_title("echo3d"),
        ..Default::default()
    };
    eframe::run_native(
        "echo3d",
        options,
        Box::new(move |cc| {
            Ok(Box::new(
                EchoApp::with_options(&cc.egui_ctx, start, cc.storage)
                    .with_screenshot(screenshot)
                    .with_latency_report(report),
            ))
        }),
    )
    .map_err(|e| anyhow::anyhow!("the window could not be opened: {e}"))
}

#[cfg(test)]
mod tests;
