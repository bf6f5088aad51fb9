//! The slice views beside the 3-D view, as 3D Slicer's Red / Green / Yellow views or an
//! ultrasound console's multiplanar mode show them: the layouts (3-D only, 2 x 2, 1 + 3),
//! the three planes of the grid's axes through a crosshair, kept live by the worker (they
//! follow every inserted frame), window/level, the crosshair linking them, and the pure
//! functions (layout rectangles, pixel <-> mm, scroll steps) tested without a window.
//!
//! In a slice view: a click moves the crosshair there (the other two planes follow), the
//! wheel steps the view's plane by one voxel, a right-button drag changes window
//! (horizontal) and level (vertical), a double-click maximises the view and back. Pixels no
//! frame reached are drawn dark violet, apart from value 0.

use std::sync::Arc;

use eframe::egui;
use engine::{Output, SliceViews};
use formats::markups::Ruler;
use geom::{Grid, Vec3};
use render::reslice::{Orientation, Plane, Slice};
use serde::{Deserialize, Serialize};

/// How the central area is divided.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
pub enum Layout {
    /// The 3-D view alone.
    #[default]
    #[serde(rename = "3d")]
    #[value(name = "3d")]
    ThreeD,
    /// 2 x 2: axial and 3-D above, sagittal and coronal below (Slicer's four-up).
    #[serde(rename = "quad")]
    #[value(name = "quad")]
    Quad,
    /// The 3-D view above, the three slices in a row below.
    #[serde(rename = "1+3")]
    #[value(name = "1+3")]
    OnePlusThree,
}

impl Layout {
    /// Every layout, as the View menu lists them.
    pub const ALL: [Layout; 3] = [Layout::ThreeD, Layout::Quad, Layout::OnePlusThree];

    /// The menu's name.
    pub fn label(self) -> &'static str {
        match self {
            Layout::ThreeD => "3-D only",
            Layout::Quad => "2 x 2 (3-D + three slices)",
            Layout::OnePlusThree => "1 + 3 (3-D above three slices)",
        }
    }
}

/// One view of a layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pane {
    /// The 3-D view.
    ThreeD,
    /// A slice view.
    Slice(Orientation),
}

/// The views of `layout` in `area` (with `maximized`, that one alone).
pub fn panes(layout: Layout, maximized: Option<Pane>, area: egui::Rect) -> Vec<(Pane, egui::Rect)> {
    use Orientation::*;
    let gap = 2.0;
    let cell = |x0: f32, y0: f32, x1: f32, y1: f32| {
        let p = |fx: f32, fy: f32| area.min + egui::vec2(area.width() * fx, area.height() * fy);
        egui::Rect::from_min_max(p(x0, y0), p(x1, y1)).shrink(gap * 0.5)
    };
    match (layout, maximized) {
        (Layout::ThreeD, _) => vec![(Pane::ThreeD, area)],
        (_, Some(p)) => vec![(p, area)],
        (Layout::Quad, None) => vec![
            (Pane::Slice(Axial), cell(0.0, 0.0, 0.5, 0.5)),
            (Pane::ThreeD, cell(0.5, 0.0, 1.0, 0.5)),
            (Pane::Slice(Sagittal), cell(0.0, 0.5, 0.5, 1.0)),
            (Pane::Slice(Coronal), cell(0.5, 0.5, 1.0, 1.0)),
        ],
        (Layout::OnePlusThree, None) => {
            let t = 1.0 / 3.0;
            vec![
                (Pane::ThreeD, cell(0.0, 0.0, 1.0, 0.62)),
                (Pane::Slice(Axial), cell(0.0, 0.62, t, 1.0)),
                (Pane::Slice(Sagittal), cell(t, 0.62, 2.0 * t, 1.0)),
                (Pane::Slice(Coronal), cell(2.0 * t, 0.62, 1.0, 1.0)),
            ]
        }
    }
}

