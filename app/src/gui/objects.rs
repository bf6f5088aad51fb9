//! The cutaway and highlight tools: a list of boxes drawn with the volume (on/off, corners,
//! tint and opacity), the probe's slice at its depth, sent to the worker as one geometry
//! (only the pixels that change are recomposited there, from the ray cache).

use eframe::egui;
use engine::Command;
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
            self.send(Command::SlicePolygon(rgba));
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
            self.send(Command::Geometry(Box::new(self.objects.clone())));
        }
    }
}
