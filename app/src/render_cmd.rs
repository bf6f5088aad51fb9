//! `render` and `replay`: a volume (or a PLUS sequence, reconstructed incrementally) to
//! PNG images through the incremental renderer, with per-stage timings in JSON.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use engine::Incremental;
use formats::{ElementType, PlusConfig, RawImage};
use geom::{Grid, Vec3};
use recon::{MethodKind, Reconstructor};
use render::geometry::{Geometry, Object};
use render::{
    render_direct, CacheKind, Camera, Clipping, CompositeMode, IncrementalRenderer, Projection, RenderSettings, Rgba,
    Sampling, Scalars, Shading, TransferFunction, VolumeView,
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
    /// The defaults, as if no flag were given.
    pub fn parse_defaults() -> Self {
        #[derive(clap::Parser)]
        struct Only {
            #[command(flatten)]
            view: ViewArgs,
        }
        <Only as clap::Parser>::parse_from(["echo3d"]).view
    }

    /// The objects drawn with the volume: highlights, then cutaways, then the polygons
    /// file's polygons (a later object wins where polyhedra overlap).
    pub fn geometry(&self) -> anyhow::Result<Geometry> {
        let mut objects: Vec<Object> = self.highlight.iter().chain(&self.cutaway).cloned().collect();
        if let Some(p) = &self.polygons {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading --polygons {}", p.display()))?;
            objects.extend(Geometry::parse_polygons(&text, &p.display().to_string())?);
        }
        Ok(Geometry { objects })
    }

    /// True for `--tf auto` (the caller fits the function to its data).
    pub fn tf_is_auto(&self) -> bool {
        self.tf.as_deref() == Some(Path::new("auto"))
    }

    /// [`settings`](Self::settings), checked against the memory budget for the
    /// incremental renderer (`cached`, with its ray cache) or the direct full render.
    pub fn settings_within_budget(&self, grid: &Grid, cached: bool) -> anyhow::Result<RenderSettings> {
        let s = self.settings(grid)?;
        render::budget::check_budget(&s, grid, cached)?;
        Ok(s)
    }

    /// The render settings for a volume on `grid` (the default camera frames it).
    pub fn settings(&self, grid: &Grid) -> anyhow::Result<RenderSettings> {
        if self.width == 0 || self.height == 0 || self.width > 8192 || self.height > 8192 {
            bail!("--width/--height must be 1..8192, got {}x{}", self.width, self.height);
        }
        if !(self.step.is_finite() && self.step > 0.0) {
            bail!("--step must be positive, got {}", self.step);
        }
        if !(self.fov > 0.0 && self.fov < 180.0) {
            bail!("--fov must be in (0, 180) degrees, got {}", self.fov);
        }
        let cache = CacheKind::from_arity(self.arity).map_err(|e| anyhow::anyhow!("--{e}"))?;
        let mut camera = Camera::framing(&grid.bounds(), self.width, self.height);
        if let Some(t) = self.target {
            let offset = camera.eye - camera.target;
            camera.target = t;
            camera.eye = t + offset;
        }
        if let Some(e) = self.eye {
            camera.eye = e;
        }
        if let Some(u) = self.up {
            camera.up = u;
        }
        let forward = camera.target - camera.eye;
        if forward.length() < 1e-9 {
            bail!("--eye and --target coincide");
        }
        if !camera.up.is_finite() || camera.up.length() < 1e-9 {
            bail!("--up must be a non-zero vector, got {:?}", camera.up.to_array());
        }
        if forward.normalized().cross(camera.up.normalized()).length() < 1e-6 {
            bail!(
                "--up {:?} is parallel to the view direction (eye to target): the picture's rotation is undefined",
                camera.up.to_array()
            );
        }
        camera.projection = match self.ortho_height {
            Some(h) if h > 0.0 => Projection::Orthographic { height_mm: h },
            Some(h) => bail!("--ortho-height must be positive, got {h}"),
            None => Projection::Perspective { fov_deg: self.fov },
        };
        let tf = match &self.tf {
            Some(_) if self.tf_is_auto() => TransferFunction::default(),
            Some(p) => {
                let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
                TransferFunction::from_json(&text, &p.display().to_string())?
            }
            None => TransferFunction::default(),
        };
        Ok(RenderSettings {
            camera,
            tf,
            shading: self.shading,
            mode: self.mode,
            step_voxels: self.step,
            clipping: self.clipping,
            cache,
            sampling: self.sampling,
        })
    }
}

