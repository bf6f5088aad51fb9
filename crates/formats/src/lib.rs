//! File formats of the freehand-ultrasound ecosystem, read from bytes into typed values
//! and written back: MetaImage (`.mha`, `.mhd` + raw), NRRD (raw, gzip), PLUS tracked-frame
//! sequences (`.igs.mha`, `.igs.nrrd`), PLUS configuration XML, and PLUS's transform
//! repository (ImageToReference from per-frame and configured transforms), and echo3d's
//! own session files (`.mcap`, [`session`]).
//!
//! Every parser takes bytes plus a source name and returns a [`FormatError`] naming the
//! file and the field or line at fault; no parser panics on malformed input.

mod config;
mod config_write;
mod error;
mod image;
pub mod markups;
mod metaimage;
mod nrrd;
mod sequence;
pub mod session;
mod transforms;

#[cfg(test)]
mod regressions;

pub use config::{
    Compounding, HoleFillingElement, HoleFillingType, Interpolation, Optimization, PlusConfig,
    VolumeReconstructionConfig,
};
pub use error::{
    check_not_input, check_output, read_file, read_text, write_file_safely, write_through_temp, FormatError,
    MAX_INPUT_BYTES,
};
pub use image::{ElementType, RawImage};
pub use metaimage::{read_metaimage, read_metaimage_bytes, write_metaimage, MetaWriteOptions};
pub use nrrd::{read_nrrd, read_nrrd_bytes, write_nrrd};
pub use sequence::{
    read_sequence, read_sequence_bytes, read_tracker_sequence, read_tracker_sequence_bytes, write_sequence,
    FrameFields, ImageOrientation, Sequence, SequenceFrame,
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

/// Writes a volume or image as `.mha`/`.mhd` or `.nrrd` by extension (compressed); any
/// other extension is an error (it would not be what its name says).
pub fn write_image(path: &std::path::Path, image: &RawImage) -> Result<(), FormatError> {
    let name = path.to_string_lossy().to_ascii_lowercase();
    if name.ends_with(".nrrd") {
        write_nrrd(path, image, true)
    } else if name.ends_with(".mha") || name.ends_with(".mhd") {
        write_metaimage(path, image, &MetaWriteOptions { compress: true })
    } else {
        Err(FormatError::Output {
            path: path.to_path_buf(),
            message: "unknown volume format: the name must end in .mha, .mhd or .nrrd".into(),
        })
    }
}
