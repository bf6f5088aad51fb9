//! A minimal analytic phantom for workload W1 (the paper's Table 1 experiment): a doll of
//! ellipsoids in water, imaged by planar B-mode-like slices (bright boundaries, mid-grey
//! interiors, dark water, deterministic speckle). The acquisition issue brings the full
//! scanner simulator; this is only what the benchmark needs.

use geom::{Mat4, Vec3};

/// An ellipsoid: centre, semi-axes (mm), echo level inside.
#[derive(Clone, Copy, Debug)]
pub struct Ellipsoid {
    /// Centre, mm.
    pub centre: Vec3,
    /// Semi-axes, mm.
    pub radii: Vec3,
    /// Interior echo level (0..255).
    pub level: f32,
}

/// The doll: head, torso, arms and legs, about 17 cm tall along z, centred at `centre`.
pub fn doll(centre: Vec3) -> Vec<Ellipsoid> {
    let e = |dx: f64, dy: f64, dz: f64, rx: f64, ry: f64, rz: f64, level: f32| Ellipsoid {
        centre: centre + Vec3::new(dx, dy, dz),
        radii: Vec3::new(rx, ry, rz),
        level,
    };
    vec![
        e(0.0, 0.0, 55.0, 22.0, 20.0, 24.0, 120.0), // head
        e(0.0, 0.0, 5.0, 30.0, 20.0, 38.0, 100.0),  // torso
        e(-38.0, 0.0, 12.0, 8.0, 8.0, 28.0, 110.0), // arms
        e(38.0, 0.0, 12.0, 8.0, 8.0, 28.0, 110.0),
        e(-14.0, 0.0, -55.0, 10.0, 10.0, 30.0, 110.0), // legs
        e(14.0, 0.0, -55.0, 10.0, 10.0, 30.0, 110.0),
        e(0.0, -6.0, 8.0, 12.0, 8.0, 14.0, 170.0), // a bright organ
    ]
}

fn hash(i: i64, j: i64, k: i64) -> f32 {
    let mut h = (i.wrapping_mul(73856093) ^ j.wrapping_mul(19349663) ^ k.wrapping_mul(83492791)) as u64;
    h ^= h >> 33;
    h = h.wrapping_mul(0xff51afd7ed558ccd);
    h ^= h >> 33;
    (h & 0xffff) as f32 / 65535.0
}

/// Echo level at a point: the brightest containing ellipsoid's level, boosted near its
/// surface, times speckle; dark water outside.
pub fn echo(parts: &[Ellipsoid], p: Vec3) -> f32 {
    let mut v = 8.0f32;
    for e in parts {
        let d = p - e.centre;
        let r = ((d.x / e.radii.x).powi(2) + (d.y / e.radii.y).powi(2) + (d.z / e.radii.z).powi(2)).sqrt();
        if r <= 1.0 {
            let surface = if r > 0.9 { 80.0 } else { 0.0 };
            v = v.max(e.level + surface);
        }
    }
    let speckle = 0.75 + 0.5 * hash((p.x * 2.0) as i64, (p.y * 2.0) as i64, (p.z * 2.0) as i64);
    (v * speckle).min(255.0)
}

/// A `size x size` slice image of `pitch_mm` pixels with pixel (i, j) at
/// `reference_from_image * (i, j, 0)`.
pub fn slice(parts: &[Ellipsoid], reference_from_image: &Mat4, size: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(size * size);
    for j in 0..size {
        for i in 0..size {
            let p = reference_from_image.transform_point(Vec3::new(i as f64, j as f64, 0.0));
            out.push(echo(parts, p) as u8);
        }
    }
    out
}

/// The phantom sampled directly on a grid (the ground truth volume).
pub fn volume(parts: &[Ellipsoid], dims: [usize; 3], origin: Vec3, spacing: Vec3) -> Vec<u8> {
    let mut out = Vec::with_capacity(dims[0] * dims[1] * dims[2]);
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let p = origin + Vec3::new(i as f64 * spacing.x, j as f64 * spacing.y, k as f64 * spacing.z);
                out.push(echo(parts, p) as u8);
            }
        }
    }
    out
}

/// W1's sweep: `n` slices 5 mm apart along y across a 200 mm box, each 256 x 256 pixels of
/// 200/256 mm, standing in the x-z plane, with a slight wobble in angle as a hand gives.
pub fn w1_poses(n: usize, gap_mm: f64, size: usize) -> Vec<Mat4> {
    let pitch = 200.0 / size as f64;
    (0..n)
        .map(|s| {
            let y = 12.5 + s as f64 * gap_mm;
            let tilt = 0.03 * ((s as f64) * 0.7).sin();
            let x_axis = Vec3::new(1.0, tilt, 0.0).normalized() * pitch;
            let y_axis = Vec3::new(0.0, -0.02, -1.0).normalized() * pitch;
            let n = x_axis.cross(y_axis).normalized() * pitch;
            Mat4::from_axes(x_axis, y_axis, n, Vec3::new(0.0, y, 200.0))
        })
        .collect()
}
