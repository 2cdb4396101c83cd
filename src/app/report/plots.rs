//! PNG and SVG figures of a report (plotters). Text uses egui's bundled Ubuntu font, so
//! no system fonts are needed.

use super::aggregate::GroupSummary;
use anyhow::{Result, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            epaint_default_fonts::UBUNTU_LIGHT,
        );
    });
}

/// Which statistic a panel draws.
#[derive(Clone, Copy)]
enum Panel {
    MeanCi,
    MedianIqr,
    Difficulty,
}

fn series(g: &GroupSummary, panel: Panel) -> Vec<(f64, f64, f64, f64)> {
    g.curve
        .iter()
        .map(|p| {
            let x = p.env_steps / 1000.0;
            match panel {
                Panel::MeanCi => (x, p.mean, p.mean - p.ci85, p.mean + p.ci85),
                Panel::MedianIqr => (x, p.median, p.q25, p.q75),
                Panel::Difficulty => (x, p.mean_difficulty, p.mean_difficulty, p.mean_difficulty),
            }
        })
        .collect()
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    groups: &[&GroupSummary],
    panel: Panel,
    title: &str,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let x_max = groups
        .iter()
        .flat_map(|g| g.curve.iter().map(|p| p.env_steps / 1000.0))
        .fold(1.0f64, f64::max);
    let (y_min, y_max, y_label) = match panel {
        Panel::Difficulty => (0.5, 10.5, "training difficulty d_t (mean over seeds)"),
        _ => (0.0, 1.0, "test win rate at the test level"),
    };
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(48)
        .build_cartesian_2d(0.0..x_max, y_min..y_max)
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc("env steps (thousands)")
        .y_desc(y_label)
        .label_style(("sans-serif", 14))
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| match panel {
            Panel::Difficulty => format!("{y:.0}"),
            _ => format!("{y:.1}"),
        })
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    for (k, g) in groups.iter().enumerate() {
        let color = PALETTE[k % PALETTE.len()];
        let pts = series(g, panel);
        if !matches!(panel, Panel::Difficulty) && pts.len() > 1 {
            let band: Vec<(f64, f64)> = pts
                .iter()
                .map(|p| (p.0, p.3.min(y_max)))
                .chain(pts.iter().rev().map(|p| (p.0, p.2.max(y_min))))
                .collect();
            chart
                .draw_series(std::iter::once(Polygon::new(
                    band,
                    color.mix(0.18).filled(),
                )))
                .map_err(|e| anyhow!("{e}"))?;
        }
        let label = format!("{} (n={})", g.label, g.seeds.len());
        chart
            .draw_series(LineSeries::new(
                pts.iter().map(|p| (p.0, p.1)),
                color.stroke_width(2),
            ))
            .map_err(|e| anyhow!("{e}"))?
            .label(label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.3))
        .label_font(("sans-serif", 13))
        .position(match panel {
            Panel::Difficulty => SeriesLabelPosition::UpperLeft,
            _ => SeriesLabelPosition::LowerRight,
        })
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

fn draw_map<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    map: &str,
    groups: &[&GroupSummary],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let panels = root.split_evenly((1, 3));
    draw_panel(
        &panels[0],
        groups,
        Panel::MeanCi,
        &format!("{map}: mean, 85% CI"),
    )?;
    draw_panel(
        &panels[1],
        groups,
        Panel::MedianIqr,
        &format!("{map}: median, 25-75%"),
    )?;
    draw_panel(
        &panels[2],
        groups,
        Panel::Difficulty,
        &format!("{map}: difficulty d_t"),
    )?;
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

/// `STEM.png` and `STEM.svg` for one map: win rate (mean with the 85% band, median with
/// 25-75%) and the difficulty trajectory, one line per method.
pub fn write_map_figure(dir: &Path, stem: &str, map: &str, groups: &[&GroupSummary]) -> Result<()> {
    register_font();
    let size = (1500, 440);
    let png = dir.join(format!("{stem}.png"));
    draw_map(
        BitMapBackend::new(&png, size).into_drawing_area(),
        map,
        groups,
    )?;
    let svg = dir.join(format!("{stem}.svg"));
    draw_map(SVGBackend::new(&svg, size).into_drawing_area(), map, groups)?;
    Ok(())
}
