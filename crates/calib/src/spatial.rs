//! Spatial calibration: where the image sits on the probe (Image -> Probe), from N-wire
//! phantom images, as PLUS's `vtkPlusProbeCalibrationAlgo` computes it. Each N (wires 1
//! and 3 parallel, wire 2 the diagonal) crosses the image in three points; the ratio of
//! their distances along the image line fixes where the diagonal was crossed (similar
//! triangles: between wire 2's intersections with the lines of wires 1 and 3), which the
//! phantom's registration and the tracked pose carry into the probe frame. A least-squares
//! affine map from the middle points' pixels to those probe positions, row by row with
//! PLUS's outlier rejection (equations off the mean residual by 3 standard deviations or
//! more dropped until none is), gives the two pixel axes and the origin; the third axis is
//! their normalised cross product times their mean length. Errors: 3-D (a middle point
//! mapped into the probe frame against where the phantom puts it, mm; mean and standard
//! deviation of the best 95 %, as PLUS reports them) and 2-D (every wire's crossing of
//! the image plane against its segmented point, pixels), the calibration and validation
//! frames kept apart.

use geom::{Mat4, Vec3};

use crate::CalibError;

/// One wire of a phantom, mm in the phantom frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Wire {
    /// Its name in the config (e.g. `2:I2_f2`).
    pub name: String,
    /// Its front end point.
    pub front: Vec3,
    /// Its back end point.
    pub back: Vec3,
}

/// An N of three wires: 1 and 3 parallel, 2 the diagonal between them.
#[derive(Clone, Debug, PartialEq)]
pub struct NWire {
    /// The wires in the config's order.
    pub wires: [Wire; 3],
    /// Where wire 2's line meets wire 1's, and wire 3's.
    pub w12: Vec3,
    /// See `w12`.
    pub w32: Vec3,
}

impl NWire {
    /// The N of `wires`, or why not: wires 1 and 3 must be parallel and wire 2 must meet
    /// both lines.
    pub fn new(wires: [Wire; 3]) -> Result<Self, String> {
        let d = |w: &Wire| w.back - w.front;
        if d(&wires[0]).cross(d(&wires[2])).length() > 1e-3 * d(&wires[0]).length().max(1.0) {
            return Err(format!("wires {} and {} are not parallel", wires[0].name, wires[2].name));
        }
        let meet = |a: &Wire, b: &Wire| -> Result<Vec3, String> {
            let (p, q) = closest_points(a.front, d(a), b.front, d(b))
                .ok_or_else(|| format!("wires {} and {} are parallel", a.name, b.name))?;
            if (p - q).length() > 1e-6 * (1.0 + p.length()) {
                return Err(format!("wires {} and {} do not meet", a.name, b.name));
            }
            Ok(p)
        };
        let w12 = meet(&wires[0], &wires[1])?;
        let w32 = meet(&wires[2], &wires[1])?;
        Ok(NWire { wires, w12, w32 })
    }

    /// The middle wire's crossing in the phantom frame from the three segmented points
    /// (pixels, the N's wires in order).
    pub fn middle_point(&self, p: [[f64; 2]; 3]) -> Vec3 {
        let dist = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
        let alpha = dist(p[1], p[0]) / dist(p[2], p[0]);
        self.w12 + (self.w32 - self.w12) * alpha
    }
}

/// The points of line `p + s u` and line `q + t v` closest to each other (`None` for
/// parallel lines).
fn closest_points(p: Vec3, u: Vec3, q: Vec3, v: Vec3) -> Option<(Vec3, Vec3)> {
    let w = p - q;
    let (a, b, c, d, e) = (u.dot(u), u.dot(v), v.dot(v), u.dot(w), v.dot(w));
    let den = a * c - b * b;
    if den.abs() <= 1e-12 * a * c {
        return None;
    }
    let (s, t) = ((b * e - c * d) / den, (a * e - b * d) / den);
    Some((p + u * s, q + v * t))
}

/// A phantom: its N-wires and its registration to the reference.
#[derive(Clone, Debug, PartialEq)]
pub struct Phantom {
    /// The N-wires, in the config's order.
    pub n_wires: Vec<NWire>,
    /// Phantom -> Reference.
    pub reference_from_phantom: Mat4,
}

/// One frame's segmented wire points and pose.
#[derive(Clone, Debug, PartialEq)]
pub struct PointFrame {
    /// The segmented points, pixels, three per N in the phantom's order.
    pub points_px: Vec<[f64; 2]>,
    /// Probe -> Reference at the frame.
    pub reference_from_probe: Mat4,
}

