//! `reconstruct`: a PLUS sequence + PLUS config -> a volume, the way PLUS's
//! VolumeReconstructor does it (transform chain, statuses, output extent, paste order,
//! hole filling), with our own methods selectable in place of PLUS's paste.

use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Context};
use formats::{ElementType, PlusConfig, RawImage, Sequence, TransformRepository, TransformStatus};
use geom::{Mat4, Vec3};
use recon::{Frame, Grid, HoleFill, ImageMask, Method, ReconParams, Reconstructor, Sample};

/// Which method `--method` asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum MethodArg {
    /// PLUS nearest-neighbour paste.
    Nn,
    /// PLUS trilinear paste.
    Linear,
    /// The paper's octahedral-kernel forward mapping.
    Octahedral,
    /// The paper's backward mapping between the last two slices.
    Backward,
}

/// Why frames were left out.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SkipCounts {
    /// The ImageToReference chain's status was not OK (or the chain was missing).
    pub invalid_transform: u64,
    /// A transform in the frame had no `...TransformStatus` field.
    pub missing_status: u64,
    /// `ImageStatus` was not OK.
    pub image_status: u64,
    /// A tracker transform was NaN or not rigid.
    pub bad_pose: u64,
}

impl SkipCounts {
    fn total(&self) -> u64 {
        self.invalid_transform + self.missing_status + self.image_status + self.bad_pose
    }
}

/// One frame's ImageToReference, or why it has none.
pub struct FramePose {
    /// Frame number in the file.
    pub index: usize,
    /// Pixel (i, j, 0) to reference mm.
    pub reference_from_image: Option<Mat4>,
}

/// Walks the frames in order through PLUS's transform repository: config transforms
/// first, each frame's transforms replacing the previous frame's (a transform absent from
/// a frame keeps its last value), statuses combined by maximum.
pub fn frame_poses(
    config: &PlusConfig,
    seq: &Sequence,
    skips: &mut SkipCounts,
    warnings: &mut Vec<String>,
) -> Vec<FramePose> {
    let vr = &config.volume_reconstruction;
    let mut repo = TransformRepository::new();
    for (name, m) in &config.transforms {
        repo.set(name.clone(), *m, TransformStatus::Ok);
    }
    let mut out = Vec::with_capacity(seq.frames.len());
    for f in &seq.frames {
        let mut pose = None;
        let mut missing = false;
        let mut bad = None;
        for (name, m, status) in &f.fields.transforms {
            match status {
                None => missing = true,
                Some(s) => {
                    if *s == TransformStatus::Ok {
                        if let Err(e) = m.check_rigid(1e-3) {
                            bad = Some(format!("frame {}: {name}: {e}", f.index));
                        }
                    }
                    repo.set(name.clone(), *m, *s);
                }
            }
        }
        if missing {
            skips.missing_status += 1;
        } else if !f.fields.image_ok {
            skips.image_status += 1;
        } else {
            match repo.get(&vr.image_frame, &vr.reference_frame) {
                Some((m, TransformStatus::Ok)) => {
                    if let Some(b) = bad {
                        skips.bad_pose += 1;
                        warnings.push(b);
                    } else {
                        pose = Some(m);
                    }
                }
                _ => skips.invalid_transform += 1,
            }
        }
        out.push(FramePose { index: f.index, reference_from_image: pose });
    }
    out
}

/// The image mask of a PLUS config.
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

