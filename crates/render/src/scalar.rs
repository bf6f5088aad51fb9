//! Post-classified sampling of u8 volumes (the fast path and the default): rays sample the
//! scalar volume itself by fixed-point trilinear interpolation and classify each sample
//! with a table built from the current transfer function (as VTK's FixedPoint caster
//! does), so value shading needs no shade buffer and a transfer-function edit needs no
//! reshading. Empty space is skipped with min/max blocks tested against the current table;
//! MIP takes the maximum *scalar* along the ray and classifies it once.
//!
//! Fixed point: positions carry [`POS_FRAC`] fractional bits (sample k of a ray is
//! `p0 + k * dp`, exact in integers, so every path that samples index k gets the same
//! value bit for bit); trilinear weights carry 10 bits; an interpolated value is 8.10
//! fixed ([`VALUE_ONE`] per scalar unit) and is classified at 1/16 of a scalar unit.

use crate::shade::Rgba;
use crate::tf::{corrected_opacity, TransferFunction};

mod blocks;
pub use blocks::{update_visibility, visibility, BlockRanges, Visibility};

/// Cells per side of a min/max block (the fine skip: a sample in an invisible block is
/// not computed).
pub const BLOCK: usize = 4;
/// Blocks per side of a coarse block (the leap: a ray jumps over an invisible coarse
/// block, 16 cells a side, in one step).
pub const COARSE: usize = 4;
pub(crate) const COARSE_CELLS: usize = BLOCK * COARSE;
/// Coarse blocks per side of a top block (64 cells a side: long leaps through wide
/// empty space).
const TOP_CELLS: usize = COARSE_CELLS * COARSE;
/// Fractional bits of sample positions.
pub const POS_FRAC: u32 = 20;
/// Fractional bits of interpolated values and weights: 8.10 values are the scalar << this.
pub(crate) const WEIGHT_BITS: u32 = 10;
/// One scalar unit in interpolated values (8.10 fixed point).
pub const VALUE_ONE: u32 = 1 << WEIGHT_BITS;
/// Classification steps per scalar unit.
pub const TABLE_STEPS: usize = 16;
const TABLE_SHIFT: u32 = WEIGHT_BITS - 4;
/// Entries of a classification table: values 0, 1/16, .., 255.
pub const TABLE_LEN: usize = 255 * TABLE_STEPS + 1;

/// Entries of the padded over table ([`ScalarTable::over_padded`]), a power of two.
pub(crate) const PADDED_LEN: usize = (TABLE_LEN + 1).next_power_of_two();

/// The table index a cache stores for a sample not computed (in an invisible block):
/// classifies as transparent.
pub const SKIPPED: u16 = TABLE_LEN as u16;

/// Table index of an interpolated value (rounded to the nearest 1/16).
#[inline(always)]
pub fn table_index(v: u32) -> usize {
    ((v + (1 << (TABLE_SHIFT - 1))) >> TABLE_SHIFT) as usize
}

/// The classification of interpolated values for one transfer function and ray step:
/// premultiplied, opacity-corrected RGBA for over / additive; premultiplied RGBA with the
/// uncorrected opacity for MIP (one sample per ray, not a length of ray).
#[derive(Clone, Debug)]
pub struct ScalarTable {
    over: Vec<Rgba>,
    /// The unpremultiplied colour (for Phong, which shades it before premultiplying).
    color: Vec<[f32; 3]>,
    mip: Vec<Rgba>,
    /// Prefix counts of `over` entries with a non-zero opacity (len TABLE_LEN + 1).
    visible_prefix: Vec<u32>,
}

