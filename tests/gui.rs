//! The real app in `egui_kittest` on a CPU wgpu adapter (Mesa lavapipe): it streams from
//! the simulated scanner, the 3-D image changes as slices arrive, and the controls reach
//! the worker.

use std::time::{Duration, Instant};

use echo3d::gui::EchoApp;
use echo3d::render_cmd::ViewArgs;
use egui_kittest::kittest::Queryable;
use egui_kittest::Harness;

fn wait_until(h: &mut Harness<'_, EchoApp>, secs: f64, mut done: impl FnMut(&EchoApp) -> bool) -> bool {
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < secs {
        h.step();
        if done(h.state()) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

#[test]
fn app_streams_and_applies_controls() {
    let mut view = ViewArgs::parse_defaults();
    view.width = 96;
    view.height = 72;
    let mut h =
        Harness::builder().with_size([900.0, 640.0]).wgpu().build_eframe(|cc| EchoApp::new(&cc.egui_ctx, &view));
    assert!(wait_until(&mut h, 30.0, |a| a.output().version >= 1), "the first (empty) image");
    let empty = h.state().output().image.clone();
    assert!(wait_until(&mut h, 30.0, |a| a.output().metrics.inserted >= 5), "frames reach the volume");
    // The sweep starts in water at one end of the doll; the image changes once it is reached.
    assert!(wait_until(&mut h, 40.0, |a| a.output().image != empty), "the 3-D image changes as slices arrive");
    let before = h.state().output().image.clone();
    let n0 = h.state().output().metrics.inserted;
    assert!(wait_until(&mut h, 30.0, |a| a.output().metrics.inserted >= n0 + 15 && a.output().image != before));
    let m = &h.state().output().metrics;
    assert!(m.acquired >= m.inserted && m.pose_samples > 0, "{m:?}");

    h.get_by_label("MIP").click();
    assert!(
        wait_until(&mut h, 30.0, |a| a
            .output()
            .settings
            .as_ref()
            .is_some_and(|s| s.mode == render::CompositeMode::Mip)),
        "the worker renders MIP"
    );
    h.get_by_label("Linear").click();
    assert!(
        wait_until(&mut h, 30.0, |a| a
            .output()
            .settings
            .as_ref()
            .is_some_and(|s| s.cache == render::CacheKind::Linear)),
        "the worker switched to the linear cache"
    );
    h.get_by_label("D-buffer").click();
    h.get_by_label("Cyrus-Beck").click();
    assert!(wait_until(&mut h, 30.0, |a| a
        .output()
        .settings
        .as_ref()
        .is_some_and(|s| s.clipping == render::Clipping::CyrusBeck)));
}
