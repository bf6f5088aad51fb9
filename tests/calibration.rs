//! Calibration against PLUS's own results on PLUS's test data (`plus/calibration/`): the
//! water-tank sweep's reflector line per frame against PLUS's line segmentation baseline,
//! and its tracker lag against PLUS's temporal calibration result; bad inputs refused by
//! name.

use std::path::PathBuf;

use bench::data::plus_file;
use calib::line::{find_line, ClipRect, Line};

use crate::cli_hardening::{echo3d, fails};

fn calibration_file(name: &str) -> PathBuf {
    plus_file(&format!("calibration/{name}")).expect("shared data")
}

/// The numbers of attribute `key` in an XML line.
fn numbers(line: &str, key: &str) -> Option<Vec<f64>> {
    let at = line.find(&format!("{key}=\""))? + key.len() + 2;
    let end = at + line[at..].find('"')?;
    Some(line[at..end].split_whitespace().filter_map(|v| v.parse().ok()).collect())
}

/// Per frame of `LineSegmentationResultsBaseline.xml`: PLUS's line (a point and a
/// direction), or `None` where PLUS found none.
fn plus_lines() -> Vec<Option<([f64; 2], [f64; 2])>> {
    let text = std::fs::read_to_string(calibration_file("LineSegmentationResultsBaseline.xml")).expect("baseline");
    text.lines()
        .filter(|l| l.contains("<Frame "))
        .map(|l| {
            let ok = l.contains("SegmentationStatus=\"OK\"");
            let o = numbers(l, "LineOriginPointPx")?;
            let d = numbers(l, "LineDirectionVectorPx")?;
            ok.then(|| ([o[0], o[1]], [d[0], d[1]]))
        })
        .collect()
}

/// The reflector's line in each frame of the water-tank sweep agrees with PLUS's baseline
/// (its clip rectangle, 225 40 350 510, as PLUS's test runs it): the same frames found,
/// PLUS's point within 1 pixel of our line and the directions within 1 degree on at least
/// 95 % of them.
#[test]
fn the_reflector_line_matches_plus_line_segmentation() {
    let seq =
        formats::read_sequence(&calibration_file("WaterTankBottomTranslationVideoBuffer.igs.mha")).expect("video");
    let baseline = plus_lines();
    assert_eq!(baseline.len(), seq.frames.len(), "a baseline line per frame");
    let clip = ClipRect { origin: [225, 40], size: [350, 510] };
    let (mut same_status, mut close, mut found) = (0usize, 0usize, 0usize);
    for (i, plus) in baseline.iter().enumerate() {
        let ours: Option<Line> = find_line(seq.frame_pixels(i), seq.width, seq.height, clip);
        same_status += (ours.is_some() == plus.is_some()) as usize;
        if let (Some(l), Some((o, d))) = (ours, plus) {
            found += 1;
            let cos = (l.direction[0] * d[0] + l.direction[1] * d[1]).abs().min(1.0);
            close += (l.distance_px(*o) <= 1.0 && cos.acos().to_degrees() <= 1.0) as usize;
        }
    }
    let n = baseline.len();
    assert!(same_status * 100 >= 95 * n, "the same status on {same_status} of {n} frames");
    assert!(close * 100 >= 95 * found, "within 1 px and 1 degree on {close} of {found} frames found by both");
}