impl ScalarTable {
    /// The table for samples `step_mm` apart; `default_unit_mm` is the opacity unit when
    /// the TF names none (the smallest voxel spacing).
    pub fn new(tf: &TransferFunction, step_mm: f64, default_unit_mm: f64) -> Self {
        let unit = tf.opacity_unit_mm.unwrap_or(default_unit_mm);
        let mut over = Vec::with_capacity(TABLE_LEN);
        let mut color = Vec::with_capacity(TABLE_LEN + 1);
        let mut mip = Vec::with_capacity(TABLE_LEN);
        for i in 0..TABLE_LEN {
            let x = i as f32 / TABLE_STEPS as f32;
            let c = tf.color_at(x);
            let a0 = tf.opacity_at(x).clamp(0.0, 1.0);
            let a = corrected_opacity(a0, step_mm, unit);
            over.push([c[0] * a, c[1] * a, c[2] * a, a]);
            color.push(c);
            mip.push([c[0] * a0, c[1] * a0, c[2] * a0, a0]);
        }
        let mut visible_prefix = Vec::with_capacity(TABLE_LEN + 1);
        let mut n = 0u32;
        visible_prefix.push(0);
        for e in &over {
            n += u32::from(e[3] > 0.0);
            visible_prefix.push(n);
        }
        // SKIPPED: transparent.
        over.push([0.0; 4]);
        mip.push([0.0; 4]);
        color.push([0.0; 3]);
        // Transparent up to a power of two: indices masked to it need no bounds check.
        over.resize(PADDED_LEN, [0.0; 4]);
        ScalarTable { over, color, mip, visible_prefix }
    }

    /// The over / additive entries (index [`SKIPPED`] and above transparent), padded to
    /// [`PADDED_LEN`]: an index masked with `PADDED_LEN - 1` is in bounds.
    #[inline(always)]
    pub(crate) fn over_padded(&self) -> Option<&[Rgba; PADDED_LEN]> {
        self.over.first_chunk()
    }

    /// Classified sample of interpolated value `v` (8.10 fixed) for over / additive.
    #[inline(always)]
    pub fn over(&self, v: u32) -> Rgba {
        self.over[table_index(v).min(TABLE_LEN - 1)]
    }

    /// Colour (not premultiplied) and corrected opacity of interpolated value `v`.
    #[inline(always)]
    pub fn color_alpha(&self, v: u32) -> ([f32; 3], f32) {
        let i = table_index(v).min(TABLE_LEN - 1);
        (self.color[i], self.over[i][3])
    }

    /// Classified sample of table index `i` (`SKIPPED` is transparent).
    #[inline(always)]
    pub fn over_at(&self, i: usize) -> Rgba {
        self.over[i.min(TABLE_LEN)]
    }

    /// The pixel of a MIP ray whose largest sample has table index `i`.
    #[inline]
    pub fn mip_at(&self, i: usize) -> Rgba {
        self.mip[i.min(TABLE_LEN)]
    }

    /// The pixel of a MIP ray whose largest interpolated value is `v`.
    #[inline]
    pub fn mip(&self, v: u32) -> Rgba {
        self.mip[table_index(v).min(TABLE_LEN - 1)]
    }

    /// True when every value this table shows (non-zero opacity) `other` shows too: what
    /// `other` hides, this table hides. (Leaves cached as skipped, or left as they were by
    /// a ray that was not resampled, classify as transparent under `other`; under this
    /// table they still do.)
    pub fn shows_within(&self, other: &ScalarTable) -> bool {
        self.over.iter().zip(&other.over).all(|(a, b)| a[3] <= 0.0 || b[3] > 0.0)
    }

    /// True when some value in `[lo, hi]` gets a non-zero opacity.
    #[inline]
    pub fn any_visible(&self, lo: u8, hi: u8) -> bool {
        let (a, b) = (lo as usize * TABLE_STEPS, hi as usize * TABLE_STEPS);
        self.visible_prefix[b + 1] > self.visible_prefix[a]
    }
}

/// A ray in fixed point: sample k at `p0 + k * dp`.
#[derive(Clone, Copy, Debug)]
pub struct FixedRay {
    /// First sample position, voxels << POS_FRAC.
    pub p0: [i64; 3],
    /// Step, voxels << POS_FRAC.
    pub dp: [i64; 3],
}

