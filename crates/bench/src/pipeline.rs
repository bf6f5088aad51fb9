//! `bench recon`, `bench table1` and `bench igtl`: reconstruction of the standard
//! workloads, the paper's Table 1 (incremental update time by configuration), and the
//! OpenIGTLink path. Each prints one JSON object per line with `--json`.

use std::time::Instant;

use anyhow::Context;
use formats::PlusConfig;
use geom::Mat4;

use engine::Incremental;
use recon::MethodKind;

use crate::data::plus_file;

/// `bench recon`: frames/s of each method on SpinePhantomFreehand (820x616, 0.5 mm), one
/// and two threads, then at W2 (`recon_w2`). Insert time only (file reading and hole
/// filling excluded). `only`: the cases whose "SET METHOD" ("spine nn", "w2 backward")
/// contains it.
pub fn recon(json: bool, min_secs: f64, only: Option<&str>) -> anyhow::Result<()> {
    let seq_path = plus_file("SpinePhantomFreehand.igs.mha")?;
    let seq = formats::read_sequence(&seq_path)?;
    let cases = [
        (MethodKind::Nn, "SpinePhantom_NN_MEAN.xml"),
        (MethodKind::Linear, "SpinePhantom_LN_MAXI.xml"),
        (MethodKind::Octahedral, "SpinePhantom_NN_MEAN.xml"),
        (MethodKind::Backward, "SpinePhantom_NN_MEAN.xml"),
    ];
    for (method, cfg) in cases {
        let name = method.name();
        if only.is_some_and(|o| !format!("spine {name}").contains(o)) {
            continue;
        }
        let config = PlusConfig::read(&plus_file(cfg)?).with_context(|| format!("reading {cfg}"))?;
        for threads in [1usize, 2] {
            let (mut frames, mut ms, mut runs) = (0usize, 0f64, 0usize);
            let t0 = Instant::now();
            while runs < 3 || t0.elapsed().as_secs_f64() < min_secs {
                let (_, r) = plus::reconstruct(&config, &seq, Some(method), threads, None)?;
                frames += r.frames_used;
                ms += r.insert_ms;
                runs += 1;
            }
            let fps = frames as f64 / (ms / 1e3);
            if json {
                crate::emit!(
                    "{}",
                    serde_json::json!({
                        "bench": "recon", "method": name, "config": cfg, "threads": threads,
                        "frame_size": [seq.width, seq.height], "frames": frames, "runs": runs,
                        "insert_ms": ms, "ms_per_frame": ms / frames as f64, "frames_per_s": fps,
                    })
                );
            } else {
                crate::emit!(
                    "recon {name:>10} threads={threads}: {fps:8.1} frames/s ({:.2} ms/frame, {runs} runs)",
                    ms / frames as f64
                );
            }
        }
    }
    recon_w2(json, min_secs, only)
}

/// The frames of the W2 reconstruction benchmark: the simulated scanner's 256 x 256
/// images along the default sweep at 30 frames/s, and the live grid at 0.5 mm.
pub struct W2Frames {
    /// The live grid at 0.5 mm.
    pub grid: recon::Grid,
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// ImageToTracker and pixels of each frame.
    pub frames: Vec<(Mat4, Vec<u8>)>,
}

/// Makes [`W2Frames`] (300 frames, 10 s of the sweep).
pub fn w2_frames() -> anyhow::Result<W2Frames> {
    use acquire::calibration::ArmCalibration;
    use acquire::scanner::{live_scene, ScannerModel, SimScanner};

    let cal = ArmCalibration::default_arm();
    let model = ScannerModel::default();
    let scanner =
        SimScanner::new(live_scene(), cal.clone(), acquire::arm::default_sweep(12.0), Default::default(), model);
    let grid = engine::sources::live_grid(&cal, &model, 0.5)?;
    let frames = (0..300)
        .map(|k| {
            let pose = scanner.tracker_from_image_at(k as f64 / 30.0);
            (pose, scanner.image(&pose))
        })
        .collect();
    Ok(W2Frames { grid, width: cal.image.width, height: model.height, frames })
}