/// The colour of a plane's view, label, crosshair line and 3-D outline (Slicer's: axial
/// red, coronal green, sagittal yellow).
pub fn colour(o: Orientation) -> egui::Color32 {
    match o {
        Orientation::Axial => egui::Color32::from_rgb(230, 80, 70),
        Orientation::Coronal => egui::Color32::from_rgb(100, 190, 90),
        Orientation::Sagittal => egui::Color32::from_rgb(235, 205, 70),
    }
}

/// The colour of pixels no frame reached.
pub const UNREACHED: egui::Color32 = egui::Color32::from_rgb(34, 18, 44);

/// The position of `o` in the views the worker publishes ([`SliceViews::orthogonal`]).
fn index(o: Orientation) -> usize {
    Orientation::ALL.iter().position(|&x| x == o).unwrap_or(0)
}

/// `p` with each coordinate moved to the nearest voxel centre of `grid` (inside it).
pub fn snap(grid: &Grid, p: Vec3) -> Vec3 {
    let c = [0, 1, 2].map(|a| {
        let (o, s, n) = (grid.origin_mm.get(a), grid.spacing_mm.get(a), grid.dims[a]);
        let k = ((p.get(a) - o) / s).round().clamp(0.0, (n - 1) as f64);
        if k.is_finite() {
            o + k * s
        } else {
            o
        }
    });
    Vec3::new(c[0], c[1], c[2])
}

/// The crosshair moved `steps` voxels along `o`'s fixed axis (kept inside the grid).
pub fn step(grid: &Grid, crosshair: Vec3, o: Orientation, steps: i32) -> Vec3 {
    let a = o.axes().0;
    let mut c = [crosshair.x, crosshair.y, crosshair.z];
    c[a] += steps as f64 * grid.spacing_mm.get(a);
    snap(grid, Vec3::new(c[0], c[1], c[2]))
}

/// The point of `plane` at pixel coordinates (`i`, `j`) (fractional; pixel centres at
/// whole numbers).
pub fn plane_point(plane: &Plane, i: f64, j: f64) -> Vec3 {
    let du = (i - 0.5 * (plane.width as f64 - 1.0)) * plane.spacing_mm[0];
    let dv = (j - 0.5 * (plane.height as f64 - 1.0)) * plane.spacing_mm[1];
    plane.centre_mm + plane.u * du + plane.v * dv
}

/// `p`'s pixel coordinates in `plane` (its projection onto the plane).
pub fn plane_pixel(plane: &Plane, p: Vec3) -> (f64, f64) {
    let d = p - plane.centre_mm;
    (
        d.dot(plane.u) / plane.spacing_mm[0] + 0.5 * (plane.width as f64 - 1.0),
        d.dot(plane.v) / plane.spacing_mm[1] + 0.5 * (plane.height as f64 - 1.0),
    )
}

/// Where a slice view in `rect` draws `plane`'s image: its physical size (square pixels in
/// mm) fitted into the view, centred.
pub fn image_rect(rect: egui::Rect, plane: &Plane) -> egui::Rect {
    let (pw, ph) = (plane.width as f64 * plane.spacing_mm[0], plane.height as f64 * plane.spacing_mm[1]);
    let scale = (rect.width() as f64 / pw).min(rect.height() as f64 / ph).max(1e-6) as f32;
    egui::Rect::from_center_size(rect.center(), egui::vec2(pw as f32 * scale, ph as f32 * scale))
}

/// The screen position of pixel coordinates (`i`, `j`) of `plane` drawn in `shown`.
pub fn pixel_on_screen(shown: egui::Rect, plane: &Plane, i: f64, j: f64) -> egui::Pos2 {
    shown.min
        + egui::vec2(
            ((i + 0.5) / plane.width as f64) as f32 * shown.width(),
            ((j + 0.5) / plane.height as f64) as f32 * shown.height(),
        )
}