/// Reconstruction settings from a PLUS config and an optional method override.
pub fn recon_params(config: &PlusConfig, method: Option<MethodArg>, threads: usize) -> ReconParams {
    let vr = &config.volume_reconstruction;
    let mask = image_mask(config);
    let interpolation = match vr.interpolation {
        formats::Interpolation::NearestNeighbor => recon::Interpolation::NearestNeighbor,
        formats::Interpolation::Linear => recon::Interpolation::Linear,
    };
    let paste = recon::PlusPaste {
        interpolation,
        optimization: match vr.optimization {
            formats::Optimization::None => recon::Optimization::None,
            formats::Optimization::Partial => recon::Optimization::Partial,
            formats::Optimization::Full => recon::Optimization::Full,
        },
        compounding: match vr.compounding {
            formats::CompoundingMode::Latest => recon::Compounding::Latest,
            formats::CompoundingMode::Mean => recon::Compounding::Mean,
            formats::CompoundingMode::Maximum => recon::Compounding::Maximum,
        },
        mask,
        pixel_rejection_threshold: vr.pixel_rejection_threshold,
    };
    let method = match method {
        None => Method::Plus(paste),
        Some(MethodArg::Nn) => {
            Method::Plus(recon::PlusPaste { interpolation: recon::Interpolation::NearestNeighbor, ..paste })
        }
        Some(MethodArg::Linear) => {
            Method::Plus(recon::PlusPaste { interpolation: recon::Interpolation::Linear, ..paste })
        }
        Some(MethodArg::Octahedral) => Method::Octahedral(recon::OctahedralKernel::default()),
        Some(MethodArg::Backward) => Method::Backward { max_gap_mm: 10.0 },
    };
    ReconParams { method, mask, policy: recon::UpdatePolicy::default(), threads }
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

/// PLUS's output grid: the clipped frame corners of every valid frame at OutputSpacing.
pub fn plus_grid(config: &PlusConfig, seq: &Sequence, poses: &[FramePose]) -> anyhow::Result<Grid> {
    let vr = &config.volume_reconstruction;
    let c = image_mask(config).clip_extent(seq.width, seq.height);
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
    Ok(Grid::plus_from_points(&pts, Vec3::from_array(vr.output_spacing_mm))?)
}

/// What a reconstruction did.
#[derive(Clone, Debug)]
pub struct ReconstructReport {
    /// Frames in the file.
    pub frames: usize,
    /// Frames merged.
    pub frames_used: usize,
    /// Frames left out, by reason.
    pub skipped: SkipCounts,
    /// Frames passed over by SkipInterval.
    pub skipped_by_interval: usize,
    /// Method name.
    pub method: &'static str,
    /// Threads.
    pub threads: usize,
    /// The grid.
    pub grid: Grid,
    /// Time inserting frames, ms.
    pub insert_ms: f64,
    /// Time filling holes, ms.
    pub fill_ms: f64,
    /// Wall time of the whole command including file reading and writing, ms.
    pub total_ms: f64,
    /// Fraction of voxels with a non-zero value after hole filling.
    pub nonzero_fraction: f64,
    /// Fraction of voxels some frame reached (before hole filling).
    pub reached_fraction: f64,
    /// Holes filled.
    pub holes_filled: u64,
    /// Config and data warnings.
    pub warnings: Vec<String>,
}

impl ReconstructReport {
    /// The `--json` line.
    pub fn to_json(&self) -> serde_json::Value {
        let g = &self.grid;
        serde_json::json!({
            "command": "reconstruct",
            "method": self.method,
            "threads": self.threads,
            "frames": self.frames,
            "frames_used": self.frames_used,
            "frames_skipped": self.skipped.total(),
            "skipped": {
                "invalid_transform": self.skipped.invalid_transform,
                "missing_status": self.skipped.missing_status,
                "image_status": self.skipped.image_status,
                "bad_pose": self.skipped.bad_pose,
                "skip_interval": self.skipped_by_interval,
            },
            "grid": {"dims": g.dims, "origin_mm": g.origin_mm.to_array(), "spacing_mm": g.spacing_mm.to_array()},
            "insert_ms": self.insert_ms,
            "fill_ms": self.fill_ms,
            "total_ms": self.total_ms,
            "ms_per_frame": if self.frames_used > 0 { self.insert_ms / self.frames_used as f64 } else { 0.0 },
            "filled_voxel_fraction": self.nonzero_fraction,
            "reached_voxel_fraction": self.reached_fraction,
            "holes_filled": self.holes_filled,
            "warnings": self.warnings,
        })
    }
}

fn run_typed<T: Sample>(
    config: &PlusConfig,
    seq: &Sequence,
    samples: &[T],
    params: ReconParams,
    poses: &[FramePose],
    grid: Grid,
    report: &mut ReconstructReport,
) -> anyhow::Result<Vec<T>> {
    let mut rec = Reconstructor::<T>::new(grid, params)?;
    let skip = config.volume_reconstruction.skip_interval.max(1);
    let n = seq.width * seq.height;
    let t0 = Instant::now();
    let mut i = 0usize;
    while i < poses.len() {
        let p = &poses[i];
        if let Some(m) = p.reference_from_image {
            let frame = Frame {
                number: p.index as u32,
                width: seq.width,
                height: seq.height,
                pixels: &samples[i * n..(i + 1) * n],
                reference_from_image: m,
            };
            match rec.insert(&frame) {
                Ok(_) => report.frames_used += 1,
                Err(e) => {
                    report.skipped.bad_pose += 1;
                    report.warnings.push(e.to_string());
                }
            }
        }
        i += skip;
    }
    report.skipped_by_interval = poses.len() - poses.len().div_ceil(skip);
    report.insert_ms = t0.elapsed().as_secs_f64() * 1e3;
    report.reached_fraction = rec.buffer().coverage().fraction();
    let t1 = Instant::now();
    let (values, holes) = rec.filled(&hole_fill(config));
    report.fill_ms = t1.elapsed().as_secs_f64() * 1e3;
    report.holes_filled = holes;
    let nonzero = values.iter().filter(|v| v.to_f64() != 0.0).count();
    report.nonzero_fraction = nonzero as f64 / values.len().max(1) as f64;
    Ok(values)
}

/// Reconstructs `seq` with `config` (and an optional method override) into a volume.
pub fn reconstruct(
    config: &PlusConfig,
    seq: &Sequence,
    method: Option<MethodArg>,
    threads: usize,
) -> anyhow::Result<(RawImage, ReconstructReport)> {
    let t0 = Instant::now();
    let mut skipped = SkipCounts::default();
    let mut warnings = config.warnings.clone();
    if !config.has_volume_reconstruction {
        warnings.push("config has no <VolumeReconstruction> element: PLUS defaults used".into());
    }
    let poses = frame_poses(config, seq, &mut skipped, &mut warnings);
    let grid = plus_grid(config, seq, &poses).context("output grid")?;
    let params = recon_params(config, method, threads);
    let mut report = ReconstructReport {
        frames: seq.frames.len(),
        frames_used: 0,
        skipped,
        skipped_by_interval: 0,
        method: params.method.name(),
        threads,
        grid,
        insert_ms: 0.0,
        fill_ms: 0.0,
        total_ms: 0.0,
        nonzero_fraction: 0.0,
        reached_fraction: 0.0,
        holes_filled: 0,
        warnings,
    };
    let frame_samples = seq.width * seq.height;
    let first_channel = |bytes_per: usize| -> Vec<u8> {
        if seq.channels == 1 {
            return seq.pixels.clone();
        }
        seq.pixels.chunks_exact(bytes_per * seq.channels).flat_map(|px| px[..bytes_per].to_vec()).collect()
    };
    if seq.channels > 1 {
        report.warnings.push(format!("{} channels per pixel: only channel 0 is reconstructed", seq.channels));
    }
    let spacing = grid.spacing_mm.to_array();
    let origin = grid.origin_mm.to_array();
    let mut image = match seq.element {
        ElementType::U8 => {
            let px = first_channel(1);
            let values = run_typed::<u8>(config, seq, &px, params, &poses, grid, &mut report)?;
            RawImage::from_u8_volume(grid.dims, spacing, origin, values)
        }
        ElementType::F32 => {
            let px: Vec<f32> =
                first_channel(4).chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
            let values = run_typed::<f32>(config, seq, &px, params, &poses, grid, &mut report)?;
            RawImage::from_f32_volume(grid.dims, spacing, origin, &values)
        }
        other => bail!("frames of type {} are not supported (MET_UCHAR and MET_FLOAT are)", other.met_name()),
    };
    debug_assert_eq!(frame_samples * seq.frames.len(), seq.pixels.len() / seq.channels / seq.element.size());
    image.set_field("UltrasoundImageOrientation", "MFA");
    report.total_ms = t0.elapsed().as_secs_f64() * 1e3;
    Ok((image, report))
}

/// Reads the inputs, reconstructs, writes the output volume.
pub fn reconstruct_files(
    config_path: &Path,
    seq_path: &Path,
    out: &Path,
    method: Option<MethodArg>,
    threads: usize,
) -> anyhow::Result<ReconstructReport> {
    let t0 = Instant::now();
    let config = PlusConfig::read(config_path)?;
    let seq = formats::read_sequence(seq_path)?;
    let (image, mut report) = reconstruct(&config, &seq, method, threads)?;
    formats::write_image(out, &image)?;
    report.total_ms = t0.elapsed().as_secs_f64() * 1e3;
    Ok(report)
}
