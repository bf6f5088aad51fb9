//! `echo3d bench NAME`: speed measurements (release builds; figures go to
//! docs/performance.md). Each prints one JSON object per line with `--json`.

use std::time::Instant;

use anyhow::Context;
use formats::PlusConfig;

use crate::data::plus_file;
use crate::pipeline::{reconstruct, MethodArg};

/// `bench recon`: frames/s of each method on SpinePhantomFreehand (820x616, 0.5 mm), one
/// and two threads. Insert time only (file reading and hole filling excluded).
pub fn recon(json: bool, min_secs: f64) -> anyhow::Result<()> {
    let seq_path = plus_file("SpinePhantomFreehand.igs.mha")?;
    let seq = formats::read_sequence(&seq_path)?;
    let cases: [(&str, &str, MethodArg); 4] = [
        ("nn", "SpinePhantom_NN_MEAN.xml", MethodArg::Nn),
        ("linear", "SpinePhantom_LN_MAXI.xml", MethodArg::Linear),
        ("octahedral", "SpinePhantom_NN_MEAN.xml", MethodArg::Octahedral),
        ("backward", "SpinePhantom_NN_MEAN.xml", MethodArg::Backward),
    ];
    for (name, cfg, method) in cases {
        let config = PlusConfig::read(&plus_file(cfg)?).with_context(|| format!("reading {cfg}"))?;
        for threads in [1usize, 2] {
            let (mut frames, mut ms, mut runs) = (0usize, 0f64, 0usize);
            let t0 = Instant::now();
            while runs < 3 || t0.elapsed().as_secs_f64() < min_secs {
                let (_, r) = reconstruct(&config, &seq, Some(method), threads)?;
                frames += r.frames_used;
                ms += r.insert_ms;
                runs += 1;
            }
            let fps = frames as f64 / (ms / 1e3);
            if json {
                println!(
                    "{}",
                    serde_json::json!({
                        "bench": "recon", "method": name, "config": cfg, "threads": threads,
                        "frame_size": [seq.width, seq.height], "frames": frames, "runs": runs,
                        "insert_ms": ms, "ms_per_frame": ms / frames as f64, "frames_per_s": fps,
                    })
                );
            } else {
                println!(
                    "recon {name:>10} threads={threads}: {fps:8.1} frames/s ({:.2} ms/frame, {runs} runs)",
                    ms / frames as f64
                );
            }
        }
    }
    Ok(())
}
