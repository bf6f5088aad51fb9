//! The scalar path against its f64 reference (speckle and a smooth volume with empty
//! space; over, additive, MIP; two steps), empty-block skipping against sampling every
//! sample, transfer-function edits, previews and cancellation.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use geom::{Grid, Vec3};

use crate::cast::{cast_image, ScalarScene};
use crate::phantom::speckle_volume;
use crate::scalar::{march_all, visibility, BlockRanges, FixedRay, Sampler, ScalarTable, Visibility, VALUE_ONE};
use crate::spans::RaySpans;
use crate::*;

/// A smooth blob in empty space (values 0 outside), like the doll's organs.
pub(crate) fn smooth_volume(d: [usize; 3]) -> Vec<u8> {
    let mut v = Vec::with_capacity(d[0] * d[1] * d[2]);
    for k in 0..d[2] {
        for j in 0..d[1] {
            for i in 0..d[0] {
                let c = |i: usize, n: usize| (i as f64 + 0.5) / n as f64 * 2.0 - 1.0;
                let r2 = c(i, d[0]).powi(2) / 0.7 + c(j, d[1]).powi(2) / 0.5 + c(k, d[2]).powi(2) / 0.6;
                v.push((255.0 * (1.0 - r2)).clamp(0.0, 255.0) as u8);
            }
        }
    }
    v
}

pub(crate) fn settings(grid: &Grid, mode: CompositeMode, step_voxels: f64, w: usize, h: usize) -> RenderSettings {
    RenderSettings {
        camera: Camera::framing(&grid.bounds(), w, h),
        tf: TransferFunction::default(),
        shading: Shading::Value,
        mode,
        step_voxels,
        clipping: Clipping::DBuffer,
        cache: CacheKind::default(),
        sampling: Sampling::Scalar,
    }
}

/// (max channel difference, PSNR in dB over RGB in 0..1).
pub(crate) fn error(a: &[Rgba], b: &[Rgba]) -> (f64, f64) {
    let (mut worst, mut se, mut n) = (0f64, 0f64, 0usize);
    for (p, q) in a.iter().zip(b) {
        for c in 0..3 {
            let e = (p[c] as f64 - q[c] as f64).abs();
            worst = worst.max(e);
            se += e * e;
            n += 1;
        }
        worst = worst.max((p[3] as f64 - q[3] as f64).abs());
    }
    let mse = se / n.max(1) as f64;
    (worst, if mse == 0.0 { f64::INFINITY } else { 10.0 * (1.0 / mse).log10() })
}

/// Every scalar-path render within its stated bound of the f64 reference: value shading
/// at least 70 dB PSNR and no channel off by more than 2e-3 (the 1/16-unit
/// classification table, 10-bit weights, f32 compositing); Phong at least 50 dB and
/// 2/255 (normals quantised to 16-bit octahedral codes); docs/performance.md.
#[test]
fn scalar_path_matches_the_f64_reference() {
    let dims = [40, 36, 32];
    let grid = Grid::new(Vec3::new(-5.0, 2.0, 1.0), Vec3::new(1.0, 0.9, 1.1), dims).expect("grid");
    for (scene, data) in [("speckle", speckle_volume(dims, 7)), ("smooth", smooth_volume(dims))] {
        let vol = VolumeView { grid, data: Scalars::U8(&data) };
        let cases = CompositeMode::ALL
            .into_iter()
            .flat_map(|m| [(m, Shading::Value), (m, Shading::Phong(Material::default()))])
            .filter(|&(m, s)| m != CompositeMode::Mip || s == Shading::Value);
        for (mode, shading) in cases {
            for step in [0.5, 1.0] {
                let s = RenderSettings { shading, ..settings(&grid, mode, step, 48, 40) };
                let fast = render_direct(&s, &vol);
                let spans = RaySpans::new(&s.camera, &grid.bounds(), step * grid.min_spacing_mm());
                let phong = match shading {
                    Shading::Phong(m) => Some((m, -s.camera.basis().0)),
                    Shading::Value => None,
                };
                let reference = render_scalar_reference(&data, &grid, &spans, &s.tf, mode, phong);
                let (worst, psnr) = error(&fast, &reference);
                let name = shading.name();
                eprintln!("{scene} {mode:?} {name} step {step}: max {worst:.2e}, PSNR {psnr:.1} dB");
                let (min_psnr, max_err) = match shading {
                    Shading::Value => (70.0, 2e-3),
                    Shading::Phong(_) => (50.0, 2.0 / 255.0),
                };
                assert!(psnr >= min_psnr && worst <= max_err, "{scene} {mode:?} {name} step {step}: {worst} {psnr}");
                // The incremental renderer's full render is the same cast.
                let mut r = IncrementalRenderer::new(s.clone(), &vol);
                r.full(&vol);
                assert_eq!(r.image(), &fast[..]);
            }
        }
    }
}

