//! The tests' scratch paths under the system's temp dir, `echo3d-NAME-PID[EXT]`. The tests
//! of this binary share one while it runs, so none of them removes it; instead the first
//! use of a name in a run removes what earlier runs left under that name (entries whose
//! PID is no running process: Linux's `/proc`), so a run leaves at most its own.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Names whose leftovers this run has removed.
static SWEPT: Mutex<Vec<String>> = Mutex::new(Vec::new());

/// `echo3d-NAME-PID` + `ext` (`""` or a dotted extension) under the temp dir, after the
/// leftovers of earlier runs under `name` are removed.
pub fn path(name: &str, ext: &str) -> PathBuf {
    sweep(name);
    std::env::temp_dir().join(format!("echo3d-{name}-{}{ext}", std::process::id()))
}

/// [`path`] as a folder, made if missing.
pub fn dir(name: &str) -> PathBuf {
    let d = path(name, "");
    std::fs::create_dir_all(&d).expect("scratch folder");
    d
}

/// Removes, once a run, `echo3d-NAME-PID[.EXT]` entries of processes that have ended.
fn sweep(name: &str) {
    let mut swept = SWEPT.lock().unwrap_or_else(|e| e.into_inner());
    if swept.iter().any(|n| n == name) {
        return;
    }
    swept.push(name.to_string());
    let prefix = format!("echo3d-{name}-");
    let Ok(entries) = std::fs::read_dir(std::env::temp_dir()) else { return };
    for entry in entries.flatten() {
        let file_name = entry.file_name();
        let Some(rest) = file_name.to_str().and_then(|f| f.strip_prefix(&prefix)) else { continue };
        let pid = rest.split('.').next().unwrap_or("");
        if pid.is_empty() || !pid.bytes().all(|b| b.is_ascii_digit()) || ended(pid) != Some(true) {
            continue;
        }
        let p = entry.path();
        let _ = if p.is_dir() { std::fs::remove_dir_all(&p) } else { std::fs::remove_file(&p) };
    }
}

/// Whether process `pid` has ended; `None` where that cannot be told (off Linux).
fn ended(pid: &str) -> Option<bool> {
    if pid == std::process::id().to_string() {
        return Some(false);
    }
    cfg!(target_os = "linux").then(|| !Path::new("/proc").join(pid).exists())
}

#[test]
fn leftovers_of_ended_runs_are_removed_and_this_runs_kept() {
    // A PID no process has (Linux's PIDs stay below 2^22).
    let gone = std::env::temp_dir().join("echo3d-scratch-selftest-4294967295.txt");
    let other = std::env::temp_dir().join("echo3d-scratch-selftest-notapid");
    std::fs::write(&gone, "left over").expect("write");
    std::fs::write(&other, "not ours").expect("write");
    let mine = path("scratch-selftest", ".txt");
    std::fs::write(&mine, "this run's").expect("write");
    if cfg!(target_os = "linux") {
        assert!(!gone.exists(), "a dead run's file is removed");
    }
    assert!(other.exists() && mine.exists(), "what is not a dead run's stays");
    // Once a run: a later call keeps what is there.
    std::fs::write(&gone, "left over").expect("write");
    let _ = path("scratch-selftest", ".txt");
    assert!(gone.exists());
    for p in [gone, other, mine] {
        let _ = std::fs::remove_file(p);
    }
}
