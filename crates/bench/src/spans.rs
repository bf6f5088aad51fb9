//! `echo3d bench spans`: what geometry with the volume costs (paper section 4) on the
//! 256^3 speckle scene at 512^2, 2 threads — a cutaway box toggled against a full
//! re-render of the same view, inserting 1, 10 and 100 polygons, and the recomposite cost
//! per ray against the number of span cells per ray for the hierarchical and the linear
//! cache (where the hierarchical cache stops paying off). One JSON line per case.

use std::time::Instant;

use geom::{Aabb, Vec3};
use render::geometry::{Geometry, Object};
use render::{CacheKind, IncrementalRenderer, RenderSettings, Scalars, Shading, VolumeView};

use crate::full_render::{median, pool, settings, N};

fn percentile(v: Vec<f64>, q: f64) -> f64 {
    engine::stats::percentile(&engine::stats::sorted(v), q)
}

/// Quads facing the camera's view direction, stacked through the volume, covering it.
fn stacked_quads(s: &RenderSettings, bounds: &Aabb, m: usize) -> Vec<Object> {
    let (f, r, u) = s.camera.basis();
    let c = (bounds.min + bounds.max) * 0.5;
    let half = (bounds.max - bounds.min).length();
    let depth = 0.5 * (bounds.max - bounds.min).length();
    (0..m)
        .map(|i| {
            let z = -depth + 2.0 * depth * (i as f64 + 0.5) / m as f64;
            let o = c + f * z;
            let corners = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)];
            let v = corners.iter().map(|&(a, b)| o + r * (a * half) + u * (b * half)).collect();
            Object::polygon(v, [0.9, 0.4, 0.2, 0.05])
        })
        .collect()
}

/// Triangles scattered through the volume (a fixed pseudo-random sequence).
fn triangles(bounds: &Aabb, m: usize) -> Vec<Object> {
    let mut s = 12345u64;
    let mut rnd = move || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let size = bounds.max - bounds.min;
    (0..m)
        .map(|_| {
            let c =
                Vec3::new(bounds.min.x + size.x * rnd(), bounds.min.y + size.y * rnd(), bounds.min.z + size.z * rnd());
            let e = |rnd: &mut dyn FnMut() -> f64| Vec3::new(rnd() - 0.5, rnd() - 0.5, rnd() - 0.5) * 60.0;
            let (a, b) = (e(&mut rnd), e(&mut rnd));
            Object::polygon(vec![c, c + a, c + b], [0.2, 0.8, 1.0, 0.6])
        })
        .collect()
}

/// `bench spans [--json] [--only CASE]` (CASE: toggle, polygons, cells).
pub fn spans(json: bool, only: Option<&str>) -> anyhow::Result<()> {
    let pool = pool()?;
    let s = 200.0 / N as f64;
    let grid = geom::Grid::new(Vec3::ZERO, Vec3::new(s, s, s), [N; 3])?;
    let data = render::phantom::speckle_volume([N; 3], 1);
    let vol = VolumeView { grid, data: Scalars::U8(&data) };
    let size = 512;
    let base = settings(&grid, size, render::CompositeMode::Over, Shading::Value, 1.0);
    let b = Cases { pool: &pool, vol, base, size, json };
    if only.is_none_or(|o| "toggle".contains(o)) {
        b.toggle();
    }
    if only.is_none_or(|o| "polygons".contains(o)) {
        b.polygons();
    }
    if only.is_none_or(|o| "cells".contains(o)) {
        b.cells();
    }
    Ok(())
}

/// The speckle scene at 512^2 that every case renders.
struct Cases<'a> {
    pool: &'a rayon::ThreadPool,
    vol: VolumeView<'a>,
    base: RenderSettings,
    size: usize,
    json: bool,
}

