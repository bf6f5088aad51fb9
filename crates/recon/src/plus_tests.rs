//! PLUS's paste against brute force and its own per-pixel walk: the exact row ranges,
//! row segments under clip and fan, and nearest neighbour by runs.

use super::*;
use crate::Grid;
use geom::Mat4;

/// The exact row ranges FULL walks equal a brute-force test of every i.
#[test]
fn affine_ranges_equal_brute_force() {
    let mut s = 99u64;
    let mut rnd = |m: i64| {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((s >> 33) as i64 % (2 * m + 1)) - m
    };
    for _ in 0..20_000 {
        let (base, d) = (rnd(100_000), rnd(3_000));
        let (lo, hi) = {
            let (a, b) = (rnd(200_000), rnd(200_000));
            if rnd(10) == 0 {
                (b, a)
            } else {
                (a.min(b), a.max(b))
            }
        };
        let (a, b) = affine_range(base, d, (lo, hi));
        for i in -400..=400i64 {
            let inside = (lo..=hi).contains(&(base + i * d));
            assert_eq!(inside, a <= i && i <= b, "base {base} d {d} [{lo}, {hi}] i {i}: got [{a}, {b}]");
        }
    }
    assert_eq!(floor_div(-7, 2), -4);
    assert_eq!(floor_div(7, -2), -4);
    assert_eq!(floor_div(-8, 2), -4);
}

/// The per-pixel FULL nearest-neighbour walk (what `paste_nn_full` did before runs):
/// one part, every pixel through `for_each_pixel` and [`nn_update`].
fn nn_full_per_pixel<T: Sample>(buffer: &mut ReconBuffer<T>, frame: &Frame<'_, T>, params: &PlusPaste) {
    let grid = buffer.grid;
    let m = grid.voxel_from_reference().mul_mat(&frame.reference_from_image).m;
    let q = m.map(|row| row.map(|x| (x * 16384.0).round_ties_even() as i64));
    let dims = grid.dims.map(|d| d as i64);
    let clip = params.mask.clip_extent(frame.width, frame.height);
    let (width, height, pixels) = (frame.width, frame.height, frame.pixels);
    let ctx = Ctx { p: params, dims, m, q, clip, width, height, pixels };
    let lim = [0, 1, 2].map(|a| (-8192, dims[a] * ONE - 8193));
    ctx.for_each_pixel(lim, |i, j, _, vq| {
        let input = pixels[(j * width as i64 + i) as usize];
        if ctx.rejected(input) {
            return;
        }
        let idx = vq.map(|c| (c + 8192) >> 14);
        let o = ((idx[2] * dims[1] + idx[1]) * dims[0] + idx[0]) as usize;
        nn_update(params.compounding, false, input, &mut buffer.values[o], &mut buffer.acc[o]);
    });
}

/// A run folded into a voxel equals [`nn_update`] pixel by pixel, from counts of none,
/// one and 254 / 255 whole hits, saturated, and not whole, through the count's
/// saturation, for each compounding, with and without rejection.
#[test]
fn nn_run_equals_the_updates_in_turn() {
    let mut s = 7u64;
    let inputs: Vec<u8> = (0..600)
        .map(|k| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            match k % 5 {
                0 => 255,
                1 => 0,
                _ => (s >> 56) as u8,
            }
        })
        .collect();
    for acc0 in [0u16, 256, 512, 65024, 65280, 65535, 100, 65279] {
        for out0 in [0u8, 1, 128, 254, 255] {
            for len in [0, 1, 2, 3, 17, 254, 255, 256, 257, 600] {
                for threshold in [None, Some(30.0)] {
                    let run = &inputs[..len];
                    let check = |mode: Compounding, got: (u8, u16)| {
                        let (mut v, mut a) = (out0, acc0);
                        for &x in run.iter().filter(|&&x| threshold.is_none_or(|t| x as f64 >= t)) {
                            nn_update(mode, false, x, &mut v, &mut a);
                        }
                        assert_eq!(got, (v, a), "{mode:?} acc {acc0} out {out0} len {len} threshold {threshold:?}");
                    };
                    let (mut v, mut a) = (out0, acc0);
                    nn_run::<u8, MEAN>(run, threshold, &mut v, &mut a);
                    check(Compounding::Mean, (v, a));
                    let (mut v, mut a) = (out0, acc0);
                    nn_run::<u8, LATEST>(run, threshold, &mut v, &mut a);
                    check(Compounding::Latest, (v, a));
                    let (mut v, mut a) = (out0, acc0);
                    nn_run::<u8, MAXIMUM>(run, threshold, &mut v, &mut a);
                    check(Compounding::Maximum, (v, a));
                }
            }
        }
    }
}

