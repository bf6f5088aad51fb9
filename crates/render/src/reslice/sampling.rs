//! How a plane's pixels are sampled ([`Resampler`]): each pixel on its own from its row's
//! start in voxel coordinates, so the result depends neither on the thread count nor on
//! which pixels of a row are computed (the passes over the rows are in `passes`).

use geom::{Grid, Vec3, VoxelBox};

use super::normal_blend::{lerp, NormalBlend};
use super::{Interpolation, Plane, Slab, SlabMode};
use crate::volume::{Scalars, VolumeView};

/// A voxel's value.
#[inline]
fn value(data: &Scalars<'_>, i: usize) -> f64 {
    match data {
        Scalars::U8(v) => v[i] as f64,
        Scalars::F32(v) => v[i] as f64,
    }
}

/// The sample at voxel coordinates `q`: `None` outside the grid (a sample needs its voxel,
/// or for trilinear its cell, inside; half a voxel of rounding slack at the faces is
/// none) or where `reached` (a hit count per voxel, 0 = no frame reached it) marks a voxel
/// the sample weighs as unreached. Trilinear as three linear steps: exact at voxel centres.
#[inline]
fn sample_at(
    data: &Scalars<'_>,
    reached: Option<&[u16]>,
    d: [usize; 3],
    q: [f64; 3],
    interp: Interpolation,
) -> Option<f32> {
    for a in 0..3 {
        if !(q[a] >= -EDGE && q[a] <= (d[a] - 1) as f64 + EDGE) {
            return None;
        }
    }
    let q =
        [q[0].clamp(0.0, (d[0] - 1) as f64), q[1].clamp(0.0, (d[1] - 1) as f64), q[2].clamp(0.0, (d[2] - 1) as f64)];
    let index = |x: usize, y: usize, z: usize| (z * d[1] + y) * d[0] + x;
    match interp {
        Interpolation::Nearest => {
            let i = index(q[0].round() as usize, q[1].round() as usize, q[2].round() as usize);
            if reached.is_some_and(|r| r[i] == 0) {
                return None;
            }
            Some(value(data, i) as f32)
        }
        Interpolation::Linear => {
            let b = [0, 1, 2].map(|a| (q[a] as usize).min(d[a].saturating_sub(2)));
            let f = [0, 1, 2].map(|a| if d[a] == 1 { 0.0 } else { q[a] - b[a] as f64 });
            let n = [0, 1, 2].map(|a| (b[a] + 1).min(d[a] - 1));
            if let Some(r) = reached {
                // Every voxel of the cell with a weight must be reached.
                let pick = |a: usize, hi: bool| if hi { n[a] } else { b[a] };
                for k in 0..8usize {
                    let o = [k & 1 == 1, k >> 1 & 1 == 1, k >> 2 & 1 == 1];
                    if (0..3).any(|a| o[a] && f[a] == 0.0) {
                        continue;
                    }
                    if r[index(pick(0, o[0]), pick(1, o[1]), pick(2, o[2]))] == 0 {
                        return None;
                    }
                }
            }
            let lerp = |a: f64, c: f64, t: f64| a + (c - a) * t;
            let row = |y: usize, z: usize| lerp(value(data, index(b[0], y, z)), value(data, index(n[0], y, z)), f[0]);
            let plane = |z: usize| lerp(row(b[1], z), row(n[1], z), f[1]);
            Some(lerp(plane(b[2]), plane(n[2]), f[2]) as f32)
        }
    }
}