impl FixedRay {
    /// The fixed-point form of `u0 + k * du` (continuous voxel coordinates).
    pub fn new(u0: [f64; 3], du: [f64; 3]) -> Self {
        let s = (1u64 << POS_FRAC) as f64;
        // Far outside positions saturate; the sampler clamps them to the volume.
        // Truncation (`round` is a library call on the baseline target); every path
        // makes its rays here, so all sample the same points.
        let fix = |v: f64| (v * s).clamp(-1e15, 1e15) as i64;
        // Element by element (`array::map` compiles to a guarded loop here).
        FixedRay { p0: [fix(u0[0]), fix(u0[1]), fix(u0[2])], dp: [fix(du[0]), fix(du[1]), fix(du[2])] }
    }

    /// The reciprocal of the step per axis (0 where the step is): what a leap out of a
    /// block divides by.
    #[inline]
    pub fn inv_dp(&self) -> [f64; 3] {
        self.dp.map(|d| if d == 0 { 0.0 } else { 1.0 / d as f64 })
    }

    /// Position of sample `k`.
    #[inline(always)]
    pub fn at(&self, k: u32) -> [i64; 3] {
        let k = k as i64;
        [self.p0[0] + k * self.dp[0], self.p0[1] + k * self.dp[1], self.p0[2] + k * self.dp[2]]
    }
}

/// Fixed-point trilinear sampling of a u8 volume (every axis at least 2 voxels).
#[derive(Clone, Copy, Debug)]
pub struct Sampler<'a> {
    data: &'a [u8],
    nx: usize,
    nxy: usize,
    max_pos: [i64; 3],
    max_cell: [i64; 3],
    bx: usize,
    bxy: usize,
    cx: usize,
    cxy: usize,
    tx: usize,
    txy: usize,
}

/// Where a sample falls: its cell's first voxel (linear index), its block and its weights.
#[derive(Clone, Copy, Debug)]
pub struct Located {
    /// Linear index of the cell's lowest corner.
    pub voxel: usize,
    /// Linear block index.
    pub block: usize,
    cell: [usize; 3],
    w: [i32; 3],
}

impl<'a> Sampler<'a> {
    /// A sampler of `data` (`dims` voxels, x fastest); `None` when an axis has fewer than
    /// two voxels or `data` has the wrong length (the caller renders another way).
    pub fn new(data: &'a [u8], dims: [usize; 3]) -> Option<Self> {
        if dims.iter().any(|&d| !(2..=(1 << 30)).contains(&d)) || data.len() != dims.iter().product::<usize>() {
            return None;
        }
        let bd = dims.map(|d| (d - 1).div_ceil(BLOCK));
        let cd = bd.map(|b| b.div_ceil(COARSE));
        let td = cd.map(|b| b.div_ceil(COARSE));
        Some(Sampler {
            data,
            nx: dims[0],
            nxy: dims[0] * dims[1],
            max_pos: dims.map(|d| ((d - 1) as i64) << POS_FRAC),
            max_cell: dims.map(|d| (d - 2) as i64),
            bx: bd[0],
            bxy: bd[0] * bd[1],
            cx: cd[0],
            cxy: cd[0] * cd[1],
            tx: td[0],
            txy: td[0] * td[1],
        })
    }

    #[inline(always)]
    fn finish(&self, c: [usize; 3], w: [i32; 3]) -> Located {
        let shift = BLOCK.trailing_zeros();
        Located {
            voxel: c[0] + c[1] * self.nx + c[2] * self.nxy,
            block: (c[0] >> shift) + (c[1] >> shift) * self.bx + (c[2] >> shift) * self.bxy,
            cell: c,
            w,
        }
    }