/// FULL nearest neighbour by runs equals the per-pixel walk voxel for voxel (values
/// and counts), for each compounding, u8 and u16, with and without pixel rejection, a
/// clip rectangle and a fan, pixels much finer than voxels (long runs; the counts
/// saturate within a frame) and coarser, poses along and across the grid axes, and
/// 1 to 3 threads.
#[test]
fn nn_full_runs_equal_the_per_pixel_walk() {
    fn check<T: Sample>(pixel_of: impl Fn(usize) -> T) {
        let grid =
            Grid::new(geom::Vec3::new(-0.3, 0.2, -0.1), geom::Vec3::new(1.0, 1.0, 1.0), [19, 17, 15]).expect("grid");
        let (w, h) = (61, 47);
        let pixels: Vec<T> = (0..w * h).map(&pixel_of).collect();
        let masks = [
            ImageMask::default(),
            ImageMask {
                clip_origin: [3, 2],
                clip_size: [50, 40],
                fan: Some(FanMask {
                    angles_deg: [-35.0, 40.0],
                    origin_pixel: [30.0, -4.0],
                    radius_start_pixel: 9.0,
                    radius_stop_pixel: 48.0,
                }),
            },
        ];
        let poses = [
            (0.05, geom::Vec3::new(1.0, 0.0, 0.0), geom::Vec3::new(0.0, 1.0, 0.0)),
            (0.21, geom::Vec3::new(1.0, 0.3, 0.2), geom::Vec3::new(-0.2, 0.4, 1.0)),
            (1.7, geom::Vec3::new(0.5, -1.0, 0.3), geom::Vec3::new(0.1, 0.2, -1.0)),
        ];
        for compounding in [Compounding::Latest, Compounding::Mean, Compounding::Maximum] {
            for mask in &masks {
                for threshold in [None, Some(40.0)] {
                    let params = PlusPaste {
                        interpolation: Interpolation::NearestNeighbor,
                        optimization: Optimization::Full,
                        compounding,
                        mask: *mask,
                        pixel_rejection_threshold: threshold,
                    };
                    for threads in 1..=3 {
                        let mut want = ReconBuffer::<T>::new(grid).expect("buffer");
                        let mut got = want.clone();
                        for (n, (pitch, x_axis, y_axis)) in poses.iter().cycle().take(7).enumerate() {
                            let x_axis = x_axis.normalized();
                            let y_axis = (*y_axis - x_axis * y_axis.dot(x_axis)).normalized();
                            let nrm = x_axis.cross(y_axis);
                            let origin = geom::Vec3::new(1.2 + n as f64, 2.3, 3.1 + 0.7 * n as f64);
                            let pose = Mat4::from_axes(x_axis * *pitch, y_axis * *pitch, nrm * *pitch, origin);
                            let f = Frame {
                                number: n as u64,
                                width: w,
                                height: h,
                                pixels: &pixels,
                                reference_from_image: pose,
                            };
                            nn_full_per_pixel(&mut want, &f, &params);
                            paste_frame(&mut got, &f, &params, threads).expect("paste");
                            let what = format!("{compounding:?} threshold {threshold:?} threads {threads} frame {n}");
                            assert!(want.acc == got.acc, "counts differ: {what}");
                            assert!(want.values.iter().zip(&got.values).all(|(a, b)| a == b), "values differ: {what}");
                        }
                        if compounding == Compounding::Mean {
                            // 255 whole hits: the count PLUS's MEAN stops at.
                            assert!(want.acc.contains(&65280), "some counts saturate");
                        }
                    }
                }
            }
        }
    }
    check::<u8>(|k| ((k * 7919 + k / 61 * 31) % 256) as u8);
    check::<u16>(|k| ((k * 7919 + k / 61 * 31) % 65536) as u16);
}

#[test]
fn row_segments_clip_and_fan() {
    let mut p = ImageMask { clip_origin: [2, 1], clip_size: [5, 3], fan: None };
    let clip = p.clip_extent(10, 10);
    assert_eq!(clip, [2, 7, 1, 4], "both ends inclusive");
    assert_eq!(row_segments(&p, clip, 10, 0)[0], (0, -1));
    assert_eq!(row_segments(&p, clip, 10, 1)[0], (2, 7));
    p.clip_size = [0, 0];
    p.fan = Some(FanMask {
        angles_deg: [-45.0, 45.0],
        origin_pixel: [50.0, 0.0],
        radius_start_pixel: 10.0,
        radius_stop_pixel: 40.0,
    });
    let clip = p.clip_extent(100, 100);
    // Row 20: angular edges 30..70 shrink by one; inner radius skips |x-50| < sqrt(0) -> none.
    let s = row_segments(&p, clip, 100, 20);
    assert_eq!(s[0], (31, 69));
    // Row 5: angular range 46..54 lies inside the inner radius skip [43, 57]: empty.
    let s = row_segments(&p, clip, 100, 5);
    assert!(s.iter().all(|(a, b)| a > b), "{s:?}");
    // Row 9: angular 42..58; skip = [ceil(50-sqrt(19)+1), floor(50+sqrt(19)-1)] = [47, 53].
    let s = row_segments(&p, clip, 100, 9);
    assert_eq!(s, [(42, 46), (54, 58)]);
    // Row 45 is beyond the outer radius.
    assert!(row_segments(&p, clip, 100, 45).iter().all(|(a, b)| a > b));
}
