//! Ray caches (paper sections 2.2 and 3.2). The linear cache (LRC) keeps every sample of
//! every ray and recomposites a touched ray's whole span. The hierarchical cache (HRC)
//! keeps, per pixel, a k-ary tree in one array in level order: leaves (the samples) first,
//! then each coarser level, the root (the pixel) last. Node i of level l is the in-order
//! composite of nodes k*i .. k*i+k-1 of level l-1 (the last node of a level may have fewer
//! children, which is the same as padding with the identity). Updating leaves [lo, hi]
//! recomputes only their ancestors.

use rayon::prelude::*;

use crate::composite::CompositeMode;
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

/// A ray cache over fixed spans.
#[derive(Clone, Debug)]
pub struct RayCache {
    /// Kind.
    pub kind: CacheKind,
    /// Per-pixel start of its nodes in `data` (len = pixels + 1).
    pub node_offset: Vec<usize>,
    /// Samples (LRC) or tree nodes (HRC).
    pub data: Vec<Rgba>,
    /// Leaves per pixel.
    pub count: Vec<u32>,
}

/// One pixel's slice of a cache, borrowed mutably.
pub struct PixelCache<'a> {
    kind: CacheKind,
    nodes: &'a mut [Rgba],
    n: usize,
}

impl PixelCache<'_> {
    /// The samples.
    #[inline]
    pub fn leaves(&mut self) -> &mut [Rgba] {
        &mut self.nodes[..self.n]
    }

    /// Recomposites after leaves `[lo, hi]` changed and returns the pixel.
    pub fn refresh(&mut self, mode: CompositeMode, lo: usize, hi: usize) -> Rgba {
        if self.n == 0 {
            return [0.0; 4];
        }
        match self.kind {
            CacheKind::Linear => mode.fold(&self.nodes[..self.n]),
            CacheKind::Hierarchical { arity: k } => {
                let (mut start, mut len) = (0usize, self.n);
                let (mut lo, mut hi) = (lo.min(len - 1), hi.min(len - 1));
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
    /// An empty (all identity) cache for `spans`.
    pub fn new(kind: CacheKind, spans: &RaySpans) -> Self {
        let per = |n: u32| match kind {
            CacheKind::Linear => n as usize,
            CacheKind::Hierarchical { arity } => tree_nodes(n as usize, arity.clamp(2, 16)),
        };
        let kind = match kind {
            CacheKind::Hierarchical { arity } => CacheKind::Hierarchical { arity: arity.clamp(2, 16) },
            k => k,
        };
        let mut node_offset = Vec::with_capacity(spans.count.len() + 1);
        let mut acc = 0usize;
        node_offset.push(0);
        for &n in &spans.count {
            acc += per(n);
            node_offset.push(acc);
        }
        RayCache { kind, node_offset, data: vec![[0.0; 4]; acc], count: spans.count.clone() }
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.data.len() * std::mem::size_of::<Rgba>()
    }
}

/// One busy row's work: row index, its pixels, its cache nodes, its image row.
type RowJob<'a> = (usize, &'a [u32], &'a mut [Rgba], &'a mut [Rgba]);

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
        // Group the pixels by row and hand each busy row its slices of the cache and image.
        let mut jobs: Vec<RowJob<'_>> = Vec::new();
        let mut rest: &mut [Rgba] = &mut self.data;
        let mut img_rest: &mut [Rgba] = image;
        let (mut data_pos, mut img_pos) = (0usize, 0usize);
        let mut i = 0;
        while i < pixels.len() {
            let r = pixels[i] as usize / width;
            let mut j = i;
            while j < pixels.len() && pixels[j] as usize / width == r {
                j += 1;
            }
            let (d0, d1) = (self.node_offset[r * width], self.node_offset[(r + 1) * width]);
            let (_, tail) = std::mem::take(&mut rest).split_at_mut(d0 - data_pos);
            let (row, tail) = tail.split_at_mut(d1 - d0);
            rest = tail;
            data_pos = d1;
            let (_, itail) = std::mem::take(&mut img_rest).split_at_mut(r * width - img_pos);
            let (img_row, itail) = itail.split_at_mut(width);
            img_rest = itail;
            img_pos = (r + 1) * width;
            jobs.push((r, &pixels[i..j], row, img_row));
            i = j;
        }
        let offsets = &self.node_offset;
        let count = &self.count;
        jobs.into_par_iter().for_each(|(r, px, row, img_row)| {
            let base = offsets[r * width];
            let mut tail: &mut [Rgba] = row;
            let mut pos = base;
            for &p in px {
                let p = p as usize;
                let (start, end) = (offsets[p], offsets[p + 1]);
                let (_, t) = std::mem::take(&mut tail).split_at_mut(start - pos);
                let (nodes, t) = t.split_at_mut(end - start);
                tail = t;
                pos = end;
                let mut pc = PixelCache { kind, nodes, n: count[p] as usize };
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
                        let mut pc = PixelCache { kind, nodes: &mut nodes, n };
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

    #[test]
    fn tree_sizes() {
        assert_eq!(tree_nodes(0, 2), 0);
        assert_eq!(tree_nodes(1, 4), 1);
        assert_eq!(tree_nodes(32, 4), 32 + 8 + 2 + 1);
        assert_eq!(tree_nodes(5, 2), 5 + 3 + 2 + 1);
    }
}
