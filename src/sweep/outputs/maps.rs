//! A sweep's pictures: for grids, maps of the spectral abscissa (stability
//! boundary drawn as the zero contour), minimum damping, rms c.g. acceleration
//! and ISO margin (contour at 1) over the first two axes, each cell the worst
//! value over the remaining axes in the metric's own direction (max abscissa,
//! rms, margin; min damping) and, with three or more axes, the stable fraction
//! per cell; titles and CSVs say how cells were reduced; for one-axis grids,
//! line plots; for Monte
//! Carlo runs, a pole cloud and histograms.
use std::path::{Path, PathBuf};

use crate::figures::{self, FigureError, Series};
use crate::sweep::plan::{Axis, Plan, Points};
use crate::sweep::store::reduce::{Reduction, RunStats, STABLE_FRACTION_MAP};

/// How a metric is drawn: its label, whether the colour scale is log10 (for
/// metrics spanning decades near the stability boundary), and its contour level.
fn label(plan: &Plan, metric: &str) -> (String, bool, Option<f64>) {
    let fixed = |s: &str, log, level| (s.to_string(), log, level);
    match metric {
        "spectral_abscissa" => match plan.family.model() {
            Some(m) => fixed(
                &format!("max Re λ (1/{})", m.model.time_unit),
                false,
                Some(0.0),
            ),
            None => fixed("max Re λ (1/τ_D)", false, Some(0.0)),
        },
        "min_damping" => fixed("minimum damping ratio", false, None),
        "rms_accel_g_cg" => fixed("log10 rms accel. at c.g. (g)", true, None),
        "iso_margin_cg" => fixed("log10 ISO 2631 margin at c.g.", true, Some(1.0)),
        "rms_gap_in_le" => fixed("log10 rms gap, leading edge (in)", true, None),
        "rms_gap_in_te" => fixed("log10 rms gap, trailing edge (in)", true, None),
        STABLE_FRACTION_MAP => fixed("stable fraction", false, None),
        _ => {
            // A model's output columns: rms_<output>, iso_margin_<output>.
            let unit = |out: &str| {
                plan.family.model().and_then(|m| {
                    let i = m.model.outputs.iter().position(|o| o == out)?;
                    Some(m.model.output_units[i].clone()).filter(|u| !u.is_empty())
                })
            };
            if let Some(out) = metric.strip_prefix("rms_") {
                let u = unit(out).map(|u| format!(" ({u})")).unwrap_or_default();
                (format!("log10 rms {out}{u}"), true, None)
            } else if let Some(out) = metric.strip_prefix("iso_margin_") {
                (format!("log10 ISO 2631 margin of {out}"), true, Some(1.0))
            } else {
                fixed("value", false, None)
            }
        }
    }
}

/// Axis value list of a grid axis.
fn axis_values(a: &crate::sweep::plan::Axis) -> Vec<f64> {
    let n = a.grid.steps.max(1);
    (0..n)
        .map(|j| {
            if n == 1 {
                return a.grid.lo;
            }
            let t = j as f64 / (n - 1) as f64;
            if a.grid.log {
                a.grid.lo * (a.grid.hi / a.grid.lo).powf(t)
            } else {
                a.grid.lo + (a.grid.hi - a.grid.lo) * t
            }
        })
        .collect()
}

/// How the cells of a map over the first two axes were reduced, for grids of
/// three or more axes: e.g. "worst (max) over steps of axes 3..3 (path.q)",
/// or "fraction stable over steps of axes 3..4 (a, b)".
pub fn reduction_note(axes: &[crate::sweep::plan::Axis], metric: &str) -> Option<String> {
    if axes.len() <= 2 {
        return None;
    }
    let names: Vec<&str> = axes[2..].iter().map(|a| a.name.as_str()).collect();
    let red = Reduction::of(metric);
    let how = match red {
        Reduction::Fraction => red.words().to_string(),
        _ => format!("worst ({})", red.words()),
    };
    Some(format!(
        "{how} over steps of axes 3..{} ({})",
        axes.len(),
        names.join(", ")
    ))
}

/// Draw every picture of the run into `dir`; returns the PNG paths.
pub fn draw(
    plan: &Plan,
    stats: &RunStats,
    dir: &Path,
    prefix: &str,
) -> Result<Vec<PathBuf>, FigureError> {
    match &plan.points {
        Points::Grid(axes) if axes.len() >= 2 => draw_heat_maps(plan, axes, stats, dir, prefix),
        Points::Grid(axes) => draw_line_plots(plan, &axes[0], stats, dir, prefix),
        Points::Samples(_) => draw_sample_plots(plan, stats, dir, prefix),
    }
}

