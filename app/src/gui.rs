//! The live desktop app (egui/eframe on wgpu): the engine on the simulated scanner and
//! virtual arm, the 3-D view updating as slices arrive, the renderer's settings applied
//! live through the engine's command enum, and the acquisition counters. The UI thread
//! only reads the engine's latest output; all heavy work stays on the worker.

use eframe::egui;
use engine::{Command, Engine, Output};
use render::{CacheKind, Clipping, CompositeMode, Material, RenderSettings, Shading, TransferFunction};

use crate::render_cmd::ViewArgs;

/// Transfer-function presets shipped in `assets/tf`.
const PRESETS: [(&str, &str); 3] = [
    ("B-mode", include_str!("../../assets/tf/bmode.json")),
    ("MIP grey", include_str!("../../assets/tf/mip-gray.json")),
    ("X-ray", include_str!("../../assets/tf/xray.json")),
];

/// The app.
pub struct EchoApp {
    engine: Option<Engine>,
    _rig: Option<engine::sim::SimRig>,
    texture: Option<egui::TextureHandle>,
    output: Output,
    settings: Option<RenderSettings>,
    preset: usize,
    paused: bool,
    error: Option<String>,
    screenshot: Option<Screenshot>,
}

/// `--screenshot OUT.png --after-frames N`: save the window after N inserted slices, exit.
#[derive(Clone, Debug)]
pub struct Screenshot {
    /// Where the PNG goes.
    pub path: std::path::PathBuf,
    /// Slices to wait for.
    pub after_frames: u64,
    requested: bool,
}

impl Screenshot {
    /// A screenshot request.
    pub fn new(path: std::path::PathBuf, after_frames: u64) -> Self {
        Screenshot { path, after_frames, requested: false }
    }
}

fn save_png(path: &std::path::Path, image: &egui::ColorImage) -> anyhow::Result<()> {
    let rgba: Vec<u8> = image.pixels.iter().flat_map(|c| c.to_array()).collect();
    image::save_buffer(path, &rgba, image.size[0] as u32, image.size[1] as u32, image::ColorType::Rgba8)?;
    Ok(())
}

impl EchoApp {
    /// Asks for a screenshot after `after_frames` inserted slices (then the app closes).
    pub fn with_screenshot(mut self, shot: Option<Screenshot>) -> Self {
        self.screenshot = shot;
        self
    }
    /// Starts the engine on the simulated rig; `ctx` is woken on every new image.
    pub fn new(ctx: &egui::Context, view: &ViewArgs) -> Self {
        let repaint = ctx.clone();
        let started = crate::live::start_sim_engine(1.0, None, view, Box::new(move || repaint.request_repaint()));
        match started {
            Ok((engine, rig)) => {
                let output = engine.output();
                EchoApp {
                    engine: Some(engine),
                    _rig: Some(rig),
                    texture: None,
                    output,
                    settings: None,
                    preset: 0,
                    paused: false,
                    error: None,
                    screenshot: None,
                }
            }
            Err(e) => EchoApp {
                engine: None,
                _rig: None,
                texture: None,
                output: Output::default(),
                settings: None,
                preset: 0,
                paused: false,
                error: Some(format!("{e:#}")),
                screenshot: None,
            },
        }
    }

    /// The latest engine output the UI has taken.
    pub fn output(&self) -> &Output {
        &self.output
    }

    /// The settings the UI last applied (after the first change).
    pub fn applied_settings(&self) -> Option<&RenderSettings> {
        self.settings.as_ref()
    }

    /// Takes the engine's newest image into the texture (cheap when nothing changed).
    fn drain(&mut self, ctx: &egui::Context) {
        let Some(engine) = &self.engine else { return };
        // Clone the image only when the worker published a new one.
        let Some(out) = engine.output_if_newer(self.output.version) else { return };
        if out.width > 0 {
            let image = egui::ColorImage::from_rgba_unmultiplied([out.width, out.height], &out.image);
            match &mut self.texture {
                Some(t) => t.set(image, egui::TextureOptions::LINEAR),
                None => self.texture = Some(ctx.load_texture("volume", image, egui::TextureOptions::LINEAR)),
            }
            self.output = out;
        }
    }

    fn apply(&mut self, s: RenderSettings) {
        if let Some(e) = &self.engine {
            e.send(Command::Render(Box::new(s.clone())));
        }
        self.settings = Some(s);
    }