/// How many of the best reprojection errors the reported mean and deviation take (PLUS).
pub const ERROR_CONFIDENCE: f64 = 0.95;
/// Fewest frames a calibration is computed from (PLUS: 10).
pub const MIN_FRAMES: usize = 10;

/// Errors of a set of frames.
#[derive(Clone, Debug, PartialEq)]
pub struct Errors {
    /// Frames.
    pub frames: usize,
    /// 3-D reprojection error of the middle points, mm: mean and standard deviation of the
    /// best [`ERROR_CONFIDENCE`], and the largest of those.
    pub mean_3d_mm: f64,
    /// See `mean_3d_mm`.
    pub std_3d_mm: f64,
    /// See `mean_3d_mm`.
    pub max_3d_mm: f64,
    /// 2-D reprojection error per wire, pixels: the mean (x, y) of segmented minus
    /// computed.
    pub mean_2d_px: Vec<[f64; 2]>,
    /// The RMS of the 2-D error's length over every wire and frame, pixels.
    pub rms_2d_px: f64,
}

/// The calibration and how good it is.
#[derive(Clone, Debug, PartialEq)]
pub struct SpatialResult {
    /// Image (pixels) -> Probe (mm).
    pub probe_from_image: Mat4,
    /// The lengths of the pixel axes in the probe frame, mm per pixel (x, y).
    pub pixel_mm: [f64; 2],
    /// The angle between the pixel axes, degrees (90 for a rigid probe).
    pub axes_angle_deg: f64,
    /// Equations dropped as outliers (of 3 rows x the middle points).
    pub outliers: usize,
    /// On the calibration frames.
    pub calibration: Errors,
    /// On the validation frames.
    pub validation: Errors,
}

/// The middle points of `frame`: (pixels, probe-frame position mm) per N.
pub fn middle_points(phantom: &Phantom, frame: &PointFrame) -> Option<Vec<([f64; 2], Vec3)>> {
    if frame.points_px.len() != 3 * phantom.n_wires.len() {
        return None;
    }
    let probe_from_reference = frame.reference_from_probe.inverse()?;
    let probe_from_phantom = probe_from_reference * phantom.reference_from_phantom;
    Some(
        phantom
            .n_wires
            .iter()
            .enumerate()
            .map(|(k, n)| {
                let p = [frame.points_px[3 * k], frame.points_px[3 * k + 1], frame.points_px[3 * k + 2]];
                (p[1], probe_from_phantom.transform_point(n.middle_point(p)))
            })
            .collect(),
    )
}

/// Least squares `a . [x, y, 1] = b` over `rows`, dropping equations whose residual is
/// off the mean by 3 standard deviations or more until none is (PLUS's rule, which stops
/// at 8 equations or fewer); the coefficients and the equations dropped.
fn fit_row(rows: &[([f64; 2], f64)]) -> Option<([f64; 3], usize)> {
    let mut kept: Vec<([f64; 2], f64)> = rows.to_vec();
    loop {
        let c = solve3(&kept)?;
        let residual = |r: &([f64; 2], f64)| c[0] * r.0[0] + c[1] * r.0[1] + c[2] - r.1;
        let n = kept.len() as f64;
        let mean = kept.iter().map(residual).sum::<f64>() / n;
        let std = (kept.iter().map(|r| (residual(r) - mean).powi(2)).sum::<f64>() / n).sqrt();
        let before = kept.len();
        kept.retain(|r| (residual(r) - mean).abs() < 3.0 * std);
        if kept.len() == before {
            return Some((c, rows.len() - kept.len()));
        }
        if kept.len() <= 8 {
            return None;
        }
    }
}

/// The least-squares solution of `a . [x, y, 1] = b` (normal equations, 3 x 3).
fn solve3(rows: &[([f64; 2], f64)]) -> Option<[f64; 3]> {
    let mut m = [[0.0; 4]; 3];
    for (p, b) in rows {
        let v = [p[0], p[1], 1.0];
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] += v[i] * v[j];
            }
            m[i][3] += v[i] * b;
        }
    }
    // Gaussian elimination with partial pivoting.
    for col in 0..3 {
        let pivot = (col..3).max_by(|&a, &b| m[a][col].abs().total_cmp(&m[b][col].abs()))?;
        m.swap(col, pivot);
        if m[col][col].abs() < 1e-12 {
            return None;
        }
        for r in 0..3 {
            if r != col {
                let f = m[r][col] / m[col][col];
                for k in col..4 {
                    m[r][k] -= f * m[col][k];
                }
            }
        }
    }
    Some([m[0][3] / m[0][0], m[1][3] / m[1][1], m[2][3] / m[2][2]])
}

