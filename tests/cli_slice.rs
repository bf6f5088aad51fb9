//! `echo3d slice`: planes of the grid's axes are the voxel rows exactly; an oblique plane
//! agrees with SimpleITK's `ResampleImageFilter` (linear) on the same plane, read from the
//! MetaImage we write (origin, spacing and direction place it in the volume's frame); a
//! plane that misses the volume is an empty image, not an error; bad flags name the flag.

use std::path::PathBuf;
use std::process::Command;

use bench::data::data_dir;

fn echo3d() -> Command {
    Command::new(env!("CARGO_BIN_EXE_echo3d"))
}

fn temp(name: &str) -> PathBuf {
    crate::scratch::dir("slice").join(name)
}

fn volume() -> PathBuf {
    data_dir().expect("../shared/data").join("plus/ref/SpinePhantom_NN_MEAN.mha")
}

fn run_json(c: &mut Command) -> serde_json::Value {
    let out = c.arg("--json").output().expect("slice");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.lines().last().expect("a line")).expect("json")
}

#[test]
fn axis_planes_are_the_voxel_rows() {
    let vol = formats::read_image(&volume()).expect("volume");
    let d = [vol.dims[0], vol.dims[1], vol.dims[2]];
    let k = d[2] / 2;
    let at = vol.origin_mm[2] + k as f64 * vol.spacing_mm[2];
    for interp in ["nearest", "linear"] {
        let out = temp(&format!("axial-{interp}.mha"));
        let mut c = echo3d();
        c.args(["slice", "--volume"]).arg(volume()).arg("--out").arg(&out);
        c.args(["--plane", "axial", "--at", &at.to_string(), "--interp", interp]);
        let j = run_json(&mut c);
        assert_eq!(j["size"], serde_json::json!([d[0], d[1]]), "{j}");
        let s = formats::read_image(&out).expect("slice");
        assert_eq!(s.dims, vec![d[0], d[1], 1]);
        let row = &vol.data[k * d[0] * d[1]..(k + 1) * d[0] * d[1]];
        assert_eq!(s.data, row, "{interp}: the axial plane at voxel row {k}");
    }
}

#[test]
fn an_oblique_plane_agrees_with_simpleitk() {
    let out = temp("oblique.mha");
    let mut c = echo3d();
    c.args(["slice", "--volume"]).arg(volume()).arg("--out").arg(&out);
    c.args(["--plane", "origin:-38,192,55:u:1,1,0:v:-1,1,1", "--size", "160,120", "--spacing", "0.4"]);
    let j = run_json(&mut c);
    assert!(j["reached"].as_u64().is_some_and(|n| n > 5000), "the plane crosses the volume: {j}");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/support/resample_slice.py");
    let py = Command::new("python3").arg(script).arg(volume()).arg(&out).output().expect("python3 with SimpleITK");
    assert!(py.status.success(), "{}", String::from_utf8_lossy(&py.stderr));
    let r: serde_json::Value = serde_json::from_slice(&py.stdout).expect("json");
    assert!(r["compared"].as_u64().is_some_and(|n| n > 5000), "{r}");
    assert!(r["within_one"].as_f64().is_some_and(|f| f >= 0.99), "SimpleITK disagrees: {r}");
    // A PNG of the same plane, windowed.
    let png = temp("oblique.png");
    let mut c = echo3d();
    c.args(["slice", "--volume"]).arg(volume()).arg("--out").arg(&png);
    c.args(["--plane", "origin:-38,192,55:u:1,1,0:v:-1,1,1", "--size", "160,120", "--window", "200", "--level", "100"]);
    run_json(&mut c);
    assert_eq!(image::open(&png).expect("png").to_rgb8().dimensions(), (160, 120));
}

#[test]
fn a_plane_off_the_volume_is_empty_and_bad_flags_are_named() {
    let out = temp("off.png");
    let mut c = echo3d();
    c.args(["slice", "--volume"]).arg(volume()).arg("--out").arg(&out).args(["--plane", "axial", "--at", "1e5"]);
    let o = c.output().expect("slice");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("misses the volume"));
    for (flag, value) in [("--plane", "origin:0,0,0:u:1,0,0:v:1,0,0"), ("--interp", "cubic"), ("--size", "0,10")] {
        let mut c = echo3d();
        c.args(["slice", "--volume"]).arg(volume()).arg("--out").arg(temp("bad.png"));
        if flag == "--size" {
            c.args(["--plane", "origin:0,0,0:u:1,0,0:v:0,1,0"]);
        } else if flag != "--plane" {
            c.args(["--plane", "axial"]);
        }
        let o = c.args([flag, value]).output().expect("slice");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && (e.contains(flag) || e.contains("--plane")), "{flag} {value}: {e}");
    }
}

/// The measurements export is a 3D Slicer markups file: it validates against Slicer's
/// published schema (Python `jsonschema`), one Line per ruler with its two points (LPS)
/// and its length; a second file that breaks the schema is refused by the same check.
#[test]
fn markups_export_validates_against_slicers_schema() {
    use formats::markups::{write_markups, Ruler};
    let rulers = vec![
        Ruler { name: "L1".into(), points_mm: [[-38.0, 192.0, 55.0], [-30.0, 198.0, 55.0]] },
        Ruler { name: "L2".into(), points_mm: [[0.5, 1.5, 2.5], [0.5, 1.5, 12.5]] },
    ];
    let out = temp("rulers.mrk.json");
    write_markups(&out, &rulers).expect("written");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/support/validate_markups.py");
    let py = Command::new("python3").arg(script).arg(&out).output().expect("python3 with jsonschema");
    assert!(py.status.success(), "{}", String::from_utf8_lossy(&py.stderr));
    let r: serde_json::Value = serde_json::from_slice(&py.stdout).expect("json");
    let m = &r["markups"];
    assert_eq!(m.as_array().map(Vec::len), Some(2), "{r}");
    assert_eq!(m[0]["type"], "Line");
    assert_eq!(m[0]["coordinateSystem"], "LPS");
    assert_eq!(m[1]["points"], serde_json::json!([[0.5, 1.5, 2.5], [0.5, 1.5, 12.5]]));
    assert_eq!(m[1]["length"], 10.0);
    assert!((m[0]["length"].as_f64().expect("length") - 10.0).abs() < 1e-12);
    // The check can fail: a markup with an unknown type is refused by the schema.
    let bad = temp("bad.mrk.json");
    let mut doc = formats::markups::markups_json(&rulers);
    doc["markups"][0]["type"] = "Ruler".into();
    std::fs::write(&bad, doc.to_string()).expect("written");
    let py = Command::new("python3").arg(script).arg(&bad).output().expect("python3");
    assert!(!py.status.success(), "an invalid markups file passed the schema");
}
