//! The figures of `certify`: the partition of a 2-D box (proven sub-boxes
//! shaded, open ones outlined, the stability boundary from a dense CPU grid,
//! the boxes scaled by the certified lower and upper margins, the
//! counterexample), and a bar chart of the certified margin with each
//! parameter's own margin beside it. Each PNG has its data as CSV beside it.
use std::path::Path;

use plotters::prelude::*;
use rayon::prelude::*;

use crate::family::Family;
use crate::figures::{
    contour_segments, csv_path, linear_chart, render_png, series_colour, write_csv, DrawResult,
    FigureError, LinearChart, FIGURE_SIZE,
};
use crate::robust::bars::{bar_chart, Bar};
use crate::robust::certify::{BoxAxis, PlanCertificate};
use crate::robust::dominant_eigenvalue;
use crate::robust::subbox::SubBox;

/// Bars: the certified lower bound with all axes together, then each axis alone.
pub fn margin_bars(path: &Path, title: &str, pc: &PlanCertificate) -> Result<(), FigureError> {
    let c = &pc.certificate;
    let mut bars = vec![Bar::new("all together: certified lower bound", c.lower)];
    if let Some(u) = c.upper {
        bars.push(Bar::new("all together: counterexample (upper)", u));
    }
    // A parameter without a crossing up to the region's scale gets a bar to
    // that scale, labelled so.
    for m in &pc.axis_margins {
        let bar = match m.alone {
            Some(k) => Bar::new(&format!("{} alone", m.name), k),
            None => Bar::new(
                &format!("{} alone: stable to {}x", m.name, pc.max_scale),
                pc.max_scale,
            ),
        };
        bars.push(bar);
    }
    bar_chart(
        path,
        &format!("{title}: robust stability margin"),
        "margin (x the box's half-widths about the nominal)",
        "margin",
        &bars,
    )
}

/// Grid nodes per axis of the boundary drawn in the partition figure.
const BOUNDARY_GRID: usize = 161;

/// The partition of a 2-D box; `family` evaluates the boundary (max Re λ = 0)
/// on a grid over the searched region.
pub fn partition_figure(
    path: &Path,
    title: &str,
    family: &Family,
    pc: &PlanCertificate,
) -> Result<(), FigureError> {
    let [ax, ay] = &pc.axes[..] else {
        return Err(FigureError::InvalidInput {
            path: path.to_path_buf(),
            reason: format!(
                "the partition figure needs a 2-D box, this one has {} axes",
                pc.axes.len()
            ),
        });
    };
    let c = &pc.certificate;
    // Frame: the searched region, or 1.6 × the upper bound when that is smaller
    // (the boundary is where the interest is).
    let kmax = c
        .upper
        .map_or(pc.max_scale, |u| (1.6 * u).min(pc.max_scale))
        .max(1e-12);
    let (x0, x1) = (ax.nominal - kmax * ax.below, ax.nominal + kmax * ax.above);
    let (y0, y1) = (ay.nominal - kmax * ay.below, ay.nominal + kmax * ay.above);
    let boundary = stability_boundary(family, pc, (ax, ay), (x0, x1), (y0, y1));
    write_partition_csv(path, pc, (ax, ay))?;
    render_png(path, FIGURE_SIZE, |root| {
        let mut chart = linear_chart(
            root,
            &format!("{title}: certified partition"),
            (&ax.name, &ay.name),
            (x0, x1),
            (y0, y1),
        )?;
        draw_partition_boxes(&mut chart, pc, (ax, ay))?;
        draw_partition_lines(&mut chart, pc, (ax, ay), &boundary)?;
        crate::figures::draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        Ok(())
    })
}

/// The stability boundary's segments, from max Re λ on a
/// `BOUNDARY_GRID`² grid over the frame [x0, x1] × [y0, y1].
fn stability_boundary(
    family: &Family,
    pc: &PlanCertificate,
    (ax, ay): (&BoxAxis, &BoxAxis),
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
) -> Vec<[(f64, f64); 2]> {
    let xs: Vec<f64> = (0..BOUNDARY_GRID)
        .map(|i| x0 + (x1 - x0) * i as f64 / (BOUNDARY_GRID - 1) as f64)
        .collect();
    let ys: Vec<f64> = (0..BOUNDARY_GRID)
        .map(|j| y0 + (y1 - y0) * j as f64 / (BOUNDARY_GRID - 1) as f64)
        .collect();
    let values: Vec<f64> = (0..BOUNDARY_GRID * BOUNDARY_GRID)
        .into_par_iter()
        .map(|idx| {
            let (i, j) = (idx % BOUNDARY_GRID, idx / BOUNDARY_GRID);
            let mut p = pc.nominal.clone();
            p[ax.param] = xs[i];
            p[ay.param] = ys[j];
            dominant_eigenvalue(&family.state_matrix(&p)).map_or(f64::NAN, |z| z.re)
        })
        .collect();
    contour_segments(&xs, &ys, &values, 0.0)
}