/// Skipping blocks never changes the image: bit for bit the render with every block
/// visible, for transfer functions whose first opacity lies exactly at a block's largest
/// value (just visible), one scalar unit above it (just invisible), one that straddles a
/// block's range, and one with a narrow band of opacity.
#[test]
fn empty_block_skipping_changes_nothing() {
    let dims = [33, 29, 26];
    let grid = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), dims).expect("grid");
    let data = speckle_volume(dims, 3);
    let ranges = BlockRanges::new(&data, dims);
    let sampler = Sampler::new(&data, dims).expect("sampler");
    let some_max = ranges.range[ranges.range.len() / 2][1] as f32;
    let ramp = |x0: f32, a: f32| TransferFunction {
        opacity: vec![[0.0, 0.0], [x0 - 1e-3, 0.0], [x0, a], [255.0, a]],
        color: vec![[0.0, 1.0, 0.5, 0.2]],
        opacity_unit_mm: None,
    };
    let band = TransferFunction {
        opacity: vec![[0.0, 0.0], [59.0, 0.0], [60.0, 0.3], [61.0, 0.0]],
        color: vec![[0.0, 0.2, 0.9, 0.4]],
        opacity_unit_mm: None,
    };
    let tfs = [ramp(some_max, 1e-6), ramp(some_max + 1.0, 0.5), ramp(30.0, 0.02), band];
    for (n, tf) in tfs.iter().enumerate() {
        for mode in CompositeMode::ALL {
            let s = RenderSettings { tf: tf.clone(), ..settings(&grid, mode, 0.6, 36, 30) };
            let spans = RaySpans::new(&s.camera, &grid.bounds(), 0.6);
            let table = ScalarTable::new(tf, 0.6, 1.0);
            let visible = visibility(&ranges, &table);
            let skipped = visible.block.iter().filter(|&&v| v == 0).count();
            let all = Visibility {
                block: vec![1; visible.block.len()],
                coarse: vec![1; visible.coarse.len()],
                top: vec![1; visible.top.len()],
            };
            // Every block's largest value is its maximum over samples: no range is empty.
            let flat = BlockRanges {
                range: vec![[0, 255]; ranges.range.len()],
                coarse_max: vec![255; ranges.coarse_max.len()],
                top_max: vec![255; ranges.top_max.len()],
                ..ranges.clone()
            };
            let leap = ScalarScene { sampler, table: &table, visible: &visible, ranges: &ranges, phong: None };
            let every = ScalarScene { sampler, table: &table, visible: &all, ranges: &flat, phong: None };
            let a = cast_image(&leap, &spans, &grid, mode, None, None).expect("not cancelled");
            let b = cast_image(&every, &spans, &grid, mode, None, None).expect("not cancelled");
            assert!(a == b, "TF {n} {mode:?}: skipping {skipped} blocks changed the image");
        }
    }
    // A sample's value lies within its block's range (what makes the skip exact).
    let ray = FixedRay::new([0.3, 0.2, 0.1], [0.71, 0.52, 0.33]);
    let mut visited = Vec::new();
    march_all(&sampler, &ray, 0, 30, |k, v| {
        assert_eq!(v, sampler.value(&sampler.locate(ray.at(k))), "a march samples where `at` says");
        visited.push(k);
    });
    assert_eq!(visited, (0..=30).collect::<Vec<_>>());
    for k in 0..40u32 {
        let l = sampler.locate(ray.at(k));
        let [lo, hi] = ranges.range[l.block];
        let v = sampler.value(&l);
        assert!(lo as u32 * VALUE_ONE <= v && v <= hi as u32 * VALUE_ONE, "sample {k}: {v} outside {lo}..{hi}");
    }
}

