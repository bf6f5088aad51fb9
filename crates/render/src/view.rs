//! [`ViewSpec`]: what a user asks of a view (image size, camera placement, projection,
//! transfer function and renderer knobs), before a volume is known; turned into the
//! renderer's [`RenderSettings`] for a grid (the default camera frames it). The command
//! line, the GUI, the benches and the tests all build views from it.

use geom::{Grid, Vec3};

use crate::renderer::{Clipping, RenderSettings, Sampling};
use crate::{CacheKind, Camera, CompositeMode, Projection, RenderError, Shading, TransferFunction};

/// Largest image side, pixels.
pub const MAX_IMAGE_SIDE: usize = 8192;

/// A view before it meets a volume. Camera positions are in the reference frame, mm;
/// those left `None` come from the camera that frames the grid.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewSpec {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Eye position (default: the framing camera's).
    pub eye: Option<Vec3>,
    /// Target (default: the grid's centre); the eye moves with it when not given.
    pub target: Option<Vec3>,
    /// Up vector (default: the framing camera's).
    pub up: Option<Vec3>,
    /// Perspective (vertical field of view) or orthographic (view height).
    pub projection: Projection,
    /// Compositing.
    pub mode: CompositeMode,
    /// Sample step, in voxels of the smallest spacing.
    pub step_voxels: f64,
    /// Transfer function.
    pub tf: TransferFunction,
    /// Shading.
    pub shading: Shading,
    /// Ray clipping of incremental updates.
    pub clipping: Clipping,
    /// Ray cache.
    pub cache: CacheKind,
    /// Sampling path.
    pub sampling: Sampling,
}

impl Default for ViewSpec {
    fn default() -> Self {
        ViewSpec {
            width: 256,
            height: 256,
            eye: None,
            target: None,
            up: None,
            projection: Projection::Perspective { fov_deg: 30.0 },
            mode: CompositeMode::default(),
            step_voxels: RenderSettings::DEFAULT_STEP_VOXELS,
            tf: TransferFunction::default(),
            shading: Shading::default(),
            clipping: Clipping::default(),
            cache: CacheKind::default(),
            sampling: Sampling::default(),
        }
    }
}

fn bad(name: &'static str, message: String) -> RenderError {
    RenderError::BadSetting { name, message }
}

impl ViewSpec {
    /// The render settings for a volume on `grid`, or the first setting out of range.
    pub fn to_settings(&self, grid: &Grid) -> Result<RenderSettings, RenderError> {
        let mut camera = Camera::framing(&grid.bounds(), self.width, self.height);
        if let Some(t) = self.target {
            let offset = camera.eye - camera.target;
            camera.target = t;
            camera.eye = t + offset;
        }
        if let Some(e) = self.eye {
            camera.eye = e;
        }
        if let Some(u) = self.up {
            camera.up = u;
        }
        camera.projection = self.projection;
        let s = RenderSettings {
            camera,
            tf: self.tf.clone(),
            shading: self.shading,
            mode: self.mode,
            step_voxels: self.step_voxels,
            clipping: self.clipping,
            cache: self.cache,
            sampling: self.sampling,
        };
        s.validate()?;
        Ok(s)
    }

    /// [`to_settings`](Self::to_settings), checked against the memory budget of the
    /// incremental renderer (`cached`: with its ray cache) or of the direct full render.
    pub fn to_settings_within_budget(&self, grid: &Grid, cached: bool) -> Result<RenderSettings, RenderError> {
        let s = self.to_settings(grid)?;
        crate::budget::check_budget(&s, grid, cached)?;
        Ok(s)
    }
}

impl RenderSettings {
    /// Every setting in its range, or an error naming the first that is not: the one check
    /// of render settings from outside (the command line, the GUI's stored settings, a
    /// session's header and its recorded changes).
    pub fn validate(&self) -> Result<(), RenderError> {
        let c = &self.camera;
        if c.width == 0 || c.height == 0 || c.width > MAX_IMAGE_SIDE || c.height > MAX_IMAGE_SIDE {
            return Err(bad("width/height", format!("must be 1..{MAX_IMAGE_SIDE}, got {}x{}", c.width, c.height)));
        }
        if !(self.step_voxels.is_finite() && self.step_voxels > 0.0) {
            return Err(bad("step", format!("must be positive and finite, got {}", self.step_voxels)));
        }
        match c.projection {
            Projection::Perspective { fov_deg } if !(fov_deg > 0.0 && fov_deg < 180.0) => {
                return Err(bad("fov", format!("must be in (0, 180) degrees, got {fov_deg}")));
            }
            Projection::Orthographic { height_mm } if !(height_mm.is_finite() && height_mm > 0.0) => {
                return Err(bad("ortho-height", format!("must be positive and finite, got {height_mm}")));
            }
            _ => {}
        }
        if !(c.eye.is_finite() && c.target.is_finite()) {
            return Err(bad(
                "eye/target",
                format!("must be finite, got {:?} and {:?}", c.eye.to_array(), c.target.to_array()),
            ));
        }
        let forward = c.target - c.eye;
        if forward.length() < 1e-9 {
            return Err(bad("eye/target", "the eye and the target coincide".into()));
        }
        if !c.up.is_finite() || c.up.length() < 1e-9 {
            return Err(bad("up", format!("must be a non-zero vector, got {:?}", c.up.to_array())));
        }
        if forward.normalized().cross(c.up.normalized()).length() < 1e-6 {
            return Err(bad(
                "up",
                format!(
                    "{:?} is parallel to the view direction (eye to target): the picture's rotation is undefined",
                    c.up.to_array()
                ),
            ));
        }
        if let CacheKind::Hierarchical { arity } = self.cache {
            if !(2..=16).contains(&arity) {
                return Err(bad("arity", format!("must be 2..16 (or the linear cache), got {arity}")));
            }
        }
        self.tf.validate().map_err(RenderError::TransferFunction)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> Grid {
        Grid::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), [8, 8, 8]).expect("grid")
    }

    #[test]
    fn default_frames_the_grid_and_bad_values_name_their_setting() {
        let s = ViewSpec::default().to_settings(&grid()).expect("default view");
        assert_eq!(s.camera, Camera::framing(&grid().bounds(), 256, 256));
        let cases: [(ViewSpec, &str); 5] = [
            (ViewSpec { width: 0, ..ViewSpec::default() }, "width/height"),
            (ViewSpec { step_voxels: f64::NAN, ..ViewSpec::default() }, "step"),
            (ViewSpec { projection: Projection::Perspective { fov_deg: 180.0 }, ..ViewSpec::default() }, "fov"),
            (
                ViewSpec { projection: Projection::Orthographic { height_mm: f64::INFINITY }, ..ViewSpec::default() },
                "ortho-height",
            ),
            (ViewSpec { up: Some(Vec3::ZERO), ..ViewSpec::default() }, "up"),
        ];
        let mut s = ViewSpec::default().to_settings(&grid()).expect("default view");
        s.cache = CacheKind::Hierarchical { arity: 1000 };
        assert!(matches!(s.validate(), Err(RenderError::BadSetting { name: "arity", .. })));
        for (spec, name) in cases {
            match spec.to_settings(&grid()) {
                Err(RenderError::BadSetting { name: n, .. }) => assert_eq!(n, name),
                other => panic!("{name}: {other:?}"),
            }
        }
    }
}
