//! The measured cost and error of the settings, from `echo3d bench tradeoff --json`'s
//! output shipped in `assets/tradeoff/tradeoff.jsonl` (regenerate it with that command):
//! the GUI shows them beside each choice, never a guess.

use std::sync::OnceLock;

/// One measured point.
#[derive(Clone, Debug, serde::Deserialize)]
struct Row {
    knob: String,
    value: String,
    ms_per_slice: f64,
    full_render_ms: f64,
    psnr_db: f64,
    render_psnr_db: f64,
    bytes: u64,
}

fn rows() -> &'static [Row] {
    static ROWS: OnceLock<Vec<Row>> = OnceLock::new();
    ROWS.get_or_init(|| {
        include_str!("../../../assets/tradeoff/tradeoff.jsonl")
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect()
    })
}

/// The measured point of `knob` at `value`, if the bench measured it.
fn find(knob: &str, value: &str) -> Option<&'static Row> {
    rows().iter().find(|r| r.knob == knob && r.value == value)
}

/// `"3.5 ms/slice · 25.5 dB"` for a measured point, for a label beside the choice.
pub(super) fn short(knob: &str, value: &str) -> Option<String> {
    find(knob, value).map(|r| format!("{:.1} ms/slice \u{b7} {:.1} dB", r.ms_per_slice, r.psnr_db))
}

/// The whole measurement, for a hover text; says so when the point was not measured.
pub(super) fn long(knob: &str, value: &str) -> String {
    match find(knob, value) {
        Some(r) => format!(
            "measured (bench tradeoff, doll phantom, others at defaults): {:.2} ms per slice, full render {:.1} ms, \
             PSNR {:.1} dB against the ground truth (renderer alone {:.1} dB), {:.1} MB",
            r.ms_per_slice,
            r.full_render_ms,
            r.psnr_db,
            r.render_psnr_db,
            r.bytes as f64 / 1e6
        ),
        None => format!("{knob} = {value}: not measured by bench tradeoff"),
    }
}

/// The bench's value name for a reconstruction method (default parameters).
pub(super) fn method_value(k: recon::MethodKind) -> &'static str {
    match k {
        recon::MethodKind::Backward => "backward",
        recon::MethodKind::Nn => "plus-nn",
        recon::MethodKind::Linear => "plus-linear",
        recon::MethodKind::Octahedral => "octahedral-3x3x6",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shipped data parse and hold every knob the GUI labels.
    #[test]
    fn the_shipped_measurements_cover_the_gui_choices() {
        for k in recon::MethodKind::ALL {
            assert!(short("method", method_value(k)).is_some(), "{k:?}");
        }
        for (knob, values) in [
            ("spacing_mm", &["0.5", "1", "2"][..]),
            ("step_voxels", &["0.25", "0.5", "1", "2"]),
            ("hrc_arity", &["linear", "2", "4", "8", "16"]),
            ("image_px", &["256", "512"]),
            ("sampling", &["scalar", "shaded"]),
            ("preset", &["fast", "balanced", "best"]),
        ] {
            for v in values {
                assert!(short(knob, v).is_some(), "{knob} {v}");
            }
        }
        assert!(long("spacing_mm", "3").contains("not measured"));
    }
}