/// The slice views' state: the crosshair, window/level, a maximised view, what the worker
/// was asked for, the textures, a pick under way.
pub struct SliceState {
    /// The point the three planes pass through (voxel centres), mm; `None` until a grid is
    /// known (then its centre).
    pub crosshair_mm: Option<Vec3>,
    /// Window (grey levels from black to white).
    pub window: f64,
    /// Level (the grey level at mid-grey).
    pub level: f64,
    /// The view shown alone, if any.
    pub maximized: Option<Pane>,
    sent: Option<SliceViews>,
    /// The three slice views' textures and the probe plane's.
    textures: [Option<SliceTexture>; 4],
    /// A pick sent to the worker, waiting for its answer.
    pub pick: Option<crossbeam_channel::Receiver<Option<render::Pick>>>,
    /// The views drawn last frame and where.
    pub panes: Vec<(Pane, egui::Rect)>,
    /// The distance measurements.
    pub rulers: Vec<Ruler>,
    /// While a ruler is being placed: its points so far (a click in a slice view or a
    /// pick in the 3-D view adds one; the second makes the ruler).
    pub placing: Option<Vec<Vec3>>,
    /// Rulers made so far (for their names).
    made: usize,
}

impl Default for SliceState {
    fn default() -> Self {
        SliceState {
            crosshair_mm: None,
            window: 255.0,
            level: 127.5,
            maximized: None,
            sent: None,
            textures: Default::default(),
            pick: None,
            panes: Vec::new(),
            rulers: Vec::new(),
            placing: None,
            made: 0,
        }
    }
}

struct SliceTexture {
    slice: Arc<Slice>,
    window_level: (f64, f64),
    texture: egui::TextureHandle,
}

/// What the user did in a slice view.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SliceInput {
    /// Move the crosshair here (mm).
    Crosshair(Vec3),
    /// Window and level changed by this much.
    WindowLevel(f64, f64),
    /// Maximise this view, or back to the layout.
    ToggleMaximized,
}

impl SliceState {
    /// Forgets what the last engine was asked for (a new engine starts without slices).
    pub fn reset(&mut self) {
        self.sent = None;
        self.textures = Default::default();
        self.pick = None;
    }

    /// The views to ask the worker for on `grid`: the three planes through the crosshair
    /// (kept inside it) when `shown`, the probe plane with `probe`; `None` for neither.
    /// Returned when they differ from those last asked for.
    pub fn wanted(&mut self, grid: &Grid, shown: bool, probe: bool) -> Option<Option<SliceViews>> {
        let c = snap(grid, self.crosshair_mm.unwrap_or((grid.bounds().min + grid.bounds().max) * 0.5));
        self.crosshair_mm = Some(c);
        let views = (shown || probe).then(|| {
            let v = SliceViews::orthogonal(grid, c);
            SliceViews { planes: if shown { v.planes } else { Vec::new() }, probe, ..v }
        });
        (views != self.sent).then_some(views)
    }

    /// Notes that the worker has been asked for `views`.
    pub fn mark_sent(&mut self, views: Option<SliceViews>) {
        self.sent = views;
    }

    fn texture(&mut self, ctx: &egui::Context, o: Orientation, slice: &Arc<Slice>) -> egui::TextureId {
        self.texture_in(ctx, index(o), slice)
    }

    /// The texture of `slice` in slot `k` (0..3 the slice views, 3 the probe plane).
    fn texture_in(&mut self, ctx: &egui::Context, k: usize, slice: &Arc<Slice>) -> egui::TextureId {
        let wl = (self.window, self.level);
        let slot = &mut self.textures[k];
        if let Some(t) = slot.as_ref().filter(|t| Arc::ptr_eq(&t.slice, slice) && t.window_level == wl) {
            return t.texture.id();
        }
        let pixels: Vec<egui::Color32> =
            slice.windowed(wl.0, wl.1).into_iter().map(|g| g.map_or(UNREACHED, egui::Color32::from_gray)).collect();
        let image = egui::ColorImage::new([slice.width, slice.height], pixels);
        match slot {
            Some(t) => {
                t.texture.set(image, egui::TextureOptions::NEAREST);
                t.slice = slice.clone();
                t.window_level = wl;
                t.texture.id()
            }
            None => {
                let texture = ctx.load_texture(format!("slice-{k}"), image, egui::TextureOptions::NEAREST);
                let id = texture.id();
                *slot = Some(SliceTexture { slice: slice.clone(), window_level: wl, texture });
                id
            }
        }
    }

