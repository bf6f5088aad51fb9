//! ImageToReference per frame, the way PLUS's transform repository computes it.

use formats::{PlusConfig, Sequence, TransformRepository, TransformStatus};
use geom::Mat4;

/// Why frames were left out.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SkipCounts {
    /// The ImageToReference chain's status was not OK (or the chain was missing).
    pub invalid_transform: u64,
    /// A transform in the frame had no `...TransformStatus` field.
    pub missing_status: u64,
    /// `ImageStatus` was not OK.
    pub image_status: u64,
    /// A tracker transform was NaN or not rigid.
    pub bad_pose: u64,
}

impl SkipCounts {
    /// Frames left out for any reason.
    pub fn total(&self) -> u64 {
        self.invalid_transform + self.missing_status + self.image_status + self.bad_pose
    }
}

/// One frame's ImageToReference, or why it has none.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FramePose {
    /// Frame number in the file.
    pub number: u64,
    /// Pixel (i, j, 0) to reference mm; `None` when the frame is left out.
    pub reference_from_image: Option<Mat4>,
}

/// Walks the frames in order through PLUS's transform repository: config transforms
/// first, each frame's transforms replacing the previous frame's (a transform absent from
/// a frame keeps its last value), statuses combined by maximum. Frames left out are
/// counted in `skips`; a non-rigid tracker transform also adds a warning naming the frame.
pub fn frame_poses(
    config: &PlusConfig,
    seq: &Sequence,
    skips: &mut SkipCounts,
    warnings: &mut Vec<String>,
) -> Vec<FramePose> {
    let vr = &config.volume_reconstruction;
    let mut repo = TransformRepository::new();
    for (name, m) in &config.transforms {
        repo.set(name.clone(), *m, TransformStatus::Ok);
    }
    let mut out = Vec::with_capacity(seq.frames.len());
    for f in &seq.frames {
        let mut pose = None;
        let mut missing = false;
        let mut bad = None;
        for (name, m, status) in &f.fields.transforms {
            match status {
                None => missing = true,
                Some(s) => {
                    if *s == TransformStatus::Ok {
                        if let Err(e) = m.check_rigid(1e-3) {
                            bad = Some(format!("frame {}: {name}: {e}", f.index));
                        }
                    }
                    repo.set(name.clone(), *m, *s);
                }
            }
        }
        if missing {
            skips.missing_status += 1;
        } else if !f.fields.image_ok {
            skips.image_status += 1;
        } else {
            match repo.get(&vr.image_frame, &vr.reference_frame) {
                Some((m, TransformStatus::Ok)) => {
                    if let Some(b) = bad {
                        skips.bad_pose += 1;
                        warnings.push(b);
                    } else {
                        pose = Some(m);
                    }
                }
                _ => skips.invalid_transform += 1,
            }
        }
        out.push(FramePose { number: f.index as u64, reference_from_image: pose });
    }
    out
}
