//! The speed/quality presets (fast / balanced / best): one combination of the knobs each,
//! measured as a whole by `bench tradeoff` (knob `preset`, which also says whether each
//! lands on the Pareto front of everything measured) and applied by the GUI. Picked from
//! the single-knob measurements (docs/performance.md): fast takes the cheapest values that
//! cost at most 3 dB (2 mm grid, step 2), balanced the point of the front nearest the
//! defaults (1 mm grid, step 2: -0.3 dB for -15 % time), best the most accurate values
//! that keep a slice well under a frame time (0.5 mm grid, the shade buffer).

use render::Sampling;

/// One preset.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Preset {
    /// Its name (the bench's `value`, the GUI's button).
    pub name: &'static str,
    /// Grid spacing, mm.
    pub spacing_mm: f64,
    /// Ray step, voxels.
    pub step_voxels: f64,
    /// Sampling.
    pub sampling: Sampling,
}

/// Fast, balanced (the defaults), best; every preset keeps the backward mapping (the one
/// method that keeps up with 30 frames/s on 2 cores at every spacing measured).
pub const PRESETS: [Preset; 3] = [
    Preset { name: "fast", spacing_mm: 2.0, step_voxels: 2.0, sampling: Sampling::Scalar },
    Preset { name: "balanced", spacing_mm: 1.0, step_voxels: 2.0, sampling: Sampling::Scalar },
    Preset { name: "best", spacing_mm: 0.5, step_voxels: 1.0, sampling: Sampling::Shaded },
];
