//! Ray caches (paper sections 2.2 and 3.2). The linear cache (LRC) keeps every sample of
//! every ray and recomposites a touched ray's whole span. The hierarchical cache (HRC)
//! keeps, per pixel, a k-ary tree in one array in level order: leaves (the samples) first,
//! then each coarser level, the root (the pixel) last. Node i of level l is the in-order
//! composite of nodes k*i .. k*i+k-1 of level l-1 (the last node of a level may have fewer
//! children, which is the same as padding with the identity). Updating leaves [lo, hi]
//! recomputes only their ancestors. On the scalar path the leaves are u16 table indices
//! kept apart from the tree ([`Leaves::Index`]), classified when composited, and the tree
//! starts at groups of samples: 2 B per sample plus at most 2 B of tree.

use std::time::Instant;

use rayon::prelude::*;

use crate::composite::CompositeMode;
use crate::scalar::SKIPPED;
use crate::shade::Rgba;
use crate::spans::RaySpans;

/// Which cache. Stored as `"linear"` or `{"hierarchical": {"arity": 4}}`; the default
/// is the hierarchical cache of arity 4.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CacheKind {
    /// Linear ray cache.
    Linear,
    /// Hierarchical ray cache of the given arity (2..=16).
    Hierarchical {
        /// Children per node.
        arity: usize,
    },
}

/// Nodes of a k-ary level-order tree over `n` leaves (all levels, root included).
pub fn tree_nodes(n: usize, k: usize) -> usize {
    if n == 0 {
        return 0;
    }
    let (mut total, mut len) = (n, n);
    while len > 1 {
        len = len.div_ceil(k);
        total += len;
    }
    total
}

/// What a cache keeps per sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Leaves {
    /// The classified sample (premultiplied RGBA f32, 16 B): the shaded path.
    Rgba,
    /// The sample's classification-table index (u16, 2 B), classified when composited:
    /// the scalar path. The hierarchical tree then starts at groups of `k^s` samples
    /// (see [`index_group`]), so the whole cache stays within 4 B per sample.
    Index,
}

/// Samples per bottom node of a hierarchical cache over index leaves: the smallest power
/// `k^s` (s >= 1) that keeps the f32 tree above it within 2 B per sample
/// (16 B / (G (k - 1) / k) <= 2).
pub fn index_group(arity: usize) -> usize {
    let k = arity.clamp(2, 16);
    let mut g = k;
    while g * (k - 1) < 8 * k {
        g *= k;
    }
    g
}

/// A ray cache over fixed spans.
#[derive(Clone, Debug)]
pub struct RayCache {
    /// Kind.
    pub kind: CacheKind,
    /// What it keeps per sample.
    pub leaves: Leaves,
    /// Per-pixel start of its nodes in `data` (len = pixels + 1).
    pub node_offset: Vec<usize>,
    /// Samples and tree nodes (RGBA leaves), or tree nodes only (index leaves).
    pub data: Vec<Rgba>,
    /// Per-pixel start of its index leaves in `index` (len = pixels + 1; index leaves).
    pub index_offset: Vec<usize>,
    /// The index leaves.
    pub index: Vec<u16>,
    /// Leaves per pixel.
    pub count: Vec<u32>,
}

/// One pixel's slice of a cache, borrowed mutably.
pub struct PixelCache<'a> {
    kind: CacheKind,
    nodes: &'a mut [Rgba],
    index: &'a mut [u16],
    /// Leaves per bottom tree node (1 for RGBA leaves).
    group: usize,
    n: usize,
}

