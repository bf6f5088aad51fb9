//! Geometry with the volume against references that do not use span cells: a cutaway
//! and a highlight against compositing every cached sample with a point-in-box test of
//! the sample's position (both sides of the closed-box rule), polygons against analytic
//! integration of a homogeneous medium with the polygons intersected exactly, exact
//! toggling, and objects kept through view changes and incremental updates.

use geom::{Aabb, Grid, Vec3, VoxelBox};

use super::*;
use crate::cells::highlight;
use crate::geometry::{Geometry, Object};
use crate::phantom::speckle_volume;
use crate::{Projection, TransferFunction};

fn settings(grid: &Grid, sampling: Sampling, cache: CacheKind, w: usize, h: usize) -> RenderSettings {
    RenderSettings {
        camera: Camera::framing(&grid.bounds(), w, h),
        tf: TransferFunction::default(),
        shading: Shading::Value,
        mode: CompositeMode::Over,
        step_voxels: 1.0,
        clipping: Clipping::DBuffer,
        cache,
        sampling,
    }
}

/// Looking straight down -z from z = 100 with an orthographic view: sample k of every ray
/// lies at z = max_z - k exactly (unit spacing and step).
fn down_z(grid: &Grid, w: usize, h: usize) -> Camera {
    let b = grid.bounds();
    let c = (b.min + b.max) * 0.5;
    Camera {
        eye: Vec3::new(c.x, c.y, 100.0),
        target: Vec3::new(c.x, c.y, 0.0),
        up: Vec3::new(0.0, 1.0, 0.0),
        projection: Projection::Orthographic { height_mm: 1.2 * (b.max.y - b.min.y) },
        width: w,
        height: h,
    }
}

fn inside(b: &Aabb, p: Vec3) -> bool {
    (0..3).all(|a| p.get(a) >= b.min.get(a) && p.get(a) <= b.max.get(a))
}

/// Every pixel composited from the renderer's cached samples, each sample first passed
/// through `modify(position, sample)` (None: not composited), in f64.
fn reference(r: &mut IncrementalRenderer, modify: impl Fn(Vec3, Rgba) -> Option<Rgba> + Sync) -> Vec<Rgba> {
    let spans = r.spans.clone();
    let mode = r.settings.mode;
    let table = r.scalar.as_ref().map(|st| st.table.clone());
    let n = spans.width * spans.height;
    let all: Vec<u32> = (0..n as u32).collect();
    let mut out = vec![[0.0f32; 4]; n];
    let cache = r.cache.as_mut().expect("cache");
    cache.par_pixels(spans.width, &all, &mut out, |p, pc| {
        let mut acc = [0f64; 4];
        for k in 0..pc.len() {
            let s = pc.leaf_at(k, |i| table.as_ref().map_or([0.0; 4], |t| t.over_at(i as usize)));
            let pos = spans.rays[p].at(spans.t_enter[p] + k as f64 * spans.step_mm);
            if let Some(s) = modify(pos, s) {
                acc = mode.combine(acc, s.map(f64::from));
            }
        }
        Some(acc.map(|v| v as f32))
    });
    out
}

fn max_diff(a: &[Rgba], b: &[Rgba]) -> f64 {
    a.iter().zip(b).flat_map(|(p, q)| (0..4).map(move |c| (p[c] as f64 - q[c] as f64).abs())).fold(0.0, f64::max)
}

fn cases() -> Vec<(Sampling, CacheKind)> {
    vec![
        (Sampling::Scalar, CacheKind::Hierarchical { arity: 4 }),
        (Sampling::Scalar, CacheKind::Hierarchical { arity: 2 }),
        (Sampling::Scalar, CacheKind::Linear),
        (Sampling::Shaded, CacheKind::Hierarchical { arity: 8 }),
        (Sampling::Shaded, CacheKind::Linear),
    ]
}

