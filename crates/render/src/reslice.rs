//! Reslicing: a plane through the volume (multiplanar reformatting), as the slice views of
//! 3D Slicer or an ultrasound console show it. Any plane ([`Plane`]: its centre in mm, two
//! orthonormal in-plane axes, a pixel spacing per axis and a size), sampled nearest or
//! trilinear into a [`Slice`] of values with a mask of the pixels the volume reaches
//! (outside it, or on voxels no frame reached when the caller gives that mask, a pixel
//! is unreached, which is not value 0). A thick slab takes the maximum or the mean of
//! samples across it. [`Slice::windowed`] maps values to grey levels by window/level.

use geom::{Grid, Vec3};
use rayon::prelude::*;

use crate::volume::{Scalars, VolumeView};

/// A plane of pixels in the reference frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    /// The point at the image's centre, mm.
    pub centre_mm: Vec3,
    /// Unit vector along the image's rows (pixel column index grows along it).
    pub u: Vec3,
    /// Unit vector down the image's columns (pixel row index grows along it).
    pub v: Vec3,
    /// Pixel spacing along `u` and `v`, mm.
    pub spacing_mm: [f64; 2],
    /// Pixels along `u`.
    pub width: usize,
    /// Pixels along `v`.
    pub height: usize,
}

/// The three planes of the grid's axes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Orientation {
    /// Constant k (z): rows along x, columns along y.
    Axial,
    /// Constant j (y): rows along x, columns along z.
    Coronal,
    /// Constant i (x): rows along y, columns along z.
    Sagittal,
}

impl Orientation {
    /// Every orientation.
    pub const ALL: [Orientation; 3] = [Orientation::Axial, Orientation::Coronal, Orientation::Sagittal];

    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Orientation::Axial => "axial",
            Orientation::Coronal => "coronal",
            Orientation::Sagittal => "sagittal",
        }
    }

    /// The fixed axis (0 = x, 1 = y, 2 = z) and the two in-plane axes (along rows, down
    /// columns).
    pub fn axes(self) -> (usize, usize, usize) {
        match self {
            Orientation::Axial => (2, 0, 1),
            Orientation::Coronal => (1, 0, 2),
            Orientation::Sagittal => (0, 1, 2),
        }
    }
}

fn unit(a: usize) -> Vec3 {
    let mut c = [0.0; 3];
    c[a] = 1.0;
    Vec3::new(c[0], c[1], c[2])
}

impl Plane {
    /// The plane of `grid`'s axes at `at_mm` along its fixed axis (reference frame),
    /// covering the grid at its own spacing: its pixels lie on the voxel centres of the
    /// two in-plane axes.
    pub fn of_grid(grid: &Grid, orientation: Orientation, at_mm: f64) -> Plane {
        let (fixed, a, b) = orientation.axes();
        let o = grid.origin_mm;
        let s = grid.spacing_mm;
        let centre = |k: usize| o.get(k) + 0.5 * (grid.dims[k] - 1) as f64 * s.get(k);
        let mut c = [centre(0), centre(1), centre(2)];
        c[fixed] = at_mm;
        Plane {
            centre_mm: Vec3::new(c[0], c[1], c[2]),
            u: unit(a),
            v: unit(b),
            spacing_mm: [s.get(a), s.get(b)],
            width: grid.dims[a],
            height: grid.dims[b],
        }
    }

