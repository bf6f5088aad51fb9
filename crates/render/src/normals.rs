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
#[inline(always)]
pub fn encode(n: [f32; 3]) -> u16 {
    let r = 1.0 / (n[0].abs() + n[1].abs() + n[2].abs());
    let (ox, oy) = (n[0] * r, n[1] * r);
    // The lower half folds over the diagonals (a select, not a branch: on noisy data the
    // sign of z is a coin toss).
    let (fx, fy) = ((1.0 - oy.abs()).copysign(ox), (1.0 - ox.abs()).copysign(oy));
    let lower = n[2] < 0.0;
    let (x, y) = (if lower { fx } else { ox }, if lower { fy } else { oy });
    let q = |v: f32| ((v * 127.5 + 128.0).clamp(0.0, 255.0)) as u16;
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

/// The code of a gradient (the octahedral map needs no unit length: it divides by the
/// L1 norm itself).
#[inline(always)]
pub fn code_of(g: [f32; 3]) -> u16 {
    if g[0] * g[0] + g[1] * g[1] + g[2] * g[2] > MIN_GRADIENT * MIN_GRADIENT {
        encode(g)
    } else {
        FLAT
    }
}

/// One code per voxel, x fastest, computed only where a visible block needs it: per
/// 4^3-cell block of the scalar path (`scalar::BLOCK`) a flag says whether the codes of its
/// interior voxels (`[4b, 4b + 3]` per axis, the last block to the grid's end) are
/// current. A sample in block b reads the voxels `[4b, 4b + 4]`: the interiors of b and
/// its +x / +y / +z neighbours.
#[derive(Clone, Debug)]
pub struct NormalBuffer {
    dims: [usize; 3],
    spacing_mm: Vec3,
    block_dims: [usize; 3],
    /// Per block: its interior voxels' codes are current.
    valid: Vec<bool>,
    /// Codes (only those of valid blocks' interiors are current).
    pub code: Vec<u16>,
}

/// Cells per side of a block (as the scalar path's).
const BLOCK: usize = crate::scalar::BLOCK;

impl NormalBuffer {
    /// A buffer for a volume of `dims` voxels with nothing computed yet.
    pub fn new(dims: [usize; 3], spacing_mm: Vec3) -> Self {
        let block_dims = dims.map(|d| (d.max(2) - 1).div_ceil(BLOCK));
        NormalBuffer {
            dims,
            spacing_mm,
            block_dims,
            valid: vec![false; block_dims.iter().product()],
            code: vec![FLAT; dims.iter().product()],
        }
    }

    /// Interior voxels of block `b` along axis `a`.
    fn interior(&self, b: usize, a: usize) -> (usize, usize) {
        let hi = if b + 1 == self.block_dims[a] { self.dims[a] - 1 } else { b * BLOCK + BLOCK - 1 };
        (b * BLOCK, hi)
    }

    /// Blocks (inclusive per axis) whose interiors hold a voxel of `v` (not empty).
    fn blocks_of(&self, v: &VoxelBox) -> ([usize; 3], [usize; 3]) {
        let bd = self.block_dims;
        let lo = [0, 1, 2].map(|a| (v.lo[a].max(0) as usize / BLOCK).min(bd[a] - 1));
        let hi = [0, 1, 2].map(|a| (v.hi[a].max(0) as usize / BLOCK).min(bd[a] - 1));
        (lo, hi)
    }

    /// Forgets the codes of the voxels of `region` (their values changed).
    pub fn invalidate(&mut self, region: &VoxelBox) {
        let r = region.intersect(&VoxelBox::whole(self.dims));
        if r.is_empty() {
            return;
        }
        let (lo, hi) = self.blocks_of(&r);
        let bd = self.block_dims;
        for bz in lo[2]..=hi[2] {
            for by in lo[1]..=hi[1] {
                for bx in lo[0]..=hi[0] {
                    self.valid[(bz * bd[1] + by) * bd[0] + bx] = false;
                }
            }
        }
    }

    /// Makes the codes current wherever a sample of a visible block (`visible`, per block,
    /// 1 = visible) reads them, for the visible blocks of `near` (voxels; the whole volume
    /// when `None`).
    pub fn ensure(&mut self, data: &[u8], visible: &[u8], near: Option<&VoxelBox>) {
        let bd = self.block_dims;
        let (lo, hi) = match near.map(|v| v.intersect(&VoxelBox::whole(self.dims))) {
            Some(v) if v.is_empty() => return,
            // A block reads its +1 neighbours' interiors: look one block further down.
            Some(v) => {
                let (lo, hi) = self.blocks_of(&v);
                (lo.map(|b| b.saturating_sub(1)), hi)
            }
            None => ([0; 3], bd.map(|b| b - 1)),
        };
        // Blocks whose interiors some visible block of [lo, hi] reads and that are stale.
        let mut todo: Vec<Vec<(usize, usize)>> = vec![Vec::new(); bd[2]];
        for bz in lo[2]..=hi[2] {
            for by in lo[1]..=hi[1] {
                for bx in lo[0]..=hi[0] {
                    if visible[(bz * bd[1] + by) * bd[0] + bx] == 0 {
                        continue;
                    }
                    for nz in bz..=(bz + 1).min(bd[2] - 1) {
                        for ny in by..=(by + 1).min(bd[1] - 1) {
                            for nx in bx..=(bx + 1).min(bd[0] - 1) {
                                let b = (nz * bd[1] + ny) * bd[0] + nx;
                                if !self.valid[b] {
                                    self.valid[b] = true;
                                    todo[nz].push((nx, ny));
                                }
                            }
                        }
                    }
                }
            }
        }
        if todo.iter().all(Vec::is_empty) {
            return;
        }
        // Each block row in z owns its interior planes: compute them in parallel.
        let (d, plane) = (self.dims, self.dims[0] * self.dims[1]);
        let inv = [self.spacing_mm.x, self.spacing_mm.y, self.spacing_mm.z].map(|sp| 1.0 / sp as f32);
        let z_ranges: Vec<(usize, usize)> = (0..bd[2]).map(|bz| self.interior(bz, 2)).collect();
        let xy: Vec<[(usize, usize); 2]> = (0..bd[0].max(bd[1]))
            .map(|b| [self.interior(b.min(bd[0] - 1), 0), self.interior(b.min(bd[1] - 1), 1)])
            .collect();
        let mut slabs: Vec<(usize, &mut [u16])> = Vec::with_capacity(bd[2]);
        let mut rest: &mut [u16] = &mut self.code;
        for (bz, &(z0, z1)) in z_ranges.iter().enumerate() {
            let (slab, tail) = std::mem::take(&mut rest).split_at_mut((z1 - z0 + 1) * plane);
            rest = tail;
            slabs.push((bz, slab));
        }
        for t in &mut todo {
            t.sort_unstable_by_key(|&(bx, by)| (by, bx));
        }
        slabs.into_par_iter().filter(|(bz, _)| !todo[*bz].is_empty()).for_each(|(bz, slab)| {
            let (z0, z1) = z_ranges[bz];
            let blocks = &todo[bz];
            let mut n = 0;
            while n < blocks.len() {
                // A run of neighbouring blocks along x: whole voxel rows at once.
                let (bx0, by) = blocks[n];
                let mut m = n + 1;
                while m < blocks.len() && blocks[m] == (bx0 + (m - n), by) {
                    m += 1;
                }
                let ((i0, _), (i1, _), (j0, j1)) = (xy[bx0][0], xy[bx0 + (m - n) - 1][0], xy[by][1]);
                let i1 = xy[bx0 + (m - n) - 1][0].1.max(i1);
                for k in z0..=z1 {
                    for j in j0..=j1 {
                        let out = &mut slab[(k - z0) * plane + j * d[0]..(k - z0) * plane + (j + 1) * d[0]];
                        row_codes(data, d, inv, j, k, i0, i1, out);
                    }
                }
                n = m;
            }
        });
    }

    /// Computes every voxel's code (tests and the reference use all of them).
    pub fn compute_all(&mut self, data: &[u8]) {
        let all = vec![1u8; self.valid.len()];
        self.valid.fill(false);
        self.ensure(data, &all, None);
    }
}

/// The codes of voxels `i0..=i1` of row (j, k) into `out` (the row), central differences
/// over 2 voxels (one-sided over 1 at the borders) in scalar units per mm.
fn row_codes(data: &[u8], d: [usize; 3], inv: [f32; 3], j: usize, k: usize, i0: usize, i1: usize, out: &mut [u16]) {
    let (kl, kh) = (k.saturating_sub(1), (k + 1).min(d[2] - 1));
    let fz = if kh > kl { inv[2] / (kh - kl) as f32 } else { 0.0 };
    let (jl, jh) = (j.saturating_sub(1), (j + 1).min(d[1] - 1));
    let fy = if jh > jl { inv[1] / (jh - jl) as f32 } else { 0.0 };
    let row = |jj: usize, kk: usize| &data[(kk * d[1] + jj) * d[0]..(kk * d[1] + jj + 1) * d[0]];
    let (c, ys, yn, zs, zn) = (row(j, k), row(jl, k), row(jh, k), row(j, kl), row(j, kh));
    let at = |i: usize, il: usize, ih: usize, fx: f32| {
        code_of([
            (c[ih] as f32 - c[il] as f32) * fx,
            (yn[i] as f32 - ys[i] as f32) * fy,
            (zn[i] as f32 - zs[i] as f32) * fz,
        ])
    };
    // Interior voxels share one x factor; the two border voxels are one-sided.
    let fx = inv[0] * 0.5;
    let (a, b) = (i0.max(1), i1.min(d[0] - 2));
    if a <= b {
        // Slices of the same length let the compiler drop the bounds checks.
        let (cl, ch, ysr, ynr, zsr, znr) =
            (&c[a - 1..b], &c[a + 1..=b + 1], &ys[a..=b], &yn[a..=b], &zs[a..=b], &zn[a..=b]);
        for (n, o) in out[a..=b].iter_mut().enumerate() {
            *o = code_of([
                (ch[n] as f32 - cl[n] as f32) * fx,
                (ynr[n] as f32 - ysr[n] as f32) * fy,
                (znr[n] as f32 - zsr[n] as f32) * fz,
            ]);
        }
    }
    for i in [0, d[0] - 1] {
        if (i0..=i1).contains(&i) {
            let (il, ih) = (i.saturating_sub(1), (i + 1).min(d[0] - 1));
            out[i] = if ih > il { at(i, il, ih, inv[0] / (ih - il) as f32) } else { at(i, il, ih, 0.0) };
        }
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

    /// The buffer's codes (a whole volume and a part updated) are the codes of
    /// [`gradient`], borders included, up to the rounding of one code.
    #[test]
    fn buffer_codes_are_the_gradients() {
        let dims = [9, 7, 5];
        let sp = Vec3::new(0.5, 1.0, 2.0);
        let mut data: Vec<u8> = (0..9 * 7 * 5).map(|i| ((i * 37 + i * i * 11) % 256) as u8).collect();
        let mut n = NormalBuffer::new(dims, sp);
        n.compute_all(&data);
        data[(2 * 7 + 3) * 9 + 4] = 255;
        let changed = VoxelBox { lo: [3, 2, 1], hi: [5, 4, 3] };
        n.invalidate(&changed.dilate_within(1, dims));
        let all = vec![1u8; 2 * 2]; // 2 x 2 x 1 blocks
        n.ensure(&data, &all, Some(&changed));
        for k in 0..5 {
            for j in 0..7 {
                for i in 0..9 {
                    let want = code_of(gradient(&data, dims, sp, i, j, k));
                    let got = n.code[(k * 7 + j) * 9 + i];
                    if want == FLAT || got == FLAT {
                        assert_eq!(got, want, "{i} {j} {k}");
                        continue;
                    }
                    let (a, b) = (decode(want), decode(got));
                    let dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
                    assert!(dot > 0.9995, "{i} {j} {k}: {a:?} vs {b:?}");
                }
            }
        }
    }
}
