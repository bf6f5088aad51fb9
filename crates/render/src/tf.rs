//! Transfer functions (piecewise-linear opacity and colour over scalar values, JSON file
//! format in docs/formats.md) and the classification lookup table with VTK-style opacity
//! correction: opacity is per `opacity_unit_mm` of ray length, so a sample `step_mm` long
//! gets a' = 1 - (1 - a)^(step / unit).

use serde::{Deserialize, Serialize};

use crate::RenderError;

/// A transfer function: `opacity` points `[x, a]` and `color` points `[x, r, g, b]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TransferFunction {
    /// Opacity control points `[x, a]`, a in 0..1.
    pub opacity: Vec<[f32; 2]>,
    /// Colour control points `[x, r, g, b]`, each in 0..1.
    pub color: Vec<[f32; 4]>,
    /// Ray length the opacities refer to, mm (default: the smallest voxel spacing).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub opacity_unit_mm: Option<f64>,
}

impl Default for TransferFunction {
    /// A B-mode preset: dark water transparent, tissue a warm grey, bright echoes opaque.
    fn default() -> Self {
        TransferFunction {
            opacity: vec![[0.0, 0.0], [40.0, 0.0], [120.0, 0.05], [255.0, 0.4]],
            color: vec![
                [0.0, 0.0, 0.0, 0.0],
                [60.0, 0.55, 0.35, 0.25],
                [160.0, 0.95, 0.8, 0.6],
                [255.0, 1.0, 1.0, 1.0],
            ],
            opacity_unit_mm: None,
        }
    }
}

fn piecewise(points: &[(f32, &[f32])], x: f32, out: &mut [f32]) {
    let n = points.len();
    if x <= points[0].0 {
        out.copy_from_slice(points[0].1);
        return;
    }
    if x >= points[n - 1].0 {
        out.copy_from_slice(points[n - 1].1);
        return;
    }
    let i = points.partition_point(|p| p.0 <= x);
    let (x0, a) = points[i - 1];
    let (x1, b) = points[i];
    let t = if x1 > x0 { (x - x0) / (x1 - x0) } else { 1.0 };
    for c in 0..out.len() {
        out[c] = a[c] + (b[c] - a[c]) * t;
    }
}

impl TransferFunction {
    /// Parses and checks a TF file's text; `name` appears in errors.
    pub fn from_json(text: &str, name: &str) -> Result<Self, RenderError> {
        let tf: TransferFunction =
            serde_json::from_str(text).map_err(|e| RenderError::TransferFunction(format!("{name}: {e}")))?;
        tf.validate().map_err(|m| RenderError::TransferFunction(format!("{name}: {m}")))?;
        Ok(tf)
    }

    /// Checks points: non-empty, x ascending, values in 0..1, unit positive.
    pub fn validate(&self) -> Result<(), String> {
        if self.opacity.is_empty() || self.color.is_empty() {
            return Err("`opacity` and `color` need at least one point each".into());
        }
        for (what, xs) in [
            ("opacity", self.opacity.iter().map(|p| p[0]).collect::<Vec<_>>()),
            ("color", self.color.iter().map(|p| p[0]).collect()),
        ] {
            if xs.iter().any(|x| !x.is_finite()) || xs.windows(2).any(|w| w[1] < w[0]) {
                return Err(format!("`{what}` x values must be finite and ascending"));
            }
        }
        for (i, p) in self.opacity.iter().enumerate() {
            if !(0.0..=1.0).contains(&p[1]) {
                return Err(format!("opacity point {i}: a = {} is outside 0..1", p[1]));
            }
        }
        for (i, p) in self.color.iter().enumerate() {
            if p[1..].iter().any(|c| !(0.0..=1.0).contains(c)) {
                return Err(format!("color point {i}: r, g, b must be in 0..1"));
            }
        }
        if let Some(u) = self.opacity_unit_mm {
            if !(u.is_finite() && u > 0.0) {
                return Err(format!("opacity_unit_mm = {u} must be positive"));
            }
        }
        Ok(())
    }