thread_local! {
    /// Buffers of [`NormalBlend`]s, kept between full reslices made on a thread (a live
    /// view's, a bench's repeats) so that each does not fault in fresh pages.
    static BLEND_BUFFERS: std::cell::RefCell<Vec<Vec<f32>>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Rounding slack at the grid's faces, voxels: a sample at `q` along an axis of `n`
/// voxels is inside when `-EDGE <= q <= n - 1 + EDGE`.
const EDGE: f64 = 1e-9;

#[inline]
fn axis_inside(n: usize, q: f64) -> bool {
    q >= -EDGE && q <= (n - 1) as f64 + EDGE
}

/// The cell and weight of `q` along an axis of `n` voxels, as [`sample_at`] takes them:
/// the lower and upper voxel, the upper's weight.
#[inline]
fn axis_cell(n: usize, q: f64) -> (usize, usize, f32) {
    let q = q.clamp(0.0, (n - 1) as f64);
    let b = (q as usize).min(n.saturating_sub(2));
    let f = if n == 1 { 0.0 } else { q - b as f64 };
    (b, (b + 1).min(n - 1), f as f32)
}

/// A plane set up for sampling: per row and slab offset the first pixel's position in
/// voxels, one pixel's step along the row in voxels.
pub(super) struct Resampler<'a> {
    vol: &'a VolumeView<'a>,
    reached: Option<&'a [u16]>,
    plane: Plane,
    interp: Interpolation,
    /// Offsets along the normal, mm (one, 0, without a slab).
    offsets: Vec<f64>,
    mode: SlabMode,
    /// One pixel along a row, in voxels.
    du: [f64; 3],
    /// The grid axes the rows run along and down the columns, when the plane is one of
    /// the grid's (its rows along an axis, its columns along another) and trilinear
    /// without a slab: each row then blends its two fixed axes once per voxel (the normal
    /// first, then the column axis) and steps along the third.
    row_axis: Option<(usize, usize)>,
    /// For such a plane, each column's cell along the row axis: the same for every row
    /// (each row starts at the same coordinate along it).
    columns: Option<Columns>,
    /// For such a plane in a full reslice, its voxels blended over the normal once.
    normal_blend: Option<NormalBlend>,
}

/// The cells of a grid plane's columns along its row axis.
struct Columns {
    /// The rows' start along the row axis, voxels (a row starting elsewhere does not use
    /// the table).
    start: f64,
    /// Per column: the lower and upper voxel along the axis and the weight of the upper.
    cells: Vec<(u32, u32, f32)>,
    /// The first and last column whose sample lies inside the grid along the axis
    /// (`first > last`: none).
    first: usize,
    last: usize,
}

impl<'a> Resampler<'a> {
    pub(super) fn new(
        vol: &'a VolumeView<'a>,
        reached: Option<&'a [u16]>,
        plane: &Plane,
        interp: Interpolation,
        slab: Option<Slab>,
    ) -> Self {
        let g = &vol.grid;
        let offsets: Vec<f64> = match slab {
            Some(s) if s.thickness_mm > 0.0 => {
                let step = g.min_spacing_mm();
                let k = (s.thickness_mm / step).floor() as i64 / 2;
                (-k..=k).map(|i| i as f64 * step).collect()
            }
            _ => vec![0.0],
        };
        let du = [0, 1, 2].map(|a| plane.u.get(a) * plane.spacing_mm[0] / g.spacing_mm.get(a));
        let axis_of = |w: Vec3| (0..3).find(|&a| w.get(a) == 1.0 && (0..3).all(|b| b == a || w.get(b) == 0.0));
        let row_axis = match (axis_of(plane.u), axis_of(plane.v)) {
            (Some(a), Some(b)) if a != b && interp == Interpolation::Linear && offsets.len() == 1 => Some((a, b)),
            _ => None,
        };
        let mut r = Resampler {
            vol,
            reached,
            plane: *plane,
            interp,
            offsets,
            mode: slab.map_or(SlabMode::Mip, |s| s.mode),
            du,
            row_axis,
            columns: None,
            normal_blend: None,
        };
        r.columns = row_axis.map(|(a, _)| r.columns_along(a));
        r
    }

