//! `design robust --pareto K1,K2,...`: what robustness costs. For each scale
//! K the sweep file's box scaled by K about the nominal, the robust design
//! over that box (`robust::robust_design`, the chosen method) and the
//! baseline, each with its certified nominal and worst-case cost and whether
//! the box is proven stable; a CSV of those numbers (units in the column
//! names) and a PNG of nominal and certified worst-case cost against K for
//! both designs.
use std::path::Path;

use plotters::prelude::*;

use crate::figures::{
    csv_path, draw_lines_with_legend, extent, linear_chart, padded_range, render_png, write_csv,
    FigureError, Series, FIGURE_SIZE,
};
use crate::robust::design_plant::DesignPlant;
use crate::robust::robust_design::{
    assess, design_box, design_robust_batched, Assessment, DesignOptions, DesignReport,
};
use crate::robust::RobustError;
use crate::sweep::plan::{Plan, Points};
use crate::sweep::run::Backend;

/// One scale of the trade-off.
#[derive(Debug)]
pub struct ParetoPoint {
    pub scale: f64,
    /// The robust design's report, or why there is none at this scale (an
    /// infeasible LMI, no start made stable).
    pub robust: Result<Box<DesignReport>, String>,
    pub baseline: Assessment,
}

/// `plan` with every axis's range scaled by `k` about the nominal.
pub fn scaled_plan(plan: &Plan, k: f64) -> Result<Plan, RobustError> {
    if !(k.is_finite() && k >= 0.0) {
        return Err(RobustError::BadInput(format!(
            "--pareto {k}: each scale must be a finite number >= 0 (x the box about the nominal), e.g. 0.5,1,1.5"
        )));
    }
    let mut p = plan.clone();
    let nominal = plan.family.nominal();
    let Points::Grid(axes) = &mut p.points else {
        return Err(RobustError::BadInput(format!(
            "{}: --pareto scales a grid sweep file's box ([[axis]] entries); this one draws [samples]",
            plan.source
        )));
    };
    for a in axes.iter_mut().filter(|a| a.grid.steps > 1) {
        let x0 = nominal[a.grid.param];
        a.grid.lo = x0 + k * (a.grid.lo - x0);
        a.grid.hi = x0 + k * (a.grid.hi - x0);
    }
    Ok(p)
}

/// The robust design and the baseline at each scale (module doc).
pub fn design_pareto(
    plan: &Plan,
    opts: &DesignOptions,
    scales: &[f64],
    mut batch: Option<&mut Backend>,
    progress: &mut dyn FnMut(&str),
) -> Result<Vec<ParetoPoint>, RobustError> {
    let mut out = Vec::new();
    for &k in scales {
        let pk = scaled_plan(plan, k)?;
        let mut say = |s: &str| progress(&format!("scale {k}: {s}"));
        let point = match design_robust_batched(&pk, opts, batch.as_deref_mut(), &mut say) {
            Ok(r) => ParetoPoint {
                scale: k,
                baseline: r.baseline.clone(),
                robust: Ok(Box::new(r)),
            },
            Err(e @ (RobustError::NoCommonLyapunov(_) | RobustError::BadInput(_))) => {
                let plant = DesignPlant::new(&pk.family, &pk.source)?;
                let (nominal, axes) = design_box(&pk)?;
                say("certifying the baseline design");
                let baseline = assess(
                    &pk,
                    &plant,
                    &plant.baseline,
                    &nominal,
                    &axes,
                    opts,
                    &mut say,
                )?;
                ParetoPoint {
                    scale: k,
                    robust: Err(e.to_string()),
                    baseline,
                }
            }
            Err(e) => return Err(e),
        };
        out.push(point);
    }
    Ok(out)
}

/// (nominal, lower, upper) of a design's certified cost (nominal from the
/// direct check where the box is not certified).
fn cost_triple(a: &Assessment) -> [Option<f64>; 3] {
    match &a.cost {
        Some(c) => [Some(c.nominal), Some(c.lower), c.upper],
        None => [a.check.nominal_cost, None, None],
    }
}

