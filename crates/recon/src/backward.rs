//! The paper's backward mapping (section 2.1): walk the voxels of the slab between the
//! last two slices and interpolate linearly between the two slices' bilinear samples,
//! weighted by the voxel's distance to each plane. Only C0 continuous, but fast.

use geom::{Mat4, Vec3, VoxelBox};

use crate::kernel::{accumulate, for_each_part, normalised, slice_axes, Decay};
use crate::plus::{ImageMask, PreparedMask};
use crate::{Frame, ReconBuffer, Sample};

mod lanes;
mod simd;
mod simd4;
mod write;

/// A frame kept for the next backward step (pixels copied).
#[derive(Clone, Debug)]
pub struct KeptFrame<T> {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Samples.
    pub pixels: Vec<T>,
    /// Pixel to reference mm.
    pub reference_from_image: Mat4,
}

impl<T: Sample> KeptFrame<T> {
    /// Copies a frame.
    pub fn from_frame(f: &Frame<'_, T>) -> Self {
        KeptFrame {
            width: f.width,
            height: f.height,
            pixels: f.pixels.to_vec(),
            reference_from_image: f.reference_from_image,
        }
    }
}

/// Pixel coordinates and signed elevation distance (mm) of reference points for one slice,
/// and the slice's bilinear samples.
struct Projector<'a, T> {
    /// (px, py, elevation_mm) from reference mm.
    image_from_reference: Mat4,
    width: usize,
    height: usize,
    /// The last pixel's coordinates, `(width - 1, height - 1)` as floats.
    last_xy: [f64; 2],
    /// The mask's clip extent `[x0, x1 + 1, y0, y1 + 1]` as floats.
    clip: [f64; 4],
    /// Whether the mask leaves out part of the image: a clip rectangle smaller than the
    /// image or a fan (else every (x, y) inside the image passes, and the test is skipped).
    masked: bool,
    pixels: &'a [T],
    mask: PreparedMask,
}

impl<'a, T: Sample> Projector<'a, T> {
    fn new(pose: &Mat4, width: usize, height: usize, pixels: &'a [T], mask: &ImageMask) -> Option<Self> {
        let n = slice_axes(pose)[2];
        let m = Mat4::from_axes(pose.column(0), pose.column(1), n, pose.column(3));
        let mask = PreparedMask::new(mask, width, height);
        let c = mask.clip();
        Some(Projector {
            image_from_reference: m.inverse()?,
            width,
            height,
            last_xy: [(width - 1) as f64, (height - 1) as f64],
            clip: [c[0] as f64, (c[1] + 1) as f64, c[2] as f64, (c[3] + 1) as f64],
            masked: c[0] > 0 || c[1] < width as i64 - 1 || c[2] > 0 || c[3] < height as i64 - 1 || mask.has_fan(),
            pixels,
            mask,
        })
    }

    /// `m[r][0] * x` for each voxel column's centre x (mm) and each output r (pixel x,
    /// pixel y, elevation): the first product of each sum in [`sum_at`], once per frame
    /// instead of once per voxel.
    fn columns(&self, grid: &crate::Grid) -> [Vec<f64>; 3] {
        let m = &self.image_from_reference.m;
        let xs: Vec<f64> = (0..grid.dims[0]).map(|i| grid.voxel_centre(i, 0, 0).x).collect();
        [0, 1, 2].map(|r| xs.iter().map(|x| m[r][0] * x).collect())
    }

    /// The row constants `(m[r][1] * y, m[r][2] * z, m[r][3])` of a grid row's centre.
    #[inline]
    fn row(&self, p: Vec3) -> [(f64, f64, f64); 3] {
        let m = &self.image_from_reference.m;
        [0, 1, 2].map(|r| (m[r][1] * p.y, m[r][2] * p.z, m[r][3]))
    }

