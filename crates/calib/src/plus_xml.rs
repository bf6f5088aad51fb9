//! PLUS's XML for the spatial calibration: a phantom definition (`<PhantomDefinition>` with
//! its `<Pattern Type="NWire">` wires, and the `Phantom` to `Reference` registration among
//! `<CoordinateDefinitions>`) and a probe calibration's results file
//! (`*.results.xml`: per frame of `<CalibrationData>` and `<ValidationData>`, the
//! segmented wire points, the tracker's transforms, and where PLUS put the middle wires),
//! read with errors that name the file and the element.

use std::path::Path;

use formats::{TransformName, TransformRepository, TransformStatus};
use geom::{Mat4, Vec3};
use quick_xml::events::{BytesStart, Event};

use crate::spatial::{NWire, Phantom, PointFrame, Wire};
use crate::CalibError;

fn attr(e: &BytesStart<'_>, key: &str) -> Option<String> {
    e.try_get_attribute(key).ok().flatten().map(|a| String::from_utf8_lossy(&a.value).into_owned())
}

fn numbers(text: &str) -> Option<Vec<f64>> {
    let v: Option<Vec<f64>> = text.split_whitespace().map(|x| x.parse().ok()).collect();
    v.filter(|v| v.iter().all(|x: &f64| x.is_finite()))
}

/// Reads the phantom (its N-wires in order and its `Phantom` to `Reference` transform).
pub fn read_phantom(path: &Path) -> Result<Phantom, CalibError> {
    let (n_wires, registration) = read_wires(path)?;
    let bad = |m: String| CalibError::Input(format!("{}: {m}", path.display()));
    let reference_from_phantom = registration
        .ok_or_else(|| bad("no <Transform From=\"Phantom\" To=\"Reference\"> (the phantom's registration)".into()))?;
    Ok(Phantom { n_wires, reference_from_phantom })
}

/// The segmentation parameters of a PLUS config's `<Segmentation>` element (PLUS's
/// defaults for those it leaves out), the layers' distance from its phantom's N-wires.
pub fn read_segmentation(path: &Path) -> Result<crate::nwire::SegmentationParams, CalibError> {
    let (n_wires, _) = read_wires(path)?;
    let bad = |m: String| CalibError::Input(format!("{}: {m}", path.display()));
    if n_wires.len() != 2 {
        return Err(bad(format!("the segmentation finds two N-wires; the phantom has {}", n_wires.len())));
    }
    let (a, b) = (&n_wires[0].wires[0], &n_wires[1].wires[0]);
    let u = (a.back - a.front).normalized();
    let d = b.front - a.front;
    let line_distance_mm = (d - u * d.dot(u)).length();
    let text = formats::read_text(path)?;
    let mut reader = quick_xml::Reader::from_str(&text);
    let mut p = crate::nwire::SegmentationParams {
        spacing_mm: 0.078,
        circle_radius_mm: 0.27,
        bar_size_mm: 2.0,
        clip: None,
        threshold_percent: 10.0,
        max_candidates: 20,
        collinear_mm: 0.6,
        max_angle_difference_deg: 10.0,
        max_line_pair_distance_error_percent: 10.0,
        theta_range_deg: [-70.0, 70.0],
        line_distance_mm,
    };
    loop {
        let at = reader.buffer_position();
        match reader.read_event().map_err(|e| bad(format!("XML at byte {at}: {e}")))? {
            Event::Start(e) | Event::Empty(e) if e.name().as_ref() == b"Segmentation" => {
                let num = |k: &str| -> Result<Option<f64>, CalibError> {
                    attr(&e, k)
                        .map(|v| {
                            v.trim()
                                .parse::<f64>()
                                .ok()
                                .filter(|x| x.is_finite())
                                .ok_or_else(|| bad(format!("<Segmentation> {k}=\"{v}\": not a finite number")))
                        })
                        .transpose()
                };
                let pair = |k: &str| {
                    attr(&e, k).and_then(|v| numbers(&v)).filter(|v| v.len() == 2 && v.iter().all(|x| *x >= 0.0))
                };
                for (field, k) in [
                    (&mut p.spacing_mm, "ApproximateSpacingMmPerPixel"),
                    (&mut p.circle_radius_mm, "MorphologicalOpeningCircleRadiusMm"),
                    (&mut p.bar_size_mm, "MorphologicalOpeningBarSizeMm"),
                    (&mut p.threshold_percent, "ThresholdImagePercent"),
                    (&mut p.collinear_mm, "CollinearPointsMaxDistanceFromLineMm"),
                    (&mut p.max_angle_difference_deg, "MaxAngleDifferenceDegrees"),
                    (&mut p.max_line_pair_distance_error_percent, "MaxLinePairDistanceErrorPercent"),
                ] {
                    if let Some(v) = num(k)? {
                        *field = v;
                    }
                }
                let [lo, hi] = &mut p.theta_range_deg;
                for (field, k) in [(lo, "MinThetaDegrees"), (hi, "MaxThetaDegrees")] {
                    if let Some(v) = num(k)? {
                        *field = v;
                    }
                }
                if let Some(n) = num("NumberOfMaximumFiducialPointCandidates")? {
                    p.max_candidates = n.max(0.0) as usize;
                }
                if let (Some(o), Some(s)) = (pair("ClipRectangleOrigin"), pair("ClipRectangleSize")) {
                    p.clip = Some(([o[0] as usize, o[1] as usize], [s[0] as usize, s[1] as usize]));
                }
                if !(p.spacing_mm > 0.0 && p.bar_size_mm >= 0.0 && p.circle_radius_mm >= 0.0) {
                    return Err(bad(
                        "<Segmentation>: the spacing must be positive, the bar and circle sizes not negative".into(),
                    ));
                }
            }
            Event::Eof => break,
            _ => {}
        }
    }
    Ok(p)
}

