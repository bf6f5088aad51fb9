//! (c) D-buffer intervals == Cyrus-Beck intervals; (d) a known-answer image.

use geom::{Aabb, Quad, Slab, Vec3};

use crate::clip::{merge, ConvexRegion, DBuffer, ResampleRegion};
use crate::*;

struct Lcg(u64);
impl Lcg {
    fn f(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.f()
    }
    fn vec(&mut self, a: f64, b: f64) -> Vec3 {
        Vec3::new(self.range(a, b), self.range(a, b), self.range(a, b))
    }
}

fn quad(c: Vec3, u: Vec3, v: Vec3) -> Quad {
    Quad { corners: [c - u - v, c + u - v, c + u + v, c - u + v] }
}

/// Length of the symmetric difference of two interval sets.
fn sym_diff(a: &[(f64, f64)], b: &[(f64, f64)]) -> f64 {
    let mut ev: Vec<f64> = a.iter().chain(b).flat_map(|&(x, y)| [x, y]).collect();
    ev.sort_by(f64::total_cmp);
    let inside = |set: &[(f64, f64)], t: f64| set.iter().any(|&(x, y)| t >= x && t <= y);
    ev.windows(2)
        .map(|w| if inside(a, (w[0] + w[1]) * 0.5) != inside(b, (w[0] + w[1]) * 0.5) { w[1] - w[0] } else { 0.0 })
        .sum()
}

fn compare(region: &ConvexRegion, cam: &Camera, bounds: &Aabb, voxel_mm: f64) -> (usize, f64) {
    compare_pieces(&ResampleRegion { pieces: vec![region.clone()] }, cam, bounds, voxel_mm)
}

/// Worst symmetric difference (voxels) between the D-buffer's and Cyrus-Beck's intervals
/// over every pixel of `cam`, for a region of one or two convex pieces.
fn compare_pieces(region: &ResampleRegion, cam: &Camera, bounds: &Aabb, voxel_mm: f64) -> (usize, f64) {
    let spans = spans::RaySpans::new(cam, bounds, 1.0);
    let mut dbs = [DBuffer::new(cam.width, cam.height), DBuffer::new(cam.width, cam.height)];
    for (db, piece) in dbs.iter_mut().zip(&region.pieces) {
        db.scan(piece, cam, &spans);
    }
    let mut worst = 0f64;
    for p in 0..cam.width * cam.height {
        let cb: Vec<(f64, f64)> =
            region.cyrus_beck(&spans.rays[p], Some(cam)).into_iter().filter(|(a, b)| a <= b).collect();
        let d: Vec<(f64, f64)> =
            merge([dbs[0].intervals(p)[0], dbs[1].intervals(p)[0]]).into_iter().filter(|(a, b)| a <= b).collect();
        let sd = sym_diff(&cb, &d) / voxel_mm;
        if sd > 1e-4 && std::env::var("DBG").is_ok() {
            eprintln!("pixel {} {}: cb {cb:?} db {d:?} n={}", p % cam.width, p / cam.width, dbs[0].count(p));
        }
        worst = worst.max(sd);
    }
    (cam.width * cam.height, worst)
}