/// The W2 part of `bench recon`: 300 frames of the simulated scanner (256 x 256) along the
/// default sweep at 30 frames/s, merged into the live grid at 0.5 mm (what `acquire
/// --spacing 0.5` reconstructs), by each method with two threads. Insert time only.
fn recon_w2(json: bool, min_secs: f64, only: Option<&str>) -> anyhow::Result<()> {
    use recon::{Frame, ReconParams, Reconstructor};

    let W2Frames { grid, width, height, frames } = w2_frames()?;
    for method in MethodKind::ALL {
        let name = method.name();
        if only.is_some_and(|o| !format!("w2 {name}").contains(o)) {
            continue;
        }
        let threads = 2;
        let (mut n, mut ms, mut runs, mut voxels, mut fnv) = (0usize, 0f64, 0usize, 0u64, 0u64);
        let t0 = Instant::now();
        while runs < 2 || t0.elapsed().as_secs_f64() < min_secs {
            let params = ReconParams::with_method(method.with_defaults(recon::PlusPaste::default()), threads);
            let mut rec = Reconstructor::<u8>::new(grid, params)?;
            for (i, (pose, pixels)) in frames.iter().enumerate() {
                let frame = Frame { number: i as u64, width, height, pixels, reference_from_image: *pose };
                let t = Instant::now();
                let out = rec.insert(&frame)?;
                ms += t.elapsed().as_secs_f64() * 1e3;
                n += 1;
                voxels += out.dirty.map_or(0, |d| d.voxels.voxel_count());
            }
            // FNV-1a of the volume: equal across builds iff the reconstruction is.
            fnv = rec
                .buffer()
                .values
                .iter()
                .fold(0xcbf29ce484222325u64, |h, v| (h ^ *v as u64).wrapping_mul(0x100000001b3));
            runs += 1;
        }
        let per_frame = ms / n as f64;
        let box_voxels = voxels as f64 / n as f64;
        if json {
            crate::emit!(
                "{}",
                serde_json::json!({
                    "bench": "recon", "method": name, "config": "w2", "threads": threads,
                    "frame_size": [width, height], "grid": grid.dims, "spacing_mm": 0.5, "frames": n,
                    "runs": runs, "insert_ms": ms, "ms_per_frame": per_frame, "frames_per_s": 1e3 / per_frame,
                    "touched_box_voxels_per_frame": box_voxels, "volume_fnv": format!("{fnv:016x}"),
                })
            );
        } else {
            crate::emit!(
                "recon w2 {name:>10} threads={threads}: {:8.1} frames/s ({per_frame:.2} ms/frame, touched box {box_voxels:.0} voxels, {runs} runs, volume {fnv:016x})",
                1e3 / per_frame
            );
        }
    }
    Ok(())
}