    fn controls(&mut self, ui: &mut egui::Ui) {
        if self.engine.is_none() {
            return;
        }
        // Until the user changes something, edit the settings the engine rendered with.
        let Some(mut s) = self.settings.clone().or_else(|| self.output.settings.clone()) else { return };
        let before = s.clone();
        ui.heading("Rendering");
        ui.horizontal(|ui| {
            ui.label("Compositing");
            ui.selectable_value(&mut s.mode, CompositeMode::Over, "Over");
            ui.selectable_value(&mut s.mode, CompositeMode::Additive, "Additive");
            ui.selectable_value(&mut s.mode, CompositeMode::Mip, "MIP");
        });
        ui.horizontal(|ui| {
            ui.label("Shading");
            ui.selectable_value(&mut s.shading, Shading::Value, "Value");
            if ui.selectable_label(matches!(s.shading, Shading::Phong(_)), "Phong").clicked() {
                s.shading = Shading::Phong(Material::default());
            }
        });
        ui.horizontal(|ui| {
            ui.label("Ray cache");
            ui.selectable_value(&mut s.cache, CacheKind::Linear, "Linear");
            if ui.selectable_label(matches!(s.cache, CacheKind::Hierarchical { .. }), "Hierarchical").clicked() {
                s.cache = CacheKind::Hierarchical { arity: 4 };
            }
        });
        if let CacheKind::Hierarchical { arity } = &mut s.cache {
            ui.add(egui::Slider::new(arity, 2..=16).text("arity"));
        }
        ui.horizontal(|ui| {
            ui.label("Clipping");
            ui.selectable_value(&mut s.clipping, Clipping::None, "None");
            ui.selectable_value(&mut s.clipping, Clipping::CyrusBeck, "Cyrus-Beck");
            ui.selectable_value(&mut s.clipping, Clipping::DBuffer, "D-buffer");
        });
        ui.add(egui::Slider::new(&mut s.step_voxels, 0.25..=4.0).text("ray step (voxels)"));
        let mut preset = self.preset;
        egui::ComboBox::from_label("Transfer function").selected_text(PRESETS[preset].0).show_ui(ui, |ui| {
            for (i, (name, _)) in PRESETS.iter().enumerate() {
                ui.selectable_value(&mut preset, i, *name);
            }
        });
        if preset != self.preset {
            if let Ok(tf) = TransferFunction::from_json(PRESETS[preset].1, PRESETS[preset].0) {
                s.tf = tf;
            }
            self.preset = preset;
        }
        if s != before {
            self.apply(s);
        }
        ui.separator();
        ui.horizontal(|ui| {
            if ui.button(if self.paused { "Resume" } else { "Pause" }).clicked() {
                self.paused = !self.paused;
                if let Some(e) = &self.engine {
                    e.send(Command::Pause(self.paused));
                }
            }
            if ui.button("Reset volume").clicked() {
                if let Some(e) = &self.engine {
                    e.send(Command::Reset);
                }
            }
        });
    }

    fn status(&self, ui: &mut egui::Ui) {
        let m = &self.output.metrics;
        ui.heading("Acquisition");
        egui::Grid::new("counters").num_columns(2).show(ui, |ui| {
            for (k, v) in [
                ("acquired", m.acquired),
                ("accepted", m.accepted),
                ("inserted", m.inserted),
                ("gated", m.gated),
                ("rejected", m.rejected),
                ("merged", m.merged),
                ("tracker samples", m.pose_samples),
            ] {
                ui.label(k);
                ui.label(v.to_string());
                ui.end_row();
            }
            let mut lat: Vec<f64> = m.recent_latency_ms.iter().copied().collect();
            lat.sort_by(f64::total_cmp);
            let p = |q: f64| if lat.is_empty() { 0.0 } else { lat[((lat.len() - 1) as f64 * q).round() as usize] };
            ui.label("latency p50 / p99");
            ui.label(format!("{:.1} / {:.1} ms", p(0.5), p(0.99)));
            ui.end_row();
            ui.label("full render");
            ui.label(format!("{:.0} ms", m.full_render_ms));
            ui.end_row();
            ui.label("coverage");
            ui.label(format!("{:.1} %", 100.0 * m.coverage));
            ui.end_row();
        });
    }
}

impl eframe::App for EchoApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        let ctx = ui.ctx().clone();
        self.drain(&ctx);
        if let Some(shot) = &mut self.screenshot {
            if !shot.requested && self.output.metrics.inserted >= shot.after_frames {
                shot.requested = true;
                let (path, c) = (shot.path.clone(), ctx.clone());
                ctx.request_screenshot(move |image| {
                    match save_png(&path, &image) {
                        Ok(()) => eprintln!("screenshot saved to {}", path.display()),
                        Err(e) => eprintln!("error: screenshot {}: {e:#}", path.display()),
                    }
                    c.send_viewport_cmd(egui::ViewportCommand::Close);
                });
            }
        }
        egui::Panel::left("controls").default_size(280.0).show(ui, |ui| {
            ui.add_space(4.0);
            if let Some(e) = &self.error {
                ui.colored_label(egui::Color32::LIGHT_RED, e);
                return;
            }
            self.status(ui);
            ui.separator();
            self.controls(ui);
        });
        egui::CentralPanel::default().show(ui, |ui| {
            if let Some(t) = &self.texture {
                let avail = ui.available_size();
                let [w, h] = t.size().map(|v| v as f32);
                let scale = (avail.x / w).min(avail.y / h).max(0.1);
                ui.centered_and_justified(|ui| ui.image((t.id(), egui::vec2(w * scale, h * scale))));
            } else {
                ui.centered_and_justified(|ui| ui.label("starting the engine..."));
            }
        });
    }
}

/// Runs the GUI until the window is closed (or the screenshot is taken).
pub fn run(view: ViewArgs, screenshot: Option<Screenshot>) -> anyhow::Result<()> {
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default().with_inner_size([1100.0, 760.0]).with_title("echo3d"),
        ..Default::default()
    };
    eframe::run_native(
        "echo3d",
        options,
        Box::new(move |cc| Ok(Box::new(EchoApp::new(&cc.egui_ctx, &view).with_screenshot(screenshot)))),
    )
    .map_err(|e| anyhow::anyhow!("the window could not be opened: {e}"))
}
