//! Camera manipulation, regridding and stored settings, without a window.

use engine::sources::live_recon_params;
use geom::{Aabb, Vec3};
use render::{Camera, Projection};

use super::prefs::Prefs;
use super::view3d::{home, mm_per_pixel, orbit, pan, zoom};

fn cam() -> Camera {
    let b = Aabb { min: Vec3::new(-50.0, -20.0, 0.0), max: Vec3::new(50.0, 80.0, 60.0) };
    Camera::framing(&b, 200, 150)
}

fn close(a: Vec3, b: Vec3, tol: f64) -> bool {
    (a - b).length() <= tol
}

#[test]
fn orbit_turns_about_the_target_and_comes_back() {
    let c = cam();
    let d = (c.eye - c.target).length();
    let mut o = c;
    for _ in 0..36 {
        o = orbit(&o, 10.0, 0.0);
        assert!(((o.eye - o.target).length() - d).abs() < 1e-9 * d);
    }
    assert!(close(o.eye, c.eye, 1e-9 * d), "{:?} vs {:?}", o.eye, c.eye);
    // Pitch up and back down again.
    let p = orbit(&orbit(&c, 0.0, 20.0), 0.0, -20.0);
    assert!(close(p.eye, c.eye, 1e-9 * d));
    assert_eq!(p.target, c.target);
}

#[test]
fn orbit_stops_short_of_the_poles() {
    let c = cam();
    let mut o = c;
    for _ in 0..100 {
        o = orbit(&o, 0.0, 5.0);
    }
    let f = (o.target - o.eye).normalized();
    let angle = f.dot(c.up.normalized()).abs().acos().to_degrees();
    assert!(angle >= 3.0 - 1e-9 && angle.is_finite(), "{angle} degrees from the up axis");
    // Huge and non-finite inputs leave a usable camera.
    let h = orbit(&c, 1e12, 1e12);
    assert!(h.eye.is_finite());
}

#[test]
fn zoom_and_pan_extremes() {
    let c = cam();
    let d = (c.eye - c.target).length();
    let z = zoom(&c, 0.5);
    assert!(((z.eye - z.target).length() - 0.5 * d).abs() < 1e-9 * d);
    // Never through the target, never NaN.
    let near = zoom(&c, 1e-30);
    assert!(((near.eye - near.target).length() - 1.0).abs() < 1e-9);
    for bad in [f64::NAN, f64::INFINITY, -2.0, 0.0] {
        assert_eq!(zoom(&c, bad), c, "factor {bad}");
    }
    let mut o = c;
    o.projection = Projection::Orthographic { height_mm: 100.0 };
    assert_eq!(zoom(&o, 2.0).projection, Projection::Orthographic { height_mm: 200.0 });
    assert_eq!(zoom(&o, 1e-9).projection, Projection::Orthographic { height_mm: 1.0 });
    // Pan: the target moves by pixels x mm-per-pixel, in the view plane.
    let s = mm_per_pixel(&c);
    let p = pan(&c, 10.0, -4.0);
    let shift = p.target - c.target;
    assert!((shift.length() - s * (10f64.hypot(4.0))).abs() < 1e-9 * d);
    assert!(shift.dot((c.target - c.eye).normalized()).abs() < 1e-9 * d);
    assert!(close(p.eye - p.target, c.eye - c.target, 1e-9 * d));
    // A point under the pointer stays under it (perspective, at the target depth).
    let (x0, y0) = c.project(c.target).expect("in front");
    let (x1, y1) = p.project(c.target).expect("in front");
    assert!((x1 - x0 - 10.0).abs() < 1e-6 && (y1 - y0 + 4.0).abs() < 1e-6, "{x0},{y0} -> {x1},{y1}");
}

#[test]
fn home_frames_the_grid() {
    let g = recon::Grid::new(Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 1.0, 1.0), [101, 51, 31]).expect("grid");
    let far = zoom(&orbit(&cam(), 77.0, 13.0), 9.0);
    let h = home(&far, &g);
    assert_eq!((h.width, h.height), (far.width, far.height));
    assert!(close(h.target, Vec3::new(50.0, 25.0, 15.0), 1e-9));
}