impl PixelCache<'_> {
    /// The samples (RGBA leaves; empty for an index cache).
    #[inline]
    pub fn leaves(&mut self) -> &mut [Rgba] {
        if self.index.is_empty() {
            &mut self.nodes[..self.n]
        } else {
            &mut []
        }
    }

    /// The samples' table indices (index leaves; empty for an RGBA cache).
    #[inline]
    pub fn indices(&mut self) -> &mut [u16] {
        self.index
    }

    /// Number of leaves (samples).
    #[inline]
    pub fn len(&self) -> usize {
        self.n
    }

    /// True when the ray has no samples.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Asks for the memory a [`PixelCache::refresh_with`] of leaves `[lo, hi]` will read
    /// and write (a prefetch: each level's run of children, the root), so that a refresh
    /// made after other work finds the tree in cache. The linear cache streams its leaves
    /// in order, which the hardware prefetchers follow: nothing asked.
    pub fn prefetch_refresh(&self, lo: usize, hi: usize) {
        if self.n == 0 {
            return;
        }
        let CacheKind::Hierarchical { arity: k } = self.kind else { return };
        let (mut lo, mut hi) = (lo.min(self.n - 1), hi.min(self.n - 1));
        let mut len = self.n;
        let mut start = 0;
        if !self.index.is_empty() {
            let g = self.group;
            geom::simd::prefetch(&self.index[lo / g * g..((hi / g + 1) * g).min(self.n)]);
            (lo, hi, len) = (lo / g, hi / g, self.n.div_ceil(g));
        }
        while len > 1 {
            let (plo, phi) = (lo / k, hi / k);
            geom::simd::prefetch(&self.nodes[start + plo * k..start + ((phi + 1) * k).min(len)]);
            start += len;
            len = len.div_ceil(k);
            (lo, hi) = (plo, phi);
        }
        geom::simd::prefetch(&self.nodes[start..start + 1]);
    }

    /// Recomposites after leaves `[lo, hi]` changed and returns the pixel (RGBA leaves).
    pub fn refresh(&mut self, mode: CompositeMode, lo: usize, hi: usize) -> Rgba {
        self.refresh_with(mode, lo, hi, |_| [0.0; 4])
    }

    /// [`PixelCache::refresh`] for either leaf kind; `leaf` classifies an index leaf.
    pub fn refresh_with(&mut self, mode: CompositeMode, lo: usize, hi: usize, leaf: impl Fn(u16) -> Rgba) -> Rgba {
        if self.n == 0 {
            return [0.0; 4];
        }
        let indexed = !self.index.is_empty();
        match self.kind {
            // A skipped sample is transparent, the identity of every mode: not classified.
            CacheKind::Linear if indexed => {
                let acc = self
                    .index
                    .iter()
                    .filter(|&&i| i != SKIPPED)
                    .fold([0f64; 4], |acc, &i| mode.combine(acc, leaf(i).map(f64::from)));
                acc.map(|v| v as f32)
            }
            CacheKind::Linear => mode.fold(&self.nodes[..self.n]),
            CacheKind::Hierarchical { arity: k } => {
                // Specialised for the usual arity (shifts for the divisions, a full node's
                // children unrolled) and for "over" (folded as `Over` does: the same
                // composite within f32 rounding, a shorter chain of dependent steps).
                match (mode, k) {
                    (CompositeMode::Over, 4) => self.refresh_tree::<4, _>(4, lo, hi, Over, leaf),
                    (CompositeMode::Over, k) => self.refresh_tree::<0, _>(k, lo, hi, Over, leaf),
                    (mode, 4) => self.refresh_tree::<4, _>(4, lo, hi, mode, leaf),
                    (mode, k) => self.refresh_tree::<0, _>(k, lo, hi, mode, leaf),
                }
            }
        }
    }

    /// The hierarchical refresh with fan-out `K` (0: the run-time `k`) and operator `op`.
    #[inline(always)]
    fn refresh_tree<const K: usize, O: Op>(
        &mut self,
        k: usize,
        lo: usize,
        hi: usize,
        op: O,
        leaf: impl Fn(u16) -> Rgba,
    ) -> Rgba {
        let k = if K == 0 { k } else { K };
        let mut len = self.n;
        let (mut lo, mut hi) = (lo.min(len - 1), hi.min(len - 1));
        let mut nodes: &mut [Rgba] = self.nodes;
        if !self.index.is_empty() {
            // The bottom level: each node the composite of its group of leaves.
            let g = self.group;
            len = self.n.div_ceil(g);
            for node in lo / g..hi / g + 1 {
                let leaves = &self.index[node * g..((node + 1) * g).min(self.n)];
                // A skipped leaf is the identity (transparent zero; folding it in changes
                // nothing): selected, not branched over.
                nodes[node] = op.fold(leaves.iter().map(|&i| {
                    let v = leaf(if i == SKIPPED { 0 } else { i });
                    if i == SKIPPED {
                        [0.0; 4]
                    } else {
                        v
                    }
                }));
            }
            (lo, hi) = (lo / g, hi / g);
        }
        while len > 1 {
            let (level, rest) = std::mem::take(&mut nodes).split_at_mut(len);
            let (plo, phi) = (lo / k, hi / k);
            for parent in plo..phi + 1 {
                let c0 = parent * k;
                let kids = &level[c0..(c0 + k).min(len)];
                rest[parent] = match <&[Rgba; K]>::try_from(kids) {
                    // A full node of the specialised arity: unrolled.
                    Ok(full) if K > 0 => op.fold(full.iter().copied()),
                    _ => op.fold(kids.iter().copied()),
                };
            }
            nodes = rest;
            len = len.div_ceil(k);
            (lo, hi) = (plo, phi);
        }
        nodes[0]
    }
}