    /// A plane from `origin:X,Y,Z:u:UX,UY,UZ:v:VX,VY,VZ` (origin = the point at the
    /// image's centre, mm; `u` along the image's rows, `v` down its columns; both are
    /// normalised, and `v` must be orthogonal to `u`), `width` x `height` pixels of
    /// `spacing_mm`.
    pub fn parse(spec: &str, width: usize, height: usize, spacing_mm: f64) -> Result<Plane, String> {
        let parts: Vec<&str> = spec.split(':').collect();
        let vec3 = |s: &str| -> Result<Vec3, String> {
            let v: Vec<f64> = s
                .split(',')
                .map(|x| x.trim().parse::<f64>().map_err(|_| format!("`{s}` is not X,Y,Z")))
                .collect::<Result<_, _>>()?;
            match v.as_slice() {
                [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok(Vec3::new(*x, *y, *z)),
                _ => Err(format!("`{s}` is not three finite numbers X,Y,Z")),
            }
        };
        let [tag_o, o, tag_u, u, tag_v, v] = parts.as_slice() else {
            return Err(format!("`{spec}`: expected origin:X,Y,Z:u:UX,UY,UZ:v:VX,VY,VZ"));
        };
        if (*tag_o, *tag_u, *tag_v) != ("origin", "u", "v") {
            return Err(format!("`{spec}`: expected origin:X,Y,Z:u:UX,UY,UZ:v:VX,VY,VZ"));
        }
        let (u, v) = (vec3(u)?, vec3(v)?);
        if u.length() < 1e-9 || v.length() < 1e-9 {
            return Err(format!("`{spec}`: u and v must be non-zero"));
        }
        let plane = Plane {
            centre_mm: vec3(o)?,
            u: u.normalized(),
            v: v.normalized(),
            spacing_mm: [spacing_mm, spacing_mm],
            width,
            height,
        };
        plane.validate().map_err(|e| format!("`{spec}`: {e}"))?;
        Ok(plane)
    }

    /// [`Plane::of_grid`] at `at_mm`, or through the grid's middle along its fixed axis.
    pub fn of_grid_at(grid: &Grid, orientation: Orientation, at_mm: Option<f64>) -> Plane {
        let (fixed, ..) = orientation.axes();
        let middle = grid.origin_mm.get(fixed) + 0.5 * (grid.dims[fixed] - 1) as f64 * grid.spacing_mm.get(fixed);
        Plane::of_grid(grid, orientation, at_mm.unwrap_or(middle))
    }

    /// The plane's normal, `u x v`.
    pub fn normal(&self) -> Vec3 {
        self.u.cross(self.v)
    }

    /// The position of pixel (`i`, `j`), mm.
    pub fn point(&self, i: usize, j: usize) -> Vec3 {
        let du = (i as f64 - 0.5 * (self.width as f64 - 1.0)) * self.spacing_mm[0];
        let dv = (j as f64 - 0.5 * (self.height as f64 - 1.0)) * self.spacing_mm[1];
        self.centre_mm + self.u * du + self.v * dv
    }

    /// A plane that can be sampled, or why not: axes unit and orthogonal, spacing positive
    /// and finite, a size of 1..8192 per side.
    pub fn validate(&self) -> Result<(), String> {
        let unit_ok = |a: Vec3| a.is_finite() && (a.length() - 1.0).abs() < 1e-6;
        if !self.centre_mm.is_finite() {
            return Err(format!("centre {:?} is not finite", self.centre_mm.to_array()));
        }
        if !(unit_ok(self.u) && unit_ok(self.v) && self.u.dot(self.v).abs() < 1e-6) {
            return Err("the in-plane axes u and v must be orthonormal".into());
        }
        if self.spacing_mm.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(format!("spacing {:?} mm must be positive and finite", self.spacing_mm));
        }
        if !(1..=8192).contains(&self.width) || !(1..=8192).contains(&self.height) {
            return Err(format!("size {}x{} must be 1..8192 per side", self.width, self.height));
        }
        Ok(())
    }
}

/// How a sample between voxels is taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Interpolation {
    /// The nearest voxel.
    Nearest,
    /// Trilinear over the eight around it.
    Linear,
}

impl Interpolation {
    /// Every interpolation.
    pub const ALL: [Interpolation; 2] = [Interpolation::Nearest, Interpolation::Linear];

    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Interpolation::Nearest => "nearest",
            Interpolation::Linear => "linear",
        }
    }
}

impl SlabMode {
    /// Every mode.
    pub const ALL: [SlabMode; 2] = [SlabMode::Mip, SlabMode::Mean];

    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            SlabMode::Mip => "mip",
            SlabMode::Mean => "mean",
        }
    }
}

/// A thick slab: samples across it, along the normal, combined.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Slab {
    /// Thickness, mm (centred on the plane).
    pub thickness_mm: f64,
    /// How the samples across it combine.
    pub mode: SlabMode,
}

/// How a slab's samples combine.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SlabMode {
    /// The largest.
    Mip,
    /// The mean.
    Mean,
}

/// A resliced image: row-major values (row `j`, column `i` at `j * width + i`) and which
/// pixels the volume reached.
#[derive(Clone, Debug, PartialEq)]
pub struct Slice {
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Values (0 where unreached).
    pub values: Vec<f32>,
    /// True where the volume reaches the pixel.
    pub reached: Vec<bool>,
}

impl Slice {
    /// How many pixels the volume reaches.
    pub fn reached_count(&self) -> usize {
        self.reached.iter().filter(|&&r| r).count()
    }

