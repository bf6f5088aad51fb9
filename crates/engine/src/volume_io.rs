//! Volumes and images to and from files, as the commands need them: a MetaImage / NRRD
//! volume read into the renderer's view (u8 kept, other types as f32), a reconstruction
//! written with its grid, and a rendered image written as PNG.

use std::path::{Path, PathBuf};

use formats::{ElementType, RawImage};
use geom::{Grid, Vec3};
use recon::Reconstructor;
use render::{Rgba, Scalars, VolumeView};

/// Why a volume or an image could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum VolumeIoError {
    /// The file could not be read or written.
    #[error(transparent)]
    Format(#[from] formats::FormatError),
    /// The file holds no renderable volume.
    #[error("{path}: {message}")]
    NotAVolume {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// An image is not written as PNG, or could not be encoded.
    #[error("{path}: {message}")]
    Png {
        /// The image file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// A volume file's samples as the renderer needs them.
pub struct LoadedVolume {
    image: RawImage,
    grid: Grid,
    floats: Vec<f32>,
}

impl LoadedVolume {
    /// Reads `.mha`/`.mhd`/`.nrrd`; u8 stays u8, other types become f32.
    pub fn read(path: &Path) -> Result<Self, VolumeIoError> {
        let image = formats::read_image(path)?;
        let not = |message: String| VolumeIoError::NotAVolume { path: path.to_path_buf(), message };
        if image.dims.len() != 3 {
            return Err(not(format!("a volume needs 3 dimensions, found {}", image.dims.len())));
        }
        if image.channels != 1 {
            return Err(not(format!("{} channels per voxel; rendering needs 1", image.channels)));
        }
        let identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        if image.direction.iter().zip(identity).any(|(a, b)| (a - b).abs() > 1e-6) {
            tracing::warn!("{}: TransformMatrix is not identity; rendering in the volume's axes", path.display());
        }
        let (o, s) = (&image.origin_mm, &image.spacing_mm);
        let grid = Grid::new(
            Vec3::new(o[0], o[1], o[2]),
            Vec3::new(s[0], s[1], s[2]),
            [image.dims[0], image.dims[1], image.dims[2]],
        )
        .map_err(|e| not(format!("its geometry: {e}")))?;
        let mut floats = if image.element == ElementType::U8 { Vec::new() } else { image.samples_f32() };
        let bad = floats.iter().filter(|v| !v.is_finite()).count();
        if bad > 0 {
            // Treated as unreached: the volume's smallest finite value (nothing when all are bad).
            let least = floats.iter().copied().filter(|v| v.is_finite()).fold(f32::INFINITY, f32::min);
            let least = if least.is_finite() { least } else { 0.0 };
            for v in floats.iter_mut().filter(|v| !v.is_finite()) {
                *v = least;
            }
            tracing::warn!(
                "{}: {bad} of {} voxels are NaN or infinite; rendered as unreached (the smallest value, {least})",
                path.display(),
                floats.len()
            );
        }
        Ok(LoadedVolume { image, grid, floats })
    }

    /// The renderer's view.
    pub fn view(&self) -> VolumeView<'_> {
        let im = &self.image;
        VolumeView {
            grid: self.grid,
            data: if im.element == ElementType::U8 { Scalars::U8(&im.data) } else { Scalars::F32(&self.floats) },
        }
    }
}

/// Writes a reconstruction's voxels (as rendered: no hole filling) with its grid as
/// `.mha` / `.nrrd`.
pub fn write_volume(path: &Path, recon: &Reconstructor<u8>) -> Result<(), VolumeIoError> {
    let g = recon.grid();
    let image = RawImage::from_u8_volume(
        g.dims,
        g.spacing_mm.to_array(),
        g.origin_mm.to_array(),
        recon.buffer().values.clone(),
    );
    formats::write_image(path, &image)?;
    Ok(())
}

/// Checks, before any work, that `path` can take a PNG: a `.png` name, a writable place.
pub fn check_png_output(path: &Path) -> Result<(), VolumeIoError> {
    if !path.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")) {
        return Err(VolumeIoError::Png {
            path: path.to_path_buf(),
            message: "the image is written as PNG; give a name ending in .png".into(),
        });
    }
    Ok(formats::check_output(path)?)
}

/// Writes an image (row 0 at the top, black background) as PNG.
pub fn write_png(path: &Path, width: usize, height: usize, pixels: &[Rgba]) -> Result<(), VolumeIoError> {
    check_png_output(path)?;
    let rgb: Vec<u8> = pixels.iter().flat_map(|p| render::composite::to_rgba8(*p)[..3].to_vec()).collect();
    let mut png = Vec::new();
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new(&mut png),
        &rgb,
        width as u32,
        height as u32,
        image::ExtendedColorType::Rgb8,
    )
    .map_err(|e| VolumeIoError::Png { path: path.to_path_buf(), message: format!("encoding: {e}") })?;
    Ok(formats::write_file_safely(path, &png)?)
}