/// A cutaway box equals compositing only the samples outside it. The rule: a sample is
/// cut when its point lies in the closed box. Tested with the box's z faces exactly on
/// samples (cut) and 1e-9 mm inside them (kept), and with a perspective view.
#[test]
fn a_cutaway_box_removes_exactly_the_samples_inside_it() {
    let dims = [24, 20, 18];
    let grid = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), dims).expect("grid");
    let data = speckle_volume(dims, 3);
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    for (sampling, cache) in cases() {
        for ortho in [true, false] {
            let mut s = settings(&grid, sampling, cache, 40, 36);
            if ortho {
                s.camera = down_z(&grid, 40, 36);
            }
            let mut r = IncrementalRenderer::new(s, &vol);
            r.full(&vol);
            let plain = r.image().to_vec();
            for shrink in [0.0, 1e-9] {
                let b = Aabb { min: Vec3::new(5.3, 4.7, 6.0 + shrink), max: Vec3::new(17.2, 14.6, 12.0 - shrink) };
                let t = r.set_geometry(Geometry { objects: vec![Object::cutaway_box(b)] }, &vol);
                assert!(t.rays > 0 && r.cell_pixels() > 0);
                let want = reference(&mut r, |pos, s| (!inside(&b, pos)).then_some(s));
                let got = r.image().to_vec();
                let d = max_diff(&got, &want);
                assert!(d <= 2e-5, "{sampling:?} {cache:?} ortho {ortho} shrink {shrink}: off by {d}");
                assert!(max_diff(&got, &plain) > 1e-3, "the cutaway shows");
            }
            // Off again: the volume's own image, bit for bit.
            r.set_geometry(Geometry::default(), &vol);
            assert_eq!(r.image(), &plain[..], "{sampling:?} {cache:?}");
        }
    }
}

/// The two sides of the rule, counted: with the faces on samples the cut includes those
/// samples; 1e-9 mm inside, it does not.
#[test]
fn the_closed_box_rule_counts_samples_on_faces() {
    let dims = [16, 16, 16];
    let grid = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), dims).expect("grid");
    let data = vec![200u8; 16 * 16 * 16];
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    let mut s = settings(&grid, Sampling::Scalar, CacheKind::default(), 20, 20);
    s.camera = down_z(&grid, 20, 20);
    let mut r = IncrementalRenderer::new(s, &vol);
    r.full(&vol);
    let mut cut = Vec::new();
    for shrink in [0.0, 1e-9] {
        let b = Aabb { min: Vec3::new(-1.0, -1.0, 4.0 + shrink), max: Vec3::new(20.0, 20.0, 9.0 - shrink) };
        r.set_geometry(Geometry { objects: vec![Object::cutaway_box(b)] }, &vol);
        let cells = r.cells.as_ref().expect("cells");
        let p = cells.pixels[cells.pixels.len() / 2] as usize;
        let [crate::cells::Cell::Span { lo, hi, .. }] = cells.of(p) else { panic!("{:?}", cells.of(p)) };
        cut.push(hi - lo + 1);
    }
    // z = 4..=9 holds six samples; without the faces, four.
    assert_eq!(cut, [6, 4]);
}

/// A highlight equals compositing with the tint and opacity scale applied to the samples
/// inside the box; overlapping objects: the later one wins.
#[test]
fn a_highlight_modifies_exactly_the_samples_inside_it() {
    let dims = [24, 20, 18];
    let grid = Grid::new(Vec3::new(-3.0, 1.0, 2.0), Vec3::new(1.0, 0.9, 1.1), dims).expect("grid");
    let data = speckle_volume(dims, 5);
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    let (rgb, scale) = ([1.0f32, 0.3, 0.1], 2.5f32);
    let hb = Aabb { min: Vec3::new(0.0, 3.0, 5.0), max: Vec3::new(12.0, 14.0, 15.0) };
    let cb = Aabb { min: Vec3::new(6.0, 6.0, 8.0), max: Vec3::new(30.0, 30.0, 30.0) };
    for (sampling, cache) in cases() {
        let mut r = IncrementalRenderer::new(settings(&grid, sampling, cache, 36, 30), &vol);
        r.full(&vol);
        r.set_geometry(Geometry { objects: vec![Object::highlight_box(hb, rgb, scale)] }, &vol);
        let want = reference(&mut r, |pos, s| Some(if inside(&hb, pos) { highlight(s, rgb, scale) } else { s }));
        let d = max_diff(r.image(), &want);
        assert!(d <= 2e-5, "{sampling:?} {cache:?}: off by {d}");
        // Highlight, then a cutaway over part of it: the cutaway wins where they overlap.
        let both = vec![Object::highlight_box(hb, rgb, scale), Object::cutaway_box(cb)];
        r.set_geometry(Geometry { objects: both }, &vol);
        let want = reference(&mut r, |pos, s| match (inside(&hb, pos), inside(&cb, pos)) {
            (_, true) => None,
            (true, false) => Some(highlight(s, rgb, scale)),
            (false, false) => Some(s),
        });
        let d = max_diff(r.image(), &want);
        assert!(d <= 2e-5, "{sampling:?} {cache:?} overlapping: off by {d}");
    }
}