    /// Clamps `p` into the volume and finds its cell, block and weights.
    #[inline(always)]
    pub fn locate(&self, p: [i64; 3]) -> Located {
        let mut c = [0usize; 3];
        let mut w = [0i32; 3];
        for a in 0..3 {
            let q = p[a].clamp(0, self.max_pos[a]);
            let cell = (q >> POS_FRAC).min(self.max_cell[a]);
            w[a] = ((q - (cell << POS_FRAC)) >> (POS_FRAC - WEIGHT_BITS)) as i32;
            c[a] = cell as usize;
        }
        self.finish(c, w)
    }

    /// True when every position inside the volume (voxels << [`POS_FRAC`]) fits an i32.
    #[inline]
    pub(crate) fn positions_fit_i32(&self) -> bool {
        self.max_pos.iter().all(|&m| m <= i32::MAX as i64)
    }

    /// The volume's voxels.
    #[inline(always)]
    pub(crate) fn data(&self) -> &'a [u8] {
        self.data
    }

    /// Voxels a row (x).
    #[inline(always)]
    pub(crate) fn row_len(&self) -> usize {
        self.nx
    }

    /// Voxels a slice (x y).
    #[inline(always)]
    pub(crate) fn slice_len(&self) -> usize {
        self.nxy
    }

    /// The largest cell index per axis (voxels less two).
    #[inline(always)]
    pub(crate) fn max_cells(&self) -> [i64; 3] {
        self.max_cell
    }

    /// Blocks a row and a slice of blocks.
    #[inline(always)]
    pub(crate) fn block_strides(&self) -> [usize; 2] {
        [self.bx, self.bxy]
    }

    /// The side (cells) of the block to leap out of from `l`: its top block when
    /// `top_hidden(top index)`, else its coarse block.
    #[inline(always)]
    pub(crate) fn leap_cells(&self, l: &Located, top_hidden: impl Fn(usize) -> bool) -> usize {
        if top_hidden(self.top(l)) {
            TOP_CELLS
        } else {
            COARSE_CELLS
        }
    }

    /// [`Sampler::locate`] for a `p` known to lie in `[0, max)` on every axis (no clamps).
    #[inline(always)]
    pub(crate) fn locate_inside(&self, p: [i64; 3]) -> Located {
        let cell = |v: i64| (v >> POS_FRAC) as usize;
        let weight = |v: i64| ((v & ((1 << POS_FRAC) - 1)) >> (POS_FRAC - WEIGHT_BITS)) as i32;
        let c = [cell(p[0]), cell(p[1]), cell(p[2])];
        let w = [weight(p[0]), weight(p[1]), weight(p[2])];
        self.finish(c, w)
    }

    /// True when samples `a` and `b` of `ray` (so every sample between) lie strictly
    /// inside the last cell's far face on every axis: no clamping is needed.
    #[inline]
    pub(crate) fn inside(&self, ray: &FixedRay, a: u32, b: u32) -> bool {
        let (pa, pb) = (ray.at(a), ray.at(b));
        (0..3).all(|x| pa[x] >= 0 && pb[x] >= 0 && pa[x] < self.max_pos[x] && pb[x] < self.max_pos[x])
    }

    /// Linear index of the coarse block of a located sample.
    #[inline(always)]
    pub(crate) fn coarse(&self, l: &Located) -> usize {
        let shift = COARSE_CELLS.trailing_zeros();
        (l.cell[0] >> shift) + (l.cell[1] >> shift) * self.cx + (l.cell[2] >> shift) * self.cxy
    }

    /// Linear index of the top block of a located sample.
    #[inline(always)]
    fn top(&self, l: &Located) -> usize {
        let shift = TOP_CELLS.trailing_zeros();
        (l.cell[0] >> shift) + (l.cell[1] >> shift) * self.tx + (l.cell[2] >> shift) * self.txy
    }

    /// The first sample index after `k` that may lie outside the block of `cells` cells a
    /// side (16 or 64) that holds `l` (never beyond the first one that does; at least
    /// `k + 1`).
    #[inline]
    pub(crate) fn leave(&self, ray: &FixedRay, inv_dp: &[f64; 3], k: u32, l: &Located, cells: usize) -> u32 {
        let p = ray.at(k);
        // Float to integer by truncation only (`floor` / `ceil` are library calls on the
        // baseline x86-64 target): for x >= 0 truncation is floor; a negative x (a
        // clamped position outside the volume) gives at most 1 step, as it must.
        let mut steps = i64::MAX;
        for a in 0..3 {
            let d = ray.dp[a];
            if d == 0 {
                continue;
            }
            let c0 = (l.cell[a] / cells * cells) as i64;
            // Samples while p + n d stays in [lo, hi) of this axis; margins of 1e-9
            // samples keep rounding from ever stepping past the first sample outside.
            let n = if d > 0 {
                // The first n with p + n d >= hi: ceil(x).
                let x = (((c0 + cells as i64) << POS_FRAC) - p[a]) as f64 * inv_dp[a] - 1e-9;
                let t = x as i64;
                t + i64::from((t as f64) < x)
            } else {
                // The first n with p + n d < lo: floor(x) + 1.
                let x = (p[a] - (c0 << POS_FRAC)) as f64 * -inv_dp[a] - 1e-9;
                x as i64 + 1
            };
            steps = steps.min(n);
        }
        k.saturating_add(steps.clamp(1, u32::MAX as i64) as u32)
    }

    /// The trilinear interpolation, with the sample's weights, of `f` at its cell's eight
    /// voxels (by linear voxel index).
    #[inline(always)]
    pub fn interpolate2(&self, l: &Located, f: impl Fn(usize) -> [f32; 2]) -> [f32; 2] {
        let (b, nx, nxy) = (l.voxel, self.nx, self.nxy);
        let w = l.w.map(|w| w as f32 / VALUE_ONE as f32);
        let lerp = |a: [f32; 2], c: [f32; 2], t: f32| [a[0] + (c[0] - a[0]) * t, a[1] + (c[1] - a[1]) * t];
        let x = |i: usize| lerp(f(i), f(i + 1), w[0]);
        let y0 = lerp(x(b), x(b + nx), w[1]);
        let y1 = lerp(x(b + nxy), x(b + nxy + nx), w[1]);
        lerp(y0, y1, w[2])
    }

    /// The interpolated value (8.10 fixed) at a located sample; always within the
    /// smallest and largest of the cell's eight voxels.
    #[inline(always)]
    pub fn value(&self, l: &Located) -> u32 {
        let d = self.data;
        let (b, nx, nxy) = (l.voxel, self.nx, self.nxy);
        let [wx, wy, wz] = l.w;
        let x = |i: usize| -> i32 {
            // One bounds check for the pair.
            let pair = &d[i..i + 2];
            let (a, c) = (pair[0] as i32, pair[1] as i32);
            (a << WEIGHT_BITS) + (c - a) * wx
        };
        let lerp = |a: i32, c: i32, t: i32| a + (((c - a) * t) >> WEIGHT_BITS);
        let y0 = lerp(x(b), x(b + nx), wy);
        let y1 = lerp(x(b + nxy), x(b + nxy + nx), wy);
        lerp(y0, y1, wz) as u32
    }
}