    /// The probe plane resliced from the volume (what the compounding made of the newest
    /// frame's plane), `max_width` wide, with the slice views' window/level.
    pub fn show_probe(&mut self, ui: &mut egui::Ui, out: &Output, max_width: f32) {
        let Some(img) = &out.probe_slice else {
            ui.weak("the probe plane shows once a frame is inserted");
            return;
        };
        let id = self.texture_in(ui.ctx(), 3, &img.slice);
        let p = &img.plane;
        let (w, h) = (p.width as f32 * p.spacing_mm[0] as f32, p.height as f32 * p.spacing_mm[1] as f32);
        let scale = (max_width / w).min(220.0 / h);
        ui.image((id, egui::vec2(w * scale, h * scale)));
        ui.weak(format!(
            "the volume on this frame's plane ({} of {} pixels reached)",
            img.slice.reached_count(),
            p.width * p.height
        ));
    }

    /// Draws the slice view of `o` in `rect` and returns what the user did there.
    pub fn show(&mut self, ui: &mut egui::Ui, rect: egui::Rect, o: Orientation, out: &Output) -> Option<SliceInput> {
        let response = ui.allocate_rect(rect, egui::Sense::click_and_drag());
        let painter = ui.painter_at(rect);
        painter.rect_filled(rect, 0.0, egui::Color32::from_gray(12));
        let image = out.slices.get(index(o));
        let name = match o {
            Orientation::Axial => "Axial",
            Orientation::Coronal => "Coronal",
            Orientation::Sagittal => "Sagittal",
        };
        let Some(img) = image else {
            painter.text(rect.center(), egui::Align2::CENTER_CENTER, "waiting for the volume", font(12.0), grey());
            return response.double_clicked().then_some(SliceInput::ToggleMaximized);
        };
        let plane = img.plane;
        let id = self.texture(ui.ctx(), o, &img.slice);
        let shown = image_rect(rect, &plane);
        let uv = egui::Rect::from_min_max(egui::pos2(0.0, 0.0), egui::pos2(1.0, 1.0));
        painter.image(id, shown, uv, egui::Color32::WHITE);
        let to_screen = |(i, j): (f64, f64)| pixel_on_screen(shown, &plane, i, j);
        let to_pixel = |p: egui::Pos2| {
            (
                ((p.x - shown.min.x) / shown.width()) as f64 * plane.width as f64 - 0.5,
                ((p.y - shown.min.y) / shown.height()) as f64 * plane.height as f64 - 0.5,
            )
        };
        // The crosshair: the other two planes as lines in this one.
        let (fixed, a, b) = o.axes();
        if let Some(c) = self.crosshair_mm {
            let at = to_screen(plane_pixel(&plane, c));
            let other = |axis: usize| Orientation::ALL.into_iter().find(|x| x.axes().0 == axis).unwrap_or(o);
            let x = at.x.clamp(shown.min.x, shown.max.x);
            let y = at.y.clamp(shown.min.y, shown.max.y);
            painter.line_segment(
                [egui::pos2(x, shown.min.y), egui::pos2(x, shown.max.y)],
                egui::Stroke::new(1.0, colour(other(a)).gamma_multiply(0.8)),
            );
            painter.line_segment(
                [egui::pos2(shown.min.x, y), egui::pos2(shown.max.x, y)],
                egui::Stroke::new(1.0, colour(other(b)).gamma_multiply(0.8)),
            );
        }
        // Rulers lying in this plane (both ends within half a voxel of it), with lengths.
        let half = 0.5 * out.grid.map_or(1.0, |g| g.spacing_mm.get(fixed));
        for r in &self.rulers {
            let [a, b] = r.points_mm.map(Vec3::from_array);
            let off = |p: Vec3| (p - plane.centre_mm).dot(plane.normal()).abs();
            if off(a) <= half && off(b) <= half {
                let (pa, pb) = (to_screen(plane_pixel(&plane, a)), to_screen(plane_pixel(&plane, b)));
                draw_ruler(&painter, pa, pb, r);
            }
        }
        if let Some(p) = self.placing.as_ref().and_then(|p| p.first()) {
            painter.circle_stroke(to_screen(plane_pixel(&plane, *p)), 3.0, egui::Stroke::new(1.5, RULER));
        }
        painter.rect_stroke(rect, 0.0, egui::Stroke::new(1.5, colour(o)), egui::StrokeKind::Inside);
        let axis = ["x", "y", "z"][fixed];
        let label = format!("{name}  {axis} = {:.1} mm", plane.centre_mm.get(fixed));
        let label =
            painter.text(rect.left_top() + egui::vec2(6.0, 4.0), egui::Align2::LEFT_TOP, label, font(13.0), colour(o));
        // The value under the pointer.
        if let Some(pos) = response.hover_pos().filter(|p| shown.contains(*p)) {
            let (i, j) = to_pixel(pos);
            let (ii, jj) = (i.round().max(0.0) as usize, j.round().max(0.0) as usize);
            let k = jj.min(plane.height - 1) * plane.width + ii.min(plane.width - 1);
            let p = plane_point(&plane, i, j);
            let value = if img.slice.reached[k] { format!("{:.0}", img.slice.values[k]) } else { "unreached".into() };
            let text = format!("({:.1}, {:.1}, {:.1}) mm: {value}", p.x, p.y, p.z);
            painter.text(
                rect.left_bottom() + egui::vec2(6.0, -4.0),
                egui::Align2::LEFT_BOTTOM,
                text,
                font(11.0),
                grey(),
            );
        }
        // Window/level at the top right, where it does not run into the label.
        let wl = painter.layout_no_wrap(format!("W {:.0} L {:.0}", self.window, self.level), font(11.0), grey());
        if label.max.x + 8.0 + wl.size().x <= rect.max.x - 6.0 {
            painter.galley(rect.right_top() + egui::vec2(-6.0 - wl.size().x, 4.0), wl, grey());
        }
        // Input.
        if response.double_clicked() {
            return Some(SliceInput::ToggleMaximized);
        }
        if response.dragged_by(egui::PointerButton::Secondary) {
            let d = response.drag_delta();
            return Some(SliceInput::WindowLevel(d.x as f64 * 2.0, -d.y as f64 * 2.0));
        }
        if response.clicked() {
            if let (Some(pos), Some(c)) = (response.interact_pointer_pos(), self.crosshair_mm) {
                let (i, j) = to_pixel(pos);
                // On the plane (its fixed coordinate is the crosshair's).
                let p = plane_point(&plane, i, j);
                let mut n = [p.x, p.y, p.z];
                n[fixed] = c.get(fixed);
                return Some(SliceInput::Crosshair(Vec3::new(n[0], n[1], n[2])));
            }
        }
        if response.contains_pointer() {
            // One voxel per wheel event (a notch), up = towards larger coordinates.
            let steps: i32 = ui.input(|i| {
                i.events
                    .iter()
                    .filter_map(|e| match e {
                        egui::Event::MouseWheel { delta, .. } if delta.y != 0.0 => Some(delta.y.signum() as i32),
                        _ => None,
                    })
                    .sum()
            });
            if let (true, Some(c), Some(grid)) = (steps != 0, self.crosshair_mm, out.grid) {
                return Some(SliceInput::Crosshair(step(&grid, c, o, steps)));
            }
        }
        None
    }

