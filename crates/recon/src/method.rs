//! The reconstruction settings vocabulary: the methods, by name ([`MethodKind`], what the
//! CLI's `--method`, the stored settings and the GUI choose) and with their parameters
//! ([`Method`]), the named defaults, and [`ReconParams`].

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::kernel::{OctahedralKernel, UpdatePolicy};
use crate::plus::{ImageMask, Interpolation, PlusPaste};

/// A reconstruction method.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// PLUS's nearest-neighbour / trilinear paste, bit-exact with PLUS.
    Plus(PlusPaste),
    /// The paper's forward mapping with an octahedral kernel.
    Octahedral(OctahedralKernel),
    /// The paper's backward mapping between the last two slices. Voxels farther than
    /// `max_gap_mm` (summed distance to both planes) are not interpolated across: a jump
    /// of the probe is not a slab.
    Backward {
        /// Widest gap interpolated across, mm.
        max_gap_mm: f64,
    },
}

impl Method {
    /// The backward mapping's default widest gap, mm.
    pub const DEFAULT_MAX_GAP_MM: f64 = 10.0;

    /// The backward mapping with its default gap.
    pub const BACKWARD: Method = Method::Backward { max_gap_mm: Method::DEFAULT_MAX_GAP_MM };

    /// Which method this is.
    pub fn kind(&self) -> MethodKind {
        match self {
            Method::Plus(p) => match p.interpolation {
                Interpolation::NearestNeighbor => MethodKind::Nn,
                Interpolation::Linear => MethodKind::Linear,
            },
            Method::Octahedral(_) => MethodKind::Octahedral,
            Method::Backward { .. } => MethodKind::Backward,
        }
    }

    /// Short name (`nn`, `linear`, `octahedral`, `backward`).
    pub fn name(&self) -> &'static str {
        self.kind().name()
    }
}

/// The methods by name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MethodKind {
    /// PLUS nearest-neighbour paste.
    Nn,
    /// PLUS trilinear paste.
    Linear,
    /// The paper's octahedral-kernel forward mapping.
    Octahedral,
    /// The paper's backward mapping between the last two slices.
    Backward,
}

impl MethodKind {
    /// Every method, in the order menus list them.
    pub const ALL: [MethodKind; 4] = [MethodKind::Backward, MethodKind::Octahedral, MethodKind::Nn, MethodKind::Linear];

    /// The name on the command line and in stored settings.
    pub fn name(self) -> &'static str {
        match self {
            MethodKind::Nn => "nn",
            MethodKind::Linear => "linear",
            MethodKind::Octahedral => "octahedral",
            MethodKind::Backward => "backward",
        }
    }

    /// The name a person reads in a menu.
    pub fn label(self) -> &'static str {
        match self {
            MethodKind::Nn => "PLUS nearest",
            MethodKind::Linear => "PLUS linear",
            MethodKind::Octahedral => "Octahedral kernel",
            MethodKind::Backward => "Backward mapping",
        }
    }

    /// This method with default parameters; PLUS's two keep the rest of `plus` (the
    /// config's compounding, arithmetic and mask) and set only the interpolation.
    pub fn with_defaults(self, plus: PlusPaste) -> Method {
        match self {
            MethodKind::Nn => Method::Plus(PlusPaste { interpolation: Interpolation::NearestNeighbor, ..plus }),
            MethodKind::Linear => Method::Plus(PlusPaste { interpolation: Interpolation::Linear, ..plus }),
            MethodKind::Octahedral => Method::Octahedral(OctahedralKernel::default()),
            MethodKind::Backward => Method::BACKWARD,
        }
    }
}

impl fmt::Display for MethodKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for MethodKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        MethodKind::ALL.into_iter().find(|k| k.name() == s).ok_or_else(|| {
            format!("unknown method `{s}` (expected {})", MethodKind::ALL.map(MethodKind::name).join(", "))
        })
    }
}

/// All reconstruction settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReconParams {
    /// Method.
    pub method: Method,
    /// Valid pixels (PLUS's clip rectangle and fan), for the paper's methods; PLUS's paste
    /// uses its own `mask`.
    pub mask: ImageMask,
    /// Update policy of the paper's methods.
    pub policy: UpdatePolicy,
    /// Threads per frame (results do not depend on it).
    pub threads: usize,
}

impl ReconParams {
    /// `method` with the whole image valid and the default update policy.
    pub fn with_method(method: Method, threads: usize) -> Self {
        ReconParams { method, mask: ImageMask::default(), policy: UpdatePolicy::default(), threads }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_through_text_and_json() {
        for k in MethodKind::ALL {
            assert_eq!(k.to_string().parse::<MethodKind>(), Ok(k));
            let json = serde_json::to_string(&k).expect("json");
            assert_eq!(json, format!("\"{}\"", k.name()));
            assert_eq!(serde_json::from_str::<MethodKind>(&json).expect("back"), k);
            assert_eq!(k.with_defaults(PlusPaste::default()).kind(), k);
        }
        let e = "cubic".parse::<MethodKind>().unwrap_err();
        assert!(e.contains("cubic") && e.contains("backward"), "{e}");
    }

    #[test]
    fn policies_serialise_with_their_parameter() {
        for p in [
            UpdatePolicy::WeightedAverage { half_life_frames: 12.5 },
            UpdatePolicy::CompleteReplace { stale_after_frames: 7 },
        ] {
            let json = serde_json::to_string(&p).expect("json");
            assert_eq!(serde_json::from_str::<UpdatePolicy>(&json).expect("back"), p, "{json}");
        }
        assert_eq!(
            serde_json::to_string(&UpdatePolicy::default()).expect("json"),
            r#"{"weighted-average":{"half_life_frames":64.0}}"#
        );
    }
}
