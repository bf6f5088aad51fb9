//! The transfer-function editor: opacity points over the volume's histogram (drag to move,
//! double-click to add, right-click to remove), colour points on a strip below (click to
//! pick, edit the colour), for 8-bit volumes (values 0..255).

use eframe::egui;
use render::TransferFunction;

/// Value range the editor spans.
const X_MAX: f32 = 255.0;

/// Editor state kept between frames.
#[derive(Clone, Debug, Default)]
pub struct TfEditor {
    /// The colour point being edited.
    pub selected_color: Option<usize>,
}

fn to_screen(r: egui::Rect, x: f32, a: f32) -> egui::Pos2 {
    egui::pos2(r.left() + x / X_MAX * r.width(), r.bottom() - a * r.height())
}

fn from_screen(r: egui::Rect, p: egui::Pos2) -> (f32, f32) {
    let x = ((p.x - r.left()) / r.width() * X_MAX).clamp(0.0, X_MAX);
    let a = ((r.bottom() - p.y) / r.height()).clamp(0.0, 1.0);
    (x, a)
}

fn rgb(c: [f32; 3]) -> egui::Color32 {
    let b = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    egui::Color32::from_rgb(b(c[0]), b(c[1]), b(c[2]))
}

impl TfEditor {
    /// Draws the editor over `histogram` (256 bins) and edits `tf`; true when it changed.
    pub fn show(&mut self, ui: &mut egui::Ui, tf: &mut TransferFunction, histogram: &[u64]) -> bool {
        let width = ui.available_width().max(120.0);
        let mut changed = opacity_plot(ui, tf, histogram, width);
        changed |= self.colour_strip(ui, tf, width);
        changed && tf.validate().is_ok()
    }

    /// The colour strip with its points, the selected point's editor, "add colour point".
    fn colour_strip(&mut self, ui: &mut egui::Ui, tf: &mut TransferFunction, width: f32) -> bool {
        let mut changed = false;
        // Colour strip with its points.
        let (strip, _) = ui.allocate_exact_size(egui::vec2(width, 16.0), egui::Sense::hover());
        // The strip's own painter: the plot's clipped all but its top edge.
        let painter = ui.painter_at(strip.expand(6.0));
        let segments = 64;
        for s in 0..segments {
            let x0 = strip.left() + s as f32 / segments as f32 * strip.width();
            let x1 = strip.left() + (s + 1) as f32 / segments as f32 * strip.width();
            let v = (s as f32 + 0.5) / segments as f32 * X_MAX;
            let r = egui::Rect::from_min_max(egui::pos2(x0, strip.top()), egui::pos2(x1, strip.bottom()));
            painter.rect_filled(r, 0.0, rgb(tf.color_at(v)));
        }
        for (i, c) in tf.color.iter().enumerate() {
            let x = strip.left() + c[0] / X_MAX * strip.width();
            let hit = egui::Rect::from_center_size(egui::pos2(x, strip.center().y), egui::vec2(10.0, 18.0));
            let resp = ui.interact(hit, ui.scope_id().with(("tf-color", i)), egui::Sense::click());
            let label = format!("colour point {i}");
            resp.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Button, true, &label));
            if resp.clicked() {
                self.selected_color = Some(i);
            }
            let sel = self.selected_color == Some(i);
            let stroke = egui::Stroke::new(
                if sel { 2.5 } else { 1.0 },
                if sel { egui::Color32::WHITE } else { egui::Color32::BLACK },
            );
            painter.rect_stroke(hit, 2.0, stroke, egui::StrokeKind::Middle);
        }
        // The selected colour point.
        if let Some(i) = self.selected_color.filter(|&i| i < tf.color.len()) {
            ui.horizontal(|ui| {
                let lo = if i == 0 { 0.0 } else { tf.color[i - 1][0] };
                let hi = if i + 1 == tf.color.len() { X_MAX } else { tf.color[i + 1][0] };
                let mut c = [tf.color[i][1], tf.color[i][2], tf.color[i][3]];
                ui.label(format!("colour {i}"));
                if ui.color_edit_button_rgb(&mut c).changed() {
                    tf.color[i][1..].copy_from_slice(&c);
                    changed = true;
                }
                let mut x = tf.color[i][0];
                if ui.add(egui::DragValue::new(&mut x).range(lo..=hi).speed(1.0).prefix("at ")).changed() {
                    tf.color[i][0] = x;
                    changed = true;
                }
                if tf.color.len() > 1 && ui.small_button("remove").clicked() {
                    tf.color.remove(i);
                    self.selected_color = None;
                    changed = true;
                }
            });
        } else {
            ui.weak("double-click: add opacity point · right-click: remove · click a colour mark to edit");
        }
        if ui.small_button("add colour point").clicked() {
            // In the widest gap between colour points.
            let xs: Vec<f32> =
                std::iter::once(0.0).chain(tf.color.iter().map(|c| c[0])).chain(std::iter::once(X_MAX)).collect();
            let (k, _) =
                xs.windows(2).enumerate().fold(
                    (0, -1.0),
                    |best, (k, w)| {
                        if w[1] - w[0] > best.1 {
                            (k, w[1] - w[0])
                        } else {
                            best
                        }
                    },
                );
            let x = 0.5 * (xs[k] + xs[k + 1]);
            let c = tf.color_at(x);
            let at = tf.color.partition_point(|q| q[0] <= x);
            tf.color.insert(at, [x, c[0], c[1], c[2]]);
            self.selected_color = Some(at);
            changed = true;
        }
        changed
    }
}

