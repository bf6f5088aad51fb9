//! The reslicer against the voxels, an f64 reference and itself (incremental == full).
use super::*;
use crate::volume::{Scalars, VolumeView};
use geom::VoxelBox;

fn volume() -> (Grid, Vec<u8>) {
    let grid = Grid::new(Vec3::new(-3.0, 10.0, 2.0), Vec3::new(0.5, 1.0, 2.0), [6, 5, 4]).expect("grid");
    let data = (0..6 * 5 * 4).map(|i| (i * 7 % 251) as u8).collect();
    (grid, data)
}

/// Planes of the grid's axes through voxel centres are the voxel rows exactly, nearest
/// and trilinear alike.
#[test]
fn grid_planes_through_voxel_centres_are_the_voxels() {
    let (grid, data) = volume();
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    let d = grid.dims;
    let voxel = |x: usize, y: usize, z: usize| data[(z * d[1] + y) * d[0] + x] as f32;
    for interp in [Interpolation::Nearest, Interpolation::Linear] {
        for z in 0..d[2] {
            let at = grid.origin_mm.z + z as f64 * grid.spacing_mm.z;
            let s = reslice(&vol, None, &Plane::of_grid(&grid, Orientation::Axial, at), interp, None);
            assert_eq!((s.width, s.height, s.reached_count()), (d[0], d[1], d[0] * d[1]));
            for y in 0..d[1] {
                for x in 0..d[0] {
                    assert_eq!(s.values[y * d[0] + x], voxel(x, y, z), "{interp:?} axial z {z} ({x}, {y})");
                }
            }
        }
        let at = grid.origin_mm.x + 3.0 * grid.spacing_mm.x;
        let s = reslice(&vol, None, &Plane::of_grid(&grid, Orientation::Sagittal, at), interp, None);
        for z in 0..d[2] {
            for y in 0..d[1] {
                assert_eq!(s.values[z * d[1] + y], voxel(3, y, z), "{interp:?} sagittal");
            }
        }
        let at = grid.origin_mm.y + 4.0 * grid.spacing_mm.y;
        let s = reslice(&vol, None, &Plane::of_grid(&grid, Orientation::Coronal, at), interp, None);
        for z in 0..d[2] {
            for x in 0..d[0] {
                assert_eq!(s.values[z * d[0] + x], voxel(x, 4, z), "{interp:?} coronal");
            }
        }
    }
}

/// Checks `s` (a trilinear reslice of `data` on `plane`) against an f64 trilinear
/// reference: reached exactly where the sample's position is inside the grid, within
/// 1e-3 of full scale there; returns the pixels compared.
fn check_against_reference(grid: &Grid, data: &[u8], plane: &Plane, s: &Slice) -> usize {
    let d = grid.dims;
    let mut compared = 0;
    for j in 0..plane.height {
        for i in 0..plane.width {
            let p = plane.point(i, j);
            let q = [0, 1, 2].map(|a| (p.get(a) - grid.origin_mm.get(a)) / grid.spacing_mm.get(a));
            let inside = q.iter().zip(d).all(|(&c, n)| c >= -1e-9 && c <= (n - 1) as f64 + 1e-9);
            let o = j * plane.width + i;
            assert_eq!(s.reached[o], inside, "pixel ({i}, {j}) at {q:?}");
            if !inside {
                assert_eq!(s.values[o], 0.0);
                continue;
            }
            let q = [0, 1, 2].map(|a| q[a].clamp(0.0, (d[a] - 1) as f64));
            let b = [0, 1, 2].map(|a| (q[a].floor() as usize).min(d[a] - 2));
            let mut r = 0.0f64;
            for k in 0..8usize {
                let c = [b[0] + (k & 1), b[1] + (k >> 1 & 1), b[2] + (k >> 2 & 1)];
                let w: f64 = (0..3).map(|a| (1.0 - (q[a] - c[a] as f64).abs()).max(0.0)).product();
                r += w * data[(c[2] * d[1] + c[1]) * d[0] + c[0]] as f64;
            }
            assert!((s.values[o] as f64 - r).abs() <= 1e-3 * 255.0, "({i}, {j}): {} vs {r}", s.values[o]);
            compared += 1;
        }
    }
    compared
}