#[test]
fn dbuffer_equals_cyrus_beck_on_random_slabs() {
    let mut rng = Lcg(99);
    let bounds = Aabb { min: Vec3::ZERO, max: Vec3::new(64.0, 64.0, 64.0) };
    let mut rays = 0usize;
    let mut worst = 0f64;
    for case in 0..24 {
        let c = rng.vec(10.0, 54.0);
        let u = rng.vec(-15.0, 15.0);
        let v = u.cross(rng.vec(-1.0, 1.0)).normalized() * rng.range(5.0, 20.0);
        let prev = quad(c, u, v);
        let curr = match case % 4 {
            // Parallel, coincident, crossing, oblique.
            0 => Quad { corners: prev.corners.map(|p| p + u.cross(v).normalized() * rng.range(0.5, 6.0)) },
            1 => prev,
            2 => quad(c, u, v.cross(u).normalized() * v.length()),
            _ => quad(c + rng.vec(-4.0, 4.0), u + rng.vec(-3.0, 3.0), v + rng.vec(-3.0, 3.0)),
        };
        let slab = Slab { prev, curr };
        let cut = Aabb { min: rng.vec(0.0, 20.0), max: rng.vec(44.0, 64.0) };
        let region = ResampleRegion::around_slab(&slab, rng.range(0.0, 3.0), &cut);
        if case % 4 == 2 {
            assert_eq!(region.pieces.len(), 2, "crossing slices split into two convex pieces");
        }
        let mut cam = Camera::framing(&bounds, 97, 83);
        cam.eye = Vec3::new(32.0, 32.0, 32.0) + rng.vec(-1.0, 1.0).normalized() * rng.range(90.0, 200.0);
        if case % 3 == 0 {
            cam.projection = Projection::Orthographic { height_mm: 110.0 };
        }
        let (n, w) = compare_pieces(&region, &cam, &bounds, 1.0);
        rays += n;
        worst = worst.max(w);
        assert!(w <= 1e-4, "case {case}: symmetric difference {w} voxel");
    }
    assert!(rays >= 100_000, "{rays}");
    eprintln!("D-buffer vs Cyrus-Beck over {rays} rays: worst {worst:e} voxel");
}

/// The D-buffer scanned in bands of rows (in parallel) is the one-band buffer: the same
/// counts and distances (bit for bit, in face order) at every pixel and the same touched
/// pixels, for random slabs (crossing ones too) on an image whose rows do not split evenly.
#[test]
fn dbuffer_in_bands_equals_one_band() {
    let mut rng = Lcg(4242);
    let bounds = Aabb { min: Vec3::ZERO, max: Vec3::new(64.0, 64.0, 64.0) };
    for case in 0..8 {
        let c = rng.vec(10.0, 54.0);
        let u = rng.vec(-15.0, 15.0);
        let v = u.cross(rng.vec(-1.0, 1.0)).normalized() * rng.range(5.0, 20.0);
        let prev = quad(c, u, v);
        let curr = if case % 2 == 0 {
            Quad { corners: prev.corners.map(|p| p + u.cross(v).normalized() * rng.range(0.5, 6.0)) }
        } else {
            quad(c, u, v.cross(u).normalized() * v.length())
        };
        let region = ResampleRegion::around_slab(&Slab { prev, curr }, rng.range(0.0, 3.0), &bounds);
        let mut cam = Camera::framing(&bounds, 301, 263);
        cam.eye = Vec3::new(32.0, 32.0, 32.0) + rng.vec(-1.0, 1.0).normalized() * rng.range(90.0, 200.0);
        if case % 3 == 0 {
            cam.projection = Projection::Orthographic { height_mm: 110.0 };
        }
        let spans = spans::RaySpans::new(&cam, &bounds, 1.0);
        for piece in &region.pieces {
            let mut one = DBuffer::new(cam.width, cam.height);
            one.scan_in_bands(piece, &cam, &spans, 1, None);
            assert!(!one.touched().is_empty(), "case {case}: the slab is in view");
            let mut sorted_one = one.touched().to_vec();
            sorted_one.sort_unstable();
            for bands in [2, 3, 7, 400] {
                let mut db = DBuffer::new(cam.width, cam.height);
                db.scan_in_bands(piece, &cam, &spans, bands, None);
                let mut sorted = db.touched().to_vec();
                sorted.sort_unstable();
                assert_eq!(sorted, sorted_one, "case {case}, {bands} bands: touched pixels");
                for p in 0..cam.width * cam.height {
                    assert_eq!(db.count(p), one.count(p), "case {case}, {bands} bands, pixel {p}");
                    let k = one.count(p).min(4);
                    let (a, b) = (db.distances(p), one.distances(p));
                    assert_eq!(
                        a[..k].iter().map(|t| t.to_bits()).collect::<Vec<_>>(),
                        b[..k].iter().map(|t| t.to_bits()).collect::<Vec<_>>()
                    );
                }
            }
            // Limited to row spans (some rows empty, spans cut at either end, one past
            // the width): the same entries inside them, none outside.
            let rows: Vec<(u32, u32)> = (0..cam.height)
                .map(|y| match y % 5 {
                    0 => (0, 0),
                    1 => (0, cam.width as u32),
                    2 => (40, 41),
                    _ => (rng.range(0.0, 150.0) as u32, rng.range(100.0, 320.0) as u32),
                })
                .collect();
            for bands in [1, 3] {
                let mut db = DBuffer::new(cam.width, cam.height);
                db.scan_in_bands(piece, &cam, &spans, bands, Some(&rows));
                let inside = |p: usize| {
                    let (x, y) = (p % cam.width, p / cam.width);
                    (rows[y].0 as usize..rows[y].1 as usize).contains(&x)
                };
                let mut sorted = db.touched().to_vec();
                sorted.sort_unstable();
                let expect: Vec<u32> = sorted_one.iter().copied().filter(|&p| inside(p as usize)).collect();
                assert_eq!(sorted, expect, "case {case}, {bands} bands, within rows: touched pixels");
                for p in 0..cam.width * cam.height {
                    let k = if inside(p) { one.count(p) } else { 0 };
                    assert_eq!(db.count(p), k, "case {case}, within rows, pixel {p}");
                    let k = k.min(4);
                    let (a, b) = (db.distances(p), one.distances(p));
                    assert_eq!(
                        a[..k].iter().map(|t| t.to_bits()).collect::<Vec<_>>(),
                        b[..k].iter().map(|t| t.to_bits()).collect::<Vec<_>>()
                    );
                }
            }
        }
    }
}

