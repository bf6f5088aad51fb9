//! Encoded normals for Phong on the scalar path (VTK's FixedPoint caster works the same
//! way): per voxel the direction of the central-difference gradient in 16 bits
//! (octahedral, 8 bits a coordinate), and per view a table of the diffuse and specular
//! factors of every code. A sample takes the factors of its cell's eight voxels and
//! interpolates them with its trilinear weights; an orbit rebuilds the table (65 536
//! entries), not the normals, and a transfer-function edit touches neither.

use geom::{Vec3, VoxelBox};
use rayon::prelude::*;

use crate::shade::Material;

/// The code of a voxel whose gradient is (nearly) zero: diffuse 1, specular 0, as the
/// shade buffer does.
pub const FLAT: u16 = u16::MAX;

/// Gradients shorter than this (scalar units per mm) have no direction.
const MIN_GRADIENT: f32 = 1e-6;

/// The octahedral code of unit vector `n`.
pub fn encode(n: [f32; 3]) -> u16 {
    let l1 = n[0].abs() + n[1].abs() + n[2].abs();
    let (mut x, mut y) = (n[0] / l1, n[1] / l1);
    if n[2] < 0.0 {
        let (ox, oy) = (x, y);
        x = (1.0 - oy.abs()) * ox.signum();
        y = (1.0 - ox.abs()) * oy.signum();
    }
    let q = |v: f32| (((v + 1.0) * 0.5 * 255.0) + 0.5).clamp(0.0, 255.0) as u16;
    let code = q(x) | (q(y) << 8);
    // (1, 1) is -z as well as FLAT's bits: give -z its (0, 0) spelling.
    if code == FLAT {
        0
    } else {
        code
    }
}

/// The unit vector of `code` (not [`FLAT`]).
pub fn decode(code: u16) -> [f32; 3] {
    let x = (code & 0xff) as f32 / 255.0 * 2.0 - 1.0;
    let y = (code >> 8) as f32 / 255.0 * 2.0 - 1.0;
    let z = 1.0 - x.abs() - y.abs();
    let (x, y) = if z < 0.0 { ((1.0 - y.abs()) * x.signum(), (1.0 - x.abs()) * y.signum()) } else { (x, y) };
    let len = (x * x + y * y + z * z).sqrt();
    [x / len, y / len, z / len]
}

/// The central-difference gradient (one-sided at the borders) of voxel (i, j, k), in
/// scalar units per mm, as the shade buffer computes it.
#[inline]
pub fn gradient(data: &[u8], dims: [usize; 3], spacing_mm: Vec3, i: usize, j: usize, k: usize) -> [f32; 3] {
    let at = |i: usize, j: usize, k: usize| data[(k * dims[1] + j) * dims[0] + i] as f32;
    let axis = |c: usize, n: usize, sp: f64, v: &dyn Fn(usize) -> f32| -> f32 {
        if n == 1 {
            return 0.0;
        }
        let (lo, hi) = (c.saturating_sub(1), (c + 1).min(n - 1));
        (v(hi) - v(lo)) / ((hi - lo) as f32 * sp as f32)
    };
    [
        axis(i, dims[0], spacing_mm.x, &|x| at(x, j, k)),
        axis(j, dims[1], spacing_mm.y, &|y| at(i, y, k)),
        axis(k, dims[2], spacing_mm.z, &|z| at(i, j, z)),
    ]
}

/// The code of a gradient.
#[inline]
pub fn code_of(g: [f32; 3]) -> u16 {
    let len = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
    if len > MIN_GRADIENT {
        encode([g[0] / len, g[1] / len, g[2] / len])
    } else {
        FLAT
    }
}

/// One code per voxel, x fastest.
#[derive(Clone, Debug)]
pub struct NormalBuffer {
    dims: [usize; 3],
    spacing_mm: Vec3,
    /// Codes.
    pub code: Vec<u16>,
}

impl NormalBuffer {
    /// The normals of a whole volume.
    pub fn new(data: &[u8], dims: [usize; 3], spacing_mm: Vec3) -> Self {
        let mut n = NormalBuffer { dims, spacing_mm, code: vec![FLAT; dims.iter().product()] };
        n.update(data, &VoxelBox::whole(dims));
        n
    }

    /// Recomputes the voxels of `region` (a caller whose voxels changed passes the
    /// changed box grown by one: gradients read one voxel beyond).
    pub fn update(&mut self, data: &[u8], region: &VoxelBox) {
        let r = region.intersect(&VoxelBox::whole(self.dims));
        if r.is_empty() {
            return;
        }
        let (d, s) = (self.dims, self.spacing_mm);
        let plane = d[0] * d[1];
        let (k0, k1) = (r.lo[2] as usize, r.hi[2] as usize);
        self.code[k0 * plane..(k1 + 1) * plane].par_chunks_mut(plane).enumerate().for_each(|(dk, slice)| {
            let k = k0 + dk;
            for j in r.lo[1] as usize..=r.hi[1] as usize {
                for i in r.lo[0] as usize..=r.hi[0] as usize {
                    slice[j * d[0] + i] = code_of(gradient(data, d, s, i, j, k));
                }
            }
        });
    }
}

/// Diffuse and specular factors of `code` under a headlight `light` (unit, towards the
/// light) and `m`: |n . l| and |n . l|^power ((1, 0) for [`FLAT`]), as the shade buffer.
#[inline]
pub fn factors(n: Option<[f32; 3]>, light: [f32; 3], m: &Material) -> [f32; 2] {
    match n {
        None => [1.0, 0.0],
        Some(n) => {
            let d = (n[0] * light[0] + n[1] * light[1] + n[2] * light[2]).abs();
            [d, d.powf(m.power)]
        }
    }
}

/// Per code, the diffuse and specular factors for one light and material.
#[derive(Clone, Debug)]
pub struct PhongTable {
    /// `[diffuse, specular]` per code.
    pub factors: Vec<[f32; 2]>,
    /// The material.
    pub material: Material,
    /// The light direction it was made for.
    pub light: [f32; 3],
}

impl PhongTable {
    /// The table for `light` (unit vector towards the light) and `material`.
    pub fn new(light: Vec3, material: Material) -> Self {
        let l = [light.x as f32, light.y as f32, light.z as f32];
        let factors =
            (0..=u16::MAX).into_par_iter().map(|c| factors((c != FLAT).then(|| decode(c)), l, &material)).collect();
        PhongTable { factors, material, light: l }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every direction survives encoding within 1 degree; FLAT is never a direction's
    /// code.
    #[test]
    fn octahedral_codes_round_trip() {
        let mut worst = 0f32;
        let mut s = 1u32;
        for _ in 0..20_000 {
            let mut v = [0f32; 3];
            for c in &mut v {
                s = s.wrapping_mul(1664525).wrapping_add(1013904223);
                *c = (s >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0;
            }
            let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            if len < 1e-3 {
                continue;
            }
            let n = v.map(|x| x / len);
            let code = encode(n);
            assert_ne!(code, FLAT);
            let m = decode(code);
            let dot = (n[0] * m[0] + n[1] * m[1] + n[2] * m[2]).clamp(-1.0, 1.0);
            worst = worst.max(dot.acos().to_degrees());
        }
        for n in [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]] {
            let m = decode(encode(n));
            assert!((0..3).all(|c| (m[c] - n[c]).abs() < 1e-2), "{n:?} -> {m:?}");
        }
        assert!(worst < 1.0, "worst {worst} degrees");
        assert_eq!(code_of([0.0; 3]), FLAT);
    }
}