/// A transfer-function edit takes the cheap path (no reshade, the blocks kept) and gives
/// what a new renderer gives; so do a view change, a step change and a MIP switch. A
/// preview of any of them equals the refined render of the same settings.
#[test]
fn cheap_changes_equal_a_new_renderer() {
    let dims = [30, 28, 24];
    let grid = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), dims).expect("grid");
    let data = speckle_volume(dims, 11);
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    let base = settings(&grid, CompositeMode::Over, 1.0, 32, 28);
    let mut r = IncrementalRenderer::new(base.clone(), &vol);
    r.full(&vol);
    let mut tf = base.tf.clone();
    tf.opacity[1] = [20.0, 0.0];
    tf.opacity[2][1] = 0.2;
    let mut orbit = base.camera;
    orbit.eye = orbit.target + (orbit.eye - orbit.target).cross(Vec3::new(0.0, 0.0, 1.0));
    let phong = RenderSettings { shading: Shading::Phong(Material::default()), ..base.clone() };
    let changes = [
        RenderSettings { tf: tf.clone(), ..base.clone() },
        RenderSettings { camera: orbit, ..base.clone() },
        RenderSettings { step_voxels: 0.5, ..base.clone() },
        RenderSettings { mode: CompositeMode::Mip, tf: tf.clone(), ..base.clone() },
        // Phong: normals made once, the light's table per orbit, the TF edit free.
        phong.clone(),
        RenderSettings { camera: orbit, ..phong.clone() },
        RenderSettings { camera: orbit, tf, ..phong.clone() },
    ];
    for (n, s) in changes.iter().enumerate() {
        // The first Phong settings need normals, which a preview does not make.
        let preview = r.preview(s, &vol);
        assert_eq!(preview.is_none(), n == 4, "change {n}");
        assert!(r.reconfigure(s, &vol).is_some(), "{s:?}");
        let mut fresh = IncrementalRenderer::new(s.clone(), &vol);
        fresh.full(&vol);
        let worst = error(r.image(), fresh.image()).0;
        assert!(r.image() == fresh.image(), "change {n}: differs from a new renderer by {worst}");
        if let Some(p) = preview {
            assert_eq!(p, r.image());
        }
        assert_eq!(r.cache_bytes(), 0, "no cache until an update needs one");
    }
    // Leaving the scalar path needs a new renderer.
    let shaded = RenderSettings { sampling: Sampling::Shaded, ..base.clone() };
    assert!(r.reconfigure(&shaded, &vol).is_none());
    assert!(r.preview(&shaded, &vol).is_none());
}

/// A cancelled full render leaves the image as it was and says it is incomplete; the
/// next render completes.
#[test]
fn a_cancelled_render_publishes_nothing() {
    let dims = [20, 20, 20];
    let grid = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), dims).expect("grid");
    let data = speckle_volume(dims, 5);
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    let base = settings(&grid, CompositeMode::Over, 1.0, 24, 24);
    let mut r = IncrementalRenderer::new(base.clone(), &vol);
    r.full(&vol);
    let before = r.image().to_vec();
    let cancel = Arc::new(AtomicBool::new(true));
    r.set_cancel(cancel.clone());
    let mut orbit = base.camera;
    orbit.eye = orbit.target + (orbit.eye - orbit.target).cross(Vec3::new(0.0, 0.0, 1.0));
    let moved = RenderSettings { camera: orbit, ..base.clone() };
    assert!(r.reconfigure(&moved, &vol).is_some());
    assert!(!r.is_complete());
    assert_eq!(r.image(), &before[..], "nothing of the cancelled render shows");
    cancel.store(false, Ordering::Relaxed);
    assert!(r.reconfigure(&moved, &vol).is_some());
    assert!(r.is_complete());
    let mut fresh = IncrementalRenderer::new(moved, &vol);
    fresh.full(&vol);
    assert_eq!(r.image(), fresh.image());
}

