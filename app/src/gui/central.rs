//! The central area: the layout's views (the 3-D view and the slice views), the slice
//! views kept live by the worker, picking in the 3-D view, and the 3-D image sized to its
//! view's own pixels.

use eframe::egui;
use engine::Command;

use super::slices::{self, Layout, Pane};
use super::view3d::{self, ViewOptions};
use super::EchoApp;

/// The 3-D image's longest side when sized to its view, pixels (the renderer's limit is
/// larger; this keeps a full render of a big window within a few hundred ms).
const FIT_MAX_PX: usize = 1024;

/// The image size, pixels, for a view of `size_px` physical pixels: the view's own size
/// (at most [`FIT_MAX_PX`] a side, the aspect kept), shrunk until `fits` says the ray
/// cache and buffers fit the memory budget.
pub fn fit_size(size_px: [f32; 2], fits: impl Fn(usize, usize) -> bool) -> Option<(usize, usize)> {
    let [w, h] = size_px.map(|v| v.max(0.0) as f64);
    if w < 16.0 || h < 16.0 {
        return None;
    }
    let mut scale = (FIT_MAX_PX as f64 / w.max(h)).min(1.0);
    loop {
        let (sw, sh) = ((w * scale).round() as usize, (h * scale).round() as usize);
        if sw < 64 || sh < 64 {
            return None;
        }
        if fits(sw, sh) {
            return Some((sw, sh));
        }
        scale *= 0.8;
    }
}

impl EchoApp {
    /// The slice views' state: the crosshair, window/level, the views drawn and where.
    pub fn slice_views(&self) -> &slices::SliceState {
        &self.slices
    }

    /// The layout shown.
    pub fn layout(&self) -> Layout {
        self.prefs.layout
    }

    /// The layout's views in the central panel.
    pub(super) fn central(&mut self, ui: &mut egui::Ui) {
        let area = ui.available_rect_before_wrap();
        let layout = self.prefs.layout;
        if let Some(grid) = self.output.grid {
            if let Some(views) = self.slices.wanted(&grid, layout != Layout::ThreeD, self.prefs.probe_plane) {
                if self.engine.as_ref().is_some_and(|e| e.send(Command::Slices(views.clone())).is_ok()) {
                    self.slices.mark_sent(views);
                }
            }
        }
        self.poll_pick();
        if self.prefs.layout == Layout::ThreeD {
            self.slices.maximized = None;
        }
        self.slices.panes = slices::panes(layout, self.slices.maximized, area);
        for (pane, rect) in self.slices.panes.clone() {
            match pane {
                Pane::ThreeD => self.three_d(ui, rect, layout != Layout::ThreeD),
                Pane::Slice(o) => {
                    if let Some(input) = self.slices.show(ui, rect, o, &self.output) {
                        if self.slices.apply(input, o) {
                            self.send_rulers();
                        }
                    }
                }
            }
        }
        if self.slices.pick.is_some() {
            ui.ctx().request_repaint();
        }
    }

    /// The 3-D view in `rect`: the image, its tools, the slice planes' outlines (when the
    /// layout shows slices), a click picks the point under it.
    fn three_d(&mut self, ui: &mut egui::Ui, rect: egui::Rect, outlines: bool) {
        let mut child = ui.new_child(egui::UiBuilder::new().max_rect(rect).id_salt("3d-view"));
        let ui = &mut child;
        let progress = self.engine.as_ref().and_then(|e| e.render_progress()).filter(|_| self.output.rendering);
        let opts =
            ViewOptions { overlay: self.prefs.overlay, slice: self.prefs.slice, rendering: self.rendering(), progress };
        let input = if self.engine.is_some() || self.output.width > 0 {
            view3d::volume_view(ui, &mut self.tex, &self.output, opts)
        } else {
            ui.centered_and_justified(|ui| {
                ui.label(if self.starting.is_some() { "opening the source..." } else { "no source" })
            });
            view3d::ViewInput { zoom: 1.0, ..Default::default() }
        };
        if let Some(r) = input.image_rect {
            self.box_handles(ui, r);
            self.slices.outline_in_3d(ui, r, &self.output, outlines);
        }
        if let (Some((x, y)), Some(engine)) = (input.clicked_px, &self.engine) {
            let (tx, rx) = crossbeam_channel::bounded(1);
            if engine.send(Command::Pick { x, y, reply: tx }).is_ok() {
                self.slices.pick = Some(rx);
            }
        }
        let pressed = ui.input(|i| i.pointer.any_down());
        if self.prefs.fit_view && !pressed {
            self.fit_view(rect.size() * ui.ctx().pixels_per_point());
        }
        self.view_input(input);
    }

    /// Renders the 3-D image at the view's own pixel size (when it changed).
    fn fit_view(&mut self, size: egui::Vec2) {
        let Some(cur) = self.render.as_ref().map(|s| (s.camera.width, s.camera.height)) else { return };
        // Most frames the view keeps its size: no budget check, no clone.
        if fit_size([size.x, size.y], |_, _| true) == Some(cur) {
            return;
        }
        let (Some(s), Some(grid)) = (self.render.clone(), self.output.grid) else { return };
        let fits = |w: usize, h: usize| {
            let mut t = s.clone();
            (t.camera.width, t.camera.height) = (w, h);
            render::budget::check_budget(&t, &grid, true).is_ok()
        };
        let Some((w, h)) = fit_size([size.x, size.y], fits) else { return };
        if (w, h) != (s.camera.width, s.camera.height) {
            let mut t = s;
            (t.camera.width, t.camera.height) = (w, h);
            self.set_render(t);
        }
    }

    /// Sends the rulers to the worker (a recorded settings change).
    fn send_rulers(&mut self) {
        self.send(engine::SettingsChange::Rulers(self.slices.rulers.clone()));
    }