#[test]
fn dbuffer_equals_cyrus_beck_through_vertices_and_edges() {
    // Odd image sizes: the centre pixel's ray passes through the camera target exactly, so
    // aiming at a vertex or an edge midpoint makes rays through them (and grazing them).
    let bounds = Aabb { min: Vec3::ZERO, max: Vec3::new(64.0, 64.0, 64.0) };
    let prev = quad(Vec3::new(32.0, 32.0, 30.0), Vec3::new(12.0, 0.0, 0.0), Vec3::new(0.0, 9.0, 0.0));
    let curr = quad(Vec3::new(32.0, 32.0, 36.0), Vec3::new(12.0, 0.0, 1.0), Vec3::new(0.0, 9.0, 0.0));
    let region = ConvexRegion::around_slab(&Slab { prev, curr }, 0.0, &bounds);
    let faces = region.faces();
    let mut targets: Vec<Vec3> = faces.iter().flat_map(|(_, p)| p.clone()).collect();
    for (_, p) in &faces {
        for i in 0..p.len() {
            targets.push((p[i] + p[(i + 1) % p.len()]) * 0.5);
        }
    }
    let mut rng = Lcg(5);
    for (i, t) in targets.iter().enumerate() {
        let mut cam = Camera::framing(&bounds, 33, 31);
        cam.target = *t;
        cam.eye = *t + rng.vec(-1.0, 1.0).normalized() * 150.0;
        if i % 2 == 0 {
            // Axis-aligned views make edges project onto pixel rows and columns.
            cam.eye = *t + Vec3::new(0.0, 0.0, 150.0);
            cam.up = Vec3::new(0.0, 1.0, 0.0);
        }
        let (_, w) = compare(&region, &cam, &bounds, 1.0);
        assert!(w <= 1e-4, "target {i} {t:?}: {w} voxel");
    }
}

fn homogeneous(dims: [usize; 3], value: u8) -> Vec<u8> {
    vec![value; dims[0] * dims[1] * dims[2]]
}