/// Block ranges, made whole and updated in part, are each block's smallest and largest
/// voxel (voxels `[4b, 4b + 4]`), and the coarse maxima their blocks' largest.
#[test]
fn block_ranges_are_exact_after_partial_updates() {
    let dims = [37, 22, 19];
    let mut data = speckle_volume(dims, 9);
    let mut ranges = BlockRanges::new(&data, dims);
    let check = |data: &[u8], r: &BlockRanges| {
        let bd = r.block_dims;
        for bz in 0..bd[2] {
            for by in 0..bd[1] {
                for bx in 0..bd[0] {
                    let (mut lo, mut hi) = (255u8, 0u8);
                    for k in bz * 4..=(bz * 4 + 4).min(dims[2] - 1) {
                        for j in by * 4..=(by * 4 + 4).min(dims[1] - 1) {
                            for i in bx * 4..=(bx * 4 + 4).min(dims[0] - 1) {
                                let v = data[(k * dims[1] + j) * dims[0] + i];
                                (lo, hi) = (lo.min(v), hi.max(v));
                            }
                        }
                    }
                    assert_eq!(r.range[(bz * bd[1] + by) * bd[0] + bx], [lo, hi], "block {bx} {by} {bz}");
                }
            }
        }
        let cd = r.coarse_dims;
        for cz in 0..cd[2] {
            for cy in 0..cd[1] {
                for cx in 0..cd[0] {
                    let mut want = 0u8;
                    for bz in cz * 4..(cz * 4 + 4).min(bd[2]) {
                        for by in cy * 4..(cy * 4 + 4).min(bd[1]) {
                            for bx in cx * 4..(cx * 4 + 4).min(bd[0]) {
                                want = want.max(r.range[(bz * bd[1] + by) * bd[0] + bx][1]);
                            }
                        }
                    }
                    assert_eq!(r.coarse_max[(cz * cd[1] + cy) * cd[0] + cx], want);
                }
            }
        }
    };
    check(&data, &ranges);
    // Change a box (its edges on and off block boundaries) and update only it.
    let changed = geom::VoxelBox { lo: [4, 7, 3], hi: [20, 8, 12] };
    for k in 3..=12 {
        for j in 7..=8 {
            for i in 4..=20 {
                data[(k * dims[1] + j) * dims[0] + i] = if (i + j + k) % 3 == 0 { 255 } else { 0 };
            }
        }
    }
    ranges.update(&data, &changed);
    check(&data, &ranges);
}

/// A transfer-function edit during a sweep (the ray cache in place) recomposites from the
/// cache when the new function shows no block the old one skipped, keeps the cache, and
/// equals a from-scratch render with the new function (within the incremental == full
/// tolerance); an edit that shows more falls back to a direct cast.
#[test]
fn tf_edit_during_a_sweep_recomposites_from_the_cache() {
    let dims = [30, 26, 22];
    let grid = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), dims).expect("grid");
    let data = speckle_volume(dims, 4);
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    for (mode, cache) in [
        (CompositeMode::Over, CacheKind::default()),
        (CompositeMode::Over, CacheKind::Linear),
        (CompositeMode::Additive, CacheKind::Hierarchical { arity: 3 }),
        (CompositeMode::Mip, CacheKind::default()),
    ] {
        let base = RenderSettings { cache, ..settings(&grid, mode, 0.7, 32, 28) };
        let mut r = IncrementalRenderer::new(base.clone(), &vol);
        r.full(&vol);
        // An update starts the cache (a sweep under way), an idle moment fills it.
        let change = VolumeChange { voxels: geom::VoxelBox::whole(dims), slabs: Vec::new(), reach_mm: 0.0 };
        r.update(&vol, &change);
        r.prepare_cache(&vol);
        assert_eq!(r.cache_unfilled(), 0);
        let bytes = r.cache_bytes();
        assert!(bytes > 0);
        // Same zero-opacity range, other opacities and colours: the cheap path.
        let mut tf = base.tf.clone();
        tf.opacity[2][1] = 0.12;
        tf.opacity[3][1] = 0.9;
        tf.color[2] = [160.0, 0.2, 0.9, 0.4];
        let edited = RenderSettings { tf, ..base.clone() };
        assert!(r.recomposites_tf_edit(&edited), "{mode:?}: said to be answered from the cache");
        let t = r.reconfigure(&edited, &vol).expect("taken");
        assert_eq!((t.sample_ms, r.cache_bytes()), (0.0, bytes), "{mode:?}: no resample, the cache kept");
        let mut fresh = IncrementalRenderer::new(edited.clone(), &vol);
        fresh.full(&vol);
        let (worst, _) = error(r.image(), fresh.image());
        assert!(worst <= 1e-4, "{mode:?} {cache:?}: recomposited vs from scratch {worst}");
        // Showing more (the transparent range ends lower): a direct cast, the cache dropped.
        let mut more = edited.tf.clone();
        more.opacity[1] = [10.0, 0.0];
        let shown = RenderSettings { tf: more, ..edited.clone() };
        assert_eq!(r.recomposites_tf_edit(&shown), mode == CompositeMode::Mip, "{mode:?}: shows more");
        r.reconfigure(&shown, &vol).expect("taken");
        let mut fresh = IncrementalRenderer::new(shown.clone(), &vol);
        fresh.full(&vol);
        if mode == CompositeMode::Mip {
            assert!(error(r.image(), fresh.image()).0 <= 1e-4, "MIP keeps every sample");
        } else {
            assert_eq!(r.cache_bytes(), 0);
            assert!(r.image() == fresh.image());
        }
    }
}

