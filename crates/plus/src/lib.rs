//! PLUS's volume reconstruction as a library, on `formats`' parsed files and `recon`'s
//! reconstructor: what PLUS's `vtkVolumeReconstructor` does around its paste, so a PLUS
//! sequence + PLUS config gives the volume PLUS gives, voxel for voxel.
//!
//! - [`frame_poses`]: ImageToReference per frame through PLUS's transform repository
//!   (config transforms first, each frame's transforms replacing the previous frame's,
//!   statuses combined by maximum), with the reasons frames are left out ([`SkipCounts`]).
//! - [`output_grid`]: PLUS's output extent from the clipped frame corners.
//! - [`recon_params`] and [`hole_fill`]: the `<VolumeReconstruction>` element as
//!   reconstruction settings, with an optional method override ([`recon::MethodKind`]).
//! - [`reconstruct`] / [`reconstruct_files`]: the whole offline reconstruction.
//!
//! This crate reads no flags and draws nothing; the app's `reconstruct`, `replay` and the
//! engine's replay source call it, and so do the PLUS reference tests.

mod poses;
mod reconstruct;

pub use poses::{frame_poses, FramePose, SkipCounts};
pub use reconstruct::{posed_frames, reconstruct, reconstruct_files, ReconstructReport};

use formats::PlusConfig;
use geom::{Grid, Vec3};
use recon::{HoleFill, ImageMask, MethodKind, ReconParams};