    /// Opacity per unit length at scalar `x`.
    pub fn opacity_at(&self, x: f32) -> f32 {
        let pts: Vec<(f32, &[f32])> = self.opacity.iter().map(|p| (p[0], &p[1..])).collect();
        let mut o = [0.0];
        piecewise(&pts, x, &mut o);
        o[0]
    }

    /// Colour at scalar `x`.
    pub fn color_at(&self, x: f32) -> [f32; 3] {
        let pts: Vec<(f32, &[f32])> = self.color.iter().map(|p| (p[0], &p[1..])).collect();
        let mut o = [0.0; 3];
        piecewise(&pts, x, &mut o);
        o
    }

    /// The B-mode preset fitted to data whose values of interest run from `lo` to `hi`:
    /// its transparent range ends at `lo`, its opacity and colour ramps are stretched
    /// over `lo..hi` (`--tf auto`).
    pub fn fitted(lo: f32, hi: f32) -> Self {
        let d = TransferFunction::default();
        // The preset's ramp: from its last transparent point (40) to its end (255).
        let (r0, r1) = (40.0f32, 255.0f32);
        // A monotone map of x, so the points stay ascending.
        let lo = if lo.is_finite() { lo.max(0.0) } else { 0.0 };
        let hi = if hi.is_finite() && hi > lo { hi } else { lo + 1.0 };
        let map = |x: f32| if x <= r0 { x / r0 * lo } else { lo + (x - r0) / (r1 - r0) * (hi - lo) };
        TransferFunction {
            opacity: d.opacity.iter().map(|p| [map(p[0]), p[1]]).collect(),
            color: d.color.iter().map(|p| [map(p[0]), p[1], p[2], p[3]]).collect(),
            opacity_unit_mm: None,
        }
    }

    /// [`TransferFunction::fitted`] to a histogram of reached voxels (bin i counts value
    /// i of a 0..255 scale, bin 0 — unreached or background — ignored): the ramp runs
    /// from the median to the 99.5th percentile. The default preset when nothing was
    /// reached.
    pub fn auto(histogram: &[u64]) -> Self {
        let counts = histogram.get(1..).unwrap_or(&[]);
        let total: u64 = counts.iter().sum();
        if total == 0 {
            return TransferFunction::default();
        }
        let at = |q: f64| -> f32 {
            let want = (q * total as f64).ceil().max(1.0) as u64;
            let mut acc = 0u64;
            for (i, &c) in counts.iter().enumerate() {
                acc += c;
                if acc >= want {
                    return (i + 1) as f32;
                }
            }
            counts.len() as f32
        };
        let scale = 255.0 / (histogram.len().max(2) - 1) as f32;
        TransferFunction::fitted(at(0.5) * scale, at(0.995) * scale)
    }

    /// [`TransferFunction::auto`] for a volume: u8 values by their histogram; float
    /// values by a 256-bin histogram over their finite range (values at the minimum
    /// ignored as background).
    pub fn auto_for(data: &crate::Scalars<'_>) -> Self {
        match data {
            crate::Scalars::U8(d) => {
                let mut h = vec![0u64; 256];
                for &v in d.iter() {
                    h[v as usize] += 1;
                }
                TransferFunction::auto(&h)
            }
            crate::Scalars::F32(d) => {
                let finite = d.iter().copied().filter(|v| v.is_finite());
                let (lo, hi) = finite.clone().fold((f32::MAX, f32::MIN), |(a, b), v| (a.min(v), b.max(v)));
                if hi <= lo {
                    return TransferFunction::default();
                }
                let mut h = vec![0u64; 256];
                for v in finite {
                    h[(((v - lo) / (hi - lo)) * 255.0).round().clamp(0.0, 255.0) as usize] += 1;
                }
                let fit = TransferFunction::auto(&h);
                let back = |x: f32| lo + x / 255.0 * (hi - lo);
                TransferFunction {
                    opacity: fit.opacity.iter().map(|p| [back(p[0]), p[1]]).collect(),
                    color: fit.color.iter().map(|p| [back(p[0]), p[1], p[2], p[3]]).collect(),
                    opacity_unit_mm: None,
                }
            }
        }
    }