/// After a direct cast the cache starts empty and the first update samples only the rays
/// it must (those through its region, whole), not every ray: the images equal full
/// renders after each update; a TF edit while rays are still unfilled casts those and
/// recomposites the rest from the cache, and once `prepare_cache` filled the rest a TF
/// edit only recomposites.
#[test]
fn the_first_update_after_a_cast_samples_only_its_rays() {
    let dims = [30, 26, 22];
    let grid = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), dims).expect("grid");
    let mut data = speckle_volume(dims, 6);
    for mode in [CompositeMode::Over, CompositeMode::Mip] {
        let base = settings(&grid, mode, 0.7, 32, 28);
        let vol = VolumeView { grid, data: Scalars::U8(&data) };
        let mut r = IncrementalRenderer::new(base.clone(), &vol);
        let every = r.full(&vol).rays;
        for step in 0..4usize {
            // Rewrite a small box of voxels (a corner of the volume, moving).
            let lo = [2 + 3 * step, 3, 2 + 2 * step];
            let hi = [lo[0] + 5, lo[1] + 6, lo[2] + 4];
            for k in lo[2]..=hi[2] {
                for j in lo[1]..=hi[1] {
                    for i in lo[0]..=hi[0] {
                        let v = &mut data[(k * dims[1] + j) * dims[0] + i];
                        *v = v.wrapping_mul(7).wrapping_add(91);
                    }
                }
            }
            let vol = VolumeView { grid, data: Scalars::U8(&data) };
            let change = VolumeChange {
                voxels: geom::VoxelBox { lo: lo.map(|v| v as i64), hi: hi.map(|v| v as i64) },
                slabs: Vec::new(),
                reach_mm: 0.0,
            };
            let t = r.update(&vol, &change);
            if step == 0 {
                assert!(t.rays > 0 && t.rays < every, "{mode:?}: {} of {every} rays sampled", t.rays);
                assert!(r.cache_unfilled() > 0 && r.cache_unfilled() < every);
            }
            let mut fresh = IncrementalRenderer::new(base.clone(), &vol);
            fresh.full(&vol);
            let (worst, _) = error(r.image(), fresh.image());
            assert!(worst <= 1e-4, "{mode:?} step {step}: incremental vs full {worst}");
        }
        let vol = VolumeView { grid, data: Scalars::U8(&data) };
        // Rays still unfilled: the edit recomposites the cache's rays, casts the others.
        let unfilled = r.cache_unfilled();
        let mut tf = base.tf.clone();
        tf.opacity[3][1] *= 0.5;
        let edited = RenderSettings { tf, ..base.clone() };
        let t = r.reconfigure(&edited, &vol).expect("taken");
        assert!(t.sample_ms > 0.0 && r.cache_bytes() > 0, "{mode:?}: the unfilled rays cast, the cache kept");
        assert_eq!(r.cache_unfilled(), unfilled);
        let mut fresh = IncrementalRenderer::new(edited.clone(), &vol);
        fresh.full(&vol);
        assert!(error(r.image(), fresh.image()).0 <= 1e-4);
        // An update after it: the cache's rays and the cast ones go on as before.
        let vol = VolumeView { grid, data: Scalars::U8(&data) };
        let change = VolumeChange {
            voxels: geom::VoxelBox { lo: [14, 10, 8], hi: [22, 18, 14] },
            slabs: Vec::new(),
            reach_mm: 0.0,
        };
        r.update(&vol, &change);
        assert!(error(r.image(), fresh.image()).0 <= 1e-4);
        // Filled while idle (a live worker's short steps, then the rest at once): the next
        // edit recomposites.
        let before = r.cache_unfilled();
        assert!(r.fill_cache_step(&vol, 40));
        assert_eq!(r.cache_unfilled(), before.saturating_sub(40));
        assert!(error(r.image(), fresh.image()).0 <= 1e-4);
        assert!(r.prepare_cache(&vol) && r.cache_unfilled() == 0);
        assert!(!r.fill_cache_step(&vol, 40), "nothing left to fill");
        assert!(error(r.image(), fresh.image()).0 <= 1e-4);
        let mut tf = edited.tf.clone();
        tf.opacity[3][1] *= 0.5;
        let again = RenderSettings { tf, ..base.clone() };
        let t = r.reconfigure(&again, &vol).expect("taken");
        assert_eq!(t.sample_ms, 0.0, "{mode:?}: recomposited, not cast");
        let mut fresh = IncrementalRenderer::new(again, &vol);
        fresh.full(&vol);
        assert!(error(r.image(), fresh.image()).0 <= 1e-4);
    }
}