/// A grid of two or more axes: a heat map of each metric over the first two
/// axes, each drawn increasing.
fn draw_heat_maps(
    plan: &Plan,
    axes: &[Axis],
    stats: &RunStats,
    dir: &Path,
    prefix: &str,
) -> Result<Vec<PathBuf>, FigureError> {
    let mut out = Vec::new();
    let nominal = plan.family.nominal();
    let (ax, ay) = (&axes[0], &axes[1]);
    // A scale range on a negative nominal (e.g. C_L_h) runs downwards: draw
    // every axis increasing, reordering the cells to match.
    let (flip_x, flip_y) = (ax.grid.hi < ax.grid.lo, ay.grid.hi < ay.grid.lo);
    let increasing = |mut v: Vec<f64>, flip: bool| {
        if flip {
            v.reverse();
        }
        v
    };
    let (x, y) = (
        increasing(axis_values(ax), flip_x),
        increasing(axis_values(ay), flip_y),
    );
    for (metric, values) in &stats.maps {
        if values.iter().all(|v| v.is_nan()) {
            continue;
        }
        let (what, log, level) = label(plan, metric);
        // Each cell holds the points of the other axes' steps: say how
        // they were reduced, in the title and in the CSV's `reduced_over`.
        let note = reduction_note(axes, metric);
        let title = match &note {
            Some(note) => format!("{what}, {note}"),
            None => what.to_string(),
        };
        let path = dir.join(format!("{prefix}{metric}.png"));
        let data = reorder_cells(values, x.len(), y.len(), flip_x, flip_y);
        let (drawn, level) = if log {
            (
                data.iter()
                    .map(|v| if *v > 0.0 { v.log10() } else { f64::NAN })
                    .collect(),
                level.map(f64::log10),
            )
        } else {
            (data.clone(), level)
        };
        // The CSV holds the quantity itself under the points file's name.
        let map = figures::MapValues {
            drawn: &drawn,
            label: &what,
            data: &data,
            columns: [ax.name.clone(), ay.name.clone(), metric.clone()],
            reduced_over: note.as_deref(),
        };
        figures::maps::heat_map(
            &path,
            &title,
            &plan.family.axis_label(ax.grid.param),
            &plan.family.axis_label(ay.grid.param),
            &x,
            &y,
            &map,
            level,
            Some((nominal[ax.grid.param], nominal[ay.grid.param])),
            ax.grid.log,
            ay.grid.log,
        )?;
        out.push(path);
    }
    Ok(out)
}

/// The `nx` × `ny` cells (x fastest) reordered for axes drawn increasing:
/// reversed along each flipped axis.
fn reorder_cells(values: &[f64], nx: usize, ny: usize, flip_x: bool, flip_y: bool) -> Vec<f64> {
    let mut out = Vec::with_capacity(values.len());
    for j in 0..ny {
        let jj = if flip_y { ny - 1 - j } else { j };
        for i in 0..nx {
            let ii = if flip_x { nx - 1 - i } else { i };
            out.push(values[jj * nx + ii]);
        }
    }
    out
}

/// A one-axis grid: a line plot of each metric along the axis.
fn draw_line_plots(
    plan: &Plan,
    ax: &Axis,
    stats: &RunStats,
    dir: &Path,
    prefix: &str,
) -> Result<Vec<PathBuf>, FigureError> {
    let mut out = Vec::new();
    let x = axis_values(ax);
    for (metric, values) in &stats.maps {
        if values.iter().all(|v| v.is_nan()) {
            continue;
        }
        let (what, _, _) = label(plan, metric);
        let what = what.trim_start_matches("log10 ");
        let path = dir.join(format!("{prefix}{metric}.png"));
        let series = vec![Series {
            label: what.to_string(),
            points: x
                .iter()
                .copied()
                .zip(values.iter().copied())
                .filter(|p| !p.1.is_nan())
                .collect(),
        }];
        figures::history::time_history(
            &path,
            &format!("{}: {what}", plan.title),
            &ax.name,
            &series,
        )?;
        out.push(path);
    }
    Ok(out)
}

/// Monte Carlo: the pole cloud and a histogram of each metric.
fn draw_sample_plots(
    plan: &Plan,
    stats: &RunStats,
    dir: &Path,
    prefix: &str,
) -> Result<Vec<PathBuf>, FigureError> {
    let mut out = Vec::new();
    if !stats.poles.is_empty() {
        let path = dir.join(format!("{prefix}pole_cloud.png"));
        figures::poles::pole_cloud(
            &path,
            "Monte Carlo: closed-loop eigenvalues (1/τ_D)",
            &stats.poles,
            20_000,
        )?;
        out.push(path);
    }
    for (metric, values) in &stats.histograms {
        if values.is_empty() {
            continue;
        }
        let (what, _, level) = label(plan, metric);
        let what = what.trim_start_matches("log10 ");
        let path = dir.join(format!("{prefix}hist_{metric}.png"));
        figures::histogram::histogram(
            &path,
            &format!("Monte Carlo: {what}"),
            what,
            values,
            80,
            level,
        )?;
        out.push(path);
    }
    Ok(out)
}
