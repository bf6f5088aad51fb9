//! The live pipeline end to end: virtual arm over a pty -> reader -> sync -> worker, on
//! the simulated scanner; the reconstruction against the scene's ground truth; a slowed
//! worker that must merge without losing an accepted frame.

use std::time::{Duration, Instant};

use acquire::{ArmCalibration, Clock, ScannerModel};
use geom::Vec3;
use recon::{Grid, ImageMask, Method, OctahedralKernel, ReconParams, UpdatePolicy};
use render::{CacheKind, Camera, Clipping, CompositeMode, RenderSettings, Shading, TransferFunction};

use crate::sim::{start_sim, sweep_bounds, SimConfig};
use crate::*;

fn small_arm() -> ArmCalibration {
    let mut cal = ArmCalibration::default_arm();
    cal.image.width = 96;
    cal.image.pixel_mm = [1.2, 1.2];
    cal
}

fn config(cal: &ArmCalibration, scanner: &ScannerModel, delay: Duration) -> EngineConfig {
    let b = sweep_bounds(cal, scanner);
    let spacing = 1.5;
    let dims = [0, 1, 2].map(|a| ((b.max.get(a) - b.min.get(a)) / spacing) as usize + 1);
    let grid = Grid::new(b.min, Vec3::new(spacing, spacing, spacing), dims).expect("grid");
    let camera = Camera::framing(&b, 64, 48);
    EngineConfig {
        grid,
        recon: ReconParams {
            method: Method::Octahedral(OctahedralKernel::default()),
            mask: ImageMask::default(),
            policy: UpdatePolicy::default(),
            threads: 2,
        },
        render: RenderSettings {
            camera,
            tf: TransferFunction::default(),
            shading: Shading::Value,
            mode: CompositeMode::Over,
            step_voxels: 1.0,
            clipping: Clipping::DBuffer,
            cache: CacheKind::Hierarchical { arity: 4 },
        },
        probe_from_image: cal.probe_from_image(),
        reference_from_tracker: geom::Mat4::IDENTITY,
        latency_secs: 0.0,
        pose_tolerance_secs: 0.05,
        gate_mm: 1.0,
        gate_deg: 1.0,
        worker_delay: delay,
    }
}

fn run(delay: Duration, secs: f64) -> (Output, recon::Reconstructor<u8>, crate::sim::SimRig) {
    let cal = small_arm();
    let scanner = ScannerModel { fps: 25.0, height: 90, ..ScannerModel::default() };
    let clock = Clock::new();
    let sim = SimConfig { sweep_period_secs: 6.0, scanner, ..SimConfig::default() };
    let (sources, rig) = start_sim(&cal, &sim, clock).expect("sim rig");
    let engine = Engine::start(config(&cal, &scanner, delay), sources, clock, Box::new(|| {})).expect("engine");
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < secs {
        std::thread::sleep(Duration::from_millis(50));
    }
    let (out, result) = engine.stop();
    (out, result.expect("worker returns the volume").recon, rig)
}

#[test]
fn pty_end_to_end_reconstructs_the_doll() {
    let (out, recon, rig) = run(Duration::ZERO, 3.2);
    let m = &out.metrics;
    assert!(m.accepted >= 40, "{m:?}");
    assert_eq!(m.inserted, m.accepted, "every accepted frame reaches the volume");
    assert_eq!(m.acquired, m.accepted + m.gated + m.rejected + m.overflow, "{m:?}");
    assert_eq!(m.overflow, 0);
    assert!(rig.reader.good.load(std::sync::atomic::Ordering::Relaxed) > 100);
    // Ground truth: the scene's echo level (no speckle), over voxels a frame reached,
    // inside the half of the sweep one pass covered.
    let b = recon.buffer();
    let g = b.grid;
    let (mut se, mut n, mut sa, mut sb, mut sab, mut saa, mut sbb) = (0f64, 0usize, 0f64, 0f64, 0f64, 0f64, 0f64);
    for k in 0..g.dims[2] {
        for j in 0..g.dims[1] {
            for i in 0..g.dims[0] {
                let o = g.index(i, j, k);
                if b.weight[o] < 0.5 {
                    continue;
                }
                let truth = rig.scene.reflectivity(g.voxel_centre(i, j, k)) as f64;
                let v = b.values[o] as f64;
                se += (v - truth).powi(2);
                n += 1;
                sa += v;
                sb += truth;
                sab += v * truth;
                saa += v * v;
                sbb += truth * truth;
            }
        }
    }
    assert!(n > 10_000, "covered voxels {n}");
    let nf = n as f64;
    let rmse = (se / nf).sqrt();
    let cov = sab / nf - (sa / nf) * (sb / nf);
    let ncc = cov / ((saa / nf - (sa / nf).powi(2)).sqrt() * (sbb / nf - (sb / nf).powi(2)).sqrt());
    eprintln!("doll vs ground truth over {n} voxels: RMSE {rmse:.1} grey levels, NCC {ncc:.3}");
    // Justification: Rayleigh speckle has a standard deviation of 52% of the level; the
    // 3 x 3 x 6 mm kernel averages roughly 20 independent speckle cells (-> ~12%, i.e.
    // ~12-20 grey levels on tissue at 100-170), plus partial volume at boundaries (the 1.5 mm
    // grid, 3 mm slice thickness) and the residual TGC gain error (-0.02 dB/mm, <20% at depth).
    assert!(rmse < 35.0, "RMSE {rmse}");
    assert!(ncc > 0.8, "NCC {ncc}");
}

#[test]
fn slowed_worker_merges_and_loses_no_accepted_frame() {
    let (out, _recon, _rig) = run(Duration::from_millis(120), 2.5);
    let m = &out.metrics;
    assert!(m.merged > 0, "a worker slower than the frame rate merges: {m:?}");
    assert_eq!(m.inserted, m.accepted, "{m:?}");
    assert!(m.updates < m.inserted);
    assert_eq!(m.overflow, 0);
}