/// A compositing operator as the hierarchical cache folds runs of nodes with it.
trait Op: Copy {
    /// The composite of `items` in order (the identity when empty).
    fn fold(self, items: impl Iterator<Item = Rgba>) -> Rgba;
}

/// "Over" of premultiplied f32 samples.
#[derive(Clone, Copy)]
struct Over;

impl Op for Over {
    /// Front to back with the transmittance kept apart: `acc += T * s`, `T *= 1 - s.a`.
    /// The same composite as folding [`CompositeMode::combine_f32`] (within f32 rounding),
    /// but each step waits only on one multiply of `T` and one add of `acc`, not on the
    /// previous step's whole combine; `T` as a product stays accurate where `1 - acc.a`
    /// would cancel.
    #[inline(always)]
    fn fold(self, items: impl Iterator<Item = Rgba>) -> Rgba {
        let (mut acc, mut t) = ([0f32; 4], 1f32);
        for s in items {
            for c in 0..4 {
                acc[c] += t * s[c];
            }
            t *= 1.0 - s[3];
        }
        acc
    }
}

impl Op for CompositeMode {
    #[inline(always)]
    fn fold(self, items: impl Iterator<Item = Rgba>) -> Rgba {
        items.fold([0.0; 4], |acc, s| self.combine_f32(acc, s))
    }
}

