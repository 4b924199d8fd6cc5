//! SVG plots of an [`EvalResults`] (plotters' SVG backend only: no bitmap code, no
//! system fonts; text is placed with plotters' fixed-width estimate and rendered by the
//! viewer):
//!
//! - `error_vs_step.svg`: e_k per model and the no-change reference (paper Fig. 4), log scale;
//! - `noise.svg`: e_k of RWM-AR and the AR MLP per noise level (paper Fig. 3 right);
//! - `calibration.svg`: 1- and 2-sigma coverage per forecast step, for models with a sigma;
//! - `grid_error.svg`, `grid_time.svg`: RWM over M x N (paper Fig. S8);
//! - `trajectories.svg`: one held-out window, true (solid) and predicted (dashed) per
//!   observation group, raw units (paper Fig. 3 left).

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;

use super::config::ModelKind;
use super::results::{EvalResults, TrajectorySample, NO_CHANGE};

/// Writes every plot that has data; returns the paths.
pub(crate) fn write_all(r: &EvalResults, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let mut add = |name: &str, draw: &dyn Fn(&Path) -> anyhow::Result<bool>| -> anyhow::Result<()> {
        let path = dir.join(name);
        if draw(&path)? {
            files.push(path);
        }
        Ok(())
    };
    add("error_vs_step.svg", &|p| error_vs_step(r, p))?;
    add("noise.svg", &|p| noise(r, p))?;
    add("calibration.svg", &|p| calibration(r, p))?;
    add("grid_error.svg", &|p| grid(r, p, false))?;
    add("grid_time.svg", &|p| grid(r, p, true))?;
    add("trajectories.svg", &|p| match &r.trajectory {
        Some(t) => trajectories(r, t, p),
        None => Ok(false),
    })?;
    Ok(files)
}

fn plot_error<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("drawing an SVG plot failed: {e:?}")
}

/// One curve: name, values at k = 1.., colour, dashed.
struct Curve {
    name: String,
    values: Vec<f64>,
    color: RGBColor,
    dashed: bool,
}

fn model_color(index: usize) -> RGBColor {
    const COLORS: [RGBColor; 9] = [
        RGBColor(230, 120, 0),
        RGBColor(200, 60, 40),
        RGBColor(60, 110, 200),
        RGBColor(40, 160, 200),
        RGBColor(40, 150, 70),
        RGBColor(120, 190, 60),
        RGBColor(140, 70, 170),
        RGBColor(200, 120, 200),
        RGBColor(110, 110, 110),
    ];
    COLORS[index % COLORS.len()]
}

fn error_vs_step(r: &EvalResults, path: &Path) -> anyhow::Result<bool> {
    let mut curves: Vec<Curve> = r
        .models()
        .into_iter()
        .map(|k| Curve {
            name: k.name().into(),
            values: r.error_curve(k).iter().map(|s| s.mean).collect(),
            color: model_color(ModelKind::ALL.iter().position(|m| *m == k).unwrap_or(8)),
            dashed: !k.autoregressive(),
        })
        .collect();
    curves.push(Curve {
        name: NO_CHANGE.into(),
        values: r.no_change.relative_error.clone(),
        color: BLACK,
        dashed: true,
    });
    let title = format!("Relative autoregressive error, held-out ({}, mean of {} seeds)", r.data.task, r.config.seeds);
    line_plot(path, &title, "relative error e_k", &curves, true, &[])?;
    Ok(true)
}