/// The histogram (log scale) under the opacity curve and its points (drag to move,
/// right-click to remove, double-click the plot to add); whether it changed.
fn opacity_plot(ui: &mut egui::Ui, tf: &mut TransferFunction, histogram: &[u64], width: f32) -> bool {
    let mut changed = false;
    let (plot, _) = ui.allocate_exact_size(egui::vec2(width, 120.0), egui::Sense::hover());
    let painter = ui.painter_at(plot.expand(6.0));
    painter.rect_filled(plot, 2.0, egui::Color32::from_gray(20));
    // Histogram, log scale.
    let peak = histogram.iter().copied().max().unwrap_or(0).max(1) as f32;
    let bar_w = plot.width() / histogram.len().max(1) as f32;
    for (i, &c) in histogram.iter().enumerate() {
        if c == 0 {
            continue;
        }
        let hgt = (1.0 + c as f32).ln() / (1.0 + peak).ln() * plot.height();
        let x = plot.left() + i as f32 * bar_w;
        painter.rect_filled(
            egui::Rect::from_min_max(egui::pos2(x, plot.bottom() - hgt), egui::pos2(x + bar_w, plot.bottom())),
            0.0,
            egui::Color32::from_gray(70),
        );
    }
    // The plot itself, below the points (registered first, so the points win).
    let bg = ui.interact(plot, ui.scope_id().with("tf-plot"), egui::Sense::click());
    // Opacity curve.
    let line: Vec<egui::Pos2> = tf.opacity.iter().map(|p| to_screen(plot, p[0], p[1])).collect();
    painter.add(egui::Shape::line(line, egui::Stroke::new(1.5, egui::Color32::from_rgb(120, 200, 255))));
    let mut remove = None;
    let n = tf.opacity.len();
    for i in 0..n {
        let centre = to_screen(plot, tf.opacity[i][0], tf.opacity[i][1]);
        let hit = egui::Rect::from_center_size(centre, egui::vec2(14.0, 14.0));
        let id = ui.scope_id().with(("tf-opacity", i));
        let resp = ui.interact(hit, id, egui::Sense::click_and_drag());
        let label = format!("opacity point {i}");
        resp.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Slider, true, &label));
        if resp.dragged() {
            if let Some(p) = resp.interact_pointer_pos() {
                let (x, a) = from_screen(plot, p);
                let lo = if i == 0 { 0.0 } else { tf.opacity[i - 1][0] };
                let hi = if i + 1 == n { X_MAX } else { tf.opacity[i + 1][0] };
                tf.opacity[i] = [x.clamp(lo, hi), a];
                changed = true;
            }
        }
        if resp.secondary_clicked() && n > 2 {
            remove = Some(i);
        }
        let r = if resp.hovered() || resp.dragged() { 6.0 } else { 4.5 };
        painter.circle(centre, r, egui::Color32::from_rgb(120, 200, 255), egui::Stroke::new(1.0, egui::Color32::BLACK));
        resp.on_hover_text(format!(
            "value {:.0}, opacity {:.3} (right-click removes)",
            tf.opacity[i][0], tf.opacity[i][1]
        ));
    }
    if let Some(i) = remove {
        tf.opacity.remove(i);
        changed = true;
    }
    // Double-click on the plot adds an opacity point.
    if bg.double_clicked() {
        if let Some(p) = bg.interact_pointer_pos() {
            let (x, a) = from_screen(plot, p);
            let at = tf.opacity.partition_point(|q| q[0] <= x);
            tf.opacity.insert(at, [x, a]);
            changed = true;
        }
    }
    changed
}
