//! `render` and `replay`: a volume, a PLUS sequence or a session to PNG images through
//! the renderer (the replays run in the engine; this prints what they return), and the
//! camera / renderer flags ([`ViewArgs`]) they share with `acquire` and `gui`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use engine::replay::{SequenceReplay, SessionReplay, Update};
use engine::session::LoadedSession;
use engine::stats::Quantiles;

use crate::{ReplayArgs, SliceArgs};
use engine::volume_io::{check_png_output, write_png, write_volume, LoadedVolume};
use geom::{Grid, Vec3};
use render::geometry::{Geometry, Object};
use render::{
    render_direct, CacheKind, Clipping, CompositeMode, IncrementalRenderer, Projection, RenderError, RenderSettings,
    Sampling, Shading, TransferFunction, ViewSpec,
};

fn parse_vec3(s: &str) -> Result<Vec3, String> {
    let v: Vec<f64> =
        s.split(',').map(|x| x.trim().parse::<f64>()).collect::<Result<_, _>>().map_err(|e| format!("`{s}`: {e}"))?;
    match v.as_slice() {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok(Vec3::new(*x, *y, *z)),
        _ => Err(format!("`{s}`: expected X,Y,Z")),
    }
}

/// Camera, transfer function and renderer flags shared by `render` and `replay`. Camera
/// coordinates are in the reference frame, mm; defaults frame the whole volume.
#[derive(Clone, Debug, clap::Args)]
pub struct ViewArgs {
    /// Image width, pixels.
    #[arg(long, default_value_t = 256)]
    pub width: usize,
    /// Image height, pixels.
    #[arg(long, default_value_t = 256)]
    pub height: usize,
    /// Eye position X,Y,Z (mm).
    #[arg(long, value_parser = parse_vec3)]
    pub eye: Option<Vec3>,
    /// Target X,Y,Z (mm).
    #[arg(long, value_parser = parse_vec3)]
    pub target: Option<Vec3>,
    /// Up vector X,Y,Z.
    #[arg(long, value_parser = parse_vec3)]
    pub up: Option<Vec3>,
    /// Vertical field of view, degrees.
    #[arg(long, default_value_t = 30.0)]
    pub fov: f64,
    /// Orthographic projection with this view height (mm) instead of perspective.
    #[arg(long)]
    pub ortho_height: Option<f64>,
    /// Compositing: over, additive, mip.
    #[arg(long, default_value_t = CompositeMode::default())]
    pub mode: CompositeMode,
    /// Sample step, in voxels of the smallest spacing.
    #[arg(long, default_value_t = RenderSettings::DEFAULT_STEP_VOXELS)]
    pub step: f64,
    /// Transfer function JSON (default: the B-mode preset, assets/tf/bmode.json), or
    /// `auto`: the B-mode preset fitted to the data (its ramp from the median to the 99.5th
    /// percentile of the non-zero values: of the volume for `render`, of the frames for
    /// `replay`; the preset as is where there is no data yet, as in `acquire`).
    #[arg(long)]
    pub tf: Option<PathBuf>,
    /// Shading: none (colour from the transfer function) or phong (gradient normals).
    #[arg(long, default_value_t = Shading::default())]
    pub shading: Shading,
    /// Ray clipping for incremental updates: none, cyrus-beck, d-buffer.
    #[arg(long, default_value_t = Clipping::default())]
    pub clipping: Clipping,
    /// Ray cache arity (0 = linear cache, 2..16 hierarchical).
    #[arg(long, default_value_t = CacheKind::default().arity())]
    pub arity: usize,
    /// Sampling: scalar (post-classified u8 samples, empty blocks skipped; value shading
    /// of u8 volumes) or shaded (the shade buffer; always used for Phong and float volumes).
    #[arg(long, default_value_t = Sampling::default())]
    pub sampling: Sampling,
    /// Cut the volume away inside a box: box:X0,Y0,Z0,X1,Y1,Z1 (two opposite corners, mm,
    /// reference frame). Repeatable; a sample on the box's faces is cut.
    #[arg(long, value_parser = parse_cutaway)]
    pub cutaway: Vec<Object>,
    /// Highlight the volume inside a box: box:X0,Y0,Z0,X1,Y1,Z1:R,G,B,A (colour times the
    /// tint R,G,B in 0..1; optical depth times A >= 0). Repeatable; applied before the
    /// cutaways, so a cutaway wins where both hold.
    #[arg(long, value_parser = parse_highlight)]
    pub highlight: Vec<Object>,
    /// Polygons composited at their depth: a JSON file (docs/formats.md, "Polygons").
    #[arg(long)]
    pub polygons: Option<PathBuf>,
}