    /// Takes `rulers` (a replayed session's); new rulers are numbered after them.
    pub fn set_rulers(&mut self, rulers: Vec<Ruler>) {
        self.made = self.made.max(rulers.len());
        self.rulers = rulers;
    }

    /// Adds `p` to the ruler being placed; true when that made a ruler.
    pub fn place(&mut self, p: Vec3) -> bool {
        let Some(points) = self.placing.as_mut() else { return false };
        points.push(p);
        if points.len() < 2 {
            return false;
        }
        let (a, b) = (points[0], points[1]);
        self.placing = None;
        self.made += 1;
        self.rulers.push(Ruler { name: format!("L{}", self.made), points_mm: [a.to_array(), b.to_array()] });
        true
    }

    /// Takes what the user did in a slice view; true when it made a ruler.
    pub fn apply(&mut self, input: SliceInput, o: Orientation) -> bool {
        match input {
            SliceInput::Crosshair(c) if self.placing.is_some() => return self.place(c),
            SliceInput::Crosshair(c) => self.crosshair_mm = Some(c),
            SliceInput::WindowLevel(dw, dl) => {
                self.window = (self.window + dw).clamp(1.0, 1024.0);
                self.level = (self.level + dl).clamp(-256.0, 512.0);
            }
            SliceInput::ToggleMaximized => {
                let p = Pane::Slice(o);
                self.maximized = if self.maximized == Some(p) { None } else { Some(p) };
            }
        }
        false
    }