fn noise(r: &EvalResults, path: &Path) -> anyhow::Result<bool> {
    let levels = r.noise_levels();
    let mut curves = Vec::new();
    for (kind, base) in [(ModelKind::RwmAr, (230.0, 150.0, 0.0)), (ModelKind::MlpAr, (60.0, 60.0, 60.0))] {
        if !r.models().contains(&kind) {
            continue;
        }
        for (i, &level) in levels.iter().enumerate() {
            // Lighter for more noise.
            let t = i as f64 / levels.len().max(1) as f64 * 0.7;
            let mix = |c: f64| (c + (255.0 - c) * t) as u8;
            let values: Vec<f64> = if level == 0.0 {
                r.error_curve(kind).iter().map(|s| s.mean).collect()
            } else {
                r.noise_curve(kind, level).iter().map(|s| s.mean).collect()
            };
            curves.push(Curve {
                name: format!("{} σ={level}", kind.name()),
                values,
                color: RGBColor(mix(base.0), mix(base.1), mix(base.2)),
                dashed: kind == ModelKind::MlpAr,
            });
        }
    }
    if curves.is_empty() {
        return Ok(false);
    }
    line_plot(
        path,
        "Error under Gaussian noise on observations and actions",
        "relative error e_k",
        &curves,
        true,
        &[],
    )?;
    Ok(true)
}

fn calibration(r: &EvalResults, path: &Path) -> anyhow::Result<bool> {
    let mut curves = Vec::new();
    for (i, kind) in r.models().into_iter().enumerate() {
        if let Some((one, two)) = r.coverage_curves(kind) {
            let color = model_color(i);
            curves.push(Curve {
                name: format!("{} 1σ", kind.name()),
                values: one.iter().map(|s| s.mean).collect(),
                color,
                dashed: false,
            });
            curves.push(Curve {
                name: format!("{} 2σ", kind.name()),
                values: two.iter().map(|s| s.mean).collect(),
                color,
                dashed: true,
            });
        }
    }
    if curves.is_empty() {
        return Ok(false);
    }
    line_plot(
        path,
        "Coverage of the predicted sigma (calibrated: 0.683, 0.954)",
        "fraction within band",
        &curves,
        false,
        &[0.683, 0.954],
    )?;
    Ok(true)
}