impl PixelCache<'_> {
    /// Leaf `k` as a sample: an RGBA leaf as stored, an index leaf classified by `leaf`
    /// (a skipped sample is the identity).
    #[inline]
    pub fn leaf_at(&self, k: usize, leaf: impl Fn(u16) -> Rgba) -> Rgba {
        if self.index.is_empty() {
            self.nodes[k]
        } else {
            match self.index[k] {
                SKIPPED => [0.0; 4],
                i => leaf(i),
            }
        }
    }

    /// The composite of leaves `[lo, hi]` (clamped to the ray) from the tree: whole nodes
    /// where the range covers them, leaves only at its ragged ends, O(k log n) combines
    /// for the hierarchical cache; every leaf for the linear one. Needs the tree up to
    /// date ([`PixelCache::refresh_with`] after the last change).
    pub fn range_with(&self, mode: CompositeMode, lo: usize, hi: usize, leaf: impl Fn(u16) -> Rgba) -> Rgba {
        const ID: Rgba = [0.0; 4];
        if self.n == 0 || lo > hi || lo >= self.n {
            return ID;
        }
        let hi = hi.min(self.n - 1);
        let indexed = !self.index.is_empty();
        let CacheKind::Hierarchical { arity: k } = self.kind else {
            // In f64, as the linear cache's refresh.
            let acc = (lo..=hi).fold([0f64; 4], |acc, i| mode.combine(acc, self.leaf_at(i, &leaf).map(f64::from)));
            return acc.map(|v| v as f32);
        };
        if self.n == 1 {
            return self.leaf_at(0, &leaf);
        }
        // Composite of leaves a..b (exclusive end).
        let leaves = |a: usize, b: usize| -> Rgba {
            if indexed {
                self.index[a..b].iter().filter(|&&i| i != SKIPPED).fold(ID, |acc, &i| mode.combine_f32(acc, leaf(i)))
            } else {
                self.nodes[a..b].iter().fold(ID, |acc, &x| mode.combine_f32(acc, x))
            }
        };
        // The leaf level: children per bottom node are a group of index leaves, or k.
        let first = Divisor::new(if indexed { self.group } else { k });
        let (mut left, mut right) = (ID, ID);
        let (mut l, mut r) = (lo, hi);
        if first.rem(l) != 0 {
            let end = (first.mul(first.div(l) + 1)).min(r + 1);
            left = leaves(l, end);
            l = end;
            if l > r {
                return left;
            }
        }
        if first.rem(r + 1) != 0 && r + 1 != self.n {
            let from = first.mul(first.div(r)).max(l);
            right = leaves(from, r + 1);
            if from == l {
                return mode.combine_f32(left, right);
            }
            r = from - 1;
        }
        // The tree's levels above, each a run of nodes.
        let div = Divisor::new(k);
        let mut len = self.n.div_ceil(first.d);
        let mut start = if indexed { 0 } else { self.n };
        (l, r) = (first.div(l), first.div(r));
        loop {
            let level = &self.nodes[start..start + len];
            if len == 1 {
                left = mode.combine_f32(left, level[0]);
                break;
            }
            if div.rem(l) != 0 {
                let end = (div.mul(div.div(l) + 1)).min(r + 1);
                left = level[l..end].iter().fold(left, |acc, &x| mode.combine_f32(acc, x));
                l = end;
                if l > r {
                    break;
                }
            }
            if div.rem(r + 1) != 0 && r + 1 != len {
                let from = div.mul(div.div(r)).max(l);
                let acc = level[from..=r].iter().fold(ID, |acc, &x| mode.combine_f32(acc, x));
                right = mode.combine_f32(acc, right);
                if from == l {
                    break;
                }
                r = from - 1;
            }
            (l, r) = (div.div(l), div.div(r));
            start += len;
            len = len.div_ceil(k);
        }
        mode.combine_f32(left, right)
    }
}

/// Division by a tree's fan-out: shifts for powers of two (the usual arities and
/// groups), else the hardware divide.
#[derive(Clone, Copy)]
struct Divisor {
    d: usize,
    shift: Option<u32>,
}

impl Divisor {
    #[inline]
    fn new(d: usize) -> Self {
        Divisor { d, shift: d.is_power_of_two().then(|| d.trailing_zeros()) }
    }

    #[inline]
    fn div(self, x: usize) -> usize {
        match self.shift {
            Some(s) => x >> s,
            None => x / self.d,
        }
    }

    #[inline]
    fn rem(self, x: usize) -> usize {
        match self.shift {
            Some(_) => x & (self.d - 1),
            None => x % self.d,
        }
    }

    #[inline]
    fn mul(self, x: usize) -> usize {
        match self.shift {
            Some(s) => x << s,
            None => x * self.d,
        }
    }
}

