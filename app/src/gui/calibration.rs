//! The Calibration window (Calibrate menu): the temporal calibration (a PLUS video buffer and tracker buffer)
//! and the spatial one (a phantom config and a PLUS probe calibration's points) run on a
//! `calibration` thread from files the user picks; their results and errors shown; and
//! either applied to the live pipeline (`SettingsChange::Calibration`: the frames after it
//! are posed with it, and a recording keeps it).

use std::path::PathBuf;

use crossbeam_channel::{bounded, Receiver};
use eframe::egui;

use super::files::Purpose;
use super::EchoApp;

/// The input files, in the order of [`Purpose::Calibration`]'s index.
pub const INPUTS: [&str; 6] = [
    "video buffer",
    "tracker buffer",
    "phantom config",
    "points or a phantom sweep",
    "or a recorded session",
    "or a calibration file",
];

/// The index of the recorded session among [`INPUTS`] (a recording the window's app just
/// finished is put there).
pub const SESSION: usize = 4;

/// What a finished calibration gives.
#[derive(Clone, Debug)]
pub enum Outcome {
    /// A temporal calibration.
    Temporal {
        /// The tracker's lag, s (PLUS's sign).
        tracker_lag_secs: f64,
        /// The result in words.
        summary: String,
    },
    /// A spatial calibration.
    Spatial {
        /// Image -> Probe.
        probe_from_image: geom::Mat4,
        /// The result in words.
        summary: String,
    },
}

/// The Calibration window's state.
#[derive(Default)]
pub struct CalibrationState {
    /// The window is shown.
    pub open: bool,
    /// The files picked, by [`INPUTS`] index.
    pub inputs: [Option<PathBuf>; 6],
    /// A calibration running on its thread.
    running: Option<(&'static str, Receiver<Result<Outcome, String>>)>,
    /// The last results (temporal, spatial) and the last error.
    pub temporal: Option<(f64, String)>,
    /// See `temporal`.
    pub spatial: Option<(geom::Mat4, String)>,
    /// See `temporal`.
    pub error: Option<String>,
}

impl CalibrationState {
    /// True while a calibration runs.
    pub fn running(&self) -> bool {
        self.running.is_some()
    }

    /// Runs `job` on a `calibration` thread.
    fn start(&mut self, what: &'static str, job: impl FnOnce() -> Result<Outcome, String> + Send + 'static) {
        let (tx, rx) = bounded(1);
        let spawned = std::thread::Builder::new().name("calibration".into()).spawn(move || {
            let _ = tx.send(job());
        });
        match spawned {
            Ok(_) => {
                self.error = None;
                self.running = Some((what, rx));
            }
            Err(e) => self.error = Some(format!("{what}: could not start its thread: {e}")),
        }
    }