    /// For a full reslice of a grid plane: blends the voxels its rows read over the
    /// normal once ([`NormalBlend`]); the rows give the same bits with or without it.
    pub(super) fn with_normal_blend(mut self) -> Self {
        let (Some((u_axis, v_axis)), Some(c)) = (self.row_axis, self.columns.as_ref()) else {
            return self;
        };
        let d = self.vol.grid.dims;
        let normal = 3 - u_axis - v_axis;
        let q0 = self.row_starts(0)[0];
        if c.first > c.last || !axis_inside(d[normal], q0[normal]) {
            return self;
        }
        let (a0, a1) = (c.cells[c.first], c.cells[c.last]);
        let u = a0.0.min(a1.0) as usize..=a0.1.max(a1.1) as usize;
        let (mut lo, mut hi) = (usize::MAX, 0usize);
        for j in 0..self.plane.height {
            let q = self.row_starts(j)[0][v_axis];
            if axis_inside(d[v_axis], q) {
                let (b, n, _) = axis_cell(d[v_axis], q);
                (lo, hi) = (lo.min(b), hi.max(n));
            }
        }
        if lo > hi {
            return self;
        }
        let (axes, cell) = ((u_axis, v_axis, normal), axis_cell(d[normal], q0[normal]));
        let buffer = BLEND_BUFFERS.with(|b| b.borrow_mut().pop()).unwrap_or_default();
        self.normal_blend = match self.vol.data {
            Scalars::U8(v) => NormalBlend::new(buffer, v, d, axes, cell, u, lo..=hi),
            Scalars::F32(v) => NormalBlend::new(buffer, v, d, axes, cell, u, lo..=hi),
        };
        self
    }

    /// Gives the normal blend's buffer back to this thread's pool.
    pub(super) fn release(self) {
        if let Some(b) = self.normal_blend {
            let values = b.into_values();
            BLEND_BUFFERS.with(|p| {
                let mut pool = p.borrow_mut();
                if pool.len() < 4 {
                    pool.push(values);
                }
            });
        }
    }

    /// The [`Columns`] of a grid plane whose rows run along `axis`.
    fn columns_along(&self, axis: usize) -> Columns {
        let start = self.row_starts(0)[0][axis];
        let n = self.vol.grid.dims[axis];
        let (mut first, mut last) = (usize::MAX, 0usize);
        let cells = (0..self.plane.width)
            .map(|i| {
                let q = start + i as f64 * self.du[axis];
                if axis_inside(n, q) {
                    first = first.min(i);
                    last = i;
                }
                let (b, up, f) = axis_cell(n, q);
                (b as u32, up as u32, f)
            })
            .collect();
        if first == usize::MAX {
            (first, last) = (1, 0);
        }
        Columns { start, cells, first, last }
    }

    /// Row `j`'s first pixel per slab offset, in voxels.
    fn row_starts(&self, j: usize) -> Vec<[f64; 3]> {
        let g: &Grid = &self.vol.grid;
        let normal = self.plane.normal();
        let to_voxel = |p: Vec3| [0, 1, 2].map(|a| (p.get(a) - g.origin_mm.get(a)) / g.spacing_mm.get(a));
        self.offsets.iter().map(|&t| to_voxel(self.plane.point(0, j) + normal * t)).collect()
    }

    /// Pixel `i` of the row that starts at `starts`: its value, or `None` when no sample
    /// across the slab is reached.
    #[inline]
    fn pixel(&self, i: usize, starts: &[[f64; 3]]) -> Option<f32> {
        let (mut acc, mut count, mut sum) = (f32::NEG_INFINITY, 0usize, 0.0f64);
        let x = i as f64;
        let du = self.du;
        for q0 in starts {
            let q = [q0[0] + x * du[0], q0[1] + x * du[1], q0[2] + x * du[2]];
            if let Some(v) = sample_at(&self.vol.data, self.reached, self.vol.grid.dims, q, self.interp) {
                acc = acc.max(v);
                sum += v as f64;
                count += 1;
            }
        }
        (count > 0).then(|| match self.mode {
            SlabMode::Mip => acc,
            SlabMode::Mean => (sum / count as f64) as f32,
        })
    }