    /// The bilinear sample at image coordinates (x, y), when they fall inside the image
    /// and its mask (the pixel nearest to them is valid). Points off the last column and
    /// row (all but a few) take the four neighbours at fixed offsets; the rest go
    /// [`Self::sample_edge`].
    #[inline(always)]
    fn sample_xy(&self, x: f64, y: f64) -> Option<f32> {
        if !(x >= 0.0 && y >= 0.0 && x < self.last_xy[0] && y < self.last_xy[1]) {
            return self.sample_edge(x, y);
        }
        if self.masked && !self.in_mask(x, y) {
            return None;
        }
        // x, y >= 0: truncation floors.
        let (xi, yi) = (x as i64, y as i64);
        let (fx, fy) = ((x - xi as f64) as f32, (y - yi as f64) as f32);
        let o = yi as usize * self.width + xi as usize;
        let w = self.width;
        let (Some(top), Some(bottom)) = (self.pixels.get(o..o + 2), self.pixels.get(o + w..o + w + 2)) else {
            return None;
        };
        let top = top[0].to_f32() * (1.0 - fx) + top[1].to_f32() * fx;
        let bottom = bottom[0].to_f32() * (1.0 - fx) + bottom[1].to_f32() * fx;
        Some(top * (1.0 - fy) + bottom * fy)
    }

    /// [`Self::sample_xy`] for the points outside the image (`None`) and those on its last
    /// column or row, where the missing neighbour is the edge pixel itself (the same
    /// formula, so the same bits, as if the image had that column or row once more).
    #[inline(never)]
    fn sample_edge(&self, x: f64, y: f64) -> Option<f32> {
        if !(x >= 0.0 && y >= 0.0 && x <= self.last_xy[0] && y <= self.last_xy[1]) {
            return None;
        }
        if self.masked && !self.in_mask(x, y) {
            return None;
        }
        let (xi, yi) = (x as i64, y as i64);
        let (x0, y0) = (xi as usize, yi as usize);
        let (fx, fy) = ((x - xi as f64) as f32, (y - yi as f64) as f32);
        let dx = usize::from(x0 + 1 < self.width);
        let dy = if y0 + 1 < self.height { self.width } else { 0 };
        let o = y0 * self.width + x0;
        let q = self.pixels.get(o..=o + dy + dx)?;
        let px = |i: usize| q[i].to_f32();
        let top = px(0) * (1.0 - fx) + px(dx) * fx;
        let bottom = px(dy) * (1.0 - fx) + px(dy + dx) * fx;
        Some(top * (1.0 - fy) + bottom * fy)
    }

    /// Whether the pixel nearest to (x, y), a point inside the image, passes the mask.
    /// The clip rectangle is tested on `x + 0.5` as floats: for `v >= 0`, `floor(v) >= c0`
    /// iff `v >= c0` and `floor(v) <= c1` iff `v < c1 + 1`, so this is the integer test
    /// without the casts. Out of line: most masks leave the whole image in.
    #[inline(never)]
    fn in_mask(&self, x: f64, y: f64) -> bool {
        let (xr, yr) = (x + 0.5, y + 0.5);
        let c = &self.clip;
        (xr >= c[0] && xr < c[1] && yr >= c[2] && yr < c[3]) && self.mask.in_fan(xr as i64, yr as i64)
    }

    /// Change of the elevation distance per `dx_mm` along the reference x axis.
    fn elevation_per_x(&self, dx_mm: f64) -> f64 {
        self.image_from_reference.m[2][0] * dx_mm
    }

    /// Signed elevation distance (mm) of a reference point from the slice plane.
    #[inline]
    fn elevation(&self, p: Vec3) -> f64 {
        let m = &self.image_from_reference.m;
        m[2][0] * p.x + m[2][1] * p.y + m[2][2] * p.z + m[2][3]
    }
}

/// One grid row's projection into one image: the per-column products of
/// [`Projector::columns`] cut to the row's candidate voxels, and the row's constants.
struct RowAt<'c> {
    x: &'c [f64],
    y: &'c [f64],
    e: &'c [f64],
    row: [(f64, f64, f64); 3],
}

impl<'c> RowAt<'c> {
    /// The first `n` candidates (the row's output length).
    fn cut(&self, n: usize) -> RowAt<'c> {
        RowAt { x: &self.x[..n], y: &self.y[..n], e: &self.e[..n], row: self.row }
    }

    fn new(cols: &'c [Vec<f64>; 3], row: [(f64, f64, f64); 3], range: std::ops::Range<usize>) -> Self {
        RowAt { x: &cols[0][range.clone()], y: &cols[1][range.clone()], e: &cols[2][range], row }
    }
}

/// Output `r` (pixel x, pixel y, elevation mm) of a projector at a voxel of a row, from
/// its column product `c` ([`Projector::columns`]) and the row's [`Projector::row`]
/// constants: the affine map `((m[r][0] x + m[r][1] y) + m[r][2] z) + m[r][3]` summed in
/// this one order wherever it is evaluated (the order decides the last bit, and so which
/// voxels pass the tests).
#[inline(always)]
fn sum_at(c: f64, row: &[(f64, f64, f64); 3], r: usize) -> f64 {
    ((c + row[r].0) + row[r].1) + row[r].2
}

