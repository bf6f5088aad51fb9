//! Geometry shared by every echo3d crate: rigid poses as 4x4 matrices (f64, composed the
//! way VTK composes them so PLUS results can be reproduced bit for bit), 3-vectors,
//! axis-aligned boxes in millimetres and in voxel indices, the voxel grid both
//! reconstruction and rendering work on, and the slab between two image
//! slices that bounds each incremental update (paper section 2.2, figure 6); and the two
//! things every long step shares: the memory budget and [`Progress`] with its cancel.
//!
//! Naming follows `a_from_b`: `reference_from_image * image_point` is a reference point.

mod boxes;
pub mod budget;
mod grid;
mod mat4;
pub mod paste;
mod progress;
pub mod simd;
mod slab;

pub use boxes::{Aabb, VoxelBox};
pub use budget::{check_budget, OverBudget};
pub use grid::{Grid, GridError, MAX_VOXELS};
pub use mat4::{Mat4, PoseError, Vec3};
pub use progress::Progress;
pub use slab::{Quad, Slab};