impl RayCache {
    /// An empty (all identity) cache for `spans` keeping `leaves`.
    pub fn new(kind: CacheKind, spans: &RaySpans, leaves: Leaves) -> Self {
        let kind = match kind {
            CacheKind::Hierarchical { arity } => CacheKind::Hierarchical { arity: arity.clamp(2, 16) },
            k => k,
        };
        let per = |n: u32| match (kind, leaves) {
            (CacheKind::Linear, Leaves::Rgba) => n as usize,
            (CacheKind::Linear, Leaves::Index) => 0,
            (CacheKind::Hierarchical { arity }, Leaves::Rgba) => tree_nodes(n as usize, arity),
            (CacheKind::Hierarchical { arity }, Leaves::Index) => {
                tree_nodes((n as usize).div_ceil(index_group(arity)), arity)
            }
        };
        let mut node_offset = Vec::with_capacity(spans.count.len() + 1);
        let mut acc = 0usize;
        node_offset.push(0);
        for &n in &spans.count {
            acc += per(n);
            node_offset.push(acc);
        }
        let (index_offset, index) = match leaves {
            Leaves::Rgba => (Vec::new(), Vec::new()),
            Leaves::Index => (spans.offset.clone(), vec![0u16; spans.total_samples()]),
        };
        RayCache {
            kind,
            leaves,
            node_offset,
            data: vec![[0.0; 4]; acc],
            index_offset,
            index,
            count: spans.count.clone(),
        }
    }

    /// What recompositing pixel `p` after its leaves `[lo, hi]` changed does, as
    /// [`PixelCache::refresh_with`] does it: (tree nodes rewritten, bytes read and written:
    /// the leaves and children read, the nodes written). The linear cache rewrites no node
    /// and reads every leaf.
    pub fn refresh_cost(&self, p: usize, lo: usize, hi: usize) -> (usize, usize) {
        let n = self.count[p] as usize;
        if n == 0 {
            return (0, 0);
        }
        let leaf_bytes = match self.leaves {
            Leaves::Rgba => std::mem::size_of::<Rgba>(),
            Leaves::Index => 2,
        };
        const NODE: usize = std::mem::size_of::<Rgba>();
        let CacheKind::Hierarchical { arity: k } = self.kind else { return (0, n * leaf_bytes) };
        let (mut lo, mut hi, mut len) = (lo.min(n - 1), hi.min(n - 1), n);
        let (mut nodes, mut bytes) = (0, 0);
        if self.leaves == Leaves::Index {
            let g = index_group(k);
            let (glo, ghi) = (lo / g, hi / g);
            nodes += ghi - glo + 1;
            bytes += (((ghi + 1) * g).min(n) - glo * g) * leaf_bytes + (ghi - glo + 1) * NODE;
            (lo, hi, len) = (glo, ghi, n.div_ceil(g));
        }
        while len > 1 {
            let (plo, phi) = (lo / k, hi / k);
            let children = ((phi + 1) * k).min(len) - plo * k;
            let child_bytes = if nodes == 0 && self.leaves == Leaves::Rgba { leaf_bytes } else { NODE };
            nodes += phi - plo + 1;
            bytes += children * child_bytes + (phi - plo + 1) * NODE;
            (lo, hi, len) = (plo, phi, len.div_ceil(k));
        }
        (nodes, bytes)
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.data.len() * std::mem::size_of::<Rgba>() + self.index.len() * 2
    }
}

/// One busy row's work: row index, its pixels, its cache nodes, its index leaves, its
/// image row.
type RowJob<'a> = (usize, &'a [u32], &'a mut [Rgba], &'a mut [u16], &'a mut [Rgba]);

/// Splits `rest` (which starts at `*pos`) at `start..end` and returns that part.
fn take<'a, T>(rest: &mut &'a mut [T], pos: &mut usize, start: usize, end: usize) -> &'a mut [T] {
    let (_, tail) = std::mem::take(rest).split_at_mut(start - *pos);
    let (part, tail) = tail.split_at_mut(end - start);
    *rest = tail;
    *pos = end;
    part
}

