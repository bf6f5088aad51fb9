//! The settings vocabulary as text: `FromStr` / `Display` for the choices the command line
//! and the stored settings name (compositing, shading, clipping, cache), and the defaults
//! that are not a variant's own (`CacheKind`'s arity).

use std::fmt;
use std::str::FromStr;

use crate::reslice::{Interpolation, Orientation, SlabMode};
use crate::{CacheKind, Clipping, CompositeMode, Material, Sampling, Shading};

impl Default for CacheKind {
    fn default() -> Self {
        CacheKind::Hierarchical { arity: CacheKind::DEFAULT_ARITY }
    }
}

impl CacheKind {
    /// Children per node of the default hierarchical cache.
    pub const DEFAULT_ARITY: usize = 4;

    /// The cache of `arity` as the command line gives it: 0 = linear, 2..=16 hierarchical.
    pub fn from_arity(arity: usize) -> Result<Self, String> {
        match arity {
            0 => Ok(CacheKind::Linear),
            2..=16 => Ok(CacheKind::Hierarchical { arity }),
            _ => Err(format!("arity must be 0 (linear cache) or 2..16, got {arity}")),
        }
    }

    /// The arity (0 for the linear cache).
    pub fn arity(self) -> usize {
        match self {
            CacheKind::Linear => 0,
            CacheKind::Hierarchical { arity } => arity,
        }
    }
}

/// A name that is none of `expected`.
fn unknown(what: &str, got: &str, expected: &[&str]) -> String {
    format!("unknown {what} `{got}` (expected {})", expected.join(", "))
}

impl CompositeMode {
    /// Every mode.
    pub const ALL: [CompositeMode; 3] = [CompositeMode::Over, CompositeMode::Additive, CompositeMode::Mip];

    /// The name on the command line and in stored settings.
    pub fn name(self) -> &'static str {
        match self {
            CompositeMode::Over => "over",
            CompositeMode::Additive => "additive",
            CompositeMode::Mip => "mip",
        }
    }
}

impl Clipping {
    /// Every clipping.
    pub const ALL: [Clipping; 3] = [Clipping::None, Clipping::CyrusBeck, Clipping::DBuffer];

    /// The name on the command line and in stored settings.
    pub fn name(self) -> &'static str {
        match self {
            Clipping::None => "none",
            Clipping::CyrusBeck => "cyrus-beck",
            Clipping::DBuffer => "d-buffer",
        }
    }
}

impl Sampling {
    /// Every sampling.
    pub const ALL: [Sampling; 2] = [Sampling::Scalar, Sampling::Shaded];

    /// The name on the command line and in stored settings.
    pub fn name(self) -> &'static str {
        match self {
            Sampling::Scalar => "scalar",
            Sampling::Shaded => "shaded",
        }
    }
}

impl Shading {
    /// The name on the command line (`none` or `phong`; the material is not named).
    pub fn name(&self) -> &'static str {
        match self {
            Shading::Value => "none",
            Shading::Phong(_) => "phong",
        }
    }
}

macro_rules! text {
    ($t:ty, $what:literal, $all:expr, $($alias:literal => $v:expr),*) => {
        impl fmt::Display for $t {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.name())
            }
        }
        impl FromStr for $t {
            type Err = String;
            fn from_str(s: &str) -> Result<Self, String> {
                $(if s == $alias { return Ok($v); })*
                $all.into_iter().find(|v| v.name() == s).ok_or_else(|| unknown($what, s, &$all.map(|v| v.name())))
            }
        }
    };
}

text!(CompositeMode, "compositing mode", CompositeMode::ALL,);
// `dbuffer` is how earlier releases spelled it on the command line.
text!(Clipping, "clipping", Clipping::ALL, "dbuffer" => Clipping::DBuffer);
text!(Sampling, "sampling", Sampling::ALL,);
text!(Shading, "shading", [Shading::Value, Shading::Phong(Material::default())],);
text!(Orientation, "plane", Orientation::ALL,);
text!(Interpolation, "interpolation", Interpolation::ALL,);
text!(SlabMode, "slab mode", SlabMode::ALL,);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_through_text_and_json() {
        for m in CompositeMode::ALL {
            assert_eq!(m.to_string().parse::<CompositeMode>(), Ok(m));
            assert_eq!(serde_json::to_string(&m).expect("json"), format!("\"{m}\""));
        }
        for c in Clipping::ALL {
            assert_eq!(c.to_string().parse::<Clipping>(), Ok(c));
            assert_eq!(serde_json::to_string(&c).expect("json"), format!("\"{c}\""));
        }
        assert_eq!("dbuffer".parse::<Clipping>(), Ok(Clipping::DBuffer));
        for s in Sampling::ALL {
            assert_eq!(s.to_string().parse::<Sampling>(), Ok(s));
            assert_eq!(serde_json::to_string(&s).expect("json"), format!("\"{s}\""));
        }
        for o in Orientation::ALL {
            assert_eq!(o.to_string().parse::<Orientation>(), Ok(o));
        }
        for i in Interpolation::ALL {
            assert_eq!(i.to_string().parse::<Interpolation>(), Ok(i));
        }
        for m in SlabMode::ALL {
            assert_eq!(m.to_string().parse::<SlabMode>(), Ok(m));
        }
        for s in [Shading::Value, Shading::Phong(Material::default())] {
            assert_eq!(s.to_string().parse::<Shading>(), Ok(s));
            let json = serde_json::to_string(&s).expect("json");
            assert_eq!(serde_json::from_str::<Shading>(&json).expect("back"), s, "{json}");
        }
        assert_eq!(serde_json::to_string(&Shading::Value).expect("json"), "\"none\"");
        for k in [CacheKind::Linear, CacheKind::default(), CacheKind::Hierarchical { arity: 16 }] {
            assert_eq!(CacheKind::from_arity(k.arity()), Ok(k));
            let json = serde_json::to_string(&k).expect("json");
            assert_eq!(serde_json::from_str::<CacheKind>(&json).expect("back"), k, "{json}");
        }
        let e = "blend".parse::<CompositeMode>().unwrap_err();
        assert!(e.contains("blend") && e.contains("mip"), "{e}");
        assert!(CacheKind::from_arity(1).is_err() && CacheKind::from_arity(17).is_err());
    }
}