/// (d) A homogeneous block seen orthographically along z: N samples of opacity a' give
/// alpha = 1 - (1 - a)^(N step / unit), colour = c * alpha; additive = N c a'; MIP = c a
/// on the scalar path (the largest scalar classified once, opacity uncorrected) and c a'
/// on the shaded path (the largest classified sample).
#[test]
fn homogeneous_block_known_answer() {
    let dims = [8, 8, 21];
    let data = homogeneous(dims, 100);
    let vol = VolumeView { grid: grid(Vec3::ZERO, Vec3::new(1.0, 1.0, 0.5), dims), data: Scalars::U8(&data) };
    let (a, c) = (0.2f32, [0.8f32, 0.4, 0.2]);
    let tf = TransferFunction {
        opacity: vec![[0.0, a], [255.0, a]],
        color: vec![[0.0, c[0], c[1], c[2]], [255.0, c[0], c[1], c[2]]],
        opacity_unit_mm: Some(1.0),
    };
    let camera = Camera {
        eye: Vec3::new(3.5, 3.5, 50.0),
        target: Vec3::new(3.5, 3.5, 0.0),
        up: Vec3::new(0.0, 1.0, 0.0),
        projection: Projection::Orthographic { height_mm: 4.0 },
        width: 4,
        height: 4,
    };
    let step_voxels = 0.5; // of the smallest spacing (0.5 mm): 0.25 mm
    let step_mm = 0.25;
    let depth_mm = 10.0; // z from 0 to 10
    let n = (depth_mm / step_mm) as i32 + 1;
    let a1 = 1.0 - (1.0 - a as f64).powf(step_mm / 1.0);
    for (mode, sampling) in [CompositeMode::Over, CompositeMode::Mip, CompositeMode::Additive]
        .into_iter()
        .flat_map(|m| Sampling::ALL.map(|s| (m, s)))
    {
        let settings = RenderSettings {
            camera,
            tf: tf.clone(),
            shading: Shading::Value,
            mode,
            step_voxels,
            clipping: Clipping::DBuffer,
            cache: CacheKind::Hierarchical { arity: 4 },
            sampling,
        };
        let img = render_direct(&settings, &vol);
        let alpha = match mode {
            CompositeMode::Over => 1.0 - (1.0 - a as f64).powf(n as f64 * step_mm),
            CompositeMode::Mip if sampling == Sampling::Scalar => a as f64,
            CompositeMode::Mip => a1,
            CompositeMode::Additive => n as f64 * a1,
        };
        for px in &img {
            assert!((px[3] as f64 - alpha).abs() < 1e-5, "{mode:?} {sampling:?}: {} vs {alpha}", px[3]);
            for ch in 0..3 {
                assert!((px[ch] as f64 - c[ch] as f64 * alpha).abs() < 1e-5, "{mode:?} ch {ch}");
            }
        }
        let mut r = IncrementalRenderer::new(settings, &vol);
        r.full(&vol);
        for (p, q) in r.image().iter().zip(&img) {
            assert!((0..4).all(|ch| (p[ch] - q[ch]).abs() < 1e-6));
        }
    }
}