/// The phantom's N-wires and its registration, if the config has one.
fn read_wires(path: &Path) -> Result<(Vec<NWire>, Option<Mat4>), CalibError> {
    let text = formats::read_text(path)?;
    let bad = |m: String| CalibError::Input(format!("{}: {m}", path.display()));
    let mut reader = quick_xml::Reader::from_str(&text);
    let (mut n_wires, mut current, mut registration) = (Vec::new(), None::<Vec<Wire>>, None);
    loop {
        let at = reader.buffer_position();
        match reader.read_event().map_err(|e| bad(format!("XML at byte {at}: {e}")))? {
            Event::Start(e) if e.name().as_ref() == b"Pattern" => {
                current = (attr(&e, "Type").as_deref() == Some("NWire")).then(Vec::new);
            }
            Event::End(e) if e.name().as_ref() == b"Pattern" => {
                if let Some(wires) = current.take() {
                    let wires: [Wire; 3] = wires
                        .try_into()
                        .map_err(|w: Vec<Wire>| bad(format!("an NWire pattern has {} wires, not 3", w.len())))?;
                    n_wires
                        .push(NWire::new(wires).map_err(|m| bad(format!("NWire pattern {}: {m}", n_wires.len() + 1)))?);
                }
            }
            Event::Start(e) | Event::Empty(e) => match e.name().as_ref() {
                b"Wire" if current.is_some() => {
                    let point = |key: &str| -> Result<Vec3, CalibError> {
                        let v = attr(&e, key).and_then(|t| numbers(&t)).filter(|v| v.len() == 3);
                        let v = v.ok_or_else(|| bad(format!("<Wire> {key}: expected three finite numbers")))?;
                        Ok(Vec3::new(v[0], v[1], v[2]))
                    };
                    let wire = Wire {
                        name: attr(&e, "Name").unwrap_or_default(),
                        front: point("EndPointFront")?,
                        back: point("EndPointBack")?,
                    };
                    current.get_or_insert_with(Vec::new).push(wire);
                }
                b"Transform"
                    if attr(&e, "From").as_deref() == Some("Phantom")
                        && attr(&e, "To").as_deref() == Some("Reference") =>
                {
                    registration = Some(matrix(&e).ok_or_else(|| {
                        bad("<Transform From=\"Phantom\" To=\"Reference\"> Matrix: expected 16 finite numbers".into())
                    })?);
                }
                _ => {}
            },
            Event::Eof => break,
            _ => {}
        }
    }
    if n_wires.is_empty() {
        return Err(bad("no <Pattern Type=\"NWire\"> in its <PhantomDefinition>".into()));
    }
    Ok((n_wires, registration))
}