/// The tracker's lag on the water-tank pair is within 5 ms of PLUS's result
/// (`TemporalCalibrationResultsBaseline.xml`: TrackerLagSec -0.0648266), through the CLI
/// and its JSON.
#[test]
fn the_tracker_lag_matches_plus_temporal_calibration() {
    let text = std::fs::read_to_string(calibration_file("TemporalCalibrationResultsBaseline.xml")).expect("baseline");
    let plus = numbers(&text, "TrackerLagSec").expect("TrackerLagSec")[0];
    let o = echo3d()
        .args(["calibrate", "temporal", "--json", "--video"])
        .arg(calibration_file("WaterTankBottomTranslationVideoBuffer.igs.mha"))
        .arg("--tracker")
        .arg(calibration_file("WaterTankBottomTranslationTrackerBuffer.igs.mha"))
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    let lag = v["tracker_lag_secs"].as_f64().expect("lag");
    assert!((lag - plus).abs() <= 0.005, "ours {lag} s, PLUS {plus} s");
    assert!(v["correlation"].as_f64().expect("r") > 0.95, "{v}");
    // With the fCal config's clip rectangle (27 27 766 562) the lag is the same within 5 ms.
    let o = echo3d()
        .args(["calibrate", "temporal", "--json", "--video"])
        .arg(calibration_file("WaterTankBottomTranslationVideoBuffer.igs.mha"))
        .arg("--tracker")
        .arg(calibration_file("WaterTankBottomTranslationTrackerBuffer.igs.mha"))
        .arg("--config")
        .arg(calibration_file("PlusDeviceSet_fCal_Sim_TemporalCalibration.xml"))
        .output()
        .expect("runs");
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(v["clip"]["origin"], serde_json::json!([27, 27]), "{v}");
    assert!((v["tracker_lag_secs"].as_f64().expect("lag") - plus).abs() <= 0.005, "{v}");
}

/// Inputs a temporal calibration cannot use are refused, naming what is missing: images
/// with no reflector (the spine sweep), a tracker buffer as the images, poses that never
/// move, and a clip rectangle off the image.
#[test]
fn temporal_calibration_refuses_what_it_cannot_use() {
    let video = calibration_file("WaterTankBottomTranslationVideoBuffer.igs.mha");
    let tracker = calibration_file("WaterTankBottomTranslationTrackerBuffer.igs.mha");
    let run = |v: &std::path::Path, t: &std::path::Path, extra: &[&str]| {
        let mut c = echo3d();
        c.args(["calibrate", "temporal", "--video"]).arg(v).arg("--tracker").arg(t).args(extra);
        fails(&mut c)
    };
    let e = run(&tracker, &tracker, &[]);
    assert!(e.contains("DimSize") || e.contains("no images"), "{e}");
    let e = run(&video, &tracker, &["--clip", "5000,0,10,10"]);
    assert!(e.contains("reflector") && e.contains("found in 0 of"), "{e}");
    let e = run(&video, &video, &[]);
    assert!(e.contains("no frame has a valid Probe to Reference transform"), "{e}");
    // The spine phantom's sweep: its own tracker and its own images share no time with the
    // water tank's.
    let spine = plus_file("SpinePhantomFreehand.igs.mha").expect("data");
    let e = run(&video, &spine, &[]);
    assert!(e.contains("share too short a time range"), "{e}");
    let e = run(&video, &tracker, &["--max-lag", "0"]);
    assert!(e.contains("--max-lag"), "{e}");
}

fn spatial(extra: &[&std::ffi::OsStr]) -> std::process::Output {
    echo3d()
        .args(["calibrate", "spatial", "--json", "--config"])
        .arg(calibration_file("PlusDeviceSet_fCal_Sim_SpatialCalibration_1.2.xml"))
        .arg("--points")
        .arg(calibration_file("FreehandCalibration3NWires.results.xml"))
        .args(extra)
        .output()
        .expect("runs")
}

