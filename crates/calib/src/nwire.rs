//! N-wire segmentation: the wires' crossings of a B-mode image, as PLUS's
//! `PlusFidSegmentation` finds candidate dots — within the clip rectangle, structures
//! longer than a bar (2 x `bar` + 1 pixels at 0, 45, 90 and 135 degrees) removed by a
//! white top-hat per direction, an opening by a disc, pixels below `threshold` of the
//! range dropped, 8-connected clusters, each a dot at its intensity-weighted centre with
//! its summed intensity — then the pattern: two lines of three collinear dots, nearly
//! parallel, as far apart as the phantom's N layers, of the largest summed intensity,
//! ordered as PLUS orders them (the upper line first, each right to left).

/// The segmentation's parameters (PLUS's `<Segmentation>` element).
#[derive(Clone, Debug, PartialEq)]
pub struct SegmentationParams {
    /// Approximate pixel size, mm.
    pub spacing_mm: f64,
    /// Disc radius of the opening, mm.
    pub circle_radius_mm: f64,
    /// Half length of the bars whose structures are removed, mm.
    pub bar_size_mm: f64,
    /// Clip rectangle: origin (x, y) and size, pixels.
    pub clip: Option<([usize; 2], [usize; 2])>,
    /// Pixels below this fraction of the range (after the morphology) are dropped, %.
    pub threshold_percent: f64,
    /// Most candidate dots (more: the frame is not segmented).
    pub max_candidates: usize,
    /// A line's middle dot at most this far from the line through its ends, mm.
    pub collinear_mm: f64,
    /// The two lines' angles differ by at most this, degrees.
    pub max_angle_difference_deg: f64,
    /// The lines' distance is within this of the phantom's, %.
    pub max_line_pair_distance_error_percent: f64,
    /// The lines' angle from the horizontal lies within these, degrees.
    pub theta_range_deg: [f64; 2],
    /// The distance between the N layers in the phantom, mm.
    pub line_distance_mm: f64,
}

/// A candidate dot: its centre (x, y), pixels, and its summed intensity (/255).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dot {
    /// Column, pixels.
    pub x: f64,
    /// Row, pixels.
    pub y: f64,
    /// Summed intensity, units of 255.
    pub intensity: f64,
}

/// Pixels of the clip margin a dot's centre must keep (PLUS's `MIN_WINDOW_DIST`).
const MIN_WINDOW_DIST: f64 = 8.0;
/// Largest cluster, pixels (PLUS's `MAX_CLUSTER_VALS`).
const MAX_CLUSTER: usize = 16384;

/// The region the morphology works in: [x0, y0, x1, y1), kept a bar inside the frame.
fn region(p: &SegmentationParams, width: usize, height: usize, bar: usize) -> Option<[usize; 4]> {
    if width < 2 * bar + 1 || height < 2 * bar + 1 {
        return None;
    }
    let ([x, y], [w, h]) = p.clip.unwrap_or(([0, 0], [width, height]));
    let clamp = |lo: usize, hi: usize, n: usize| {
        let lo = lo.max(bar + 1).min(n - bar - 1);
        let hi = hi.max(lo).min(n - bar - 1);
        (lo, hi)
    };
    let (x0, x1) = clamp(x, x + w, width);
    let (y0, y1) = clamp(y, y + h, height);
    (x0 < x1 && y0 < y1).then_some([x0, y0, x1, y1])
}

