//! The panels' widgets: menu bar (source, files, view toggles), status (counters, rates,
//! latencies, coverage), renderer and reconstruction controls, the TF panel. Each change
//! goes to the worker as one engine command.

use eframe::egui;
use engine::SettingsChange;
use recon::{Method, MethodKind, UpdatePolicy};
use render::{CacheKind, Clipping, CompositeMode, Material, Sampling, Shading, TransferFunction};

use super::files::Purpose;
use super::measured;
use super::{EchoApp, PRESETS};
use engine::SourceSpec;

/// Grid spacings offered, mm.
const SPACINGS_MM: [f64; 6] = [0.5, 0.75, 1.0, 1.5, 2.0, 3.0];
/// Image sizes offered (the longer side), pixels.
const IMAGE_PX: [usize; 5] = [128, 192, 256, 384, 512];

/// True while the user holds a slider (its value is not final yet).
fn dragging(r: &egui::Response) -> bool {
    r.dragged() && !r.drag_stopped()
}

impl EchoApp {
    pub(super) fn menu_bar(&mut self, ui: &mut egui::Ui) {
        let ctx = ui.ctx().clone();
        ui.horizontal(|ui| {
            ui.menu_button("File", |ui| {
                let recording = self.engine.as_ref().is_some_and(|e| e.recording().is_some());
                if ui.button(if recording { "Stop recording  (Ctrl+R)" } else { "Record  (Ctrl+R)" }).clicked() {
                    self.toggle_recording();
                    ui.close();
                }
                if ui.button("Replay a PLUS sequence or session...  (Ctrl+O)").clicked() {
                    self.open_dialog(Purpose::ReplaySequence);
                    ui.close();
                }
                if ui.button("Export volume (.mha / .nrrd)...  (Ctrl+E)").clicked() {
                    self.open_dialog(Purpose::ExportVolume);
                    ui.close();
                }
                if ui.button("Save 3-D view as PNG...  (Ctrl+S)").clicked() {
                    self.open_dialog(Purpose::SavePng);
                    ui.close();
                }
                ui.separator();
                if ui.button("Load transfer function...").clicked() {
                    self.open_dialog(Purpose::LoadTf);
                    ui.close();
                }
                if ui.button("Save transfer function...").clicked() {
                    self.open_dialog(Purpose::SaveTf);
                    ui.close();
                }
            });
            ui.menu_button("Source", |ui| self.source_menu(ui, &ctx));
            ui.menu_button("View", |ui| {
                let mut overlay = self.prefs.overlay;
                if ui.checkbox(&mut overlay, "Undersampling overlay  (U)").changed() {
                    self.toggle_overlay();
                }
                ui.checkbox(&mut self.prefs.slice, "Probe slice in 3-D  (L)");
                ui.checkbox(&mut self.prefs.fit_view, "3-D image at the view's pixel size");
                ui.checkbox(&mut self.prefs.probe_plane, "Probe plane from the volume (beside the frame)");
                ui.separator();
                for layout in super::slices::Layout::ALL {
                    if ui.selectable_label(self.prefs.layout == layout, layout.label()).clicked() {
                        self.prefs.layout = layout;
                        ui.close();
                    }
                }
                ui.separator();
                if ui.button("Home view  (H)").clicked() {
                    self.home_view();
                    ui.close();
                }
            });
            ui.menu_button("Measure", |ui| self.measurements_panel(ui));
            ui.menu_button("Calibrate", |ui| {
                if ui.button("Calibration...").clicked() {
                    self.calibration.open = true;
                    ui.close();
                }
            });
            ui.menu_button("Help", |ui| {
                ui.label("Space: pause / resume    R: reset volume");
                ui.label("1 / 2 / 3: over / additive / MIP");
                ui.label("H: home view    U: undersampling    L: slice");
                ui.label("Ctrl+S: PNG    Ctrl+E: export volume    Ctrl+O: replay    Ctrl+R: record");
                ui.label("3-D view: click pick, drag orbit, right/shift-drag pan, wheel zoom");
                ui.label("Slice views: click crosshair, wheel step, right-drag window/level");
                ui.label("Double-click a slice view: maximise it and back");
                ui.label("M: add a ruler (then click two points)");
            });
            ui.separator();
            let source = match &self.start.source {
                SourceSpec::Sim => "simulated rig".to_string(),
                SourceSpec::Serial(p) => format!("arm on {}", p.display()),
                SourceSpec::Replay(p) => format!("replay {}", p.file_name().unwrap_or_default().to_string_lossy()),
                SourceSpec::V4l2 { device, .. } => format!("V4L2 {}", device.display()),
                SourceSpec::Igtl(spec) => format!("OpenIGTLink {}", spec.address),
            };
            ui.label(format!("source: {source}"));
            if self.starting.is_some() {
                ui.spinner();
            } else if self.engine.as_ref().is_some_and(|e| e.source_finished()) {
                ui.label("(finished)");
            }
        });
    }