/// Calls `f(k, value, where)` for the samples `k` in `[a, b]` whose block is visible;
/// stops when `f` returns false. Samples in invisible blocks are transparent under the table
/// `visible` was made for and are not computed; invisible coarse and top blocks are leapt over.
#[inline(always)]
pub fn march_visible(
    s: &Sampler<'_>,
    visible: &Visibility,
    ray: &FixedRay,
    a: u32,
    b: u32,
    mut f: impl FnMut(u32, u32, &Located) -> bool,
) {
    if a > b {
        return;
    }
    let inside = s.inside(ray, a, b);
    let locate = |p: [i64; 3]| if inside { s.locate_inside(p) } else { s.locate(p) };
    // Both ends in one hidden block (top, coarse or fine): so is every sample between (the
    // samples lie on a segment, clamping keeps them between the ends per axis), and none
    // is computed. Most rays of an update cross a thin slab through hidden space.
    let (la, lb) = (locate(ray.at(a)), locate(ray.at(b)));
    if (s.top(&la) == s.top(&lb) && visible.top[s.top(&la)] == 0)
        || (s.coarse(&la) == s.coarse(&lb) && visible.coarse[s.coarse(&la)] == 0)
        || (la.block == lb.block && visible.block[la.block] == 0)
    {
        return;
    }
    // Made at the first leap only (most rays of an update take a few samples and none).
    let mut inv_dp: Option<[f64; 3]> = None;
    let dp = ray.dp;
    let mut k = a;
    let mut p = ray.at(a);
    while k <= b {
        let l = locate(p);
        if visible.block[l.block] == 0 && visible.coarse[s.coarse(&l)] == 0 {
            let cells = if visible.top[s.top(&l)] == 0 { TOP_CELLS } else { COARSE_CELLS };
            let inv = inv_dp.get_or_insert_with(|| ray.inv_dp());
            k = s.leave(ray, inv, k, &l, cells);
            p = ray.at(k);
            continue;
        }
        if visible.block[l.block] != 0 && !f(k, s.value(&l), &l) {
            return;
        }
        k += 1;
        p = [p[0] + dp[0], p[1] + dp[1], p[2] + dp[2]];
    }
}

