//! Voxel sample types (u8 and f32) and PLUS's rounding: `igsioMath::Round/Floor` snap to a
//! 2^-16 grid by adding 103079215104.5 (or .0) and truncating, which differs from
//! `f64::round` at ties (2.5 -> 3, -2.5 -> -2) and just below integers.

/// `igsioMath::Round`: floor(x + 0.5) after snapping x to a 2^-16 grid.
#[inline]
pub fn plus_round(x: f64) -> i64 {
    (x + 103_079_215_104.5) as i64 - 103_079_215_104
}

/// `igsioMath::Floor`: floor(x) after snapping; a value less than 2^-17 below an integer
/// floors up to it.
#[inline]
pub fn plus_floor(x: f64) -> i64 {
    (x + 103_079_215_104.0) as i64 - 103_079_215_104
}

/// PLUS's Ceil: `-Floor(-x)`.
#[inline]
pub fn plus_ceil(x: f64) -> i64 {
    -plus_floor(-x)
}

/// `x.round_ties_even()` without the library call (`rint`; rounding is not an instruction
/// on the baseline x86-64): below 2^52 in magnitude, adding and taking away 2^52 (with x's
/// sign) rounds to an integer in the default mode, ties to even, exactly; from 2^52 on
/// (and for infinities) x is already an integer. NaN stays NaN. Only the sign of a zero
/// result may differ from `round_ties_even` (-0.3 gives +0.0), which no integer cast sees.
#[inline]
pub fn round_ties_even(x: f64) -> f64 {
    const TWO_52: f64 = 4_503_599_627_370_496.0;
    if x.abs() < TWO_52 {
        let c = TWO_52.copysign(x);
        (x + c) - c
    } else {
        x
    }
}

/// `x.round()` (half away from zero) for `x > 0`, and 0 for anything else (negative, NaN),
/// saturating: what `x.round() as u8` / `as u16` give after clamping, without the library
/// call (`round` is not an instruction on the baseline x86-64). `x - trunc(x)` is exact, so
/// the half is decided on the true fraction.
#[inline]
pub fn round_non_negative(x: f64) -> i64 {
    // Negative, zero and NaN all give 0.
    if x.is_nan() || x <= 0.0 {
        return 0;
    }
    let t = x as i64;
    t.saturating_add(i64::from(x - t as f64 >= 0.5))
}

/// A voxel / pixel sample type.
pub trait Sample: Copy + Default + PartialOrd + Send + Sync + std::fmt::Debug + 'static {
    /// True for integer types (PLUS truncates and rounds them).
    const INTEGER: bool;
    /// Largest representable value as f64.
    const MAX_F64: f64;
    /// Widening conversion.
    fn to_f64(self) -> f64;
    /// `to_f64() as f32`, in one conversion where that is the same value (every u8 and
    /// u16 is an f32 exactly).
    #[inline]
    fn to_f32(self) -> f32 {
        self.to_f64() as f32
    }
    /// The slice as bytes where `Self` is `u8` (else `None`): lets a kernel read two
    /// neighbouring pixels in one load.
    #[inline]
    fn as_bytes(pixels: &[Self]) -> Option<&[u8]> {
        let _ = pixels;
        None
    }
    /// C-style conversion: truncation toward zero for integers (saturating), plain for floats.
    fn from_f64_trunc(x: f64) -> Self;
    /// PLUS's Round for integers (saturating), plain for floats.
    fn from_f64_plus_round(x: f64) -> Self;
    /// Nearest value, saturating (our own methods).
    fn from_f64_nearest(x: f64) -> Self;
    /// [`Sample::from_f64_nearest`] of `q` widened and clamped to `[0, MAX_F64]` (a
    /// voxel's `sum / weight`).
    #[inline]
    fn from_f32_nearest(q: f32) -> Self {
        Self::from_f64_nearest((q as f64).clamp(0.0, Self::MAX_F64))
    }
    /// From a non-negative integer (saturating).
    fn from_i64(x: i64) -> Self;
    /// PLUS nearest-neighbour MEAN step, `(256 * in + out * acc) / n` (integer division for
    /// integer types).
    fn nn_mean(input: Self, out: Self, acc: u32, n: u32) -> Self;
    /// [`Sample::nn_mean`] for the inputs in turn after `m - 1` whole hits, while the
    /// count stays below saturation: `nn_mean(input, out, 256 (m - 1), 256 m)` with m
    /// counting up from `m` to at most 255, where the type has a faster exact form (else
    /// `None`). Returns the value and how many inputs it took.
    #[inline]
    fn nn_mean_whole_run(inputs: &[Self], out: Self, m: u32) -> Option<(Self, usize)> {
        let _ = (inputs, out, m);
        None
    }
}

