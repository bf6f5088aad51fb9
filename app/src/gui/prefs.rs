//! Settings kept between runs (eframe storage, one JSON string): the renderer's choices,
//! the transfer function, the reconstruction choices and what the views show, in the
//! render and reconstruction crates' own serialised vocabulary. The camera is not kept:
//! it depends on the grid of the source the next run opens.

use recon::{Method, MethodKind, OctahedralKernel, ReconParams, UpdatePolicy};
use render::{CacheKind, Clipping, CompositeMode, RenderSettings, Sampling, Shading, TransferFunction};
use serde::{Deserialize, Serialize};

/// The storage key.
pub const KEY: &str = "echo3d.prefs";

/// What is kept.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Prefs {
    /// Compositing.
    pub mode: CompositeMode,
    /// Shading (with its Phong material).
    pub shading: Shading,
    /// Ray cache.
    pub cache: CacheKind,
    /// Ray clipping.
    pub clipping: Clipping,
    /// Where ray samples come from.
    pub sampling: Sampling,
    /// Ray step, voxels.
    pub step_voxels: f64,
    /// Image width and height, pixels.
    pub image_px: [usize; 2],
    /// The transfer function.
    pub tf: TransferFunction,
    /// Reconstruction method.
    pub method: MethodKind,
    /// Octahedral kernel widths, mm.
    pub kernel_mm: [f64; 3],
    /// Backward mapping: widest gap interpolated across, mm.
    pub max_gap_mm: f64,
    /// Update policy of the paper's methods.
    pub policy: UpdatePolicy,
    /// Live grid spacing, mm.
    pub spacing_mm: f64,
    /// Show the undersampling overlay.
    pub overlay: bool,
    /// Draw the probe's slice in the 3-D view.
    pub slice: bool,
    /// Folder the file dialogs open in.
    pub folder: Option<std::path::PathBuf>,
    /// How the central area is divided (3-D only, 2 x 2, 1 + 3).
    pub layout: super::slices::Layout,
    /// Render the 3-D image at its view's own pixel size (else at `image_px`).
    pub fit_view: bool,
    /// Show the probe plane resliced from the volume beside the B-mode frame.
    pub probe_plane: bool,
    /// The calibration last applied (Image -> Probe, latency s), offered again by the
    /// Calibration window (not applied by itself: the next source may be another probe).
    pub calibration: Option<(geom::Mat4, f64)>,
}

impl Default for Prefs {
    fn default() -> Self {
        Prefs {
            mode: CompositeMode::default(),
            shading: Shading::default(),
            cache: CacheKind::default(),
            clipping: Clipping::default(),
            sampling: Sampling::default(),
            step_voxels: RenderSettings::DEFAULT_STEP_VOXELS,
            image_px: [256, 256],
            tf: TransferFunction::default(),
            method: Method::BACKWARD.kind(),
            kernel_mm: OctahedralKernel::default().size_mm,
            max_gap_mm: Method::DEFAULT_MAX_GAP_MM,
            policy: UpdatePolicy::default(),
            spacing_mm: 1.0,
            overlay: false,
            slice: true,
            folder: None,
            layout: Default::default(),
            fit_view: true,
            probe_plane: false,
            calibration: None,
        }
    }
}

impl Prefs {
    /// Reads the stored JSON (defaults for anything missing or unreadable; an invalid
    /// transfer function is replaced by the default one).
    pub fn from_json(text: &str) -> Self {
        match serde_json::from_str::<Prefs>(text) {
            Ok(p) if p.tf.validate().is_ok() => p,
            Ok(p) => {
                tracing::warn!("stored transfer function is invalid; using the default");
                Prefs { tf: TransferFunction::default(), ..p }
            }
            Err(e) => {
                tracing::warn!("stored settings not read ({e}); using defaults");
                Prefs::default()
            }
        }
    }

    /// The JSON stored.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    /// Takes the renderer's choices from `s` (not the camera position).
    pub fn set_render(&mut self, s: &RenderSettings) {
        self.mode = s.mode;
        self.shading = s.shading;
        self.cache = s.cache;
        self.clipping = s.clipping;
        self.sampling = s.sampling;
        self.step_voxels = s.step_voxels;
        self.image_px = [s.camera.width, s.camera.height];
        self.tf = s.tf.clone();
    }

    /// `s` with the kept choices applied (its camera keeps its view; the image size and
    /// aspect come from the prefs). Values out of range are not applied.
    pub fn apply_render(&self, s: &RenderSettings) -> RenderSettings {
        let mut out = s.clone();
        out.mode = self.mode;
        out.shading = self.shading;
        out.cache = CacheKind::from_arity(self.cache.arity()).unwrap_or_default();
        out.clipping = self.clipping;
        out.sampling = self.sampling;
        if self.step_voxels.is_finite() && self.step_voxels > 0.0 {
            out.step_voxels = self.step_voxels.clamp(0.1, 8.0);
        }
        if self.image_px.iter().all(|n| (16..=2048).contains(n)) {
            [out.camera.width, out.camera.height] = self.image_px;
        }
        out.tf = self.tf.clone();
        out
    }

    /// Takes the reconstruction choices from `p`.
    pub fn set_recon(&mut self, p: &ReconParams) {
        self.method = p.method.kind();
        match p.method {
            Method::Octahedral(k) => self.kernel_mm = k.size_mm,
            Method::Backward { max_gap_mm } => self.max_gap_mm = max_gap_mm,
            Method::Plus(_) => {}
        }
        self.policy = p.policy;
    }

    /// `p` with the kept choices applied (PLUS's two keep `p`'s other paste settings).
    pub fn apply_recon(&self, p: &ReconParams) -> ReconParams {
        let mut out = *p;
        let plus = if let Method::Plus(pp) = p.method { pp } else { recon::PlusPaste::default() };
        out.method = match self.method.with_defaults(plus) {
            Method::Octahedral(k) => Method::Octahedral(OctahedralKernel {
                size_mm: self.kernel_mm.map(|v| if v.is_finite() { v.clamp(0.5, 20.0) } else { 3.0 }),
                ..k
            }),
            Method::Backward { .. } => Method::Backward {
                max_gap_mm: if self.max_gap_mm > 0.0 { self.max_gap_mm } else { Method::DEFAULT_MAX_GAP_MM },
            },
            plus => plus,
        };
        out.policy = match self.policy {
            UpdatePolicy::WeightedAverage { half_life_frames }
                if half_life_frames.is_finite() && half_life_frames >= 1.0 =>
            {
                self.policy
            }
            UpdatePolicy::CompleteReplace { stale_after_frames } if stale_after_frames >= 1 => self.policy,
            _ => UpdatePolicy::default(),
        };
        out
    }
}