/// The cache made ahead of need (an idle worker) gives the image a full render gives and
/// lets a TF edit recomposite; a set cancel flag stops it before it makes anything.
#[test]
fn a_cache_made_ahead_serves_tf_edits_and_stops_when_cancelled() {
    let dims = [24, 22, 20];
    let grid = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), dims).expect("grid");
    let data = speckle_volume(dims, 8);
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    let base = settings(&grid, CompositeMode::Over, 0.8, 30, 26);
    let mut r = IncrementalRenderer::new(base.clone(), &vol);
    let cancel = Arc::new(AtomicBool::new(true));
    r.set_cancel(cancel.clone());
    cancel.store(false, Ordering::Relaxed);
    r.full(&vol);
    let direct = r.image().to_vec();
    cancel.store(true, Ordering::Relaxed);
    assert!(!r.prepare_cache(&vol) && r.cache_bytes() == 0, "a set flag stops it");
    cancel.store(false, Ordering::Relaxed);
    assert!(r.prepare_cache(&vol) && r.cache_bytes() > 0);
    assert!(error(r.image(), &direct).0 <= 1e-4);
    assert!(!r.prepare_cache(&vol), "made once");
    let mut tf = base.tf.clone();
    tf.opacity[3][1] = 0.8;
    let edited = RenderSettings { tf, ..base.clone() };
    let t = r.reconfigure(&edited, &vol).expect("taken");
    assert_eq!(t.sample_ms, 0.0, "recomposited, not cast");
    let mut fresh = IncrementalRenderer::new(edited, &vol);
    fresh.full(&vol);
    assert!(error(r.image(), fresh.image()).0 <= 1e-4);
}