/// `bench table1`: the paper's Table 1 (workload W1). 36 slices of 256 x 256 pixels about
/// 5 mm apart through the analytic doll, reconstructed by backward mapping into 128^3
/// voxels (1.5625 mm), Phong shading, over compositing, 256 x 256 images; the first two
/// slices warm up, the next 34 are timed. At least three runs and `min_secs`, the
/// configurations taking turns within each run; per stage the smallest mean. Four
/// configurations: no clipping, Cyrus-Beck and D-buffer with the linear cache, D-buffer
/// with the hierarchical cache.
pub fn table1(json: bool, min_secs: f64, only: Option<&str>) -> anyhow::Result<()> {
    use geom::Vec3;
    use recon::{Frame, Grid, Method, ReconParams, Reconstructor};
    use render::{CacheKind, Camera, Clipping, CompositeMode, Material, RenderSettings, Shading, TransferFunction};

    let scene = acquire::phantom::Scene::doll(Vec3::new(100.0, 100.0, 100.0));
    let size = 256;
    let poses = acquire::phantom::w1_poses(36, 5.0, size);
    let images: Vec<Vec<u8>> = poses.iter().map(|p| scene.slice(p, size, size)).collect();
    let spacing = 200.0 / 128.0;
    let grid = Grid::new(Vec3::ZERO, Vec3::new(spacing, spacing, spacing), [128, 128, 128])?;
    let configs = [
        ("no clipping", Clipping::None, CacheKind::Linear),
        ("cyrus-beck", Clipping::CyrusBeck, CacheKind::Linear),
        ("d-buffer", Clipping::DBuffer, CacheKind::Linear),
        ("d-buffer + hrc", Clipping::DBuffer, CacheKind::Hierarchical { arity: 4 }),
    ];
    let configs: Vec<_> = configs.into_iter().filter(|(name, ..)| only.is_none_or(|o| name.contains(o))).collect();
    // Per configuration and stage the smallest mean over the runs (the machine is noisy, the
    // work is not); the configurations take turns within each run, so a slow minute of the
    // machine falls on all of them and their ratios hold.
    #[derive(Default)]
    struct Tally {
        best: [f64; 6],
        rays: usize,
        recomposited: usize,
        samples: usize,
        timed: usize,
        nodes: usize,
        moved: usize,
        cache_bytes: usize,
    }
    let mut tallies: Vec<Tally> = configs.iter().map(|_| Tally { best: [f64::MAX; 6], ..Tally::default() }).collect();
    let t0 = std::time::Instant::now();
    let mut runs = 0;
    while runs < 3 || t0.elapsed().as_secs_f64() < min_secs {
        runs += 1;
        for (&(_, clipping, cache), tally) in configs.iter().zip(&mut tallies) {
            let rec = Reconstructor::<u8>::new(grid, ReconParams::with_method(Method::BACKWARD, 2))?;
            let camera = Camera::framing(&grid.bounds(), 256, 256);
            let settings = RenderSettings {
                camera,
                tf: TransferFunction::default(),
                shading: Shading::Phong(Material::default()),
                mode: CompositeMode::Over,
                step_voxels: 1.0,
                clipping,
                cache,
                sampling: Default::default(),
            };
            let mut core = Incremental::new(rec, settings);
            core.full();
            // The ray cache made whole before the timed frames (the paper's steady state;
            // live, an idle worker fills it between frames).
            core.prepare_cache();
            let mut sum = [0f64; 6];
            let (mut rays, mut recomposited, mut samples, mut timed, mut nodes, mut moved) = (0, 0, 0, 0, 0, 0);
            for (n, (pose, px)) in poses.iter().zip(&images).enumerate() {
                let frame =
                    Frame { number: n as u64, width: size, height: size, pixels: px, reference_from_image: *pose };
                let t = core.insert(&frame)?;
                let (recon_ms, st, total) = (t.recon_ms, t.stages, t.total_ms);
                if n >= 2 {
                    for (s, v) in
                        sum.iter_mut().zip([recon_ms, st.shade_ms, st.clip_ms, st.sample_ms, st.composite_ms, total])
                    {
                        *s += v;
                    }
                    rays += st.rays;
                    recomposited += st.recomposited;
                    samples += st.samples;
                    // Counted from the update's touched rays, after its timing.
                    let (n, b) = core.renderer().last_cache_costs();
                    nodes += n;
                    moved += b;
                    timed += 1;
                }
            }
            for (b, s) in tally.best.iter_mut().zip(sum) {
                *b = b.min(s / timed as f64);
            }
            (tally.rays, tally.recomposited, tally.samples, tally.timed) = (rays, recomposited, samples, timed);
            (tally.nodes, tally.moved) = (nodes, moved);
            tally.cache_bytes = core.renderer().cache_bytes();
        }
    }
    let mut rows = Vec::new();
    for (&(name, clipping, cache), tally) in configs.iter().zip(&tallies) {
        let Tally { best, rays, recomposited, samples, timed, nodes, moved, cache_bytes } = *tally;
        let per: Vec<f64> = best.to_vec();
        let share = |v: f64| 100.0 * v / per[5];
        let line = serde_json::json!({
            "bench": "table1", "config": name, "clipping": format!("{clipping:?}"), "cache": format!("{cache:?}"),
            "frames": timed, "image": [256, 256], "grid": grid.dims, "slices": poses.len(),
            "ms_per_frame": {"reconstruction": per[0], "shading": per[1], "ray_clipping": per[2], "ray_sampling": per[3], "ray_compositing": per[4], "total": per[5]},
            "share_pct": {"reconstruction": share(per[0]), "shading": share(per[1]), "ray_clipping": share(per[2]), "ray_sampling": share(per[3]), "ray_compositing": share(per[4])},
            "rays_per_frame": rays / timed, "recomposited_per_frame": recomposited / timed, "samples_per_frame": samples / timed, "cache_mb": cache_bytes as f64 / 1048576.0, "runs": runs,
            "leaves_touched_per_ray": samples as f64 / rays.max(1) as f64, "nodes_rewritten_per_frame": nodes / timed,
            "composite_bytes_per_frame": moved / timed,
        });
        if json {
            crate::emit!("{line}");
        } else {
            crate::emit!(
                "{name:>15}: recon {:6.2}  shade {:6.2}  clip {:6.2}  sample {:7.2}  composite {:6.2}  total {:7.2} ms/frame ({runs} runs)",
                per[0], per[1], per[2], per[3], per[4], per[5]
            );
        }
        rows.push(per);
    }
    if rows.len() < 4 {
        return Ok(());
    }
    let summary = serde_json::json!({
        "bench": "table1", "summary": true,
        "dbuffer_vs_cyrus_beck_clip_speedup": rows[1][2] / rows[2][2].max(1e-9),
        "hrc_vs_lrc_composite_speedup": rows[2][4] / rows[3][4].max(1e-9),
        "dbuffer_hrc_total_ms": rows[3][5],
        "dbuffer_clip_share_pct": 100.0 * rows[3][2] / rows[3][5],
    });
    crate::emit!("{summary}");
    Ok(())
}

