//! Loss-curve PNGs from a stage's metrics log (`OUT/metrics/STAGE.jsonl` → `OUT/plots/STAGE.png`).
//!
//! One panel per logged quantity against the optimiser step; a validation series is drawn in
//! the panel of its training counterpart (`val_loss` with `loss`, `val_td` with `td_abs`). Noisy
//! training series are drawn faint with a running mean on top. A panel whose values are all
//! positive and span more than a factor of 20 is drawn on a log₁₀ axis. The font is DejaVu
//! Sans, embedded, so no system fonts are needed.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;

use super::run_dir::read_metrics;
use crate::error::{Error, Result};

/// Columns of the metrics log that are not plotted (bookkeeping and schedules).
const SKIPPED: &[&str] = &["step", "elapsed_s", "per_beta"];

/// Validation series and the training series whose panel they join.
const PAIRED: &[(&str, &str)] = &[("val_loss", "loss"), ("val_td", "td_abs")];

/// Series drawn as they are (schedules), never smoothed.
const UNSMOOTHED: &[&str] = &["lr"];

/// Substrings of the names of loss-like quantities: these may get a log axis.
const LOSS_LIKE: &[&str] = &["loss", "nll", "kl", "td", "grad", "prior"];

const PANEL: (u32, u32) = (460, 300);
const COLUMNS: usize = 3;

/// One panel: the quantity's name and its series, each (label, points (step, value)).
struct Panel {
    name: String,
    series: Vec<(String, Vec<(f64, f64)>)>,
}

fn register_font() -> Result<()> {
    static FONT: Once = Once::new();
    let mut failed = false;
    FONT.call_once(|| failed = plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular()).is_err());
    if failed { Err(Error::Config("the embedded DejaVu font did not load".into())) } else { Ok(()) }
}

fn plot_error(e: impl std::fmt::Display) -> Error {
    Error::Config(format!("plotting: {e}"))
}

/// The panels of a metrics log: one per quantity, validation series joined to their pair.
fn panels(rows: &[serde_json::Map<String, serde_json::Value>]) -> Vec<Panel> {
    let mut by_key: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    for row in rows {
        let Some(step) = row.get("step").and_then(|v| v.as_f64()) else { continue };
        for (k, v) in row {
            if SKIPPED.contains(&k.as_str()) {
                continue;
            }
            if let Some(x) = v.as_f64().filter(|x| x.is_finite()) {
                by_key.entry(k.clone()).or_default().push((step, x));
            }
        }
    }
    let mut out: Vec<Panel> = Vec::new();
    for (key, points) in &by_key {
        if PAIRED.iter().any(|(val, train)| val == key && by_key.contains_key(*train)) {
            continue;
        }
        let mut series = vec![(key.clone(), points.clone())];
        for (val, train) in PAIRED {
            if train == key
                && let Some(p) = by_key.get(*val)
            {
                series.push(((*val).to_string(), p.clone()));
            }
        }
        out.push(Panel { name: key.clone(), series });
    }
    out
}

/// Running mean over a window of `w` points (the first points use what there is).
fn running_mean(points: &[(f64, f64)], w: usize) -> Vec<(f64, f64)> {
    let mut sum = 0.0;
    points
        .iter()
        .enumerate()
        .map(|(i, &(x, y))| {
            sum += y;
            if i >= w {
                sum -= points[i - w].1;
            }
            (x, sum / (i + 1).min(w) as f64)
        })
        .collect()
}

/// Draws `stage`'s metrics log `metrics` into the PNG `out`. Returns the number of panels.
pub fn loss_curves(stage: &str, metrics: &Path, out: &Path) -> Result<usize> {
    register_font()?;
    let rows = read_metrics(metrics)?;
    let panels = panels(&rows);
    if panels.is_empty() {
        return Err(Error::Artifact { path: metrics.to_path_buf(), reason: "nothing to plot".into() });
    }
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir).map_err(Error::io(dir))?;
    }
    let cols = COLUMNS.min(panels.len());
    let grid = panels.len().div_ceil(cols);
    let size = (PANEL.0 * cols as u32, PANEL.1 * grid as u32 + 40);
    let root = BitMapBackend::new(out, size).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let (title, body) = root.split_vertically(40);
    title
        .draw_text(&format!("{stage}: {} log rows, last step {}", rows.len(), last_step(&rows)), &("sans-serif", 20).into_text_style(&title), (12, 10))
        .map_err(plot_error)?;
    for (panel, area) in panels.iter().zip(body.split_evenly((grid, cols))) {
        draw_panel(panel, &area)?;
    }
    root.present().map_err(plot_error)?;
    Ok(panels.len())
}