/// Writes a reconstruction's voxels (as rendered: no hole filling) with its grid as
/// `.mha` / `.nrrd`.
pub fn write_volume(path: &Path, recon: &Reconstructor<u8>) -> anyhow::Result<()> {
    let g = recon.grid();
    let image = RawImage::from_u8_volume(
        g.dims,
        g.spacing_mm.to_array(),
        g.origin_mm.to_array(),
        recon.buffer().values.clone(),
    );
    formats::write_image(path, &image)?;
    Ok(())
}

/// Writes an image (row 0 at the top, black background) as PNG.
pub fn write_png(path: &Path, width: usize, height: usize, pixels: &[Rgba]) -> anyhow::Result<()> {
    check_png_output(path)?;
    let rgb: Vec<u8> = pixels.iter().flat_map(|p| render::composite::to_rgba8(*p)[..3].to_vec()).collect();
    let mut png = Vec::new();
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new(&mut png),
        &rgb,
        width as u32,
        height as u32,
        image::ExtendedColorType::Rgb8,
    )
    .with_context(|| format!("encoding {}", path.display()))?;
    Ok(formats::write_file_safely(path, &png)?)
}

/// Checks, before any work, that `path` can take a PNG: a `.png` name, a writable place.
pub fn check_png_output(path: &Path) -> anyhow::Result<()> {
    if !path.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")) {
        bail!("{}: the image is written as PNG; give a name ending in .png", path.display());
    }
    Ok(formats::check_output(path)?)
}

/// A volume file's samples as the renderer needs them.
pub struct LoadedVolume {
    image: RawImage,
    grid: Grid,
    floats: Vec<f32>,
}

impl LoadedVolume {
    /// Reads `.mha`/`.mhd`/`.nrrd`; u8 stays u8, other types become f32.
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let image = formats::read_image(path)?;
        if image.dims.len() != 3 {
            bail!("{}: a volume needs 3 dimensions, found {}", path.display(), image.dims.len());
        }
        if image.channels != 1 {
            bail!("{}: {} channels per voxel; rendering needs 1", path.display(), image.channels);
        }
        let identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        if image.direction.iter().zip(identity).any(|(a, b)| (a - b).abs() > 1e-6) {
            tracing::warn!("{}: TransformMatrix is not identity; rendering in the volume's axes", path.display());
        }
        let (o, s) = (&image.origin_mm, &image.spacing_mm);
        let grid = Grid::new(
            Vec3::new(o[0], o[1], o[2]),
            Vec3::new(s[0], s[1], s[2]),
            [image.dims[0], image.dims[1], image.dims[2]],
        )
        .with_context(|| format!("{}: its geometry", path.display()))?;
        let floats = if image.element == ElementType::U8 { Vec::new() } else { image.samples_f32() };
        Ok(LoadedVolume { image, grid, floats })
    }

    /// The renderer's view.
    pub fn view(&self) -> VolumeView<'_> {
        let im = &self.image;
        VolumeView {
            grid: self.grid,
            data: if im.element == ElementType::U8 { Scalars::U8(&im.data) } else { Scalars::F32(&self.floats) },
        }
    }
}

/// The `q` quantile (0..1) of sorted values, nearest rank; 0 when empty.
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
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
    formats::check_not_input(out, &[volume])?;
    let vol = LoadedVolume::read(volume)?;
    let v = vol.view();
    let mut settings = view.settings_within_budget(&v.grid, false)?;
    if view.tf_is_auto() {
        settings.tf = TransferFunction::auto_for(&v.data);
    }
    let geometry = view.geometry()?;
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
    times.sort_by(f64::total_cmp);
    if json {
        println!(
            "{}",
            serde_json::json!({"command": "render", "volume": volume.display().to_string(), "dims": v.grid.dims,
                "settings": settings_json(&settings), "repeat": times.len(),
                "ms": {"min": times[0], "median": percentile(&times, 0.5), "max": times[times.len() - 1]}})
        );
    } else {
        println!("{}: {:.1} ms (min of {})", out.display(), times[0], times.len());
    }
    Ok(())
}

/// Options of `echo3d replay`.
pub struct ReplayOptions<'a> {
    /// The sequence.
    pub seq: &'a Path,
    /// The PLUS config.
    pub config: &'a Path,
    /// Reconstruction method override.
    pub method: Option<MethodKind>,
    /// Where images go.
    pub out_dir: Option<&'a Path>,
    /// Write every N-th image (the last one is always written).
    pub every: usize,
    /// Where the final volume goes.
    pub out_volume: Option<&'a Path>,
    /// Camera and renderer.
    pub view: &'a ViewArgs,
    /// JSON lines.
    pub json: bool,
}

