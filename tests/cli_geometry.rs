//! Cutaways, highlights and polygons through the binary (`render`, `replay`, `acquire`)
//! on PLUS's reconstruction of the spine phantom, and their bad input.

use std::path::Path;
use std::process::Command;

use bench::data::plus_file;

fn echo3d() -> Command {
    Command::new(env!("CARGO_BIN_EXE_echo3d"))
}

fn rgb(path: &Path) -> Vec<[u8; 3]> {
    image::open(path).expect("png").to_rgb8().pixels().map(|p| p.0).collect()
}

/// Looking down -z at the spine volume (x -74.5..-1.5, y 165.6..218.1, z 29.1..81.1 mm).
const VIEW: [&str; 12] = [
    "--width",
    "48",
    "--height",
    "40",
    "--eye=-38,191.8,300",
    "--target=-38,191.8,55",
    "--up",
    "0,1,0",
    "--tf",
    "auto",
    "--fov",
    "20",
];

fn render(dir: &Path, name: &str, extra: &[&str]) -> Vec<[u8; 3]> {
    let out = echo3d()
        .arg("render")
        .arg("--volume")
        .arg(plus_file("ref/SpinePhantom_NN_MEAN.mha").expect("data"))
        .arg("--out")
        .arg(dir.join(name))
        .args(VIEW)
        .args(extra)
        .output()
        .expect("render");
    assert!(out.status.success(), "{extra:?}: {}", String::from_utf8_lossy(&out.stderr));
    rgb(&dir.join(name))
}

#[test]
fn render_draws_cutaways_highlights_and_polygons() {
    let dir = std::env::temp_dir().join(format!("echo3d-geometry-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let plain = render(&dir, "plain.png", &[]);
    assert!(plain.iter().filter(|p| p[0] > 20).count() > 100, "the volume shows");
    // Cutting everything away leaves the black background.
    let all = render(&dir, "cut-all.png", &["--cutaway", "box:-1e4,-1e4,-1e4,1e4,1e4,1e4"]);
    assert!(all.iter().all(|p| *p == [0, 0, 0]), "everything cut");
    // Cutting the half x > -38 away changes only that half (the eye sits over x = -38).
    let half = render(&dir, "cut-half.png", &["--cutaway", "box:-38,0,0,100,400,200"]);
    let (mut left_same, mut right_changed) = (true, 0);
    for (i, (a, b)) in plain.iter().zip(&half).enumerate() {
        let x = i % 48;
        if x < 20 {
            left_same &= a == b;
        }
        if x > 28 && a != b {
            right_changed += 1;
        }
    }
    assert!(left_same, "the other half is untouched");
    assert!(right_changed > 50, "{right_changed}");
    // A red highlight over everything: no green or blue left, red where the volume is.
    let red = render(&dir, "red.png", &["--highlight", "box:-1e4,-1e4,-1e4,1e4,1e4,1e4:1,0,0,1"]);
    assert!(red.iter().all(|p| p[1] == 0 && p[2] == 0));
    assert!(red.iter().filter(|p| p[0] > 20).count() > 100);
    // An opaque green quad between the eye and the volume hides it.
    let polygons = dir.join("polygons.json");
    std::fs::write(
        &polygons,
        r#"[{"name": "screen", "vertices_mm": [[-1000, -1000, 200], [1000, -1000, 200], [1000, 1000, 200], [-1000, 1000, 200]], "rgba": [0, 1, 0, 1]}]"#,
    )
    .expect("write");
    let green = render(&dir, "green.png", &["--polygons", polygons.to_str().expect("utf-8")]);
    assert!(green.iter().all(|p| *p == [0, 255, 0]), "{:?}", &green[..4]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_geometry_names_the_option_or_the_file() {
    let dir = std::env::temp_dir().join(format!("echo3d-geometry-bad-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let run = |extra: &[&str]| {
        let out = echo3d()
            .arg("render")
            .arg("--volume")
            .arg(plus_file("ref/SpinePhantom_NN_MEAN.mha").expect("data"))
            .arg("--out")
            .arg(dir.join("x.png"))
            .args(extra)
            .output()
            .expect("render");
        assert!(!out.status.success(), "{extra:?} accepted");
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    assert!(run(&["--cutaway", "box:1,2,3"]).contains("--cutaway"));
    assert!(run(&["--cutaway", "box:0,0,0,0,1,1"]).contains("below"));
    assert!(run(&["--highlight", "box:0,0,0,1,1,1:1,0,0"]).contains("--highlight"));
    let bad = dir.join("bad.json");
    std::fs::write(&bad, r#"[{"vertices_mm": [[0, 0, 0], [1, 0, 0]], "rgba": [1, 0, 0, 1]}]"#).expect("write");
    let e = run(&["--polygons", bad.to_str().expect("utf-8")]);
    assert!(e.contains("bad.json") && e.contains("3 to 64 vertices"), "{e}");
    let e = run(&["--polygons", dir.join("missing.json").to_str().expect("utf-8")]);
    assert!(e.contains("missing.json"), "{e}");
    assert!(!dir.join("x.png").exists(), "no image written");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `replay` and `acquire` take the same options: a cutaway over everything leaves every
/// published image black while the volume still builds.
#[test]
fn replay_and_acquire_draw_the_objects() {
    let dir = std::env::temp_dir().join(format!("echo3d-geometry-live-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let out = echo3d()
        .arg("replay")
        .arg(plus_file("SpinePhantomFreehand.igs.mha").expect("data"))
        .arg("--config")
        .arg(plus_file("SpinePhantom_NN_MEAN.xml").expect("data"))
        .arg("--out-dir")
        .arg(dir.join("frames"))
        .args(["--every", "10", "--width", "32", "--height", "24"])
        .args(["--cutaway", "box:-1e4,-1e4,-1e4,1e4,1e4,1e4"])
        .output()
        .expect("replay");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for f in std::fs::read_dir(dir.join("frames")).expect("frames") {
        let p = f.expect("entry").path();
        assert!(rgb(&p).iter().all(|p| *p == [0, 0, 0]), "{}", p.display());
    }
    let out = echo3d()
        .args(["acquire", "--source", "sim", "--frames", "15", "--json"])
        .args(["--highlight", "box:0,0,0,100,100,100:0,1,0,2", "--cutaway", "box:0,0,0,50,50,50"])
        .arg("--out-volume")
        .arg(dir.join("v.mha"))
        .output()
        .expect("acquire");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(dir.join("v.mha").exists());
    let _ = std::fs::remove_dir_all(&dir);
}
