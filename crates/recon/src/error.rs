//! Reconstruction errors.

use geom::{GridError, PoseError};

/// Why a grid could not be made or a frame could not be inserted.
#[derive(Clone, Debug, thiserror::Error, PartialEq)]
pub enum ReconError {
    /// The frame's pose is unusable (NaN, singular, sheared).
    #[error("frame {frame}: bad pose: {source}")]
    BadPose {
        /// Frame number.
        frame: u64,
        /// What is wrong with it.
        source: PoseError,
    },
    /// The grid is empty, too large, or has a bad spacing.
    #[error("bad grid: {0}")]
    BadGrid(String),
    /// The frame's pixel buffer does not match its size.
    #[error("frame {frame}: {width}x{height} pixels need {expected} samples, buffer has {actual}")]
    FrameSize {
        /// Frame number.
        frame: u64,
        /// Width.
        width: usize,
        /// Height.
        height: usize,
        /// Samples needed.
        expected: usize,
        /// Samples given.
        actual: usize,
    },
    /// A parameter is out of range.
    #[error("bad parameter {name}: {message}")]
    BadParameter {
        /// The parameter.
        name: &'static str,
        /// What is wrong.
        message: String,
    },
    /// The step was cancelled through its [`geom::Progress`] before it finished.
    #[error("{0} cancelled")]
    Cancelled(&'static str),
}

impl From<GridError> for ReconError {
    fn from(e: GridError) -> Self {
        ReconError::BadGrid(e.0)
    }
}
