//! Glue between reconstruction and rendering: a recon buffer seen as a render volume, a
//! dirty region as a volume change.

use recon::{DirtyRegion, ReconBuffer};
use render::{Scalars, VolumeChange, VolumeView};

/// The renderer's view of a u8 reconstruction buffer.
pub fn volume_view(buffer: &ReconBuffer<u8>) -> VolumeView<'_> {
    let g = &buffer.grid;
    VolumeView { dims: g.dims, origin_mm: g.origin_mm, spacing_mm: g.spacing_mm, data: Scalars::U8(&buffer.values) }
}

/// The renderer's view of a reconstruction's dirty region.
pub fn volume_change(d: &DirtyRegion) -> VolumeChange {
    VolumeChange { voxels: d.voxels, slabs: vec![d.slab], reach_mm: d.reach_mm }
}
