//! Opening an OpenIGTLink source: the client, the pose pairing (the IMAGE's own matrix,
//! or a named TRANSFORM chained with the config's ImageToProbe), and the live grid (the
//! config's OutputOrigin / OutputExtent, or a cube around the first frame).

use std::sync::Arc;
use std::time::Instant;

use acquire::igtl::{IgtlConfig, IgtlCounters, IgtlSource};
use acquire::{Clock, Frame, FrameSource};
use crossbeam_channel::bounded;
use formats::{PlusConfig, TransformName, TransformRepository, TransformStatus};
use geom::{Aabb, Grid, Mat4, Vec3};

use super::{IgtlSpec, SourceError, SourceOptions, POSE_QUEUE};
use crate::Sources;

/// Edge of the default live grid around the first frame, mm.
pub const DEFAULT_EXTENT_MM: f64 = 200.0;

/// What opening an OpenIGTLink source gives.
pub(super) struct Opened {
    pub(super) sources: Sources,
    pub(super) grid: Grid,
    pub(super) probe_from_image: Mat4,
    pub(super) counters: Arc<IgtlCounters>,
}

/// A frame source that hands out one frame it already took, then the rest.
struct Primed {
    first: Option<Frame>,
    rest: IgtlSource,
}

impl FrameSource for Primed {
    fn next_frame(&mut self, stop: &std::sync::atomic::AtomicBool) -> Option<Frame> {
        self.first.take().or_else(|| self.rest.next_frame(stop))
    }
}

/// The config's live grid: OutputOrigin + OutputExtent at OutputSpacing.
fn config_grid(config: &PlusConfig) -> Result<Option<Grid>, SourceError> {
    let vr = &config.volume_reconstruction;
    let (Some(origin), Some(e)) = (vr.output_origin_mm, vr.output_extent) else { return Ok(None) };
    let s = vr.output_spacing_mm;
    let dims = [0, 1, 2].map(|a| (e[2 * a + 1] - e[2 * a] + 1).max(0) as usize);
    let origin =
        Vec3::new(origin[0] + e[0] as f64 * s[0], origin[1] + e[2] as f64 * s[1], origin[2] + e[4] as f64 * s[2]);
    Ok(Some(Grid::new(origin, Vec3::from_array(s), dims)?))
}

/// Opens the client for `spec`.
pub(super) fn open(spec: &IgtlSpec, options: &SourceOptions, clock: Clock) -> Result<Opened, SourceError> {
    let address = spec.address.as_str();
    let config = options.config.as_deref().map(PlusConfig::read).transpose()?;
    let mut ic = IgtlConfig::new(address);
    ic.image_device = spec.image_device.clone();
    ic.transform_device = spec.transform.clone();
    // With a named transform, frames are posed as ReferenceFromTracker (identity) *
    // the transform (ProbeToTracker) * the config's ImageToProbe.
    let probe_from_image = match &spec.transform {
        None => Mat4::IDENTITY,
        Some(name) => {
            let config = config.as_ref().ok_or_else(|| {
                SourceError::Unsupported(format!(
                    "--transform {name} needs --config CFG.xml: its ImageToProbe calibration places the image"
                ))
            })?;
            let parsed = TransformName::parse(name).ok_or_else(|| {
                SourceError::Unsupported(format!("--transform `{name}`: expected a name such as ProbeToTracker"))
            })?;
            let mut repo = TransformRepository::new();
            for (n, m) in &config.transforms {
                repo.set(n.clone(), *m, TransformStatus::Ok);
            }
            let image = &config.volume_reconstruction.image_frame;
            match repo.get(image, &parsed.from) {
                Some((m, TransformStatus::Ok)) => m,
                _ => {
                    return Err(SourceError::Unsupported(format!(
                        "the config has no {image}To{} transform to chain with {name}",
                        parsed.from
                    )))
                }
            }
        }
    };
    let (pose_tx, pose_rx) = match spec.transform {
        Some(_) => {
            let (tx, rx) = bounded(POSE_QUEUE);
            (Some(tx), Some(rx))
        }
        None => (None, None),
    };
    let mut source = IgtlSource::start(ic, clock, pose_tx)
        .map_err(|e| SourceError::Io { what: "starting the OpenIGTLink client".into(), error: e })?;
    let counters = source.counters.clone();
    let grid = match config.as_ref().map(config_grid).transpose()?.flatten() {
        Some(g) => g,
        None if spec.transform.is_some() => return Err(SourceError::Unsupported(
            "--transform needs the live grid in the config: OutputOrigin and OutputExtent in <VolumeReconstruction>"
                .into(),
        )),
        None => {
            // A cube around the first frame; that frame is handed on first.
            let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
            let t0 = Instant::now();
            let (tx, rx) = bounded::<Option<Frame>>(1);
            let s = stop.clone();
            let waiter = std::thread::Builder::new()
                .name("igtl-first-frame".into())
                .spawn(move || {
                    let f = source.next_frame(&s);
                    let _ = tx.send(f);
                    source
                })
                .map_err(|e| SourceError::Io { what: "starting the OpenIGTLink client".into(), error: e })?;
            let first = rx.recv_timeout(options.first_frame_wait).ok().flatten();
            // On a timeout the waiter returns at once and the client is dropped (stopped).
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
            let joined = waiter.join();
            let Some(first) = first else {
                return Err(SourceError::Unsupported(format!(
                    "OpenIGTLink {address}: no IMAGE within {} s, the wait the run allows ({:.1} s waited, connected: {}), to place the grid; \
                     give a config with OutputOrigin and OutputExtent",
                    options.first_frame_wait.as_secs_f64(),
                    t0.elapsed().as_secs_f64(),
                    counters.connected.load(std::sync::atomic::Ordering::Relaxed)
                )));
            };
            source = joined.map_err(|_| SourceError::Unsupported("the OpenIGTLink client died".into()))?;
            let grid = grid_around(&first, options.spacing_mm, config.as_ref())?;
            return Ok(Opened {
                sources: Sources { frames: Box::new(Primed { first: Some(first), rest: source }), poses: pose_rx },
                grid,
                probe_from_image,
                counters,
            });
        }
    };
    Ok(Opened { sources: Sources { frames: Box::new(source), poses: pose_rx }, grid, probe_from_image, counters })
}

/// A [`DEFAULT_EXTENT_MM`] cube centred on `first`'s centre, at the config's OutputSpacing
/// or `spacing_mm`.
fn grid_around(first: &Frame, spacing_mm: f64, config: Option<&PlusConfig>) -> Result<Grid, SourceError> {
    let corners =
        first.corners_mm().ok_or_else(|| SourceError::Unsupported("the first OpenIGTLink frame has no pose".into()))?;
    let centre = corners.iter().fold(Vec3::ZERO, |s, c| s + *c) * 0.25;
    let half = Vec3::new(DEFAULT_EXTENT_MM / 2.0, DEFAULT_EXTENT_MM / 2.0, DEFAULT_EXTENT_MM / 2.0);
    let spacing = config.map_or(spacing_mm, |c| c.volume_reconstruction.output_spacing_mm[0]);
    Ok(Grid::covering(&Aabb { min: centre - half, max: centre + half }, spacing)?)
}