/// An axis label: three significant decimals without trailing zeros, or scientific notation.
fn tick(y: f64) -> String {
    if y != 0.0 && (y.abs() >= 1e4 || y.abs() < 1e-2) {
        return format!("{y:.1e}");
    }
    let s = format!("{y:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

fn last_step(rows: &[serde_json::Map<String, serde_json::Value>]) -> u64 {
    rows.iter().filter_map(|r| r.get("step").and_then(|v| v.as_u64())).max().unwrap_or(0)
}

fn draw_panel<DB: DrawingBackend>(panel: &Panel, area: &DrawingArea<DB, plotters::coord::Shift>) -> Result<()> {
    let all = || panel.series.iter().flat_map(|(_, p)| p.iter());
    let (x0, x1) = all().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &(x, _)| (a.min(x), b.max(x)));
    let (y0, y1) = all().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &(_, y)| (a.min(y), b.max(y)));
    let log = LOSS_LIKE.iter().any(|k| panel.name.contains(k)) && y0 > 0.0 && y1 / y0 > 20.0;
    let f = |y: f64| if log { y.log10() } else { y };
    let (lo, hi) = (f(y0), f(y1));
    let pad = if hi > lo { 0.05 * (hi - lo) } else { 0.5 * lo.abs().max(1e-3) };
    let x1 = if x1 > x0 { x1 } else { x0 + 1.0 };
    let caption = if log { format!("{} (log scale)", panel.name) } else { panel.name.clone() };
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(26)
        .y_label_area_size(58)
        .build_cartesian_2d(x0..x1, (lo - pad)..(hi + pad))
        .map_err(plot_error)?;
    chart
        .configure_mesh()
        .x_labels(5)
        .y_labels(5)
        .label_style(("sans-serif", 12))
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|v| tick(if log { 10f64.powf(*v) } else { *v }))
        .draw()
        .map_err(plot_error)?;
    let colors = [BLUE, RED, GREEN, MAGENTA];
    for (i, (label, points)) in panel.series.iter().enumerate() {
        let color = colors[i % colors.len()];
        let mapped: Vec<(f64, f64)> = points.iter().map(|&(x, y)| (x, f(y))).collect();
        let noisy = mapped.len() > 50 && !UNSMOOTHED.contains(&label.as_str());
        if noisy {
            chart.draw_series(LineSeries::new(mapped.iter().copied(), color.mix(0.25))).map_err(plot_error)?;
        }
        let line = if noisy { running_mean(&mapped, mapped.len() / 50 + 1) } else { mapped };
        let style = color.stroke_width(2);
        let drawn = chart.draw_series(LineSeries::new(line, style)).map_err(plot_error)?;
        if panel.series.len() > 1 {
            drawn.label(label.as_str()).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], style));
        }
    }
    if panel.series.len() > 1 {
        chart
            .configure_series_labels()
            .label_font(("sans-serif", 12))
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(plot_error)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validation_series_join_their_training_panel() {
        let rows: Vec<_> = [
            r#"{"step": 10, "loss": 2.0, "kl": 0.5, "elapsed_s": 1.0}"#,
            r#"{"step": 20, "loss": 1.0, "kl": 0.4, "val_loss": 1.5, "elapsed_s": 2.0}"#,
        ]
        .iter()
        .map(|s| serde_json::from_str::<serde_json::Value>(s).unwrap().as_object().unwrap().clone())
        .collect();
        let p = panels(&rows);
        let names: Vec<_> = p.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["kl", "loss"]);
        let labels: Vec<_> = p[1].series.iter().map(|(l, pts)| (l.as_str(), pts.len())).collect();
        assert_eq!(labels, [("loss", 2), ("val_loss", 1)]);
    }

    #[test]
    fn ticks_are_short() {
        assert_eq!([tick(10.0), tick(0.125), tick(2.5e-4), tick(0.0), tick(31622.8)], ["10", "0.125", "2.5e-4", "0", "3.2e4"]);
    }

    #[test]
    fn running_mean_averages_the_trailing_window() {
        let pts: Vec<(f64, f64)> = (0..5).map(|i| (i as f64, i as f64)).collect();
        let m: Vec<f64> = running_mean(&pts, 2).into_iter().map(|p| p.1).collect();
        assert_eq!(m, [0.0, 0.5, 1.5, 2.5, 3.5]);
    }
}
