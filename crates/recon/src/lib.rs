//! Incremental reconstruction of a regular volume from tracked 2-D ultrasound frames
//! (paper section 2.1). A [`Reconstructor`] owns a [`ReconBuffer`] on a [`Grid`] in the
//! reference frame and merges frames one at a time with one of:
//!
//! - PLUS-compatible pasting ([`plus`]): nearest neighbour or trilinear, LATEST / MEAN /
//!   MAXIMUM, clip rectangle, fan mask, in PLUS's exact arithmetic, so volumes equal the
//!   PLUS toolkit's voxel for voxel; plus PLUS's hole filling ([`fill`]).
//! - the paper's forward mapping with an octahedral kernel attached to the slice
//!   ([`kernel`]), normalised by accumulated weight, with age-driven update policies;
//! - the paper's backward mapping between the last two slices ([`backward`]).
//!
//! Each insert returns a [`DirtyRegion`] for the renderer; coverage tells which voxels no
//! frame has reached. This crate knows nothing of files or rendering.

pub mod backward;
mod buffer;
mod error;
pub mod fill;
mod frame;
pub mod kernel;
mod method;
pub mod plus;
mod reconstructor;
mod sample;

pub use buffer::{Coverage, DirtyRegion, ReconBuffer};
pub use error::ReconError;
pub use fill::HoleFill;
pub use frame::{Frame, MAX_AXIS_COSINE};
pub use geom::{Grid, MAX_VOXELS};
pub use kernel::{OctahedralKernel, UpdatePolicy};
pub use method::{Method, MethodKind, ReconParams};
pub use plus::{Compounding, FanMask, ImageMask, Interpolation, Optimization, PlusPaste, PreparedMask};
pub use reconstructor::{InsertOutcome, Reconstructor};
pub use sample::{plus_ceil, plus_floor, plus_round, Sample};

#[cfg(test)]
mod tests;