/// The accumulators and values of one grid row's candidate voxels.
struct RowOut<'a, T> {
    sum: &'a mut [f32],
    weight: &'a mut [f32],
    age: &'a mut [u32],
    acc: &'a mut [u16],
    values: &'a mut [T],
}

impl<T: Sample> RowOut<'_, T> {
    /// Adds `value` (weight 1) to candidate `t` and makes its value final (each voxel is
    /// written once per frame: what a pass over the touched box afterwards would give,
    /// without reading the voxels this frame left alone).
    #[inline(always)]
    fn write(&mut self, t: usize, decay: &Decay, tag: u32, value: f32) {
        let (sum, weight) = (&mut self.sum[t], &mut self.weight[t]);
        accumulate(decay, tag, value, 1.0, sum, weight, &mut self.age[t], &mut self.acc[t]);
        if let Some(v) = normalised(*sum, *weight) {
            self.values[t] = v;
        }
    }
}

/// A row with no previous slice (the first frame, or a previous pose that cannot be
/// inverted): voxels within `half_voxel` of the plane take the slice's value. Returns the
/// first and last candidate written and the largest distance from a written voxel to the
/// plane.
fn single_row<T: Sample>(
    cur: &Projector<'_, T>,
    at: &RowAt<'_>,
    mut out: RowOut<'_, T>,
    decay: &Decay,
    tag: u32,
    half_voxel: f64,
) -> Option<(usize, usize, f64)> {
    let n = out.sum.len();
    let (xs, ys, es) = (&at.x[..n], &at.y[..n], &at.e[..n]);
    let (mut first, mut last, mut reach) = (usize::MAX, 0, 0f64);
    for t in 0..n {
        let dc = sum_at(es[t], &at.row, 2);
        if dc.abs() > half_voxel {
            continue;
        }
        let Some(vc) = cur.sample_xy(sum_at(xs[t], &at.row, 0), sum_at(ys[t], &at.row, 1)) else { continue };
        out.write(t, decay, tag, vc);
        // Distances are finite: a plain comparison (f64::max also handles NaN).
        if dc.abs() > reach {
            reach = dc.abs();
        }
        first = first.min(t);
        last = t;
    }
    (first <= last).then_some((first, last, reach))
}

/// A slab row's two projections and its tests: what [`pair_row`] and its lanes
/// ([`lanes::pair_chunk`]) share.
struct PairRow<'r, T> {
    cur: &'r Projector<'r, T>,
    cur_at: &'r RowAt<'r>,
    prev: &'r Projector<'r, T>,
    prev_at: &'r RowAt<'r>,
    half_voxel: f64,
    max_gap_mm: f64,
}

impl<T: Sample> PairRow<'_, T> {
    /// Candidate `t` of the row: `None` if no rule writes it, else the quotient of its
    /// value (numerator, denominator) and its distance to the nearer plane.
    #[inline(always)]
    fn voxel(&self, t: usize) -> Option<(f64, f64, f64)> {
        let (cur_at, prev_at) = (self.cur_at, self.prev_at);
        // Cheap rejection by the signed distances before any projection.
        let dc = sum_at(cur_at.e[t], &cur_at.row, 2);
        let dp = sum_at(prev_at.e[t], &prev_at.row, 2);
        let (ac, ap) = (dc.abs(), dp.abs());
        let near_cur = ac <= self.half_voxel;
        let same_side = dp * dc > 0.0;
        let in_gap = ap + ac <= self.max_gap_mm;
        if !near_cur && (same_side || !in_gap) {
            return None;
        }
        let vc = self.cur.sample_xy(sum_at(cur_at.x[t], &cur_at.row, 0), sum_at(cur_at.y[t], &cur_at.row, 1))?;
        let vp = if in_gap {
            self.prev.sample_xy(sum_at(prev_at.x[t], &prev_at.row, 0), sum_at(prev_at.y[t], &prev_at.row, 1))
        } else {
            None
        };
        // The value as a quotient (`vc / 1` is `vc` exactly), divided in the second pass.
        match vp {
            // Past the first test, a voxel on the same side of both planes is near the
            // current one: it takes the current sample.
            Some(vp) if !(same_side || ap + ac == 0.0) => {
                Some((ac * vp as f64 + ap * vc as f64, ap + ac, if ap < ac { ap } else { ac }))
            }
            Some(_) => Some((vc as f64, 1.0, ac)),
            // The previous slice cannot give it: the current sample, if near its plane.
            None if near_cur => Some((vc as f64, 1.0, ac)),
            None => None,
        }
    }

    /// [`Self::voxel`] of candidate `t` into the second pass's scratch (its value, the
    /// quotient rounded to f32), with its distance to the nearer plane into `reach`.
    #[inline(always)]
    fn mark(&self, t: usize, scratch: &mut RowScratch, reach: &mut f64) {
        if let Some((num, den, near)) = self.voxel(t) {
            scratch.mark(t, (num / den) as f32, near, reach);
        }
    }
}