    /// Writes pixels `range` of row `j`. Without a slab, the pixels whose trilinear cell
    /// lies wholly inside the grid (an interval of the row) take the fast path, the others
    /// [`Resampler::pixel`]; which path a pixel takes depends only on its row and column,
    /// so a partial rewrite of the row gives the same bits as a whole one.
    pub(super) fn write_row(
        &self,
        j: usize,
        range: std::ops::Range<usize>,
        values: &mut [f32],
        hits: &mut [bool],
        scratch: &mut Vec<f32>,
    ) {
        let starts = self.row_starts(j);
        if let Some(axes) = self.row_axis {
            match self.vol.data {
                Scalars::U8(v) => self.axis_run(v, axes, starts[0], range, values, hits, scratch),
                Scalars::F32(v) => self.axis_run(v, axes, starts[0], range, values, hits, scratch),
            }
            return;
        }
        let inner = if starts.len() == 1 { self.interior(starts[0]) } else { None };
        let mut i = range.start;
        while i < range.end {
            if let Some((_, hi)) = inner.filter(|&(lo, hi)| i >= lo && i <= hi) {
                let end = (hi + 1).min(range.end);
                match self.vol.data {
                    Scalars::U8(v) => self.fast_run(v, starts[0], i..end, values, hits),
                    Scalars::F32(v) => self.fast_run(v, starts[0], i..end, values, hits),
                }
                i = end;
                continue;
            }
            let got = self.pixel(i, &starts);
            hits[i] = got.is_some();
            values[i] = got.unwrap_or(0.0);
            i += 1;
        }
    }

    /// Pixels `run` of a row along grid axis `axis` from `q0` (trilinear; its columns
    /// along `v_axis`): the two other axes' cell and weights are the same for the whole
    /// row, so each voxel along it is blended over them once (the normal, then the column
    /// axis), and each pixel is a linear step between two blends. A
    /// sample outside the grid (half a voxel of rounding slack at the faces is none) or on
    /// a weighed voxel the mask marks unreached is unreached.
    fn axis_run<T: Copy + Into<f32>>(
        &self,
        v: &[T],
        (axis, v_axis): (usize, usize),
        q0: [f64; 3],
        run: std::ops::Range<usize>,
        values: &mut [f32],
        hits: &mut [bool],
        blend: &mut Vec<f32>,
    ) {
        let d = self.vol.grid.dims;
        let stride = [1, d[0], d[0] * d[1]];
        let inside = |a: usize, q: f64| axis_inside(d[a], q);
        let cell = |a: usize, q: f64| axis_cell(d[a], q);
        let (c1, c2) = (3 - axis - v_axis, v_axis);
        let clear = |values: &mut [f32], hits: &mut [bool], r: std::ops::Range<usize>| {
            values[r.clone()].fill(0.0);
            hits[r].fill(false);
        };
        if !(inside(c1, q0[c1]) && inside(c2, q0[c2])) || run.is_empty() {
            clear(values, hits, run);
            return;
        }
        let (b1, n1, f1) = cell(c1, q0[c1]);
        let (b2, n2, f2) = cell(c2, q0[c2]);
        // Per column: its cell along the axis, or `None` outside the grid; from the plane's
        // table when the row starts where the table's rows do (always, for the grid's own
        // planes), computed otherwise: the same cells either way.
        let (s, du) = (q0[axis], self.du[axis]);
        let table = self.columns.as_ref().filter(|c| c.start.to_bits() == s.to_bits());
        let column = |i: usize| -> Option<(usize, usize, f32)> {
            match table {
                Some(c) => (i >= c.first && i <= c.last).then(|| {
                    let (b, up, f) = c.cells[i];
                    (b as usize, up as usize, f)
                }),
                None => {
                    let q = s + i as f64 * du;
                    inside(axis, q).then(|| cell(axis, q))
                }
            }
        };
        // The inside columns are one interval of the row (the position is monotonic).
        let Some(first) = run.clone().find(|&i| column(i).is_some()) else {
            clear(values, hits, run);
            return;
        };
        let last = run.clone().rev().find(|&i| column(i).is_some()).unwrap_or(first);
        clear(values, hits, run.start..first);
        clear(values, hits, last + 1..run.end);
        let (a0, a1) = (column(first).unwrap_or_default(), column(last).unwrap_or_default());
        let (lo, hi) = (a0.0.min(a1.0), a0.1.max(a1.1));
        let base = |b1: usize, b2: usize| b1 * stride[c1] + b2 * stride[c2];
        let (i00, i10, i01, i11) = (base(b1, b2), base(n1, b2), base(b1, n2), base(n1, n2));
        // Each voxel along the row, blended over the two fixed axes once: from the plane's
        // blend over the normal (two contiguous rows) where it holds the row, else from four
        // strided runs of the volume zipped (no index arithmetic or bounds check a voxel).
        let normal_rows = self
            .normal_blend
            .as_ref()
            .filter(|p| p.cell.0 == b1 && p.cell.1 == n1 && p.cell.2.to_bits() == f1.to_bits())
            .and_then(|p| Some((p.row(b2, lo..=hi)?, p.row(n2, lo..=hi)?)));
        blend.clear();
        match normal_rows {
            Some((r0, r1)) => blend.extend(r0.iter().zip(r1).map(|(&a, &c)| lerp(a, c, f2))),
            None => {
                let st = stride[axis];
                let run_of = |base: usize| v[base + lo * st..=base + hi * st].iter().step_by(st);
                blend.extend(
                    run_of(i00).zip(run_of(i10)).zip(run_of(i01)).zip(run_of(i11)).map(|(((&a, &b), &c), &e)| {
                        lerp(lerp(a.into(), b.into(), f1), lerp(c.into(), e.into(), f1), f2)
                    }),
                );
            }
        }
        let blend = &blend[..];
        match (self.reached, table) {
            // The common case, from the table: one linear step per pixel.
            (None, Some(c)) => {
                let (vals, hs, cells) = (&mut values[first..=last], &mut hits[first..=last], &c.cells[first..=last]);
                for ((val, hit), &(b, up, f)) in vals.iter_mut().zip(hs.iter_mut()).zip(cells) {
                    let (x0, x1) = (blend[b as usize - lo], blend[up as usize - lo]);
                    *hit = true;
                    *val = lerp(x0, x1, f);
                }
            }
            (None, None) => {
                for i in first..=last {
                    let (b, up, f) = column(i).unwrap_or_default();
                    hits[i] = true;
                    values[i] = lerp(blend[b - lo], blend[up - lo], f);
                }
            }
            (Some(r), _) => {
                let ok: Vec<bool> = (lo..=hi)
                    .map(|x| {
                        let o = x * stride[axis];
                        let r = |i: usize| r[i + o] != 0;
                        r(i00) && (f1 == 0.0 || r(i10)) && (f2 == 0.0 || (r(i01) && (f1 == 0.0 || r(i11))))
                    })
                    .collect();
                for i in first..=last {
                    let (b, up, f) = column(i).unwrap_or_default();
                    let (b, up) = (b - lo, up - lo);
                    let reached = ok[b] && (f == 0.0 || ok[up]);
                    hits[i] = reached;
                    values[i] = if reached { lerp(blend[b], blend[up], f) } else { 0.0 };
                }
            }
        }
    }

