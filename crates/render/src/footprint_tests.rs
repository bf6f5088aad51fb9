//! Rays outside the footprint of an update's visible blocks are not sampled: the image
//! stays equal to a full render (sweeps of tilted slabs, both clippings, both projections,
//! over and additive, value and Phong shading), and a transfer-function edit after such updates never shows the
//! leaves those rays kept.

use geom::{Grid, Quad, Slab, Vec3, VoxelBox};

use crate::scalar_tests::{error, settings, smooth_volume};
use crate::*;

fn idx(d: [usize; 3], i: usize, j: usize, k: usize) -> usize {
    (k * d[1] + j) * d[0] + i
}

/// The slab between the planes `z = z0 + a x` and `z = z1 + a x` across the grid.
fn tilted(grid: &Grid, z0: f64, z1: f64, a: f64) -> Slab {
    let b = grid.bounds();
    let quad = |z: f64| Quad {
        corners: [
            Vec3::new(b.min.x, b.min.y, z + a * b.min.x),
            Vec3::new(b.max.x, b.min.y, z + a * b.max.x),
            Vec3::new(b.max.x, b.max.y, z + a * b.max.x),
            Vec3::new(b.min.x, b.max.y, z + a * b.min.x),
        ],
    };
    Slab { prev: quad(z0), curr: quad(z1) }
}

/// Both clippings side by side: the same rays sampled at every step (the D-buffer scans
/// only the footprint's rows), each image equal to a full render.
#[test]
fn a_sweep_through_hidden_space_samples_only_rays_near_visible_blocks() {
    let dims = [40, 36, 32];
    let grid = Grid::new(Vec3::new(-3.0, 1.0, 0.5), Vec3::new(1.0, 0.9, 1.1), dims).expect("grid");
    let base = smooth_volume(dims);
    let phong = Shading::Phong(Material::default());
    for (mode, ortho, shading) in [
        (CompositeMode::Over, false, Shading::Value),
        (CompositeMode::Over, true, Shading::Value),
        (CompositeMode::Additive, false, Shading::Value),
        (CompositeMode::Additive, true, Shading::Value),
        (CompositeMode::Over, false, phong),
    ] {
        let mut s = RenderSettings { shading, ..settings(&grid, mode, 0.7, 48, 40) };
        if ortho {
            s.camera.projection = Projection::Orthographic { height_mm: 60.0 };
        }
        let clippings = [Clipping::DBuffer, Clipping::CyrusBeck];
        let mut data = base.clone();
        let vol = VolumeView { grid, data: Scalars::U8(&data) };
        let whole = VolumeChange { voxels: VoxelBox::whole(dims), slabs: Vec::new(), reach_mm: 0.0 };
        let mut rs = clippings.map(|clipping| {
            let mut r = IncrementalRenderer::new(RenderSettings { clipping, ..s.clone() }, &vol);
            r.full(&vol);
            r.update(&vol, &whole);
            // The rays the update left out (kept from the cast) filled as an idle worker does.
            r.prepare_cache(&vol);
            assert_eq!(r.cache_unfilled(), 0, "the cache holds every ray");
            r
        });
        let (mut culled, mut rays) = (0, 0);
        for step in 0..14 {
            // Rewrite the voxels between two tilted planes: the blob brighter, or erased
            // (its blocks hidden after); in the empty space around it faint echoes (hidden
            // under the preset) and a few bright ones (blocks shown after).
            let z0 = 2.1 * step as f64;
            let slab = tilted(&grid, z0, z0 + 5.0, 0.08);
            let (mut lo, mut hi) = ([i64::MAX; 3], [i64::MIN; 3]);
            for k in 0..dims[2] {
                for j in 0..dims[1] {
                    for i in 0..dims[0] {
                        let p = grid.voxel_centre(i, j, k);
                        let z = p.z - 0.08 * p.x;
                        if z >= z0 && z <= z0 + 5.0 {
                            let v = &mut data[idx(dims, i, j, k)];
                            *v = match (base[idx(dims, i, j, k)], step % 2) {
                                // Blob tissue erased on odd steps (left half): blocks hidden after.
                                (_, 1) if p.x < 14.0 && *v > 0 => 10,
                                (0, _) if p.x > 28.0 && (i * 7 + j * 3 + k + step) % 53 == 0 => 220, // an echo appears
                                (0, _) => ((i + j + step) % 30) as u8,                               // faint, hidden
                                _ => v.saturating_add(9),
                            };
                            for (a, c) in [i, j, k].into_iter().enumerate() {
                                (lo[a], hi[a]) = (lo[a].min(c as i64), hi[a].max(c as i64));
                            }
                        }
                    }
                }
            }
            let voxels = VoxelBox { lo, hi };
            assert!(!voxels.is_empty(), "step {step} changes voxels");
            let vol = VolumeView { grid, data: Scalars::U8(&data) };
            let change = VolumeChange { voxels, slabs: vec![slab], reach_mm: 0.0 };
            let [td, tc] = [0, 1].map(|i| rs[i].update(&vol, &change));
            assert_eq!(td.rays, tc.rays, "{mode:?} ortho {ortho} {shading:?} step {step}: rays sampled");
            (culled, rays) = (culled + tc.culled, rays + tc.rays);
            let mut fresh = IncrementalRenderer::new(s.clone(), &vol);
            fresh.full(&vol);
            for (r, clipping) in rs.iter().zip(clippings) {
                let (worst, _) = error(r.image(), fresh.image());
                let what = format!("{mode:?} {clipping:?} ortho {ortho} {shading:?} step {step}");
                assert!(worst <= 1e-4, "{what}: incremental vs full {worst}");
            }
        }
        // The slab crosses the blob (sampled) and empty space all around it (not).
        assert!(culled > 0 && rays > 0, "{mode:?} ortho {ortho} {shading:?}: culled {culled}, sampled {rays}");
    }
}

