//! The whole offline reconstruction: a PLUS sequence + config -> a volume, in file order,
//! with SkipInterval and hole filling, as PLUS's VolumeReconstructor does it.

use std::path::Path;
use std::time::Instant;

use formats::{ElementType, PlusConfig, RawImage, Sequence};
use geom::{Grid, Progress};
use recon::{Frame, HoleFill, MethodKind, ReconError, ReconParams, Reconstructor, Sample};

use crate::{frame_poses, hole_fill, output_grid, recon_params, FramePose, PlusError, SkipCounts};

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
    /// The method.
    pub method: MethodKind,
    /// Threads.
    pub threads: usize,
    /// The grid.
    pub grid: Grid,
    /// Time inserting frames, ms.
    pub insert_ms: f64,
    /// Time filling holes, ms.
    pub fill_ms: f64,
    /// Wall time of the whole reconstruction (with file reading and writing for
    /// [`reconstruct_files`]), ms.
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
    /// The `echo3d reconstruct` line for people: frames used, grid, time, non-zero share.
    pub fn summary(&self, out: &std::path::Path) -> String {
        format!(
            "{}: {} of {} frames ({} skipped), {:?} voxels, {:.1} ms ({:.2} ms/frame), {:.1}% non-zero",
            out.display(),
            self.frames_used,
            self.frames,
            self.frames - self.frames_used,
            self.grid.dims,
            self.total_ms,
            self.insert_ms / self.frames_used.max(1) as f64,
            100.0 * self.nonzero_fraction
        )
    }

    /// The `echo3d reconstruct --json` line: counts, grid, timings and warnings.
    pub fn to_json(&self) -> serde_json::Value {
        let (r, g) = (self, &self.grid);
        serde_json::json!({
            "command": "reconstruct",
            "method": r.method.name(),
            "threads": r.threads,
            "frames": r.frames,
            "frames_used": r.frames_used,
            "frames_skipped": r.skipped.total(),
            "skipped": {
                "invalid_transform": r.skipped.invalid_transform,
                "missing_status": r.skipped.missing_status,
                "image_status": r.skipped.image_status,
                "bad_pose": r.skipped.bad_pose,
                "skip_interval": r.skipped_by_interval,
            },
            "grid": {"dims": g.dims, "origin_mm": g.origin_mm.to_array(), "spacing_mm": g.spacing_mm.to_array()},
            "insert_ms": r.insert_ms,
            "fill_ms": r.fill_ms,
            "total_ms": r.total_ms,
            "ms_per_frame": if r.frames_used > 0 { r.insert_ms / r.frames_used as f64 } else { 0.0 },
            "filled_voxel_fraction": r.nonzero_fraction,
            "reached_voxel_fraction": r.reached_fraction,
            "holes_filled": r.holes_filled,
            "warnings": r.warnings,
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
    progress: Option<&Progress>,
) -> Result<Vec<T>, PlusError> {
    let mut rec = Reconstructor::<T>::new(grid, params)?;
    let skip = config.volume_reconstruction.skip_interval.max(1);
    let t0 = Instant::now();
    if let Some(p) = progress {
        p.begin("inserting frames", poses.iter().step_by(skip).filter(|p| p.reference_from_image.is_some()).count());
    }
    for frame in posed_frames(seq, samples, poses, skip) {
        if progress.is_some_and(|p| p.is_cancelled()) {
            return Err(ReconError::Cancelled("reconstruction").into());
        }
        if let Some(p) = progress {
            p.advance(1);
        }
        match rec.insert(&frame) {
            Ok(_) => report.frames_used += 1,
            Err(e) => {
                report.skipped.bad_pose += 1;
                report.warnings.push(e.to_string());
            }
        }
    }
    report.skipped_by_interval = poses.len() - poses.len().div_ceil(skip);
    report.insert_ms = t0.elapsed().as_secs_f64() * 1e3;
    report.reached_fraction = rec.buffer().coverage().fraction();
    let elements = hole_fill(config);
    check_fill_work(rec.buffer().acc.iter().filter(|&&a| a == 0).count() as u64, &elements)?;
    let t1 = Instant::now();
    let (values, holes) = rec.filled(&elements, progress)?;
    report.fill_ms = t1.elapsed().as_secs_f64() * 1e3;
    report.holes_filled = holes;
    let nonzero = values.iter().filter(|v| v.to_f64() != 0.0).count();
    report.nonzero_fraction = nonzero as f64 / values.len().max(1) as f64;
    Ok(values)
}

/// Most voxels hole filling may visit (each hole times the kernels tried on it): a bound
/// on its time, which grows with the cube of a kernel's `Size` (63, the largest PLUS
/// allows, over a sparse sweep ran for minutes with nothing to show).
pub const MAX_FILL_VISITS: u64 = 20_000_000_000;

/// Refuses hole filling whose worst case visits more than [`MAX_FILL_VISITS`] voxels,
/// naming the element.
fn check_fill_work(holes: u64, elements: &[HoleFill]) -> Result<(), PlusError> {
    let per_hole = |e: &HoleFill| -> u64 {
        match *e {
            // 13 line directions, both ways, up to the length limit.
            HoleFill::Stick { length_limit, .. } => 26 * length_limit as u64,
            HoleFill::Gaussian { size, .. }
            | HoleFill::NearestNeighbor { size, .. }
            | HoleFill::DistanceWeightInverse { size, .. } => (size as u64).pow(3),
        }
    };
    let mut visits = 0u64;
    for (k, e) in elements.iter().enumerate() {
        visits = visits.saturating_add(holes.saturating_mul(per_hole(e)));
        if visits > MAX_FILL_VISITS {
            return Err(PlusError::HoleFill(format!(
                "<HoleFillingElement> {} ({e:?}) makes {holes} holes x {} voxels a hole = {visits} voxel visits with the elements before it, over the bound of {MAX_FILL_VISITS}: use a smaller Size or StickLengthLimit",
                k + 1,
                per_hole(e)
            )));
        }
    }
    Ok(())
}

/// The frames PLUS merges, in file order: every `skip`-th frame (SkipInterval) that has a
/// pose, as views of `samples` (the sequence's first channel, `width * height` a frame).
pub fn posed_frames<'a, T>(
    seq: &Sequence,
    samples: &'a [T],
    poses: &'a [FramePose],
    skip: usize,
) -> impl Iterator<Item = Frame<'a, T>> + 'a {
    let (width, height) = (seq.width, seq.height);
    let n = width * height;
    poses.iter().enumerate().step_by(skip.max(1)).filter_map(move |(i, p)| {
        let m = p.reference_from_image?;
        Some(Frame {
            number: p.number,
            width,
            height,
            pixels: samples.get(i * n..(i + 1) * n)?,
            reference_from_image: m,
        })
    })
}

/// Reconstructs `seq` with `config` (PLUS's paste as configured, or `method` in its place)
/// into a volume on PLUS's output grid, hole-filled as the config asks. With `progress`,
/// reports the stages "inserting frames" (a frame a unit) and "filling holes" there, and
/// stops with [`ReconError::Cancelled`] once it is cancelled.
pub fn reconstruct(
    config: &PlusConfig,
    seq: &Sequence,
    method: Option<MethodKind>,
    threads: usize,
    progress: Option<&Progress>,
) -> Result<(RawImage, ReconstructReport), PlusError> {
    let t0 = Instant::now();
    let mut skipped = SkipCounts::default();
    let mut warnings = config.warnings.clone();
    if !config.has_volume_reconstruction {
        warnings.push("config has no <VolumeReconstruction> element: PLUS defaults used".into());
    }
    let poses = frame_poses(config, seq, &mut skipped, &mut warnings);
    let grid = output_grid(config, seq.width, seq.height, &poses)?;
    let params = recon_params(config, method, threads);
    let mut report = ReconstructReport {
        frames: seq.frames.len(),
        frames_used: 0,
        skipped,
        skipped_by_interval: 0,
        method: params.method.kind(),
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
    // The first channel's samples, decoded: a copy the size of (a channel of) the
    // sequence, reserved fallibly (the sequence itself was read within the budget).
    fn samples<T>(seq: &Sequence, bytes_per: usize, decode: impl Fn(&[u8]) -> T) -> Result<Vec<T>, PlusError> {
        let n = seq.pixels.len() / (bytes_per * seq.channels).max(1);
        let mut out = Vec::new();
        out.try_reserve_exact(n).map_err(|_| {
            PlusError::Recon(recon::ReconError::BadGrid(format!(
                "the sequence's {n} samples could not be copied for reconstruction ({} MB)",
                (n * std::mem::size_of::<T>()) >> 20
            )))
        })?;
        out.extend(seq.pixels.chunks_exact(bytes_per * seq.channels).map(|px| decode(&px[..bytes_per])));
        Ok(out)
    }
    if seq.channels > 1 {
        report.warnings.push(format!("{} channels per pixel: only channel 0 is reconstructed", seq.channels));
    }
    let spacing = grid.spacing_mm.to_array();
    let origin = grid.origin_mm.to_array();
    let mut image = match seq.element {
        ElementType::U8 => {
            let copied;
            let px: &[u8] = if seq.channels == 1 {
                &seq.pixels
            } else {
                copied = samples(seq, 1, |b| b[0])?;
                &copied
            };
            let values = run_typed::<u8>(config, seq, px, params, &poses, grid, &mut report, progress)?;
            RawImage::from_u8_volume(grid.dims, spacing, origin, values)
        }
        ElementType::U16 => {
            let px = samples(seq, 2, |b| u16::from_le_bytes([b[0], b[1]]))?;
            let values = run_typed::<u16>(config, seq, &px, params, &poses, grid, &mut report, progress)?;
            RawImage::from_u16_volume(grid.dims, spacing, origin, &values)
        }
        ElementType::F32 => {
            let px = samples(seq, 4, |b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))?;
            let values = run_typed::<f32>(config, seq, &px, params, &poses, grid, &mut report, progress)?;
            RawImage::from_f32_volume(grid.dims, spacing, origin, &values)
        }
        other => return Err(PlusError::PixelType(other.met_name())),
    };
    image.set_field("UltrasoundImageOrientation", "MFA");
    report.total_ms = t0.elapsed().as_secs_f64() * 1e3;
    Ok((image, report))
}

/// Reads the config (with `calibration`'s transforms over its own, when given: a PLUS
/// config fragment such as `echo3d calibrate spatial --out` writes) and the sequence,
/// reconstructs, writes the volume to `out` (`.mha` / `.mhd` / `.nrrd` by extension);
/// `progress` as [`reconstruct`] takes it (a cancelled run writes nothing).
pub fn reconstruct_files(
    config_path: &Path,
    calibration: Option<&Path>,
    seq_path: &Path,
    out: &Path,
    method: Option<MethodKind>,
    threads: usize,
    progress: Option<&Progress>,
) -> Result<ReconstructReport, PlusError> {
    let t0 = Instant::now();
    // Before any work: the output must be writable and none of the inputs.
    let inputs: Vec<&Path> = [Some(config_path), calibration, Some(seq_path)].into_iter().flatten().collect();
    formats::check_not_input(out, &inputs)?;
    formats::check_output(out)?;
    let mut config = PlusConfig::read(config_path)?;
    if let Some(c) = calibration {
        config.apply_calibration(c)?;
    }
    let seq = formats::read_sequence(seq_path)?;
    let (image, mut report) = reconstruct(&config, &seq, method, threads, progress)?;
    formats::write_image(out, &image)?;
    report.total_ms = t0.elapsed().as_secs_f64() * 1e3;
    Ok(report)
}