fn parse_cutaway(s: &str) -> Result<Object, String> {
    Geometry::parse_cutaway(s).map_err(|e| e.to_string())
}

fn parse_highlight(s: &str) -> Result<Object, String> {
    Geometry::parse_highlight(s).map_err(|e| e.to_string())
}

impl ViewArgs {
    /// The objects drawn with the volume: highlights, then cutaways, then the polygons
    /// file's polygons (a later object wins where polyhedra overlap).
    pub fn geometry(&self) -> anyhow::Result<Geometry> {
        let mut objects: Vec<Object> = self.highlight.iter().chain(&self.cutaway).cloned().collect();
        if let Some(p) = &self.polygons {
            let text = formats::read_text(p).context("reading --polygons")?;
            objects.extend(Geometry::parse_polygons(&text, &p.display().to_string())?);
        }
        Ok(Geometry { objects })
    }

    /// The files these flags read (`--tf`, `--polygons`), after `others`: what no output
    /// of the command may replace.
    pub fn inputs<'a>(&'a self, others: &[&'a Path]) -> Vec<&'a Path> {
        let tf = self.tf.as_deref().filter(|_| !self.tf_is_auto());
        others.iter().copied().chain(tf).chain(self.polygons.as_deref()).collect()
    }

    /// True for `--tf auto` (the caller fits the function to its data).
    pub fn tf_is_auto(&self) -> bool {
        self.tf.as_deref() == Some(Path::new("auto"))
    }

    /// The library's view: the flags, with the transfer function file read (`--tf auto`
    /// gives the preset, which the caller fits where it has data).
    pub fn spec(&self) -> anyhow::Result<ViewSpec> {
        let projection = match self.ortho_height {
            Some(h) => Projection::Orthographic { height_mm: h },
            None => Projection::Perspective { fov_deg: self.fov },
        };
        let tf = match &self.tf {
            Some(p) if !self.tf_is_auto() => {
                let text = formats::read_text(p).context("reading --tf")?;
                TransferFunction::from_json(&text, &p.display().to_string())?
            }
            _ => TransferFunction::default(),
        };
        let cache = CacheKind::from_arity(self.arity).map_err(|e| anyhow::anyhow!("--{e}"))?;
        Ok(ViewSpec {
            width: self.width,
            height: self.height,
            eye: self.eye,
            target: self.target,
            up: self.up,
            projection,
            mode: self.mode,
            step_voxels: self.step,
            tf,
            shading: self.shading,
            clipping: self.clipping,
            cache,
            sampling: self.sampling,
        })
    }

    /// The render settings for a volume on `grid`, checked against the memory budget of
    /// the incremental renderer (`cached`) or the direct full render.
    /// A setting out of range names its flag (`--up`, `--width/--height`).
    pub fn settings_within_budget(&self, grid: &Grid, cached: bool) -> anyhow::Result<RenderSettings> {
        self.spec()?.to_settings_within_budget(grid, cached).map_err(|e| match e {
            RenderError::BadSetting { name, message } => anyhow::anyhow!("--{} {message}", name.replace('/', "/--")),
            other => other.into(),
        })
    }
}

fn settings_json(s: &RenderSettings) -> serde_json::Value {
    let c = &s.camera;
    serde_json::json!({
        "width": c.width, "height": c.height,
        "eye": c.eye.to_array(), "target": c.target.to_array(), "up": c.up.to_array(),
        "projection": match c.projection { Projection::Perspective { fov_deg } => format!("perspective fov {fov_deg}"), Projection::Orthographic { height_mm } => format!("orthographic {height_mm} mm") },
        "mode": s.mode.to_string(), "step_voxels": s.step_voxels, "shading": format!("{:?}", s.shading),
        "clipping": s.clipping.to_string(), "cache": format!("{:?}", s.cache), "sampling": s.sampling.to_string(),
        "tf": s.tf,
    })
}

/// `echo3d render`.
pub fn render_file(volume: &Path, out: &Path, view: &ViewArgs, repeat: usize, json: bool) -> anyhow::Result<()> {
    check_png_output(out)?;
    formats::check_not_input(out, &view.inputs(&[volume]))?;
    let vol = LoadedVolume::read(volume)?;
    let v = vol.view();
    let mut settings = view.settings_within_budget(&v.grid, false)?;
    if view.tf_is_auto() {
        settings.tf = TransferFunction::auto_for(&v.data);
    }
    let geometry = view.geometry()?;
    render::budget::check_geometry_budget(&settings, &geometry)?;
    let mut times = Vec::new();
    let mut img = Vec::new();
    for _ in 0..repeat.max(1) {
        let t0 = Instant::now();
        img = if geometry.is_empty() {
            render_direct(&settings, &v)
        } else {
            // Objects need the incremental renderer's ray cache and span cells.
            let mut r = IncrementalRenderer::new(settings.clone(), &v);
            r.keep_geometry(geometry.clone());
            r.full(&v);
            r.image().to_vec()
        };
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    write_png(out, settings.camera.width, settings.camera.height, &img)?;
    let min = times.iter().copied().fold(f64::INFINITY, f64::min);
    let q = Quantiles::of(&times);
    if json {
        println!(
            "{}",
            serde_json::json!({"command": "render", "volume": volume.display().to_string(), "dims": v.grid.dims,
                "settings": settings_json(&settings), "repeat": times.len(),
                "ms": {"min": min, "median": q.p50, "max": q.max}})
        );
    } else {
        println!("{}: {:.1} ms (min of {})", out.display(), min, times.len());
    }
    Ok(())
}

/// `echo3d slice`: a plane through a volume, to PNG or MetaImage.
pub fn slice(a: &SliceArgs) -> anyhow::Result<()> {
    use render::reslice::{Orientation, Plane, Slab};
    formats::check_output(&a.out)?;
    formats::check_not_input(&a.out, &[&a.volume])?;
    let vol = LoadedVolume::read(&a.volume)?;
    let v = vol.view();
    let plane = match a.plane.parse::<Orientation>() {
        Ok(o) => Plane::of_grid_at(&v.grid, o, a.at),
        Err(_) => {
            let size = a.size.split_once(',').and_then(|(w, h)| Some((w.trim().parse().ok()?, h.trim().parse().ok()?)));
            let (w, h) = size.ok_or_else(|| anyhow::anyhow!("--size `{}`: expected W,H", a.size))?;
            Plane::parse(&a.plane, w, h, a.spacing).map_err(|e| anyhow::anyhow!("--plane {e}"))?
        }
    };
    plane.validate().map_err(|e| anyhow::anyhow!("--plane / --at: {e}"))?;
    let slab = match a.slab {
        Some(t) if !(t.is_finite() && t >= 0.0) => bail!("--slab must be a finite thickness >= 0 mm, got {t}"),
        t => t.map(|thickness_mm| Slab { thickness_mm, mode: a.slab_mode }),
    };
    let t0 = Instant::now();
    let s = render::reslice::reslice(&v, None, &plane, a.interp, slab);
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    if s.reached_count() == 0 {
        eprintln!("{}: the plane misses the volume (every pixel unreached)", a.out.display());
    }
    let thickness = a.slab.filter(|t| *t > 0.0).unwrap_or(v.grid.min_spacing_mm());
    let (window, level) =
        engine::volume_io::write_slice(&a.out, &s, &plane, vol.element(), thickness, (a.window, a.level))?;
    if a.json {
        println!(
            "{}",
            serde_json::json!({"command": "slice", "size": [s.width, s.height], "reached": s.reached_count(),
                "ms": ms, "window": window, "level": level, "origin_mm": plane.point(0, 0).to_array(),
                "u": plane.u.to_array(), "v": plane.v.to_array(), "spacing_mm": plane.spacing_mm})
        );
    }
    Ok(())
}

/// Where a replay's images go: every N-th update's, and always the last.
pub struct ImageOutput<'a> {
    /// The folder (made when missing).
    pub dir: &'a Path,
    /// Every N-th update.
    pub every: usize,
    /// The last frame number written.
    written: Option<u64>,
}

impl<'a> ImageOutput<'a> {
    /// Images into `dir` (made now), every `every`-th update.
    pub fn new(dir: &'a Path, every: usize) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        Ok(ImageOutput { dir, every: every.max(1), written: None })
    }

