//! Files from the GUI: a small file dialog (folders and matching files of one folder, or a
//! name to save as), and the writes that run off the UI thread (volume export, PNG
//! screenshot, TF JSON), each reporting back one line for the status bar.

use std::path::{Path, PathBuf};

use anyhow::Context;
use crossbeam_channel::{bounded, Receiver};
use eframe::egui;
use formats::RawImage;

/// What a dialog is for.
#[derive(Clone, Debug, PartialEq)]
pub enum Purpose {
    /// Open a PLUS sequence to replay.
    ReplaySequence,
    /// Open the PLUS config for the replay.
    ReplayConfig,
    /// Load a transfer function.
    LoadTf,
    /// Save the transfer function.
    SaveTf,
    /// Export the volume.
    ExportVolume,
    /// Save the 3-D view as PNG.
    SavePng,
    /// Export the distance measurements as a 3D Slicer markups file.
    ExportMarkups,
    /// An input of the Calibrate menu (`calibration::INPUTS` index).
    Calibration(usize),
}

impl Purpose {
    fn title(&self) -> &'static str {
        match self {
            Purpose::ReplaySequence => "Replay a PLUS sequence",
            Purpose::ReplayConfig => "PLUS config for the replay",
            Purpose::LoadTf => "Load a transfer function",
            Purpose::SaveTf => "Save the transfer function",
            Purpose::ExportVolume => "Export the volume",
            Purpose::SavePng => "Save the 3-D view",
            Purpose::ExportMarkups => "Export the measurements (.mrk.json)",
            Purpose::Calibration(0) => "Calibration: a PLUS video buffer (.igs.mha)",
            Purpose::Calibration(1) => "Calibration: a PLUS tracker buffer (.igs.mha)",
            Purpose::Calibration(2) => "Calibration: the phantom's PLUS config (.xml)",
            Purpose::Calibration(4) => "Calibration: a recorded session (.mcap)",
            Purpose::Calibration(5) => "Calibration: a PLUS config or calibration fragment (.xml)",
            Purpose::Calibration(3) => "Calibration: PLUS calibration points (.xml) or a phantom sweep (.igs.mha)",
            Purpose::Calibration(_) => "Calibration: a PLUS video buffer (.igs.mha)",
        }
    }

    fn saving(&self) -> bool {
        matches!(self, Purpose::SaveTf | Purpose::ExportVolume | Purpose::SavePng | Purpose::ExportMarkups)
    }

    /// File name endings offered.
    fn endings(&self) -> &'static [&'static str] {
        match self {
            Purpose::ReplaySequence => &[".igs.mha", ".igs.nrrd", ".mha", ".nrrd"],
            Purpose::ReplayConfig => &[".xml"],
            Purpose::LoadTf | Purpose::SaveTf => &[".json"],
            Purpose::ExportVolume => &[".mha", ".nrrd", ".mhd"],
            Purpose::SavePng => &[".png"],
            Purpose::ExportMarkups => &[".mrk.json"],
            Purpose::Calibration(0 | 1) => &[".igs.mha", ".mha"],
            Purpose::Calibration(4) => &[".mcap"],
            Purpose::Calibration(3) => &[".xml", ".igs.mha", ".igs.nrrd"],
            Purpose::Calibration(_) => &[".xml"],
        }
    }
}

/// An open file dialog.
#[derive(Clone, Debug)]
pub struct FileDialog {
    /// What it is for.
    pub purpose: Purpose,
    /// The folder shown.
    pub folder: PathBuf,
    /// The file name typed (saving) or picked.
    pub name: String,
    error: Option<String>,
    /// Saving over this existing file was asked once; asking again replaces it.
    confirm_overwrite: Option<PathBuf>,
}

impl FileDialog {
    /// A dialog in `folder`, proposing `name`.
    pub fn new(purpose: Purpose, folder: PathBuf, name: &str) -> Self {
        FileDialog { purpose, folder, name: name.into(), error: None, confirm_overwrite: None }
    }

