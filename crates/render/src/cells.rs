//! Span cells (paper section 4): per pixel, what the scene's geometry does along its ray —
//! sample-index spans a polyhedron cuts away or highlights, and polygons at their depth —
//! built by scan-converting each object into a D-buffer for the view, and the composite of
//! a pixel from its ray cache with them: untouched runs of samples by range queries on the
//! hierarchical cache, modified spans leaf by leaf, a polygon between two samples by
//! splitting the sample's opacity (depth aliasing).

use geom::{Aabb, Vec3};

use crate::cache::PixelCache;
use crate::camera::Camera;
use crate::clip::{DBuffer, Plane};
use crate::composite::CompositeMode;
use crate::geometry::{polygon_plane, Effect, Geometry, Item};
use crate::shade::Rgba;
use crate::spans::RaySpans;

const ID: Rgba = [0.0; 4];

/// One cell of a pixel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Cell {
    /// Samples `lo..=hi` lie inside a polyhedron with this effect.
    Span { lo: u32, hi: u32, effect: Effect },
    /// A polygon at `t_mm` along the ray, premultiplied colour and opacity.
    Surface { t_mm: f64, rgba: Rgba },
}

/// Every pixel's cells for one view, in object order per pixel.
#[derive(Clone, Debug, Default)]
pub(crate) struct SpanCells {
    /// Per pixel: its index in `pixels`, or `NONE` (len = pixels of the image).
    slot: Vec<u32>,
    /// Per listed pixel: its cells' range in `cells`.
    ranges: Vec<(u32, u32)>,
    cells: Vec<Cell>,
    /// Pixels with at least one cell, ascending.
    pub pixels: Vec<u32>,
    /// Scratch of `rebuild`: (pixel, cell) in object order; one bit per pixel.
    pairs: Vec<(u32, Cell)>,
    marks: Vec<u64>,
}

const NONE: u32 = u32::MAX;

impl SpanCells {
    /// Scan-converts the enabled objects of `geometry` for `camera` (whose rays are
    /// `spans`) into cells, in place of these. The cost is that of the cells (plus one
    /// bit per pixel): the last cells' pixels are cleared, not the image, and the
    /// allocations are reused. `bounds` is the volume's box; `db` is scratch of the
    /// image's size.
    pub fn rebuild(&mut self, geometry: &Geometry, camera: &Camera, spans: &RaySpans, bounds: &Aabb, db: &mut DBuffer) {
        let n = spans.width * spans.height;
        if self.slot.len() != n {
            self.slot.clear();
            self.slot.resize(n, NONE);
        } else {
            for &p in &self.pixels {
                self.slot[p as usize] = NONE;
            }
        }
        // Polyhedra are cut by the volume's box grown by a step: a face on the box still
        // covers the samples there.
        let g = Vec3::new(1.0, 1.0, 1.0) * (spans.step_mm + 1e-6);
        let grown = Aabb { min: bounds.min - g, max: bounds.max + g };
        let pairs = &mut self.pairs;
        pairs.clear();
        for o in geometry.objects.iter().filter(|o| o.enabled) {
            match &o.item {
                Item::Polyhedron { effect, .. } => {
                    let Some(region) = o.region(&grown) else { continue };
                    db.scan(&region, camera, spans);
                    for &p in db.touched() {
                        for (ta, tb) in db.intervals(p as usize) {
                            if let Some((lo, hi)) = spans.index_range(p as usize, ta, tb) {
                                pairs.push((p, Cell::Span { lo, hi, effect: *effect }));
                            }
                        }
                    }
                }
                Item::Polygon { vertices_mm, rgba } => {
                    let pts: Vec<Vec3> = vertices_mm.iter().map(|v| Vec3::new(v[0], v[1], v[2])).collect();
                    let Some((normal, d)) = polygon_plane(&pts) else { continue };
                    db.scan_polygon(&pts, Plane { n: normal, d }, camera, spans);
                    let a = rgba[3];
                    let premultiplied = [rgba[0] * a, rgba[1] * a, rgba[2] * a, a];
                    for &p in db.touched() {
                        if let Some(t) = db.distance(p as usize).filter(|t| *t >= 0.0) {
                            pairs.push((p, Cell::Surface { t_mm: t, rgba: premultiplied }));
                        }
                    }
                }
            }
        }
        db.clear();
        // The pixels with cells, ascending, from one bit each; `slot` counts their cells.
        self.marks.clear();
        self.marks.resize(n.div_ceil(64), 0);
        for &(p, _) in pairs.iter() {
            self.marks[p as usize / 64] |= 1 << (p % 64);
            let s = &mut self.slot[p as usize];
            *s = if *s == NONE { 1 } else { *s + 1 };
        }
        self.pixels.clear();
        self.ranges.clear();
        let mut start = 0u32;
        for (w, &bits) in self.marks.iter().enumerate() {
            let mut bits = bits;
            while bits != 0 {
                let p = (w * 64) as u32 + bits.trailing_zeros();
                bits &= bits - 1;
                let count = self.slot[p as usize];
                self.slot[p as usize] = self.pixels.len() as u32;
                self.pixels.push(p);
                self.ranges.push((start, start));
                start += count;
            }
        }
        // The cells in object order per pixel.
        self.cells.clear();
        self.cells.resize(pairs.len(), Cell::Surface { t_mm: 0.0, rgba: ID });
        for &(p, c) in pairs.iter() {
            let r = &mut self.ranges[self.slot[p as usize] as usize];
            self.cells[r.1 as usize] = c;
            r.1 += 1;
        }
    }