    /// Takes a finished calibration's result.
    pub fn poll(&mut self) {
        let Some((what, rx)) = &self.running else { return };
        let what = *what;
        let result = match rx.try_recv() {
            Ok(r) => r,
            Err(crossbeam_channel::TryRecvError::Empty) => return,
            Err(crossbeam_channel::TryRecvError::Disconnected) => Err("its thread ended without a result".into()),
        };
        self.running = None;
        match result {
            Ok(Outcome::Temporal { tracker_lag_secs, summary }) => self.temporal = Some((tracker_lag_secs, summary)),
            Ok(Outcome::Spatial { probe_from_image, summary }) => self.spatial = Some((probe_from_image, summary)),
            Err(e) => self.error = Some(format!("{what}: {e}")),
        }
    }
}

impl EchoApp {
    /// The Calibration window (from the Calibrate menu).
    pub(super) fn calibration_panel(&mut self, ui: &mut egui::Ui) {
        ui.set_min_width(420.0);
        ui.strong("Temporal: the tracker's lag (probe moved up and down over a flat reflector)");
        self.input_row(ui, 0);
        self.input_row(ui, 1);
        self.input_row(ui, SESSION);
        let c = &mut self.calibration;
        let source = match &c.inputs {
            [_, _, _, _, Some(s), _] => Some(calib::files::TemporalSource::Session(s.clone())),
            [Some(v), Some(t), ..] => {
                Some(calib::files::TemporalSource::Buffers { video: v.clone(), tracker: t.clone() })
            }
            _ => None,
        };
        let ready = source.is_some() && !c.running();
        let run = ui.add_enabled(ready, egui::Button::new("Run temporal calibration"));
        let clicked =
            run.on_hover_text("from the recorded session when one is chosen, else from the two buffers").clicked();
        if let (true, Some(source)) = (clicked, source) {
            c.start("temporal calibration", move || {
                let params = calib::temporal::TemporalParams::default();
                let r = calib::files::temporal_from(&source, &params).map_err(|e| e.to_string())?;
                Ok(Outcome::Temporal { tracker_lag_secs: r.tracker_lag_secs, summary: r.summary() })
            });
        }
        if let Some((_, s)) = &c.temporal {
            ui.label(s);
        }
        ui.separator();
        ui.strong("Spatial: Image -> Probe (N-wire phantom points and poses)");
        self.input_row(ui, 2);
        self.input_row(ui, 3);
        let c = &mut self.calibration;
        let ready = c.inputs[2].is_some() && c.inputs[3].is_some() && !c.running();
        if ui.add_enabled(ready, egui::Button::new("Run spatial calibration")).clicked() {
            let (config, points) = (c.inputs[2].clone().unwrap_or_default(), c.inputs[3].clone().unwrap_or_default());
            c.start("spatial calibration", move || {
                let (r, _) = calib::files::spatial_from(&config, &points).map_err(|e| e.to_string())?;
                let summary = format!(
                    "{:.4} x {:.4} mm per pixel; 3-D error {:.3} mm (calibration, {} frames), {:.3} mm (validation, {} frames)",
                    r.pixel_mm[0],
                    r.pixel_mm[1],
                    r.calibration.mean_3d_mm,
                    r.calibration.frames,
                    r.validation.mean_3d_mm,
                    r.validation.frames
                );
                Ok(Outcome::Spatial { probe_from_image: r.probe_from_image, summary })
            });
        }
        if let Some((_, s)) = &c.spatial {
            ui.label(s);
        }
        self.input_row(ui, FRAGMENT);
        let c = &mut self.calibration;
        let load = ui.add_enabled(c.inputs[FRAGMENT].is_some(), egui::Button::new("Take its Image -> Probe"));
        if load.on_hover_text("a PLUS config or the fragment `calibrate spatial --out` writes").clicked() {
            let path = c.inputs[FRAGMENT].clone().unwrap_or_default();
            match image_to_probe_of(&path) {
                Ok(m) => c.spatial = Some((m, format!("Image -> Probe from {}", path.display()))),
                Err(e) => c.error = Some(e),
            }
        }
        if let Some((m, latency)) = self.prefs.calibration {
            if ui.button(format!("Use the calibration applied last (latency {latency:+.4} s)")).clicked() {
                let c = &mut self.calibration;
                c.spatial = Some((m, "Image -> Probe applied last".into()));
                c.temporal = Some((-latency, "latency applied last".into()));
            }
        }
        ui.separator();
        if let Some((what, _)) = &self.calibration.running {
            ui.horizontal(|ui| {
                ui.spinner();
                ui.label(format!("{what} running"));
            });
        }
        if let Some(e) = &self.calibration.error {
            ui.colored_label(egui::Color32::from_rgb(255, 120, 100), e);
        }
        let results = self.calibration.temporal.is_some() || self.calibration.spatial.is_some();
        let apply = ui.add_enabled(results && self.engine.is_some(), egui::Button::new("Apply to the live pipeline"));
        if apply.on_hover_text("the frames from now on are posed with it; a recording keeps it").clicked() {
            self.apply_calibration();
        }
    }

    fn input_row(&mut self, ui: &mut egui::Ui, k: usize) {
        ui.horizontal(|ui| {
            let name = self.calibration.inputs[k]
                .as_ref()
                .and_then(|p| p.file_name())
                .map_or("(none)".to_string(), |n| n.to_string_lossy().into_owned());
            ui.label(format!("{}: {name}", INPUTS[k]));
            if ui.small_button("choose...").clicked() {
                self.open_dialog(Purpose::Calibration(k));
            }
        });
    }

    /// Sends the results as the pipeline's calibration: the spatial result's Image ->
    /// Probe and the temporal result's latency (PLUS's lag, negated: a frame at `t` takes
    /// the tracker's pose at `t + lag`), each in place of the one in use where it is known.
    pub(super) fn apply_calibration(&mut self) {
        let Some(engine) = &self.engine else { return };
        let (mut probe_from_image, mut latency_secs) = engine.calibration();
        if let Some((m, _)) = &self.calibration.spatial {
            probe_from_image = *m;
        }
        if let Some((lag, _)) = &self.calibration.temporal {
            latency_secs = -lag;
        }
        self.send(engine::SettingsChange::Calibration { probe_from_image, latency_secs });
        self.prefs.calibration = Some((probe_from_image, latency_secs));
        self.message = Some((format!("calibration applied (latency {latency_secs:+.4} s)"), false));
    }
}

/// The index of the calibration file among [`INPUTS`].
pub const FRAGMENT: usize = 5;

/// The Image -> Probe of a PLUS config or calibration fragment.
fn image_to_probe_of(path: &std::path::Path) -> Result<geom::Mat4, String> {
    let config = formats::PlusConfig::read(path).map_err(|e| e.to_string())?;
    let m = config.transforms.iter().find(|(n, _)| n.from == "Image" && n.to == "Probe").map(|t| t.1);
    let m = m.ok_or_else(|| format!("{}: no <Transform From=\"Image\" To=\"Probe\">", path.display()))?;
    engine::change::check_calibration(&m, 0.0).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(m)
}
