//! The paper's forward mapping (section 2.1, figure 5): each pixel is spread over the
//! voxels around it with an anisotropic octahedral kernel attached to the slice (long axis
//! along the elevation direction), its coefficients computed for each slice orientation;
//! a weight accumulator normalises the result and an age buffer decides how a re-sweep
//! mixes with what is already there (update policies).

use rayon::prelude::*;

use geom::{Vec3, VoxelBox};

use crate::plus::ImageMask;
use crate::{Frame, Grid, ReconBuffer, Sample};

/// How a new frame's contribution mixes with older data in a voxel (paper section 1.3).
/// Stored as `{"weighted-average": {"half_life_frames": 64.0}}`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum UpdatePolicy {
    /// "Complete replace": a voxel last written more than `stale_after_frames` frames ago
    /// is cleared before the new contribution, so a re-sweep replaces the old sweep.
    CompleteReplace {
        /// Frames after which data count as stale.
        stale_after_frames: u32,
    },
    /// "Replace by weighted average": old contributions are down-weighted by
    /// `2^(-age / half_life_frames)` before the new one is added (infinite = plain mean).
    WeightedAverage {
        /// Frames after which old data weigh half.
        half_life_frames: f32,
    },
}

impl Default for UpdatePolicy {
    fn default() -> Self {
        UpdatePolicy::WeightedAverage { half_life_frames: 64.0 }
    }
}

/// The octahedral kernel: `w = 1 - |u|/a - |v|/b - |e|/c` for offsets (u, v, e) along the
/// slice's lateral, axial and elevation axes, with half-widths a, b, c.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OctahedralKernel {
    /// Full widths (lateral, axial, elevation), mm. The paper: about 3 x 3 x 6.
    pub size_mm: [f64; 3],
    /// Pixels averaged per kernel sample along each image axis (0 = choose so samples are
    /// at most half a voxel apart). A speed/accuracy knob; `bench recon` measures it.
    pub pixel_stride: usize,
}

impl Default for OctahedralKernel {
    fn default() -> Self {
        OctahedralKernel { size_mm: [3.0, 3.0, 6.0], pixel_stride: 0 }
    }
}

/// The update policy, ready per frame: the weighted average's decay `2^(-dt / half_life)`
/// tabled for the ages a sweep meets (the same `exp2` of the same operands, so the same
/// bits), computed beyond them.
#[derive(Debug)]
pub(crate) struct Decay {
    /// Clear data older than this many frames ("complete replace").
    stale_after_frames: Option<u32>,
    /// The weighted average's half-life, when finite and positive (else no decay).
    half_life_frames: Option<f32>,
    table: Vec<f32>,
}

/// What [`Decay::apply`] does, for a kernel that ages several voxels at once.
#[derive(Clone, Copy, Debug)]
pub(crate) enum DecayLanes<'a> {
    /// Nothing: the accumulators keep their sums.
    None,
    /// Voxels written more than this many frames ago are cleared.
    Stale(u32),
    /// The factor of age `dt` is `table[dt]` (the ages past the table are computed:
    /// such a voxel takes [`Decay::apply`]).
    Table(&'a [f32]),
}

/// Ages (frames) whose decay [`Decay`] tables.
const DECAY_TABLE_FRAMES: u32 = 1024;

impl Decay {
    /// The policy, tabled.
    pub(crate) fn new(policy: UpdatePolicy) -> Self {
        let (stale_after_frames, half_life_frames) = match policy {
            UpdatePolicy::CompleteReplace { stale_after_frames } => (Some(stale_after_frames), None),
            UpdatePolicy::WeightedAverage { half_life_frames } => {
                (None, (half_life_frames.is_finite() && half_life_frames > 0.0).then_some(half_life_frames))
            }
        };
        let table =
            half_life_frames.map_or(Vec::new(), |h| (0..DECAY_TABLE_FRAMES).map(|dt| Self::factor(dt, h)).collect());
        Decay { stale_after_frames, half_life_frames, table }
    }

    #[inline]
    fn factor(dt: u32, half_life_frames: f32) -> f32 {
        (-(dt as f32) / half_life_frames).exp2()
    }

