//! The cutaway and highlight tools: a list of boxes drawn with the volume (on/off, corners,
//! tint and opacity), the probe's slice at its depth, sent to the worker as one geometry
//! (only the pixels that change are recomposited there, from the ray cache).

use eframe::egui;
use engine::SettingsChange;
use geom::{Aabb, Vec3};
use render::geometry::{Effect, Geometry, Item, Object, Shape};

use super::EchoApp;

/// The octant of `b` nearest `eye`: what a first cutaway should open.
fn octant_towards(b: &Aabb, eye: Vec3) -> Aabb {
    let c = (b.min + b.max) * 0.5;
    let corner = Vec3::new(
        if eye.x > c.x { b.max.x } else { b.min.x },
        if eye.y > c.y { b.max.y } else { b.min.y },
        if eye.z > c.z { b.max.z } else { b.min.z },
    );
    Aabb { min: c.min(corner), max: c.max(corner) }
}

impl EchoApp {
    /// The objects drawn with the volume.
    pub fn objects(&self) -> &Geometry {
        &self.objects
    }

    pub(super) fn objects_panel(&mut self, ui: &mut egui::Ui) {
        ui.heading("Cutaways and highlights");
        let bounds = self.output.grid.map(|g| g.bounds());
        let eye = self.output.settings.as_ref().map(|s| s.camera.eye);
        let mut changed = false;
        ui.horizontal(|ui| {
            let enabled = bounds.is_some();
            if ui.add_enabled(enabled, egui::Button::new("+ Cutaway box")).clicked() {
                if let (Some(b), Some(eye)) = (bounds, eye) {
                    let mut o = Object::cutaway_box(octant_towards(&b, eye));
                    o.name = format!("cutaway {}", self.objects.objects.len() + 1);
                    self.objects.objects.push(o);
                    changed = true;
                }
            }
            if ui.add_enabled(enabled, egui::Button::new("+ Highlight box")).clicked() {
                if let Some(b) = bounds {
                    let (c, h) = ((b.min + b.max) * 0.5, (b.max - b.min) * 0.25);
                    let mut o = Object::highlight_box(Aabb { min: c - h, max: c + h }, [1.0, 0.35, 0.2], 2.0);
                    o.name = format!("highlight {}", self.objects.objects.len() + 1);
                    self.objects.objects.push(o);
                    changed = true;
                }
            }
        });
        if ui
            .checkbox(&mut self.slice_at_depth, "Probe slice at its depth")
            .on_hover_text("the current slice composited into the volume as a translucent polygon")
            .changed()
        {
            let rgba = self.slice_at_depth.then_some(engine::SLICE_RGBA);
            self.send(SettingsChange::SlicePolygon(rgba));
        }
        let mut remove = None;
        for (i, o) in self.objects.objects.iter_mut().enumerate() {
            ui.horizontal(|ui| {
                changed |= ui.checkbox(&mut o.enabled, o.name.clone()).changed();
                if ui.small_button("remove").clicked() {
                    remove = Some(i);
                }
            });
            let Item::Polyhedron { shape: Shape::Box { min_mm, max_mm }, effect } = &mut o.item else { continue };
            ui.indent(("object", i), |ui| {
                for (label, corner) in [("min", &mut *min_mm), ("max", &mut *max_mm)] {
                    ui.horizontal(|ui| {
                        ui.label(label);
                        for v in corner.iter_mut() {
                            changed |= ui.add(egui::DragValue::new(v).speed(0.5).suffix(" mm")).changed();
                        }
                    });
                }
                if let Effect::Highlight { rgb, opacity_scale } = effect {
                    ui.horizontal(|ui| {
                        changed |= ui.color_edit_button_rgb(rgb).changed();
                        changed |= ui
                            .add(egui::Slider::new(opacity_scale, 0.0..=4.0).text("opacity x"))
                            .on_hover_text("optical depth scale: 1 keeps the opacity, 0 clears the region")
                            .changed();
                    });
                }
            });
        }
        if let Some(i) = remove {
            self.objects.objects.remove(i);
            changed = true;
        }
        if changed {
            // Keep every box a box (min below max) before it leaves.
            for o in &mut self.objects.objects {
                if let Item::Polyhedron { shape: Shape::Box { min_mm, max_mm }, .. } = &mut o.item {
                    for a in 0..3 {
                        if min_mm[a] >= max_mm[a] {
                            max_mm[a] = min_mm[a] + 0.5;
                        }
                    }
                }
            }
            self.send(SettingsChange::Geometry(Box::new(self.objects.clone())));
        }
    }
}

