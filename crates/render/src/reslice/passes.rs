//! The passes over a slice's rows: a whole slice ([`reslice`], into reused buffers
//! [`reslice_into`], several planes in one pass [`reslice_many_into`]) and, after frames
//! changed a box of voxels, only the pixels whose samples read a voxel of it
//! ([`LiveSlice::update`]): the two give the same bits.

use geom::VoxelBox;
use rayon::prelude::*;

use super::sampling::Resampler;
use super::{Interpolation, Plane, Slab, Slice};
use crate::volume::VolumeView;

/// Reslices `vol` on `plane`. `reached` (a hit count per voxel, x fastest; 0 = no frame
/// reached it), when given, marks the voxels some frame reached; the others read as
/// unreached. With a `slab`, samples one voxel apart (the smallest spacing) across its
/// thickness combine into the pixel; a pixel is reached when any of them is.
pub fn reslice(
    vol: &VolumeView<'_>,
    reached: Option<&[u16]>,
    plane: &Plane,
    interp: Interpolation,
    slab: Option<Slab>,
) -> Slice {
    let mut slice = Slice { width: 0, height: 0, values: Vec::new(), reached: Vec::new() };
    reslice_into(vol, reached, plane, interp, slab, &mut slice);
    slice
}

/// [`reslice`] into `out`, reusing its buffers (no allocation when it already has the
/// plane's size: what a live view does when its plane moves).
pub fn reslice_into(
    vol: &VolumeView<'_>,
    reached: Option<&[u16]>,
    plane: &Plane,
    interp: Interpolation,
    slab: Option<Slab>,
    out: &mut Slice,
) {
    reslice_many_into(vol, reached, &mut [(*plane, out)], interp, slab);
}

/// Reslices several planes into their slices' buffers in one parallel pass over all their
/// rows (one wake-up of the thread pool, not one a plane); each as [`reslice_into`].
pub fn reslice_many_into(
    vol: &VolumeView<'_>,
    reached: Option<&[u16]>,
    jobs: &mut [(Plane, &mut Slice)],
    interp: Interpolation,
    slab: Option<Slab>,
) {
    let samplers: Vec<Resampler<'_>> =
        jobs.iter().map(|(p, _)| Resampler::new(vol, reached, p, interp, slab).with_normal_blend()).collect();
    let mut rows = Vec::new();
    for (k, (plane, out)) in jobs.iter_mut().enumerate() {
        let (w, n) = (plane.width, plane.width * plane.height);
        // Every pixel is written below; the resize only sets the length.
        out.values.resize(n, 0.0);
        out.reached.resize(n, false);
        (out.width, out.height) = (plane.width, plane.height);
        let Slice { values, reached, .. } = &mut **out;
        rows.extend(values.chunks_mut(w).zip(reached.chunks_mut(w)).enumerate().map(|(j, (v, h))| (k, j, v, h)));
    }
    rows.into_par_iter().for_each_init(Vec::new, |scratch, (k, j, v, h)| {
        let w = v.len();
        samplers[k].write_row(j, 0..w, v, h, scratch);
    });
    samplers.into_iter().for_each(Resampler::release);
}

/// A slice kept up to date as frames change the volume.
#[derive(Clone, Debug, PartialEq)]
pub struct LiveSlice {
    /// The plane.
    pub plane: Plane,
    /// How samples between voxels are taken.
    pub interp: Interpolation,
    /// A thick slab, if any.
    pub slab: Option<Slab>,
    /// The slice as of the last update.
    pub slice: Slice,
}

impl LiveSlice {
    /// The slice of `vol` on `plane`, resliced in full.
    pub fn new(
        vol: &VolumeView<'_>,
        reached: Option<&[u16]>,
        plane: Plane,
        interp: Interpolation,
        slab: Option<Slab>,
    ) -> Self {
        LiveSlice { plane, interp, slab, slice: reslice(vol, reached, &plane, interp, slab) }
    }

    /// Reslices again only the pixels whose samples may read a voxel of `changed` (what
    /// an insert changed, values and reach); the result equals a full reslice of the
    /// volume now, bit for bit. Returns the pixels resampled.
    pub fn update(&mut self, vol: &VolumeView<'_>, reached: Option<&[u16]>, changed: &VoxelBox) -> usize {
        if changed.is_empty() {
            return 0;
        }
        let r = Resampler::new(vol, reached, &self.plane, self.interp, self.slab);
        let w = self.plane.width;
        let s = &mut self.slice;
        s.values
            .par_chunks_mut(w)
            .zip(s.reached.par_chunks_mut(w))
            .enumerate()
            .map_init(Vec::new, |scratch, (j, (row, hits))| match r.touched(j, changed) {
                Some(range) => {
                    let n = range.len();
                    r.write_row(j, range, row, hits, scratch);
                    n
                }
                None => 0,
            })
            .sum()
    }
}