    /// The policy as lanes of voxels take it ([`DecayLanes`]).
    pub(crate) fn lanes(&self) -> DecayLanes<'_> {
        match (self.stale_after_frames, self.half_life_frames) {
            (Some(stale), _) => DecayLanes::Stale(stale),
            (None, Some(_)) => DecayLanes::Table(&self.table),
            (None, None) => DecayLanes::None,
        }
    }

    /// Ages the accumulators of a voxel last written `dt` frames ago.
    #[inline]
    fn apply(&self, dt: u32, sum: &mut f32, weight: &mut f32) {
        if let Some(stale) = self.stale_after_frames {
            if dt > stale {
                *sum = 0.0;
                *weight = 0.0;
            }
        } else if let Some(h) = self.half_life_frames {
            let f = match self.table.get(dt as usize) {
                Some(f) => *f,
                None => Self::factor(dt, h),
            };
            *sum *= f;
            *weight *= f;
        }
    }
}

/// Adds `w * value` to a voxel, applying the update policy on the first touch by frame
/// `tag` (= frame number + 1; 0 means never written).
#[inline]
pub(crate) fn accumulate(
    decay: &Decay,
    tag: u32,
    value: f32,
    w: f32,
    sum: &mut f32,
    weight: &mut f32,
    age: &mut u32,
    acc: &mut u16,
) {
    if *age != tag {
        if *age != 0 {
            decay.apply(tag.saturating_sub(*age), sum, weight);
        }
        *age = tag;
        *acc = acc.saturating_add(1);
    }
    *sum += w * value;
    *weight += w;
}

/// Below this accumulated weight a voxel keeps its previous value (no division by ~0).
pub const MIN_WEIGHT: f32 = 1e-20;

/// A voxel's value from its accumulators (`sum / weight`, rounded), or `None` below
/// [`MIN_WEIGHT`] (the voxel keeps its value).
#[inline]
pub(crate) fn normalised<T: Sample>(sum: f32, weight: f32) -> Option<T> {
    (weight > MIN_WEIGHT).then(|| T::from_f32_nearest(sum / weight))
}

/// Recomputes the values of `region` from the accumulators (`sum / weight`, rounded),
/// its z-planes split into up to `threads` slabs done in parallel.
pub(crate) fn normalise<T: Sample>(buffer: &mut ReconBuffer<T>, region: &VoxelBox, threads: usize) {
    if region.is_empty() {
        return;
    }
    let g = buffer.grid;
    let (nx, ny) = (g.dims[0], g.dims[1]);
    let plane = nx * ny;
    let (zlo, zhi) = (region.lo[2] as usize, region.hi[2] as usize + 1);
    let step = (zhi - zlo).div_ceil(threads.max(1)) * plane;
    let r = zlo * plane..zhi * plane;
    let (sum, weight) = (&buffer.sum[r.clone()], &buffer.weight[r.clone()]);
    let slab = |(values, (sum, weight)): (&mut [T], (&[f32], &[f32]))| {
        for k in 0..values.len() / plane {
            for j in region.lo[1] as usize..=region.hi[1] as usize {
                let row = k * plane + j * nx;
                for o in row + region.lo[0] as usize..=row + region.hi[0] as usize {
                    if let Some(v) = normalised(sum[o], weight[o]) {
                        values[o] = v;
                    }
                }
            }
        }
    };
    let parts: Vec<_> = buffer.values[r].chunks_mut(step).zip(sum.chunks(step).zip(weight.chunks(step))).collect();
    if parts.len() == 1 {
        parts.into_iter().for_each(slab);
    } else {
        parts.into_par_iter().for_each(slab);
    }
}

/// Mutable z-slab of the kernel accumulators and values, owned by one thread.
pub(crate) struct KernelPart<'a, T> {
    pub z0: i64,
    pub z1: i64,
    pub values: &'a mut [T],
    pub sum: &'a mut [f32],
    pub weight: &'a mut [f32],
    pub age: &'a mut [u32],
    pub acc: &'a mut [u16],
}