/// The leaves a ray outside the footprint keeps may be values the volume no longer holds
/// (they classify as transparent, as do the new ones). A transfer-function edit that shows
/// such a value, while every block it shows was shown before, must not recomposite them.
#[test]
fn a_transfer_function_edit_after_unsampled_rays_equals_a_full_render() {
    let dims = [32, 28, 24];
    let grid = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), dims).expect("grid");
    // A: 210 and 120 alternating (every block of A holds both; A's corners hold 210).
    // B: 120 everywhere. Elsewhere 0.
    let mut data = vec![0u8; dims.iter().product()];
    for k in 4..=20 {
        for j in 4..=20 {
            for i in 4..=12 {
                data[idx(dims, i, j, k)] = if (i + j + k) % 2 == 0 { 210 } else { 120 };
            }
            for i in 20..=28 {
                data[idx(dims, i, j, k)] = 120;
            }
        }
    }
    let tf = |lo: f32, hi: f32| TransferFunction {
        opacity: vec![[0.0, 0.0], [lo - 1.0, 0.0], [lo, 0.5], [hi, 0.5], [hi + 1.0, 0.0], [255.0, 0.0]],
        ..TransferFunction::default()
    };
    // Cyrus-Beck counts every ray it leaves out.
    let mut s = RenderSettings { clipping: Clipping::CyrusBeck, ..settings(&grid, CompositeMode::Over, 0.7, 40, 34) };
    s.tf = tf(100.0, 254.0);
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    let mut r = IncrementalRenderer::new(s.clone(), &vol);
    r.full(&vol);
    let whole = VolumeChange { voxels: VoxelBox::whole(dims), slabs: Vec::new(), reach_mm: 0.0 };
    r.update(&vol, &whole);
    r.prepare_cache(&vol);
    // Hide 120 (B and half of A): recomposited from the cache, B's leaves still 120.
    s.tf = tf(200.0, 254.0);
    r.reconfigure(&s, &vol).expect("same geometry");
    assert!(r.cache_bytes() > 0, "the edit recomposited from the cache");
    // B drops to 50, hidden before and after: its rays are not sampled.
    let b = VoxelBox { lo: [20, 4, 4], hi: [28, 20, 20] };
    for k in 4..=20 {
        for j in 4..=20 {
            for i in 20..=28 {
                data[idx(dims, i, j, k)] = 50;
            }
        }
    }
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    let t = r.update(&vol, &VolumeChange { voxels: b, slabs: Vec::new(), reach_mm: 0.0 });
    assert!(t.culled > 0 && t.rays == 0, "B's rays are not sampled: {t:?}");
    // Show 110..140 only: every block it shows (A's) was shown, but 120 was hidden.
    s.tf = tf(110.0, 140.0);
    r.reconfigure(&s, &vol).expect("same geometry");
    let mut fresh = IncrementalRenderer::new(s.clone(), &vol);
    fresh.full(&vol);
    let (worst, _) = error(r.image(), fresh.image());
    assert!(worst <= 1e-4, "after the edit: incremental vs full {worst}");
    // And an edit that hides more still recomposites from the cache.
    s.tf = tf(115.0, 125.0);
    r.update(&vol, &VolumeChange { voxels: b, slabs: Vec::new(), reach_mm: 0.0 });
    r.prepare_cache(&vol);
    r.reconfigure(&s, &vol).expect("same geometry");
    assert!(r.cache_bytes() > 0, "a narrower function recomposites");
    let mut fresh = IncrementalRenderer::new(s.clone(), &vol);
    fresh.full(&vol);
    let (worst, _) = error(r.image(), fresh.image());
    assert!(worst <= 1e-4, "after the narrower edit: incremental vs full {worst}");
}