/// A sub-box's rectangle in the figure's axes: [x_lo, x_hi, y_lo, y_hi].
fn rect((ax, ay): (&BoxAxis, &BoxAxis), b: &SubBox) -> [f64; 4] {
    [
        b.lo[ax.param],
        b.hi[ax.param],
        b.lo[ay.param],
        b.hi[ay.param],
    ]
}

/// The outline of the box scaled by `k`, closed.
fn scaled_outline((ax, ay): (&BoxAxis, &BoxAxis), k: f64) -> Vec<(f64, f64)> {
    vec![
        (ax.nominal - k * ax.below, ay.nominal - k * ay.below),
        (ax.nominal + k * ax.above, ay.nominal - k * ay.below),
        (ax.nominal + k * ax.above, ay.nominal + k * ay.above),
        (ax.nominal - k * ax.below, ay.nominal + k * ay.above),
        (ax.nominal - k * ax.below, ay.nominal - k * ay.below),
    ]
}

/// The figure's CSV: every sub-box drawn, with its state.
fn write_partition_csv(
    path: &Path,
    pc: &PlanCertificate,
    axes: (&BoxAxis, &BoxAxis),
) -> Result<(), FigureError> {
    let c = &pc.certificate;
    let header: Vec<String> = ["state", "x_lo", "x_hi", "y_lo", "y_hi"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let mut rows = Vec::new();
    for (state, boxes) in [("proven", &c.proven_boxes), ("open", &c.open_boxes)] {
        for b in boxes {
            let mut row = vec![state.to_string()];
            row.extend(rect(axes, b).iter().map(|v| format!("{v}")));
            rows.push(row);
        }
    }
    write_csv(&csv_path(path), &header, &rows)
}

/// The proven sub-boxes shaded, the open ones outlined.
fn draw_partition_boxes(
    chart: &mut LinearChart<'_, '_>,
    pc: &PlanCertificate,
    axes: (&BoxAxis, &BoxAxis),
) -> DrawResult {
    let c = &pc.certificate;
    let green = RGBColor(170, 222, 190);
    chart.draw_series(c.proven_boxes.iter().map(|b| {
        let r = rect(axes, b);
        Rectangle::new([(r[0], r[2]), (r[1], r[3])], green.filled())
    }))?;
    chart.draw_series(c.open_boxes.iter().map(|b| {
        let r = rect(axes, b);
        Rectangle::new(
            [(r[0], r[2]), (r[1], r[3])],
            RGBColor(120, 120, 120).stroke_width(1),
        )
    }))?;
    Ok(())
}

/// The stability boundary, the box, the box scaled by the lower bound, and the
/// counterexample, each with its legend entry.
fn draw_partition_lines(
    chart: &mut LinearChart<'_, '_>,
    pc: &PlanCertificate,
    axes: (&BoxAxis, &BoxAxis),
    boundary: &[[(f64, f64); 2]],
) -> DrawResult {
    let c = &pc.certificate;
    let (ax, ay) = axes;
    chart
        .draw_series(
            boundary
                .iter()
                .map(|s| PathElement::new(vec![s[0], s[1]], BLACK.stroke_width(2))),
        )?
        .label("stability boundary (max Re λ = 0)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    chart
        .draw_series(std::iter::once(PathElement::new(
            scaled_outline(axes, 1.0),
            series_colour(0).stroke_width(2),
        )))?
        .label("the box (k = 1)")
        .legend(|(x, y)| {
            PathElement::new(vec![(x, y), (x + 20, y)], series_colour(0).stroke_width(2))
        });
    chart
        .draw_series(std::iter::once(PathElement::new(
            scaled_outline(axes, c.lower),
            series_colour(2).stroke_width(2),
        )))?
        .label(format!("proven stable: k = {:.4}", c.lower))
        .legend(|(x, y)| {
            PathElement::new(vec![(x, y), (x + 20, y)], series_colour(2).stroke_width(2))
        });
    if let Some(x) = &c.counterexample {
        let (px, py) = (x.params[ax.param], x.params[ay.param]);
        chart
            .draw_series(std::iter::once(Cross::new(
                (px, py),
                7,
                series_colour(1).stroke_width(3),
            )))?
            .label(format!("counterexample: k = {:.4}", x.scale))
            .legend(|(x, y)| Cross::new((x + 10, y), 5, series_colour(1).stroke_width(3)));
    }
    Ok(())
}