    /// Shows the dialog; `Some(path)` once chosen, and `open` turns false on cancel.
    pub fn show(&mut self, ctx: &egui::Context, open: &mut bool) -> Option<PathBuf> {
        let mut chosen = None;
        let mut close = false;
        egui::Window::new(self.purpose.title()).collapsible(false).default_width(420.0).show(ctx, |ui| {
            ui.horizontal(|ui| {
                if ui.button("up").clicked() {
                    if let Some(p) = self.folder.parent() {
                        self.folder = p.to_path_buf();
                    }
                }
                let mut f = self.folder.display().to_string();
                if ui.text_edit_singleline(&mut f).changed() {
                    self.folder = PathBuf::from(f);
                }
            });
            let mut entries: Vec<(bool, String)> = match std::fs::read_dir(&self.folder) {
                Ok(rd) => rd
                    .filter_map(|e| e.ok())
                    .filter_map(|e| {
                        let name = e.file_name().to_string_lossy().into_owned();
                        let dir = e.file_type().ok()?.is_dir();
                        let shown = !name.starts_with('.')
                            && (dir || self.purpose.endings().iter().any(|s| name.to_lowercase().ends_with(s)));
                        shown.then_some((dir, name))
                    })
                    .collect(),
                Err(e) => {
                    ui.colored_label(egui::Color32::LIGHT_RED, format!("{}: {e}", self.folder.display()));
                    Vec::new()
                }
            };
            entries.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
            egui::ScrollArea::vertical().max_height(260.0).show(ui, |ui| {
                for (dir, name) in &entries {
                    let label = if *dir { format!("[{name}]") } else { name.clone() };
                    let r = ui.selectable_label(!dir && *name == self.name, label);
                    if r.clicked() {
                        if *dir {
                            self.folder = self.folder.join(name);
                        } else {
                            self.name = name.clone();
                        }
                    }
                    if r.double_clicked() && !dir {
                        chosen = Some(self.folder.join(name));
                    }
                }
            });
            ui.horizontal(|ui| {
                ui.label("file");
                ui.text_edit_singleline(&mut self.name);
            });
            if let Some(e) = &self.error {
                ui.colored_label(egui::Color32::LIGHT_RED, e);
            }
            ui.horizontal(|ui| {
                let verb = if self.purpose.saving() { "Save" } else { "Open" };
                if ui.button(verb).clicked() {
                    let p = self.folder.join(&self.name);
                    if self.name.is_empty() {
                        self.error = Some("type or pick a file name".into());
                    } else if !self.purpose.saving() && !p.is_file() {
                        self.error = Some(format!("{} is not a file", p.display()));
                    } else if self.purpose.saving() && p.exists() && self.confirm_overwrite.as_ref() != Some(&p) {
                        self.error = Some(format!("{} exists: Save again to replace it", p.display()));
                        self.confirm_overwrite = Some(p);
                    } else {
                        chosen = Some(p);
                    }
                }
                if ui.button("Cancel").clicked() {
                    close = true;
                }
            });
        });
        if close {
            *open = false;
        }
        chosen
    }
}

/// A write running on its own thread; its one-line result arrives on the receiver.
pub type Pending = Receiver<Result<String, String>>;

fn background(name: &str, job: impl FnOnce() -> anyhow::Result<String> + Send + 'static) -> Pending {
    let (tx, rx) = bounded(1);
    let spawned = std::thread::Builder::new().name(name.into()).spawn(move || {
        let _ = tx.send(job().map_err(|e| format!("{e:#}")));
    });
    if let Err(e) = spawned {
        let (tx, rx) = bounded(1);
        let _ = tx.send(Err(format!("starting thread {name}: {e}")));
        return rx;
    }
    rx
}

/// Writes the volume snapshot as `.mha`/`.mhd`/`.nrrd` (chosen by the name).
pub fn export_volume(path: PathBuf, snap: engine::VolumeSnapshot) -> Pending {
    background("export-volume", move || {
        let g = snap.grid;
        let mut image = RawImage::from_u8_volume(g.dims, g.spacing_mm.to_array(), g.origin_mm.to_array(), snap.values);
        image.set_field("ReconstructionMethod", snap.params.method.name());
        image.set_field("FramesInserted", snap.inserted.to_string());
        formats::write_image(&path, &image).with_context(|| format!("exporting the volume to {}", path.display()))?;
        Ok(format!("volume {}x{}x{} saved to {}", g.dims[0], g.dims[1], g.dims[2], path.display()))
    })
}

/// Writes an RGBA8 image as PNG.
pub fn save_png(path: PathBuf, width: usize, height: usize, rgba: Vec<u8>) -> Pending {
    background("save-png", move || {
        image::save_buffer(&path, &rgba, width as u32, height as u32, image::ColorType::Rgba8)
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(format!("{width}x{height} image saved to {}", path.display()))
    })
}

/// Writes the transfer function as JSON (the format `--tf` reads).
pub fn save_tf(path: PathBuf, tf: render::TransferFunction) -> Pending {
    background("save-tf", move || {
        let text = serde_json::to_string_pretty(&tf)?;
        std::fs::write(&path, text + "\n").with_context(|| format!("writing {}", path.display()))?;
        Ok(format!("transfer function saved to {}", path.display()))
    })
}

/// Writes the distance measurements as a 3D Slicer markups file.
pub fn export_markups(path: PathBuf, rulers: Vec<formats::markups::Ruler>) -> Pending {
    background("export-markups", move || {
        formats::markups::write_markups(&path, &rulers)?;
        Ok(format!("{} measurement(s) saved to {} (Slicer markups, LPS)", rulers.len(), path.display()))
    })
}

/// Reads a transfer function JSON file.
pub fn load_tf(path: &Path) -> anyhow::Result<render::TransferFunction> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(render::TransferFunction::from_json(&text, &path.display().to_string())?)
}