/// Curves over k = 1 .. H; `log` for a logarithmic y axis; `references`: grey horizontal lines.
fn line_plot(
    path: &Path,
    title: &str,
    y_desc: &str,
    curves: &[Curve],
    log: bool,
    references: &[f64],
) -> anyhow::Result<()> {
    let root = SVGBackend::new(path, (960, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let steps = curves.iter().map(|c| c.values.len()).max().unwrap_or(1).max(2) as f64;
    let finite: Vec<f64> = curves.iter().flat_map(|c| c.values.iter().copied()).filter(|v| v.is_finite()).collect();
    let mut chart = ChartBuilder::on(&root);
    chart.caption(title, ("sans-serif", 20)).margin(14).x_label_area_size(45).y_label_area_size(75);
    let draw = |points: Vec<(f64, f64)>, c: &Curve| (points, ShapeStyle::from(&c.color).stroke_width(2), c.dashed);
    if log {
        let positive: Vec<f64> = finite.iter().copied().filter(|v| *v > 0.0).collect();
        let lo = positive.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = positive.iter().copied().fold(0.0, f64::max);
        let (lo, hi) = if lo.is_finite() && hi > lo { (lo * 0.8, hi * 1.25) } else { (1e-3, 10.0) };
        let mut ctx = chart.build_cartesian_2d(1f64..steps, (lo..hi).log_scale()).map_err(plot_error)?;
        ctx.configure_mesh()
            .x_desc("forecast step k")
            .y_desc(y_desc)
            .y_label_formatter(&|v: &f64| if *v >= 1e3 || *v < 1e-3 { format!("{v:.0e}") } else { format!("{v:.3}") })
            .draw()
            .map_err(plot_error)?;
        for c in curves {
            let pts = c.values.iter().enumerate().map(|(k, v)| ((k + 1) as f64, v.clamp(lo, hi))).collect();
            let (pts, style, dashed) = draw(pts, c);
            series(&mut ctx, pts, style, dashed, &c.name)?;
        }
        // Errors grow with k: the lower right is free.
        legend(&mut ctx, SeriesLabelPosition::LowerRight)?;
    } else {
        let hi = finite.iter().copied().fold(1.0, f64::max);
        let mut ctx = chart.build_cartesian_2d(1f64..steps, 0f64..hi * 1.05).map_err(plot_error)?;
        ctx.configure_mesh()
            .x_desc("forecast step k")
            .y_desc(y_desc)
            .y_label_formatter(&|v: &f64| format!("{v:.2}"))
            .draw()
            .map_err(plot_error)?;
        for &y in references {
            ctx.draw_series(DashedLineSeries::new(
                vec![(1.0, y), (steps, y)],
                4,
                4,
                ShapeStyle::from(&RGBColor(150, 150, 150)),
            ))
            .map_err(plot_error)?;
        }
        for c in curves {
            let pts = c.values.iter().enumerate().map(|(k, v)| ((k + 1) as f64, *v)).collect();
            let (pts, style, dashed) = draw(pts, c);
            series(&mut ctx, pts, style, dashed, &c.name)?;
        }
        // Coverage falls with k: the upper right is free.
        legend(&mut ctx, SeriesLabelPosition::UpperRight)?;
    }
    root.present().map_err(plot_error)?;
    Ok(())
}

fn series<'a, CT>(
    ctx: &mut ChartContext<'a, SVGBackend<'a>, CT>,
    points: Vec<(f64, f64)>,
    style: ShapeStyle,
    dashed: bool,
    name: &str,
) -> anyhow::Result<()>
where
    CT: CoordTranslate<From = (f64, f64)>,
{
    let legend = move |(x, y): (i32, i32)| PathElement::new(vec![(x, y), (x + 22, y)], style);
    if dashed {
        ctx.draw_series(DashedLineSeries::new(points, 7, 5, style)).map_err(plot_error)?.label(name).legend(legend);
    } else {
        ctx.draw_series(LineSeries::new(points, style)).map_err(plot_error)?.label(name).legend(legend);
    }
    Ok(())
}

fn legend<'a, CT>(ctx: &mut ChartContext<'a, SVGBackend<'a>, CT>, position: SeriesLabelPosition) -> anyhow::Result<()>
where
    CT: CoordTranslate,
{
    ctx.configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(position)
        .draw()
        .map_err(plot_error)
}

/// Heatmap of RWM over M (rows) x N (columns), in pixel coordinates.
fn grid(r: &EvalResults, path: &Path, time: bool) -> anyhow::Result<bool> {
    if r.grid.is_empty() {
        return Ok(false);
    }
    let (rows, cols) = (&r.config.grid_history, &r.config.grid_forecast);
    let value = |m: usize, n: usize| {
        r.grid
            .iter()
            .find(|c| c.history == m && c.forecast == n)
            .map(|c| if time { c.train_seconds } else { c.mean_error })
    };
    let values: Vec<f64> = r.grid.iter().map(|c| if time { c.train_seconds } else { c.mean_error }).collect();
    let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (cell_w, cell_h, left, top) = (110i32, 60i32, 90i32, 80i32);
    let size = ((left + cell_w * cols.len() as i32 + 30) as u32, (top + cell_h * rows.len() as i32 + 50) as u32);
    let root = SVGBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let title = if time {
        "RWM training time (s) over history M x forecast N"
    } else {
        "RWM mean relative error over history M x forecast N"
    };
    let font = ("sans-serif", 16).into_font();
    root.draw(&Text::new(title, (10, 15), ("sans-serif", 18).into_font())).map_err(plot_error)?;
    for (j, n) in cols.iter().enumerate() {
        root.draw(&Text::new(format!("N = {n}"), (left + j as i32 * cell_w + 30, top - 25), font.clone()))
            .map_err(plot_error)?;
    }
    for (i, m) in rows.iter().enumerate() {
        root.draw(&Text::new(format!("M = {m}"), (15, top + i as i32 * cell_h + cell_h / 2 - 8), font.clone()))
            .map_err(plot_error)?;
        for (j, n) in cols.iter().enumerate() {
            let (x0, y0) = (left + j as i32 * cell_w, top + i as i32 * cell_h);
            let Some(v) = value(*m, *n) else { continue };
            // Light yellow (low) to dark red (high).
            let t = if hi > lo { (v - lo) / (hi - lo) } else { 0.0 };
            let lerp = |a: f64, b: f64| (a + (b - a) * t) as u8;
            let fill = RGBColor(lerp(255.0, 180.0), lerp(245.0, 20.0), lerp(190.0, 40.0));
            root.draw(&Rectangle::new([(x0, y0), (x0 + cell_w, y0 + cell_h)], fill.filled())).map_err(plot_error)?;
            root.draw(&Rectangle::new([(x0, y0), (x0 + cell_w, y0 + cell_h)], WHITE.stroke_width(2)))
                .map_err(plot_error)?;
            let label = if time { format!("{v:.1}") } else { format!("{v:.4}") };
            let color = if t > 0.6 { WHITE } else { BLACK };
            root.draw(&Text::new(label, (x0 + 25, y0 + cell_h / 2 - 8), font.clone().color(&color)))
                .map_err(plot_error)?;
        }
    }
    root.present().map_err(plot_error)?;
    Ok(true)
}

/// One panel per observation group: history and true future solid, prediction dashed.
fn trajectories(r: &EvalResults, t: &TrajectorySample, path: &Path) -> anyhow::Result<bool> {
    let width = t.truth.first().map_or(0, |row| row.len());
    let fields: Vec<(String, usize, usize, String)> = if r.obs_fields.is_empty() {
        vec![("o".into(), 0, width, String::new())]
    } else {
        r.obs_fields.iter().map(|f| (f.name.clone(), f.offset, f.size, f.unit.clone())).collect()
    };
    let panel_h = 240u32;
    let root = SVGBackend::new(path, (960, panel_h * fields.len() as u32 + 40)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let (header, body) = root.split_vertically(40);
    header
        .draw(&Text::new(
            format!("{}: held-out window, true (solid) vs predicted (dashed), prediction from step 1", t.model),
            (10, 12),
            ("sans-serif", 18).into_font(),
        ))
        .map_err(plot_error)?;
    let panels: Vec<DrawingArea<SVGBackend<'_>, Shift>> = body.split_evenly((fields.len(), 1));
    let m = t.history.len() as f64;
    let h = t.truth.len() as f64;
    for (panel, (name, offset, size, unit)) in panels.iter().zip(&fields) {
        let columns: Vec<usize> = (*offset..offset + size).filter(|&d| d < width).collect();
        let all =
            t.history.iter().chain(&t.truth).chain(&t.predicted).flat_map(|row| columns.iter().map(move |&d| row[d]));
        let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
        let pad = ((hi - lo) * 0.1).max(1e-3);
        let mut ctx = ChartBuilder::on(panel)
            .caption(format!("{name} [{unit}]"), ("sans-serif", 15))
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(-(m - 1.0)..h, (lo - pad)..(hi + pad))
            .map_err(plot_error)?;
        ctx.configure_mesh().x_desc("step").draw().map_err(plot_error)?;
        for (i, &d) in columns.iter().enumerate() {
            let style = ShapeStyle::from(&model_color(i)).stroke_width(2);
            let truth: Vec<(f64, f64)> = t
                .history
                .iter()
                .enumerate()
                .map(|(j, row)| (j as f64 - (m - 1.0), row[d]))
                .chain(t.truth.iter().enumerate().map(|(k, row)| ((k + 1) as f64, row[d])))
                .collect();
            ctx.draw_series(LineSeries::new(truth, style)).map_err(plot_error)?;
            let predicted: Vec<(f64, f64)> =
                t.predicted.iter().enumerate().map(|(k, row)| ((k + 1) as f64, row[d])).collect();
            ctx.draw_series(DashedLineSeries::new(predicted, 6, 4, style)).map_err(plot_error)?;
        }
    }
    root.present().map_err(plot_error)?;
    Ok(true)
}