/// Groups `pixels` (ascending indices) by image row and hands each busy row its slices of
/// the cache's nodes (`data`), index leaves (`index`, when `indexed`) and of `image`.
fn row_jobs<'a>(
    cache: (&'a mut [Rgba], &'a mut [u16], &[usize], &[usize]),
    indexed: bool,
    width: usize,
    pixels: &'a [u32],
    image: &'a mut [Rgba],
) -> Vec<RowJob<'a>> {
    let (mut rest, mut index_rest, node_offset, index_offset) = cache;
    let mut jobs: Vec<RowJob<'_>> = Vec::new();
    let mut img_rest: &mut [Rgba] = image;
    let (mut data_pos, mut index_pos, mut img_pos) = (0usize, 0usize, 0usize);
    let mut i = 0;
    while i < pixels.len() {
        let r = pixels[i] as usize / width;
        let mut j = i;
        while j < pixels.len() && pixels[j] as usize / width == r {
            j += 1;
        }
        let (a, b) = (r * width, (r + 1) * width);
        let row = take(&mut rest, &mut data_pos, node_offset[a], node_offset[b]);
        let index_row =
            if indexed { take(&mut index_rest, &mut index_pos, index_offset[a], index_offset[b]) } else { &mut [] };
        let img_row = take(&mut img_rest, &mut img_pos, a, b);
        jobs.push((r, &pixels[i..j], row, index_row, img_row));
        i = j;
    }
    jobs
}

