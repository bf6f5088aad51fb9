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

/// A voxel / pixel sample type.
pub trait Sample: Copy + Default + PartialOrd + Send + Sync + std::fmt::Debug + 'static {
    /// True for integer types (PLUS truncates and rounds them).
    const INTEGER: bool;
    /// Largest representable value as f64.
    const MAX_F64: f64;
    /// Widening conversion.
    fn to_f64(self) -> f64;
    /// C-style conversion: truncation toward zero for integers (saturating), plain for floats.
    fn from_f64_trunc(x: f64) -> Self;
    /// PLUS's Round for integers (saturating), plain for floats.
    fn from_f64_plus_round(x: f64) -> Self;
    /// Nearest value, saturating (our own methods).
    fn from_f64_nearest(x: f64) -> Self;
    /// From a non-negative integer (saturating).
    fn from_i64(x: i64) -> Self;
    /// PLUS nearest-neighbour MEAN step, `(256 * in + out * acc) / n` (integer division for
    /// integer types).
    fn nn_mean(input: Self, out: Self, acc: u32, n: u32) -> Self;
}

impl Sample for u8 {
    const INTEGER: bool = true;
    const MAX_F64: f64 = 255.0;
    #[inline]
    fn to_f64(self) -> f64 {
        self as f64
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
        x.round() as u8
    }
    #[inline]
    fn from_i64(x: i64) -> Self {
        x.clamp(0, 255) as u8
    }
    #[inline]
    fn nn_mean(input: Self, out: Self, acc: u32, n: u32) -> Self {
        ((256 * input as u32 + out as u32 * acc) / n) as u8
    }
}

impl Sample for u16 {
    const INTEGER: bool = true;
    const MAX_F64: f64 = 65535.0;
    #[inline]
    fn to_f64(self) -> f64 {
        self as f64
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
        x.round() as u16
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

    #[test]
    fn nn_mean_truncates() {
        // After k hits the value is floor((in + k*out)/(k+1)).
        assert_eq!(u8::nn_mean(10, 5, 256, 512), 7);
        assert_eq!(u8::nn_mean(255, 255, 65279, 65535), 255);
    }
}
