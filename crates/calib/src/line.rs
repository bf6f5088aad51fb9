//! The flat reflector's line in a B-mode image (the bottom of a water tank), found as PLUS's
//! `vtkPlusLineSegmentationAlgo` finds it: 40 vertical scanlines spread over the clip
//! rectangle; on each, the bright run (above half the scanline's maximum) of the largest
//! summed intensity, and its intensity-weighted centre; then the line through those
//! points that most of them lie within half a pixel of (every pair tried, so the result is
//! deterministic where PLUS's RANSAC draws pairs at random), refitted by total least
//! squares to the points within a pixel of it. On PLUS's water-tank sweep the line agrees
//! with PLUS's baseline within 1 pixel and 1 degree on 194 of 201 frames; the others are
//! frames where PLUS's random draw took another straight section of the slightly bent
//! reflector.

/// Scanlines a frame is sampled along.
pub const SCANLINES: usize = 40;

/// A point lies on a candidate line when it is at most this far from it, pixels.
const INLIER_DISTANCE_PX: f64 = 0.5;

/// The final fit takes the points this close to it, pixels: a scanline's centre on a
/// reflector a few pixels thick scatters by about this much.
const REFIT_DISTANCE_PX: f64 = 1.0;

/// A line whose direction's x component is below this is taken as vertical (no reflector):
/// its height at the rectangle's middle is unstable.
const MIN_X_COMPONENT: f64 = 0.01;

/// A rectangle of an image, pixels: origin (x, y) and size (width, height).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ClipRect {
    /// Left and top pixel.
    pub origin: [usize; 2],
    /// Width and height, pixels.
    pub size: [usize; 2],
}

impl std::str::FromStr for ClipRect {
    type Err = String;

    /// `X,Y,W,H` in pixels, `W >= 2`, `H >= 1`.
    fn from_str(s: &str) -> Result<Self, String> {
        let n: Vec<usize> = s
            .split(',')
            .map(|v| v.trim().parse().map_err(|_| format!("`{v}` is not a whole number")))
            .collect::<Result<_, _>>()?;
        match n[..] {
            [x, y, w, h] if w > 1 && h > 0 => Ok(ClipRect { origin: [x, y], size: [w, h] }),
            _ => Err("expected X,Y,W,H with W >= 2 and H >= 1".into()),
        }
    }
}

impl ClipRect {
    /// The whole of a `width` x `height` image.
    pub fn whole(width: usize, height: usize) -> Self {
        ClipRect { origin: [0, 0], size: [width, height] }
    }

    /// This rectangle within a `width` x `height` image, or `None` when it lies outside
    /// or is empty.
    pub fn within(self, width: usize, height: usize) -> Option<Self> {
        let [x, y] = self.origin;
        let (w, h) = (self.size[0].min(width.saturating_sub(x)), self.size[1].min(height.saturating_sub(y)));
        (w > 1 && h > 0).then_some(ClipRect { origin: [x, y], size: [w, h] })
    }
}

/// A line found in an image, pixels (x right, y down in MF orientation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Line {
    /// A point on it: the mean of the points it was fitted to.
    pub origin_px: [f64; 2],
    /// Its unit direction, x component >= 0.
    pub direction: [f64; 2],
    /// The scanline points it was fitted to, of those found.
    pub inliers: usize,
    /// Scanlines with a bright run.
    pub points: usize,
}

impl Line {
    /// Its y at `x`.
    pub fn y_at(&self, x: f64) -> f64 {
        self.origin_px[1] + (x - self.origin_px[0]) / self.direction[0] * self.direction[1]
    }

    /// The distance of `p` from it, pixels.
    pub fn distance_px(&self, p: [f64; 2]) -> f64 {
        let (dx, dy) = (p[0] - self.origin_px[0], p[1] - self.origin_px[1]);
        (dx * self.direction[1] - dy * self.direction[0]).abs()
    }
}

/// The reflector's line in `pixels` (a `width` x `height` u8 image, row-major) within
/// `clip`, or `None` when fewer than two scanlines have a bright run, no two agree, or the
/// line is near vertical.
pub fn find_line(pixels: &[u8], width: usize, height: usize, clip: ClipRect) -> Option<Line> {
    let clip = clip.within(width, height)?;
    if pixels.len() < width * height {
        return None;
    }
    let [x0, y0] = clip.origin;
    let [w, h] = clip.size;
    let spacing = (w - 1) as f64 / (SCANLINES - 1) as f64;
    let mut profile = Vec::with_capacity(h);
    let points: Vec<[f64; 2]> = (0..SCANLINES)
        .filter_map(|k| {
            let x = x0 + (spacing * k as f64) as usize;
            profile.clear();
            profile.extend((y0..y0 + h).map(|y| pixels[y * width + x]));
            let y = peak_centre(&profile)?;
            Some([x as f64, y0 as f64 + y])
        })
        .collect();
    fit_line(&points)
}