/// The scalar path at the extremes, each against the f64 reference within the value
/// bound: the eye inside the volume, axis-aligned orthographic rays (parallel to every
/// block face; leaps along one axis only), a transfer function with opacities exactly 0
/// and 1, the smallest volume the path takes (2 voxels an axis); a 1-voxel axis falls
/// back to the shaded path and still renders.
#[test]
fn scalar_path_extremes() {
    // (min PSNR dB, max channel error): a TF edge steeper than the table's 1/16-unit steps
    // shows the step (the value is rounded to 1/32 of a unit; opacity there moves 1.4 a unit).
    let (smooth, steep) = ((70.0, 2e-3), (60.0, 0.02));
    let check = |name: &str, data: &[u8], grid: Grid, s: &RenderSettings, (min_db, max_err): (f64, f64)| {
        let vol = VolumeView { grid, data: Scalars::U8(data) };
        assert!(uses_scalar_path(s, &vol), "{name}");
        let fast = render_direct(s, &vol);
        let spans = RaySpans::new(&s.camera, &grid.bounds(), s.step_voxels * grid.min_spacing_mm());
        let reference = render_scalar_reference(data, &grid, &spans, &s.tf, s.mode, None);
        let (worst, psnr) = error(&fast, &reference);
        assert!(psnr >= min_db && worst <= max_err, "{name}: max {worst}, {psnr} dB");
        let mut r = IncrementalRenderer::new(s.clone(), &vol);
        r.full(&vol);
        assert!(r.image() == &fast[..], "{name}: the renderer's full render is the same cast");
    };
    let dims = [34, 30, 26];
    let grid = Grid::new(Vec3::new(-2.0, 1.0, 0.5), Vec3::new(1.0, 1.0, 1.0), dims).expect("grid");
    let data = speckle_volume(dims, 21);
    for mode in CompositeMode::ALL {
        // The eye inside the volume, looking through most of it.
        let mut inside = settings(&grid, mode, 0.6, 40, 30);
        let c = (grid.bounds().min + grid.bounds().max) * 0.5;
        inside.camera.eye = c - Vec3::new(0.0, 6.0, 0.0);
        inside.camera.target = c;
        inside.camera.up = Vec3::new(0.0, 0.0, 1.0);
        check("eye inside", &data, grid, &inside, smooth);
        // Orthographic along +x: every ray parallel to the y and z block faces.
        let mut ortho = settings(&grid, mode, 1.0, 32, 28);
        ortho.camera = Camera {
            eye: c - Vec3::new(100.0, 0.0, 0.0),
            target: c,
            up: Vec3::new(0.0, 0.0, 1.0),
            projection: Projection::Orthographic { height_mm: 30.0 },
            width: 32,
            height: 28,
        };
        check("axis-aligned orthographic", &data, grid, &ortho, smooth);
        // Opacity exactly 0 below 100 and exactly 1 above 200.
        let hard = TransferFunction {
            opacity: vec![[0.0, 0.0], [100.0, 0.0], [100.5, 0.3], [200.0, 0.3], [200.5, 1.0]],
            color: vec![[0.0, 0.3, 0.6, 0.9]],
            opacity_unit_mm: None,
        };
        let s = RenderSettings { tf: hard, ..settings(&grid, mode, 0.5, 36, 30) };
        check("opacities 0 and 1", &data, grid, &s, steep);
    }
    // The smallest volume the scalar path takes.
    let tiny = Grid::new(Vec3::ZERO, Vec3::new(2.0, 1.0, 0.5), [2, 2, 2]).expect("grid");
    let s = settings(&tiny, CompositeMode::Over, 0.5, 12, 10);
    check("2 x 2 x 2", &[10, 250, 40, 90, 200, 0, 120, 255], tiny, &s, smooth);
    // A flat volume (one slice) renders on the shaded path.
    let flat = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), [8, 6, 1]).expect("grid");
    let pixels: Vec<u8> = (0..48).map(|i| (i * 5) as u8).collect();
    let vol = VolumeView { grid: flat, data: Scalars::U8(&pixels) };
    let s = settings(&flat, CompositeMode::Mip, 1.0, 10, 8);
    assert!(!uses_scalar_path(&s, &vol));
    assert_eq!(render_direct(&s, &vol).len(), 80);
}

