//! What the user does besides editing settings: shortcuts, pause / reset, the home view
//! and mouse input on the 3-D view, the file dialogs' results (replay, TF load / save,
//! volume export, PNG), and the `--screenshot` request.

use std::path::PathBuf;

use crossbeam_channel::bounded;
use eframe::egui;
use engine::{Command, SettingsChange};
use render::CompositeMode;

use super::files::{self, FileDialog, Purpose};
use super::{save_window_png, view3d, EchoApp};
use engine::SourceSpec;

impl EchoApp {
    pub(super) fn toggle_pause(&mut self) {
        // The worker reports whether it is paused; the button and key flip that.
        self.send(SettingsChange::Pause(!self.output.paused));
    }

    pub(super) fn reset_volume(&mut self) {
        self.send(SettingsChange::Reset);
        self.message = Some(("volume cleared".into(), false));
    }

    pub(super) fn home_view(&mut self) {
        if let (Some(s), Some(g)) = (self.render.clone(), self.output.grid) {
            let mut s2 = s;
            s2.camera = view3d::home(&s2.camera, &g);
            self.set_render(s2);
        }
    }

    /// Starts recording the session to a new, dated file in the last folder used, or
    /// stops the recording under way (finished in the background).
    pub fn toggle_recording(&mut self) {
        let Some(engine) = &self.engine else {
            self.message = Some(("record: no source is running".into(), true));
            return;
        };
        if let Some(rx) = engine.stop_recording_in_background() {
            self.finishing = Some(rx);
            self.message = Some(("finishing the recording...".into(), false));
            return;
        }
        let path = self.folder().join(session_file_name(std::time::SystemTime::now()));
        match engine.start_recording(&path, formats::session::SessionCompression::default()) {
            Ok(()) => self.message = Some((format!("recording to {}", path.display()), false)),
            Err(e) => self.message = Some((format!("record: {e}"), true)),
        }
    }

    /// Restarts the replay at frame `index` of its timeline: the frames before it are
    /// inserted at once, then it goes on at its pace (the volume is what it was there).
    pub(super) fn seek(&mut self, ctx: &egui::Context, index: usize) {
        if let SourceSpec::Replay(p) = self.start.source.clone() {
            self.start_at = index;
            let config = self.start.config.clone();
            self.open(ctx, SourceSpec::Replay(p), config);
        }
    }

    pub(super) fn toggle_overlay(&mut self) {
        self.prefs.overlay = !self.prefs.overlay;
        self.send(Command::Overlay(self.prefs.overlay));
    }

    fn folder(&self) -> PathBuf {
        self.prefs.folder.clone().or_else(|| std::env::current_dir().ok()).unwrap_or_else(|| PathBuf::from("."))
    }

    pub(super) fn open_dialog(&mut self, purpose: Purpose) {
        let name = match purpose {
            Purpose::ExportVolume => "echo3d-volume.mha".to_string(),
            Purpose::SavePng => "echo3d-view.png".to_string(),
            Purpose::SaveTf => "transfer-function.json".to_string(),
            Purpose::ExportMarkups => "echo3d-measurements.mrk.json".to_string(),
            _ => String::new(),
        };
        self.dialog = Some(FileDialog::new(purpose, self.folder(), &name));
    }

    /// Asks the worker for the volume, then writes it on a helper thread.
    pub fn export_volume(&mut self, path: PathBuf) {
        if self.engine.is_none() {
            self.message = Some(("export: no source is running".into(), true));
            return;
        }
        let (tx, rx) = bounded(1);
        self.send(Command::Snapshot(tx));
        self.snapshot = Some((path, rx));
    }

    /// Saves the 3-D view (the rendered image, at its resolution) as PNG.
    pub fn save_view_png(&mut self, path: PathBuf) {
        let o = &self.output;
        if o.width == 0 {
            self.message = Some(("no image to save yet".into(), true));
            return;
        }
        self.pending.push(files::save_png(path, o.width, o.height, o.image.clone()));
    }

    pub(super) fn chosen(&mut self, ctx: &egui::Context, purpose: Purpose, path: PathBuf) {
        if let Some(dir) = path.parent() {
            self.prefs.folder = Some(dir.to_path_buf());
        }
        match purpose {
            Purpose::ReplaySequence if engine::sources::is_session(&path) => {
                // A session carries its calibration and settings: no config to ask for.
                self.message = Some((format!("replaying session {}", path.display()), false));
                self.open(ctx, SourceSpec::Replay(path), None);
            }
            Purpose::ReplaySequence => {
                self.replay_seq = Some(path);
                self.open_dialog(Purpose::ReplayConfig);
            }
            Purpose::ReplayConfig => {
                if let Some(seq) = self.replay_seq.take() {
                    self.message = Some((format!("replaying {}", seq.display()), false));
                    self.open(ctx, SourceSpec::Replay(seq), Some(path));
                }
            }
            Purpose::LoadTf => match files::load_tf(&path) {
                Ok(tf) => {
                    if let Some(mut s) = self.render.clone() {
                        s.tf = tf;
                        self.preset = None;
                        self.set_render(s);
                        self.message = Some((format!("transfer function loaded from {}", path.display()), false));
                    }
                }
                Err(e) => self.message = Some((format!("{e:#}"), true)),
            },
            Purpose::SaveTf => {
                if let Some(s) = &self.render {
                    self.pending.push(files::save_tf(path, s.tf.clone()));
                }
            }
            Purpose::ExportVolume => self.export_volume(path),
            Purpose::SavePng => self.save_view_png(path),
            Purpose::ExportMarkups => self.pending.push(files::export_markups(path, self.slices.rulers.clone())),
            Purpose::Calibration(k) => {
                if let Some(slot) = self.calibration.inputs.get_mut(k) {
                    *slot = Some(path);
                }
            }
        }
    }

