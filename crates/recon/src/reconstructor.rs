//! `Reconstructor`: the incremental front door. Each `insert` validates the frame, merges
//! it with the chosen method and returns the dirty region (voxel box + the slab between
//! the previous and the current slice) so the renderer touches only that.

use geom::{Progress, Quad, Slab};

use crate::backward::{backward_frame, KeptFrame};
use crate::fill::{fill_holes, HoleFill};
use crate::kernel::{splat_frame, Decay};
use crate::plus::paste_frame;
use crate::{DirtyRegion, Frame, Grid, Method, ReconBuffer, ReconError, ReconParams, Sample};

/// What one insert did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InsertOutcome {
    /// What changed; `None` when the frame missed the grid.
    pub dirty: Option<DirtyRegion>,
}

/// An incremental reconstruction into one grid.
#[derive(Debug)]
pub struct Reconstructor<T> {
    buffer: ReconBuffer<T>,
    params: ReconParams,
    /// `params.policy`, tabled once.
    decay: Decay,
    prev_quad: Option<Quad>,
    prev_frame: Option<KeptFrame<T>>,
    inserted: u64,
    missed: u64,
}

impl<T: Sample> Reconstructor<T> {
    /// A new, empty reconstruction.
    pub fn new(grid: Grid, params: ReconParams) -> Result<Self, ReconError> {
        if let Method::Octahedral(k) = params.method {
            if k.size_mm.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
                return Err(ReconError::BadParameter {
                    name: "kernel size",
                    message: format!("{:?} mm must be positive", k.size_mm),
                });
            }
        }
        let mut buffer = ReconBuffer::new(grid)?;
        if matches!(params.method, Method::Octahedral(_) | Method::Backward { .. }) {
            buffer.ensure_kernel_buffers()?;
        }
        Ok(Reconstructor {
            buffer,
            params,
            decay: Decay::new(params.policy),
            prev_quad: None,
            prev_frame: None,
            inserted: 0,
            missed: 0,
        })
    }

    /// The buffer (values, accumulators).
    pub fn buffer(&self) -> &ReconBuffer<T> {
        &self.buffer
    }

    /// The grid.
    pub fn grid(&self) -> &Grid {
        &self.buffer.grid
    }

    /// The settings.
    pub fn params(&self) -> &ReconParams {
        &self.params
    }

    /// Frames merged so far.
    pub fn inserted(&self) -> u64 {
        self.inserted
    }

    /// Valid frames that missed the grid entirely.
    pub fn missed(&self) -> u64 {
        self.missed
    }

    /// Clears the volume (the grid and the settings stay).
    pub fn reset(&mut self) {
        self.buffer.reset();
        self.prev_quad = None;
        self.prev_frame = None;
        self.inserted = 0;
        self.missed = 0;
    }

    /// Merges one frame. A frame with a bad pose or buffer is rejected with an error and
    /// changes nothing.
    pub fn insert(&mut self, frame: &Frame<'_, T>) -> Result<InsertOutcome, ReconError> {
        frame.validate()?;
        let p = self.params;
        let mask = match p.method {
            Method::Plus(pp) => pp.mask,
            _ => p.mask,
        };
        let clip = mask.clip_extent(frame.width, frame.height);
        let quad = frame.quad([clip[0] as f64, clip[1] as f64], [clip[2] as f64, clip[3] as f64]);
        let s = self.buffer.grid.spacing_mm;
        let diag = (s.x * s.x + s.y * s.y + s.z * s.z).sqrt();
        let mut reach_mm = match p.method {
            Method::Plus(_) => diag,
            Method::Octahedral(k) => 0.5 * k.size_mm.iter().cloned().fold(0.0, f64::max),
            Method::Backward { .. } => 0.0,
        };
        if !matches!(p.method, Method::Plus(_)) {
            // Made by `new`; again only after a `reset` of a kind that dropped them.
            self.buffer.ensure_kernel_buffers()?;
        }
        let voxels = match p.method {
            Method::Plus(pp) => paste_frame(&mut self.buffer, frame, &pp, p.threads)?.map(|d| d.voxels),
            Method::Octahedral(k) => Some(splat_frame(&mut self.buffer, frame, &k, &mask, &self.decay, p.threads)),
            Method::Backward { max_gap_mm } => {
                let (v, reach) = backward_frame(
                    &mut self.buffer,
                    self.prev_frame.as_ref(),
                    frame,
                    &mask,
                    &self.decay,
                    max_gap_mm,
                    p.threads,
                    true,
                );
                self.prev_frame = Some(KeptFrame::from_frame(frame));
                reach_mm = reach;
                Some(v)
            }
        };
        let prev = self.prev_quad.replace(quad).unwrap_or(quad);
        self.inserted += 1;
        let dirty = voxels.filter(|v| !v.is_empty()).map(|voxels| DirtyRegion {
            voxels,
            slab: Slab { prev, curr: quad },
            reach_mm,
        });
        if dirty.is_none() {
            self.missed += 1;
        }
        Ok(InsertOutcome { dirty })
    }

    /// The volume after hole filling (the buffer itself is unchanged), and the number of
    /// holes filled; with `progress`, reported there and cancelled from there
    /// ([`fill_holes`]).
    pub fn filled(&self, elements: &[HoleFill], progress: Option<&Progress>) -> Result<(Vec<T>, u64), ReconError> {
        if elements.is_empty() {
            return Ok((self.buffer.values.clone(), 0));
        }
        fill_holes(&self.buffer.grid, &self.buffer.values, &self.buffer.acc, elements, progress)
    }
}
