//! The one statistics helper of the project: quantiles of measured times (latencies,
//! update and render times, frame intervals), used by the command line, the GUI, the
//! benchmarks and the session tools alike.

use serde::Serialize;

/// The `q` quantile (0..1) of sorted values, nearest rank; 0 when empty.
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Values sorted (NaN last), for [`percentile`].
pub fn sorted(mut values: Vec<f64>) -> Vec<f64> {
    values.sort_by(f64::total_cmp);
    values
}

/// The median of unsorted values (nearest rank); 0 when empty.
pub fn median(values: &[f64]) -> f64 {
    percentile(&sorted(values.to_vec()), 0.5)
}

/// Median, 99th percentile and maximum of a set of times (milliseconds, usually).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Quantiles {
    /// The median.
    pub p50: f64,
    /// The 99th percentile.
    pub p99: f64,
    /// The largest value (0 when empty).
    pub max: f64,
}

impl Quantiles {
    /// The quantiles of unsorted values.
    pub fn of(values: &[f64]) -> Self {
        let s = sorted(values.to_vec());
        Quantiles { p50: percentile(&s, 0.5), p99: percentile(&s, 0.99), max: s.last().copied().unwrap_or(0.0) }
    }
}

/// The cores to use for "all of them" (1 when the system cannot say).
pub fn available_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Medians and 99th percentiles of the latency's parts over every frame: waiting for the
/// tracker (`sync`), queued behind earlier updates (`queue`), the update itself (`update`);
/// and the medians of the update's stages over the updates (`update_stages_p50`:
/// reconstruction, the render's stages, and the worker's own bookkeeping, `other`).
pub fn latency_split(records: &[crate::UpdateRecord]) -> serde_json::Value {
    let quantiles = |v: Vec<f64>| {
        let q = Quantiles::of(&v);
        serde_json::json!({"p50": q.p50, "p99": q.p99})
    };
    let sync = records.iter().flat_map(|r| r.sync_ms.iter().copied()).collect();
    let queue = records.iter().flat_map(|r| r.queue_ms.iter().copied()).collect();
    let update = records.iter().flat_map(|r| std::iter::repeat_n(r.update_ms, r.latency_ms.len())).collect();
    let p50 = |f: fn(&crate::UpdateRecord) -> f64| Quantiles::of(&records.iter().map(f).collect::<Vec<_>>()).p50;
    let stages = serde_json::json!({
        "recon": p50(|r| r.recon_ms),
        "shade": p50(|r| r.stages.shade_ms),
        "clip": p50(|r| r.stages.clip_ms),
        "sample": p50(|r| r.stages.sample_ms),
        "composite": p50(|r| r.stages.composite_ms),
        // Two clocks: a difference below zero is their rounding.
        "other": p50(|r| (r.update_ms - r.total_ms).max(0.0)),
    });
    serde_json::json!({
        "sync": quantiles(sync), "queue": quantiles(queue), "update": quantiles(update), "update_stages_p50": stages,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_quantiles() {
        assert_eq!(percentile(&[], 0.5), 0.0);
        let v = [4.0, 1.0, 3.0, 2.0, 5.0];
        assert_eq!(median(&v), 3.0);
        assert_eq!(Quantiles::of(&v), Quantiles { p50: 3.0, p99: 5.0, max: 5.0 });
        assert_eq!(percentile(&sorted(v.to_vec()), 0.0), 1.0);
    }
}