    /// Keyboard shortcuts (not while a text field has the keyboard).
    pub(super) fn shortcuts(&mut self, ctx: &egui::Context) {
        use egui::{Key, Modifiers};
        let typing = ctx.egui_wants_keyboard_input();
        let pressed = |m: Modifiers, k: Key| ctx.input_mut(|i| i.consume_key(m, k));
        if pressed(Modifiers::COMMAND, Key::S) {
            self.open_dialog(Purpose::SavePng);
        }
        if pressed(Modifiers::COMMAND, Key::E) {
            self.open_dialog(Purpose::ExportVolume);
        }
        if pressed(Modifiers::COMMAND, Key::O) {
            self.open_dialog(Purpose::ReplaySequence);
        }
        if pressed(Modifiers::COMMAND, Key::R) {
            self.toggle_recording();
        }
        if typing {
            return;
        }
        let pressed = |k: Key| ctx.input_mut(|i| i.consume_key(Modifiers::NONE, k));
        if pressed(Key::Space) {
            self.toggle_pause();
        }
        if pressed(Key::R) {
            self.reset_volume();
        }
        if pressed(Key::M) {
            self.slices.placing = Some(Vec::new());
        }
        if pressed(Key::H) || pressed(Key::Home) {
            self.home_view();
        }
        if pressed(Key::U) {
            self.toggle_overlay();
        }
        if pressed(Key::L) {
            self.prefs.slice = !self.prefs.slice;
        }
        for (k, mode) in
            [(Key::Num1, CompositeMode::Over), (Key::Num2, CompositeMode::Additive), (Key::Num3, CompositeMode::Mip)]
        {
            if pressed(k) {
                if let Some(mut s) = self.render.clone() {
                    s.mode = mode;
                    self.set_render(s);
                }
            }
        }
    }

    pub(super) fn take_screenshot(&mut self, ctx: &egui::Context) {
        let rendering = self.rendering();
        let Some(shot) = &mut self.screenshot else { return };
        if shot.requested || self.output.metrics.inserted < shot.after_frames || rendering {
            return;
        }
        shot.requested = true;
        let (path, c) = (shot.path.clone(), ctx.clone());
        ctx.request_screenshot(move |image| {
            match save_window_png(&path, &image) {
                Ok(()) => eprintln!("screenshot saved to {}", path.display()),
                Err(e) => eprintln!("error: screenshot {}: {e:#}", path.display()),
            }
            c.send_viewport_cmd(egui::ViewportCommand::Close);
        });
    }

    /// With `--latency-json`: once enough slices are in, prints the latency of the last
    /// 256 frames (as the status bar shows it), the updates, the window frames drawn and
    /// the rendered-image pixels uploaded, as one JSON line; then closes the window.
    pub(super) fn latency_report(&mut self, ctx: &egui::Context) {
        let m = &self.output.metrics;
        let Some(r) = &mut self.report else { return };
        if r.printed || m.inserted < r.after_frames {
            return;
        }
        r.printed = true;
        let mut lat: Vec<f64> = m.recent_latency_ms.iter().copied().collect();
        lat.sort_by(f64::total_cmp);
        let pick = |q: f64| lat.get(((lat.len() as f64 - 1.0) * q).round() as usize).copied().unwrap_or(0.0);
        let secs = r.started.elapsed().as_secs_f64();
        let (width, height) = (self.output.width, self.output.height);
        println!(
            "{}",
            serde_json::json!({
                "window": true, "inserted": m.inserted, "merged": m.merged, "updates": m.updates,
                "latency_ms": {"p50": pick(0.5), "p99": pick(0.99), "max": lat.last().copied().unwrap_or(0.0), "frames": lat.len()},
                "elapsed_s": secs, "window_frames": self.painted - r.painted_at_start,
                "window_frames_per_s": (self.painted - r.painted_at_start) as f64 / secs.max(1e-9),
                "uploaded_px_per_update": self.tex.uploaded_px as f64 / m.updates.max(1) as f64,
                "image_px": width * height,
            })
        );
        ctx.send_viewport_cmd(egui::ViewportCommand::Close);
    }

    pub(super) fn view_input(&mut self, input: view3d::ViewInput) {
        let Some(mut s) = self.render.clone() else { return };
        if input.home {
            self.home_view();
            return;
        }
        let mut cam = s.camera;
        if input.orbit_deg != (0.0, 0.0) {
            cam = view3d::orbit(&cam, input.orbit_deg.0, input.orbit_deg.1);
        }
        if input.pan_px != (0.0, 0.0) {
            cam = view3d::pan(&cam, input.pan_px.0, input.pan_px.1);
        }
        if input.zoom != 1.0 {
            cam = view3d::zoom(&cam, input.zoom);
        }
        if cam != s.camera {
            s.camera = cam;
            self.set_render(s);
        }
    }
}

/// `echo3d-session-YYYYMMDD-HHMMSS.mcap` (UTC) for a recording started at `t`.
pub(super) fn session_file_name(t: std::time::SystemTime) -> String {
    let secs = t.duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs()) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("echo3d-session-{year:04}{month:02}{day:02}-{:02}{:02}{:02}.mcap", rem / 3600, (rem % 3600) / 60, rem % 60)
}