    /// Pixel `p`'s cells (none for a pixel outside the image).
    pub fn of(&self, p: usize) -> &[Cell] {
        match self.slot.get(p) {
            Some(&i) if i != NONE => {
                let (a, b) = self.ranges[i as usize];
                &self.cells[a as usize..b as usize]
            }
            _ => &[],
        }
    }

    /// Cells in all.
    pub fn len(&self) -> usize {
        self.cells.len()
    }
}

/// A highlighted sample: colour times the tint, optical depth times the scale.
#[inline]
pub(crate) fn highlight(s: Rgba, rgb: [f32; 3], opacity_scale: f32) -> Rgba {
    let a = s[3];
    if a <= 0.0 {
        return ID;
    }
    let a2 = 1.0 - (1.0 - a.min(1.0)).powf(opacity_scale);
    let k = a2 / a;
    [s[0] * rgb[0] * k, s[1] * rgb[1] * k, s[2] * rgb[2] * k, a2]
}

/// The part of sample `s` over a fraction `f` of its interval: opacity
/// `1 - (1 - a)^f` for over (colour in proportion), `f` times the sample for additive.
#[inline]
fn part(mode: CompositeMode, s: Rgba, f: f32) -> Rgba {
    match mode {
        CompositeMode::Over => {
            let a = s[3];
            if a <= 0.0 || f <= 0.0 {
                return ID;
            }
            let af = 1.0 - (1.0 - a.min(1.0)).powf(f);
            let k = af / a;
            [s[0] * k, s[1] * k, s[2] * k, af]
        }
        CompositeMode::Additive => s.map(|v| v * f),
        CompositeMode::Mip => s,
    }
}

/// What applies to a run of samples.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Run {
    Plain,
    Cut,
    Tint([f32; 3], f32),
}

impl Run {
    fn of(e: Effect) -> Self {
        match e {
            Effect::Cutaway => Run::Cut,
            Effect::Highlight { rgb, opacity_scale } => Run::Tint(rgb, opacity_scale),
        }
    }
}

