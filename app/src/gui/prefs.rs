//! Settings kept between runs (eframe storage, one JSON string): the renderer's choices,
//! the transfer function, the reconstruction choices and what the views show. The camera
//! is not kept: it depends on the grid of the source the next run opens.

use recon::{Method, OctahedralKernel, ReconParams, UpdatePolicy};
use render::{CacheKind, Clipping, CompositeMode, Material, RenderSettings, Shading, TransferFunction};
use serde::{Deserialize, Serialize};

/// The storage key.
pub const KEY: &str = "echo3d.prefs";

/// What is kept.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Prefs {
    /// `over`, `additive`, `mip`.
    pub mode: String,
    /// Phong material, or `None` for the value LUT.
    pub phong: Option<[f32; 4]>,
    /// Ray-cache arity (0 = linear).
    pub arity: usize,
    /// `none`, `cyrus-beck`, `d-buffer`.
    pub clipping: String,
    /// Ray step, voxels.
    pub step_voxels: f64,
    /// Image width and height, pixels.
    pub image_px: [usize; 2],
    /// The transfer function.
    pub tf: TransferFunction,
    /// `backward`, `octahedral`, `nn`, `linear`.
    pub method: String,
    /// Octahedral kernel widths, mm.
    pub kernel_mm: [f64; 3],
    /// Backward mapping: widest gap interpolated across, mm.
    pub max_gap_mm: f64,
    /// `weighted-average` or `complete-replace`.
    pub policy: String,
    /// Half-life (weighted average) or stale-after (complete replace), frames.
    pub policy_frames: f32,
    /// Live grid spacing, mm.
    pub spacing_mm: f64,
    /// Show the undersampling overlay.
    pub overlay: bool,
    /// Draw the probe's slice in the 3-D view.
    pub slice: bool,
    /// Folder the file dialogs open in.
    pub folder: Option<std::path::PathBuf>,
}

impl Default for Prefs {
    fn default() -> Self {
        Prefs {
            mode: "over".into(),
            phong: None,
            arity: 4,
            clipping: "d-buffer".into(),
            step_voxels: 1.0,
            image_px: [256, 256],
            tf: TransferFunction::default(),
            method: "backward".into(),
            kernel_mm: OctahedralKernel::default().size_mm,
            max_gap_mm: 10.0,
            policy: "weighted-average".into(),
            policy_frames: 64.0,
            spacing_mm: 1.0,
            overlay: false,
            slice: true,
            folder: None,
        }
    }
}

impl Prefs {
    /// Reads the stored JSON (defaults for anything missing or unreadable).
    pub fn from_json(text: &str) -> Self {
        match serde_json::from_str::<Prefs>(text) {
            Ok(p) if p.tf.validate().is_ok() => p,
            Ok(p) => Prefs { tf: TransferFunction::default(), ..p },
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
        self.mode = match s.mode {
            CompositeMode::Over => "over",
            CompositeMode::Additive => "additive",
            CompositeMode::Mip => "mip",
        }
        .into();
        self.phong = match s.shading {
            Shading::Value => None,
            Shading::Phong(m) => Some([m.ambient, m.diffuse, m.specular, m.power]),
        };
        self.arity = match s.cache {
            CacheKind::Linear => 0,
            CacheKind::Hierarchical { arity } => arity,
        };
        self.clipping = match s.clipping {
            Clipping::None => "none",
            Clipping::CyrusBeck => "cyrus-beck",
            Clipping::DBuffer => "d-buffer",
        }
        .into();
        self.step_voxels = s.step_voxels;
        self.image_px = [s.camera.width, s.camera.height];
        self.tf = s.tf.clone();
    }

    /// `s` with the kept choices applied (its camera keeps its view; the image size and
    /// aspect come from the prefs).
    pub fn apply_render(&self, s: &RenderSettings) -> RenderSettings {
        let mut out = s.clone();
        out.mode = match self.mode.as_str() {
            "additive" => CompositeMode::Additive,
            "mip" => CompositeMode::Mip,
            _ => CompositeMode::Over,
        };
        out.shading = match self.phong {
            Some([ambient, diffuse, specular, power]) => Shading::Phong(Material { ambient, diffuse, specular, power }),
            None => Shading::Value,
        };
        out.cache = match self.arity {
            0 => CacheKind::Linear,
            a => CacheKind::Hierarchical { arity: a.clamp(2, 16) },
        };
        out.clipping = match self.clipping.as_str() {
            "none" => Clipping::None,
            "cyrus-beck" => Clipping::CyrusBeck,
            _ => Clipping::DBuffer,
        };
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
        self.method = p.method.name().into();
        match p.method {
            Method::Octahedral(k) => self.kernel_mm = k.size_mm,
            Method::Backward { max_gap_mm } => self.max_gap_mm = max_gap_mm,
            Method::Plus(_) => {}
        }
        match p.policy {
            UpdatePolicy::WeightedAverage { half_life_frames } => {
                self.policy = "weighted-average".into();
                self.policy_frames = half_life_frames;
            }
            UpdatePolicy::CompleteReplace { stale_after_frames } => {
                self.policy = "complete-replace".into();
                self.policy_frames = stale_after_frames as f32;
            }
        }
    }

    /// `p` with the kept choices applied.
    pub fn apply_recon(&self, p: &ReconParams) -> ReconParams {
        let mut out = *p;
        out.method = match self.method.as_str() {
            "octahedral" => Method::Octahedral(OctahedralKernel {
                size_mm: self.kernel_mm.map(|v| if v.is_finite() { v.clamp(0.5, 20.0) } else { 3.0 }),
                ..OctahedralKernel::default()
            }),
            "nn" => Method::Plus(recon::PlusPaste::default()),
            "linear" => {
                Method::Plus(recon::PlusPaste { interpolation: recon::Interpolation::Linear, ..Default::default() })
            }
            _ => Method::Backward { max_gap_mm: if self.max_gap_mm > 0.0 { self.max_gap_mm } else { 10.0 } },
        };
        let frames =
            if self.policy_frames.is_finite() && self.policy_frames >= 1.0 { self.policy_frames } else { 64.0 };
        out.policy = match self.policy.as_str() {
            "complete-replace" => UpdatePolicy::CompleteReplace { stale_after_frames: frames as u32 },
            _ => UpdatePolicy::WeightedAverage { half_life_frames: frames },
        };
        out
    }
}