    /// The row's pixels (from `q0`) whose sample lies strictly inside the grid's last
    /// cell on every axis (`0 <= q < n - 1`), as an inclusive range.
    fn interior(&self, q0: [f64; 3]) -> Option<(usize, usize)> {
        let d = self.vol.grid.dims;
        let w = self.plane.width;
        let du = self.du;
        let inside = |i: usize| {
            let x = i as f64;
            (0..3).all(|a| {
                let q = q0[a] + x * du[a];
                q >= 0.0 && q < (d[a] - 1) as f64
            })
        };
        let (mut lo, mut hi) = (0.0f64, (w - 1) as f64);
        for a in 0..3 {
            let (top, s, step) = ((d[a] - 1) as f64, q0[a], du[a]);
            if step.abs() < 1e-12 {
                if !(s >= 0.0 && s < top) {
                    return None;
                }
                continue;
            }
            let (t0, t1) = ((0.0 - s) / step, (top - s) / step);
            lo = lo.max(t0.min(t1));
            hi = hi.min(t0.max(t1));
        }
        if lo.partial_cmp(&hi).is_none_or(|o| o == std::cmp::Ordering::Greater) {
            return None;
        }
        // The interval in exact arithmetic, then trimmed to the pixels that are inside as
        // computed (the position grows monotonically along the row).
        let (mut a, mut b) = (lo.ceil().max(0.0) as usize, (hi.floor().max(0.0) as usize).min(w - 1));
        while a <= b && !inside(a) {
            a += 1;
        }
        while b >= a && !inside(b) {
            if b == 0 {
                return None;
            }
            b -= 1;
        }
        (a <= b).then_some((a, b))
    }