/// Pixel p's composite with its cells. `t_enter` and `step_mm` place its samples (sample
/// k stands for `[t_enter + k step, t_enter + (k + 1) step)`); `leaf` classifies index
/// leaves. For MIP only cutaways apply (the maximum of what is left; highlights and
/// polygons have no meaning there).
pub(crate) fn composite(
    cells: &[Cell],
    pc: &PixelCache<'_>,
    t_enter: f64,
    step_mm: f64,
    mode: CompositeMode,
    leaf: &impl Fn(u16) -> Rgba,
) -> Rgba {
    let n = pc.len();
    let mip = mode == CompositeMode::Mip;
    let run = |acc: Rgba, a: usize, b: usize, r: Run| -> Rgba {
        if a > b || b >= n {
            return acc;
        }
        match r {
            Run::Plain => mode.combine_f32(acc, pc.range_with(mode, a, b, leaf)),
            Run::Cut => acc,
            Run::Tint(..) if mip => mode.combine_f32(acc, pc.range_with(mode, a, b, leaf)),
            Run::Tint(rgb, s) => {
                (a..=b).fold(acc, |acc, k| mode.combine_f32(acc, highlight(pc.leaf_at(k, leaf), rgb, s)))
            }
        }
    };
    // The common case: one span, no polygon.
    if let [Cell::Span { lo, hi, effect }] = cells {
        let (lo, hi) = (*lo as usize, *hi as usize);
        let acc = if lo > 0 { run(ID, 0, lo - 1, Run::Plain) } else { ID };
        let acc = run(acc, lo, hi, Run::of(*effect));
        return run(acc, hi + 1, n.saturating_sub(1), Run::Plain);
    }
    // One polygon (the probe's slice): the samples in front, the split sample, the rest.
    if let ([Cell::Surface { t_mm, rgba }], false) = (cells, mip) {
        let u = (t_mm - t_enter) / step_mm;
        let k = u.floor();
        if k < 0.0 || n == 0 {
            return run(mode.combine_f32(ID, *rgba), 0, n.saturating_sub(1), Run::Plain);
        }
        let k = k as usize;
        if k >= n {
            return mode.combine_f32(run(ID, 0, n - 1, Run::Plain), *rgba);
        }
        let f = (u - u.floor()) as f32;
        let s = pc.leaf_at(k, leaf);
        let acc = if k > 0 { run(ID, 0, k - 1, Run::Plain) } else { ID };
        let acc = mode.combine_f32(mode.combine_f32(acc, part(mode, s, f)), *rgba);
        let acc = mode.combine_f32(acc, part(mode, s, 1.0 - f));
        return run(acc, k + 1, n - 1, Run::Plain);
    }
    let runs = painted_runs(cells, n);
    let surfaces = if mip { Vec::new() } else { surfaces_in_depth_order(cells, t_enter, step_mm) };
    let mut next = surfaces.iter().peekable();
    let mut acc = ID;
    // Polygons in front of the first sample.
    while let Some(&&(k, _, rgba)) = next.peek() {
        if k >= 0 {
            break;
        }
        acc = mode.combine_f32(acc, rgba);
        next.next();
    }
    for &(a, b, r) in &runs {
        let mut i = a;
        while let Some(&&(k, _, _)) = next.peek() {
            let k = k as usize;
            if k > b {
                break;
            }
            if k > i {
                acc = run(acc, i, k - 1, r);
            }
            // Sample k split at each polygon inside its interval.
            let s = match r {
                Run::Plain => pc.leaf_at(k, leaf),
                Run::Cut => ID,
                Run::Tint(rgb, sc) => highlight(pc.leaf_at(k, leaf), rgb, sc),
            };
            let mut f_done = 0.0f32;
            while let Some(&&(k2, f, rgba)) = next.peek() {
                if k2 as usize != k {
                    break;
                }
                acc = mode.combine_f32(acc, part(mode, s, f - f_done));
                acc = mode.combine_f32(acc, rgba);
                f_done = f;
                next.next();
            }
            acc = mode.combine_f32(acc, part(mode, s, 1.0 - f_done));
            i = k + 1;
        }
        acc = run(acc, i, b, r);
    }
    // Polygons behind the last sample.
    for &(_, _, rgba) in next {
        acc = mode.combine_f32(acc, rgba);
    }
    acc
}

/// Runs: a partition of `0..n` painted by the cells' spans in order (a later one wins).
fn painted_runs(cells: &[Cell], n: usize) -> Vec<(usize, usize, Run)> {
    let mut runs: Vec<(usize, usize, Run)> = if n > 0 { vec![(0, n - 1, Run::Plain)] } else { Vec::new() };
    for c in cells {
        let Cell::Span { lo, hi, effect } = *c else { continue };
        let (lo, hi) = (lo as usize, (hi as usize).min(n.saturating_sub(1)));
        if lo > hi || n == 0 {
            continue;
        }
        let mut out = Vec::with_capacity(runs.len() + 2);
        let mut placed = false;
        for &(a, b, r) in &runs {
            if b < lo {
                out.push((a, b, r));
                continue;
            }
            if a < lo {
                out.push((a, lo - 1, r));
            }
            if !placed {
                out.push((lo, hi, Run::of(effect)));
                placed = true;
            }
            if b > hi {
                out.push((a.max(hi + 1), b, r));
            }
        }
        runs = out;
    }
    runs
}

/// The cells' polygons in depth order (ties in object order), each at (sample, fraction).
fn surfaces_in_depth_order(cells: &[Cell], t_enter: f64, step_mm: f64) -> Vec<(i64, f32, Rgba)> {
    let mut surfaces: Vec<(i64, f32, Rgba)> = cells
        .iter()
        .filter_map(|c| match *c {
            Cell::Surface { t_mm, rgba } => {
                let u = (t_mm - t_enter) / step_mm;
                let k = u.floor();
                Some((k as i64, (u - k) as f32, rgba))
            }
            Cell::Span { .. } => None,
        })
        .collect();
    surfaces.sort_by(|a, b| (a.0, a.1).partial_cmp(&(b.0, b.1)).unwrap_or(std::cmp::Ordering::Equal));
    surfaces
}
