//! `replay` and `render` through the binary: replay's last image is reproduced by
//! rendering its `--out-volume` with the same camera and TF; JSON lines as documented.

use std::process::Command;

use bench::data::plus_file;

fn echo3d() -> Command {
    Command::new(env!("CARGO_BIN_EXE_echo3d"))
}

fn png(path: &std::path::Path) -> Vec<u8> {
    image::open(path).expect("png").to_rgb8().into_raw()
}

#[test]
fn render_of_replay_volume_reproduces_the_last_replay_image() {
    let dir = std::env::temp_dir().join(format!("echo3d-replay-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let view =
        ["--width", "64", "--height", "48", "--shading", "phong", "--mode", "over", "--step", "1.5", "--arity", "4"];
    let out = echo3d()
        .arg("replay")
        .arg(plus_file("SpinePhantomFreehand.igs.mha").expect("data"))
        .arg("--config")
        .arg(plus_file("SpinePhantom_LN_MAXI.xml").expect("data"))
        .arg("--out-dir")
        .arg(dir.join("frames"))
        .args(["--every", "10"])
        .arg("--out-volume")
        .arg(dir.join("final.mha"))
        .args(view)
        .arg("--json")
        .output()
        .expect("replay");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<serde_json::Value> = text.lines().map(|l| serde_json::from_str(l).expect("json line")).collect();
    assert_eq!(lines.len(), 22, "21 slices + summary");
    for l in &lines[..21] {
        for k in ["recon_ms", "shade_ms", "clip_ms", "sample_ms", "composite_ms", "total_ms"] {
            assert!(l[k].as_f64().is_some_and(|v| v >= 0.0), "{k} in {l}");
        }
    }
    let s = &lines[21];
    assert_eq!(s["summary"], true);
    assert_eq!((s["frames"].as_u64(), s["inserted"].as_u64(), s["accepted"].as_u64()), (Some(21), Some(21), Some(21)));
    assert!(s["latency_ms"]["p99"].as_f64().is_some_and(|v| v >= s["latency_ms"]["p50"].as_f64().unwrap_or(f64::MAX)));
    let mut frames: Vec<_> =
        std::fs::read_dir(dir.join("frames")).expect("frames").map(|e| e.expect("entry").path()).collect();
    frames.sort();
    assert_eq!(frames.len(), 3, "every 10th of 21 and the last: {frames:?}");
    let last = frames.last().expect("last").clone();
    assert!(last.ends_with("frame_0020.png"));

    let out = echo3d()
        .arg("render")
        .arg("--volume")
        .arg(dir.join("final.mha"))
        .arg("--out")
        .arg(dir.join("render.png"))
        .args(view)
        .arg("--json")
        .output()
        .expect("render");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (a, b) = (png(&last), png(&dir.join("render.png")));
    assert_eq!(a.len(), 64 * 48 * 3);
    let max = a.iter().zip(&b).map(|(x, y)| x.abs_diff(*y)).max().unwrap_or(0);
    assert!(max <= 1, "replay vs render differ by {max} grey levels");
    assert!(a.iter().any(|&v| v > 30), "the image shows something");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--tf auto` fits the B-mode preset to a real PLUS volume (PLUS's own reconstruction of
/// the spine phantom): the transparent range ends at the median of the non-zero voxels and
/// the ramp reaches its top at the 99.5th percentile, both computed here from the file's
/// bytes; the fitted function is reported and changes the picture.
#[test]
fn tf_auto_fits_a_real_volume() {
    let dir = std::env::temp_dir().join(format!("echo3d-tfauto-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let volume = bench::data::data_dir().expect("data").join("plus/ref/SpinePhantom_NN_MEAN.mha");
    // The uncompressed MetaImage's voxels follow its `ElementDataFile = LOCAL` line.
    let bytes = std::fs::read(&volume).expect("volume");
    let key = b"ElementDataFile = LOCAL\n";
    let at = bytes.windows(key.len()).position(|w| w == key).expect("LOCAL data") + key.len();
    let mut nonzero: Vec<u8> = bytes[at..].iter().copied().filter(|&v| v > 0).collect();
    nonzero.sort_unstable();
    let q = |f: f64| nonzero[((f * nonzero.len() as f64).ceil() as usize).clamp(1, nonzero.len()) - 1] as f64;
    let (median, top) = (q(0.5), q(0.995));
    let run = |tf: Option<&str>, name: &str| {
        let out_png = dir.join(name);
        let mut cmd = echo3d();
        cmd.arg("render").arg("--volume").arg(&volume).arg("--out").arg(&out_png);
        cmd.args(["--width", "96", "--height", "96", "--json"]);
        if let Some(tf) = tf {
            cmd.args(["--tf", tf]);
        }
        let out = cmd.output().expect("render");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let line: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
        (png(&out_png), line)
    };
    let (preset, _) = run(None, "preset.png");
    let (auto, line) = run(Some("auto"), "auto.png");
    let opacity = line["settings"]["tf"]["opacity"].as_array().expect("the fitted function is reported").clone();
    let x = |i: usize| opacity[i][0].as_f64().expect("x");
    assert!((x(1) - median).abs() <= 1.0, "transparent up to {} vs median {median}", x(1));
    assert!((x(3) - top).abs() <= 1.0, "ramp top at {} vs 99.5th percentile {top}", x(3));
    assert_ne!(auto, preset, "the fitted function changes the picture");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn render_rejects_a_bad_transfer_function_naming_the_file() {
    let dir = std::env::temp_dir().join(format!("echo3d-tf-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let tf = dir.join("bad-tf.json");
    std::fs::write(&tf, r#"{"opacity": [[0, 0.5], [10, 1.5]], "color": [[0, 1, 1, 1]]}"#).expect("write");
    let out = echo3d()
        .arg("render")
        .arg("--volume")
        .arg(plus_file("ref/SpinePhantom_NN_MEAN.mha").expect("data"))
        .arg("--out")
        .arg(dir.join("x.png"))
        .arg("--tf")
        .arg(&tf)
        .output()
        .expect("render");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad-tf.json") && err.contains("opacity point 1"), "{err}");
    assert!(!dir.join("x.png").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn tf_presets_parse() {
    let assets = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/tf");
    let mut n = 0;
    for e in std::fs::read_dir(&assets).expect("assets/tf") {
        let p = e.expect("entry").path();
        let text = std::fs::read_to_string(&p).expect("read");
        render::TransferFunction::from_json(&text, &p.display().to_string()).expect("preset parses");
        n += 1;
    }
    assert!(n >= 3);
    let bmode = std::fs::read_to_string(assets.join("bmode.json")).expect("bmode");
    assert_eq!(
        render::TransferFunction::from_json(&bmode, "bmode").expect("parse"),
        render::TransferFunction::default()
    );
}