/// The candidate dots of `pixels` (`width` x `height`, u8, MF), brightest first, or
/// `None` with more than `max_candidates`.
pub fn candidate_dots(pixels: &[u8], width: usize, height: usize, p: &SegmentationParams) -> Option<Vec<Dot>> {
    let bar = (p.bar_size_mm / p.spacing_mm + 0.5).floor() as usize;
    let radius = (p.circle_radius_mm / p.spacing_mm + 0.5).floor() as i64;
    let roi = region(p, width, height, bar)?;
    if pixels.len() < width * height {
        return None;
    }
    let mut working = pixels[..width * height].to_vec();
    // A white top-hat per bar direction: the image less its opening by the bar.
    for (dr, dc) in [(0i64, 1i64), (-1, 1), (1, 0), (1, 1)] {
        let offsets: Vec<(i64, i64)> = (-(bar as i64)..=bar as i64).map(|k| (k * dr, k * dc)).collect();
        let eroded = morph(&working, width, height, roi, &offsets, u8::min, u8::MAX);
        let opened = morph(&eroded, width, height, roi, &offsets, u8::max, 0);
        for (w, o) in working.iter_mut().zip(&opened) {
            *w = w.saturating_sub(*o);
        }
    }
    let disc: Vec<(i64, i64)> = (-radius..=radius)
        .flat_map(|x| (-radius..=radius).map(move |y| (x, y)))
        .filter(|&(x, y)| ((x * x + y * y) as f64).sqrt() <= radius as f64)
        .collect();
    let eroded = morph(&working, width, height, roi, &disc, u8::min, u8::MAX);
    let mut working = morph(&eroded, width, height, roi, &disc, u8::max, 0);
    // Drop what lies below the threshold of the range.
    let (lo, hi) = working.iter().fold((u8::MAX, 0u8), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    let thresh = lo as f64 + ((hi as f64 - lo as f64) * p.threshold_percent / 100.0 + 0.5).floor();
    for v in working.iter_mut() {
        if (*v as f64) < thresh {
            *v = 0;
        }
    }
    let mut dots = clusters(&mut working, width, roi);
    dots.sort_by(|a, b| b.intensity.total_cmp(&a.intensity));
    (dots.len() <= p.max_candidates).then_some(dots)
}

/// `combine` of `image` over `offsets` (row, column) about each pixel of `roi`, from
/// `start`; 0 outside `roi`.
fn morph(
    image: &[u8],
    width: usize,
    height: usize,
    roi: [usize; 4],
    offsets: &[(i64, i64)],
    combine: impl Fn(u8, u8) -> u8 + Copy,
    start: u8,
) -> Vec<u8> {
    let mut out = vec![0u8; image.len()];
    // The region keeps a margin from the frame's edges: offsets within it need no checks.
    let margin = roi[0].min(roi[1]).min(width - roi[2]).min(height - roi[3]) as i64;
    if offsets.iter().all(|&(dr, dc)| dr.abs() <= margin && dc.abs() <= margin) {
        let linear: Vec<isize> = offsets.iter().map(|&(dr, dc)| (dr * width as i64 + dc) as isize).collect();
        for r in roi[1]..roi[3] {
            for c in roi[0]..roi[2] {
                let at = (r * width + c) as isize;
                out[r * width + c] = linear.iter().fold(start, |v, &o| combine(v, image[(at + o) as usize]));
            }
        }
        return out;
    }
    for r in roi[1]..roi[3] {
        for c in roi[0]..roi[2] {
            let mut v = start;
            for &(dr, dc) in offsets {
                let (rr, cc) = (r as i64 + dr, c as i64 + dc);
                if rr >= 0 && cc >= 0 && (rr as usize) < height && (cc as usize) < width {
                    v = combine(v, image[rr as usize * width + cc as usize]);
                }
            }
            out[r * width + c] = v;
        }
    }
    out
}

/// The 8-connected clusters of non-zero pixels starting in `roi` (cleared as taken), as
/// dots whose centre keeps [`MIN_WINDOW_DIST`] inside `roi`.
fn clusters(image: &mut [u8], width: usize, roi: [usize; 4]) -> Vec<Dot> {
    let height = image.len() / width.max(1);
    let mut dots = Vec::new();
    let mut stack: Vec<(usize, usize)> = Vec::new();
    for r in roi[1]..roi[3] {
        for c in roi[0]..roi[2] {
            if image[r * width + c] == 0 {
                continue;
            }
            let (mut sum_r, mut sum_c, mut total, mut n) = (0.0, 0.0, 0.0, 0usize);
            let mut take = |image: &mut [u8], r: usize, c: usize, stack: &mut Vec<(usize, usize)>| {
                let w = image[r * width + c] as f64 / 255.0;
                (sum_r, sum_c, total) = (sum_r + r as f64 * w, sum_c + c as f64 * w, total + w);
                image[r * width + c] = 0;
                stack.push((r, c));
            };
            take(image, r, c, &mut stack);
            n += 1;
            while let Some((pr, pc)) = stack.pop() {
                for (dr, dc) in [(-1i64, -1i64), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)] {
                    let (rr, cc) = (pr as i64 + dr, pc as i64 + dc);
                    if rr < 0 || cc < 0 || rr as usize >= height || cc as usize >= width || n >= MAX_CLUSTER {
                        continue;
                    }
                    if image[rr as usize * width + cc as usize] > 0 {
                        take(image, rr as usize, cc as usize, &mut stack);
                        n += 1;
                    }
                }
            }
            let dot = Dot { x: sum_c / total, y: sum_r / total, intensity: total };
            let inside = dot.y >= roi[1] as f64 + MIN_WINDOW_DIST
                && dot.y < roi[3] as f64 - MIN_WINDOW_DIST
                && dot.x >= roi[0] as f64 + MIN_WINDOW_DIST
                && dot.x < roi[2] as f64 - MIN_WINDOW_DIST;
            if inside {
                dots.push(dot);
            }
        }
    }
    dots
}