/// Screen radius of a face handle, points.
const HANDLE_RADIUS: f32 = 5.0;

impl EchoApp {
    /// Where the box handles were drawn last frame: (object, axis, max side, position).
    pub fn box_handle_positions(&self) -> &[(usize, usize, bool, egui::Pos2)] {
        &self.handles
    }

    /// Each enabled box's edges over the 3-D view and a handle at the centre of each face:
    /// dragging a handle moves that face along its axis (the drag's component along the
    /// axis as the screen shows it), live.
    pub(super) fn box_handles(&mut self, ui: &mut egui::Ui, rect: egui::Rect) {
        self.handles.clear();
        let Some(cam) = self.output.settings.as_ref().map(|s| s.camera) else { return };
        let to_screen = |p: Vec3| super::view3d::project_to(&cam, rect, p);
        let painter = ui.painter_at(rect);
        let mut changed = false;
        for (i, o) in self.objects.objects.iter_mut().enumerate() {
            if !o.enabled {
                continue;
            }
            let Item::Polyhedron { shape: Shape::Box { min_mm, max_mm }, effect } = &mut o.item else { continue };
            let colour = match effect {
                Effect::Cutaway => egui::Color32::from_rgb(120, 200, 255),
                Effect::Highlight { rgb, .. } => {
                    egui::Color32::from_rgb((rgb[0] * 255.0) as u8, (rgb[1] * 255.0) as u8, (rgb[2] * 255.0) as u8)
                }
            };
            let (lo, hi) = (Vec3::from_array(*min_mm), Vec3::from_array(*max_mm));
            let corner = |k: usize| {
                Vec3::new(
                    if k & 1 == 0 { lo.x } else { hi.x },
                    if k & 2 == 0 { lo.y } else { hi.y },
                    if k & 4 == 0 { lo.z } else { hi.z },
                )
            };
            let stroke = egui::Stroke::new(1.0, colour);
            for a in 0..8usize {
                for bit in [1usize, 2, 4] {
                    if a & bit == 0 {
                        if let (Some(p), Some(q)) = (to_screen(corner(a)), to_screen(corner(a | bit))) {
                            painter.line_segment([p, q], stroke);
                        }
                    }
                }
            }
            let centre = (lo + hi) * 0.5;
            for axis in 0..3 {
                for max_side in [false, true] {
                    let mut f = centre.to_array();
                    f[axis] = if max_side { hi.get(axis) } else { lo.get(axis) };
                    let face = Vec3::from_array(f);
                    let mut step = [0.0; 3];
                    step[axis] = 1.0;
                    let (Some(p), Some(q)) = (to_screen(face), to_screen(face + Vec3::from_array(step))) else {
                        continue;
                    };
                    self.handles.push((i, axis, max_side, p));
                    let id = ui.scope_id().with(("box handle", i, axis, max_side));
                    let r = egui::Rect::from_center_size(p, egui::vec2(2.0, 2.0) * (HANDLE_RADIUS + 2.0));
                    let response = ui.interact(r, id, egui::Sense::drag());
                    let hot = response.hovered() || response.dragged();
                    painter.circle_filled(p, if hot { HANDLE_RADIUS + 1.5 } else { HANDLE_RADIUS }, colour);
                    // Points per mm along the axis as drawn; the drag's component along it.
                    let dir = q - p;
                    let len2 = dir.length_sq();
                    if response.dragged() && len2 > 1e-6 {
                        let mm = (response.drag_delta().dot(dir) / len2) as f64;
                        let (lo_a, hi_a) = (min_mm[axis], max_mm[axis]);
                        if max_side {
                            max_mm[axis] = (hi_a + mm).max(lo_a + 0.5);
                        } else {
                            min_mm[axis] = (lo_a + mm).min(hi_a - 0.5);
                        }
                        changed |= mm != 0.0;
                    }
                }
            }
        }
        if changed {
            self.send(SettingsChange::Geometry(Box::new(self.objects.clone())));
        }
    }
}
