//! Compositing operators. Each is associative with identity (0, 0, 0, 0), which is what
//! lets one hierarchical ray cache serve all three (paper section 3.2):
//! over (front-to-back, Levoy), additive (X-ray like), maximum intensity projection.

use crate::shade::Rgba;

/// Opacity at which a direct "over" render stops a ray: what lies behind can change the
/// pixel by at most 1e-5 per channel, ten times below the incremental == full tolerance.
pub const EARLY_TERMINATION_ALPHA: f64 = 1.0 - 1e-5;

/// How samples along a ray combine into a pixel (`over`, `additive`, `mip` on the command
/// line and in stored settings; the default is `over`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CompositeMode {
    /// Front-to-back "over" of premultiplied samples.
    #[default]
    Over,
    /// Sum of premultiplied samples.
    Additive,
    /// Per-channel maximum.
    Mip,
}

impl CompositeMode {
    /// `front` then `back`, in f64 (callers round to f32 once per node).
    #[inline]
    pub fn combine(self, front: [f64; 4], back: [f64; 4]) -> [f64; 4] {
        match self {
            CompositeMode::Over => {
                let t = 1.0 - front[3];
                [front[0] + t * back[0], front[1] + t * back[1], front[2] + t * back[2], front[3] + t * back[3]]
            }
            CompositeMode::Additive => [front[0] + back[0], front[1] + back[1], front[2] + back[2], front[3] + back[3]],
            CompositeMode::Mip => {
                [front[0].max(back[0]), front[1].max(back[1]), front[2].max(back[2]), front[3].max(back[3])]
            }
        }
    }

    /// `front` then `back` in f32 (hierarchical cache nodes: a few levels of rounding only).
    #[inline]
    pub fn combine_f32(self, front: Rgba, back: Rgba) -> Rgba {
        match self {
            CompositeMode::Over => {
                let t = 1.0 - front[3];
                [front[0] + t * back[0], front[1] + t * back[1], front[2] + t * back[2], front[3] + t * back[3]]
            }
            CompositeMode::Additive => [front[0] + back[0], front[1] + back[1], front[2] + back[2], front[3] + back[3]],
            CompositeMode::Mip => {
                [front[0].max(back[0]), front[1].max(back[1]), front[2].max(back[2]), front[3].max(back[3])]
            }
        }
    }

    /// Composites `samples` in order (front first), accumulating in f64.
    pub fn fold(self, samples: &[Rgba]) -> Rgba {
        let acc = samples.iter().fold([0f64; 4], |acc, s| self.combine(acc, s.map(f64::from)));
        acc.map(|v| v as f32)
    }
}

/// Converts a pixel to 8-bit RGBA (clamped; background black, so alpha is written as 255).
pub fn to_rgba8(p: Rgba) -> [u8; 4] {
    let c = |v: f32| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
    [c(p[0]), c(p[1]), c(p[2]), 255]
}
