//! PLUS's paste vocabulary, defined once for the config reader and writer (`formats`) and
//! the paste itself (`recon`): how a pixel is spread over voxels, in which arithmetic, and
//! how it combines with what a voxel holds; with the names PLUS's XML gives them.

use serde::{Deserialize, Serialize};

/// `Interpolation`: how a pixel is spread over voxels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Interpolation {
    /// NEAREST_NEIGHBOR (PLUS's default): the nearest voxel gets the whole pixel.
    NearestNeighbor,
    /// LINEAR: the 8 surrounding voxels get trilinear weights.
    Linear,
}

/// `Optimization`: which arithmetic PLUS's paste uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Optimization {
    /// NONE: f64, every pixel checked.
    None,
    /// PARTIAL: f64, per-row clipping.
    Partial,
    /// FULL (PLUS's default): 14-bit fixed point, per-row clipping.
    Full,
}

/// `CompoundingMode`: how a new pixel combines with the voxel's value.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Compounding {
    /// LATEST: the newest pixel wins.
    Latest,
    /// MEAN: running (weighted) mean.
    Mean,
    /// MAXIMUM: the brightest pixel wins.
    Maximum,
}

impl Interpolation {
    /// The name PLUS's config gives it.
    pub fn plus_name(self) -> &'static str {
        match self {
            Interpolation::NearestNeighbor => "NEAREST_NEIGHBOR",
            Interpolation::Linear => "LINEAR",
        }
    }
}

impl Optimization {
    /// The name PLUS's config gives it.
    pub fn plus_name(self) -> &'static str {
        match self {
            Optimization::None => "NONE",
            Optimization::Partial => "PARTIAL",
            Optimization::Full => "FULL",
        }
    }
}

impl Compounding {
    /// The name PLUS's config gives it.
    pub fn plus_name(self) -> &'static str {
        match self {
            Compounding::Latest => "LATEST",
            Compounding::Mean => "MEAN",
            Compounding::Maximum => "MAXIMUM",
        }
    }
}