/// Calibrates Image -> Probe from `calibration` frames and reports the errors on them and
/// on `validation`.
pub fn calibrate(
    phantom: &Phantom,
    calibration: &[PointFrame],
    validation: &[PointFrame],
) -> Result<SpatialResult, CalibError> {
    let bad = |m: String| CalibError::Spatial(m);
    let points: Vec<([f64; 2], Vec3)> =
        calibration.iter().filter_map(|f| middle_points(phantom, f)).flatten().collect();
    let frames = points.len() / phantom.n_wires.len().max(1);
    if frames < MIN_FRAMES {
        return Err(bad(format!(
            "{frames} calibration frames with all {} wire points and a valid pose (at least {MIN_FRAMES} needed)",
            3 * phantom.n_wires.len()
        )));
    }
    let mut m = Mat4::IDENTITY;
    let mut outliers = 0;
    for row in 0..3 {
        let eqs: Vec<([f64; 2], f64)> = points.iter().map(|(px, p)| (*px, p.get(row))).collect();
        let (c, dropped) = fit_row(&eqs).ok_or_else(|| {
            bad("the middle points do not determine a map from the image to the probe (collinear points, or too few left after outliers)".into())
        })?;
        (m.m[row][0], m.m[row][1], m.m[row][2], m.m[row][3]) = (c[0], c[1], 0.0, c[2]);
        outliers += dropped;
    }
    let (x, y) = (m.column(0), m.column(1));
    let z = x.cross(y);
    if z.length() == 0.0 || !z.is_finite() {
        return Err(bad("the fitted pixel axes are parallel".into()));
    }
    let z = z.normalized() * (0.5 * (x.length() + y.length()));
    (m.m[0][2], m.m[1][2], m.m[2][2]) = (z.x, z.y, z.z);
    let axes_angle_deg = x.normalized().dot(y.normalized()).clamp(-1.0, 1.0).acos().to_degrees();
    Ok(SpatialResult {
        probe_from_image: m,
        pixel_mm: [x.length(), y.length()],
        axes_angle_deg,
        outliers,
        calibration: errors(phantom, calibration, &m),
        validation: errors(phantom, validation, &m),
    })
}

