//! Plots of `bench tradeoff`: per knob, the error a user sees (PSNR against the ground
//! truth) against the time per slice, each point labelled with its value, and the Pareto
//! front over every point measured (no other point is both faster and more accurate)
//! drawn through the plot. PNG via `image`, text in egui's own font.

use std::path::Path;

use anyhow::Context;
use plotters::prelude::*;

/// One measured point.
#[derive(Clone, Debug)]
pub struct PlotPoint {
    /// The knob.
    pub knob: String,
    /// Its value.
    pub value: String,
    /// Time per slice, ms.
    pub ms_per_slice: f64,
    /// PSNR against the ground truth, dB.
    pub psnr_db: f64,
}

/// The points no other point beats in both time and PSNR, by time.
pub fn pareto_front(points: &[PlotPoint]) -> Vec<PlotPoint> {
    let mut front: Vec<PlotPoint> = points
        .iter()
        .filter(|p| {
            !points.iter().any(|q| {
                q.ms_per_slice <= p.ms_per_slice
                    && q.psnr_db >= p.psnr_db
                    && (q.ms_per_slice < p.ms_per_slice || q.psnr_db > p.psnr_db)
            })
        })
        .cloned()
        .collect();
    front.sort_by(|a, b| a.ms_per_slice.total_cmp(&b.ms_per_slice));
    front
}

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, epaint_default_fonts::UBUNTU_LIGHT);
    });
}

/// Writes `DIR/tradeoff-<knob>.png` for every knob in `points`; returns the files.
pub fn plot_knobs(points: &[PlotPoint], dir: &Path) -> anyhow::Result<Vec<std::path::PathBuf>> {
    register_font();
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let front = pareto_front(points);
    let (x_max, y_min, y_max) = points.iter().fold((0f64, f64::MAX, f64::MIN), |(x, lo, hi), p| {
        (x.max(p.ms_per_slice), lo.min(p.psnr_db), hi.max(p.psnr_db))
    });
    let mut knobs: Vec<&str> = points.iter().map(|p| p.knob.as_str()).collect();
    knobs.dedup();
    let mut files = Vec::new();
    for knob in knobs {
        let (w, h) = (720u32, 480u32);
        let mut rgb = vec![0u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
            root.fill(&WHITE)?;
            let mut chart = ChartBuilder::on(&root)
                .caption(format!("{knob}: error against time (bench tradeoff)"), ("sans-serif", 20))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(52)
                .build_cartesian_2d((0.5f64..x_max * 2.6).log_scale(), (y_min - 1.0)..(y_max + 1.0))?;
            chart
                .configure_mesh()
                .x_desc("ms per slice (insert + render update), log scale")
                .y_desc("PSNR vs ground truth (dB)")
                .label_style(("sans-serif", 14))
                .draw()?;
            chart
                .draw_series(LineSeries::new(front.iter().map(|p| (p.ms_per_slice, p.psnr_db)), RGBColor(200, 120, 0)))?
                .label("Pareto front (all knobs)")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], RGBColor(200, 120, 0)));
            let others = points.iter().filter(|p| p.knob != knob);
            chart.draw_series(
                others.map(|p| Circle::new((p.ms_per_slice, p.psnr_db), 3, RGBColor(190, 190, 190).filled())),
            )?;
            let mine: Vec<&PlotPoint> = points.iter().filter(|p| p.knob == knob).collect();
            chart
                .draw_series(mine.iter().map(|p| {
                    let on_front = front.iter().any(|f| f.knob == p.knob && f.value == p.value);
                    let colour = if on_front { RGBColor(200, 60, 0) } else { RGBColor(30, 80, 200) };
                    EmptyElement::at((p.ms_per_slice, p.psnr_db))
                        + Circle::new((0, 0), 5, colour.filled())
                        + Text::new(p.value.clone(), (7, -14), ("sans-serif", 14))
                }))?
                .label(format!("{knob} (red: on the front)"))
                .legend(|(x, y)| Circle::new((x + 9, y), 5, RGBColor(30, 80, 200).filled()));
            chart
                .configure_series_labels()
                .border_style(BLACK)
                .background_style(WHITE.mix(0.9))
                .label_font(("sans-serif", 14))
                .position(SeriesLabelPosition::LowerRight)
                .draw()?;
            root.present()?;
        }
        let safe: String = knob.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '-' }).collect();
        let path = dir.join(format!("tradeoff-{}.png", safe.trim_matches('-')));
        image::save_buffer(&path, &rgb, w, h, image::ColorType::Rgb8)
            .with_context(|| format!("writing {}", path.display()))?;
        files.push(path);
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_front_keeps_only_undominated_points() {
        let p = |v: &str, ms, db| PlotPoint { knob: "k".into(), value: v.into(), ms_per_slice: ms, psnr_db: db };
        let pts = [p("a", 1.0, 20.0), p("b", 2.0, 25.0), p("c", 3.0, 24.0), p("d", 4.0, 30.0), p("e", 1.0, 19.0)];
        let names: Vec<String> = pareto_front(&pts).into_iter().map(|x| x.value).collect();
        assert_eq!(names, ["a", "b", "d"]);
    }
}