impl Sample for u8 {
    const INTEGER: bool = true;
    const MAX_F64: f64 = 255.0;
    #[inline]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline]
    fn to_f32(self) -> f32 {
        self as f32
    }
    #[inline]
    fn as_bytes(pixels: &[Self]) -> Option<&[u8]> {
        Some(pixels)
    }
    #[inline]
    fn from_f64_trunc(x: f64) -> Self {
        x as u8
    }
    #[inline]
    fn from_f64_plus_round(x: f64) -> Self {
        plus_round(x).clamp(0, 255) as u8
    }
    #[inline]
    fn from_f64_nearest(x: f64) -> Self {
        round_non_negative(x).min(255) as u8
    }
    /// An f32 widened is exact in f64 with room to spare, so `x + 0.5` is exact and its
    /// truncation (x >= 0) is `round` half away from zero; NaN casts to 0, as
    /// `round_non_negative` gives.
    #[inline]
    fn from_f32_nearest(q: f32) -> Self {
        ((q as f64).clamp(0.0, 255.0) + 0.5) as u8
    }
    #[inline]
    fn from_i64(x: i64) -> Self {
        x.clamp(0, 255) as u8
    }
    #[inline]
    fn nn_mean(input: Self, out: Self, acc: u32, n: u32) -> Self {
        ((256 * input as u32 + out as u32 * acc) / n) as u8
    }
    /// The quotient is `(input + out (m - 1)) / m`, a numerator below 2^16, which
    /// `RECIPROCALS_U8` divides exactly by a multiply and a shift; `input r` does not
    /// wait on `out`, so a voxel's chain of updates is a multiply, an add and a shift (the
    /// value stays a u64 below 256 between them).
    #[inline]
    fn nn_mean_whole_run(inputs: &[Self], out: Self, m: u32) -> Option<(Self, usize)> {
        let table = RECIPROCALS_U8.get(m as usize..).filter(|_| m >= 1)?;
        let mut v = out as u64;
        for (&input, &(r, c)) in inputs.iter().zip(table) {
            v = (input as u64 * r + v * c) >> 32;
        }
        Some((v as u8, inputs.len().min(table.len())))
    }
}

/// `(r, (m - 1) r)` with `r = ceil(2^32 / m)` for m in 1..=255 (index 0 unused):
/// `(x r) >> 32 == x / m` for every `x < 2^16` (the error `x (r m - 2^32) / (m 2^32)`
/// stays below `1 / m`; exhaustive test `nn_mean_by_reciprocal_equals_the_division`).
static RECIPROCALS_U8: [(u64, u64); 256] = {
    let mut t = [(0u64, 0u64); 256];
    let mut m = 1;
    while m < 256 {
        let r = (1u64 << 32).div_ceil(m as u64);
        t[m] = (r, (m as u64 - 1) * r);
        m += 1;
    }
    t
};

impl Sample for u16 {
    const INTEGER: bool = true;
    const MAX_F64: f64 = 65535.0;
    #[inline]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline]
    fn to_f32(self) -> f32 {
        self as f32
    }
    #[inline]
    fn from_f64_trunc(x: f64) -> Self {
        x as u16
    }
    #[inline]
    fn from_f64_plus_round(x: f64) -> Self {
        plus_round(x).clamp(0, 65535) as u16
    }
    #[inline]
    fn from_f64_nearest(x: f64) -> Self {
        round_non_negative(x).min(65535) as u16
    }
    /// An f32 widened is exact in f64 with room to spare, so `x + 0.5` is exact and its
    /// truncation (x >= 0) is `round` half away from zero; NaN casts to 0, as
    /// `round_non_negative` gives.
    #[inline]
    fn from_f32_nearest(q: f32) -> Self {
        ((q as f64).clamp(0.0, 65535.0) + 0.5) as u16
    }
    #[inline]
    fn from_i64(x: i64) -> Self {
        x.clamp(0, 65535) as u16
    }
    /// In u64: PLUS's C++ computes `out * acc` in `int`, which overflows for 16-bit values
    /// once the accumulator passes 32768 (undefined behaviour there); this is the exact
    /// quotient it means.
    #[inline]
    fn nn_mean(input: Self, out: Self, acc: u32, n: u32) -> Self {
        ((256 * input as u64 + out as u64 * acc as u64) / n as u64).min(65535) as u16
    }
}