/// An oriented box and a convex set of half-spaces cut exactly the samples inside them
/// (closed); two objects together cut their union (a concave cut as convex parts).
#[test]
fn oriented_boxes_and_half_spaces_cut_what_they_contain() {
    use crate::geometry::{Effect, HalfSpace, Item, Shape};
    let dims = [24, 20, 18];
    let grid = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), dims).expect("grid");
    let data = speckle_volume(dims, 9);
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    let (c, h) = (Vec3::new(12.0, 9.0, 8.0), [7.0, 4.0, 5.0]);
    let axes =
        [Vec3::new(1.0, 1.0, 0.0).normalized(), Vec3::new(-1.0, 1.0, 0.0).normalized(), Vec3::new(0.0, 0.0, 1.0)];
    let oriented = Object {
        name: "tilted".into(),
        enabled: true,
        item: Item::Polyhedron {
            shape: Shape::OrientedBox { centre_mm: c.to_array(), axes: axes.map(|a| (a * 3.0).to_array()), half_mm: h },
            effect: Effect::Cutaway,
        },
    };
    // A wedge: x + z <= 22 and y >= 8 (normals not unit length).
    let wedge = Object {
        name: "wedge".into(),
        enabled: true,
        item: Item::Polyhedron {
            shape: Shape::Planes {
                planes: vec![
                    HalfSpace { normal: [2.0, 0.0, 2.0], offset_mm: 44.0 },
                    HalfSpace { normal: [0.0, -1.0, 0.0], offset_mm: -8.0 },
                ],
            },
            effect: Effect::Cutaway,
        },
    };
    oriented.validate().expect("valid");
    wedge.validate().expect("valid");
    let in_oriented = |p: Vec3| (0..3).all(|a| (p - c).dot(axes[a]).abs() <= h[a] + 1e-9);
    let in_wedge = |p: Vec3| p.x + p.z <= 22.0 + 1e-9 && p.y >= 8.0 - 1e-9;
    for (sampling, cache) in cases() {
        let mut r = IncrementalRenderer::new(settings(&grid, sampling, cache, 40, 36), &vol);
        r.full(&vol);
        for (objects, inside) in [
            (vec![oriented.clone()], &in_oriented as &(dyn Fn(Vec3) -> bool + Sync)),
            (vec![wedge.clone()], &in_wedge),
            (vec![oriented.clone(), wedge.clone()], &|p| in_oriented(p) || in_wedge(p)),
        ] {
            let n = objects.len();
            r.set_geometry(Geometry { objects }, &vol);
            let want = reference(&mut r, |pos, s| (!inside(pos)).then_some(s));
            let d = max_diff(r.image(), &want);
            assert!(d <= 2e-5, "{sampling:?} {cache:?} {n} objects: off by {d}");
        }
    }
}

/// Straight colour and opacity of a premultiplied sample.
fn over_f64(acc: [f64; 4], s: [f64; 4]) -> [f64; 4] {
    CompositeMode::Over.combine(acc, s)
}