fn matrix(e: &BytesStart<'_>) -> Option<Mat4> {
    let v = numbers(&attr(e, "Matrix")?).filter(|v| v.len() == 16)?;
    let mut a = [0.0; 16];
    a.copy_from_slice(&v);
    Some(Mat4::from_row_major(a))
}

/// A frame of a PLUS results file as read: its points by wire name, its transforms, and
/// PLUS's middle-wire positions in the probe frame (calibration frames only).
#[derive(Clone, Debug, Default)]
pub struct ResultFrame {
    /// `SegmentationStatus="OK"`.
    pub ok: bool,
    /// (wire name, pixels).
    pub points: Vec<(String, [f64; 2])>,
    /// The tracker's transforms (`CustomFrameField` `*Transform` and their statuses).
    pub transforms: TransformRepository,
    /// PLUS's middle wires, mm in the probe frame.
    pub plus_middle_wires_probe: Vec<Vec3>,
}

/// A PLUS probe calibration's results file.
#[derive(Clone, Debug, Default)]
pub struct PlusResults {
    /// `<CalibrationData>` frames.
    pub calibration: Vec<ResultFrame>,
    /// `<ValidationData>` frames.
    pub validation: Vec<ResultFrame>,
    /// PLUS's Image -> Probe.
    pub plus_probe_from_image: Option<Mat4>,
    /// PLUS's 3-D reprojection errors, mm: (calibration mean, validation mean).
    pub plus_mean_3d_mm: Option<(f64, f64)>,
    /// The images' size, pixels (the first `<TrackedFrame FrameSize>`).
    pub frame_size: Option<[f64; 2]>,
}

