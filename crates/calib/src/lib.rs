//! Calibration of the tracked probe: what a reconstruction needs right before scanning.
//! - [`temporal`]: the tracker's lag against the images, from a sweep moving the probe up
//!   and down over a flat reflector (the bottom of a water tank), as PLUS's temporal
//!   calibration finds it; its reflector line per image in [`mod@line`].
//! - [`spatial`]: Image -> Probe from N-wire phantom points and poses, as PLUS's probe
//!   calibration computes it, with its reprojection errors; PLUS's phantom definitions
//!   and calibration results files read in [`plus_xml`].
//! - [`inputs`]: the images and poses of PLUS's video and tracker buffers
//!   (`.igs.mha`) as the calibrations take them; [`files`]: the calibrations from files,
//!   their results as JSON and text (`echo3d calibrate`).

pub mod files;
pub mod inputs;
pub mod line;
pub mod nwire;
pub mod plus_xml;
pub mod spatial;
pub mod temporal;

/// Why a calibration gave no result.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    /// An input file could not be read.
    #[error(transparent)]
    Format(#[from] formats::FormatError),
    /// An input holds nothing a calibration can use (named).
    #[error("{0}")]
    Input(String),
    /// The temporal calibration cannot be made from these inputs (what is missing named).
    #[error("temporal calibration: {0}")]
    Temporal(String),
    /// The spatial calibration cannot be made from these inputs (what is missing named).
    #[error("spatial calibration: {0}")]
    Spatial(String),
}
