//! A real window under Xvfb: `echo3d gui --screenshot OUT.png --after-frames N` opens the
//! app on the simulated scanner, waits for N slices, saves the window and exits. The image
//! must show the dark side panel and a rendered volume (not blank). Needs `xvfb-run`
//! (Debian's `xvfb`; `.ci/run` installs it).

use std::process::Command;

#[test]
fn real_window_screenshot_shows_panels_and_volume() {
    let have_xvfb = Command::new("sh").args(["-c", "command -v xvfb-run"]).output().is_ok_and(|o| o.status.success());
    assert!(have_xvfb, "xvfb-run is needed for this test: apt-get install xvfb (.ci/run does)");
    let out_png = std::env::temp_dir().join(format!("echo3d-window-{}.png", std::process::id()));
    // Bounded: a window that never reaches its slices fails instead of hanging CI.
    let out = Command::new("timeout")
        .args(["180", "xvfb-run", "-a", "-s", "-screen 0 1280x800x24"])
        .arg(env!("CARGO_BIN_EXE_echo3d"))
        // 120 slices (about 4 s): the sweep has passed into the doll by then.
        .args(["gui", "--width", "160", "--height", "120", "--after-frames", "120", "--screenshot"])
        .arg(&out_png)
        .output()
        .expect("xvfb-run");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let img = image::open(&out_png).expect("screenshot png").to_rgba8();
    let (w, h) = img.dimensions();
    assert!(w >= 800 && h >= 600, "window size {w}x{h}");
    // The left panel (x < 250) is egui's dark grey, with lighter text on it.
    let panel: Vec<[u8; 4]> = (0..h)
        .step_by(7)
        .flat_map(|y| (0..240).step_by(7).map(move |x| (x, y)))
        .map(|(x, y)| img.get_pixel(x, y).0)
        .collect();
    let grey = panel.iter().filter(|p| p[0] > 15 && p[0] < 60 && p[0].abs_diff(p[2]) < 8).count();
    let text = panel.iter().filter(|p| p[0] > 120).count();
    assert!(grey > panel.len() / 2 && text > 0, "side panel: {grey} grey, {text} text of {}", panel.len());
    // The 3-D view (between the side panels) holds a black background and a lit volume.
    let view: Vec<[u8; 4]> = (40..h - 40)
        .step_by(5)
        .flat_map(|y| (300..w - 310).step_by(5).map(move |x| (x, y)))
        .map(|(x, y)| img.get_pixel(x, y).0)
        .collect();
    let black = view.iter().filter(|p| p[0] < 8 && p[1] < 8 && p[2] < 8).count();
    let lit = view.iter().filter(|p| p[0] > 60).count();
    assert!(black > view.len() / 4 && lit > 20, "3-D view: {black} black, {lit} lit of {}", view.len());
    // The right panel (B-mode frame, TF editor) is panel grey with some lighter pixels.
    let right: Vec<[u8; 4]> = (0..h)
        .step_by(7)
        .flat_map(|y| (w - 280..w - 10).step_by(7).map(move |x| (x, y)))
        .map(|(x, y)| img.get_pixel(x, y).0)
        .collect();
    let grey = right.iter().filter(|p| p[0] > 15 && p[0] < 60 && p[0].abs_diff(p[2]) < 8).count();
    let light = right.iter().filter(|p| p[0] > 100).count();
    assert!(grey > right.len() / 3 && light > 0, "right panel: {grey} grey, {light} light of {}", right.len());
    let _ = std::fs::remove_file(&out_png);
}
