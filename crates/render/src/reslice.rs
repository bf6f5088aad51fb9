//! Reslicing: a plane through the volume (multiplanar reformatting), as the slice views of
//! 3D Slicer or an ultrasound console show it. Any plane ([`Plane`]: its centre in mm, two
//! orthonormal in-plane axes, a pixel spacing per axis and a size), sampled nearest or
//! trilinear into a [`Slice`] of values with a mask of the pixels the volume reaches
//! (outside it, or on voxels no frame reached when the caller gives that mask, a pixel
//! is unreached, which is not value 0). A thick slab takes the maximum or the mean of
//! samples across it. [`Slice::windowed`] maps values to grey levels by window/level.

use geom::{Grid, Vec3};

mod normal_blend;
mod passes;
mod sampling;

pub use passes::{reslice, reslice_into, reslice_many_into, LiveSlice};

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

#[cfg(test)]
mod tests;
