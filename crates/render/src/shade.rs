//! Classification and shading into the shade buffer (paper section 2.2): per voxel a
//! premultiplied RGBA in the reference frame, from (1) the value LUT or (2) Phong
//! (ambient + diffuse + specular) with object-space central-difference gradients and a
//! headlight. Updated only inside a voxel box; gradients read one voxel beyond it, so a
//! caller updating the dirty box grown by one voxel gets exactly a full recompute.

use std::sync::atomic::{AtomicBool, Ordering};

use geom::{Vec3, VoxelBox};
use rayon::prelude::*;

use crate::tf::Classifier;
use crate::volume::VolumeView;

/// Premultiplied colour and opacity.
pub type Rgba = [f32; 4];

/// Phong material.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Material {
    /// Ambient coefficient.
    pub ambient: f32,
    /// Diffuse coefficient.
    pub diffuse: f32,
    /// Specular coefficient.
    pub specular: f32,
    /// Specular power.
    pub power: f32,
}

impl Default for Material {
    fn default() -> Self {
        Material { ambient: 0.3, diffuse: 0.7, specular: 0.3, power: 20.0 }
    }
}

/// How voxels are shaded (`none` or `phong` on the command line; stored as `"none"` or
/// `{"phong": {material}}`; the default is `none`).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Shading {
    /// Colour straight from the transfer function.
    #[default]
    #[serde(rename = "none")]
    Value,
    /// Phong with gradient normals.
    Phong(Material),
}

/// Shared view for marking blocks from the parallel shading loop.
struct Marks<'a> {
    dims: [usize; 3],
    block_dims: [usize; 3],
    occupied: &'a [AtomicBool],
}

impl Marks<'_> {
    /// Marks the blocks whose cells have voxel (i, j, k) as a corner.
    #[inline]
    fn mark(&self, i: usize, j: usize, k: usize) {
        let bd = self.block_dims;
        let d = self.dims;
        let range = |v: usize, ax: usize| {
            let last_cell = d[ax].max(2) - 2;
            let lo = v.saturating_sub(1).min(last_cell) / BLOCK;
            let hi = v.min(last_cell) / BLOCK;
            (lo.min(bd[ax] - 1), hi.min(bd[ax] - 1))
        };
        let (x, y, z) = (range(i, 0), range(j, 1), range(k, 2));
        for bz in z.0..=z.1 {
            for by in y.0..=y.1 {
                for bx in x.0..=x.1 {
                    let o = &self.occupied[(bz * bd[1] + by) * bd[0] + bx];
                    // Load first: a read of a shared line costs nothing; a store bounces it.
                    if !o.load(Ordering::Relaxed) {
                        o.store(true, Ordering::Relaxed);
                    }
                }
            }
        }
    }
}

/// Cells per side of an empty-space block.
pub const BLOCK: usize = 8;

/// Premultiplied RGBA per voxel, x fastest, with an occupancy grid for empty-space
/// skipping: block b covers the cells [8b, 8b + 8) per axis. A block is marked occupied
/// whenever a non-transparent value is written to one of its cells' corners and cleared
/// only before a full reshade, so "not occupied" always means every sample in it is
/// exactly (0, 0, 0, 0) and skipping it changes no result.
#[derive(Debug)]
pub struct ShadeBuffer {
    /// Voxels per axis.
    pub dims: [usize; 3],
    /// Values.
    pub data: Vec<Rgba>,
    /// Blocks per axis.
    pub block_dims: [usize; 3],
    /// Per block: may hold a non-transparent voxel.
    occupied: Vec<AtomicBool>,
}

impl ShadeBuffer {
    /// An all-transparent buffer.
    pub fn new(dims: [usize; 3]) -> Self {
        let block_dims = dims.map(|d| (d.max(2) - 1).div_ceil(BLOCK));
        ShadeBuffer {
            dims,
            data: vec![[0.0; 4]; dims[0] * dims[1] * dims[2]],
            occupied: (0..block_dims[0] * block_dims[1] * block_dims[2]).map(|_| AtomicBool::new(false)).collect(),
            block_dims,
        }
    }