    /// The Source menu: the simulated rig, a serial port, an OpenIGTLink server, a replay.
    fn source_menu(&mut self, ui: &mut egui::Ui, ctx: &egui::Context) {
        if ui.button("Simulated scanner + virtual arm").clicked() {
            self.open(ctx, SourceSpec::Sim, None);
            ui.close();
        }
        ui.separator();
        ui.label("Tracking arm on a serial port (simulated scanner):");
        if ui.button("refresh port list").clicked() || self.serial_ports.is_none() {
            self.serial_ports = Some(match engine::sources::serial_ports() {
                Ok(ports) => ports,
                Err(e) => {
                    self.message = Some((e.to_string(), true));
                    Vec::new()
                }
            });
        }
        let ports = self.serial_ports.clone().unwrap_or_default();
        if ports.is_empty() {
            ui.weak("no serial ports found (type a path, e.g. the one `echo3d arm-sim` prints)");
        }
        for p in ports {
            if ui.selectable_label(self.serial_path == p, &p).clicked() {
                self.serial_path = p;
            }
        }
        ui.horizontal(|ui| {
            ui.label("port");
            ui.text_edit_singleline(&mut self.serial_path);
        });
        if ui.add_enabled(!self.serial_path.is_empty(), egui::Button::new("Connect")).clicked() {
            let path = std::path::PathBuf::from(self.serial_path.clone());
            self.open(ctx, SourceSpec::Serial(path), None);
            ui.close();
        }
        ui.separator();
        ui.label("OpenIGTLink server (PlusServer, 3D Slicer), HOST:PORT:");
        ui.text_edit_singleline(&mut self.igtl_address);
        let hints = ["image device (any)", "pose TRANSFORM (the IMAGE's matrix)", "PLUS config for the TRANSFORM"];
        for (field, hint) in self.igtl_fields.iter_mut().zip(hints) {
            ui.add(egui::TextEdit::singleline(field).hint_text(hint));
        }
        if ui.add_enabled(!self.igtl_address.is_empty(), egui::Button::new("Connect to server")).clicked() {
            match format!("igtl:{}", self.igtl_address).parse::<SourceSpec>() {
                Ok(SourceSpec::Igtl(mut spec)) => {
                    let some = |s: &String| (!s.trim().is_empty()).then(|| s.trim().to_string());
                    spec.image_device = some(&self.igtl_fields[0]);
                    spec.transform = some(&self.igtl_fields[1]);
                    let config = some(&self.igtl_fields[2]).map(std::path::PathBuf::from);
                    self.open(ctx, SourceSpec::Igtl(spec), config);
                }
                Ok(_) => {}
                Err(e) => self.message = Some((e, true)),
            }
            ui.close();
        }
        ui.separator();
        if ui.button("Replay a PLUS sequence or session (.mcap)...").clicked() {
            self.open_dialog(Purpose::ReplaySequence);
            ui.close();
        }
    }