/// Why a PLUS reconstruction could not be done.
#[derive(Debug, thiserror::Error)]
pub enum PlusError {
    /// A file could not be read or written.
    #[error(transparent)]
    Format(#[from] formats::FormatError),
    /// The reconstruction refused its grid or settings.
    #[error(transparent)]
    Recon(#[from] recon::ReconError),
    /// PLUS's output grid could not be formed from the frames.
    #[error("output grid: {0}")]
    Grid(String),
    /// The config's hole filling would run past its bound.
    #[error("hole filling: {0}")]
    HoleFill(String),
    /// The frames are of a pixel type we do not reconstruct.
    #[error("frames of type {0} are not supported (MET_UCHAR, MET_USHORT and MET_FLOAT are)")]
    PixelType(&'static str),
}

/// The image mask of a PLUS config (clip rectangle and fan).
pub fn image_mask(config: &PlusConfig) -> ImageMask {
    let vr = &config.volume_reconstruction;
    ImageMask {
        clip_origin: vr.clip_rectangle_origin,
        clip_size: vr.clip_rectangle_size,
        fan: Some(recon::FanMask {
            angles_deg: vr.fan_angles_deg,
            origin_pixel: vr.fan_origin_pixel,
            radius_start_pixel: vr.fan_radius_start_pixel,
            radius_stop_pixel: vr.fan_radius_stop_pixel,
        }),
    }
}

/// PLUS's paste as the config describes it.
pub fn plus_paste(config: &PlusConfig) -> recon::PlusPaste {
    let vr = &config.volume_reconstruction;
    recon::PlusPaste {
        interpolation: vr.interpolation,
        optimization: vr.optimization,
        compounding: vr.compounding,
        mask: image_mask(config),
        pixel_rejection_threshold: vr.pixel_rejection_threshold,
    }
}

/// Reconstruction settings from a PLUS config: PLUS's paste as configured, or `method`
/// in its place (PLUS's two interpolations keep the config's compounding, arithmetic and
/// mask; the paper's methods use the config's mask and their default parameters).
pub fn recon_params(config: &PlusConfig, method: Option<MethodKind>, threads: usize) -> ReconParams {
    let paste = plus_paste(config);
    let method = match method {
        None => recon::Method::Plus(paste),
        Some(kind) => kind.with_defaults(paste),
    };
    ReconParams { mask: paste.mask, ..ReconParams::with_method(method, threads) }
}

/// PLUS's hole-filling elements of a config (empty when `FillHoles` is off).
pub fn hole_fill(config: &PlusConfig) -> Vec<HoleFill> {
    let vr = &config.volume_reconstruction;
    if !vr.fill_holes {
        return Vec::new();
    }
    vr.hole_filling
        .iter()
        .map(|e| match e.kind {
            formats::HoleFillingType::Stick => {
                HoleFill::Stick { length_limit: e.stick_length_limit, sticks_to_use: e.number_of_sticks_to_use }
            }
            formats::HoleFillingType::Gaussian | formats::HoleFillingType::GaussianAccumulation => HoleFill::Gaussian {
                size: e.size,
                stdev: e.stdev,
                min_known_ratio: e.minimum_known_voxels_ratio,
                by_accumulation: e.kind == formats::HoleFillingType::GaussianAccumulation,
            },
            formats::HoleFillingType::DistanceWeightInverse => {
                HoleFill::DistanceWeightInverse { size: e.size, min_known_ratio: e.minimum_known_voxels_ratio }
            }
            formats::HoleFillingType::NearestNeighbor => {
                HoleFill::NearestNeighbor { size: e.size, min_known_ratio: e.minimum_known_voxels_ratio }
            }
        })
        .collect()
}

/// PLUS's output grid: the clipped corners of every frame with a pose, at the config's
/// OutputSpacing (OutputOrigin / OutputExtent are overridden from the frames, as PLUS's
/// VolumeReconstructor does).
pub fn output_grid(config: &PlusConfig, width: usize, height: usize, poses: &[FramePose]) -> Result<Grid, PlusError> {
    let vr = &config.volume_reconstruction;
    let c = image_mask(config).clip_extent(width, height);
    if c[0] > c[1] || c[2] > c[3] {
        return Err(PlusError::Grid(format!(
            "ClipRectangleOrigin {:?} / ClipRectangleSize {:?} lies outside the {width} x {height} frames",
            vr.clip_rectangle_origin, vr.clip_rectangle_size
        )));
    }
    if poses.iter().all(|p| p.reference_from_image.is_none()) {
        let (image, reference) = (&vr.image_frame, &vr.reference_frame);
        let known: Vec<String> = config.transforms.iter().map(|(n, _)| n.to_string()).collect();
        return Err(PlusError::Grid(format!(
            "no frame has a valid {image}To{reference} transform (the config defines {}; each frame adds its \
             tracker transforms): check the config's {image}To... calibration and the frames' statuses",
            if known.is_empty() { "no transform".to_string() } else { known.join(", ") }
        )));
    }
    let mut pts = Vec::new();
    for m in poses.iter().filter_map(|p| p.reference_from_image.as_ref()) {
        for x in [c[0], c[1]] {
            for y in [c[2], c[3]] {
                pts.push(m.transform_point(Vec3::new(x as f64, y as f64, 0.0)));
            }
        }
    }
    if vr.output_origin_mm.is_some() || vr.output_extent.is_some() {
        tracing::info!("OutputOrigin/OutputExtent are overridden from the frames, as PLUS's VolumeReconstructor does");
    }
    let spacing = vr.output_spacing_mm;
    grid_from_points(&pts, Vec3::from_array(spacing)).map_err(|e| match e {
        PlusError::Grid(m) => PlusError::Grid(format!(
            "<VolumeReconstruction> OutputSpacing=\"{} {} {}\": {m}",
            spacing[0], spacing[1], spacing[2]
        )),
        other => other,
    })
}

/// PLUS's output grid (IGSIO since 2024) around `points`: origin = per-axis minimum,
/// extent = `round((max - min) / spacing)` rounded half away from zero, dims = extent + 1.
pub fn grid_from_points(points: &[Vec3], spacing_mm: Vec3) -> Result<Grid, PlusError> {
    if points.is_empty() {
        return Err(PlusError::Grid("no frame with a valid pose to take the extent from".into()));
    }
    let min = points.iter().fold(Vec3::new(f64::MAX, f64::MAX, f64::MAX), |m, &p| m.min(p));
    let max = points.iter().fold(Vec3::new(f64::MIN, f64::MIN, f64::MIN), |m, &p| m.max(p));
    let mut dims = [0usize; 3];
    for (a, d) in dims.iter_mut().enumerate() {
        let ext = ((max.get(a) - min.get(a)) / spacing_mm.get(a)).round();
        if !(ext.is_finite() && (0.0..4.0e9).contains(&ext)) {
            return Err(PlusError::Grid(format!("extent {ext} voxels along axis {a} is out of range")));
        }
        *d = ext as usize + 1;
    }
    Grid::new(min, spacing_mm, dims).map_err(|e| PlusError::Grid(e.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plus_extent_rounds_half_away() {
        let pts = [Vec3::new(0.0, 0.0, 0.0), Vec3::new(73.16, 52.655, 51.925)];
        let g = grid_from_points(&pts, Vec3::new(0.5, 0.5, 0.5)).expect("grid");
        // 146.32 -> 146, 105.31 -> 105, 103.85 -> 104 voxels of extent.
        assert_eq!(g.dims, [147, 106, 105]);
        assert_eq!(g.origin_mm, Vec3::ZERO);
        assert!(grid_from_points(&[], Vec3::new(0.5, 0.5, 0.5)).is_err());
    }

    fn bare_config() -> PlusConfig {
        PlusConfig {
            transforms: Vec::new(),
            volume_reconstruction: formats::VolumeReconstructionConfig::default(),
            has_volume_reconstruction: true,
            warnings: Vec::new(),
        }
    }

    #[test]
    fn a_clip_rectangle_outside_the_frames_is_an_error_not_an_empty_grid() {
        let mut config = bare_config();
        config.volume_reconstruction.clip_rectangle_origin = [900, 10];
        config.volume_reconstruction.clip_rectangle_size = [50, 50];
        let poses = [FramePose { number: 0, reference_from_image: Some(geom::Mat4::IDENTITY) }];
        let e = output_grid(&config, 820, 616, &poses).unwrap_err().to_string();
        assert!(e.contains("ClipRectangle") && e.contains("820 x 616"), "{e}");
    }

    #[test]
    fn no_valid_pose_names_the_missing_transform() {
        let config = bare_config();
        let poses = [FramePose { number: 0, reference_from_image: None }];
        let e = output_grid(&config, 8, 8, &poses).unwrap_err().to_string();
        assert!(e.contains("ImageToReference") && e.contains("no transform"), "{e}");
    }

    #[test]
    fn method_override_keeps_the_configs_paste_settings() {
        let mut config = PlusConfig {
            transforms: Vec::new(),
            volume_reconstruction: formats::VolumeReconstructionConfig::default(),
            has_volume_reconstruction: true,
            warnings: Vec::new(),
        };
        config.volume_reconstruction.compounding = formats::Compounding::Maximum;
        let p = recon_params(&config, Some(MethodKind::Linear), 1);
        match p.method {
            recon::Method::Plus(pp) => {
                assert_eq!(pp.interpolation, recon::Interpolation::Linear);
                assert_eq!(pp.compounding, recon::Compounding::Maximum);
            }
            other => panic!("expected PLUS's paste, got {other:?}"),
        }
        assert_eq!(recon_params(&config, Some(MethodKind::Backward), 1).method, recon::Method::BACKWARD);
        assert_eq!(recon_params(&config, None, 1).method, recon::Method::Plus(plus_paste(&config)));
    }
}
