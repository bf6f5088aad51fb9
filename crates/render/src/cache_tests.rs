//! The ray caches against linear compositing: roots after partial updates and range
//! queries, both leaf kinds, every arity and mode.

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

/// The prefetch of a refresh's tree stays within the pixel's slices (it indexes them as
/// the refresh does): the update's range, the whole ray, each end, a range past the end.
fn prefetch_every_edge(pc: &PixelCache<'_>, lo: usize, hi: usize) {
    let n = pc.len();
    for (a, b) in [(lo, hi), (0, n - 1), (0, 0), (n - 1, n - 1), (n / 2, n + 5)] {
        pc.prefetch_refresh(a, b);
    }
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
                    prefetch_every_edge(&pc, lo, hi);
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
                prefetch_every_edge(&pc, lo, hi);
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

/// Range queries over the tree equal compositing the range's leaves one by one, for
/// every range of short rays and random ranges of long ones, both leaf kinds, every
/// arity, all three modes.
#[test]
fn range_queries_equal_folding_the_range() {
    let table: Vec<Rgba> = samples(300, 0.3, 9);
    let leaf = |i: u16| table[i as usize];
    let mut s = 5u32;
    let mut rnd = move || {
        s = s.wrapping_mul(1664525).wrapping_add(1013904223);
        (s >> 8) as usize
    };
    for mode in [CompositeMode::Over, CompositeMode::Additive, CompositeMode::Mip] {
        for &n in &[1usize, 2, 5, 16, 17, 63, 300, 4097] {
            for arity in [2usize, 3, 4, 7, 16] {
                let kind = CacheKind::Hierarchical { arity };
                let rgba = samples(n, 0.4, (n + arity) as u32);
                let mut tree = vec![[0.0f32; 4]; tree_nodes(n, arity)];
                let mut pc = PixelCache { kind, nodes: &mut tree, index: &mut [], group: 1, n };
                pc.leaves().copy_from_slice(&rgba);
                pc.refresh(mode, 0, n - 1);
                let g = index_group(arity);
                let mut inodes = vec![[0.0f32; 4]; tree_nodes(n.div_ceil(g), arity)];
                let mut index: Vec<u16> =
                    (0..n).map(|_| if rnd() % 5 == 0 { SKIPPED } else { (rnd() % 300) as u16 }).collect();
                let classified: Vec<Rgba> =
                    index.iter().map(|&i| if i == SKIPPED { [0.0; 4] } else { leaf(i) }).collect();
                let mut ipc = PixelCache { kind, nodes: &mut inodes, index: &mut index, group: g, n };
                ipc.refresh_with(mode, 0, n - 1, leaf);
                let ranges: Vec<(usize, usize)> = if n <= 63 {
                    (0..n).flat_map(|a| (a..n).map(move |b| (a, b))).collect()
                } else {
                    (0..300).map(|_| (rnd() % n, rnd() % n)).map(|(a, b)| (a.min(b), a.max(b))).collect()
                };
                for (a, b) in ranges {
                    for (got, want) in [
                        (pc.range_with(mode, a, b, |_| [0.0; 4]), mode.fold(&rgba[a..=b])),
                        (ipc.range_with(mode, a, b, leaf), mode.fold(&classified[a..=b])),
                    ] {
                        for c in 0..4 {
                            let (g, w) = (got[c] as f64, want[c] as f64);
                            assert!(
                                (g - w).abs() <= 1e-5 * w.abs() + 1e-6,
                                "{mode:?} n={n} k={arity} [{a},{b}]: {got:?} vs {want:?}"
                            );
                        }
                    }
                }
            }
        }
    }
    // Empty and out-of-range queries are the identity; the linear cache folds.
    let mut idx = vec![1u16, 2, 3];
    let lin = PixelCache { kind: CacheKind::Linear, nodes: &mut [], index: &mut idx, group: 1, n: 3 };
    assert_eq!(lin.range_with(CompositeMode::Over, 2, 1, leaf), [0.0; 4]);
    assert_eq!(lin.range_with(CompositeMode::Over, 5, 9, leaf), [0.0; 4]);
    assert_eq!(lin.range_with(CompositeMode::Over, 0, 9, leaf), mode_fold3(&table));
}

fn mode_fold3(table: &[Rgba]) -> Rgba {
    CompositeMode::Over.fold(&[table[1], table[2], table[3]])
}

#[test]
fn tree_sizes() {
    assert_eq!(tree_nodes(0, 2), 0);
    assert_eq!(tree_nodes(1, 4), 1);
    assert_eq!(tree_nodes(32, 4), 32 + 8 + 2 + 1);
    assert_eq!(tree_nodes(5, 2), 5 + 3 + 2 + 1);
}

/// `refresh_cost` counts exactly the tree nodes `refresh` rewrites (nodes above the leaves
/// start as a sentinel; those no longer equal to it were written), for RGBA and index
/// leaves, arities 2..16 and ranges at the edges of groups and levels.
#[test]
fn refresh_cost_counts_the_nodes_rewritten() {
    const SENTINEL: Rgba = [-7.0; 4];
    let table: Vec<Rgba> = samples(300, 0.3, 5);
    for leaves in [Leaves::Rgba, Leaves::Index] {
        for arity in 2..=16 {
            for &n in &[1usize, 2, 5, 16, 17, 64, 100, 257] {
                for &(lo, hi) in
                    &[(0, 0), (0, n - 1), (n / 2, n / 2), (n / 3, n / 2), (n - 1, n - 1), (1.min(n - 1), n - 1)]
                {
                    let kind = CacheKind::Hierarchical { arity };
                    let group = if leaves == Leaves::Index { index_group(arity) } else { 1 };
                    let tree = match leaves {
                        Leaves::Rgba => tree_nodes(n, arity),
                        Leaves::Index => tree_nodes(n.div_ceil(group), arity),
                    };
                    let mut data = vec![SENTINEL; tree];
                    let mut index: Vec<u16> = (0..n).map(|i| (i * 37 % 300) as u16).collect();
                    if leaves == Leaves::Rgba {
                        data[..n].copy_from_slice(&samples(n, 0.4, 3));
                        index.clear();
                    }
                    let first_node = if leaves == Leaves::Rgba { n } else { 0 };
                    let cache = RayCache {
                        kind,
                        leaves,
                        node_offset: vec![0, tree],
                        data: data.clone(),
                        index_offset: vec![0, index.len()],
                        index: index.clone(),
                        count: vec![n as u32],
                    };
                    let mut pc = PixelCache { kind, nodes: &mut data, index: &mut index, group, n };
                    pc.refresh_with(CompositeMode::Over, lo, hi, |i| table[i as usize]);
                    let written = data[first_node..].iter().filter(|v| **v != SENTINEL).count();
                    let (nodes, bytes) = cache.refresh_cost(0, lo, hi);
                    assert_eq!(nodes, written, "{leaves:?} k={arity} n={n} [{lo}, {hi}]");
                    assert!(bytes >= nodes * 16, "{leaves:?} k={arity} n={n}: {bytes} bytes");
                }
            }
        }
    }
}