    /// Grey levels by window/level: `level - window / 2` maps to 0, `level + window / 2` to
    /// 255; an unreached pixel is `None`.
    pub fn windowed(&self, window: f64, level: f64) -> Vec<Option<u8>> {
        let w = window.max(1e-9);
        let lo = level - 0.5 * w;
        self.values
            .iter()
            .zip(&self.reached)
            .map(|(&v, &r)| r.then(|| (((v as f64 - lo) / w) * 255.0).round().clamp(0.0, 255.0) as u8))
            .collect()
    }
}

/// Samples the volume at `p` (mm): `None` outside the grid (a sample needs its voxel, or
/// for trilinear its whole cell, inside) or on a voxel `reached` says no frame reached.
fn sample(vol: &VolumeView<'_>, reached: Option<&[bool]>, p: Vec3, interp: Interpolation) -> Option<f32> {
    let g = &vol.grid;
    let q = [0, 1, 2].map(|a| (p.get(a) - g.origin_mm.get(a)) / g.spacing_mm.get(a));
    let d = g.dims;
    let at = |x: usize, y: usize, z: usize| -> Option<f32> {
        let i = (z * d[1] + y) * d[0] + x;
        if reached.is_some_and(|r| !r[i]) {
            return None;
        }
        Some(match vol.data {
            Scalars::U8(v) => v[i] as f32,
            Scalars::F32(v) => v[i],
        })
    };
    // Half a voxel of slack at the faces, so that a plane through the last voxel centres
    // (exactly, or within rounding) samples them.
    const EDGE: f64 = 1e-9;
    if q.iter().zip(d).any(|(&c, n)| !(c >= -EDGE && c <= (n - 1) as f64 + EDGE)) {
        return None;
    }
    let q = [0, 1, 2].map(|a| q[a].clamp(0.0, (d[a] - 1) as f64));
    match interp {
        Interpolation::Nearest => {
            let n = q.map(|c| c.round() as usize);
            at(n[0], n[1], n[2])
        }
        Interpolation::Linear => {
            let base = [0, 1, 2].map(|a| (q[a].floor() as usize).min(d[a].saturating_sub(2)));
            let f = [0, 1, 2].map(|a| if d[a] == 1 { 0.0 } else { q[a] - base[a] as f64 });
            let mut sum = 0.0f64;
            for k in 0..8usize {
                let o = [k & 1, k >> 1 & 1, k >> 2 & 1];
                let w: f64 = (0..3).map(|a| if o[a] == 1 { f[a] } else { 1.0 - f[a] }).product();
                if w == 0.0 {
                    continue;
                }
                let idx = [0, 1, 2].map(|a| (base[a] + o[a]).min(d[a] - 1));
                sum += w * at(idx[0], idx[1], idx[2])? as f64;
            }
            Some(sum as f32)
        }
    }
}

/// A voxel's value.
#[inline]
fn value(data: &Scalars<'_>, i: usize) -> f64 {
    match data {
        Scalars::U8(v) => v[i] as f64,
        Scalars::F32(v) => v[i] as f64,
    }
}

/// [`sample`] without a mask, at voxel coordinates `q` (the reslice's fast path: no
/// division, no closure; the same values: trilinear as three linear steps, exact at voxel
/// centres).
#[inline]
fn sample_at(data: &Scalars<'_>, d: [usize; 3], q: [f64; 3], interp: Interpolation) -> Option<f32> {
    const EDGE: f64 = 1e-9;
    for a in 0..3 {
        if !(q[a] >= -EDGE && q[a] <= (d[a] - 1) as f64 + EDGE) {
            return None;
        }
    }
    let q =
        [q[0].clamp(0.0, (d[0] - 1) as f64), q[1].clamp(0.0, (d[1] - 1) as f64), q[2].clamp(0.0, (d[2] - 1) as f64)];
    let index = |x: usize, y: usize, z: usize| (z * d[1] + y) * d[0] + x;
    match interp {
        Interpolation::Nearest => {
            Some(value(data, index(q[0].round() as usize, q[1].round() as usize, q[2].round() as usize)) as f32)
        }
        Interpolation::Linear => {
            let b = [0, 1, 2].map(|a| (q[a] as usize).min(d[a].saturating_sub(2)));
            let f = [0, 1, 2].map(|a| if d[a] == 1 { 0.0 } else { q[a] - b[a] as f64 });
            let n = [0, 1, 2].map(|a| (b[a] + 1).min(d[a] - 1));
            let lerp = |a: f64, c: f64, t: f64| a + (c - a) * t;
            let row = |y: usize, z: usize| lerp(value(data, index(b[0], y, z)), value(data, index(n[0], y, z)), f[0]);
            let plane = |z: usize| lerp(row(b[1], z), row(n[1], z), f[1]);
            Some(lerp(plane(b[2]), plane(n[2]), f[2]) as f32)
        }
    }
}