    fn write(&mut self, core: &engine::Incremental, number: u64) -> anyhow::Result<()> {
        let c = core.renderer().settings().camera;
        write_png(&self.dir.join(format!("frame_{number:04}.png")), c.width, c.height, core.renderer().image())?;
        self.written = Some(number);
        Ok(())
    }

    /// After update `u` (numbered `number`): its image when it is an N-th one.
    fn after(&mut self, u: &Update<'_>, number: u64) -> anyhow::Result<()> {
        if u.count.is_multiple_of(self.every) {
            self.write(u.core, number)?;
        }
        Ok(())
    }

    /// At the end: the last image, unless it was just written.
    fn last(&mut self, core: &engine::Incremental, number: Option<u64>) -> anyhow::Result<()> {
        match number {
            Some(n) if self.written != Some(n) => self.write(core, n),
            _ => Ok(()),
        }
    }
}

/// The per-update JSON line of a replay.
fn update_json(u: &Update<'_>) -> serde_json::Value {
    let (t, st) = (&u.timings, &u.timings.stages);
    serde_json::json!({"recon_ms": t.recon_ms, "shade_ms": st.shade_ms, "clip_ms": st.clip_ms,
        "sample_ms": st.sample_ms, "composite_ms": st.composite_ms, "total_ms": t.total_ms,
        "rays": st.rays, "recomposited": st.recomposited, "samples": st.samples})
}

/// `echo3d replay`: a session (`.mcap`) or a PLUS sequence (with `--config`).
pub fn replay(a: &ReplayArgs) -> anyhow::Result<()> {
    if let Some(v) = &a.out_volume {
        formats::check_output(v)?;
        formats::check_not_input(
            v,
            &a.view.inputs(&[a.seq.as_path()].into_iter().chain(a.config.as_deref()).collect::<Vec<_>>()),
        )?;
    }
    let images = a.out_dir.as_deref().map(|d| ImageOutput::new(d, a.every as usize)).transpose()?;
    if engine::sources::is_session(&a.seq) {
        if a.config.is_some() || a.method.is_some() {
            bail!("replay of a session uses its recorded calibration and method: drop --config/--method");
        }
        return replay_session(a, images);
    }
    if a.own_view || a.speed != 0.0 || a.from_frame.is_some() || a.from_secs.is_some() {
        bail!("--own-view, --speed, --from-frame and --from-secs are for sessions (.mcap)");
    }
    let config = a.config.as_deref().ok_or_else(|| {
        anyhow::anyhow!("replay of {} needs --config CFG.xml (the PLUS calibration)", a.seq.display())
    })?;
    replay_sequence(a, config, images)
}

/// `echo3d replay SEQ --config CFG`: the engine's sequence replay, printed.
fn replay_sequence(a: &ReplayArgs, config: &Path, mut images: Option<ImageOutput<'_>>) -> anyhow::Result<()> {
    let view = a.view.spec()?;
    let r = SequenceReplay {
        seq: &a.seq,
        config,
        method: a.method,
        view: &view,
        tf_auto: a.view.tf_is_auto(),
        geometry: a.view.geometry()?,
    };
    let (report, core) = engine::replay::replay_sequence(&r, |u| -> anyhow::Result<()> {
        let number = u.slices.first().copied().unwrap_or(0);
        if a.json {
            let mut line = update_json(u);
            line["slice"] = number.into();
            println!("{line}");
        }
        images.as_mut().map_or(Ok(()), |i| i.after(u, number))
    })?;
    if let Some(i) = images.as_mut() {
        i.last(&core, report.last_posed)?;
    }
    if let Some(v) = &a.out_volume {
        // The rendered (live) buffer, before any hole filling, so `render` reproduces it.
        write_volume(v, core.recon())?;
    }
    let q = report.latency_ms;
    if a.json {
        println!(
            "{}",
            serde_json::json!({
                "summary": true, "frames": report.frames, "accepted": report.inserted, "inserted": report.inserted,
                "gated": 0, "rejected": report.rejected, "merged": 0, "full_render_ms": report.full_render_ms,
                "cache_mb": core.renderer().cache_bytes() as f64 / 1048576.0, "latency_ms": q,
                "settings": settings_json(core.renderer().settings()),
            })
        );
    } else {
        println!("replayed {} frames, latency p50 {:.2} ms, p99 {:.2} ms", report.inserted, q.p50, q.p99);
    }
    Ok(())
}

/// `echo3d replay SESSION.mcap`: the engine's session replay (the live run's merge
/// boundaries, its settings changes where they took effect), printed.
fn replay_session(a: &ReplayArgs, mut images: Option<ImageOutput<'_>>) -> anyhow::Result<()> {
    let s = engine::session::open_session(&a.seq)?;
    warn_recovered(&a.seq, &s);
    let geometry = a.view.geometry()?;
    let r = SessionReplay {
        render: a.own_view.then(|| a.view.settings_within_budget(&s.header.settings.grid, true)).transpose()?,
        geometry: (!geometry.is_empty()).then_some(geometry),
        // 0 on the command line: as fast as possible.
        speed: (a.speed != 0.0).then_some(a.speed),
        from_frame: a.from_frame,
        from_secs: a.from_secs,
    };
    let (report, core) = engine::replay::replay_session(&s, &r, |u| -> anyhow::Result<()> {
        if a.json {
            let mut line = update_json(u);
            line["slices"] = serde_json::json!(u.slices);
            println!("{line}");
        }
        images.as_mut().map_or(Ok(()), |i| i.after(u, u.slices.last().copied().unwrap_or(0)))
    })?;
    let r = &report;
    if r.missing > 0 {
        eprintln!("{}: {} frames the live run inserted are not in the recording", a.seq.display(), r.missing);
    }
    if let Some(i) = images.as_mut() {
        i.last(&core, r.last_number)?;
    }
    if let Some(v) = &a.out_volume {
        write_volume(v, core.recon())?;
    }
    if a.json {
        println!(
            "{}",
            serde_json::json!({"summary": true, "session": a.seq.display().to_string(), "frames": r.frames,
                "inserted": r.frames - r.rejected, "accepted": r.frames, "rejected": r.rejected, "gated": 0,
                "updates": r.updates, "merged": r.frames.saturating_sub(r.updates), "missing": r.missing,
                "recovered": s.session.recovery.is_partial(), "full_render_ms": r.full_render_ms,
                "elapsed_s": r.elapsed_secs, "latency_ms": r.latency_ms})
        );
    } else {
        let (n, u, rej, p50) = (r.frames, r.updates, r.rejected, r.latency_ms.p50);
        println!("replayed {n} frames of {} in {u} updates ({rej} refused), update p50 {p50:.2} ms", a.seq.display());
    }
    Ok(())
}

/// Says on stderr what a recovered (damaged) session lost.
pub fn warn_recovered(path: &Path, s: &LoadedSession) {
    let r = &s.session.recovery;
    if r.is_partial() {
        eprintln!("{}: recovered {}", path.display(), r.describe(s.session.frames.len(), s.session.duration_secs()));
    }
}