/// Reads a results file.
pub fn read_results(path: &Path) -> Result<PlusResults, CalibError> {
    let text = formats::read_text(path)?;
    let bad = |m: String| CalibError::Input(format!("{}: {m}", path.display()));
    let mut reader = quick_xml::Reader::from_str(&text);
    let mut out = PlusResults::default();
    let (mut section, mut frame) = (0u8, None::<ResultFrame>);
    let mut statuses: Vec<(String, TransformStatus)> = Vec::new();
    loop {
        let at = reader.buffer_position();
        let ev = reader.read_event().map_err(|e| bad(format!("XML at byte {at}: {e}")))?;
        match &ev {
            Event::Start(e) | Event::Empty(e) => match e.name().as_ref() {
                b"CalibrationData" => section = 1,
                b"ValidationData" => section = 2,
                b"Frame" if section > 0 => {
                    frame = Some(ResultFrame {
                        ok: attr(e, "SegmentationStatus").as_deref() == Some("OK"),
                        ..Default::default()
                    });
                    statuses.clear();
                }
                b"Transform"
                    if section == 0
                        && attr(e, "From").as_deref() == Some("Image")
                        && attr(e, "To").as_deref() == Some("Probe") =>
                {
                    out.plus_probe_from_image = matrix(e);
                }
                b"TrackedFrame" if out.frame_size.is_none() => {
                    out.frame_size =
                        attr(e, "FrameSize").and_then(|t| numbers(&t)).and_then(|v| Some([*v.first()?, *v.get(1)?]));
                }
                b"ReprojectionError3DStatistics" => {
                    let v = |k: &str| attr(e, k).and_then(|t| t.trim().parse::<f64>().ok());
                    out.plus_mean_3d_mm = v("CalibrationMeanMm").zip(v("ValidationMeanMm"));
                }
                _ => {}
            },
            _ => {}
        }
        match ev {
            Event::Start(e) | Event::Empty(e) => {
                let Some(f) = frame.as_mut() else { continue };
                match e.name().as_ref() {
                    b"Point" => {
                        if let Some(name) = attr(&e, "WireName") {
                            let p = attr(&e, "Position").and_then(|t| numbers(&t)).filter(|v| v.len() >= 2);
                            let p = p.ok_or_else(|| {
                                bad(format!("<Point WireName=\"{name}\"> Position: expected finite numbers"))
                            })?;
                            f.points.push((name, [p[0], p[1]]));
                        }
                    }
                    b"MiddleWire" => {
                        if let Some(p) =
                            attr(&e, "PositionInProbeFrame").and_then(|t| numbers(&t)).filter(|v| v.len() >= 3)
                        {
                            f.plus_middle_wires_probe.push(Vec3::new(p[0], p[1], p[2]));
                        }
                    }
                    b"CustomFrameField" => {
                        let (Some(name), Some(value)) = (attr(&e, "Name"), attr(&e, "Value")) else { continue };
                        if let Some(t) = name.strip_suffix("TransformStatus") {
                            if let Some(s) = TransformStatus::from_name(value.trim()) {
                                statuses.push((t.to_string(), s));
                            }
                        } else if let Some(t) = name.strip_suffix("Transform") {
                            let tn = TransformName::parse(t)
                                .ok_or_else(|| bad(format!("<CustomFrameField Name=\"{name}\">: not AToBTransform")))?;
                            let v = numbers(&value).filter(|v| v.len() == 16);
                            let v = v.ok_or_else(|| {
                                bad(format!("<CustomFrameField Name=\"{name}\">: expected 16 finite numbers"))
                            })?;
                            let mut a = [0.0; 16];
                            a.copy_from_slice(&v);
                            // The status comes after the transform: set as OK now, replaced below.
                            f.transforms.set(tn, Mat4::from_row_major(a), TransformStatus::Ok);
                        }
                    }
                    _ => {}
                }
            }
            Event::End(e) => match e.name().as_ref() {
                b"Frame" => {
                    if let Some(mut f) = frame.take() {
                        apply_statuses(&mut f.transforms, &statuses);
                        if section == 1 {
                            out.calibration.push(f)
                        } else {
                            out.validation.push(f)
                        }
                    }
                }
                b"CalibrationData" | b"ValidationData" => section = 0,
                _ => {}
            },
            Event::Eof => break,
            _ => {}
        }
    }
    if out.calibration.is_empty() {
        return Err(bad("no <CalibrationData> frames".into()));
    }
    Ok(out)
}

/// Sets each transform's status from the frame's `*TransformStatus` fields.
fn apply_statuses(repo: &mut TransformRepository, statuses: &[(String, TransformStatus)]) {
    for (name, status) in statuses {
        if let Some(tn) = TransformName::parse(name) {
            if let Some((m, _)) = repo.get(&tn.from, &tn.to) {
                repo.set(tn, m, *status);
            }
        }
    }
}

/// The frames of `frames` the calibration can use: segmented OK, a point for every wire of
/// `phantom` (by name, else in order), and a valid `probe` to `reference` pose.
pub fn point_frames(phantom: &Phantom, frames: &[ResultFrame], probe: &str, reference: &str) -> Vec<PointFrame> {
    let names: Vec<&str> = phantom.n_wires.iter().flat_map(|n| n.wires.iter().map(|w| w.name.as_str())).collect();
    frames
        .iter()
        .filter(|f| f.ok && f.points.len() == names.len())
        .filter_map(|f| {
            let by_name: Option<Vec<[f64; 2]>> =
                names.iter().map(|n| f.points.iter().find(|p| p.0 == *n).map(|p| p.1)).collect();
            let points_px = by_name.unwrap_or_else(|| f.points.iter().map(|p| p.1).collect());
            let (m, status) = f.transforms.get(probe, reference)?;
            (status == TransformStatus::Ok).then_some(PointFrame { points_px, reference_from_probe: m })
        })
        .collect()
}