impl Sample for f32 {
    const INTEGER: bool = false;
    const MAX_F64: f64 = f32::MAX as f64;
    #[inline]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline]
    fn from_f64_trunc(x: f64) -> Self {
        x as f32
    }
    #[inline]
    fn from_f64_plus_round(x: f64) -> Self {
        x as f32
    }
    #[inline]
    fn from_f64_nearest(x: f64) -> Self {
        x as f32
    }
    #[inline]
    fn from_i64(x: i64) -> Self {
        x as f32
    }
    #[inline]
    fn nn_mean(input: Self, out: Self, acc: u32, n: u32) -> Self {
        (input * 256.0 + out * acc as f32) / n as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plus_rounding_at_ties_and_near_integers() {
        assert_eq!(plus_round(2.5), 3);
        assert_eq!(plus_round(-0.5), 0);
        assert_eq!(plus_round(-2.5), -2);
        assert_eq!(plus_round(-2.6), -3);
        assert_eq!(plus_floor(3.0 - 1e-7), 3, "within 2^-17 below snaps up");
        assert_eq!(plus_floor(3.0 - 1e-3), 2);
        assert_eq!(plus_floor(-0.25), -1);
        assert_eq!(plus_ceil(2.25), 3);
        assert_eq!(plus_ceil(-2.25), -2);
    }

    /// The inline ties-to-even rounding equals `f64::round_ties_even` (as the integer it
    /// is cast to, and as a value up to the sign of zero) at ties, next to them, near
    /// 2^52 and 2^53, for non-finite values and a million random magnitudes.
    #[test]
    fn round_ties_even_equals_the_library() {
        let mut xs = vec![0.0, -0.0, 0.5, 1.5, 2.5, -0.5, -1.5, -2.5, 0.49999999999999994, -0.49999999999999994];
        xs.extend([
            4503599627370495.5,
            4503599627370496.0,
            4503599627370497.0,
            -4503599627370495.5,
            9007199254740994.0,
        ]);
        xs.extend([f64::NAN, f64::INFINITY, f64::NEG_INFINITY, f64::MIN_POSITIVE, f64::MAX, -f64::MAX, 1e300]);
        for k in 0..2000i64 {
            let t = k as f64 + 0.5;
            xs.extend([t, -t, t.next_up(), t.next_down(), -t.next_up(), -t.next_down()]);
            xs.push(k as f64 * 16384.0 / 3.0);
        }
        let mut s = 0x2545f4914f6cdd1du64;
        for _ in 0..1_000_000 {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            let x = f64::from_bits(s);
            if x.is_finite() && x.abs() < 1e20 {
                xs.push(x);
            }
            xs.push((s >> 11) as f64 / (1u64 << 53) as f64 * 4.0e6 - 2.0e6);
        }
        for x in xs {
            let (a, b) = (round_ties_even(x), x.round_ties_even());
            assert!(a == b || (a.is_nan() && b.is_nan()), "{x:e}: {a:e} vs {b:e}");
            assert_eq!(a as i64, b as i64, "{x:e}");
        }
    }

    #[test]
    fn nn_mean_by_reciprocal_equals_the_division() {
        for m in 1..=255u32 {
            let acc = 256 * (m - 1);
            for input in 0..=255u8 {
                for out in 0..=255u8 {
                    let want = u8::nn_mean(input, out, acc, acc + 256);
                    let got = u8::nn_mean_whole_run(&[input], out, m);
                    assert_eq!(got, Some((want, 1)), "in {input} out {out} m {m}");
                }
            }
        }
        // A run in turn, up to the count's saturation.
        let inputs: Vec<u8> = (0..300u32).map(|k| (k * 37 % 256) as u8).collect();
        for m0 in [1u32, 2, 100, 254, 255] {
            let (mut out, mut m) = (200u8, m0);
            for &input in inputs.iter().take((256 - m0) as usize) {
                out = u8::nn_mean(input, out, 256 * (m - 1), 256 * m);
                m += 1;
            }
            assert_eq!(u8::nn_mean_whole_run(&inputs, 200, m0), Some((out, (256 - m0) as usize)), "from m {m0}");
        }
        assert_eq!(u8::nn_mean_whole_run(&[1], 2, 0), None);
        assert_eq!(u8::nn_mean_whole_run(&[1], 2, 256), Some((2, 0)), "saturated: takes none");
        assert_eq!(u16::nn_mean_whole_run(&[1], 2, 3), None, "u16 divides");
    }

    #[test]
    fn nn_mean_truncates() {
        // After k hits the value is floor((in + k*out)/(k+1)).
        assert_eq!(u8::nn_mean(10, 5, 256, 512), 7);
        assert_eq!(u8::nn_mean(255, 255, 65279, 65535), 255);
    }
    /// The cast-based rounding equals `f64::round` then a saturating cast, for u8 and u16,
    /// at ties, just below and above them, at the type limits, for huge, negative and
    /// non-finite values and a million random ones.
    #[test]
    fn nearest_equals_round_then_cast() {
        let mut xs = vec![0.0, -0.0, 0.5, 1.5, 2.5, 254.5, 255.5, 256.0, 65534.5, 65535.5, 1e300, -1e300, -0.5, -0.4];
        xs.extend([f64::NAN, f64::INFINITY, f64::NEG_INFINITY, f64::MIN_POSITIVE, 9.3e18, 1.9e19]);
        for k in 0..70000 {
            let h = k as f64 + 0.5;
            xs.extend([
                h,
                h.next_up(),
                h.next_down(),
                k as f64,
                (k as f64).next_down(),
                0.49999999999999994 + k as f64,
            ]);
        }
        let mut state = 0x2545f4914f6cdd1du64;
        for _ in 0..1_000_000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            xs.push((state >> 11) as f64 / (1u64 << 53) as f64 * 70000.0 - 5.0);
        }
        for x in xs {
            assert_eq!(<u8 as Sample>::from_f64_nearest(x), x.round() as u8, "u8 at {x:e}");
            assert_eq!(<u16 as Sample>::from_f64_nearest(x), x.round() as u16, "u16 at {x:e}");
        }
    }