/// What the first pass of a slab row leaves for the second: per candidate its value and
/// whether a rule writes it, and the first and last candidate written.
pub(crate) struct RowScratch {
    value: Vec<f32>,
    /// All ones where a rule writes the candidate (a lane mask), else 0.
    written: Vec<u32>,
    first: usize,
    last: usize,
}

impl RowScratch {
    /// Room for rows of up to `n` candidates.
    fn with_capacity(n: usize) -> Self {
        RowScratch { value: Vec::with_capacity(n), written: Vec::with_capacity(n), first: usize::MAX, last: 0 }
    }

    /// Ready for a row of `n` candidates, none written (the values of candidates not
    /// written are never read: left as they were).
    fn clear(&mut self, n: usize) {
        self.value.resize(n, 0.0);
        self.written.clear();
        self.written.resize(n, 0);
        (self.first, self.last) = (usize::MAX, 0);
    }

    /// Candidate `t` takes `value`; `near`, its distance to the nearer plane, into `reach`.
    #[inline(always)]
    fn mark(&mut self, t: usize, value: f32, near: f64, reach: &mut f64) {
        self.value[t] = value;
        self.written[t] = u32::MAX;
        self.first = self.first.min(t);
        self.last = t;
        if near > *reach {
            *reach = near;
        }
    }
}

/// A row of the slab between the previous slice `prev` and the current one `cur`: a voxel
/// between the planes and within `max_gap_mm` of both takes the two bilinear samples
/// weighted by its distance to the other plane; one within `half_voxel` of the current
/// plane that the previous slice cannot give takes the current sample. Returns what
/// [`single_row`] returns (the distance to the nearer plane). Four candidates at a time
/// go through [`lanes`] (the same bits), unless a mask applies or one of them needs the
/// one-voxel path ([`PairRow::voxel`]).
#[inline(always)]
fn pair_row<T: Sample>(
    (cur, cur_at): (&Projector<'_, T>, &RowAt<'_>),
    (prev, prev_at): (&Projector<'_, T>, &RowAt<'_>),
    mut out: RowOut<'_, T>,
    scratch: &mut RowScratch,
    decay: &Decay,
    tag: u32,
    half_voxel: f64,
    max_gap_mm: f64,
) -> Option<(usize, usize, f64)> {
    let n = out.sum.len();
    scratch.clear(n);
    let (cur_at, prev_at) = (&cur_at.cut(n), &prev_at.cut(n));
    let row = PairRow { cur, cur_at, prev, prev_at, half_voxel, max_gap_mm };
    let mut reach = 0f64;
    let mut t = 0;
    if !cur.masked && !prev.masked {
        t = match geom::simd::avx2() {
            #[cfg(target_arch = "x86_64")]
            Some(v3) => lane_chunks(simd4::Avx2x4(v3), &row, scratch, &mut reach),
            _ => lane_chunks(simd4::Wide4, &row, scratch, &mut reach),
        };
    }
    (t..n).for_each(|u| row.mark(u, scratch, &mut reach));
    if scratch.first > scratch.last {
        return None;
    }
    // Second pass: the accumulators, apart from the sampling (meant to let the two
    // chains of dependent operations overlap; measured only together with the other
    // changes of this kernel, see docs/performance.md).
    write::write_all(scratch, scratch.first..scratch.last + 1, &mut out, decay, tag);
    Some((scratch.first, scratch.last, reach))
}