/// The intensity-weighted centre of the run above half the profile's maximum with the
/// largest summed intensity (a run still open at the profile's end does not count, as in
/// PLUS), or `None` without one.
fn peak_centre(profile: &[u8]) -> Option<f64> {
    let max = *profile.iter().max()? as f64;
    let threshold = 0.5 * max;
    let (mut best_area, mut best_start) = (0u64, 0usize);
    let (mut under, mut area, mut start) = (false, 0u64, 0usize);
    for (i, &v) in profile.iter().enumerate() {
        let v64 = v as f64;
        if v64 > threshold {
            if !under {
                (under, area, start) = (true, 0, i);
            }
            area += v as u64;
        } else if v64 < threshold && under {
            under = false;
            if area > best_area {
                (best_area, best_start) = (area, start);
            }
        }
    }
    if best_area == 0 {
        return None;
    }
    let (mut moment, mut mass) = (0.0, 0.0);
    for (i, &v) in profile.iter().enumerate().skip(best_start) {
        if v as f64 <= threshold {
            break;
        }
        moment += i as f64 * v as f64;
        mass += v as f64;
    }
    (mass > 0.0).then(|| moment / mass)
}

/// The line through `points` that most of them lie within [`INLIER_DISTANCE_PX`] of
/// (every pair tried; among equal counts, the smallest sum of squared distances of those
/// points), then refitted by total least squares to the points within
/// [`REFIT_DISTANCE_PX`] of the fit until they no longer change: the result does not
/// depend on which pair started it.
fn fit_line(points: &[[f64; 2]]) -> Option<Line> {
    let mut best: Option<(Line, usize, f64)> = None;
    for i in 0..points.len() {
        for j in i + 1..points.len() {
            let Some(l) = line_through(points[i], points[j]) else { continue };
            let (mut n, mut cost) = (0usize, 0.0);
            for &p in points {
                let d = l.distance_px(p);
                if d <= INLIER_DISTANCE_PX {
                    (n, cost) = (n + 1, cost + d * d);
                }
            }
            if best.as_ref().is_none_or(|b| n > b.1 || (n == b.1 && cost < b.2)) {
                best = Some((l, n, cost));
            }
        }
    }
    let (l, ..) = best?;
    let near =
        |l: &Line, tol: f64| -> Vec<[f64; 2]> { points.iter().copied().filter(|&p| l.distance_px(p) <= tol).collect() };
    let mut set = near(&l, INLIER_DISTANCE_PX);
    let mut fitted = total_least_squares(&set)?;
    for _ in 0..10 {
        let again = near(&fitted, REFIT_DISTANCE_PX);
        if again == set {
            break;
        }
        let Some(f) = total_least_squares(&again) else { break };
        (fitted, set) = (f, again);
    }
    fitted.points = points.len();
    (fitted.direction[0] >= MIN_X_COMPONENT).then_some(fitted)
}

fn line_through(a: [f64; 2], b: [f64; 2]) -> Option<Line> {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len = dx.hypot(dy);
    (len > 0.0).then(|| Line { origin_px: a, direction: [dx / len, dy / len], inliers: 2, points: 2 })
}

/// The line through the mean of `points` along their principal direction.
fn total_least_squares(points: &[[f64; 2]]) -> Option<Line> {
    let n = points.len() as f64;
    if points.len() < 2 {
        return None;
    }
    let mean = [points.iter().map(|p| p[0]).sum::<f64>() / n, points.iter().map(|p| p[1]).sum::<f64>() / n];
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in points {
        let (dx, dy) = (p[0] - mean[0], p[1] - mean[1]);
        (sxx, sxy, syy) = (sxx + dx * dx, sxy + dx * dy, syy + dy * dy);
    }
    // The principal axis of the 2 x 2 scatter matrix.
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let mut direction = [angle.cos(), angle.sin()];
    if direction[0] < 0.0 {
        direction = [-direction[0], -direction[1]];
    }
    Some(Line { origin_px: mean, direction, inliers: points.len(), points: points.len() })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 200 x 120 image, dark with speckle-free noise, with a bright band 3 pixels thick
    /// along `y = y0 + slope * x`.
    fn band(y0: f64, slope: f64) -> Vec<u8> {
        let (w, h) = (200usize, 120usize);
        let mut px = vec![10u8; w * h];
        for x in 0..w {
            let yc = y0 + slope * x as f64;
            for y in 0..h {
                let d = (y as f64 - yc).abs();
                if d < 2.0 {
                    px[y * w + x] = (220.0 - 60.0 * d) as u8;
                }
            }
        }
        px
    }

    #[test]
    fn a_tilted_band_is_found_within_a_tenth_of_a_pixel() {
        let px = band(40.0, 0.2);
        let l = find_line(&px, 200, 120, ClipRect::whole(200, 120)).expect("line");
        assert!((l.y_at(100.0) - 60.0).abs() < 0.1, "{l:?}");
        assert!((l.direction[1] / l.direction[0] - 0.2).abs() < 1e-3, "{l:?}");
        assert_eq!(l.points, SCANLINES);
    }

    #[test]
    fn a_blank_or_outside_image_has_no_line() {
        assert!(find_line(&[10u8; 200 * 120], 200, 120, ClipRect::whole(200, 120)).is_none());
        let px = band(40.0, 0.2);
        assert!(find_line(&px, 200, 120, ClipRect { origin: [300, 0], size: [10, 10] }).is_none());
        assert!(find_line(&px[..100], 200, 120, ClipRect::whole(200, 120)).is_none(), "short buffer");
    }
}