impl Cases<'_> {
    fn print(&self, line: serde_json::Value, text: String) {
        if self.json {
            crate::emit!("{line}");
        } else {
            crate::emit!("{text}");
        }
    }

    /// Toggling a cutaway box over the octant nearest the eye, against full renders.
    fn toggle(&self) {
        let (pool, vol, base, size) = (self.pool, &self.vol, &self.base, self.size);
        let bounds = vol.grid.bounds();
        let print = |line, text| self.print(line, text);
        // The octant nearest the default camera's eye: a quarter of the picture or so.
        let eye = base.camera.eye;
        let c = (bounds.min + bounds.max) * 0.5;
        let corner = Vec3::new(
            if eye.x > c.x { bounds.max.x } else { bounds.min.x },
            if eye.y > c.y { bounds.max.y } else { bounds.min.y },
            if eye.z > c.z { bounds.max.z } else { bounds.min.z },
        );
        let cut = Aabb { min: c.min(corner), max: c.max(corner) };
        let on = Geometry { objects: vec![Object::cutaway_box(cut)] };
        let mut r = IncrementalRenderer::new(base.clone(), vol);
        let full_ms = |r: &mut IncrementalRenderer| -> Vec<f64> {
            (0..3)
                .map(|_| {
                    let t0 = Instant::now();
                    pool.install(|| r.full(vol));
                    t0.elapsed().as_secs_f64() * 1e3
                })
                .collect()
        };
        let full_plain = full_ms(&mut r);
        let t0 = Instant::now();
        let first = pool.install(|| r.set_geometry(on.clone(), vol));
        let first_ms = t0.elapsed().as_secs_f64() * 1e3;
        let (mut on_ms, mut off_ms, mut scan_ms, mut comp_ms) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut pixels = 0;
        for _ in 0..15 {
            let t0 = Instant::now();
            pool.install(|| r.set_geometry(Geometry::default(), vol));
            off_ms.push(t0.elapsed().as_secs_f64() * 1e3);
            let t0 = Instant::now();
            let t = pool.install(|| r.set_geometry(on.clone(), vol));
            on_ms.push(t0.elapsed().as_secs_f64() * 1e3);
            scan_ms.push(t.clip_ms);
            comp_ms.push(t.composite_ms);
            pixels = t.rays;
        }
        // A full re-render of the same view with the cutaway (what a renderer without span
        // cells does on every toggle).
        let full_with = full_ms(&mut r);
        let (p50, p90, off50) = (percentile(on_ms.clone(), 0.5), percentile(on_ms, 0.9), percentile(off_ms, 0.5));
        let full = median(full_plain);
        print(
        serde_json::json!({"bench": "spans", "case": "toggle-cutaway", "volume": [N, N, N], "image": [size, size],
            "threads": 2, "box_mm": [cut.min.to_array(), cut.max.to_array()], "cell_pixels": pixels,
            "cutaway": {"on_p50_ms": p50, "on_p90_ms": p90, "scan_p50_ms": median(scan_ms.clone()),
                "composite_p50_ms": median(comp_ms.clone()), "off_p50_ms": off50, "toggles": 15,
                "first_ms": first_ms, "first_cache_fill_ms": first.sample_ms},
            "full": {"plain_ms": full, "with_cutaway_ms": median(full_with)},
            "speedup": full / p50.max(1e-9), "cache_bytes": r.cache_bytes()}),
        format!(
            "toggle cutaway ({pixels} pixels): on p50 {p50:.2} ms (p90 {p90:.2}; scan {:.2}, composite {:.2}), off {off50:.2} ms; \
             full render {full:.1} ms ({:.0}x); first cutaway {first_ms:.1} ms (cache fill)",
            median(scan_ms),
            median(comp_ms),
            full / p50.max(1e-9)
        ),
    );
    }

    /// Inserting 1, 10 and 100 translucent triangles.
    fn polygons(&self) {
        let (pool, vol, base, size) = (self.pool, &self.vol, &self.base, self.size);
        let bounds = vol.grid.bounds();
        let print = |line, text| self.print(line, text);
        let mut r = IncrementalRenderer::new(base.clone(), vol);
        pool.install(|| r.full(vol));
        // The cache is made once (by a first object), then removed again.
        pool.install(|| r.set_geometry(Geometry { objects: triangles(&bounds, 1) }, vol));
        pool.install(|| r.set_geometry(Geometry::default(), vol));
        for m in [1usize, 10, 100] {
            let g = Geometry { objects: triangles(&bounds, m) };
            let (mut total, mut scan, mut comp) = (Vec::new(), Vec::new(), Vec::new());
            let mut cells = 0;
            for _ in 0..5 {
                pool.install(|| r.set_geometry(Geometry::default(), vol));
                let t0 = Instant::now();
                let t = pool.install(|| r.set_geometry(g.clone(), vol));
                total.push(t0.elapsed().as_secs_f64() * 1e3);
                scan.push(t.clip_ms);
                comp.push(t.composite_ms);
                cells = r.cell_count();
            }
            let (total, scan, comp) = (median(total), median(scan), median(comp));
            print(
                serde_json::json!({"bench": "spans", "case": "insert-polygons", "polygons": m, "image": [size, size],
                "threads": 2, "cells": cells, "cell_pixels": r.cell_pixels(), "ms": total, "scan_ms": scan,
                "composite_ms": comp}),
                format!("insert {m:>3} polygons: {total:.2} ms (scan {scan:.2}, composite {comp:.2}; {cells} cells)"),
            );
        }
    }

    /// The recomposite's cost by span cells per ray, hierarchical and linear caches.
    fn cells(&self) {
        let (pool, vol, base, size) = (self.pool, &self.vol, &self.base, self.size);
        let bounds = vol.grid.bounds();
        let print = |line, text| self.print(line, text);
        for cache in [CacheKind::Hierarchical { arity: 4 }, CacheKind::Linear] {
            let s = RenderSettings { cache, ..base.clone() };
            let mut r = IncrementalRenderer::new(s.clone(), vol);
            pool.install(|| r.full(vol));
            pool.install(|| r.set_geometry(Geometry { objects: stacked_quads(&s, &bounds, 1) }, vol));
            for m in [1usize, 2, 4, 8, 16, 32, 64, 128] {
                let g = Geometry { objects: stacked_quads(&s, &bounds, m) };
                let mut comp = Vec::new();
                let mut pixels = 0;
                for _ in 0..3 {
                    pool.install(|| r.set_geometry(Geometry::default(), vol));
                    let t = pool.install(|| r.set_geometry(g.clone(), vol));
                    comp.push(t.composite_ms);
                    pixels = t.rays;
                }
                let comp = median(comp);
                let per_ray_us = comp * 1e3 / pixels.max(1) as f64;
                let kind = if cache == CacheKind::Linear { "linear" } else { "hierarchical-4" };
                print(
                serde_json::json!({"bench": "spans", "case": "cells-per-ray", "cache": kind, "cells_per_ray": m,
                    "image": [size, size], "threads": 2, "rays": pixels, "composite_ms": comp,
                    "us_per_ray": per_ray_us, "samples_per_ray": r.spans().total_samples() as f64 / (size * size) as f64}),
                format!("{kind:>15} {m:>3} cells/ray: recomposite {comp:7.2} ms ({per_ray_us:.3} us/ray, {pixels} rays)"),
            );
            }
        }
    }
}
