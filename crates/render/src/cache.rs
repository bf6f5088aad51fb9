//! Ray caches (paper sections 2.2 and 3.2). The linear cache (LRC) keeps every sample of
//! every ray and recomposites a touched ray's whole span. The hierarchical cache (HRC)
//! keeps, per pixel, a k-ary tree in one array in level order: leaves (the samples) first,
//! then each coarser level, the root (the pixel) last. Node i of level l is the in-order
//! composite of nodes k*i .. k*i+k-1 of level l-1 (the last node of a level may have fewer
//! children, which is the same as padding with the identity). Updating leaves [lo, hi]
//! recomputes only their ancestors. On the scalar path the leaves are u16 table indices
//! kept apart from the tree ([`Leaves::Index`]), classified when composited, and the tree
//! starts at groups of samples: 2 B per sample plus at most 2 B of tree.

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
                let (mut start, mut len) = (0usize, self.n);
                let (mut lo, mut hi) = (lo.min(len - 1), hi.min(len - 1));
                if indexed {
                    // The bottom level: each node the composite of its group of leaves.
                    let g = self.group;
                    len = self.n.div_ceil(g);
                    for node in lo / g..=hi / g {
                        let leaves = &self.index[node * g..((node + 1) * g).min(self.n)];
                        let mut acc = [0.0; 4];
                        for &i in leaves.iter().filter(|&&i| i != SKIPPED) {
                            acc = mode.combine_f32(acc, leaf(i));
                        }
                        self.nodes[node] = acc;
                    }
                    (lo, hi) = (lo / g, hi / g);
                }
                while len > 1 {
                    let next_len = len.div_ceil(k);
                    let next_start = start + len;
                    let (plo, phi) = (lo / k, hi / k);
                    for parent in plo..=phi {
                        let c0 = start + parent * k;
                        let c1 = (c0 + k).min(start + len);
                        let mut acc = self.nodes[c0];
                        for c in c0 + 1..c1 {
                            acc = mode.combine_f32(acc, self.nodes[c]);
                        }
                        self.nodes[next_start + parent] = acc;
                    }
                    start = next_start;
                    len = next_len;
                    lo = plo;
                    hi = phi;
                }
                self.nodes[start]
            }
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