/// Polygons (opaque, translucent, several per ray, in front of, inside and behind the
/// volume, between two samples) against the analytic integral of a homogeneous medium:
/// the medium's sample s over the ray's sample intervals `[t_enter, t_enter + n step)`,
/// each piece of length d between polygons contributing opacity `1 - (1 - a)^(d / step)`;
/// within 1e-3 per channel (the bound; measured below 1e-5).
#[test]
fn polygons_match_the_analytic_integral() {
    let dims = [16, 14, 12];
    let grid = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), dims).expect("grid");
    let data = vec![120u8; dims.iter().product()];
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    let quad = |z: f64, rgba: [f32; 4]| {
        let v = [(-2.0, -2.0), (18.0, -2.0), (18.0, 9.0), (-2.0, 9.0)];
        Object::polygon(v.iter().map(|&(x, y)| Vec3::new(x, y, z)).collect(), rgba)
    };
    let tri = |z: f64, rgba: [f32; 4]| {
        Object::polygon(vec![Vec3::new(3.0, 3.0, z), Vec3::new(14.0, 4.0, z), Vec3::new(6.0, 13.0, z)], rgba)
    };
    // z of each polygon and its colour: in front of the volume (z 20), between samples
    // (z 7.3, 7.6 in the same sample interval; 3.25), on a sample (z 5), behind (z -4).
    let polys = [
        (20.0, [0.2, 0.9, 0.3, 0.3]),
        (7.3, [1.0, 0.0, 0.0, 0.4]),
        (7.6, [0.0, 0.0, 1.0, 0.5]),
        (5.0, [0.1, 0.2, 0.3, 0.2]),
        (3.25, [1.0, 1.0, 0.0, 1.0]),
        (-4.0, [0.5, 0.5, 0.5, 0.7]),
    ];
    for (sampling, cache) in cases() {
        let mut s = settings(&grid, sampling, cache, 24, 20);
        s.camera = down_z(&grid, 24, 20);
        let mut r = IncrementalRenderer::new(s, &vol);
        r.full(&vol);
        let mut all: Vec<Object> = Vec::new();
        for (i, &(z, c)) in polys.iter().enumerate() {
            all.push(if i % 2 == 0 { quad(z, c) } else { tri(z, c) });
        }
        // All six, and one polygon alone: in front, on the first sample (z 11, the
        // volume's top), between samples, behind.
        let c = [0.3, 0.6, 0.9, 0.45];
        let sets = [all, vec![quad(20.0, c)], vec![quad(11.0, c)], vec![tri(6.4, c)], vec![quad(-4.0, c)]];
        for objects in sets {
            r.set_geometry(Geometry { objects: objects.clone() }, &vol);
            // The medium's sample (every sample of the homogeneous volume is the same).
            let spans = r.spans.clone();
            let table = r.scalar.as_ref().map(|st| st.table.clone());
            let probe = [(spans.width * spans.height / 2 + spans.width / 2) as u32];
            let mut scratch = vec![[0.0f32; 4]; spans.width * spans.height];
            r.cache.as_mut().expect("cache").par_pixels(spans.width, &probe, &mut scratch, |_, pc| {
                Some(pc.leaf_at(3, |i| table.as_ref().map_or([0.0; 4], |t| t.over_at(i as usize))))
            });
            let s = scratch[probe[0] as usize].map(f64::from);
            assert!(s[3] > 0.01 && s[3] < 0.9, "a translucent medium: {s:?}");
            let piece = |d: f64| -> [f64; 4] {
                if d <= 0.0 {
                    return [0.0; 4];
                }
                let a = 1.0 - (1.0 - s[3]).powf(d / spans.step_mm);
                [s[0] / s[3] * a, s[1] / s[3] * a, s[2] / s[3] * a, a]
            };
            let mut worst = 0f64;
            let mut covered = 0;
            for p in 0..spans.width * spans.height {
                let ray = spans.rays[p];
                let n = spans.count[p] as f64;
                let (t0, t1) = (spans.t_enter[p], spans.t_enter[p] + n * spans.step_mm);
                // Polygons this ray meets, exactly: plane z = c at t = (oz - c) / -dz.
                let mut hits: Vec<(f64, [f64; 4])> = Vec::new();
                for o in objects.iter() {
                    let crate::geometry::Item::Polygon { vertices_mm, rgba } = &o.item else { continue };
                    let z = vertices_mm[0][2];
                    let t = (z - ray.origin.z) / ray.dir.z;
                    let hit = ray.at(t);
                    let v: Vec<(f64, f64)> = vertices_mm.iter().map(|q| (q[0], q[1])).collect();
                    let inside = (0..v.len()).all(|i| {
                        let (a, b) = (v[i], v[(i + 1) % v.len()]);
                        (b.0 - a.0) * (hit.y - a.1) - (b.1 - a.1) * (hit.x - a.0) > 0.0
                    });
                    if inside && t >= 0.0 {
                        let a = rgba[3] as f64;
                        hits.push((t, [rgba[0] as f64 * a, rgba[1] as f64 * a, rgba[2] as f64 * a, a]));
                    }
                }
                hits.sort_by(|a, b| a.0.total_cmp(&b.0));
                let mut acc = [0f64; 4];
                let mut t = t0;
                for &(th, c) in &hits {
                    let th_c = th.clamp(t0, t1);
                    if n > 0.0 && th_c > t {
                        acc = over_f64(acc, piece(th_c - t));
                        t = th_c;
                    }
                    acc = over_f64(acc, c);
                }
                if n > 0.0 {
                    acc = over_f64(acc, piece(t1 - t));
                }
                covered += usize::from(!hits.is_empty());
                let got = r.image()[p];
                for c in 0..4 {
                    worst = worst.max((got[c] as f64 - acc[c]).abs());
                }
            }
            assert!(covered > 50, "{covered}");
            assert!(worst <= 1e-3, "{sampling:?} {cache:?} {} polygons: off by {worst}", objects.len());
            eprintln!("{sampling:?} {cache:?} {} polygons: vs analytic max {worst:e}", objects.len());
        }
    }
}