/// The first pass of [`pair_row`] over the row's whole chunks of [`lanes::LANES`]
/// candidates, in lanes of `L`; returns where the chunks end.
#[inline(always)]
fn lane_chunks<T: Sample, L: simd4::Lanes4>(
    lanes: L,
    row: &PairRow<'_, T>,
    scratch: &mut RowScratch,
    reach: &mut f64,
) -> usize {
    let n = row.cur_at.x.len();
    let mut t = 0;
    while t + lanes::LANES <= n {
        match lanes::pair_chunk(lanes, row, t) {
            lanes::Chunk::Empty => {}
            lanes::Chunk::Lanes { value, near, written } => {
                for l in 0..lanes::LANES {
                    if written & (1 << l) != 0 {
                        scratch.mark(t + l, value[l], near[l], reach);
                    }
                }
            }
            lanes::Chunk::OneByOne => (t..t + lanes::LANES).for_each(|u| row.mark(u, scratch, reach)),
        }
        t += lanes::LANES;
    }
    t
}

/// Real i with |a + b i| <= t (a closed interval; unbounded when b is ~0 and |a| <= t).
fn within(a: f64, b: f64, t: f64) -> Option<(f64, f64)> {
    if b.abs() < 1e-12 {
        return (a.abs() <= t).then_some((f64::NEG_INFINITY, f64::INFINITY));
    }
    let (u, v) = ((-t - a) / b, (t - a) / b);
    Some((u.min(v), u.max(v)))
}

fn intersect(x: Option<(f64, f64)>, y: Option<(f64, f64)>) -> Option<(f64, f64)> {
    let ((a0, a1), (b0, b1)) = (x?, y?);
    let (lo, hi) = (a0.max(b0), a1.min(b1));
    (lo <= hi).then_some((lo, hi))
}

fn hull(x: Option<(f64, f64)>, y: Option<(f64, f64)>) -> Option<(f64, f64)> {
    match (x, y) {
        (Some((a0, a1)), Some((b0, b1))) => Some((a0.min(b0), a1.max(b1))),
        (x, None) => x,
        (None, y) => y,
    }
}

/// The voxels of one grid row that can pass the per-voxel tests of [`backward_frame`]: a
/// superset (one voxel of slack each side for rounding) of those within `half_voxel` of
/// the current plane, or between the planes and within `max_gap_mm` of both. `ac`, `ap`:
/// elevations of the row's first voxel centre; `bc`, `bp`: their change per voxel.
fn row_candidates(
    (ac, bc): (f64, f64),
    prev: Option<(f64, f64)>,
    half_voxel: f64,
    max_gap_mm: f64,
) -> Option<(f64, f64)> {
    let near = within(ac, bc, half_voxel);
    let Some((ap, bp)) = prev else { return near.map(|(lo, hi)| (lo - 1.0, hi + 1.0)) };
    let mut between = intersect(within(ac, bc, max_gap_mm), within(ap, bp, max_gap_mm));
    // Same-sign slopes: the planes' product is <= 0 only between their roots.
    if bc.abs() >= 1e-12 && bp.abs() >= 1e-12 && bc * bp > 0.0 {
        let (rc, rp) = (-ac / bc, -ap / bp);
        between = intersect(between, Some((rc.min(rp), rc.max(rp))));
    }
    hull(near, between).map(|(lo, hi)| (lo - 1.0, hi + 1.0))
}

/// Z-slabs per thread that [`backward_frame`] splits a frame's region into.
const SLABS_PER_THREAD: usize = 8;