    pub(super) fn status_bar(&mut self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            match (&self.message, &self.output.error) {
                (_, Some(e)) => {
                    ui.colored_label(egui::Color32::LIGHT_RED, e.to_string());
                }
                (Some((m, true)), _) => {
                    ui.colored_label(egui::Color32::LIGHT_RED, m);
                }
                (Some((m, false)), _) => {
                    ui.label(m);
                }
                (None, None) => {
                    ui.weak("ready");
                }
            };
        });
    }

    pub(super) fn status(&mut self, ui: &mut egui::Ui) {
        let m = &self.output.metrics;
        ui.heading("Acquisition");
        let (acq_rate, ins_rate) = match (self.rate.front(), self.rate.back()) {
            (Some(a), Some(b)) if b.0 > a.0 => {
                let dt = b.0.duration_since(a.0).as_secs_f64();
                ((b.1 - a.1) as f64 / dt, (b.2 - a.2) as f64 / dt)
            }
            _ => (0.0, 0.0),
        };
        // Figures measured in time differ from run to run; a reproducible picture (a
        // snapshot test) shows a dash in their place.
        let hidden = self.timings_hidden;
        let timed = |text: String| if hidden { "\u{2013}".to_string() } else { text };
        egui::Grid::new("counters").num_columns(2).show(ui, |ui| {
            ui.label("rate");
            ui.label(timed(format!("{acq_rate:.1} frames/s in, {ins_rate:.1} inserted/s")));
            ui.end_row();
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
                // How many frames merge depends on how fast the worker ran: a timing too.
                ui.label(if k == "merged" { timed(v.to_string()) } else { v.to_string() });
                ui.end_row();
            }
            let lat: Vec<f64> = m.recent_latency_ms.iter().copied().collect();
            let lat = engine::stats::Quantiles::of(&lat);
            ui.label("latency p50 / p99");
            ui.label(timed(format!("{:.1} / {:.1} ms", lat.p50, lat.p99)));
            ui.end_row();
            ui.label("last update");
            let s = m.last;
            ui.label(timed(format!(
                "recon {:.1} + render {:.1} ms",
                m.last_recon_ms,
                s.shade_ms + s.clip_ms + s.sample_ms + s.composite_ms
            )))
            .on_hover_text(format!(
                "shade {:.1}, clip {:.1}, sample {:.1}, composite {:.1} ms; {} rays",
                s.shade_ms, s.clip_ms, s.sample_ms, s.composite_ms, s.rays
            ));
            ui.end_row();
            ui.label("full render");
            ui.label(timed(format!("{:.0} ms", m.full_render_ms)));
            ui.end_row();
            ui.label("coverage");
            ui.label(format!("{:.1} %", 100.0 * m.coverage)).on_hover_text(format!(
                "coverage, histogram and overlay took {:.1} ms (every 8 updates)",
                m.refresh_ms
            ));
            ui.end_row();
            if let Some(r) = self.guard.as_ref().and_then(|g| g.reader()).map(|r| r.snapshot()) {
                ui.label("tracker");
                ui.label(format!("{} samples, {} reconnects", r.good, r.reconnects)).on_hover_text(format!(
                    "{} bad checksums, {} bad lines, {} unanswered polls, {} out of order, {} missing, {} board errors",
                    r.bad_checksum,
                    r.bad_lines,
                    r.timeouts,
                    r.out_of_order,
                    r.missing,
                    r.board_errors
                ));
                ui.end_row();
            }
            if let Some(c) = self.guard.as_ref().and_then(|g| g.igtl()).map(|c| c.snapshot()) {
                ui.label("OpenIGTLink");
                let state = if c.connected { "connected" } else { "connecting..." };
                ui.label(format!("{state}, {} images, {} transforms", c.images, c.transforms)).on_hover_text(
                    format!(
                        "{} messages, {} skipped, {} bad CRC, {} malformed, {} dropped (engine behind), {} reconnects, {:.1} MB",
                        c.messages,
                        c.skipped,
                        c.bad_crc,
                        c.malformed,
                        c.dropped,
                        c.reconnects,
                        c.bytes as f64 / 1e6
                    ),
                );
                ui.end_row();
            }
        });
        ui.horizontal(|ui| {
            if ui.button(if self.output.paused { "Resume" } else { "Pause" }).on_hover_text("Space").clicked() {
                self.toggle_pause();
            }
            if ui.button("Reset volume").on_hover_text("R").clicked() {
                self.reset_volume();
            }
        });
        self.recording_row(ui);
        self.timeline(ui);
    }

    /// Record / Stop with the recording's elapsed time, frames, size, drops and error.
    fn recording_row(&mut self, ui: &mut egui::Ui) {
        let status = self.engine.as_ref().and_then(|e| e.recording());
        ui.horizontal(|ui| {
            let label = if status.is_some() { "Stop recording" } else { "Record session" };
            if ui.add_enabled(self.engine.is_some(), egui::Button::new(label)).on_hover_text("Ctrl+R").clicked() {
                self.toggle_recording();
            }
            if let Some(r) = &status {
                ui.colored_label(egui::Color32::LIGHT_RED, "REC");
                ui.label(format!(
                    "{:.1} s \u{b7} {} frames \u{b7} {:.1} MB",
                    r.elapsed_secs,
                    r.frames,
                    r.bytes as f64 / 1e6
                ))
                .on_hover_text(r.path.display().to_string());
            }
        });
        if let Some(r) = &status {
            if r.dropped > 0 {
                ui.colored_label(
                    egui::Color32::LIGHT_RED,
                    format!("{} records dropped: the disk is too slow", r.dropped),
                );
            }
            if let Some(e) = &r.error {
                ui.colored_label(
                    egui::Color32::LIGHT_RED,
                    format!("recording stopped: {e} (what was written is kept)"),
                );
            }
        }
    }

    /// The replay's timeline: play / pause, speed, position (dragging it seeks).
    fn timeline(&mut self, ui: &mut egui::Ui) {
        let Some(c) = self.guard.as_ref().and_then(|g| g.replay()) else { return };
        let (total, position, paused, speed) = (c.total(), c.position(), c.paused(), c.speed());
        let duration = c.duration_secs();
        ui.separator();
        ui.label("Replay");
        let mut seek = None;
        ui.horizontal(|ui| {
            if ui.button(if paused { "Play replay" } else { "Pause replay" }).clicked() {
                c.set_paused(!paused);
            }
            egui::ComboBox::from_id_salt("replay-speed")
                .selected_text(if speed == 0.0 { "max".to_string() } else { format!("{speed}x") })
                .show_ui(ui, |ui| {
                    for s in [0.25, 0.5, 1.0, 2.0, 4.0, 0.0] {
                        let name = if s == 0.0 { "max".to_string() } else { format!("{s}x") };
                        if ui.selectable_label(speed == s, name).clicked() {
                            c.set_speed(s);
                        }
                    }
                });
        });
        let mut at = self.seek_drag.unwrap_or(position).min(total);
        // `at` frames delivered: the last one shown is frame `at - 1` of the timeline.
        let secs = if total > 1 { duration * at.saturating_sub(1) as f64 / (total - 1) as f64 } else { 0.0 };
        let r = ui
            .add(egui::Slider::new(&mut at, 0..=total).text(format!("frame ({secs:.1} / {duration:.1} s)")).integer());
        if r.dragged() || r.changed() {
            self.seek_drag = Some(at);
        }
        if r.drag_stopped() || (r.changed() && !r.dragged()) {
            seek = self.seek_drag.take();
        }
        if let Some(i) = seek {
            let ctx = ui.ctx().clone();
            self.seek(&ctx, i);
        }
    }

    /// Fast / balanced / best: each a measured combination of grid, step and sampling
    /// (`presets::PRESETS`, figures from `bench tradeoff`), applied at once.
    fn quality_presets(&mut self, ui: &mut egui::Ui) {
        let Some(s) = self.render.clone() else { return };
        ui.horizontal(|ui| {
            ui.label("Quality");
            for pr in engine::presets::PRESETS {
                let active = self.output.grid.is_some_and(|g| (g.spacing_mm.x - pr.spacing_mm).abs() < 1e-9)
                    && s.step_voxels == pr.step_voxels
                    && s.sampling == pr.sampling;
                let label = format!("{}{}", pr.name[..1].to_uppercase(), &pr.name[1..]);
                let hover = format!(
                    "{} mm grid, step {} voxels, {} sampling, backward mapping. {}",
                    pr.spacing_mm,
                    pr.step_voxels,
                    if pr.sampling == Sampling::Shaded { "shade-buffer" } else { "scalar" },
                    measured::long("preset", pr.name)
                );
                if ui.selectable_label(active, label).on_hover_text(hover).clicked() && !active {
                    self.apply_preset(&pr);
                }
            }
        });
    }

    fn apply_preset(&mut self, pr: &engine::presets::Preset) {
        if let Some(mut s) = self.render.clone() {
            s.step_voxels = pr.step_voxels;
            s.sampling = pr.sampling;
            self.set_render(s);
        }
        if let Some(mut p) = self.recon {
            if p.method.kind() != MethodKind::Backward {
                p.method = Method::BACKWARD;
                self.recon = Some(p);
            }
        }
        if let Some(g) = self.output.grid {
            if (g.spacing_mm.x - pr.spacing_mm).abs() > 1e-9 {
                match g.respaced(pr.spacing_mm) {
                    Ok(ng) => {
                        self.send(SettingsChange::Regrid(Box::new(ng)));
                        self.prefs.spacing_mm = pr.spacing_mm;
                    }
                    Err(e) => self.message = Some((format!("preset {}: {e}", pr.name), true)),
                }
            }
        }
        self.message = Some((format!("quality preset: {}", pr.name), false));
    }

    pub(super) fn render_controls(&mut self, ui: &mut egui::Ui) {
        self.quality_presets(ui);
        let Some(mut s) = self.render.clone() else { return };
        ui.heading("Rendering");
        ui.horizontal(|ui| {
            ui.label("Compositing");
            ui.selectable_value(&mut s.mode, CompositeMode::Over, "Over");
            ui.selectable_value(&mut s.mode, CompositeMode::Additive, "Additive");
            ui.selectable_value(&mut s.mode, CompositeMode::Mip, "MIP");
        });
        ui.horizontal(|ui| {
            ui.label("Shading");
            ui.selectable_value(&mut s.shading, Shading::Value, "Value LUT");
            if ui.selectable_label(matches!(s.shading, Shading::Phong(_)), "Phong").clicked() {
                s.shading = Shading::Phong(Material::default());
            }
        });
        ui.horizontal(|ui| {
            ui.label("Sampling").on_hover_text(
                "Scalar: samples of the volume classified by the transfer function, empty blocks \
                 skipped (fast; transfer-function edits need no reshading). Shade buffer: colour \
                 and opacity per voxel, interpolated (the paper's pre-classification).",
            );
            ui.selectable_value(&mut s.sampling, Sampling::Scalar, "Scalar")
                .on_hover_text(measured::long("sampling", "scalar"));
            ui.selectable_value(&mut s.sampling, Sampling::Shaded, "Shade buffer")
                .on_hover_text(measured::long("sampling", "shaded"));
            let v = if s.sampling == Sampling::Shaded { "shaded" } else { "scalar" };
            if let Some(m) = measured::short("sampling", v) {
                ui.weak(m);
            }
        });
        // Render sliders apply as they move: a new view is sent whenever the worker has
        // finished the last one.
        if let Shading::Phong(m) = &mut s.shading {
            for (v, name, hi) in [
                (&mut m.ambient, "ambient", 1.0),
                (&mut m.diffuse, "diffuse", 1.0),
                (&mut m.specular, "specular", 1.0),
                (&mut m.power, "shininess", 128.0),
            ] {
                ui.add(egui::Slider::new(v, 0.0..=hi).text(name));
            }
        }
        ui.horizontal(|ui| {
            ui.label("Ray cache");
            ui.selectable_value(&mut s.cache, CacheKind::Linear, "Linear")
                .on_hover_text(measured::long("hrc_arity", "linear"));
            if ui.selectable_label(matches!(s.cache, CacheKind::Hierarchical { .. }), "Hierarchical").clicked() {
                s.cache = CacheKind::default();
            }
        });
        if let CacheKind::Hierarchical { arity } = &mut s.cache {
            let a = arity.to_string();
            ui.add(egui::Slider::new(arity, 2..=16).text("arity")).on_hover_text(measured::long("hrc_arity", &a));
        }
        ui.horizontal(|ui| {
            ui.label("Clipping");
            ui.selectable_value(&mut s.clipping, Clipping::None, "None");
            ui.selectable_value(&mut s.clipping, Clipping::CyrusBeck, "Cyrus-Beck");
            ui.selectable_value(&mut s.clipping, Clipping::DBuffer, "D-buffer");
        });
        let step = s.step_voxels.to_string();
        ui.add(egui::Slider::new(&mut s.step_voxels, 0.25..=4.0).logarithmic(true).text("ray step (voxels)"))
            .on_hover_text(measured::long("step_voxels", &step));
        if let Some(m) = measured::short("step_voxels", &step) {
            ui.weak(format!("step {step}: {m}"));
        }
        let (w, h) = (s.camera.width, s.camera.height);
        let long = w.max(h);
        let fit = if self.prefs.fit_view { " (the view's size)" } else { "" };
        egui::ComboBox::from_label("image size").selected_text(format!("{w} x {h}{fit}")).show_ui(ui, |ui| {
            if ui.selectable_label(self.prefs.fit_view, "the view's own pixel size").clicked() {
                self.prefs.fit_view = true;
            }
            for n in IMAGE_PX {
                let label = match measured::short("image_px", &n.to_string()) {
                    Some(m) => format!("{n} px  ({m})"),
                    None => format!("{n} px"),
                };
                if ui.selectable_label(long == n && !self.prefs.fit_view, label).clicked() {
                    self.prefs.fit_view = false;
                    s.camera.width = (w * n).div_ceil(long).max(1);
                    s.camera.height = (h * n).div_ceil(long).max(1);
                }
            }
        });
        if Some(&s) != self.render.as_ref() {
            self.set_render(s);
        }
    }

    pub(super) fn tf_panel(&mut self, ui: &mut egui::Ui) {
        let Some(mut s) = self.render.clone() else { return };
        ui.heading("Transfer function");
        let mut preset = self.preset;
        let name = preset.map(|i| PRESETS[i].0).unwrap_or("custom");
        let mut fit = false;
        egui::ComboBox::from_label("preset").selected_text(name).show_ui(ui, |ui| {
            for (i, (name, _)) in PRESETS.iter().enumerate() {
                ui.selectable_value(&mut preset, Some(i), *name);
            }
            fit = ui
                .selectable_label(false, "Fit to data")
                .on_hover_text(
                    "The B-mode preset with its ramp from the median to the 99.5th percentile of the reached voxels",
                )
                .clicked();
        });
        if fit {
            s.tf = TransferFunction::auto(&self.output.histogram);
            preset = None;
        }
        if preset != self.preset {
            if let Some(i) = preset {
                match TransferFunction::from_json(PRESETS[i].1, PRESETS[i].0) {
                    Ok(tf) => s.tf = tf,
                    Err(e) => self.message = Some((format!("{e}"), true)),
                }
            }
            self.preset = preset;
        }
        let histogram = self.output.histogram.clone();
        if self.tf_editor.show(ui, &mut s.tf, &histogram) {
            self.preset = None;
        }
        ui.horizontal(|ui| {
            if ui.button("Load...").clicked() {
                self.open_dialog(Purpose::LoadTf);
            }
            if ui.button("Save...").clicked() {
                self.open_dialog(Purpose::SaveTf);
            }
        });
        if s.tf.validate().is_ok() && Some(&s) != self.render.as_ref() {
            self.set_render(s);
        }
    }

    pub(super) fn recon_controls(&mut self, ui: &mut egui::Ui) {
        let Some(mut p) = self.recon else { return };
        let before = p;
        let mut held = false;
        ui.heading("Reconstruction");
        // Switching between PLUS's two interpolations keeps the rest of its settings.
        let plus = if let Method::Plus(pp) = p.method { pp } else { recon::PlusPaste::default() };
        let current = p.method.kind();
        egui::ComboBox::from_label("method").selected_text(current.label()).show_ui(ui, |ui| {
            for k in MethodKind::ALL {
                let r = ui
                    .selectable_label(current == k, k.label())
                    .on_hover_text(measured::long("method", measured::method_value(k)));
                if r.clicked() && current != k {
                    p.method = k.with_defaults(plus);
                }
            }
        });
        if let Some(m) = measured::short("method", measured::method_value(current)) {
            ui.weak(format!("{}: {m} (default parameters)", current.label()));
        }
        match &mut p.method {
            Method::Backward { max_gap_mm } => {
                held |= dragging(&ui.add(egui::Slider::new(max_gap_mm, 1.0..=40.0).text("max gap (mm)")));
            }
            Method::Octahedral(k) => {
                for (v, axis) in k.size_mm.iter_mut().zip(["lateral", "axial", "elevation"]) {
                    held |= dragging(&ui.add(egui::Slider::new(v, 0.5..=12.0).text(format!("kernel {axis} (mm)"))));
                }
            }
            Method::Plus(pp) => {
                ui.horizontal(|ui| {
                    ui.label("compounding");
                    for (c, n) in [
                        (recon::Compounding::Latest, "Latest"),
                        (recon::Compounding::Mean, "Mean"),
                        (recon::Compounding::Maximum, "Maximum"),
                    ] {
                        ui.selectable_value(&mut pp.compounding, c, n);
                    }
                });
            }
        }
        if !matches!(p.method, Method::Plus(_)) {
            ui.horizontal(|ui| {
                ui.label("update");
                let wa = matches!(p.policy, UpdatePolicy::WeightedAverage { .. });
                if ui.selectable_label(wa, "Weighted average").clicked() && !wa {
                    p.policy = UpdatePolicy::WeightedAverage { half_life_frames: 64.0 };
                }
                if ui.selectable_label(!wa, "Complete replace").clicked() && wa {
                    p.policy = UpdatePolicy::CompleteReplace { stale_after_frames: 30 };
                }
            });
            match &mut p.policy {
                UpdatePolicy::WeightedAverage { half_life_frames } => {
                    let slider = egui::Slider::new(half_life_frames, 1.0..=10_000.0).logarithmic(true);
                    held |= dragging(&ui.add(slider.text("half-life (frames)")));
                }
                UpdatePolicy::CompleteReplace { stale_after_frames } => {
                    let slider = egui::Slider::new(stale_after_frames, 1..=10_000).logarithmic(true);
                    held |= dragging(&ui.add(slider.text("stale after (frames)")));
                }
            }
        }
        // A reconstruction change clears the volume: sent once the slider is let go.
        if p != before {
            self.recon = Some(p);
        }
        if !held && self.recon_sent != self.recon {
            if let Some(p) = self.recon {
                self.send(SettingsChange::Recon(Box::new(p)));
                self.recon_sent = Some(p);
            }
        }
        if let Some(g) = self.output.grid {
            let cur = g.spacing_mm.x;
            egui::ComboBox::from_label("spacing").selected_text(format!("{cur} mm")).show_ui(ui, |ui| {
                for sp in SPACINGS_MM {
                    let label = match measured::short("spacing_mm", &sp.to_string()) {
                        Some(m) => format!("{sp} mm  ({m})"),
                        None => format!("{sp} mm"),
                    };
                    if ui.selectable_label((cur - sp).abs() < 1e-9, label).clicked() && (cur - sp).abs() > 1e-9 {
                        match g.respaced(sp) {
                            Ok(ng) => {
                                self.send(SettingsChange::Regrid(Box::new(ng)));
                                self.prefs.spacing_mm = sp;
                            }
                            Err(e) => self.message = Some((format!("spacing {sp} mm: {e}"), true)),
                        }
                    }
                }
            });
            ui.label(format!(
                "grid {} x {} x {} = {:.1} M voxels",
                g.dims[0],
                g.dims[1],
                g.dims[2],
                g.voxel_count() as f64 / 1e6
            ));
        }
        if matches!(p.method, Method::Octahedral(_)) {
            ui.weak("the kernel does not keep up with 30 frames/s on 2 cores; frames are merged");
        }
    }
}
