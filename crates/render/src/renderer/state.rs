//! The scalar path's state beside the renderer: per volume the block ranges (and, for
//! Phong, the normal codes), per transfer function the table and the block visibility.

use super::*;

/// The scalar path's per-volume and per-transfer-function state.
pub(super) struct ScalarState {
    pub(super) table: ScalarTable,
    pub(super) ranges: BlockRanges,
    pub(super) visible: Visibility,
    /// Phong only: the normal codes (per volume) and the factor table (per light).
    pub(super) normals: Option<NormalBuffer>,
    pub(super) phong: Option<PhongTable>,
}

impl ScalarState {
    /// Everything for `settings` over the whole volume.
    pub(super) fn new(settings: &RenderSettings, vol: &VolumeView<'_>, light: Vec3) -> Self {
        let data = u8_data(vol);
        let table = ScalarTable::new(&settings.tf, step_mm(settings, &vol.grid), vol.grid.min_spacing_mm());
        let ranges = BlockRanges::new(data, vol.grid.dims);
        let visible = visibility(&ranges, &table);
        let mut st = ScalarState { table, ranges, visible, normals: None, phong: None };
        st.set_shading(settings, vol, light);
        st
    }

    /// Makes the normals and the factor table `settings`' shading needs (dropped for
    /// value shading; MIP is not shaded); the normals are kept across lights and
    /// materials.
    pub(super) fn set_shading(&mut self, settings: &RenderSettings, vol: &VolumeView<'_>, light: Vec3) {
        match settings.shading {
            Shading::Phong(_) if settings.mode == CompositeMode::Mip => self.phong = None,
            Shading::Value => (self.normals, self.phong) = (None, None),
            Shading::Phong(m) => {
                let normals = self.normals.get_or_insert_with(|| NormalBuffer::new(vol.grid.dims, vol.grid.spacing_mm));
                normals.ensure(u8_data(vol), &self.visible.block, None);
                let l = [light.x as f32, light.y as f32, light.z as f32];
                if self.phong.as_ref().is_none_or(|p| p.material != m || p.light != l) {
                    self.phong = Some(PhongTable::new(light, m));
                }
            }
        }
    }

    /// The scene a cast samples.
    pub(super) fn scene<'a>(&'a self, sampler: Sampler<'a>) -> ScalarScene<'a> {
        let phong = match (&self.normals, &self.phong) {
            (Some(n), Some(p)) => Some((&n.code[..], p)),
            _ => None,
        };
        ScalarScene { sampler, table: &self.table, visible: &self.visible, ranges: &self.ranges, phong }
    }
}

/// True when `settings` render `vol` on the scalar path (scalar sampling of a u8 volume
/// of at least 2 voxels an axis).
pub fn uses_scalar_path(settings: &RenderSettings, vol: &VolumeView<'_>) -> bool {
    settings.sampling == Sampling::Scalar && matches!(vol.data, Scalars::U8(_)) && vol.grid.dims.iter().all(|&d| d >= 2)
}

pub(super) fn step_mm(settings: &RenderSettings, grid: &Grid) -> f64 {
    settings.step_voxels.max(1e-3) * grid.min_spacing_mm()
}

pub(super) fn u8_data<'a>(vol: &VolumeView<'a>) -> &'a [u8] {
    match vol.data {
        Scalars::U8(d) => d,
        Scalars::F32(_) => &[],
    }
}