/// `bench igtl`: the OpenIGTLink path on loopback — a server thread streams 300 frames of
/// 820 x 616 uint8 (the spine sequence's size) as IMAGE messages, the client
/// (`acquire::igtl::IgtlSource`) receives, checks the CRC and converts. Two cases: `max`
/// (the server writes as fast as the socket takes them: throughput, with latency that is
/// mostly queueing in the socket buffers) and `30fps` (paced as a scanner: the added
/// latency per frame, server starts writing the message -> frame out of the client).
pub fn igtl(json: bool) -> anyhow::Result<()> {
    for fps in [None, Some(30.0)] {
        igtl_case(json, fps)?;
    }
    Ok(())
}

fn igtl_case(json: bool, fps: Option<f64>) -> anyhow::Result<()> {
    use acquire::igtl::wire::{encode, image_content};
    use acquire::igtl::{IgtlConfig, IgtlSource, TestServer};
    use acquire::FrameSource;
    use std::io::Write;
    use std::sync::atomic::AtomicBool;
    use std::sync::{Arc, Mutex};

    let (w, h) = (820usize, 616usize);
    let n = if fps.is_some() { 150 } else { 300 };
    let server = TestServer::new()?;
    let address = server.address.clone();
    let pixels: Vec<u8> = (0..w * h).map(|i| (i % 251) as u8).collect();
    let sent_at = Arc::new(Mutex::new(Vec::with_capacity(n)));
    let stamps = sent_at.clone();
    let streamer =
        std::thread::Builder::new().name("bench-igtl-server".into()).spawn(move || -> anyhow::Result<()> {
            let mut client = server.accept()?;
            let pose = geom::Mat4::IDENTITY;
            let t0 = Instant::now();
            for k in 0..n {
                if let Some(f) = fps {
                    let due = std::time::Duration::from_secs_f64(k as f64 / f);
                    if let Some(wait) = due.checked_sub(t0.elapsed()) {
                        std::thread::sleep(wait);
                    }
                }
                let msg =
                    encode("IMAGE", "Image_Reference", 1000.0 + k as f64 / 30.0, &image_content(w, h, &pixels, &pose));
                if let Ok(mut s) = stamps.lock() {
                    s.push(Instant::now());
                }
                client.write_all(&msg)?;
            }
            // Stay connected until the client has gone.
            std::thread::sleep(std::time::Duration::from_millis(500));
            Ok(())
        })?;
    let mut src = IgtlSource::start(IgtlConfig::new(address), acquire::Clock::new(), None)?;
    let stop = AtomicBool::new(false);
    let mut latency_ms = Vec::with_capacity(n);
    let mut t0 = None;
    while latency_ms.len() < n {
        let Some(f) = src.next_frame(&stop) else { break };
        let now = Instant::now();
        t0.get_or_insert(now);
        let sent = sent_at.lock().ok().and_then(|s| s.get(f.number as usize).copied());
        if let Some(s) = sent {
            latency_ms.push(now.duration_since(s).as_secs_f64() * 1e3);
        }
        if f.number as usize + 1 == n {
            break;
        }
    }
    let elapsed = t0.map(|t| t.elapsed().as_secs_f64()).unwrap_or(0.0);
    let dropped = src.counters.dropped.load(std::sync::atomic::Ordering::Relaxed);
    drop(src);
    streamer.join().map_err(|_| anyhow::anyhow!("the benchmark's server thread panicked"))??;
    let received = latency_ms.len();
    latency_ms.sort_by(f64::total_cmp);
    let p = |q: f64| engine::stats::percentile(&latency_ms, q);
    let case = if fps.is_some() { "30fps" } else { "max" };
    let line = serde_json::json!({
        "bench": "igtl", "case": case, "frame": [w, h], "frames": received, "dropped": dropped,
        "frames_per_s": if elapsed > 0.0 { received.saturating_sub(1) as f64 / elapsed } else { 0.0 },
        "mb_per_s": if elapsed > 0.0 { (received * w * h) as f64 / elapsed / 1e6 } else { 0.0 },
        "latency_ms": {"p50": p(0.5), "p99": p(0.99), "max": latency_ms.last().copied().unwrap_or(0.0)},
    });
    if json {
        crate::emit!("{line}");
    } else {
        crate::emit!(
            "igtl 820x616 {case}: {:.0} frames/s, latency p50 {:.2} ms, p99 {:.2} ms ({received} frames, {dropped} dropped)",
            line["frames_per_s"].as_f64().unwrap_or(0.0),
            p(0.5),
            p(0.99)
        );
    }
    Ok(())
}