/// An update whose samples all stay as they were (a box of empty space rewritten with
/// zeros) recomposites no ray and leaves the image bit for bit; one that brightens part of
/// the blob recomposites only rays whose samples changed, and the image still equals a
/// full render of the new volume; every mode, both caches, value and Phong shading.
#[test]
fn rays_whose_samples_stay_are_not_recomposited() {
    let dims = [32, 28, 24];
    let grid = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), dims).expect("grid");
    let data = smooth_volume(dims);
    let whole = VolumeChange { voxels: geom::VoxelBox::whole(dims), slabs: Vec::new(), reach_mm: 0.0 };
    // A corner of empty space (the blob's values are 0 there).
    let corner = geom::VoxelBox { lo: [0, 0, 0], hi: [5, 5, 23] };
    assert!((0..=5).all(|i| (0..=5).all(|j| (0..24).all(|k| data[(k * 28 + j) * 32 + i] == 0))));
    for (mode, cache, shading) in [
        (CompositeMode::Over, CacheKind::default(), Shading::Value),
        (CompositeMode::Over, CacheKind::Linear, Shading::Value),
        (CompositeMode::Additive, CacheKind::Hierarchical { arity: 3 }, Shading::Value),
        (CompositeMode::Mip, CacheKind::default(), Shading::Value),
        (CompositeMode::Over, CacheKind::default(), Shading::Phong(Material::default())),
    ] {
        let s = RenderSettings { cache, shading, ..settings(&grid, mode, 0.7, 40, 34) };
        let vol = VolumeView { grid, data: Scalars::U8(&data) };
        let mut r = IncrementalRenderer::new(s.clone(), &vol);
        r.full(&vol);
        // The first update fills the cache: every ray composited.
        let t = r.update(&vol, &whole);
        assert_eq!(t.recomposited, t.rays, "{mode:?} {cache:?} {shading:?}: a new cache composites every ray");
        let before = r.image().to_vec();
        let t = r.update(&vol, &VolumeChange { voxels: corner, ..whole.clone() });
        assert!(t.rays + t.culled > 0, "the corner is resampled, or its rays are left out as hidden");
        assert_eq!(t.recomposited, 0, "{mode:?} {cache:?} {shading:?}: nothing changed");
        assert!(r.image().iter().zip(&before).all(|(a, b)| a.map(f32::to_bits) == b.map(f32::to_bits)));
        // Brighten a slab through the blob's middle.
        let mut brighter = data.clone();
        let slab = geom::VoxelBox { lo: [0, 0, 10], hi: [31, 27, 12] };
        for k in 10..=12 {
            for j in 0..28 {
                for i in 0..32 {
                    let v = &mut brighter[(k * 28 + j) * 32 + i];
                    *v = v.saturating_add(if *v > 0 { 40 } else { 0 });
                }
            }
        }
        let vol = VolumeView { grid, data: Scalars::U8(&brighter) };
        let t = r.update(&vol, &VolumeChange { voxels: slab, ..whole.clone() });
        assert!(t.recomposited > 0 && t.recomposited < t.rays, "{mode:?} {cache:?} {shading:?}: {t:?}");
        let mut fresh = IncrementalRenderer::new(s.clone(), &vol);
        fresh.full(&vol);
        let (worst, _) = error(r.image(), fresh.image());
        assert!(worst <= 1e-4, "{mode:?} {cache:?} {shading:?}: incremental vs full {worst}");
    }
}

/// MIP stops at full scale with the maximum every sample gives (a volume with saturated
/// voxels, rays through them and past them), and the benchmarks' sample counts add up: the
/// samples in the box are the spans', those taken no more; a saturated volume's MIP rays
/// take at most eight each.
#[test]
fn mip_stops_at_full_scale_and_sample_counts_add_up() {
    let dims = [30, 27, 25];
    let grid = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), dims).expect("grid");
    let mut data = speckle_volume(dims, 5);
    for (i, v) in data.iter_mut().enumerate() {
        if i % 97 < 9 {
            *v = 255;
        }
    }
    let ranges = BlockRanges::new(&data, dims);
    let sampler = Sampler::new(&data, dims).expect("sampler");
    for r in 0..200u32 {
        let f = r as f64;
        let ray = FixedRay::new([0.2 + (f * 0.37) % 27.0, 0.1 + (f * 0.61) % 24.0, 0.3], [0.11, 0.07, 0.45]);
        let mut brute = 0u32;
        march_all(&sampler, &ray, 0, 50, |_, v| brute = brute.max(v));
        assert_eq!(crate::scalar::march_max(&sampler, &ranges, &ray, 0, 50), brute, "ray {r}");
    }
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    for mode in CompositeMode::ALL {
        let s = settings(&grid, mode, 0.5, 40, 34);
        let spans = RaySpans::new(&s.camera, &grid.bounds(), 0.5);
        let c = sample_counts(&s, &vol).expect("the scalar path");
        assert_eq!(c.in_box, spans.count.iter().map(|&n| n as u64).sum::<u64>(), "{mode:?}");
        assert!(c.taken > 0 && c.taken <= c.in_box, "{mode:?}: {c:?}");
    }
    let full = vec![255u8; dims.iter().product()];
    let vol = VolumeView { grid, data: Scalars::U8(&full) };
    let s = settings(&grid, CompositeMode::Mip, 0.5, 40, 34);
    let spans = RaySpans::new(&s.camera, &grid.bounds(), 0.5);
    let hits = spans.count.iter().filter(|&&n| n > 0).count() as u64;
    // Every block is visible: the rays run in packets, which end once every lane is at
    // full scale, at the first eighth step after it (a span starts within its ray's first
    // four samples): eight samples a ray at most. (A ray cast on its own stops at its
    // first sample at full scale, or takes none: its lower bound, the blocks' minima, is
    // full scale already.)
    let taken = sample_counts(&s, &vol).expect("scalar").taken;
    assert!(taken <= 8 * hits, "at most eight samples a ray at full scale: {taken} > 8 x {hits}");
}