    /// The x range the points span.
    pub fn range(&self) -> (f32, f32) {
        let xs = self.opacity.iter().map(|p| p[0]).chain(self.color.iter().map(|p| p[0]));
        xs.fold((f32::MAX, f32::MIN), |(a, b), x| (a.min(x), b.max(x)))
    }
}

/// a' = 1 - (1 - a)^(step / unit), computed as -expm1(r * ln1p(-a)) so tiny opacities
/// keep their precision; always in [0, 1], never NaN (a = 1 stays 1 for r > 0).
pub fn corrected_opacity(a: f32, step_mm: f64, unit_mm: f64) -> f32 {
    let a = (a as f64).clamp(0.0, 1.0);
    let r = if unit_mm > 0.0 && step_mm.is_finite() { (step_mm / unit_mm).max(0.0) } else { 1.0 };
    if a >= 1.0 {
        return if r > 0.0 { 1.0 } else { 0.0 };
    }
    (-(r * (-a).ln_1p()).exp_m1()).clamp(0.0, 1.0) as f32
}

/// Entries of the classification table for float volumes.
const FLOAT_LUT: usize = 4096;

/// Scalar -> (r, g, b, step-corrected a), by table. u8 volumes index the 256 integer
/// values exactly; float volumes interpolate a 4096-entry table over the TF's range.
#[derive(Clone, Debug)]
pub struct Classifier {
    table: Vec<[f32; 4]>,
    x0: f32,
    scale: f32,
}

impl Classifier {
    /// Builds the table for samples `step_mm` apart; `default_unit_mm` is used when the TF
    /// names no unit (the smallest voxel spacing).
    pub fn new(tf: &TransferFunction, step_mm: f64, default_unit_mm: f64, integer_volume: bool) -> Self {
        let unit = tf.opacity_unit_mm.unwrap_or(default_unit_mm);
        let (x0, x1, n) = if integer_volume {
            (0.0, 255.0, 256)
        } else {
            let (a, b) = tf.range();
            (a, if b > a { b } else { a + 1.0 }, FLOAT_LUT)
        };
        let scale = (n - 1) as f32 / (x1 - x0);
        let table = (0..n)
            .map(|i| {
                let x = x0 + i as f32 / scale;
                let c = tf.color_at(x);
                [c[0], c[1], c[2], corrected_opacity(tf.opacity_at(x), step_mm, unit)]
            })
            .collect();
        Classifier { table, x0, scale }
    }