impl RayCache {
    /// Runs `f(pixel_index, PixelCache)` for each of `pixels` (ascending indices), rows in
    /// parallel, and stores each `Some` result into `image[pixel_index]`.
    pub fn par_pixels<F>(&mut self, width: usize, pixels: &[u32], image: &mut [Rgba], f: F)
    where
        F: Fn(usize, &mut PixelCache<'_>) -> Option<Rgba> + Sync,
    {
        if width == 0 || pixels.is_empty() {
            return;
        }
        let kind = self.kind;
        let indexed = self.leaves == Leaves::Index;
        let group = match kind {
            CacheKind::Hierarchical { arity } if indexed => index_group(arity),
            _ => 1,
        };
        // Group the pixels by row and hand each busy row its slices of the cache and image.
        let mut jobs: Vec<RowJob<'_>> = Vec::new();
        let mut rest: &mut [Rgba] = &mut self.data;
        let mut index_rest: &mut [u16] = &mut self.index;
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
            let row = take(&mut rest, &mut data_pos, self.node_offset[a], self.node_offset[b]);
            let index_row = if indexed {
                take(&mut index_rest, &mut index_pos, self.index_offset[a], self.index_offset[b])
            } else {
                &mut []
            };
            let img_row = take(&mut img_rest, &mut img_pos, a, b);
            jobs.push((r, &pixels[i..j], row, index_row, img_row));
            i = j;
        }
        let (offsets, index_offsets) = (&self.node_offset, &self.index_offset);
        let count = &self.count;
        jobs.into_par_iter().for_each(|(r, px, row, index_row, img_row)| {
            let mut tail: &mut [Rgba] = row;
            let mut index_tail: &mut [u16] = index_row;
            let mut pos = offsets[r * width];
            let mut index_pos = if indexed { index_offsets[r * width] } else { 0 };
            for &p in px {
                let p = p as usize;
                let nodes = take(&mut tail, &mut pos, offsets[p], offsets[p + 1]);
                let index = if indexed {
                    take(&mut index_tail, &mut index_pos, index_offsets[p], index_offsets[p + 1])
                } else {
                    &mut []
                };
                let mut pc = PixelCache { kind, nodes, index, group, n: count[p] as usize };
                if let Some(v) = f(p, &mut pc) {
                    img_row[p - r * width] = v;
                }
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples(n: usize, a: f32, seed: u32) -> Vec<Rgba> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(1664525).wrapping_add(1013904223);
                let c = (s >> 8) as f32 / (1u32 << 24) as f32;
                [c * a, (1.0 - c) * a, 0.5 * a, a]
            })
            .collect()
    }

    /// (b) HRC root == linear compositing within 1e-5 relative, 1..4096 samples, arities
    /// 2..16, opacities {0, 1e-7, 0.5, 1 - 1e-7, 1}, after random partial updates.
    #[test]
    fn hrc_root_equals_linear() {
        let mut worst = 0f64;
        for mode in [CompositeMode::Over, CompositeMode::Additive, CompositeMode::Mip] {
            for &n in &[1usize, 2, 3, 7, 16, 17, 100, 1000, 4095, 4096] {
                for arity in 2..=16 {
                    for &a in &[0.0f32, 1e-7, 0.5, 1.0 - 1e-7, 1.0] {
                        let s = samples(n, a, (n * 31 + arity) as u32);
                        let kind = CacheKind::Hierarchical { arity };
                        let mut nodes = vec![[0.0f32; 4]; tree_nodes(n, arity)];
                        let mut pc = PixelCache { kind, nodes: &mut nodes, index: &mut [], group: 1, n };
                        pc.leaves().copy_from_slice(&s);
                        pc.refresh(mode, 0, n - 1);
                        // A partial update of a middle span.
                        let (lo, hi) = (n / 3, (n / 2).max(n / 3));
                        let fresh = samples(hi - lo + 1, a, 7);
                        pc.leaves()[lo..=hi].copy_from_slice(&fresh);
                        let root = pc.refresh(mode, lo, hi);
                        let reference = mode.fold(pc.leaves());
                        for c in 0..4 {
                            let (r, l) = (root[c] as f64, reference[c] as f64);
                            let rel = (r - l).abs() / l.abs().max(1e-30);
                            if l != 0.0 {
                                worst = worst.max(rel);
                            }
                            assert!(rel <= 1e-5 || (r - l).abs() < 1e-12, "{mode:?} n={n} k={arity} a={a}: {r} vs {l}");
                        }
                    }
                }
            }
        }
        eprintln!("HRC vs linear worst relative difference: {worst:e}");
    }

    /// Index leaves (the scalar path): the hierarchical root, with its bottom level over
    /// groups of samples, equals linear compositing of the classified leaves within 1e-5
    /// relative, after random partial updates; every arity stays within 4 B per sample.
    #[test]
    fn index_leaves_hrc_root_equals_linear() {
        let table: Vec<Rgba> = samples(300, 0.3, 5);
        let leaf = |i: u16| table[i as usize];
        let mut s = 17u32;
        let mut rnd = move || {
            s = s.wrapping_mul(1664525).wrapping_add(1013904223);
            (s >> 8) as usize
        };
        for mode in [CompositeMode::Over, CompositeMode::Additive, CompositeMode::Mip] {
            for &n in &[1usize, 2, 15, 16, 17, 100, 1000, 4097] {
                for arity in 2..=16 {
                    let g = index_group(arity);
                    let nodes_len = tree_nodes(n.div_ceil(g), arity);
                    // 2 B per sample, give or take the rounding of partial groups and levels.
                    assert!(16 * nodes_len <= 2 * n + n / 10 + 16 * 16, "arity {arity}: {nodes_len} nodes for {n}");
                    let mut nodes = vec![[0.0f32; 4]; nodes_len];
                    let mut index: Vec<u16> = (0..n).map(|_| (rnd() % 300) as u16).collect();
                    let kind = CacheKind::Hierarchical { arity };
                    let mut pc = PixelCache { kind, nodes: &mut nodes, index: &mut index, group: g, n };
                    pc.refresh_with(mode, 0, n - 1, leaf);
                    let (lo, hi) = (n / 3, (n / 2).max(n / 3));
                    for i in lo..=hi {
                        pc.indices()[i] = (rnd() % 300) as u16;
                    }
                    let root = pc.refresh_with(mode, lo, hi, leaf);
                    let classified: Vec<Rgba> = pc.indices().iter().map(|&i| leaf(i)).collect();
                    let reference = mode.fold(&classified);
                    let mut linear_index = pc.indices().to_vec();
                    let mut lrc =
                        PixelCache { kind: CacheKind::Linear, nodes: &mut [], index: &mut linear_index, group: 1, n };
                    assert_eq!(lrc.refresh_with(mode, lo, hi, leaf), reference);
                    for c in 0..4 {
                        let (r, l) = (root[c] as f64, reference[c] as f64);
                        assert!((r - l).abs() <= 1e-5 * l.abs() + 1e-12, "{mode:?} n={n} k={arity}: {r} vs {l}");
                    }
                }
            }
        }
    }

    #[test]
    fn tree_sizes() {
        assert_eq!(tree_nodes(0, 2), 0);
        assert_eq!(tree_nodes(1, 4), 1);
        assert_eq!(tree_nodes(32, 4), 32 + 8 + 2 + 1);
        assert_eq!(tree_nodes(5, 2), 5 + 3 + 2 + 1);
    }
}