/// Fills the slab between `prev` (if any) and `frame`. With no previous frame, voxels
/// within half a voxel of the slice take its value; so do voxels near the slice that the
/// previous one cannot reach within `max_gap_mm`. Returns the voxels touched and the
/// largest distance from a written voxel to the nearer of the two slices (mm): every
/// written voxel projects inside both images, so it lies within that distance of one of
/// the quads, which bounds its distance to the slab's hull (or to either convex piece
/// of a crossing slab). With `row_ranges` (what the reconstructor uses) each grid row
/// visits only the voxels that can pass; without, the whole bounding box of the two
/// slices (the reference the tests compare against).
pub(crate) fn backward_frame<T: Sample>(
    buffer: &mut ReconBuffer<T>,
    prev: Option<&KeptFrame<T>>,
    frame: &Frame<'_, T>,
    mask: &ImageMask,
    decay: &Decay,
    max_gap_mm: f64,
    threads: usize,
    row_ranges: bool,
) -> (VoxelBox, f64) {
    debug_assert_eq!(buffer.sum.len(), buffer.grid.voxel_count(), "the reconstructor allocates them");
    let grid = buffer.grid;
    let Some(cur) = Projector::new(&frame.reference_from_image, frame.width, frame.height, frame.pixels, mask) else {
        return (VoxelBox::EMPTY, 0.0);
    };
    let prev_proj = prev.and_then(|p| Projector::new(&p.reference_from_image, p.width, p.height, &p.pixels, mask));
    let half_voxel = 0.5 * grid.spacing_mm.x.max(grid.spacing_mm.y).max(grid.spacing_mm.z);
    let mut bounds = frame.full_quad().bounds();
    if let Some(p) = prev.filter(|_| prev_proj.is_some()) {
        let f = Frame {
            number: 0,
            width: p.width,
            height: p.height,
            pixels: &p.pixels,
            reference_from_image: p.reference_from_image,
        };
        bounds = bounds.union(&f.full_quad().bounds());
    }
    let pad = Vec3::new(half_voxel, half_voxel, half_voxel);
    let region = grid.voxels_within(bounds.min - pad, bounds.max + pad);
    if region.is_empty() {
        return (region, 0.0);
    }
    let tag = crate::buffer::age_tag(frame.number);
    let (nx, ny) = (grid.dims[0], grid.dims[1]);
    let cur_cols = cur.columns(&grid);
    let prev = prev_proj.as_ref().map(|pp| (pp, pp.columns(&grid)));
    let touched = std::sync::Mutex::new((VoxelBox::EMPTY, 0f64));
    // More slabs than threads, each taken by whichever thread is free: the halves of a
    // frame's region rarely hold the same work (see docs/performance.md).
    let parts = if threads > 1 { threads * SLABS_PER_THREAD } else { 1 };
    let arch = geom::simd::arch();
    for_each_part(buffer, region.lo[2] as usize, region.hi[2] as usize + 1, parts, |part| {
        let mut local = VoxelBox::EMPTY;
        let mut reach = 0f64;
        let mut scratch = RowScratch::with_capacity(nx);
        for k in region.lo[2].max(part.z0)..=region.hi[2].min(part.z1 - 1) {
            for j in region.lo[1]..=region.hi[1] {
                let (mut i0, mut i1) = (region.lo[0], region.hi[0]);
                let x0 = grid.voxel_centre(0, j as usize, k as usize);
                if row_ranges {
                    let cur_row = (cur.elevation(x0), cur.elevation_per_x(grid.spacing_mm.x));
                    let prev_row =
                        prev.as_ref().map(|(pp, _)| (pp.elevation(x0), pp.elevation_per_x(grid.spacing_mm.x)));
                    let Some((lo, hi)) = row_candidates(cur_row, prev_row, half_voxel, max_gap_mm) else { continue };
                    // Saturating casts: an unbounded side keeps the box's limit.
                    i0 = i0.max(lo.floor() as i64);
                    i1 = i1.min(hi.ceil() as i64);
                }
                let row = ((k - part.z0) as usize * ny + j as usize) * nx;
                let n = (i1 - i0 + 1).max(0) as usize;
                if n == 0 {
                    continue;
                }
                let (a, b) = (row + i0 as usize, row + i0 as usize + n);
                let out = RowOut {
                    sum: &mut part.sum[a..b],
                    weight: &mut part.weight[a..b],
                    age: &mut part.age[a..b],
                    acc: &mut part.acc[a..b],
                    values: &mut part.values[a..b],
                };
                let (i0u, i1u) = (i0 as usize, i0 as usize + n);
                let cur_row = RowAt::new(&cur_cols, cur.row(x0), i0u..i1u);
                // Compiled for the best instruction set this CPU has: the same
                // operations (the same bits) in its encoding and, for `wide`'s lanes, its
                // registers.
                let written = arch.dispatch(
                    #[inline(always)]
                    || match &prev {
                        Some((pp, cols)) => pair_row(
                            (&cur, &cur_row),
                            (pp, &RowAt::new(cols, pp.row(x0), i0u..i1u)),
                            out,
                            &mut scratch,
                            decay,
                            tag,
                            half_voxel,
                            max_gap_mm,
                        ),
                        None => single_row(&cur, &cur_row, out, decay, tag, half_voxel),
                    },
                );
                if let Some((first, last, near)) = written {
                    local.include([i0 + first as i64, j, k]);
                    local.include([i0 + last as i64, j, k]);
                    reach = reach.max(near);
                }
            }
        }
        if let Ok(mut t) = touched.lock() {
            *t = (t.0.union(&local), t.1.max(reach));
        }
    });
    touched.into_inner().unwrap_or((VoxelBox::EMPTY, 0.0))
}