/// `echo3d replay`: the incremental pipeline over a PLUS sequence, one slice at a time.
pub fn replay(o: &ReplayOptions<'_>) -> anyhow::Result<()> {
    let config = PlusConfig::read(o.config)?;
    let seq = formats::read_sequence(o.seq)?;
    if seq.element != ElementType::U8 || seq.channels != 1 {
        bail!("{}: replay renders 8-bit single-channel frames", o.seq.display());
    }
    let mut skips = plus::SkipCounts::default();
    let mut warnings = config.warnings.clone();
    let poses = plus::frame_poses(&config, &seq, &mut skips, &mut warnings);
    for w in &warnings {
        tracing::warn!("{w}");
    }
    let grid = plus::output_grid(&config, seq.width, seq.height, &poses)?;
    let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let mut settings = o.view.settings_within_budget(&grid, true)?;
    if o.view.tf_is_auto() {
        // The volume is made of the frames' values: fit to them.
        settings.tf = TransferFunction::auto_for(&Scalars::U8(&seq.pixels));
    }
    let mut core =
        Incremental::new(Reconstructor::new(grid, plus::recon_params(&config, o.method, threads))?, settings);
    core.keep_geometry(o.view.geometry()?);
    let t0 = Instant::now();
    core.full();
    let full_ms = t0.elapsed().as_secs_f64() * 1e3;
    let (width, height) = (core.renderer().settings().camera.width, core.renderer().settings().camera.height);
    if let Some(d) = o.out_dir {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    let skip = config.volume_reconstruction.skip_interval.max(1);
    let (mut latencies, mut inserted, mut rejected) = (Vec::new(), 0usize, skips.clone());
    let mut written = None;
    for frame in plus::posed_frames(&seq, &seq.pixels, &poses, skip) {
        let t = match core.insert(&frame) {
            Ok(t) => t,
            Err(e) => {
                tracing::warn!("{}: {e}", o.seq.display());
                rejected.bad_pose += 1;
                continue;
            }
        };
        inserted += 1;
        latencies.push(t.total_ms);
        if o.json {
            let st = t.stages;
            println!(
                "{}",
                serde_json::json!({"slice": frame.number, "recon_ms": t.recon_ms, "shade_ms": st.shade_ms, "clip_ms": st.clip_ms,
                    "sample_ms": st.sample_ms, "composite_ms": st.composite_ms, "total_ms": t.total_ms,
                    "rays": st.rays, "recomposited": st.recomposited, "samples": st.samples})
            );
        }
        if let Some(d) = o.out_dir {
            if inserted % o.every.max(1) == 0 {
                write_png(&d.join(format!("frame_{:04}.png", frame.number)), width, height, core.renderer().image())?;
                written = Some(frame.number);
            }
        }
    }
    if let Some(d) = o.out_dir {
        if let Some(last) = poses.iter().rev().find(|p| p.reference_from_image.is_some()) {
            if written != Some(last.number) {
                write_png(&d.join(format!("frame_{:04}.png", last.number)), width, height, core.renderer().image())?;
            }
        }
    }
    if let Some(v) = o.out_volume {
        // The rendered (live) buffer, before any hole filling, so `render` reproduces it.
        write_volume(v, core.recon())?;
    }
    latencies.sort_by(f64::total_cmp);
    let summary = serde_json::json!({
        "summary": true, "frames": seq.frames.len(), "accepted": inserted, "inserted": inserted,
        "gated": 0, "rejected": rejected.total(),
        "merged": 0, "full_render_ms": full_ms, "cache_mb": core.renderer().cache_bytes() as f64 / 1048576.0,
        "latency_ms": {"p50": percentile(&latencies, 0.5), "p99": percentile(&latencies, 0.99), "max": latencies.last().copied().unwrap_or(0.0)},
        "settings": settings_json(core.renderer().settings()),
    });
    if o.json {
        println!("{summary}");
    } else {
        println!(
            "replayed {inserted} frames, latency p50 {:.2} ms, p99 {:.2} ms",
            percentile(&latencies, 0.5),
            percentile(&latencies, 0.99)
        );
    }
    Ok(())
}