/// Calls `f(k, value)` for every sample `k` in `[a, b]`.
#[inline(always)]
pub fn march_all(s: &Sampler<'_>, ray: &FixedRay, a: u32, b: u32, mut f: impl FnMut(u32, u32)) {
    if a > b {
        return;
    }
    let inside = s.inside(ray, a, b);
    let mut p = ray.at(a);
    for k in a..=b {
        let l = if inside { s.locate_inside(p) } else { s.locate(p) };
        f(k, s.value(&l));
        p = [p[0] + ray.dp[0], p[1] + ray.dp[1], p[2] + ray.dp[2]];
    }
}

/// The largest interpolated value of samples `[a, b]` (0 when none), skipping blocks
/// whose largest voxel cannot raise the maximum so far and leaping over such coarse
/// blocks.
#[inline]
pub fn march_max(s: &Sampler<'_>, ranges: &BlockRanges, ray: &FixedRay, a: u32, b: u32) -> u32 {
    march_max_with(s, ranges, ray, a, b, || {})
}

/// [`march_max`], calling `on_sample` for each sample it interpolates (how many a ray
/// takes, for the benchmarks' counts); it stops early once the maximum is full scale.
#[inline(always)]
pub fn march_max_with(
    s: &Sampler<'_>,
    ranges: &BlockRanges,
    ray: &FixedRay,
    a: u32,
    b: u32,
    mut on_sample: impl FnMut(),
) -> u32 {
    let mut best = 0u32;
    // Full scale: no sample can be larger.
    let ceiling = 255 * VALUE_ONE;
    if a > b {
        return best;
    }
    // Made at the first leap only (most rays of an update take a few samples and none).
    let mut inv_dp: Option<[f64; 3]> = None;
    let inside = s.inside(ray, a, b);
    let mut k = a;
    while k <= b {
        let p = ray.at(k);
        let l = if inside { s.locate_inside(p) } else { s.locate(p) };
        if (ranges.range[l.block][1] as u32) * VALUE_ONE > best {
            on_sample();
            best = best.max(s.value(&l));
            if best >= ceiling {
                return best;
            }
            k += 1;
        } else if (ranges.coarse_max[s.coarse(&l)] as u32) * VALUE_ONE <= best {
            let cells = if (ranges.top_max[s.top(&l)] as u32) * VALUE_ONE <= best { TOP_CELLS } else { COARSE_CELLS };
            let inv = inv_dp.get_or_insert_with(|| ray.inv_dp());
            k = s.leave(ray, inv, k, &l, cells);
        } else {
            k += 1;
        }
    }
    best
}
