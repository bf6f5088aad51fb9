//! CPU volume rendering for incremental 3D ultrasound (paper sections 2.2 and 3): Levoy
//! front-to-back ray casting with classification LUTs and opacity correction ([`tf`]),
//! post-classified fixed-point sampling of u8 volumes with min/max empty-block skipping
//! (the fast default, [`scalar`]), value or Phong shading into a shade buffer ([`shade`]), fixed per-pixel ray spans
//! ([`spans`]), linear and hierarchical ray caches ([`cache`]), Cyrus-Beck and D-buffer
//! ray clipping ([`clip`]), over / additive / MIP compositing ([`composite`]), cutaways,
//! highlights and polygons drawn with the volume through per-pixel span cells
//! ([`geometry`], `cells`; paper section 4), and the incremental renderer that ties them
//! ([`renderer`]). No UI, no files.

pub mod budget;
pub mod cache;
pub mod camera;
mod cast;
mod cells;
pub mod clip;
pub mod composite;
mod error;
mod footprint;
pub mod geometry;
mod lanes;
mod names;
pub mod normals;
pub mod phantom;
pub mod renderer;
pub mod reslice;
pub mod scalar;
pub mod shade;
mod simd;
pub mod spans;
pub mod tf;
pub mod view;
mod volume;

pub use cache::CacheKind;
pub use camera::{Camera, Projection, Ray, RayMaker};
pub use cast::render_scalar_reference;
pub use composite::CompositeMode;
pub use error::RenderError;
pub use lanes::simd_level;
pub use renderer::{
    render_direct, render_direct_timed, sample_counts, uses_scalar_path, Clipping, IncrementalRenderer, Pick, Progress,
    RenderSettings, SampleCounts, Sampling, StageTimings, VolumeChange,
};
pub use shade::{Material, Rgba, Shading};
pub use tf::{corrected_opacity, Classifier, TransferFunction};
pub use view::ViewSpec;
pub use volume::{Scalars, VolumeView};

#[cfg(test)]
mod footprint_tests;
#[cfg(test)]
mod lanes_tests;
#[cfg(test)]
mod scalar_tests;
#[cfg(test)]
mod tests;
