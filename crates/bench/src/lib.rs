//! The benchmarks, run as `echo3d bench NAME` (release builds; the figures, the commands
//! that make them and their targets are in docs/performance.md). Each prints one JSON
//! object per line with `--json`. A crate of its own so that the shipped binary's code
//! holds no measurement or plotting logic; the app only parses the flags and calls
//! [`run`].
//!
//! Modules: [`pipeline`] (`recon`, `table1`, `igtl`), [`w2`], [`full_render`]
//! (`full-render`, `view-change`), [`record`], [`tradeoff`] with its [`plot`]s, [`spans`],
//! and [`data`] (where the shared PLUS data are found; the tests use it too).

pub mod data;
pub mod faint;
pub mod full_render;
pub mod pipeline;
pub mod plot;
pub mod record;
pub mod slices;
pub mod spans;
pub mod tradeoff;
pub mod w2;

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Lines the benchmarks have printed (a run whose `--only` matched no case prints none).
static LINES: AtomicUsize = AtomicUsize::new(0);

/// Prints one line of a benchmark's output (as `println!`) and counts it.
#[macro_export]
macro_rules! emit {
    ($($arg:tt)*) => {{
        $crate::count_line();
        println!($($arg)*);
    }};
}

/// Counts a printed line (for [`emit!`]).
pub fn count_line() {
    LINES.fetch_add(1, Ordering::Relaxed);
}

/// The benchmarks by name.
pub const NAMES: [&str; 10] =
    ["recon", "table1", "w2", "full-render", "view-change", "igtl", "record", "tradeoff", "spans", "slices"];

/// What every benchmark may be asked.
#[derive(Clone, Debug)]
pub struct Options {
    /// Print JSON lines.
    pub json: bool,
    /// Minimum seconds per case (`record`: seconds per run, at least 5).
    pub min_secs: f64,
    /// Run only the cases whose name contains this.
    pub only: Option<String>,
    /// `tradeoff`: also write one plot per knob into this folder.
    pub plots: Option<PathBuf>,
}

/// Runs the benchmark `name`; a run that measured nothing (no case matched `--only`) is
/// an error.
pub fn run(name: &str, o: &Options) -> anyhow::Result<()> {
    let before = LINES.load(Ordering::Relaxed);
    run_named(name, o)?;
    if LINES.load(Ordering::Relaxed) == before {
        anyhow::bail!(
            "bench {name}: no case measured{}",
            o.only.as_ref().map(|s| format!(" (no case name contains --only `{s}`)")).unwrap_or_default()
        );
    }
    Ok(())
}

fn run_named(name: &str, o: &Options) -> anyhow::Result<()> {
    let only = o.only.as_deref();
    match name {
        "recon" => pipeline::recon(o.json, o.min_secs, only),
        "table1" => pipeline::table1(o.json, o.min_secs, only),
        "w2" => w2::w2(o.json, o.min_secs, only),
        "full-render" => full_render::full_render(o.json, only).and_then(|()| faint::run(o.json, only)),
        "view-change" => full_render::view_change(o.json, only),
        "igtl" => pipeline::igtl(o.json),
        "record" => record::record(o.json, only, o.min_secs.max(5.0)),
        "tradeoff" => tradeoff::tradeoff(o.json, only, o.plots.as_deref()),
        "spans" => spans::spans(o.json, only),
        "slices" => slices::run(o.json, only),
        other => anyhow::bail!("unknown benchmark `{other}` (available: {})", NAMES.join(", ")),
    }
}