    /// Forgets all occupancy (before shading the whole volume again).
    pub fn clear_occupancy(&mut self) {
        for o in &mut self.occupied {
            *o.get_mut() = false;
        }
    }

    /// True when block (linear index) `b` may hold a non-transparent voxel.
    #[inline]
    pub fn is_occupied(&self, b: usize) -> bool {
        self.occupied[b].load(Ordering::Relaxed)
    }

    /// Samples `u0 + k * du` (voxel coordinates) for k in `[a, b]`, calling `f(k, sample)`.
    /// Samples inside empty blocks are exactly zero and not computed: with `report_empty`
    /// they are passed to `f` as zeros, otherwise skipped.
    #[inline]
    pub fn march(&self, u0: [f64; 3], du: [f64; 3], a: u32, b: u32, report_empty: bool, mut f: impl FnMut(u32, Rgba)) {
        self.march_while(u0, du, a, b, report_empty, |k, v| {
            f(k, v);
            true
        });
    }

    /// [`ShadeBuffer::march`] that stops as soon as `f` returns false.
    #[inline]
    pub fn march_while(
        &self,
        u0: [f64; 3],
        du: [f64; 3],
        a: u32,
        b: u32,
        report_empty: bool,
        mut f: impl FnMut(u32, Rgba) -> bool,
    ) {
        let bd = self.block_dims;
        let d = self.dims;
        let mut k = a;
        while k <= b {
            let kf = k as f64;
            let u = [u0[0] + kf * du[0], u0[1] + kf * du[1], u0[2] + kf * du[2]];
            let cell = [0, 1, 2].map(|ax| (u[ax].clamp(0.0, (d[ax] - 1) as f64) as usize).min(d[ax].max(2) - 2));
            let blk = cell.map(|c| c / BLOCK);
            if !self.is_occupied((blk[2] * bd[1] + blk[1]) * bd[0] + blk[0]) {
                // Last index whose sample is still strictly inside this block.
                let mut exit = f64::INFINITY;
                for ax in 0..3 {
                    if du[ax] != 0.0 {
                        let edge = if du[ax] > 0.0 { ((blk[ax] + 1) * BLOCK) as f64 } else { (blk[ax] * BLOCK) as f64 };
                        exit = exit.min((edge - u0[ax]) / du[ax]);
                    }
                }
                let next = if exit.is_finite() {
                    ((exit - 1e-6).floor().max(kf + 1.0)).min(b as f64 + 1.0) as u32
                } else {
                    b + 1
                };
                let next = next.max(k + 1);
                if report_empty {
                    for z in k..next {
                        if !f(z, [0.0; 4]) {
                            return;
                        }
                    }
                }
                k = next;
                continue;
            }
            if !f(k, sample_voxel(self, u)) {
                return;
            }
            k += 1;
        }
    }

    /// Recomputes the voxels of `region` (clipped to the grid). `light_dir` is the unit
    /// direction towards the light.
    pub fn update(
        &mut self,
        vol: &VolumeView<'_>,
        classifier: &Classifier,
        shading: Shading,
        light_dir: Vec3,
        region: &VoxelBox,
    ) {
        let region = region.intersect(&VoxelBox::whole(self.dims));
        if region.is_empty() {
            return;
        }
        let [nx, ny, _] = self.dims;
        let plane = nx * ny;
        let s = vol.grid.spacing_mm;
        let l = [light_dir.x as f32, light_dir.y as f32, light_dir.z as f32];
        let (k0, k1) = (region.lo[2] as usize, region.hi[2] as usize);
        let marks = Marks { dims: self.dims, block_dims: self.block_dims, occupied: &self.occupied };
        self.data[k0 * plane..(k1 + 1) * plane].par_chunks_mut(plane).enumerate().for_each(|(dk, slice)| {
            let k = k0 + dk;
            for j in region.lo[1] as usize..=region.hi[1] as usize {
                for i in region.lo[0] as usize..=region.hi[0] as usize {
                    let v = vol.value(i, j, k);
                    let c = classifier.classify(v);
                    let a = c[3];
                    let rgb = match shading {
                        Shading::Value => [c[0], c[1], c[2]],
                        Shading::Phong(m) => {
                            if a == 0.0 {
                                [0.0; 3]
                            } else {
                                let g = gradient(vol, i, j, k, s);
                                let len = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
                                let (diff, spec) = if len > 1e-6 {
                                    let d = ((g[0] * l[0] + g[1] * l[1] + g[2] * l[2]) / len).abs();
                                    // Headlight: the half vector equals the light direction.
                                    (d, d.powf(m.power))
                                } else {
                                    (1.0, 0.0)
                                };
                                let shade = m.ambient + m.diffuse * diff;
                                [0, 1, 2].map(|ch| (c[ch] * shade + m.specular * spec).min(1.0))
                            }
                        }
                    };
                    let v = [rgb[0] * a, rgb[1] * a, rgb[2] * a, a];
                    if v != [0.0; 4] {
                        marks.mark(i, j, k);
                    }
                    slice[j * nx + i] = v;
                }
            }
        });
    }
}

