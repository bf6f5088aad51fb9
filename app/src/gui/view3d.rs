//! The 3-D view and the live B-mode frame: orbit / zoom / pan of the camera (pure functions
//! of the camera, so they are tested without a window), the rendered image with the
//! undersampling overlay and the probe's current slice drawn over it, and the progress
//! shown while a view change is being fully rendered.

use std::sync::Arc;

use acquire::Frame;
use eframe::egui;
use engine::{Output, Overlay};
use geom::{Mat4, Vec3};
use recon::Grid;
use render::{Camera, Projection};

/// Degrees of orbit per dragged point.
pub const ORBIT_DEG_PER_POINT: f64 = 0.4;

/// The camera orbited about its target: `yaw_deg` about the up vector, `pitch_deg` about
/// the view's right axis (refused when it would look straight along the up vector).
pub fn orbit(cam: &Camera, yaw_deg: f64, pitch_deg: f64) -> Camera {
    let up = cam.up.normalized();
    let offset = cam.eye - cam.target;
    let yawed = Mat4::rotation(up, -yaw_deg.to_radians()).transform_vector(offset);
    let mut c = *cam;
    c.eye = cam.target + yawed;
    let (_, right, _) = c.basis();
    let pitched = Mat4::rotation(right, pitch_deg.to_radians()).transform_vector(yawed);
    // Keep at least 3 degrees away from the poles.
    let cos_up = pitched.normalized().dot(up).abs();
    if cos_up < 3f64.to_radians().cos() {
        c.eye = cam.target + pitched;
    }
    c
}

/// The camera moved towards its target by `factor` (< 1 zooms in): the eye distance for
/// perspective, the view height for orthographic. Never closer than 1 mm.
pub fn zoom(cam: &Camera, factor: f64) -> Camera {
    let mut c = *cam;
    let f = if factor.is_finite() && factor > 0.0 { factor } else { 1.0 };
    match &mut c.projection {
        Projection::Perspective { .. } => {
            let offset = cam.eye - cam.target;
            let d = (offset.length() * f).max(1.0);
            c.eye = cam.target + offset.normalized() * d;
        }
        Projection::Orthographic { height_mm } => *height_mm = (*height_mm * f).max(1.0),
    }
    c
}

/// Millimetres per image pixel at the target's depth.
pub fn mm_per_pixel(cam: &Camera) -> f64 {
    let h = cam.height.max(1) as f64;
    match cam.projection {
        Projection::Perspective { fov_deg } => {
            2.0 * (cam.eye - cam.target).length() * (fov_deg.to_radians() * 0.5).tan() / h
        }
        Projection::Orthographic { height_mm } => height_mm / h,
    }
}

/// The camera panned so the scene follows the pointer by (`dx_px`, `dy_px`) image pixels
/// (x right, y down) at the target's depth.
pub fn pan(cam: &Camera, dx_px: f64, dy_px: f64) -> Camera {
    let (_, right, up) = cam.basis();
    let s = mm_per_pixel(cam);
    let shift = right * (-dx_px * s) + up * (dy_px * s);
    let mut c = *cam;
    c.eye = cam.eye + shift;
    c.target = cam.target + shift;
    c
}

/// The default view of `g` at the camera's image size and projection kind.
pub fn home(cam: &Camera, g: &Grid) -> Camera {
    let mut c = Camera::framing(&g.bounds(), cam.width, cam.height);
    if let Projection::Orthographic { .. } = cam.projection {
        c.projection =
            Projection::Orthographic { height_mm: 2.0 * (c.eye - c.target).length() * 15f64.to_radians().tan() };
    }
    c
}

/// Where `cam` shows `p` on its image drawn in `rect` (`None` behind the camera).
pub fn project_to(cam: &Camera, rect: egui::Rect, p: Vec3) -> Option<egui::Pos2> {
    cam.project(p).map(|(x, y)| {
        rect.min + egui::vec2(x as f32 / cam.width as f32 * rect.width(), y as f32 / cam.height as f32 * rect.height())
    })
}