/// From the points and poses of PLUS's freehand N-wire calibration results, the middle
/// wires in the probe frame agree with PLUS's listed ones within 0.1 mm, Image -> Probe
/// maps the image's corners within 0.5 mm of where PLUS's matrix maps them, and the
/// validation reprojection error is within 10 % of PLUS's 1.247 mm; the fragment written
/// reads back as the same transform.
#[test]
fn the_spatial_calibration_matches_plus_probe_calibration() {
    let phantom = calib::plus_xml::read_phantom(&calibration_file("PlusDeviceSet_fCal_Sim_SpatialCalibration_1.2.xml"))
        .expect("phantom");
    let results =
        calib::plus_xml::read_results(&calibration_file("FreehandCalibration3NWires.results.xml")).expect("results");
    let frames = calib::plus_xml::point_frames(&phantom, &results.calibration, "Probe", "Reference");
    assert_eq!(frames.len(), results.calibration.len(), "every calibration frame used");
    let mut worst = 0.0f64;
    for (f, r) in frames.iter().zip(&results.calibration) {
        let ours = calib::spatial::middle_points(&phantom, f).expect("middle points");
        assert_eq!(ours.len(), r.plus_middle_wires_probe.len());
        for ((_, a), b) in ours.iter().zip(&r.plus_middle_wires_probe) {
            worst = worst.max((*a - *b).length());
        }
    }
    assert!(worst <= 0.1, "middle wires off PLUS's by up to {worst} mm");
    let out = crate::scratch::path("calibration", ".xml");
    let _ = std::fs::remove_file(&out);
    let o = spatial(&["--out".as_ref(), out.as_os_str()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    let offsets: Vec<f64> =
        v["plus"]["corner_offsets_mm"].as_array().expect("corners").iter().filter_map(|x| x.as_f64()).collect();
    assert_eq!(offsets.len(), 4);
    assert!(offsets.iter().all(|&d| d <= 0.5), "corners off PLUS's by {offsets:?} mm");
    let ours = v["validation_frames"]["mean_3d_mm"].as_f64().expect("validation error");
    let plus = results.plus_mean_3d_mm.expect("PLUS's errors").1;
    assert!((ours - plus).abs() <= 0.1 * plus, "validation error {ours} mm, PLUS {plus} mm");
    // The fragment holds the transform (as PLUS writes it: 16 row-major numbers).
    let text = std::fs::read_to_string(&out).expect("fragment");
    assert!(text.contains(r#"<Transform From="Image" To="Probe""#), "{text}");
    let m = v["probe_from_image"].as_array().expect("matrix");
    let first = format!("{:.9}", m[0].as_f64().expect("number"));
    assert!(text.contains(&first), "{text}");
}

/// Inputs a spatial calibration cannot use are refused, naming what is missing: a config
/// without a phantom, a points file without frames, and too few frames.
#[test]
fn spatial_calibration_refuses_what_it_cannot_use() {
    let points = calibration_file("FreehandCalibration3NWires.results.xml");
    let mut c = echo3d();
    c.args(["calibrate", "spatial", "--config"]).arg(plus_file("SpinePhantom_NN_MEAN.xml").expect("data"));
    let e = fails(c.arg("--points").arg(&points));
    assert!(e.contains("NWire"), "{e}");
    let phantom = calibration_file("PlusDeviceSet_fCal_Sim_SpatialCalibration_1.2.xml");
    let mut c = echo3d();
    c.args(["calibrate", "spatial", "--config"]).arg(&phantom).arg("--points").arg(&phantom);
    let e = fails(&mut c);
    assert!(e.contains("no <CalibrationData> frames"), "{e}");
    // A results file cut down to 5 calibration frames.
    let text = std::fs::read_to_string(&points).expect("results");
    let start = text.find("<CalibrationData>").expect("section");
    let frames: Vec<usize> = text[start..].match_indices("<Frame Index=").map(|(i, _)| start + i).collect();
    let cut = format!("{}</CalibrationData></ErrorReport></ProbeCalibrationResult>\n", &text[..frames[5]]);
    let few = crate::scratch::path("few-points", ".xml");
    std::fs::write(&few, cut).expect("write");
    let mut c = echo3d();
    c.args(["calibrate", "spatial", "--config"]).arg(&phantom).arg("--points").arg(&few);
    let e = fails(&mut c);
    assert!(e.contains("5 calibration frames") && e.contains("at least 10"), "{e}");
}

/// A calibration fragment's transforms replace the config's in `reconstruct`: the spine's
/// own Image -> Probe written as a fragment reconstructs the same voxels as the config
/// alone; the fragment `calibrate spatial --out` writes moves the volume; a file with no
/// transform is refused by name.
#[test]
fn reconstruct_takes_a_calibration_fragment() {
    let cfg = plus_file("SpinePhantom_NN_MEAN.xml").expect("data");
    let seq = plus_file("SpinePhantomFreehand.igs.mha").expect("data");
    let dir = crate::scratch::dir("calibration-fragment");
    let config = formats::PlusConfig::read(&cfg).expect("config");
    let (_, own) = config.transforms.iter().find(|(n, _)| n.to_string() == "ImageToProbe").expect("ImageToProbe");
    let matrix: Vec<String> = own.to_row_major().iter().map(|v| format!("{v:?}")).collect();
    let same = dir.join("same.xml");
    std::fs::write(
        &same,
        format!(r#"<PlusConfiguration><CoordinateDefinitions><Transform From="Image" To="Probe" Matrix="{}"/></CoordinateDefinitions></PlusConfiguration>"#, matrix.join(" ")),
    )
    .expect("fragment");
    let run = |out: &std::path::Path, calibration: Option<&std::path::Path>| {
        let mut c = echo3d();
        c.args(["reconstruct", "--json", "--config"]).arg(&cfg).arg("--seq").arg(&seq).arg("--out").arg(out);
        if let Some(k) = calibration {
            c.arg("--calibration").arg(k);
        }
        let o = c.output().expect("runs");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice::<serde_json::Value>(&o.stdout).expect("JSON")
    };
    let (plain, with_same) = (dir.join("plain.mha"), dir.join("same.mha"));
    run(&plain, None);
    run(&with_same, Some(&same));
    assert_eq!(std::fs::read(&plain).expect("plain"), std::fs::read(&with_same).expect("same"), "the same voxels");
    let fragment = dir.join("probe-calibration.xml");
    let o = spatial(&["--out".as_ref(), fragment.as_os_str()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let moved = run(&dir.join("moved.mha"), Some(&fragment));
    let plain_json = run(&dir.join("plain2.mha"), None);
    assert_ne!(moved["grid"], plain_json["grid"], "another Image -> Probe, another grid");
    let empty = dir.join("empty.xml");
    std::fs::write(&empty, "<PlusConfiguration/>").expect("write");
    let mut c = echo3d();
    c.args(["reconstruct", "--config"]).arg(&cfg).arg("--seq").arg(&seq).arg("--out").arg(dir.join("x.mha"));
    let e = fails(c.arg("--calibration").arg(&empty));
    assert!(e.contains("empty.xml") && e.contains("no <CoordinateDefinitions>"), "{e}");
}

/// A recorded session (its frames and its tracker's own samples on one clock) calibrates
/// as the PLUS buffers do: a sweep up and down over a flat reflector written with the
/// tracker 37 ms late gives that lag back within 1 ms; a session without tracker samples
/// is refused by name.
#[test]
fn a_recorded_session_gives_its_known_lag() {
    use formats::session::{FrameMeta, FrameOutcome, SessionCompression, SessionWriter, TrackerRecord};
    let dir = std::env::temp_dir().join(format!("echo3d-calibration-session-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let lag = -0.037;
    let depth = |t: f64| 100.0 + 60.0 * (2.0 * std::f64::consts::PI * t / 1.7).sin();
    let write = |path: &std::path::Path, with_tracker: bool| {
        let mut w = SessionWriter::create(path, &serde_json::json!({}), SessionCompression::None).expect("create");
        let (width, height) = (96usize, 220usize);
        for k in 0..150u64 {
            let t = 5.0 + k as f64 / 12.0;
            let mut px = vec![8u8; width * height];
            for y in 0..height {
                let d = (y as f64 - depth(t)).abs();
                if d < 2.5 {
                    px[y * width..(y + 1) * width].fill((220.0 - 50.0 * d) as u8);
                }
            }
            let meta = FrameMeta {
                number: k,
                acquired_secs: t,
                received_secs: t,
                width,
                height,
                outcome: FrameOutcome::Accepted,
                reference_from_image: None,
                transforms: Vec::new(),
                image_ok: true,
                fields: Vec::new(),
            };
            w.frame(&meta, &px).expect("frame");
        }
        for k in 0..1500u64 {
            let t = 4.5 + k as f64 / 100.0;
            // The tracker's sample at t + lag is the probe's position at t.
            let p = geom::Vec3::new(3.0, 0.12 * depth(t - lag), -7.0);
            if with_tracker {
                w.tracker(&TrackerRecord {
                    time_secs: t,
                    tracker_from_probe: geom::Mat4::translation(p),
                    raw_counts: None,
                })
                .expect("tracker");
            }
        }
        w.finish().expect("finish");
    };
    let session = dir.join("sweep.mcap");
    write(&session, true);
    let o = echo3d().args(["calibrate", "temporal", "--json", "--session"]).arg(&session).output().expect("runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    let found = v["tracker_lag_secs"].as_f64().expect("lag");
    assert!((found - lag).abs() <= 0.001, "found {found} s, written {lag} s");
    let bare = dir.join("no-tracker.mcap");
    write(&bare, false);
    let e = fails(echo3d().args(["calibrate", "temporal", "--session"]).arg(&bare));
    assert!(e.contains("no-tracker.mcap") && e.contains("no tracker sample"), "{e}");
    let e = fails(echo3d().args(["calibrate", "temporal", "--session"]).arg(&bare).arg("--video").arg(&bare));
    assert!(e.contains("cannot be used with"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A test case of PLUS's segmentation baseline: success, its six points, its candidates.
type PlusCase = (bool, Vec<[f64; 2]>, Vec<[f64; 2]>);

/// The test cases of PLUS's segmentation baseline, one a frame.
fn plus_segmentation() -> Vec<PlusCase> {
    let text = std::fs::read_to_string(calibration_file(
        "SegmentationTest_VLCUS_RandomStepperMotionData2_Segmentation_baseline.xml",
    ))
    .expect("baseline");
    text.split("<TestCase ")
        .skip(1)
        .map(|case| {
            let ok = case.contains(r#"SegmentationSuccess="1""#);
            let pts = numbers(case, "SegmentationPoints").unwrap_or_default();
            let points = pts.chunks_exact(2).map(|p| [p[0], p[1]]).collect();
            let candidates = case
                .lines()
                .filter_map(|l| numbers(l, "Positon"))
                .filter(|p| p.len() == 2)
                .map(|p| [p[0], p[1]])
                .collect();
            (ok, points, candidates)
        })
        .collect()
}

/// N-wire segmentation on PLUS's VLCUS sequence against PLUS's baseline: PLUS's candidate
/// dots found, the same success or failure on at least 95 % of the frames, and the six
/// points within 1 pixel on at least 95 % of the frames PLUS segmented (today: every
/// candidate, 199 of 201 and 194 of 196).
#[test]
fn the_n_wire_segmentation_matches_plus() {
    let seq = formats::read_sequence(&calibration_file("SegmentationTest_VLCUS_RandomStepperMotionData2.igs.mha"))
        .expect("sequence");
    let params = calib::plus_xml::read_segmentation(&calibration_file(
        "PlusDeviceSet_iCal_CalibrationOnly_VLCUS_FrameGrabber.xml",
    ))
    .expect("segmentation parameters");
    let baseline = plus_segmentation();
    assert_eq!(baseline.len(), seq.frames.len());
    let (mut same, mut close, mut plus_ok, mut cand_close, mut cand_total) = (0, 0, 0, 0, 0);
    for (i, (ok, points, candidates)) in baseline.iter().enumerate() {
        let dots = calib::nwire::candidate_dots(seq.frame_pixels(i), seq.width, seq.height, &params);
        if let Some(d) = &dots {
            for c in candidates {
                cand_total += 1;
                cand_close += d.iter().any(|x| (x.x - c[0]).hypot(x.y - c[1]) <= 1.0) as usize;
            }
        }
        let ours = dots.as_deref().and_then(|d| calib::nwire::find_pattern(d, &params));
        same += (ours.is_some() == *ok) as usize;
        if *ok {
            plus_ok += 1;
            if let Some(o) = ours {
                let worst = o.iter().zip(points).map(|(a, b)| (a.x - b[0]).hypot(a.y - b[1])).fold(0.0, f64::max);
                close += (worst <= 1.0) as usize;
            }
        }
    }
    let n = baseline.len();
    // The candidate dots are PLUS's: every one of PLUS's has one of ours within 1 pixel.
    assert!(cand_close * 100 >= 95 * cand_total, "{cand_close} of {cand_total} of PLUS's candidate dots found");
    assert!(same * 100 >= 95 * n, "the same status on {same} of {n} frames");
    assert!(close * 100 >= 95 * plus_ok, "within 1 px on {close} of {plus_ok} frames");
}

/// A tracked sweep of a two-N phantom imaged through a known Image -> Probe (dots drawn
/// where the wires cross each image) calibrates from the images alone: segmented, posed,
/// and solved, its corners land within 0.5 mm of the known ones.
#[test]
fn a_sweep_of_the_phantom_recovers_a_known_calibration() {
    use formats::{ElementType, ImageOrientation, Sequence, SequenceFrame, TransformName, TransformStatus};
    use geom::{Mat4, Vec3};
    let dir = std::env::temp_dir().join(format!("echo3d-calibration-sweep-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    // The VLCUS phantom's two Ns (wires along z), registered to the reference.
    let wires = [
        ([49.86, 54.385, 62.05], [49.86, 54.385, 142.05]),
        ([39.86, 54.385, 62.05], [19.86, 54.385, 142.05]),
        ([9.86, 54.385, 62.05], [9.86, 54.385, 142.05]),
        ([49.86, 34.385, 62.05], [49.86, 34.385, 142.05]),
        ([19.86, 34.385, 62.05], [39.86, 34.385, 142.05]),
        ([9.86, 34.385, 62.05], [9.86, 34.385, 142.05]),
    ];
    let reference_from_phantom =
        Mat4::translation(Vec3::new(12.0, -40.0, 5.0)) * Mat4::rotation(Vec3::new(0.0, 0.0, 1.0), 0.3);
    let row = |m: &Mat4| m.to_row_major().iter().map(|v| format!("{v:?}")).collect::<Vec<_>>().join(" ");
    let wire_xml: Vec<String> = wires
        .iter()
        .enumerate()
        .map(|(i, (f, b))| {
            format!(
                r#"<Wire Name="W{}" EndPointFront="{} {} {}" EndPointBack="{} {} {}"/>"#,
                i + 1,
                f[0],
                f[1],
                f[2],
                b[0],
                b[1],
                b[2]
            )
        })
        .collect();
    let config = dir.join("phantom.xml");
    std::fs::write(
        &config,
        format!(
            r#"<PlusConfiguration version="2.1"><Segmentation ApproximateSpacingMmPerPixel="0.2" MorphologicalOpeningCircleRadiusMm="0.4" MorphologicalOpeningBarSizeMm="2.0" ClipRectangleOrigin="20 20" ClipRectangleSize="280 260" MaxLinePairDistanceErrorPercent="20" MaxAngleDifferenceDegrees="11" MinThetaDegrees="-70" MaxThetaDegrees="70" ThresholdImagePercent="10" CollinearPointsMaxDistanceFromLineMm="1.0" NumberOfMaximumFiducialPointCandidates="50"/><CoordinateDefinitions><Transform From="Phantom" To="Reference" Matrix="{}"/></CoordinateDefinitions><PhantomDefinition><Geometry><Pattern Type="NWire">{}{}{}</Pattern><Pattern Type="NWire">{}{}{}</Pattern></Geometry></PhantomDefinition></PlusConfiguration>"#,
            row(&reference_from_phantom),
            wire_xml[0], wire_xml[1], wire_xml[2], wire_xml[3], wire_xml[4], wire_xml[5]
        ),
    )
    .expect("config");
    // Image -> Probe: 0.2 mm pixels; the image's x along the probe's x, its y along y.
    let truth = Mat4::from_axes(
        Vec3::new(0.2, 0.0, 0.0),
        Vec3::new(0.0, 0.2, 0.0),
        Vec3::new(0.0, 0.0, 0.2),
        Vec3::new(-5.0, 10.0, 0.0),
    );
    let image_from_probe = truth.inverse().expect("invertible");
    let (width, height) = (320usize, 300usize);
    let (mut frames, mut pixels) = (Vec::new(), Vec::new());
    for k in 0..45usize {
        let t = k as f64;
        let phantom_from_probe =
            Mat4::translation(Vec3::new(0.6 * (t * 0.7).sin(), 0.5 * (t * 0.4).cos(), 75.0 + 1.2 * t))
                * Mat4::rotation(Vec3::new(1.0, 0.0, 0.0), (4.0 * (t * 0.3).sin()).to_radians())
                * Mat4::rotation(Vec3::new(0.0, 1.0, 0.0), (5.0 * (t * 0.5).cos()).to_radians())
                * Mat4::rotation(Vec3::new(0.0, 0.0, 1.0), (3.0 * (t * 0.2).sin()).to_radians());
        let reference_from_probe = reference_from_phantom * phantom_from_probe;
        let image_from_phantom = image_from_probe * phantom_from_probe.inverse().expect("pose");
        let mut img = vec![10u8; width * height];
        for (f, b) in &wires {
            let (a, c) = (
                image_from_phantom.transform_point(Vec3::from_array(*f)),
                image_from_phantom.transform_point(Vec3::from_array(*b)),
            );
            let hit = a + (c - a) * (-a.z / (c.z - a.z));
            for y in 0..height {
                for x in 0..width {
                    let d2 = (x as f64 - hit.x).powi(2) + (y as f64 - hit.y).powi(2);
                    let v = 10.0 + 210.0 * (-d2 / (2.0 * 1.6 * 1.6)).exp();
                    img[y * width + x] = img[y * width + x].max(v as u8);
                }
            }
        }
        pixels.extend_from_slice(&img);
        let mut fields = formats::FrameFields { image_ok: true, timestamp_secs: Some(t * 0.1), ..Default::default() };
        fields.transforms.push((
            TransformName::new("Probe", "Reference"),
            reference_from_probe,
            Some(TransformStatus::Ok),
        ));
        frames.push(SequenceFrame { index: k, fields });
    }
    let sweep = dir.join("sweep.igs.mha");
    let seq = Sequence {
        width,
        height,
        channels: 1,
        element: ElementType::U8,
        stored_orientation: ImageOrientation::Mf,
        frames,
        global_fields: Vec::new(),
        pixels,
    };
    formats::write_sequence(&sweep, &seq).expect("sweep");
    let o = echo3d()
        .args(["calibrate", "spatial", "--json", "--config"])
        .arg(&config)
        .arg("--seq")
        .arg(&sweep)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    let m: Vec<f64> = v["probe_from_image"].as_array().expect("matrix").iter().filter_map(|x| x.as_f64()).collect();
    let mut a = [0.0; 16];
    a.copy_from_slice(&m);
    let found = Mat4::from_row_major(a);
    for corner in [[0.0, 0.0], [320.0, 0.0], [0.0, 300.0], [320.0, 300.0]] {
        let p = Vec3::new(corner[0], corner[1], 0.0);
        let d = (found.transform_point(p) - truth.transform_point(p)).length();
        assert!(d <= 0.5, "corner {corner:?} off by {d} mm: {v}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `calibrate segment` reports each frame's status and points: on the first ten frames of
/// PLUS's VLCUS sequence (written as a sequence of their own) it finds what the library
/// finds, frame by frame.
#[test]
fn calibrate_segment_reports_each_frame() {
    let config = calibration_file("PlusDeviceSet_iCal_CalibrationOnly_VLCUS_FrameGrabber.xml");
    let mut seq = formats::read_sequence(&calibration_file("SegmentationTest_VLCUS_RandomStepperMotionData2.igs.mha"))
        .expect("sequence");
    seq.frames.truncate(10);
    seq.pixels.truncate(10 * seq.frame_bytes());
    let dir = std::env::temp_dir().join(format!("echo3d-segment-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let ten = dir.join("ten.igs.mha");
    let _ = std::fs::remove_file(&ten);
    formats::write_sequence(&ten, &seq).expect("write");
    let o = echo3d()
        .args(["calibrate", "segment", "--json", "--seq"])
        .arg(&ten)
        .arg("--config")
        .arg(&config)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    let frames = v["frames"].as_array().expect("frames");
    assert_eq!(frames.len(), 10);
    let params = calib::plus_xml::read_segmentation(&config).expect("parameters");
    for (i, f) in frames.iter().enumerate() {
        let dots = calib::nwire::candidate_dots(seq.frame_pixels(i), seq.width, seq.height, &params).expect("dots");
        let ours = calib::nwire::find_pattern(&dots, &params);
        assert_eq!(f["status"] == "ok", ours.is_some(), "frame {i}: {f}");
        if let Some(p) = ours {
            let x = f["points_px"][0][0].as_f64().expect("a point");
            assert_eq!(x, p[0].x, "frame {i}");
        }
    }
    assert_eq!(v["segmented"].as_u64(), Some(frames.iter().filter(|f| f["status"] == "ok").count() as u64));
    let _ = std::fs::remove_dir_all(&dir);
}
