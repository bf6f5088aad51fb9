//! The one vocabulary of settings changes: what the UI sends the worker
//! ([`Command::Change`](crate::Command::Change)) and what a session records, and the one
//! [`apply`] that the live worker and the replays both call. `apply` changes the state
//! (settings, volume, objects) and says what must be drawn again; each caller draws it its
//! own way (the worker with a preview and cancellation, a replay at once).

use geom::Grid;
use recon::{ReconParams, Reconstructor};
use render::geometry::Geometry;
use render::RenderSettings;
use serde::{Deserialize, Serialize};

use crate::incremental::Incremental;

/// A settings change as recorded (the engine's commands that change the volume or image).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SettingsChange {
    /// New render settings.
    Render(Box<RenderSettings>),
    /// New reconstruction settings (the volume was cleared).
    Recon(Box<ReconParams>),
    /// A new grid (the volume was cleared).
    Regrid(Box<Grid>),
    /// Paused (true) or resumed.
    Pause(bool),
    /// The volume was cleared.
    Reset,
    /// New cutaways, highlights and polygons (the image only; the volume is unchanged).
    Geometry(Box<render::geometry::Geometry>),
    /// The probe's slice drawn at its depth with this colour, or not (`None`).
    SlicePolygon(Option<[f32; 4]>),
    /// The distance measurements now (all of them: a new one, or one deleted).
    Rulers(Vec<formats::markups::Ruler>),
    /// The probe's calibration from now on (`echo3d calibrate`, the GUI's Calibration
    /// window): Image -> Probe and the tracker's latency, s (a frame at `t` takes the pose
    /// at `t - latency`). The frames after it are posed with it; recorded frames carry
    /// their poses, so a replay is unchanged by it.
    Calibration {
        /// Image (pixels) -> Probe (mm).
        probe_from_image: geom::Mat4,
        /// The tracker's latency, s.
        latency_secs: f64,
    },
}

/// Why the worker could not carry out a command (published in [`Output::error`](crate::Output::error)).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CommandError {
    /// New reconstruction settings were refused; the old ones stay.
    #[error("reconstruction settings: {0}")]
    Recon(recon::ReconError),
    /// A new grid was refused; the old one stays.
    #[error("grid: {0}")]
    Grid(recon::ReconError),
    /// A calibration was refused; the old one stays.
    #[error("calibration: {0}")]
    Calibration(String),
}

/// What the volume and image are drawn with besides the core's own state: the render
/// settings asked for (the renderer takes them when the caller draws), the objects, the
/// probe's slice polygon and whether frames are inserted.
#[derive(Clone, Debug)]
pub struct Scene {
    /// Render settings asked for.
    pub settings: RenderSettings,
    /// Cutaways, highlights and polygons asked for (the probe's slice is not among them).
    pub objects: Geometry,
    /// Colour and opacity of the probe's slice drawn at its depth, when it is.
    pub slice_rgba: Option<[f32; 4]>,
    /// Frames are counted but not inserted.
    pub paused: bool,
    /// The distance measurements (drawn by the UI; recorded with the session).
    pub rulers: Vec<formats::markups::Ruler>,
}

/// What a change leaves to be drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Redraw {
    /// Nothing (a pause).
    Nothing,
    /// The image with the new [`Scene::settings`] (a reconfiguration).
    Settings,
    /// The new, empty volume: a new renderer and a full render.
    Volume,
    /// The objects (only the pixels they change).
    Geometry,
}

/// Applies `change` to the core and the scene without drawing, and says what to draw. A
/// reconstruction setting or grid that cannot be used is refused (nothing changes).
pub fn apply(change: &SettingsChange, core: &mut Incremental, scene: &mut Scene) -> Result<Redraw, CommandError> {
    Ok(match change {
        SettingsChange::Render(s) => {
            scene.settings = (**s).clone();
            Redraw::Settings
        }
        SettingsChange::Recon(p) => {
            let r = Reconstructor::new(*core.recon().grid(), **p).map_err(CommandError::Recon)?;
            core.set_recon_unrendered(r);
            Redraw::Volume
        }
        SettingsChange::Regrid(g) => {
            let r = Reconstructor::new(**g, *core.recon().params()).map_err(CommandError::Grid)?;
            core.set_recon_unrendered(r);
            Redraw::Volume
        }
        SettingsChange::Pause(p) => {
            scene.paused = *p;
            Redraw::Nothing
        }
        SettingsChange::Reset => {
            core.reset_unrendered();
            Redraw::Volume
        }
        SettingsChange::Geometry(g) => {
            scene.objects = (**g).clone();
            Redraw::Geometry
        }
        SettingsChange::SlicePolygon(rgba) => {
            scene.slice_rgba = *rgba;
            Redraw::Geometry
        }
        SettingsChange::Rulers(r) => {
            scene.rulers = r.clone();
            Redraw::Nothing
        }
        SettingsChange::Calibration { probe_from_image, latency_secs } => {
            check_calibration(probe_from_image, *latency_secs).map_err(CommandError::Calibration)?;
            Redraw::Nothing
        }
    })
}

/// Draws what [`apply`] left at once, without the probe's slice (a replay's way): the new
/// settings reconfigure, a new volume is rebuilt and rendered, the objects recomposite.
pub fn redraw_now(redraw: Redraw, core: &mut Incremental, scene: &Scene) {
    match redraw {
        Redraw::Nothing => {}
        Redraw::Settings => {
            core.reconfigure(scene.settings.clone());
        }
        Redraw::Volume => {
            core.rebuild(scene.settings.clone());
        }
        Redraw::Geometry => {
            core.set_geometry(scene.objects.clone());
        }
    }
}

/// A recorded change as a replay on this machine applies it: the reconstruction on
/// `threads` threads (results do not depend on them).
pub fn on_threads(change: &SettingsChange, threads: usize) -> SettingsChange {
    match change {
        SettingsChange::Recon(p) => SettingsChange::Recon(Box::new(ReconParams { threads, ..**p })),
        other => other.clone(),
    }
}

/// Largest latency a calibration may set, s.
pub const MAX_LATENCY_SECS: f64 = 10.0;

/// A calibration the sync thread can pose frames with: Image -> Probe affine and
/// invertible, the latency finite and within [`MAX_LATENCY_SECS`].
pub fn check_calibration(probe_from_image: &geom::Mat4, latency_secs: f64) -> Result<(), String> {
    probe_from_image.check_affine().map_err(|e| format!("Image -> Probe: {e}"))?;
    if probe_from_image.inverse().is_none() {
        return Err("Image -> Probe is singular".into());
    }
    if !(latency_secs.is_finite() && latency_secs.abs() <= MAX_LATENCY_SECS) {
        return Err(format!("latency {latency_secs} s is not within +-{MAX_LATENCY_SECS} s"));
    }
    Ok(())
}
