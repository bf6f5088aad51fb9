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