    /// Colour and corrected opacity of scalar `v`.
    #[inline]
    pub fn classify(&self, v: f32) -> [f32; 4] {
        // A value that is no number (a NaN voxel, or one an infinity made) shows nothing.
        if v.is_nan() {
            return [0.0; 4];
        }
        let f = ((v - self.x0) * self.scale).clamp(0.0, (self.table.len() - 1) as f32);
        let i = f as usize;
        if i + 1 >= self.table.len() || f == i as f32 {
            return self.table[i];
        }
        let t = f - i as f32;
        let (a, b) = (self.table[i], self.table[i + 1]);
        [0, 1, 2, 3].map(|c| a[c] + (b[c] - a[c]) * t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn opacity_correction_extremes() {
        for a in [0.0f32, 1e-7, 0.5, 1.0 - 1e-7, 1.0] {
            for r in [0.0, 1e-12, 1e-6, 0.5, 1.0, 2.0, 1e3, 1e12, f64::INFINITY] {
                let c = corrected_opacity(a, r, 1.0);
                assert!(c.is_finite() && (0.0..=1.0).contains(&c), "a={a} r={r} -> {c}");
            }
            assert!((corrected_opacity(a, 1.0, 1.0) - a).abs() < 1e-6);
            assert_eq!(corrected_opacity(a, 0.0, 1.0), 0.0, "step -> 0 gives no opacity");
        }
        assert!(corrected_opacity(1e-7, 1e-6, 1.0) > 0.0, "tiny opacity keeps precision");
        assert_eq!(corrected_opacity(0.5, 1e6, 1.0), 1.0);
        // Two half steps compose to one full step.
        let h = corrected_opacity(0.3, 0.5, 1.0);
        assert!((1.0 - (1.0 - h) * (1.0 - h) - 0.3).abs() < 1e-6);
    }

    #[test]
    fn json_roundtrip_and_errors() {
        let text =
            r#"{"opacity": [[0, 0], [255, 1]], "color": [[0, 0, 0, 0], [255, 1, 0.5, 0]], "opacity_unit_mm": 0.5}"#;
        let tf = TransferFunction::from_json(text, "t.json").expect("parse");
        assert_eq!(tf.opacity_at(127.5), 0.5);
        assert_eq!(tf.color_at(255.0), [1.0, 0.5, 0.0]);
        let e =
            TransferFunction::from_json(r#"{"opacity": [[0, 2]], "color": [[0, 0, 0, 0]]}"#, "bad.json").unwrap_err();
        assert!(e.to_string().contains("bad.json") && e.to_string().contains("opacity point 0"), "{e}");
        let e = TransferFunction::from_json("{", "x.json").unwrap_err();
        assert!(e.to_string().contains("x.json"));
    }

    /// The auto preset puts its transparent range below the median of the reached voxels
    /// and its ramp up to the 99.5th percentile, ignores bin 0, and stays a valid function
    /// for empty and one-value histograms.
    #[test]
    fn auto_fits_the_histogram() {
        let mut h = vec![0u64; 256];
        h[0] = 1_000_000; // unreached voxels
        for v in 20..=60 {
            h[v] = 100;
        }
        h[200] = 5;
        let tf = TransferFunction::auto(&h);
        assert!(tf.validate().is_ok());
        assert_eq!(tf.opacity_at(35.0), 0.0, "below the median: transparent");
        assert!(tf.opacity_at(45.0) > 0.0);
        assert!((tf.opacity_at(60.0) - 0.4).abs() < 1e-6, "the 99.5th percentile is opaque as the preset's top");
        assert!(
            TransferFunction::default().opacity_at(45.0) > 0.0 && TransferFunction::default().opacity_at(60.0) < 0.05
        );
        for h in [vec![0u64; 256], vec![5u64; 1], {
            let mut h = vec![0u64; 256];
            h[77] = 9;
            h
        }] {
            let tf = TransferFunction::auto(&h);
            assert!(tf.validate().is_ok(), "{h:?}");
        }
    }

    #[test]
    fn classifier_is_exact_at_u8_values() {
        let tf = TransferFunction::default();
        let c = Classifier::new(&tf, 1.0, 1.0, true);
        for v in [0u8, 40, 77, 120, 255] {
            let want = tf.opacity_at(v as f32);
            assert!((c.classify(v as f32)[3] - want).abs() < 1e-6);
        }
    }
}

#[cfg(test)]
mod fuzz_tests {
    use super::*;

    proptest::proptest! {
        /// Transfer-function files: arbitrary text and mutated valid JSON give an error or
        /// a function that validates, never a panic.
        #[test]
        fn tf_json_never_panics(text in "\\PC{0,200}", cut in 0usize..200, at in 0usize..200, c in proptest::char::any()) {
            if let Ok(tf) = TransferFunction::from_json(&text, "fuzz.json") {
                proptest::prop_assert!(tf.validate().is_ok());
            }
            let mut valid = serde_json::to_string(&TransferFunction::default()).expect("json");
            let i = (at % valid.len().max(1)).min(valid.len());
            if valid.is_char_boundary(i) {
                valid.insert(i, c);
            }
            // At least one byte kept, and a cut only on a character boundary (an inserted
            // multi-byte character may start at byte 0).
            let cut = cut.min(valid.len()).max(1);
            if valid.is_char_boundary(cut) {
                valid.truncate(cut);
            }
            if let Ok(tf) = TransferFunction::from_json(&valid, "mutated.json") {
                proptest::prop_assert!(tf.validate().is_ok());
            }
        }
    }
}