/// A view change without re-shading gives, bit for bit, the image of a new renderer, and
/// incremental updates after it still equal a full render; changes that need re-shading
/// are refused.
#[test]
fn reconfigure_equals_a_new_renderer() {
    let dims = [24, 20, 16];
    let mut data: Vec<u8> = (0..dims[0] * dims[1] * dims[2]).map(|i| ((i * 37) % 251) as u8).collect();
    fn vol(dims: [usize; 3], d: &[u8]) -> VolumeView<'_> {
        VolumeView { grid: grid(Vec3::new(-3.0, 1.0, 2.0), Vec3::new(1.0, 1.0, 0.8), dims), data: Scalars::U8(d) }
    }
    let v = vol(dims, &data);
    let base = RenderSettings {
        camera: Camera::framing(&v.grid.bounds(), 40, 30),
        tf: TransferFunction::default(),
        shading: Shading::Value,
        mode: CompositeMode::Over,
        step_voxels: 1.0,
        clipping: Clipping::DBuffer,
        cache: CacheKind::Hierarchical { arity: 4 },
        sampling: Sampling::Shaded,
    };
    let mut r = IncrementalRenderer::new(base.clone(), &v);
    let progress = std::sync::Arc::new(Progress::default());
    r.set_progress(progress.clone());
    assert_eq!(progress.fraction(), None, "nothing yet");
    r.full(&v);
    // Every pixel whose ray crosses the volume was sampled and composited.
    let rays = r.spans().count.iter().filter(|&&c| c > 0).count();
    assert!(rays > 0);
    assert_eq!(progress.total.load(std::sync::atomic::Ordering::Relaxed), 2 * rays);
    assert_eq!(progress.fraction(), Some(1.0));
    let mut orbited = base.camera;
    orbited.eye = orbited.target + (orbited.eye - orbited.target).cross(Vec3::new(0.0, 0.0, 1.0));
    let mut bigger = orbited;
    bigger.width = 64;
    bigger.height = 16;
    let changes = [
        RenderSettings { camera: orbited, ..base.clone() },
        RenderSettings { mode: CompositeMode::Mip, ..base.clone() },
        RenderSettings { camera: bigger, cache: CacheKind::Linear, clipping: Clipping::CyrusBeck, ..base.clone() },
    ];
    for s in &changes {
        assert!(r.reconfigure(s, &v).is_some(), "{s:?}");
        assert_eq!(progress.fraction(), Some(1.0), "a reconfiguration reports its rays too");
        let mut fresh = IncrementalRenderer::new(s.clone(), &v);
        fresh.full(&v);
        assert_eq!(r.image(), fresh.image());
        assert_eq!(r.settings(), s);
    }
    // An update after the reconfiguration equals a full render of the changed volume.
    for i in 0..dims[0] * dims[1] * 4 {
        data[i] = 255;
    }
    let v2 = vol(dims, &data);
    let layer = |z: f64| Quad {
        corners: [Vec3::new(-3.0, 1.0, z), Vec3::new(20.0, 1.0, z), Vec3::new(20.0, 20.0, z), Vec3::new(-3.0, 20.0, z)],
    };
    let change = VolumeChange {
        voxels: geom::VoxelBox { lo: [0, 0, 0], hi: [dims[0] as i64 - 1, dims[1] as i64 - 1, 3] },
        slabs: vec![Slab { prev: layer(2.0), curr: layer(2.0 + 3.0 * 0.8) }],
        reach_mm: 0.0,
    };
    r.update(&v2, &change);
    let mut fresh = IncrementalRenderer::new(r.settings().clone(), &v2);
    fresh.full(&v2);
    let worst = r
        .image()
        .iter()
        .zip(fresh.image())
        .flat_map(|(p, q)| (0..4).map(move |c| (p[c] - q[c]).abs()))
        .fold(0f32, f32::max);
    assert!(worst < 1e-6, "update after reconfigure differs by {worst}");
    // Re-shading changes are refused and leave the renderer as it was.
    let before = r.image().to_vec();
    let mut tf = base.tf.clone();
    tf.opacity[1][1] = 0.5;
    let phong = RenderSettings { shading: Shading::Phong(crate::Material::default()), ..base.clone() };
    for s in [RenderSettings { tf, ..base.clone() }, RenderSettings { step_voxels: 0.5, ..base.clone() }, phong.clone()]
    {
        assert!(r.reconfigure(&s, &v2).is_none());
    }
    assert_eq!(r.image(), &before[..]);
    // Phong: a zoom keeps the headlight (kept shading), an orbit moves it (refused).
    let mut p = IncrementalRenderer::new(phong.clone(), &v2);
    p.full(&v2);
    let mut zoomed = phong.camera;
    zoomed.eye = zoomed.target + (zoomed.eye - zoomed.target) * 0.5;
    assert!(p.reconfigure(&RenderSettings { camera: zoomed, ..phong.clone() }, &v2).is_some());
    assert!(p.reconfigure(&RenderSettings { camera: orbited, ..phong }, &v2).is_none());
}

fn grid(origin_mm: Vec3, spacing_mm: Vec3, dims: [usize; 3]) -> geom::Grid {
    geom::Grid::new(origin_mm, spacing_mm, dims).expect("test grid")
}