/// Three dots on a line, ordered right to left, and the line's angle from the horizontal
/// (degrees) and summed intensity.
#[derive(Clone, Copy, Debug)]
struct Triple {
    dots: [usize; 3],
    angle_deg: f64,
    intensity: f64,
    mid: [f64; 2],
}

/// The pattern: two lines of three dots (upper line first, each right to left), or `None`.
pub fn find_pattern(dots: &[Dot], p: &SegmentationParams) -> Option<[Dot; 6]> {
    let collinear_px = p.collinear_mm / p.spacing_mm;
    let mut triples = Vec::new();
    let n = dots.len();
    for a in 0..n {
        for b in a + 1..n {
            for c in b + 1..n {
                let mut t = [a, b, c];
                t.sort_by(|&i, &j| dots[j].x.total_cmp(&dots[i].x));
                let (d0, d1, d2) = (dots[t[0]], dots[t[1]], dots[t[2]]);
                let (ux, uy) = (d2.x - d0.x, d2.y - d0.y);
                let len = ux.hypot(uy);
                if len == 0.0 || ((d1.x - d0.x) * uy - (d1.y - d0.y) * ux).abs() / len > collinear_px {
                    continue;
                }
                let angle_deg = (-uy).atan2(-ux).to_degrees();
                if !(angle_deg >= p.theta_range_deg[0] && angle_deg <= p.theta_range_deg[1]) {
                    continue;
                }
                let intensity = d0.intensity + d1.intensity + d2.intensity;
                let mid = [(d0.x + d1.x + d2.x) / 3.0, (d0.y + d1.y + d2.y) / 3.0];
                triples.push(Triple { dots: t, angle_deg, intensity, mid });
            }
        }
    }
    let expected_px = p.line_distance_mm / p.spacing_mm;
    let mut best: Option<(f64, Triple, Triple)> = None;
    for (i, s) in triples.iter().enumerate() {
        for t in &triples[i + 1..] {
            if s.dots.iter().any(|d| t.dots.contains(d))
                || (s.angle_deg - t.angle_deg).abs() > p.max_angle_difference_deg
            {
                continue;
            }
            // The distance of one line's centre from the other line.
            let a = s.angle_deg.to_radians();
            let distance = (-(t.mid[0] - s.mid[0]) * a.sin() + (t.mid[1] - s.mid[1]) * a.cos()).abs();
            if (distance - expected_px).abs() > expected_px * p.max_line_pair_distance_error_percent / 100.0 {
                continue;
            }
            let score = s.intensity + t.intensity;
            if best.as_ref().is_none_or(|b| score > b.0) {
                best = Some((score, *s, *t));
            }
        }
    }
    let (_, s, t) = best?;
    let (upper, lower) = if s.mid[1] <= t.mid[1] { (s, t) } else { (t, s) };
    let d = |k: usize| dots[k];
    Some([d(upper.dots[0]), d(upper.dots[1]), d(upper.dots[2]), d(lower.dots[0]), d(lower.dots[1]), d(lower.dots[2])])
}