    /// The rulers and (with `planes`) the three planes' outlines and the crosshair over
    /// the 3-D view's image in `rect`, projected with the camera of the image shown.
    pub fn outline_in_3d(&self, ui: &egui::Ui, rect: egui::Rect, out: &Output, planes: bool) {
        let Some(cam) = out.settings.as_ref().map(|s| s.camera) else { return };
        let to_screen = |p: Vec3| super::view3d::project_to(&cam, rect, p);
        let painter = ui.painter_at(rect);
        self.rulers_in_3d(&painter, &to_screen);
        if !planes {
            return;
        }
        for (o, img) in Orientation::ALL.into_iter().zip(&out.slices) {
            let p = &img.plane;
            let (w, h) = (p.width as f64 - 0.5, p.height as f64 - 0.5);
            let corners = [(-0.5, -0.5), (w, -0.5), (w, h), (-0.5, h)].map(|(i, j)| to_screen(plane_point(p, i, j)));
            if let [Some(a), Some(b), Some(c), Some(d)] = corners {
                painter.add(egui::Shape::closed_line(vec![a, b, c, d], egui::Stroke::new(1.2, colour(o))));
            }
        }
        if let Some(c) = self.crosshair_mm.and_then(to_screen) {
            painter.circle_stroke(c, 4.0, egui::Stroke::new(1.5, egui::Color32::WHITE));
        }
    }

    /// Every ruler over the 3-D view (projected), with its length.
    pub fn rulers_in_3d(&self, painter: &egui::Painter, to_screen: &dyn Fn(Vec3) -> Option<egui::Pos2>) {
        for r in &self.rulers {
            let [a, b] = r.points_mm.map(Vec3::from_array);
            if let (Some(pa), Some(pb)) = (to_screen(a), to_screen(b)) {
                draw_ruler(painter, pa, pb, r);
            }
        }
    }
}

/// The colour rulers are drawn in.
pub const RULER: egui::Color32 = egui::Color32::from_rgb(90, 220, 255);

/// A ruler from `a` to `b` on screen, its name and length beside its middle.
fn draw_ruler(painter: &egui::Painter, a: egui::Pos2, b: egui::Pos2, r: &Ruler) {
    painter.line_segment([a, b], egui::Stroke::new(1.5, RULER));
    for p in [a, b] {
        painter.circle_filled(p, 2.5, RULER);
    }
    let text = format!("{} {:.1} mm", r.name, r.length_mm());
    painter.text(a.lerp(b, 0.5) + egui::vec2(4.0, -4.0), egui::Align2::LEFT_BOTTOM, text, font(11.0), RULER);
}

fn font(size: f32) -> egui::FontId {
    egui::FontId::proportional(size)
}

fn grey() -> egui::Color32 {
    egui::Color32::from_gray(150)
}