/// The grid's own planes between voxel centres, at another pixel spacing and reaching past
/// the grid (the per-axis path), against the f64 reference.
#[test]
fn grid_planes_between_voxels_match_the_f64_reference() {
    let (grid, data) = volume();
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    for o in Orientation::ALL {
        for at in [0.37, 1.9, 5.55] {
            let (fixed, ..) = o.axes();
            let p = Plane::of_grid(&grid, o, grid.origin_mm.get(fixed) + at);
            let plane = Plane { spacing_mm: [0.23, 0.31], width: 40, height: 33, ..p };
            let s = reslice(&vol, None, &plane, Interpolation::Linear, None);
            let compared = check_against_reference(&grid, &data, &plane, &s);
            let inside = at <= (grid.dims[fixed] - 1) as f64 * grid.spacing_mm.get(fixed);
            assert_eq!(compared > 0, inside, "{o:?} at {at}: {compared} pixels inside");
        }
    }
}

/// An oblique plane against an f64 trilinear reference computed here; pixels outside
/// the grid and voxels marked unreached read as unreached, not 0; a slab's MIP is at
/// least its centre sample.
#[test]
fn an_oblique_plane_matches_the_f64_reference() {
    let (grid, data) = volume();
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    let u = Vec3::new(1.0, 1.0, 0.0).normalized();
    let v = Vec3::new(-1.0, 1.0, 1.0).normalized();
    let v = (v - u * v.dot(u)).normalized();
    let centre = grid.origin_mm + Vec3::new(1.3, 2.2, 3.1);
    let plane = Plane { centre_mm: centre, u, v, spacing_mm: [0.3, 0.4], width: 31, height: 23 };
    assert!(plane.validate().is_ok());
    let s = reslice(&vol, None, &plane, Interpolation::Linear, None);
    let compared = check_against_reference(&grid, &data, &plane, &s);
    assert!(compared > 50, "{compared} pixels inside");
    // Unreached voxels are not value 0: a mask of none reached leaves nothing reached.
    let none = vec![0u16; data.len()];
    assert_eq!(reslice(&vol, Some(&none), &plane, Interpolation::Nearest, None).reached_count(), 0);
    let slab = Slab { thickness_mm: 3.0, mode: SlabMode::Mip };
    let thick = reslice(&vol, None, &plane, Interpolation::Linear, Some(slab));
    for o in 0..s.values.len() {
        if s.reached[o] {
            assert!(thick.values[o] >= s.values[o] - 1e-3, "MIP below its centre sample");
        }
    }
    let w = s.windowed(100.0, 50.0);
    assert!(w.iter().zip(&s.reached).all(|(g, &r)| g.is_some() == r));
}