/// Textures of the 3-D view and the B-mode frame, refreshed only when their data change.
#[derive(Default)]
pub struct ViewTextures {
    /// The rendered image.
    pub volume: Option<egui::TextureHandle>,
    overlay: Option<(Arc<Overlay>, egui::TextureHandle)>,
    frame: Option<(Arc<Frame>, egui::TextureHandle)>,
    /// Rendered-image pixels uploaded so far (only the changed ones once the texture is up).
    pub uploaded_px: u64,
}

/// What the user did in the 3-D view this frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ViewInput {
    /// Orbit by (yaw, pitch), degrees.
    pub orbit_deg: (f64, f64),
    /// Pan by image pixels.
    pub pan_px: (f64, f64),
    /// Zoom factor (1 = none).
    pub zoom: f64,
    /// Back to the default view.
    pub home: bool,
    /// A drag ended (send the final view now).
    pub released: bool,
    /// Where the image is drawn (for tools drawn over it).
    pub image_rect: Option<egui::Rect>,
    /// A click (no drag) on the image at this pixel of the camera's image: pick there.
    pub clicked_px: Option<(usize, usize)>,
}

impl ViewTextures {
    /// Takes a new rendered image.
    pub fn set_volume(&mut self, ctx: &egui::Context, out: &Output) {
        // Only the pixels that changed when the texture has the image's size.
        if let (Some(t), Some([x0, y0, x1, y1])) = (&mut self.volume, out.changed) {
            if t.size() == [out.width, out.height] && x1 <= out.width && y1 <= out.height {
                if x0 < x1 && y0 < y1 {
                    let mut part = Vec::with_capacity((x1 - x0) * (y1 - y0) * 4);
                    for row in out.image.chunks_exact(out.width * 4).skip(y0).take(y1 - y0) {
                        part.extend_from_slice(&row[x0 * 4..x1 * 4]);
                    }
                    let image = egui::ColorImage::from_rgba_unmultiplied([x1 - x0, y1 - y0], &part);
                    t.set_partial([x0, y0], image, egui::TextureOptions::LINEAR);
                    self.uploaded_px += ((x1 - x0) * (y1 - y0)) as u64;
                }
                return;
            }
        }
        self.uploaded_px += (out.width * out.height) as u64;
        let image = egui::ColorImage::from_rgba_unmultiplied([out.width, out.height], &out.image);
        match &mut self.volume {
            Some(t) => t.set(image, egui::TextureOptions::LINEAR),
            None => self.volume = Some(ctx.load_texture("volume", image, egui::TextureOptions::LINEAR)),
        }
    }

    fn overlay_texture(&mut self, ctx: &egui::Context, ov: &Arc<Overlay>) -> egui::TextureId {
        if let Some((cur, t)) = &self.overlay {
            if Arc::ptr_eq(cur, ov) {
                return t.id();
            }
        }
        let pixels: Vec<egui::Color32> = ov
            .fraction
            .iter()
            .map(|&f| egui::Color32::from_rgba_unmultiplied(255, 40, 200, (f as u32 * 150 / 255) as u8))
            .collect();
        let image = egui::ColorImage::new([ov.width, ov.height], pixels);
        let t = ctx.load_texture("undersampling", image, egui::TextureOptions::NEAREST);
        let id = t.id();
        self.overlay = Some((ov.clone(), t));
        id
    }

    fn frame_texture(&mut self, ctx: &egui::Context, f: &Arc<Frame>) -> egui::TextureId {
        if let Some((cur, t)) = &self.frame {
            if Arc::ptr_eq(cur, f) {
                return t.id();
            }
        }
        let image = egui::ColorImage::from_gray([f.width, f.height], &f.pixels);
        match &mut self.frame {
            Some((cur, t)) => {
                t.set(image, egui::TextureOptions::LINEAR);
                *cur = f.clone();
                t.id()
            }
            None => {
                let t = ctx.load_texture("bmode", image, egui::TextureOptions::LINEAR);
                let id = t.id();
                self.frame = Some((f.clone(), t));
                id
            }
        }
    }
}