    /// The Measure menu: add a ruler (two clicks in the slice views, or picks in the 3-D
    /// view), the list with lengths and delete, export as Slicer markups.
    pub(super) fn measurements_panel(&mut self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| match &self.slices.placing {
            Some(points) => {
                ui.label(if points.is_empty() { "click the first point" } else { "click the second point" });
                if ui.button("Cancel").clicked() {
                    self.slices.placing = None;
                }
            }
            None => {
                let add = ui.button("Add ruler  (M)").on_hover_text("then click two points in the slice or 3-D views");
                if add.clicked() {
                    self.slices.placing = Some(Vec::new());
                    ui.close();
                }
            }
        });
        let mut delete = None;
        for (i, r) in self.slices.rulers.iter().enumerate() {
            ui.horizontal(|ui| {
                ui.label(format!("{}: {:.2} mm", r.name, r.length_mm()));
                if ui.small_button("delete").clicked() {
                    delete = Some(i);
                }
            });
        }
        if let Some(i) = delete {
            self.slices.rulers.remove(i);
            self.send_rulers();
        }
        if self.slices.rulers.is_empty() {
            ui.weak("no measurements yet");
        } else if ui.button("Export (Slicer .mrk.json)...").clicked() {
            self.open_dialog(super::files::Purpose::ExportMarkups);
            ui.close();
        }
    }

    /// Takes the answer of a pick: the crosshair moves to the point (or, while a ruler is
    /// placed, the point is the ruler's next).
    fn poll_pick(&mut self) {
        let Some(rx) = &self.slices.pick else { return };
        match rx.try_recv() {
            Ok(Some(p)) if self.slices.placing.is_some() => {
                self.slices.pick = None;
                if self.slices.place(p.point_mm) {
                    self.send_rulers();
                }
            }
            Ok(Some(p)) => {
                self.slices.crosshair_mm = Some(p.point_mm);
                let q = p.point_mm;
                self.message = Some((format!("picked ({:.1}, {:.1}, {:.1}) mm", q.x, q.y, q.z), false));
                self.slices.pick = None;
            }
            Ok(None) => {
                self.message = Some(("nothing opaque under the pointer".into(), false));
                self.slices.pick = None;
            }
            Err(crossbeam_channel::TryRecvError::Empty) => {}
            Err(crossbeam_channel::TryRecvError::Disconnected) => self.slices.pick = None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use geom::{Grid, Vec3};
    use render::reslice::Orientation;

    /// The fitted size keeps the view's aspect, stops at the longest side's limit, and
    /// shrinks until the budget holds (or gives up below 64 pixels).
    #[test]
    fn fit_size_keeps_the_aspect_within_the_limits() {
        assert_eq!(fit_size([640.0, 480.0], |_, _| true), Some((640, 480)));
        assert_eq!(fit_size([4000.0, 2000.0], |_, _| true), Some((1024, 512)));
        let (w, h) = fit_size([800.0, 800.0], |w, h| w * h <= 300 * 300).expect("shrinks");
        assert!(w * h <= 300 * 300 && w == h && w > 200, "{w} x {h}");
        assert_eq!(fit_size([800.0, 800.0], |_, _| false), None);
        assert_eq!(fit_size([10.0, 800.0], |_, _| true), None);
    }

    /// Layout rectangles: four views in the 2 x 2 and 1 + 3 layouts, inside the area; a
    /// maximised view alone.
    #[test]
    fn layouts_divide_the_area() {
        let area = egui::Rect::from_min_size(egui::pos2(10.0, 20.0), egui::vec2(800.0, 600.0));
        for layout in [Layout::Quad, Layout::OnePlusThree] {
            let p = slices::panes(layout, None, area);
            assert_eq!(p.len(), 4);
            assert!(p.iter().all(|(_, r)| area.contains_rect(*r) && r.width() > 100.0));
            assert_eq!(p.iter().filter(|(k, _)| *k == Pane::ThreeD).count(), 1);
        }
        let max = slices::panes(Layout::Quad, Some(Pane::Slice(Orientation::Coronal)), area);
        assert_eq!(max, vec![(Pane::Slice(Orientation::Coronal), area)]);
        assert_eq!(slices::panes(Layout::ThreeD, Some(Pane::ThreeD), area).len(), 1);
    }

    /// Pixel <-> mm round trips on a plane; the crosshair snaps to voxel centres and a
    /// scroll step moves one voxel along the plane's axis, stopping at the grid's faces.
    #[test]
    fn crosshair_steps_and_pixel_mapping() {
        let grid = Grid::new(Vec3::new(-5.0, 2.0, 1.0), Vec3::new(0.5, 1.0, 2.0), [20, 10, 8]).expect("grid");
        let plane = render::reslice::Plane::of_grid(&grid, Orientation::Coronal, 6.0);
        for (i, j) in [(0.0, 0.0), (3.5, 2.25), (19.0, 7.0)] {
            let (a, b) = slices::plane_pixel(&plane, slices::plane_point(&plane, i, j));
            assert!((a - i).abs() < 1e-9 && (b - j).abs() < 1e-9);
        }
        let c = slices::snap(&grid, Vec3::new(-4.2, 100.0, -30.0));
        assert_eq!(c, Vec3::new(-4.0, 11.0, 1.0));
        let up = slices::step(&grid, c, Orientation::Axial, 1);
        assert_eq!(up, Vec3::new(-4.0, 11.0, 3.0));
        assert_eq!(slices::step(&grid, c, Orientation::Axial, -1), c, "stops at the face");
        assert_eq!(slices::step(&grid, c, Orientation::Sagittal, 2), Vec3::new(-3.0, 11.0, 1.0));
    }
}