/// Reslices `vol` on `plane`. `reached` (one flag a voxel, x fastest), when given, marks
/// the voxels some frame reached; the others read as unreached. With a `slab`, samples one
/// voxel apart (the smallest spacing) across its thickness combine into the pixel; a pixel
/// is reached when any of them is.
pub fn reslice(
    vol: &VolumeView<'_>,
    reached: Option<&[bool]>,
    plane: &Plane,
    interp: Interpolation,
    slab: Option<Slab>,
) -> Slice {
    let n = plane.width * plane.height;
    let (mut values, mut hit) = (vec![0.0f32; n], vec![false; n]);
    let normal = plane.normal();
    let offsets: Vec<f64> = match slab {
        Some(s) if s.thickness_mm > 0.0 => {
            let step = vol.grid.min_spacing_mm();
            let k = (s.thickness_mm / step).floor() as i64 / 2;
            (-k..=k).map(|i| i as f64 * step).collect()
        }
        _ => vec![0.0],
    };
    let mode = slab.map_or(SlabMode::Mip, |s| s.mode);
    // Rows in parallel; each pixel on its own, so the result does not depend on threads.
    let g = vol.grid;
    let to_voxel = |p: Vec3| [0, 1, 2].map(|a| (p.get(a) - g.origin_mm.get(a)) / g.spacing_mm.get(a));
    // One pixel along a row, in voxels.
    let du = [0, 1, 2].map(|a| plane.u.get(a) * plane.spacing_mm[0] / g.spacing_mm.get(a));
    values.par_chunks_mut(plane.width).zip(hit.par_chunks_mut(plane.width)).enumerate().for_each(|(j, (row, hits))| {
        let starts: Vec<[f64; 3]> = offsets.iter().map(|&t| to_voxel(plane.point(0, j) + normal * t)).collect();
        for i in 0..plane.width {
            let (mut acc, mut count) = (f32::NEG_INFINITY, 0usize);
            let mut sum = 0.0f64;
            for (k, &t) in offsets.iter().enumerate() {
                let got = match reached {
                    // Without a mask: the fast path, stepping along the row in voxels.
                    None => {
                        let q0 = starts[k];
                        let x = i as f64;
                        sample_at(&vol.data, g.dims, [q0[0] + x * du[0], q0[1] + x * du[1], q0[2] + x * du[2]], interp)
                    }
                    Some(_) => sample(vol, reached, plane.point(i, j) + normal * t, interp),
                };
                if let Some(v) = got {
                    acc = acc.max(v);
                    sum += v as f64;
                    count += 1;
                }
            }
            if count > 0 {
                hits[i] = true;
                row[i] = match mode {
                    SlabMode::Mip => acc,
                    SlabMode::Mean => (sum / count as f64) as f32,
                };
            }
        }
    });
    Slice { width: plane.width, height: plane.height, values, reached: hit }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let d = grid.dims;
        let mut compared = 0;
        for j in 0..plane.height {
            for i in 0..plane.width {
                let p = plane.point(i, j);
                let q = [0, 1, 2].map(|a| (p.get(a) - grid.origin_mm.get(a)) / grid.spacing_mm.get(a));
                let inside = q.iter().zip(d).all(|(&c, n)| c >= 0.0 && c <= (n - 1) as f64);
                let o = j * plane.width + i;
                assert_eq!(s.reached[o], inside, "pixel ({i}, {j})");
                if !inside {
                    assert_eq!(s.values[o], 0.0);
                    continue;
                }
                let b = [0, 1, 2].map(|a| (q[a].floor() as usize).min(d[a] - 2));
                let mut r = 0.0f64;
                for k in 0..8usize {
                    let c = [b[0] + (k & 1), b[1] + (k >> 1 & 1), b[2] + (k >> 2 & 1)];
                    let w: f64 = (0..3).map(|a| 1.0 - (q[a] - c[a] as f64).abs()).product();
                    r += w * data[(c[2] * d[1] + c[1]) * d[0] + c[0]] as f64;
                }
                assert!((s.values[o] as f64 - r).abs() <= 1e-3 * 255.0, "({i}, {j}): {} vs {r}", s.values[o]);
                compared += 1;
            }
        }
        assert!(compared > 50, "{compared} pixels inside");
        // Unreached voxels are not value 0: a mask of none reached leaves nothing reached.
        let none = vec![false; data.len()];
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
}
