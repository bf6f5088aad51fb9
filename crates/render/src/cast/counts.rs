//! What a direct cast computes, counted: the benchmarks' samples taken, by a pass of its
//! own through the same packets and one-ray casts, so the render's loops carry no counter.

use geom::Grid;
use rayon::prelude::*;

use super::{cast_pixel_counted, fixed_ray_with, packet, CompositeMode, ScalarScene, TILE};
use crate::lanes;
use crate::spans::RaySpans;

/// The samples inside the volume on the rays of `spans` and those a direct cast computes:
/// in packets where [`packet::packets_pay`] chooses them (every sample of a lane's span up
/// to the packet's last step), one ray at a time elsewhere. A pass of its own, so the
/// render's loops carry no counter.
pub(crate) fn count_samples(scene: &ScalarScene<'_>, spans: &RaySpans, grid: &Grid, mode: CompositeMode) -> (u64, u64) {
    let w = spans.width;
    let s = grid.spacing_mm;
    let (origin, inv_s) = (grid.origin_mm, [1.0 / s.x, 1.0 / s.y, 1.0 / s.z]);
    let packets = packet::packets_pay(scene, mode);
    let mip_bound = packet::MipBound::for_packets(packets, mode, scene);
    let how = packet::PacketMode { mode, mip_bound: mip_bound.as_ref() };
    let in_box = spans.count.iter().map(|&n| u64::from(n)).sum();
    let taken = (0..spans.height)
        .into_par_iter()
        .map(|y| {
            let mut taken = 0u64;
            let mut count = |m: usize| taken += m as u64;
            for x0 in (0..w).step_by(TILE) {
                let m = TILE.min(w - x0);
                let p0 = y * w + x0;
                if packets {
                    let at = |j: usize| (p0 + j).min(p0 + m - 1);
                    let rays = std::array::from_fn(|j| fixed_ray_with(spans, at(j), origin, inv_s));
                    let n = std::array::from_fn(|j| if j < m { spans.count[at(j)] } else { 0 });
                    packet::cast_packet(lanes::Wide, scene, how, &rays, &n, m, &mut count);
                    continue;
                }
                for p in p0..p0 + m {
                    let ray = fixed_ray_with(spans, p, origin, inv_s);
                    cast_pixel_counted(lanes::Wide, scene, mode, &ray, spans.count[p], &mut count);
                }
            }
            taken
        })
        .sum();
    (in_box, taken)
}