/// Options of the 3-D view.
#[derive(Clone, Copy, Debug)]
pub struct ViewOptions {
    /// Draw the undersampling overlay (when the worker has one).
    pub overlay: bool,
    /// Draw the probe's current slice.
    pub slice: bool,
    /// A full render for new settings is under way (or has been asked for).
    pub rendering: bool,
    /// How far the worker's full render is (0..1), `None` while it shades.
    pub progress: Option<f64>,
}

/// The 3-D view: the image scaled to fit, the overlay and the slice outline over it, a
/// spinner while a full render runs; returns the mouse input.
pub fn volume_view(ui: &mut egui::Ui, tex: &mut ViewTextures, out: &Output, opts: ViewOptions) -> ViewInput {
    let mut input = ViewInput { zoom: 1.0, ..Default::default() };
    let Some(t) = &tex.volume else {
        ui.centered_and_justified(|ui| ui.label("starting the engine..."));
        return input;
    };
    let avail = ui.available_rect_before_wrap();
    let [w, h] = t.size().map(|v| v as f32);
    let scale = (avail.width() / w).min(avail.height() / h).max(0.05);
    let rect = egui::Rect::from_center_size(avail.center(), egui::vec2(w * scale, h * scale));
    input.image_rect = Some(rect);
    let id = t.id();
    let response = ui.allocate_rect(avail, egui::Sense::click_and_drag());
    let painter = ui.painter_at(avail);
    // The mouse hint, where the view is wide enough for it.
    let hint = painter.layout_no_wrap(
        "click: pick · drag: orbit · right/shift-drag: pan · wheel: zoom · double-click: home".into(),
        egui::FontId::proportional(11.0),
        egui::Color32::from_gray(110),
    );
    if hint.size().x + 8.0 <= avail.width() {
        let at = avail.center_bottom() + egui::vec2(-0.5 * hint.size().x, -4.0 - hint.size().y);
        painter.galley(at, hint, egui::Color32::from_gray(110));
    }
    let uv = egui::Rect::from_min_max(egui::pos2(0.0, 0.0), egui::pos2(1.0, 1.0));
    painter.image(id, rect, uv, egui::Color32::WHITE);
    if opts.overlay {
        if let Some(ov) = &out.overlay {
            let oid = tex.overlay_texture(ui.ctx(), ov);
            // The overlay covers ceil(w / 2) x ceil(h / 2) samples of 2 x 2 pixels of the
            // camera's image (a half-resolution preview texture spans the same rect).
            let (cw, ch) = out.settings.as_ref().map_or((w, h), |s| (s.camera.width as f32, s.camera.height as f32));
            let (ow, oh) = (ov.width as f32 * 2.0 / cw, ov.height as f32 * 2.0 / ch);
            let r = egui::Rect::from_min_size(rect.min, egui::vec2(rect.width() * ow, rect.height() * oh));
            painter.image(oid, r, uv, egui::Color32::WHITE);
        }
    }
    if opts.slice {
        if let (Some(corners), Some(s)) = (out.frame.as_ref().and_then(|f| f.corners_mm()), &out.settings) {
            let cam = &s.camera;
            let pts: Option<Vec<egui::Pos2>> = corners.iter().map(|p| project_to(cam, rect, *p)).collect();
            if let Some(pts) = pts {
                let stroke = egui::Stroke::new(1.5, egui::Color32::from_rgb(255, 210, 0));
                // The first edge (row 0) is where the transducer touches the skin.
                painter.line_segment([pts[0], pts[1]], egui::Stroke::new(3.0, egui::Color32::from_rgb(255, 210, 0)));
                painter.add(egui::Shape::closed_line(pts, stroke));
            }
        }
    }
    if out.preview && !opts.rendering {
        let text = format!("preview ({:.0} ms) · refining", out.metrics.preview_ms);
        let pos = rect.left_top() + egui::vec2(8.0, 8.0);
        painter.text(pos, egui::Align2::LEFT_TOP, text, egui::FontId::proportional(13.0), egui::Color32::LIGHT_GRAY);
    }
    if opts.rendering {
        let last = out.metrics.full_render_ms;
        let stage = match opts.progress {
            Some(f) => format!("rays {:.0} %", 100.0 * f),
            None => "shading".to_string(),
        };
        let text = format!("full render: {stage} (last took {last:.0} ms)");
        let pos = rect.left_top() + egui::vec2(8.0, 8.0);
        painter.text(pos, egui::Align2::LEFT_TOP, text, egui::FontId::proportional(13.0), egui::Color32::LIGHT_GRAY);
        let bar = egui::Rect::from_min_size(pos + egui::vec2(0.0, 20.0), egui::vec2(160.0, 10.0));
        let fraction = opts.progress.unwrap_or(0.0) as f32;
        ui.put(bar, egui::ProgressBar::new(fraction).desired_height(8.0).animate(true));
    }
    if out.paused {
        painter.text(
            rect.right_top() + egui::vec2(-8.0, 8.0),
            egui::Align2::RIGHT_TOP,
            "PAUSED",
            egui::FontId::proportional(16.0),
            egui::Color32::from_rgb(255, 170, 60),
        );
    }
    // Mouse: points to image pixels for pan.
    let px_per_point = w / rect.width().max(1.0);
    let shift = ui.input(|i| i.modifiers.shift);
    if response.dragged_by(egui::PointerButton::Primary) && !shift {
        let d = response.drag_delta();
        input.orbit_deg = (d.x as f64 * ORBIT_DEG_PER_POINT, d.y as f64 * ORBIT_DEG_PER_POINT);
    } else if response.dragged_by(egui::PointerButton::Secondary)
        || response.dragged_by(egui::PointerButton::Middle)
        || (response.dragged_by(egui::PointerButton::Primary) && shift)
    {
        let d = response.drag_delta() * px_per_point;
        input.pan_px = (d.x as f64, d.y as f64);
    }
    if response.hovered() {
        let scroll = ui.input(|i| i.smooth_scroll_delta.y);
        if scroll != 0.0 {
            input.zoom = (-(scroll as f64) * 0.002).exp();
        }
    }
    input.home = response.double_clicked();
    if let (true, Some(pos), Some(s)) = (response.clicked(), response.interact_pointer_pos(), &out.settings) {
        if rect.contains(pos) {
            let f = (pos - rect.min) / rect.size();
            let px = |f: f32, n: usize| ((f as f64 * n as f64) as usize).min(n.saturating_sub(1));
            input.clicked_px = Some((px(f.x, s.camera.width), px(f.y, s.camera.height)));
        }
    }
    input.released = response.drag_stopped();
    input
}

/// The live B-mode frame with its number and pose, scaled to `max_width`.
pub fn frame_view(ui: &mut egui::Ui, tex: &mut ViewTextures, out: &Output, max_width: f32) {
    let Some(f) = &out.frame else {
        ui.label("no frame inserted yet");
        return;
    };
    let id = tex.frame_texture(ui.ctx(), f);
    let (w, h) = (f.width as f32, f.height as f32);
    let scale = (max_width / w).min(220.0 / h);
    ui.image((id, egui::vec2(w * scale, h * scale)));
    let Some(m) = f.reference_from_image else { return };
    let p = m.transform_point(Vec3::new(0.0, 0.0, 0.0));
    let normal = m.transform_vector(Vec3::new(0.0, 0.0, 1.0)).normalized();
    ui.label(format!("frame {}  {}x{} px", f.number, f.width, f.height));
    ui.label(format!("origin ({:.1}, {:.1}, {:.1}) mm", p.x, p.y, p.z));
    ui.label(format!("normal ({:.2}, {:.2}, {:.2})", normal.x, normal.y, normal.z));
}