/// The errors of `probe_from_image` on `frames`.
pub fn errors(phantom: &Phantom, frames: &[PointFrame], probe_from_image: &Mat4) -> Errors {
    let mut e3: Vec<f64> = Vec::new();
    let wires = 3 * phantom.n_wires.len();
    let (mut sum_2d, mut n_2d) = (vec![[0.0; 2]; wires], vec![0usize; wires]);
    let mut sq_2d = 0.0;
    let mut used = 0;
    let image_from_probe = probe_from_image.inverse();
    for f in frames {
        let Some(mids) = middle_points(phantom, f) else { continue };
        used += 1;
        for (px, p) in &mids {
            e3.push((probe_from_image.transform_point(Vec3::new(px[0], px[1], 0.0)) - *p).length());
        }
        let (Some(ifp), Some(pfr)) = (image_from_probe, f.reference_from_probe.inverse()) else { continue };
        let image_from_phantom = ifp * pfr * phantom.reference_from_phantom;
        for (k, n) in phantom.n_wires.iter().enumerate() {
            for (w, wire) in n.wires.iter().enumerate() {
                let (a, b) =
                    (image_from_phantom.transform_point(wire.front), image_from_phantom.transform_point(wire.back));
                if (b.z - a.z).abs() < 1e-12 {
                    continue;
                }
                let t = -a.z / (b.z - a.z);
                let hit = a + (b - a) * t;
                let s = f.points_px[3 * k + w];
                let d = [s[0] - hit.x, s[1] - hit.y];
                let i = 3 * k + w;
                (sum_2d[i][0], sum_2d[i][1], n_2d[i]) = (sum_2d[i][0] + d[0], sum_2d[i][1] + d[1], n_2d[i] + 1);
                sq_2d += d[0] * d[0] + d[1] * d[1];
            }
        }
    }
    e3.sort_by(f64::total_cmp);
    let keep = ((e3.len() as f64 * ERROR_CONFIDENCE).floor() as usize).clamp(e3.len().min(1), e3.len());
    let best = &e3[..keep];
    let n = best.len().max(1) as f64;
    let mean = best.iter().sum::<f64>() / n;
    let std = (best.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n).sqrt();
    let total_2d: usize = n_2d.iter().sum();
    Errors {
        frames: used,
        mean_3d_mm: mean,
        std_3d_mm: std,
        max_3d_mm: best.last().copied().unwrap_or(0.0),
        mean_2d_px: sum_2d.iter().zip(&n_2d).map(|(s, &c)| [s[0] / c.max(1) as f64, s[1] / c.max(1) as f64]).collect(),
        rms_2d_px: (sq_2d / total_2d.max(1) as f64).sqrt(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wire(name: &str, f: [f64; 3], b: [f64; 3]) -> Wire {
        Wire { name: name.into(), front: Vec3::new(f[0], f[1], f[2]), back: Vec3::new(b[0], b[1], b[2]) }
    }

    /// Three Ns as PLUS's fCal phantom 1.2 has them.
    fn phantom() -> Phantom {
        let n = |z: f64, f2: f64, b2: f64| {
            NWire::new([
                wire("1", [20.0, 0.0, z], [20.0, 40.0, z]),
                wire("2", [f2, 0.0, z], [b2, 40.0, z]),
                wire("3", [45.0, 0.0, z], [45.0, 40.0, z]),
            ])
            .expect("an N")
        };
        Phantom {
            n_wires: vec![n(10.0, 40.0, 25.0), n(5.0, 25.0, 40.0), n(0.0, 40.0, 25.0)],
            reference_from_phantom: Mat4::translation(Vec3::new(5.0, -3.0, 40.0)),
        }
    }

    #[test]
    fn the_middle_wire_follows_the_similar_triangles() {
        let n = &phantom().n_wires[0];
        // The diagonal at y = 20 is at x = 32.5: 12.5 of 25 across.
        let p = n.middle_point([[0.0, 0.0], [12.5, 0.0], [25.0, 0.0]]);
        assert!((p - Vec3::new(32.5, 20.0, 10.0)).length() < 1e-9, "{p:?}");
        let bad = NWire::new([
            wire("1", [0.0; 3], [0.0, 40.0, 0.0]),
            wire("2", [5.0, 0.0, 3.0], [5.0, 40.0, 3.0]),
            wire("3", [9.0, 0.0, 0.0], [9.0, 40.0, 0.0]),
        ]);
        assert!(bad.unwrap_err().contains("parallel"));
    }

    /// Frames imaged by a known Image -> Probe (0.1 x 0.12 mm pixels) at poses sweeping
    /// the phantom: the calibration recovers it, with no error.
    #[test]
    fn a_known_calibration_is_recovered() {
        let ph = phantom();
        let truth = Mat4::from_axes(
            Vec3::new(0.0, 0.1, 0.0),
            Vec3::new(0.0, 0.0, 0.12),
            Vec3::new(0.11, 0.0, 0.0),
            Vec3::new(3.0, -20.0, 4.0),
        );
        let image_from_probe = truth.inverse().expect("invertible");
        let frames: Vec<PointFrame> = (0..30)
            .map(|k| {
                let t = k as f64;
                // The probe's image plane (probe x = const) crosses the wires at y ~ 10..30.
                let reference_from_probe = ph.reference_from_phantom
                    * Mat4::translation(Vec3::new(10.0, 10.0 + 0.6 * t, -5.0))
                    * Mat4::rotation(Vec3::new(0.0, 0.0, 1.0), (90.0 + (k % 5) as f64 * 3.0).to_radians())
                    * Mat4::rotation(Vec3::new(0.0, 1.0, 0.0), ((k % 3) as f64 * 4.0).to_radians());
                let image_from_phantom =
                    image_from_probe * reference_from_probe.inverse().expect("pose") * ph.reference_from_phantom;
                let points_px = ph
                    .n_wires
                    .iter()
                    .flat_map(|n| n.wires.iter())
                    .map(|w| {
                        let (a, b) =
                            (image_from_phantom.transform_point(w.front), image_from_phantom.transform_point(w.back));
                        let hit = a + (b - a) * (-a.z / (b.z - a.z));
                        [hit.x, hit.y]
                    })
                    .collect();
                PointFrame { points_px, reference_from_probe }
            })
            .collect();
        let r = calibrate(&ph, &frames[..20], &frames[20..]).expect("calibrates");
        for corner in [[0.0, 0.0], [820.0, 0.0], [0.0, 616.0], [820.0, 616.0]] {
            let p = Vec3::new(corner[0], corner[1], 0.0);
            let d = (r.probe_from_image.transform_point(p) - truth.transform_point(p)).length();
            assert!(d < 1e-6, "corner {corner:?} off by {d} mm");
        }
        assert!(r.validation.mean_3d_mm < 1e-6 && r.validation.rms_2d_px < 1e-6, "{r:?}");
        assert!((r.pixel_mm[0] - 0.1).abs() < 1e-9 && (r.pixel_mm[1] - 0.12).abs() < 1e-9);
        let e = calibrate(&ph, &frames[..5], &frames[20..]).unwrap_err().to_string();
        assert!(e.contains("5 calibration frames"), "{e}");
    }
}
