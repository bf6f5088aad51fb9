//! The hardening regressions through the binary: each input that used to panic, abort,
//! hang, destroy a file or answer silently wrong now gives a clear error (non-zero exit)
//! or a correct result, and touches no file but the named output.

use std::path::PathBuf;
use std::process::Command;

use bench::data::plus_file;

pub(crate) fn echo3d() -> Command {
    Command::new(env!("CARGO_BIN_EXE_echo3d"))
}

fn temp(name: &str) -> PathBuf {
    crate::scratch::dir("hardening").join(name)
}

/// Runs and expects failure; returns stderr.
pub(crate) fn fails(cmd: &mut Command) -> String {
    let out = cmd.output().expect("runs");
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "expected an error, got success: {err}");
    err
}

fn reconstruct(out: &std::path::Path) -> Command {
    let mut c = echo3d();
    c.args(["reconstruct", "--config"])
        .arg(plus_file("SpinePhantom_NN_MEAN.xml").expect("data"))
        .arg("--seq")
        .arg(plus_file("SpinePhantomFreehand.igs.mha").expect("data"))
        .arg("--out")
        .arg(out);
    c
}

#[test]
fn reconstruct_refuses_outputs_it_would_destroy() {
    // The input itself (a copy, so the shared data stay untouched if this ever failed).
    let seq = temp("input.igs.mha");
    std::fs::copy(plus_file("SpinePhantomFreehand.igs.mha").expect("data"), &seq).expect("copy");
    let before = std::fs::read(&seq).expect("read");
    let mut c = echo3d();
    c.args(["reconstruct", "--config"]).arg(plus_file("SpinePhantom_NN_MEAN.xml").expect("data"));
    c.arg("--seq").arg(&seq).arg("--out").arg(&seq);
    assert!(fails(&mut c).contains("input"));
    assert_eq!(std::fs::read(&seq).expect("read"), before, "the input is untouched");
    // A symbolic link stays a link; its target is untouched.
    let target = temp("target.mha");
    std::fs::write(&target, b"keep").expect("write");
    let link = temp("link.mha");
    let _ = std::fs::remove_file(&link);
    std::os::unix::fs::symlink(&target, &link).expect("symlink");
    assert!(fails(&mut reconstruct(&link)).contains("symbolic link"));
    assert!(std::fs::symlink_metadata(&link).expect("link").file_type().is_symlink());
    assert_eq!(std::fs::read(&target).expect("read"), b"keep");
    // A directory: refused, and no .partial left behind.
    let dir = temp("a-folder.mha");
    std::fs::create_dir_all(&dir).expect("dir");
    assert!(fails(&mut reconstruct(&dir)).contains("directory"));
    let leftovers: Vec<_> = std::fs::read_dir(dir.parent().expect("parent"))
        .expect("list")
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().contains(".partial"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    // A FIFO (a special file) is refused, not replaced by a regular file.
    let fifo = temp("pipe.mha");
    let _ = std::fs::remove_file(&fifo);
    if Command::new("mkfifo").arg(&fifo).status().is_ok_and(|s| s.success()) {
        assert!(fails(&mut reconstruct(&fifo)).contains("not a regular file"));
        assert!(!std::fs::symlink_metadata(&fifo).expect("fifo").is_file());
    }
    // An extension that is no volume format.
    assert!(fails(&mut reconstruct(&temp("volume.png"))).contains(".mha, .mhd or .nrrd"));
}

#[test]
fn render_checks_its_output_and_its_camera_before_working() {
    let vol = temp("small.mha");
    let mut c = reconstruct(&vol);
    assert!(c.output().expect("runs").status.success());
    let render = |extra: &[&str], out: &str| {
        let mut c = echo3d();
        c.args(["render", "--volume"]).arg(&vol).arg("--out").arg(temp(out)).args(["--width", "32", "--height", "24"]);
        c.args(extra);
        c
    };
    assert!(fails(&mut render(&[], "image.jpg")).contains(".png"));
    let e = fails(&mut render(&["--eye", "0,0,100", "--target", "0,0,0", "--up", "0,0,1"], "a.png"));
    assert!(e.contains("--up") && e.contains("parallel"), "{e}");
    let e = fails(&mut render(&["--up", "0,0,0"], "b.png"));
    assert!(e.contains("--up") && e.contains("non-zero"), "{e}");
    // The same volume file as output.
    let mut c = echo3d();
    c.args(["render", "--volume"]).arg(&vol).arg("--out").arg(&vol);
    assert!(fails(&mut c).contains(".png"));
}

#[test]
fn sizes_beyond_the_memory_budget_are_errors_not_aborts() {
    let vol = temp("budget.mha");
    assert!(reconstruct(&vol).output().expect("runs").status.success());
    let mut c = echo3d();
    c.env("ECHO3D_MEMORY_BUDGET_MB", "256");
    c.args(["render", "--volume"]).arg(&vol).arg("--out").arg(temp("big.png"));
    c.args(["--width", "8192", "--height", "8192"]);
    let e = fails(&mut c);
    assert!(e.contains("8192 x 8192") && e.contains("budget"), "{e}");
    let mut c = echo3d();
    c.env("ECHO3D_MEMORY_BUDGET_MB", "256");
    c.args(["acquire", "--source", "sim", "--frames", "5", "--seconds", "30", "--width", "8192", "--height", "8192"]);
    let e = fails(&mut c);
    assert!(e.contains("budget"), "{e}");
    // A grid too fine for the budget: refused before the rig starts (no broken-pipe noise).
    let mut c = echo3d();
    c.args(["acquire", "--source", "sim", "--frames", "5", "--spacing", "0.01"]);
    let e = fails(&mut c);
    assert!(e.contains("--spacing") || e.contains("grid"), "{e}");
    assert!(!e.to_lowercase().contains("broken pipe"), "{e}");
}

#[test]
fn durations_and_fault_sizes_are_validated() {
    for bad in ["NaN", "inf", "-3", "0"] {
        let flag = format!("--seconds={bad}");
        let e = fails(echo3d().args(["acquire", "--source", "sim", &flag]));
        assert!(e.contains("seconds"), "{bad}: {e}");
        let e = fails(echo3d().args(["arm-sim", &flag]));
        assert!(e.contains("seconds"), "{bad}: {e}");
    }
    let e = fails(echo3d().args(["arm-sim", "--garbage", "1000000000000"]));
    assert!(e.contains("garbage"), "{e}");
}

#[test]
fn arm_sim_never_deletes_a_file_it_did_not_make() {
    let path = temp("not-a-link");
    std::fs::write(&path, b"precious").expect("write");
    let e = fails(echo3d().args(["arm-sim", "--seconds", "1", "--link"]).arg(&path));
    assert!(e.contains("not a link"), "{e}");
    assert_eq!(std::fs::read(&path).expect("still there"), b"precious");
    // Its own link goes away when it stops (SIGTERM included).
    let link = temp("arm-link");
    let _ = std::fs::remove_file(&link);
    let mut child = echo3d().args(["arm-sim", "--link"]).arg(&link).spawn().expect("arm-sim");
    let t0 = std::time::Instant::now();
    while std::fs::symlink_metadata(&link).is_err() && t0.elapsed().as_secs() < 180 {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    assert!(std::fs::symlink_metadata(&link).is_ok(), "the link appears");
    let _ = Command::new("kill").args(["-TERM", &child.id().to_string()]).status();
    let status = child.wait().expect("exits");
    assert!(status.success(), "SIGTERM is a clean stop: {status:?}");
    assert!(std::fs::symlink_metadata(&link).is_err(), "the link is removed");
}

#[test]
fn an_os_error_is_said_once() {
    let missing = temp("no-such-config.xml");
    let mut c = echo3d();
    c.args(["reconstruct", "--config"]).arg(&missing).arg("--seq");
    c.arg(plus_file("SpinePhantomFreehand.igs.mha").expect("data")).arg("--out").arg(temp("x.mha"));
    let e = fails(&mut c);
    assert_eq!(e.matches("No such file or directory").count(), 1, "{e}");
    assert!(e.contains("no-such-config.xml"), "{e}");
}

#[test]
fn a_volume_with_a_degenerate_geometry_is_refused_not_rendered_flat() {
    for (field, value) in [
        ("ElementSpacing", "0 1 1"),
        ("ElementSpacing", "-1 1 1"),
        ("ElementSpacing", "nan 1 1"),
        ("ElementSpacing", "1e-30 1 1"),
        ("Offset", "nan 0 0"),
    ] {
        let path = temp(&format!("degenerate-{}.mha", value.replace(' ', "_")));
        let mut h = String::from("ObjectType = Image\nNDims = 3\nDimSize = 4 4 4\nElementType = MET_UCHAR\n");
        h += &format!("{field} = {value}\nElementDataFile = LOCAL\n");
        let mut b = h.into_bytes();
        b.extend(std::iter::repeat_n(100u8, 64));
        std::fs::write(&path, b).expect("write");
        let mut c = echo3d();
        c.args(["render", "--volume"]).arg(&path).arg("--out").arg(temp("flat.png"));
        let e = fails(&mut c);
        assert!(
            e.contains("degenerate-") && (e.contains("spacing") || e.contains("origin") || e.contains(field)),
            "{field} {value}: {e}"
        );
    }
}

#[test]
fn a_serial_path_that_is_no_arm_is_an_error_naming_it() {
    let regular = temp("regular-file");
    std::fs::write(&regular, b"not a port").expect("write");
    for path in [regular.display().to_string(), "/dev/null".into(), temp("no-such-port").display().to_string()] {
        let e = fails(echo3d().args([
            "acquire",
            "--source",
            &format!("serial:{path}"),
            "--frames",
            "3",
            "--seconds",
            "10",
        ]));
        assert!(e.contains(&path) && e.contains("serial port"), "{path}: {e}");
    }
}