/// Objects survive a view change and an incremental update: equal to a new renderer's
/// full render with them (cell pixels bit for bit, the rest within incremental == full's
/// bound); toggling returns the image before exactly.
#[test]
fn objects_survive_view_changes_and_updates() {
    let dims = [28, 24, 20];
    let grid = Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), dims).expect("grid");
    let before = speckle_volume(dims, 11);
    let mut after = before.clone();
    let changed = VoxelBox { lo: [4, 5, 3], hi: [20, 15, 14] };
    for k in changed.lo[2]..=changed.hi[2] {
        for j in changed.lo[1]..=changed.hi[1] {
            for i in changed.lo[0]..=changed.hi[0] {
                let idx = (k as usize * dims[1] + j as usize) * dims[0] + i as usize;
                after[idx] = after[idx].wrapping_mul(7).wrapping_add(31);
            }
        }
    }
    let geometry = Geometry {
        objects: vec![
            Object::cutaway_box(Aabb { min: Vec3::new(-5.0, -5.0, 10.0), max: Vec3::new(14.0, 30.0, 30.0) }),
            Object::highlight_box(
                Aabb { min: Vec3::new(8.0, 2.0, 2.0), max: Vec3::new(20.0, 12.0, 9.0) },
                [0.2, 1.0, 0.4],
                0.5,
            ),
            Object::polygon(
                vec![Vec3::new(0.0, 0.0, 7.5), Vec3::new(27.0, 0.0, 7.5), Vec3::new(27.0, 23.0, 7.5)],
                [1.0, 0.8, 0.0, 0.35],
            ),
        ],
    };
    for (sampling, cache) in cases() {
        let s = settings(&grid, sampling, cache, 40, 32);
        let (v0, v1) =
            (VolumeView { grid, data: Scalars::U8(&before) }, VolumeView { grid, data: Scalars::U8(&after) });
        let mut r = IncrementalRenderer::new(s.clone(), &v0);
        r.full(&v0);
        r.set_geometry(geometry.clone(), &v0);
        r.update(&v1, &VolumeChange { voxels: changed, slabs: Vec::new(), reach_mm: 0.0 });
        let mut fresh = IncrementalRenderer::new(s.clone(), &v1);
        fresh.full(&v1);
        fresh.set_geometry(geometry.clone(), &v1);
        let cells: Vec<u32> = fresh.cells.as_ref().expect("cells").pixels.clone();
        for &p in &cells {
            assert_eq!(r.image()[p as usize], fresh.image()[p as usize], "{sampling:?} {cache:?} pixel {p}");
        }
        let d = max_diff(r.image(), fresh.image());
        assert!(d <= 1e-5, "{sampling:?} {cache:?}: update off by {d}");
        // A view change (an orbit) keeps the objects.
        let mut moved = s.clone();
        moved.camera.eye = moved.camera.eye + Vec3::new(15.0, -8.0, 6.0);
        // No preview while objects are drawn: a direct cast would show what was cut away.
        assert!(r.preview(&moved, &v1).is_none());
        match r.reconfigure(&moved, &v1) {
            Some(_) => {
                let mut other = IncrementalRenderer::new(moved.clone(), &v1);
                other.full(&v1);
                other.set_geometry(geometry.clone(), &v1);
                let d = max_diff(r.image(), other.image());
                assert!(d <= 1e-6, "{sampling:?} {cache:?}: view change off by {d}");
                assert!(r.cell_pixels() > 0);
            }
            None => assert_eq!(sampling, Sampling::Shaded, "the scalar path takes any view change"),
        }
        // Toggle every object off and on again.
        let with = r.image().to_vec();
        let mut none = geometry.clone();
        none.objects.iter_mut().for_each(|o| o.enabled = false);
        r.set_geometry(none, &v1);
        let plain = r.image().to_vec();
        r.set_geometry(geometry.clone(), &v1);
        assert_eq!(r.image(), &with[..], "{sampling:?} {cache:?}: on again");
        r.set_geometry(Geometry::default(), &v1);
        assert_eq!(r.image(), &plain[..]);
        // An update without objects, then the objects again: as a new renderer's.
        r.update(&v0, &VolumeChange { voxels: changed, slabs: Vec::new(), reach_mm: 0.0 });
        r.set_geometry(geometry.clone(), &v0);
        let mut again = IncrementalRenderer::new(r.settings().clone(), &v0);
        again.full(&v0);
        again.set_geometry(geometry.clone(), &v0);
        let d = max_diff(r.image(), again.image());
        assert!(d <= 1e-5, "{sampling:?} {cache:?}: objects after an update without them off by {d}");
    }
}