/// Central differences in mm (one-sided at the borders).
#[inline]
fn gradient(vol: &VolumeView<'_>, i: usize, j: usize, k: usize, s: Vec3) -> [f32; 3] {
    let d = vol.grid.dims;
    let axis = |c: usize, n: usize, sp: f64, at: &dyn Fn(usize) -> f32| -> f32 {
        if n == 1 {
            return 0.0;
        }
        let (lo, hi) = (c.saturating_sub(1), (c + 1).min(n - 1));
        (at(hi) - at(lo)) / ((hi - lo) as f32 * sp as f32)
    };
    [
        axis(i, d[0], s.x, &|x| vol.value(x, j, k)),
        axis(j, d[1], s.y, &|y| vol.value(i, y, k)),
        axis(k, d[2], s.z, &|z| vol.value(i, j, z)),
    ]
}

/// Trilinear sample of the shade buffer at reference point `p`; transparent outside.
#[inline]
pub fn sample(shade: &ShadeBuffer, origin: Vec3, inv_spacing: [f64; 3], p: Vec3) -> Rgba {
    sample_voxel(
        shade,
        [(p.x - origin.x) * inv_spacing[0], (p.y - origin.y) * inv_spacing[1], (p.z - origin.z) * inv_spacing[2]],
    )
}

/// Trilinear sample at continuous voxel coordinates `u` (already inside the grid, up to
/// rounding slack); the hot path of ray sampling.
#[inline]
pub fn sample_voxel(shade: &ShadeBuffer, u: [f64; 3]) -> Rgba {
    let d = shade.dims;
    let mut i0 = [0usize; 3];
    let mut f = [0f32; 3];
    for a in 0..3 {
        let max = (d[a] - 1) as f64;
        if !(u[a] >= -1e-6 && u[a] <= max + 1e-6) {
            return [0.0; 4];
        }
        let c = u[a].clamp(0.0, max);
        // c >= 0, so truncation is floor (and avoids a libm call).
        let fl = (c as usize).min(d[a].max(2) - 2);
        i0[a] = fl;
        f[a] = if d[a] == 1 { 0.0 } else { (c - fl as f64) as f32 };
    }
    let (nx, ny) = (d[0], d[1]);
    let sx = usize::from(d[0] > 1);
    let sy = usize::from(d[1] > 1) * nx;
    let sz = usize::from(d[2] > 1) * nx * ny;
    let b = (i0[2] * ny + i0[1]) * nx + i0[0];
    let v = &shade.data;
    let lerp = |a: Rgba, c: Rgba, t: f32| -> Rgba {
        [a[0] + (c[0] - a[0]) * t, a[1] + (c[1] - a[1]) * t, a[2] + (c[2] - a[2]) * t, a[3] + (c[3] - a[3]) * t]
    };
    let x00 = lerp(v[b], v[b + sx], f[0]);
    let x10 = lerp(v[b + sy], v[b + sy + sx], f[0]);
    let x01 = lerp(v[b + sz], v[b + sz + sx], f[0]);
    let x11 = lerp(v[b + sz + sy], v[b + sz + sy + sx], f[0]);
    lerp(lerp(x00, x10, f[1]), lerp(x01, x11, f[1]), f[2])
}