/// Splits the accumulators of z-planes `[zlo, zhi)` into up to `slabs` slabs and runs
/// `f` on each in parallel (on the current rayon pool).
pub(crate) fn for_each_part<T: Sample>(
    buffer: &mut ReconBuffer<T>,
    zlo: usize,
    zhi: usize,
    slabs: usize,
    f: impl Fn(&mut KernelPart<'_, T>) + Sync,
) {
    if zhi <= zlo {
        return;
    }
    let plane = buffer.grid.dims[0] * buffer.grid.dims[1];
    let step = (zhi - zlo).div_ceil(slabs.max(1)) * plane;
    let r = zlo * plane..zhi * plane;
    let mut parts: Vec<KernelPart<'_, T>> = buffer.sum[r.clone()]
        .chunks_mut(step)
        .zip(buffer.weight[r.clone()].chunks_mut(step))
        .zip(buffer.age[r.clone()].chunks_mut(step))
        .zip(buffer.acc[r.clone()].chunks_mut(step))
        .zip(buffer.values[r].chunks_mut(step))
        .enumerate()
        .map(|(n, ((((sum, weight), age), acc), values))| {
            let z0 = (zlo + n * step / plane) as i64;
            KernelPart { z0, z1: z0 + (sum.len() / plane) as i64, values, sum, weight, age, acc }
        })
        .collect();
    if parts.len() == 1 {
        f(&mut parts[0]);
    } else {
        parts.par_iter_mut().for_each(&f);
    }
}

/// Orthonormal slice axes (lateral, axial, elevation) of a frame in the reference frame.
pub(crate) fn slice_axes(frame_pose: &geom::Mat4) -> [Vec3; 3] {
    let lat = frame_pose.column(0).normalized();
    let ax = frame_pose.column(1);
    let ax = (ax - lat * ax.dot(lat)).normalized();
    [lat, ax, lat.cross(ax)]
}

/// Spreads one frame with the octahedral kernel. Returns the voxels touched.
pub(crate) fn splat_frame<T: Sample>(
    buffer: &mut ReconBuffer<T>,
    frame: &Frame<'_, T>,
    kernel: &OctahedralKernel,
    mask: &ImageMask,
    decay: &Decay,
    threads: usize,
) -> VoxelBox {
    debug_assert_eq!(buffer.sum.len(), buffer.grid.voxel_count(), "the reconstructor allocates them");
    let grid: Grid = buffer.grid;
    let pose = frame.reference_from_image;
    let axes = slice_axes(&pose);
    let half = kernel.size_mm.map(|s| (s * 0.5).max(1e-6));
    let pitch = pose.column(0).length().min(pose.column(1).length()).max(1e-9);
    let min_spacing = grid.spacing_mm.x.min(grid.spacing_mm.y).min(grid.spacing_mm.z);
    let stride = if kernel.pixel_stride > 0 {
        kernel.pixel_stride
    } else {
        ((min_spacing / (2.0 * pitch)).floor() as usize).max(1)
    };
    // Kernel-frame coefficients per voxel step: offset/half-width along each slice axis.
    let coef: [Vec3; 3] = [0, 1, 2].map(|a| axes[a] * (1.0 / half[a]));
    let step: [[f32; 3]; 3] = [0, 1, 2].map(|g| [0, 1, 2].map(|a| (coef[a].get(g) * grid.spacing_mm.get(g)) as f32));
    // Half-extent of the rotated octahedron along each reference axis.
    let reach = Vec3::from_array([0, 1, 2].map(|g| (0..3).map(|a| half[a] * axes[a].get(g).abs()).fold(0.0, f64::max)));
    let prepared = crate::plus::PreparedMask::new(mask, frame.width, frame.height);
    let clip = prepared.clip();
    let fan = prepared.has_fan();
    // Kernel samples: block means of stride x stride valid pixels.
    let mut samples: Vec<(Vec3, f32)> = Vec::new();
    let mut by = clip[2];
    while by <= clip[3] {
        let mut bx = clip[0];
        while bx <= clip[1] {
            let (mut s, mut n, mut cx, mut cy) = (0f64, 0u32, 0f64, 0f64);
            for j in by..(by + stride as i64).min(clip[3] + 1) {
                for i in bx..(bx + stride as i64).min(clip[1] + 1) {
                    if fan && !prepared.contains(i, j) {
                        continue;
                    }
                    s += frame.pixels[j as usize * frame.width + i as usize].to_f64();
                    cx += i as f64;
                    cy += j as f64;
                    n += 1;
                }
            }
            if n > 0 {
                let nf = n as f64;
                samples.push((pose.transform_point(Vec3::new(cx / nf, cy / nf, 0.0)), (s / nf) as f32));
            }
            bx += stride as i64;
        }
        by += stride as i64;
    }
    let mut touched = VoxelBox::EMPTY;
    for (p, _) in &samples {
        let b = grid.voxels_within(*p - reach, *p + reach);
        if !b.is_empty() {
            touched = touched.union(&b);
        }
    }
    if touched.is_empty() {
        return touched;
    }
    let tag = crate::buffer::age_tag(frame.number);
    let (nx, ny) = (grid.dims[0], grid.dims[1]);
    let (zlo, zhi) = (touched.lo[2] as usize, touched.hi[2] as usize + 1);
    for_each_part(buffer, zlo, zhi, threads, |part| {
        for (p, value) in &samples {
            let b = grid.voxels_within(*p - reach, *p + reach);
            let (k0, k1) = (b.lo[2].max(part.z0), b.hi[2].min(part.z1 - 1));
            if b.is_empty() || k0 > k1 {
                continue;
            }
            // Kernel coordinates of voxel (b.lo.x, b.lo.y, k0) relative to the sample.
            let d0 = grid.voxel_centre(b.lo[0] as usize, b.lo[1] as usize, k0 as usize) - *p;
            let base = [0, 1, 2].map(|a| d0.dot(coef[a]) as f32);
            for k in k0..=k1 {
                let dk = (k - k0) as f32;
                for j in b.lo[1]..=b.hi[1] {
                    let dj = (j - b.lo[1]) as f32;
                    let row = ((k - part.z0) as usize * ny + j as usize) * nx;
                    let mut c = [0, 1, 2].map(|a| base[a] + dj * step[1][a] + dk * step[2][a]);
                    for i in b.lo[0]..=b.hi[0] {
                        let w = 1.0 - c[0].abs() - c[1].abs() - c[2].abs();
                        if w > 0.0 {
                            let o = row + i as usize;
                            accumulate(
                                decay,
                                tag,
                                *value,
                                w,
                                &mut part.sum[o],
                                &mut part.weight[o],
                                &mut part.age[o],
                                &mut part.acc[o],
                            );
                        }
                        c[0] += step[0][0];
                        c[1] += step[0][1];
                        c[2] += step[0][2];
                    }
                }
            }
        }
    });
    normalise(buffer, &touched, threads);
    touched
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn policies() {
        let (mut s, mut w, mut age, mut acc) = (0f32, 0f32, 0u32, 0u16);
        let replace = &Decay::new(UpdatePolicy::CompleteReplace { stale_after_frames: 5 });
        accumulate(replace, 1, 100.0, 1.0, &mut s, &mut w, &mut age, &mut acc);
        accumulate(replace, 2, 50.0, 1.0, &mut s, &mut w, &mut age, &mut acc);
        assert_eq!(s / w, 75.0, "recent frames average");
        accumulate(replace, 20, 10.0, 0.5, &mut s, &mut w, &mut age, &mut acc);
        assert_eq!(s / w, 10.0, "stale data replaced");
        assert_eq!(acc, 3);
        let avg = &Decay::new(UpdatePolicy::WeightedAverage { half_life_frames: 1.0 });
        let (mut s, mut w, mut age, mut acc) = (0f32, 0f32, 0u32, 0u16);
        accumulate(avg, 1, 100.0, 1.0, &mut s, &mut w, &mut age, &mut acc);
        accumulate(avg, 2, 40.0, 1.0, &mut s, &mut w, &mut age, &mut acc);
        // Old weight halves: (50 + 40) / 1.5 = 60.
        assert!((s / w - 60.0).abs() < 1e-4);
    }

    /// The tabled decay is the formula's, bit for bit, inside the table and beyond it.
    #[test]
    fn tabled_decay_equals_the_formula() {
        for half_life_frames in [0.7f32, 1.0, 64.0, 1e6] {
            let d = Decay::new(UpdatePolicy::WeightedAverage { half_life_frames });
            for dt in (0..3000).chain([u32::MAX - 1, u32::MAX]) {
                let (mut s, mut w) = (3.25f32, 1.5f32);
                d.apply(dt, &mut s, &mut w);
                let f = (-(dt as f32) / half_life_frames).exp2();
                assert_eq!((s.to_bits(), w.to_bits()), ((3.25 * f).to_bits(), (1.5 * f).to_bits()), "dt {dt}");
            }
        }
        for half_life_frames in [f32::INFINITY, 0.0, -1.0, f32::NAN] {
            let (mut s, mut w) = (3.25f32, 1.5f32);
            Decay::new(UpdatePolicy::WeightedAverage { half_life_frames }).apply(77, &mut s, &mut w);
            assert_eq!((s, w), (3.25, 1.5), "no decay for a half-life of {half_life_frames}");
        }
    }
}