    /// Pixels `run` of a row from `q0`, all inside the grid: trilinear (or nearest) with
    /// no bounds checks beyond the slice's, the reached mask checked on the voxels the
    /// sample weighs.
    fn fast_run<T: Copy + Into<f32>>(
        &self,
        v: &[T],
        q0: [f64; 3],
        run: std::ops::Range<usize>,
        values: &mut [f32],
        hits: &mut [bool],
    ) {
        let d = self.vol.grid.dims;
        let (sy, sz) = (d[0], d[0] * d[1]);
        let du = self.du;
        let reached = self.reached;
        for i in run {
            let x = i as f64;
            let q = [q0[0] + x * du[0], q0[1] + x * du[1], q0[2] + x * du[2]];
            if self.interp == Interpolation::Nearest {
                let k = (q[2].round() as usize * d[1] + q[1].round() as usize) * d[0] + q[0].round() as usize;
                let ok = reached.is_none_or(|r| r[k] != 0);
                hits[i] = ok;
                values[i] = if ok { v[k].into() } else { 0.0 };
                continue;
            }
            let b = [q[0] as usize, q[1] as usize, q[2] as usize];
            let f = [(q[0] - b[0] as f64) as f32, (q[1] - b[1] as f64) as f32, (q[2] - b[2] as f64) as f32];
            let k = (b[2] * d[1] + b[1]) * d[0] + b[0];
            if let Some(r) = reached {
                // Every voxel with a weight must be reached (a zero fraction weighs only
                // the lower neighbour).
                let (nx, ny, nz) = (f[0] != 0.0, f[1] != 0.0, f[2] != 0.0);
                let ok = |o: usize| r[k + o] != 0;
                let row = |o: usize| ok(o) && (!nx || ok(o + 1));
                let plane = |o: usize| row(o) && (!ny || row(o + sy));
                if !(plane(0) && (!nz || plane(sz))) {
                    hits[i] = false;
                    values[i] = 0.0;
                    continue;
                }
            }
            let at = |o: usize| -> f32 { v[k + o].into() };
            let lerp = |a: f32, c: f32, t: f32| a + (c - a) * t;
            let row = |o: usize| lerp(at(o), at(o + 1), f[0]);
            let plane = |o: usize| lerp(row(o), row(o + sy), f[1]);
            hits[i] = true;
            values[i] = lerp(plane(0), plane(sz), f[2]);
        }
    }

    /// The pixels of row `j` whose samples may read a voxel of `changed` (a conservative
    /// range: every sample's cell within one voxel of the box, with rounding slack).
    pub(super) fn touched(&self, j: usize, changed: &VoxelBox) -> Option<std::ops::Range<usize>> {
        const SLACK: f64 = 1e-6;
        let w = self.plane.width;
        let (mut first, mut last) = (usize::MAX, 0usize);
        for q0 in self.row_starts(j) {
            let (mut lo_i, mut hi_i) = (0.0f64, (w - 1) as f64);
            for a in 0..3 {
                let (lo, hi) = (changed.lo[a] as f64 - 1.0 - SLACK, changed.hi[a] as f64 + 1.0 + SLACK);
                let (s, d) = (q0[a], self.du[a]);
                if d.abs() < 1e-12 {
                    if !(s >= lo && s <= hi) {
                        (lo_i, hi_i) = (1.0, 0.0);
                    }
                    continue;
                }
                let (t0, t1) = ((lo - s) / d, (hi - s) / d);
                lo_i = lo_i.max(t0.min(t1));
                hi_i = hi_i.min(t0.max(t1));
            }
            if lo_i <= hi_i {
                first = first.min((lo_i.floor().max(0.0) as usize).saturating_sub(1));
                last = last.max(((hi_i.ceil() as usize) + 1).min(w - 1));
            }
        }
        (first <= last).then(|| first..last + 1)
    }
}