    /// The f32 shortcut equals the f64 path on what a voxel's `sum / weight` can be: every
    /// tie and its neighbours up to 65 536, the limits, non-finite values, and a million
    /// random bit patterns.
    #[test]
    fn f32_nearest_equals_the_f64_path() {
        let mut qs = vec![0.0f32, -0.0, f32::NAN, f32::INFINITY, f32::NEG_INFINITY, f32::MIN_POSITIVE, f32::MAX, -1.0];
        for k in 0..65537 {
            let h = k as f32 + 0.5;
            qs.extend([h, h.next_up(), h.next_down(), k as f32, (k as f32).next_down(), (k as f32).next_up()]);
        }
        let mut state = 0x9e3779b97f4a7c15u64;
        for _ in 0..1_000_000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            qs.push(f32::from_bits((state >> 32) as u32));
        }
        for q in qs {
            let x = q as f64;
            assert_eq!(
                <u8 as Sample>::from_f32_nearest(q),
                <u8 as Sample>::from_f64_nearest(x.clamp(0.0, 255.0)),
                "u8 at {q:e}"
            );
            assert_eq!(
                <u16 as Sample>::from_f32_nearest(q),
                <u16 as Sample>::from_f64_nearest(x.clamp(0.0, 65535.0)),
                "u16 at {q:e}"
            );
        }
    }

    /// The one-step f32 widening of u8 and u16 is the two-step one, for every value.
    #[test]
    fn f32_widening_equals_the_f64_path() {
        for v in 0..=u16::MAX {
            assert_eq!(<u16 as Sample>::to_f32(v).to_bits(), (v.to_f64() as f32).to_bits(), "u16 {v}");
        }
        for v in 0..=u8::MAX {
            assert_eq!(<u8 as Sample>::to_f32(v).to_bits(), (v.to_f64() as f32).to_bits(), "u8 {v}");
        }
    }
}