impl RayCache {
    /// Runs `f(pixel_index, PixelCache)` for each of `pixels` (ascending indices), rows in
    /// parallel, and stores each `Some` result into `image[pixel_index]`.
    pub fn par_pixels<F>(&mut self, width: usize, pixels: &[u32], image: &mut [Rgba], f: F)
    where
        F: Fn(usize, &mut PixelCache<'_>) -> Option<Rgba> + Sync,
    {
        self.par_pixels_in_two(width, pixels, image, |_, _| true, f);
    }

    /// [`RayCache::par_pixels`] with two passes per row: `first` on each of the row's
    /// pixels, then `second` on each for which `first` said true (its `Some` results
    /// stored into `image`). What `first` writes into a row's leaves is still in cache
    /// when `second` reads it back (two passes over the whole image would read it back
    /// from memory). Returns the seconds each pass took, summed over the threads, and the
    /// pixels `second` ran on (ascending).
    pub fn par_pixels_in_two<F1, F2>(
        &mut self,
        width: usize,
        pixels: &[u32],
        image: &mut [Rgba],
        first: F1,
        second: F2,
    ) -> ([f64; 2], Vec<u32>)
    where
        F1: Fn(usize, &mut PixelCache<'_>) -> bool + Sync,
        F2: Fn(usize, &mut PixelCache<'_>) -> Option<Rgba> + Sync,
    {
        if width == 0 || pixels.is_empty() {
            return ([0.0; 2], Vec::new());
        }
        let kind = self.kind;
        let indexed = self.leaves == Leaves::Index;
        let group = match kind {
            CacheKind::Hierarchical { arity } if indexed => index_group(arity),
            _ => 1,
        };
        let RayCache { data, index, node_offset: offsets, index_offset: index_offsets, count, .. } = self;
        let jobs = row_jobs((data, index, offsets, index_offsets), indexed, width, pixels, image);
        let (offsets, index_offsets, count) = (&*offsets, &*index_offsets, &*count);
        let rows: Vec<([f64; 2], Vec<u32>)> = jobs
            .into_par_iter()
            .map(|(r, px, row, index_row, img_row)| {
                let mut tail: &mut [Rgba] = row;
                let mut index_tail: &mut [u16] = index_row;
                let mut pos = offsets[r * width];
                let mut index_pos = if indexed { index_offsets[r * width] } else { 0 };
                let mut caches = Vec::with_capacity(px.len());
                for &p in px {
                    let p = p as usize;
                    let nodes = take(&mut tail, &mut pos, offsets[p], offsets[p + 1]);
                    let index = if indexed {
                        take(&mut index_tail, &mut index_pos, index_offsets[p], index_offsets[p + 1])
                    } else {
                        &mut []
                    };
                    caches.push((p, PixelCache { kind, nodes, index, group, n: count[p] as usize }));
                }
                let t0 = Instant::now();
                caches.retain_mut(|(p, pc)| first(*p, pc));
                let t1 = Instant::now();
                for (p, pc) in &mut caches {
                    if let Some(v) = second(*p, pc) {
                        img_row[*p - r * width] = v;
                    }
                }
                let ran = caches.iter().map(|&(p, _)| p as u32).collect();
                ([(t1 - t0).as_secs_f64(), t1.elapsed().as_secs_f64()], ran)
            })
            .collect();
        let secs = rows.iter().fold([0.0; 2], |a, (b, _)| [a[0] + b[0], a[1] + b[1]]);
        (secs, rows.into_iter().flat_map(|(_, ran)| ran).collect())
    }
}

/// Runs `write` on `leaves` and says whether it changed any of `leaves[a..=b]` (bit for
/// bit; the only leaves it may write), from a copy of the old ones; for writers that do
/// not go in order (else [`LeafWriter`]). A range longer than `KEEP` leaves counts as
/// changed without the comparison.
#[inline(always)]
pub(crate) fn changes_leaves<T: SameBits + Default, const KEEP: usize>(
    leaves: &mut [T],
    a: usize,
    b: usize,
    write: impl FnOnce(&mut [T]),
) -> bool {
    let n = b + 1 - a;
    if n > KEEP {
        write(leaves);
        return true;
    }
    let mut old = [T::default(); KEEP];
    old[..n].copy_from_slice(&leaves[a..=b]);
    write(leaves);
    !old[..n].iter().zip(&leaves[a..=b]).all(|(x, y)| x.same_bits(y))
}

/// Leaves compared bit for bit.
pub(crate) trait SameBits: Copy {
    /// True when `self` and `other` have the same bits.
    fn same_bits(&self, other: &Self) -> bool;
}

impl SameBits for u16 {
    #[inline(always)]
    fn same_bits(&self, other: &Self) -> bool {
        self == other
    }
}

impl SameBits for Rgba {
    #[inline(always)]
    fn same_bits(&self, other: &Self) -> bool {
        self.map(f32::to_bits) == other.map(f32::to_bits)
    }
}

/// Writes one range of a ray's leaves in ascending order, each leaf once, storing a value
/// only where it differs from the leaf's (bit for bit), and notes whether any did. The
/// leaves a march passes over take `gap` (skipped samples). No copy of the old leaves, and
/// a line of leaves that stays as it was is read, not dirtied.
pub(crate) struct LeafWriter<'a, T> {
    leaves: &'a mut [T],
    next: usize,
    gap: T,
    changed: bool,
}

impl<'a, T: SameBits> LeafWriter<'a, T> {
    /// A writer of `leaves` from leaf `a` on.
    #[inline(always)]
    pub(crate) fn new(leaves: &'a mut [T], a: usize, gap: T) -> Self {
        LeafWriter { leaves, next: a, gap, changed: false }
    }

    #[inline(always)]
    fn put(&mut self, i: usize, v: T) {
        let leaf = &mut self.leaves[i];
        if !leaf.same_bits(&v) {
            *leaf = v;
            self.changed = true;
        }
    }

    /// Leaves `next..end` take the gap: compared as a run, filled as one where any differs
    /// (a long leap, or a cache filled from scratch, stays a memset).
    #[inline(always)]
    fn gap_to(&mut self, end: usize) {
        let (gap, run) = (self.gap, &mut self.leaves[self.next..end]);
        if !run.iter().all(|x| x.same_bits(&gap)) {
            run.fill(gap);
            self.changed = true;
        }
        self.next = end;
    }

    /// Leaf `k` (past every leaf set so far) becomes `v`; those between take the gap.
    #[inline(always)]
    pub(crate) fn set(&mut self, k: usize, v: T) {
        debug_assert!(k >= self.next, "leaves in ascending order");
        if self.next < k {
            self.gap_to(k);
        }
        self.put(k, v);
        self.next = k + 1;
    }

    /// The leaves left up to `b` take the gap; whether any leaf changed.
    #[inline(always)]
    pub(crate) fn finish(mut self, b: usize) -> bool {
        if self.next <= b {
            self.gap_to(b + 1);
        }
        self.changed
    }
}

#[cfg(test)]
#[path = "cache_tests.rs"]
mod tests;
