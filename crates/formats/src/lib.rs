//! File formats of the freehand-ultrasound ecosystem, read from bytes into typed values
//! and written back: MetaImage (`.mha`, `.mhd` + raw), NRRD (raw, gzip), PLUS tracked-frame
//! sequences (`.igs.mha`, `.igs.nrrd`), PLUS configuration XML, and PLUS's transform
//! repository (ImageToReference from per-frame and configured transforms).
//!
//! Every parser takes bytes plus a source name and returns a [`FormatError`] naming the
//! file and the field or line at fault; no parser panics on malformed input.

mod config;
mod error;
mod image;
mod metaimage;
mod nrrd;
mod sequence;
mod transforms;

pub use config::{
    CompoundingMode, HoleFillingElement, HoleFillingType, Interpolation, Optimization, PlusConfig,
    VolumeReconstructionConfig,
};
pub use error::FormatError;
pub use image::{ElementType, RawImage};
pub use metaimage::{read_metaimage, read_metaimage_bytes, write_metaimage, MetaWriteOptions};
pub use nrrd::{read_nrrd, read_nrrd_bytes, write_nrrd};
pub use sequence::{
    read_sequence, read_sequence_bytes, write_sequence, FrameFields, ImageOrientation, Sequence, SequenceFrame,
};
pub use transforms::{TransformName, TransformRepository, TransformStatus};

/// Reads a volume or image from `.mha`, `.mhd` or `.nrrd` by extension.
pub fn read_image(path: &std::path::Path) -> Result<RawImage, FormatError> {
    let name = path.to_string_lossy().to_ascii_lowercase();
    if name.ends_with(".nrrd") || name.ends_with(".nhdr") {
        read_nrrd(path)
    } else {
        read_metaimage(path)
    }
}

/// Writes a volume or image as `.mha`/`.mhd` or `.nrrd` by extension (compressed).
pub fn write_image(path: &std::path::Path, image: &RawImage) -> Result<(), FormatError> {
    let name = path.to_string_lossy().to_ascii_lowercase();
    if name.ends_with(".nrrd") {
        write_nrrd(path, image, true)
    } else {
        write_metaimage(path, image, &MetaWriteOptions { compress: true })
    }
}