/// A short unit for column names ("nondimensional", else the unit as is).
fn short_unit(unit: &str) -> &str {
    if unit.starts_with("nondimensional") {
        "nondimensional"
    } else if unit.contains("[lqr]") {
        "lqr units"
    } else {
        unit
    }
}

/// The CSV's columns (module doc): the scale, then for the robust design and
/// the baseline the cost's nominal, certified worst-case lower and upper
/// bound, and whether the box is proven stable.
pub fn pareto_header(unit: &str) -> Vec<String> {
    let u = short_unit(unit);
    let mut h = vec!["scale (x the box about the nominal)".to_string()];
    for d in ["robust", "baseline"] {
        for what in [
            "nominal cost",
            "worst-case cost lower",
            "worst-case cost upper",
        ] {
            h.push(format!("{d} {what} ({u})"));
        }
        h.push(format!(
            "{d} stable for all (1 proven, 0 not, empty undecided)"
        ));
    }
    h
}

fn cell(v: Option<f64>) -> String {
    v.map_or(String::new(), |x| format!("{x}"))
}

fn stable_cell(a: Option<&Assessment>) -> String {
    match a.and_then(|a| a.stable_for_all) {
        Some(true) => "1".into(),
        Some(false) => "0".into(),
        None => String::new(),
    }
}

/// `<png>` and its CSV beside it (module doc).
pub fn pareto_figure(
    png: &Path,
    title: &str,
    unit: &str,
    points: &[ParetoPoint],
) -> Result<(), FigureError> {
    let rows: Vec<Vec<String>> = points
        .iter()
        .map(|p| {
            let robust = p.robust.as_ref().ok().map(|r| &r.robust);
            let mut row = vec![format!("{}", p.scale)];
            let rc = robust.map_or([None; 3], cost_triple);
            row.extend(rc.iter().map(|v| cell(*v)));
            row.push(stable_cell(robust));
            row.extend(cost_triple(&p.baseline).iter().map(|v| cell(*v)));
            row.push(stable_cell(Some(&p.baseline)));
            row
        })
        .collect();
    write_csv(&csv_path(png), &pareto_header(unit), &rows)?;
    let curve = |label: &str, pick: &dyn Fn(&ParetoPoint) -> Option<f64>| {
        Series::new(
            label,
            points
                .iter()
                .filter_map(|p| pick(p).map(|y| (p.scale, y)))
                .filter(|(_, y)| y.is_finite())
                .collect(),
        )
    };
    let robust_cost = |p: &ParetoPoint, i: usize| {
        p.robust
            .as_ref()
            .ok()
            .and_then(|r| cost_triple(&r.robust)[i])
    };
    let series = [
        curve("robust design: nominal", &|p| robust_cost(p, 0)),
        curve("robust design: certified worst case", &|p| {
            robust_cost(p, 2)
        }),
        curve("baseline: nominal", &|p| cost_triple(&p.baseline)[0]),
        curve("baseline: certified worst case", &|p| {
            cost_triple(&p.baseline)[2]
        }),
    ];
    let drawn: Vec<Vec<(f64, f64)>> = series.iter().map(|s| s.points.clone()).collect();
    let (x0, x1) = padded_range(extent(points.iter().map(|p| p.scale)), false);
    let (y0, y1) = padded_range(extent(drawn.iter().flatten().map(|p| p.1)), false);
    // Room above the data for the legend (upper right).
    let y1 = y1 + 0.4 * (y1 - y0);
    let y_label = format!("cost ({})", short_unit(unit));
    render_png(png, FIGURE_SIZE, |root| {
        let mut chart = linear_chart(
            root,
            &format!("{title}: cost against the box's scale"),
            ("box scale (x the half-widths about the nominal)", &y_label),
            (x0, x1),
            (y0, y1),
        )?;
        for (i, d) in drawn.iter().enumerate() {
            chart.draw_series(d.iter().map(|&(x, y)| {
                Circle::new((x, y), 4, crate::figures::series_colour(i).filled())
            }))?;
        }
        draw_lines_with_legend(&mut chart, &series, &drawn)
    })
}