#[test]
fn stored_settings_round_trip_and_survive_garbage() {
    let view = render::ViewSpec::default();
    let grid = recon::Grid::new(Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 1.0, 1.0), [40, 30, 20]).expect("grid");
    let mut s = view.to_settings(&grid).expect("settings");
    s.mode = render::CompositeMode::Mip;
    s.cache = render::CacheKind::Linear;
    s.clipping = render::Clipping::CyrusBeck;
    s.step_voxels = 0.5;
    s.tf.opacity[1][1] = 0.25;
    let mut p = Prefs::default();
    p.set_render(&s);
    let back = Prefs::from_json(&p.to_json());
    assert_eq!(back, p);
    assert_eq!(back.apply_render(&s), s);
    let mut recon = live_recon_params(Some(recon::MethodKind::Octahedral), 2);
    recon.policy = recon::UpdatePolicy::CompleteReplace { stale_after_frames: 9 };
    p.set_recon(&recon);
    assert_eq!(Prefs::from_json(&p.to_json()).apply_recon(&recon), recon);
    // Unreadable or invalid stored values fall back to defaults.
    assert_eq!(Prefs::from_json("not json"), Prefs::default());
    // A stored TF that is invalid (x not ascending) is replaced by the default; the
    // other choices are kept.
    let mut bad = p.clone();
    bad.tf.opacity = vec![[10.0, 0.5], [5.0, 0.2]];
    assert!(bad.tf.validate().is_err(), "the stored TF must really be invalid");
    let read = Prefs::from_json(&bad.to_json());
    assert_eq!(read.tf, render::TransferFunction::default());
    assert_eq!(Prefs { tf: p.tf.clone(), ..read }, p);
}

#[test]
fn tf_files_and_volume_export_round_trip() {
    let dir = std::env::temp_dir().join(format!("echo3d-gui-files-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let mut tf = render::TransferFunction::default();
    tf.opacity[2] = [130.0, 0.125];
    tf.color.insert(1, [30.0, 0.1, 0.2, 0.3]);
    let path = dir.join("tf.json");
    let done = super::files::save_tf(path.clone(), tf.clone()).recv().expect("reply");
    assert!(done.expect("saved").contains("tf.json"));
    assert_eq!(super::files::load_tf(&path).expect("loads"), tf);
    // A bad file names itself and the problem.
    std::fs::write(&path, r#"{"opacity": [[10, 0.5], [5, 0.2]], "color": [[0, 1, 1, 1]]}"#).expect("write");
    let e = format!("{:#}", super::files::load_tf(&path).expect_err("descending x"));
    assert!(e.contains("tf.json") && e.contains("ascending"), "{e}");
    // Volume export: .mha and .nrrd read back with the grid and the values.
    let grid = recon::Grid::new(Vec3::new(-1.5, 2.0, 3.0), Vec3::new(0.5, 0.5, 0.5), [5, 4, 3]).expect("grid");
    let values: Vec<u8> = (0..60).collect();
    for name in ["v.mha", "v.nrrd"] {
        let snap =
            engine::VolumeSnapshot { grid, values: values.clone(), params: live_recon_params(None, 1), inserted: 7 };
        let out = dir.join(name);
        super::files::export_volume(out.clone(), snap).recv().expect("reply").expect("written");
        let img = formats::read_image(&out).expect("reads back");
        assert_eq!(img.dims, vec![5, 4, 3]);
        assert_eq!(img.data, values);
        assert_eq!(img.origin_mm, vec![-1.5, 2.0, 3.0]);
        assert_eq!(img.spacing_mm, vec![0.5, 0.5, 0.5]);
    }
    // An unwritable place is an error naming it, not a panic.
    let bad = dir.join("no-such-dir").join("v.mha");
    let snap = engine::VolumeSnapshot { grid, values, params: live_recon_params(None, 1), inserted: 0 };
    let e = super::files::export_volume(bad, snap).recv().expect("reply").expect_err("no folder");
    assert!(e.contains("no-such-dir"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}