/// After every change of a box of voxels (values and reach), the live slice equals a full
/// reslice bit for bit: axis planes, an oblique plane and a slab, nearest and trilinear,
/// with boxes at the grid's corners and faces and single voxels.
#[test]
fn incremental_equals_full_after_every_change() {
    let grid = Grid::new(Vec3::new(-3.0, 10.0, 2.0), Vec3::new(0.5, 1.0, 2.0), [13, 11, 9]).expect("grid");
    let n = grid.voxel_count();
    let mut data = vec![0u8; n];
    let mut hits = vec![0u16; n];
    let d = grid.dims;
    let u = Vec3::new(1.0, 1.0, 0.0).normalized();
    let v = (Vec3::new(-1.0, 1.0, 1.0) - u * Vec3::new(-1.0, 1.0, 1.0).dot(u)).normalized();
    let oblique = Plane {
        centre_mm: grid.origin_mm + Vec3::new(3.1, 5.2, 8.3),
        u,
        v,
        spacing_mm: [0.3, 0.45],
        width: 40,
        height: 37,
    };
    let mut planes: Vec<(Plane, Option<Slab>)> =
        Orientation::ALL.iter().map(|&o| (Plane::of_grid_at(&grid, o, None), None)).collect();
    // The grid's planes between voxels too: a full reslice blends over their normal once,
    // an update per row; both must give the same bits.
    for o in Orientation::ALL {
        let (fixed, ..) = o.axes();
        let at = grid.origin_mm.get(fixed) + 2.37 * grid.spacing_mm.get(fixed);
        planes.push((Plane::of_grid(&grid, o, at), None));
    }
    planes.push((oblique, None));
    planes.push((oblique, Some(Slab { thickness_mm: 2.5, mode: SlabMode::Mean })));
    planes.push((
        Plane::of_grid_at(&grid, Orientation::Coronal, Some(13.3)),
        Some(Slab { thickness_mm: 3.0, mode: SlabMode::Mip }),
    ));
    let mut live: Vec<LiveSlice> = Vec::new();
    for interp in Interpolation::ALL {
        for (p, slab) in &planes {
            let vol = VolumeView { grid, data: Scalars::U8(&data) };
            live.push(LiveSlice::new(&vol, Some(&hits), *p, interp, *slab));
        }
    }
    let mut seed = 7u64;
    let mut rand = |m: i64| {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((seed >> 33) as i64).rem_euclid(m)
    };
    let (mut resampled, mut whole) = (0usize, 0usize);
    for step in 0..60 {
        let lo = [0, 1, 2].map(|a| if step % 7 == 0 { 0 } else { rand(d[a] as i64) });
        let hi = [0, 1, 2].map(|a| (lo[a] + if step % 5 == 0 { 0 } else { rand(4) }).min(d[a] as i64 - 1));
        let changed = VoxelBox { lo, hi };
        for z in lo[2]..=hi[2] {
            for y in lo[1]..=hi[1] {
                for x in lo[0]..=hi[0] {
                    let i = grid.index(x as usize, y as usize, z as usize);
                    data[i] = rand(256) as u8;
                    hits[i] = hits[i].saturating_add(1);
                }
            }
        }
        let vol = VolumeView { grid, data: Scalars::U8(&data) };
        for l in &mut live {
            resampled += l.update(&vol, Some(&hits), &changed);
            whole += l.plane.width * l.plane.height;
            let full = reslice(&vol, Some(&hits), &l.plane, l.interp, l.slab);
            assert_eq!(l.slice, full, "step {step}, {:?} {:?}", l.interp, l.slab);
        }
    }
    // The slices saw something, and an update resampled only part of them.
    assert!(live.iter().all(|l| l.slice.reached_count() > 0));
    assert!(resampled * 2 < whole, "{resampled} of {whole} pixels resampled");
}

/// Reslicing into a used buffer writes every pixel: the result equals a fresh reslice for
/// the grid's planes, an oblique plane and a slab, over a buffer of other values.
#[test]
fn reslice_into_a_used_buffer_equals_a_fresh_reslice() {
    let (grid, data) = volume();
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    let hits: Vec<u16> = (0..data.len()).map(|i| (i % 5 != 0) as u16).collect();
    let u = Vec3::new(1.0, 1.0, 0.0).normalized();
    let v = Vec3::new(0.0, 0.0, 1.0);
    let oblique = Plane {
        centre_mm: grid.origin_mm + Vec3::new(1.3, 2.2, 3.1),
        u,
        v,
        spacing_mm: [0.3, 0.4],
        width: 31,
        height: 23,
    };
    let mut planes: Vec<Plane> = Orientation::ALL.iter().map(|&o| Plane::of_grid_at(&grid, o, None)).collect();
    planes.push(Plane { spacing_mm: [0.37, 0.29], width: 40, height: 30, ..planes[0] });
    planes.push(oblique);
    for p in &planes {
        for slab in [None, Some(Slab { thickness_mm: 2.0, mode: SlabMode::Mean })] {
            for mask in [None, Some(&hits[..])] {
                let n = p.width * p.height;
                let mut used = Slice { width: 1, height: n, values: vec![7.0; n], reached: vec![true; n] };
                reslice_into(&vol, mask, p, Interpolation::Linear, slab, &mut used);
                assert_eq!(used, reslice(&vol, mask, p, Interpolation::Linear, slab), "{p:?} {slab:?}");
            }
        }
    }
    // All the planes in one pass, over used buffers: each as on its own.
    let mut used: Vec<Slice> =
        planes.iter().map(|_| Slice { width: 2, height: 2, values: vec![3.0; 4], reached: vec![true; 4] }).collect();
    let mut jobs: Vec<_> = planes.iter().copied().zip(used.iter_mut()).collect();
    reslice_many_into(&vol, Some(&hits), &mut jobs, Interpolation::Linear, None);
    for (p, s) in planes.iter().zip(&used) {
        assert_eq!(*s, reslice(&vol, Some(&hits), p, Interpolation::Linear, None), "{p:?} in one pass");
    }
}