/// The colour of a slice's pixels the volume does not reach (apart from value 0).
pub const UNREACHED_RGB: [u8; 3] = [40, 0, 56];

/// Writes a slice as MetaImage, one voxel thick (`NDims = 3`, `DimSize = W H 1`): the
/// unwindowed values in the volume's sample type (u8 rounded; unreached pixels 0), its
/// origin the first pixel's position, its spacing the plane's (and `thickness_mm` across
/// it), its direction the plane's axes (rows: u, v, the normal, as MetaIO stores them), so
/// another tool can resample the same plane.
pub fn write_slice_mha(
    path: &Path,
    slice: &render::reslice::Slice,
    plane: &render::reslice::Plane,
    element: ElementType,
    thickness_mm: f64,
) -> Result<(), VolumeIoError> {
    let data: Vec<u8> = match element {
        ElementType::U8 => slice.values.iter().map(|v| v.round().clamp(0.0, 255.0) as u8).collect(),
        _ => slice.values.iter().flat_map(|v| v.to_le_bytes()).collect(),
    };
    let element = if element == ElementType::U8 { ElementType::U8 } else { ElementType::F32 };
    let mut image = RawImage::new(vec![slice.width, slice.height, 1], 1, element, data);
    image.spacing_mm = vec![plane.spacing_mm[0], plane.spacing_mm[1], thickness_mm];
    image.origin_mm = plane.point(0, 0).to_array().to_vec();
    let n = plane.normal();
    image.direction = [plane.u, plane.v, n].iter().flat_map(|a| a.to_array()).collect();
    formats::write_image(path, &image)?;
    Ok(())
}

/// Writes a slice as a grey PNG by window/level, the unreached pixels in [`UNREACHED_RGB`].
pub fn write_slice_png(
    path: &Path,
    slice: &render::reslice::Slice,
    window: f64,
    level: f64,
) -> Result<(), VolumeIoError> {
    check_png_output(path)?;
    let rgb: Vec<u8> = slice.windowed(window, level).iter().flat_map(|g| g.map_or(UNREACHED_RGB, |v| [v; 3])).collect();
    let mut png = Vec::new();
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new(&mut png),
        &rgb,
        slice.width as u32,
        slice.height as u32,
        image::ExtendedColorType::Rgb8,
    )
    .map_err(|e| VolumeIoError::Png { path: path.to_path_buf(), message: format!("encoding: {e}") })?;
    Ok(formats::write_file_safely(path, &png)?)
}

/// Writes a slice by its name's extension: `.png` windowed (`window` / `level`, by
/// default the reached values' range and its middle), else MetaImage (see
/// [`write_slice_mha`]); returns the window and level used.
pub fn write_slice(
    path: &Path,
    slice: &render::reslice::Slice,
    plane: &render::reslice::Plane,
    element: ElementType,
    thickness_mm: f64,
    window_level: (Option<f64>, Option<f64>),
) -> Result<(f64, f64), VolumeIoError> {
    let reached = slice.values.iter().zip(&slice.reached).filter(|(_, &r)| r).map(|(v, _)| *v as f64);
    let (lo, hi) = reached.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    let (lo, hi) = if lo <= hi { (lo, hi) } else { (0.0, 255.0) };
    let window = window_level.0.unwrap_or((hi - lo).max(1.0));
    let level = window_level.1.unwrap_or(0.5 * (lo + hi));
    if !(window.is_finite() && window > 0.0 && level.is_finite()) {
        return Err(VolumeIoError::Png {
            path: path.to_path_buf(),
            message: format!("window {window} must be positive and level {level} finite"),
        });
    }
    if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")) {
        write_slice_png(path, slice, window, level)?;
    } else {
        write_slice_mha(path, slice, plane, element, thickness_mm)?;
    }
    Ok((window, level))
}

impl LoadedVolume {
    /// The file's sample type.
    pub fn element(&self) -> ElementType {
        self.image.element
    }
}
