//! The paper's backward mapping (section 2.1): walk the voxels of the slab between the
//! last two slices and interpolate linearly between the two slices' bilinear samples,
//! weighted by the voxel's distance to each plane. Only C0 continuous, but fast.

use geom::{Mat4, Vec3, VoxelBox};

use crate::kernel::{accumulate, for_each_part, normalised, slice_axes, Decay};
use crate::plus::{ImageMask, PreparedMask};
use crate::{Frame, ReconBuffer, Sample};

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

/// Pixel coordinates and signed elevation distance (mm) of reference points for one slice.
struct Projector<'a, T> {
    /// (px, py, elevation_mm) from reference mm.
    image_from_reference: Mat4,
    width: usize,
    height: usize,
    /// The last pixel's coordinates, `(width - 1, height - 1)` as floats.
    last_xy: [f64; 2],
    /// The mask's clip extent `[x0, x1 + 1, y0, y1 + 1]` as floats.
    clip: [f64; 4],
    /// Whether the clip rectangle leaves out part of the image (else every (x, y) inside
    /// the image passes it, and the test is skipped).
    clipped: bool,
    /// Whether the mask has a fan.
    fan: bool,
    pixels: &'a [T],
    mask: PreparedMask,
}

impl<T: Sample> Projector<'_, T> {
    fn new<'a>(
        pose: &Mat4,
        width: usize,
        height: usize,
        pixels: &'a [T],
        mask: &'a ImageMask,
    ) -> Option<Projector<'a, T>> {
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
            clipped: c[0] > 0 || c[1] < width as i64 - 1 || c[2] > 0 || c[3] < height as i64 - 1,
            fan: mask.has_fan(),
            pixels,
            mask,
        })
    }

    /// `m[r][0] * x` for each voxel column's centre x (mm) and each output r (pixel x,
    /// pixel y, elevation): the first product of each sum in [`at`], once per frame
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
    /// and its mask (the pixel nearest to them is valid). The clip rectangle is tested on
    /// `x + 0.5` as floats: for `v >= 0`, `floor(v) >= c0` iff `v >= c0` and
    /// `floor(v) <= c1` iff `v < c1 + 1`, so this is the integer test without the casts
    /// (float to integer casts saturate, several instructions each).
    #[inline(always)]
    fn sample_xy(&self, x: f64, y: f64) -> Option<f32> {
        if !(x >= 0.0 && y >= 0.0 && x <= self.last_xy[0] && y <= self.last_xy[1]) {
            return None;
        }
        let (xr, yr) = (x + 0.5, y + 0.5);
        let c = &self.clip;
        // (x, y) in the image: x + 0.5 lies in [0.5, width - 0.5], inside a clip of the
        // whole image.
        if self.clipped && !(xr >= c[0] && xr < c[1] && yr >= c[2] && yr < c[3]) {
            return None;
        }
        if self.fan && !self.mask.in_fan(xr as i64, yr as i64) {
            return None;
        }
        // x, y >= 0: truncation floors.
        let (xi, yi) = (x as i64, y as i64);
        let (x0, y0) = (xi as usize, yi as usize);
        let (fx, fy) = ((x - xi as f64) as f32, (y - yi as f64) as f32);
        // The four neighbours from one slice (one bounds check): the next column and row,
        // or the same ones on the last column and row.
        let dx = usize::from(x0 + 1 < self.width);
        let dy = if y0 + 1 < self.height { self.width } else { 0 };
        let o = y0 * self.width + x0;
        let q = &self.pixels[o..=o + dy + dx];
        let px = |i: usize| q[i].to_f32();
        let top = px(0) * (1.0 - fx) + px(dx) * fx;
        let bottom = px(dy) * (1.0 - fx) + px(dy + dx) * fx;
        Some(top * (1.0 - fy) + bottom * fy)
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

/// Output `r` (pixel x, pixel y, elevation mm) of a projector at voxel column `i` of a
/// row, from its [`Projector::columns`] and [`Projector::row`] constants: the affine map
/// `((m[r][0] x + m[r][1] y) + m[r][2] z) + m[r][3]` summed in this one order wherever it
/// is evaluated (the order decides the last bit, and so which voxels pass the tests).
#[inline]
fn at(cols: &[Vec<f64>; 3], row: &[(f64, f64, f64); 3], r: usize, i: usize) -> f64 {
    ((cols[r][i] + row[r].0) + row[r].1) + row[r].2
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
    for_each_part(buffer, region.lo[2] as usize, region.hi[2] as usize + 1, threads, |part| {
        let mut local = VoxelBox::EMPTY;
        let mut reach = 0f64;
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
                let cur_at = cur.row(x0);
                let prev_at = prev.as_ref().map(|(pp, cols)| (*pp, cols, pp.row(x0)));
                let row = ((k - part.z0) as usize * ny + j as usize) * nx;
                // The row's first and last written voxel (i only grows).
                let (mut first, mut last) = (i64::MAX, i64::MIN);
                for i in i0..=i1 {
                    let iu = i as usize;
                    // Cheap rejection by the signed distances before any projection.
                    let dc = at(&cur_cols, &cur_at, 2, iu);
                    let dp = prev_at.as_ref().map(|(_, cols, r)| at(cols, r, 2, iu));
                    match dp {
                        None if dc.abs() > half_voxel => continue,
                        Some(dp) if dc.abs() > half_voxel && (dp * dc > 0.0 || dp.abs() + dc.abs() > max_gap_mm) => {
                            continue
                        }
                        _ => {}
                    }
                    let Some(vc) = cur.sample_xy(at(&cur_cols, &cur_at, 0, iu), at(&cur_cols, &cur_at, 1, iu)) else {
                        continue;
                    };
                    let (value, near) = match (&prev_at, dp) {
                        (Some((pp, cols, r)), Some(dp)) => {
                            let prev_sample = if dp.abs() + dc.abs() <= max_gap_mm {
                                pp.sample_xy(at(cols, r, 0, iu), at(cols, r, 1, iu)).map(|vp| (vp, dp))
                            } else {
                                None
                            };
                            let Some((vp, dp)) =
                                prev_sample.or(if dc.abs() <= half_voxel { Some((vc, dc)) } else { None })
                            else {
                                continue;
                            };
                            if dp * dc > 0.0 && dc.abs() > half_voxel {
                                continue;
                            }
                            let (ap, ac) = (dp.abs(), dc.abs());
                            if dp * dc > 0.0 || ap + ac == 0.0 {
                                (vc, ac)
                            } else {
                                (((ac * vp as f64 + ap * vc as f64) / (ap + ac)) as f32, ap.min(ac))
                            }
                        }
                        _ => {
                            if dc.abs() > half_voxel {
                                continue;
                            }
                            (vc, dc.abs())
                        }
                    };
                    reach = reach.max(near);
                    let o = row + iu;
                    accumulate(
                        decay,
                        tag,
                        value,
                        1.0,
                        &mut part.sum[o],
                        &mut part.weight[o],
                        &mut part.age[o],
                        &mut part.acc[o],
                    );
                    // Each voxel is written once per frame: its value is final now (what a
                    // pass over the touched box afterwards would give, without reading
                    // the voxels this frame left alone).
                    if let Some(v) = normalised(part.sum[o], part.weight[o]) {
                        part.values[o] = v;
                    }
                    first = first.min(i);
                    last = i;
                }
                if first <= last {
                    local.include([first, j, k]);
                    local.include([last, j, k]);
                }
            }
        }
        if let Ok(mut t) = touched.lock() {
            *t = (t.0.union(&local), t.1.max(reach));
        }
    });
    touched.into_inner().unwrap_or((VoxelBox::EMPTY, 0.0))
}
