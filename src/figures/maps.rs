//! Heat maps of a metric over a two-parameter grid, with a contour.
//!
//! Parametric sweeps evaluate a metric (spectral abscissa, rms
//! acceleration) on grids of up to 512×512 points; the picture the report
//! needs is that metric in colour with the stability boundary (the level-0
//! contour of the spectral abscissa) drawn over it and the nominal design
//! marked. Cells are painted pixel by pixel (no per-cell drawing calls),
//! with the colour map quantised to [`COLOUR_LEVELS`] flat colours so the PNG
//! compresses well; points without a metric (NaN) are neutral grey and do
//! not stretch the colour scale. The contour is found by marching squares on
//! the grid.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::figures::ticks::Ticks;
use crate::figures::{
    cell, column_name, csv_path, label_font, render_png, tick_font, title_font, write_csv,
    DrawResult, FigureError, FIGURE_SIZE, X_LABELS, Y_LABELS,
};

/// A heat map's values: as drawn (colour scale and contour level, e.g. the
/// log10 of the quantity) and as written to its CSV (the quantity itself,
/// under column names given verbatim, with a note of how the cells were
/// reduced where they hold more than one point).
pub struct MapValues<'a> {
    /// Drawn values, row-major, x fastest.
    pub drawn: &'a [f64],
    /// The colour bar's label.
    pub label: &'a str,
    /// The CSV's values (same layout as `drawn`).
    pub data: &'a [f64],
    /// The CSV's x, y and value column names.
    pub columns: [String; 3],
    /// Written in a last column `reduced_over` of every row when given.
    pub reduced_over: Option<&'a str>,
}

impl<'a> MapValues<'a> {
    /// Values drawn and written as they are, the columns named after the
    /// labels ([`column_name`]).
    pub fn plain(values: &'a [f64], x_label: &str, y_label: &str, label: &'a str) -> MapValues<'a> {
        MapValues {
            drawn: values,
            label,
            data: values,
            columns: [
                column_name(x_label),
                column_name(y_label),
                column_name(label),
            ],
            reduced_over: None,
        }
    }
}

/// Number of flat colours the colour map is quantised to.
pub const COLOUR_LEVELS: usize = 48;

/// Colour of grid points without a value (NaN).
pub const NO_VALUE_GREY: RGBColor = RGBColor(175, 175, 175);

/// Width in pixels of the colour-bar strip on the right.
const BAR_STRIP: u32 = 140;

/// Viridis, sampled at 9 equally spaced stops.
const VIRIDIS: [(u8, u8, u8); 9] = [
    (68, 1, 84),
    (71, 44, 122),
    (59, 81, 139),
    (44, 113, 142),
    (33, 145, 140),
    (40, 174, 128),
    (94, 201, 98),
    (173, 220, 48),
    (253, 231, 37),
];

/// Colour map at t ∈ [0, 1] (clamped): piecewise-linear viridis.
pub fn colour_map(t: f64) -> RGBColor {
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let pos = t * (VIRIDIS.len() - 1) as f64;
    let k = (pos.floor() as usize).min(VIRIDIS.len() - 2);
    let frac = pos - k as f64;
    let lerp = |a: u8, b: u8| (f64::from(a) + frac * (f64::from(b) - f64::from(a))).round() as u8;
    let (a, b) = (VIRIDIS[k], VIRIDIS[k + 1]);
    RGBColor(lerp(a.0, b.0), lerp(a.1, b.1), lerp(a.2, b.2))
}

/// A linear colour scale over the finite values, quantised to
/// [`COLOUR_LEVELS`] levels.
#[derive(Debug, Clone, Copy)]
struct ColourScale {
    lo: f64,
    hi: f64,
    /// Every finite value is one (to rounding): all take the middle level.
    flat: bool,
}

impl ColourScale {
    /// The finite values' range; a range within rounding of one value (a
    /// metric that does not depend on the swept parameters, computed with
    /// ulp-level noise) is drawn as that constant, not as a colour ramp of
    /// the noise.
    fn from_values(values: &[f64]) -> ColourScale {
        let finite = values.iter().copied().filter(|v| v.is_finite());
        match crate::figures::extent(finite) {
            Some((lo, hi)) if hi - lo > 1e-12 * lo.abs().max(hi.abs()) => ColourScale {
                lo,
                hi,
                flat: false,
            },
            Some((lo, hi)) => {
                let v = 0.5 * (lo + hi);
                let pad = if v == 0.0 { 0.5 } else { 0.05 * v.abs() };
                ColourScale {
                    lo: v - pad,
                    hi: v + pad,
                    flat: true,
                }
            }
            None => ColourScale {
                lo: 0.0,
                hi: 1.0,
                flat: false,
            },
        }
    }

    /// Level index 0 … COLOUR_LEVELS−1 of a finite value.
    fn level(&self, v: f64) -> usize {
        if self.flat {
            return COLOUR_LEVELS / 2;
        }
        let t = (v - self.lo) / (self.hi - self.lo);
        ((t * COLOUR_LEVELS as f64).floor().max(0.0) as usize).min(COLOUR_LEVELS - 1)
    }

    fn level_colour(level: usize) -> RGBColor {
        colour_map((level as f64 + 0.5) / COLOUR_LEVELS as f64)
    }

    fn colour(&self, v: f64) -> RGBColor {
        if v.is_finite() {
            Self::level_colour(self.level(v))
        } else {
            NO_VALUE_GREY
        }
    }
}

/// One axis of the grid in plotting scale (log10 of the value if `log`).
struct Axis {
    log: bool,
    /// Grid coordinates in plotting scale.
    scaled: Vec<f64>,
    /// Cell edges in plotting scale (midpoints; half a step beyond the ends).
    edges: Vec<f64>,
}

impl Axis {
    fn new(values: &[f64], log: bool, name: &str, path: &Path) -> Result<Axis, FigureError> {
        let invalid = |reason: String| FigureError::InvalidInput {
            path: path.to_path_buf(),
            reason,
        };
        if values.is_empty() {
            return Err(invalid(format!("the {name} grid is empty")));
        }
        if values.iter().any(|v| !v.is_finite() || (log && *v <= 0.0)) {
            return Err(invalid(format!(
                "the {name} grid must be finite{}",
                if log {
                    " and positive for a log axis"
                } else {
                    ""
                }
            )));
        }
        if values.windows(2).any(|w| w[1] <= w[0]) {
            return Err(invalid(format!(
                "the {name} grid must be strictly increasing"
            )));
        }
        let scaled: Vec<f64> = values
            .iter()
            .map(|&v| if log { v.log10() } else { v })
            .collect();
        let n = scaled.len();
        let mut edges = Vec::with_capacity(n + 1);
        if n == 1 {
            let half = if log {
                0.1
            } else {
                (0.1 * scaled[0].abs()).max(0.5)
            };
            edges.push(scaled[0] - half);
            edges.push(scaled[0] + half);
        } else {
            edges.push(scaled[0] - 0.5 * (scaled[1] - scaled[0]));
            edges.extend(scaled.windows(2).map(|w| 0.5 * (w[0] + w[1])));
            edges.push(scaled[n - 1] + 0.5 * (scaled[n - 1] - scaled[n - 2]));
        }
        Ok(Axis { log, scaled, edges })
    }

    fn unscale(&self, s: f64) -> f64 {
        if self.log {
            10f64.powf(s)
        } else {
            s
        }
    }

    fn scale(&self, v: f64) -> f64 {
        if self.log {
            v.log10()
        } else {
            v
        }
    }

    /// Data range covered by the cells.
    fn range(&self) -> (f64, f64) {
        (
            self.unscale(self.edges[0]),
            self.unscale(self.edges[self.edges.len() - 1]),
        )
    }

    /// Cell index holding scaled coordinate `s` (clamped to the grid).
    fn cell_of(&self, s: f64) -> usize {
        let k = self.edges.partition_point(|&e| e <= s);
        k.saturating_sub(1).min(self.scaled.len() - 1)
    }
}

/// Marching squares on a grid: line segments where the field crosses
/// `level`, with crossings linearly interpolated along cell edges in the
/// coordinates given. `values[j·nx + i]` is the value at `(x[i], y[j])`.
///
/// A corner counts as above when `value > level`. Cells with a NaN corner
/// are skipped; the two saddle cases are resolved by the mean of the four
/// corners. Returns an empty list if `values.len() != x.len()·y.len()`.
pub fn contour_segments(x: &[f64], y: &[f64], values: &[f64], level: f64) -> Vec<[(f64, f64); 2]> {
    let (nx, ny) = (x.len(), y.len());
    if nx < 2 || ny < 2 || values.len() != nx * ny || !level.is_finite() {
        return Vec::new();
    }
    let v = |i: usize, j: usize| values[j * nx + i];
    let mut segments = Vec::new();
    for j in 0..ny - 1 {
        for i in 0..nx - 1 {
            let c = [v(i, j), v(i + 1, j), v(i + 1, j + 1), v(i, j + 1)];
            if c.iter().any(|c| c.is_nan()) {
                continue;
            }
            let above = c.map(|c| c > level);
            if above.iter().all(|&a| a) || above.iter().all(|&a| !a) {
                continue;
            }
            // Crossing on an edge from corner a to corner b, if any.
            let p = [
                (x[i], y[j]),
                (x[i + 1], y[j]),
                (x[i + 1], y[j + 1]),
                (x[i], y[j + 1]),
            ];
            let cross = |a: usize, b: usize| -> Option<(f64, f64)> {
                if above[a] == above[b] {
                    return None;
                }
                let t = (level - c[a]) / (c[b] - c[a]);
                Some((
                    p[a].0 + t * (p[b].0 - p[a].0),
                    p[a].1 + t * (p[b].1 - p[a].1),
                ))
            };
            // Edges: 0 bottom (0→1), 1 right (1→2), 2 top (3→2), 3 left (0→3).
            let e = [cross(0, 1), cross(1, 2), cross(3, 2), cross(0, 3)];
            let hits: Vec<usize> = (0..4).filter(|&k| e[k].is_some()).collect();
            let seg = |a: usize, b: usize| e[a].zip(e[b]).map(|(p, q)| [p, q]);
            if hits.len() == 2 {
                segments.extend(seg(hits[0], hits[1]));
            } else if hits.len() == 4 {
                let centre_above = c.iter().sum::<f64>() / 4.0 > level;
                if above[0] == centre_above {
                    // Corners 1 and 3 are cut off.
                    segments.extend(seg(0, 1));
                    segments.extend(seg(2, 3));
                } else {
                    // Corners 0 and 2 are cut off.
                    segments.extend(seg(3, 0));
                    segments.extend(seg(1, 2));
                }
            }
        }
    }
    segments
}

/// Heat map of `values` on the grid `x × y` (`values[j·x.len() + i]` at
/// `(x[i], y[j])`, x fastest), with a colour bar labelled `colour_label`.
///
/// Each grid point owns the cell between the midpoints to its neighbours
/// (in log scale on a log axis). NaN values are drawn grey
/// ([`NO_VALUE_GREY`]) and excluded from the colour scale, which spans the
/// finite values. `contour_level`, if given, draws the curve where the
/// values cross it (marching squares, see [`contour_segments`]; e.g. 0 for
/// the stability boundary of a spectral abscissa); `marker` draws a cross
/// at the nominal design if it lies on the map.
///
/// Writes `path` (PNG), `<stem>.csv` with one row per grid point, columns
/// `map.columns` and `reduced_over` if given (`map.data`; empty for NaN),
/// and, with a contour, `<stem>_contour.csv` with one row per contour
/// segment (`<x>_start, <y>_start, <x>_end, <y>_end`).
///
/// # Errors
/// [`FigureError::InvalidInput`] for an empty, non-increasing or
/// non-finite grid (non-positive on a log axis) or a `values` length other
/// than `x.len()·y.len()`; [`FigureError::Io`] naming the file;
/// [`FigureError::Draw`] from plotters.
// The argument list is the figure's specification; a builder would only
// rename it.
#[allow(clippy::too_many_arguments)]
pub fn heat_map(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    x: &[f64],
    y: &[f64],
    map: &MapValues<'_>,
    contour_level: Option<f64>,
    marker: Option<(f64, f64)>,
    log_x: bool,
    log_y: bool,
) -> Result<(), FigureError> {
    let (values, colour_label) = (map.drawn, map.label);
    let ax = Axis::new(x, log_x, "x", path)?;
    let ay = Axis::new(y, log_y, "y", path)?;
    if values.len() != x.len() * y.len() || map.data.len() != values.len() {
        return Err(FigureError::InvalidInput {
            path: path.to_path_buf(),
            reason: format!(
                "{} values for a {}×{} grid; pass x.len()·y.len() = {} (row-major, x fastest)",
                values.len(),
                x.len(),
                y.len(),
                x.len() * y.len()
            ),
        });
    }

    let [xc, yc, _] = map.columns.clone();
    let mut header = map.columns.to_vec();
    header.extend(map.reduced_over.map(|_| "reduced_over".to_string()));
    let mut rows = Vec::with_capacity(values.len());
    for (j, &yj) in y.iter().enumerate() {
        for (i, &xi) in x.iter().enumerate() {
            let mut row = vec![cell(xi), cell(yj), cell(map.data[j * x.len() + i])];
            row.extend(map.reduced_over.map(str::to_string));
            rows.push(row);
        }
    }
    write_csv(&csv_path(path), &header, &rows)?;
    drop(rows);

    // Contour in plotting scale (so it follows the drawn cells on log
    // axes), then back to data coordinates.
    let contour: Vec<[(f64, f64); 2]> = match contour_level {
        Some(level) => contour_segments(&ax.scaled, &ay.scaled, values, level)
            .into_iter()
            .map(|s| s.map(|(u, v)| (ax.unscale(u), ay.unscale(v))))
            .collect(),
        None => Vec::new(),
    };
    if contour_level.is_some() {
        let contour_path = path.with_file_name(format!(
            "{}_contour.csv",
            path.file_stem()
                .map_or("figure".into(), |s| s.to_string_lossy())
        ));
        let header = vec![
            format!("{xc}_start"),
            format!("{yc}_start"),
            format!("{xc}_end"),
            format!("{yc}_end"),
        ];
        let rows: Vec<Vec<String>> = contour
            .iter()
            .map(|[(a, b), (c, d)]| vec![cell(*a), cell(*b), cell(*c), cell(*d)])
            .collect();
        write_csv(&contour_path, &header, &rows)?;
    }

    let scale = ColourScale::from_values(values);
    let spec = MapSpec {
        title,
        x_label,
        y_label,
        colour_label,
        ax: &ax,
        ay: &ay,
        values,
        scale,
        contour: &contour,
        marker,
        any_nan: values.iter().any(|v| !v.is_finite()),
    };
    render_png(path, FIGURE_SIZE, |root| draw_map(root, &spec))
}

/// Everything the drawing needs, independent of the axis types.
struct MapSpec<'a> {
    title: &'a str,
    x_label: &'a str,
    y_label: &'a str,
    colour_label: &'a str,
    ax: &'a Axis,
    ay: &'a Axis,
    values: &'a [f64],
    scale: ColourScale,
    contour: &'a [[(f64, f64); 2]],
    marker: Option<(f64, f64)>,
    any_nan: bool,
}

/// The ticks of a map axis over `[lo, hi]`, log or linear.
fn axis_ticks(a: &Axis, max_labels: usize) -> Ticks {
    let (lo, hi) = a.range();
    match a.log {
        true => Ticks::log(lo, hi, max_labels),
        false => Ticks::linear(lo, hi, max_labels),
    }
}

/// Draws the map: the cells, the contour, the nominal's cross, the colour bar.
fn draw_map(root: &DrawingArea<BitMapBackend<'_>, Shift>, spec: &MapSpec<'_>) -> DrawResult {
    let (main, bar) = root.split_horizontally(FIGURE_SIZE.0 - BAR_STRIP);
    let (xt, yt) = (axis_ticks(spec.ax, X_LABELS), axis_ticks(spec.ay, Y_LABELS));
    let ((x0, x1), (y0, y1)) = (spec.ax.range(), spec.ay.range());
    let mut chart = ChartBuilder::on(&main)
        .caption(spec.title, title_font())
        .margin(15)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d(xt.axis(x0, x1, spec.ax.log), yt.axis(y0, y1, spec.ay.log))?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(spec.x_label)
        .y_desc(spec.y_label)
        .axis_desc_style(label_font())
        .label_style(tick_font())
        .x_label_formatter(&|v| xt.label(*v))
        .y_label_formatter(&|v| yt.label(*v))
        .draw()?;

    // Paint the cells pixel by pixel: each pixel centre maps (linearly in
    // plotting scale) to a grid cell.
    let plot = chart.plotting_area().strip_coord_spec();
    let (w, h) = plot.dim_in_pixel();
    let (ex, ey) = (&spec.ax.edges, &spec.ay.edges);
    let (ux0, ux1) = (ex[0], ex[ex.len() - 1]);
    let (uy0, uy1) = (ey[0], ey[ey.len() - 1]);
    let nx = spec.ax.scaled.len();
    let columns: Vec<usize> = (0..w)
        .map(|i| {
            spec.ax
                .cell_of(ux0 + (f64::from(i) + 0.5) / f64::from(w) * (ux1 - ux0))
        })
        .collect();
    for jp in 0..h {
        let v = uy1 - (f64::from(jp) + 0.5) / f64::from(h) * (uy1 - uy0);
        let row = spec.ay.cell_of(v);
        for (ip, &col) in columns.iter().enumerate() {
            let colour = spec.scale.colour(spec.values[row * nx + col]);
            plot.draw_pixel((ip as i32, jp as i32), &colour)?;
        }
    }

    // Contour: white underlay, black line.
    for (style_colour, width) in [(WHITE, 4), (BLACK, 2)] {
        chart.draw_series(
            spec.contour
                .iter()
                .map(|s| PathElement::new(s.to_vec(), style_colour.stroke_width(width))),
        )?;
    }

    // Nominal design: a cross, white-outlined, if it lies on the map.
    if let Some((mx, my)) = spec.marker {
        let inside = |a: &Axis, v: f64| {
            v.is_finite()
                && (!a.log || v > 0.0)
                && a.scale(v) >= a.edges[0]
                && a.scale(v) <= a.edges[a.edges.len() - 1]
        };
        if inside(spec.ax, mx) && inside(spec.ay, my) {
            chart.draw_series([
                Cross::new((mx, my), 9, WHITE.stroke_width(5)),
                Cross::new((mx, my), 9, BLACK.stroke_width(2)),
            ])?;
        }
    }

    draw_colour_bar(&bar, spec)
}

/// The colour bar: one flat rectangle per colour level, value ticks on the
/// right, the label above, and a grey "no value" swatch if needed.
fn draw_colour_bar(bar: &DrawingArea<BitMapBackend<'_>, Shift>, spec: &MapSpec<'_>) -> DrawResult {
    let s = spec.scale;
    let bar_ticks = Ticks::linear(s.lo, s.hi, 10);
    let mut chart = ChartBuilder::on(bar)
        .margin_top(70)
        .margin_bottom(90)
        .margin_left(10)
        .margin_right(5)
        .set_label_area_size(LabelAreaPosition::Left, 0)
        .set_label_area_size(LabelAreaPosition::Right, 70)
        .build_cartesian_2d(0.0..1.0, bar_ticks.axis(s.lo, s.hi, false))?;
    chart
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .label_style(tick_font())
        .y_label_formatter(&|v| bar_ticks.label(*v))
        .draw()?;
    let step = (s.hi - s.lo) / COLOUR_LEVELS as f64;
    chart.draw_series((0..COLOUR_LEVELS).map(|k| {
        let lo = s.lo + step * k as f64;
        Rectangle::new(
            [(0.0, lo), (1.0, lo + step)],
            ColourScale::level_colour(k).filled(),
        )
    }))?;
    // Label above the bar, wrapped at spaces to fit the strip.
    let font = label_font();
    let mut lines: Vec<String> = Vec::new();
    for word in spec.colour_label.split_whitespace() {
        match lines.last_mut() {
            Some(line) if line.len() + word.len() < 14 => {
                line.push(' ');
                line.push_str(word);
            }
            _ => lines.push(word.to_string()),
        }
    }
    for (k, line) in lines.iter().take(3).enumerate() {
        bar.draw_text(line, &font, (8, 12 + 18 * k as i32))?;
    }
    if spec.any_nan {
        let (_, h) = bar.dim_in_pixel();
        let y = h as i32 - 60;
        bar.draw(&Rectangle::new(
            [(10, y), (30, y + 16)],
            NO_VALUE_GREY.filled(),
        ))?;
        bar.draw_text("no value", &tick_font(), (36, y + 1))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::test_util::{
        assert_no_temporaries, file_len, png_size, read_csv, unwritable,
    };

    fn linspace(a: f64, b: f64, n: usize) -> Vec<f64> {
        (0..n)
            .map(|k| a + (b - a) * k as f64 / (n - 1) as f64)
            .collect()
    }

    fn field(x: &[f64], y: &[f64], f: impl Fn(f64, f64) -> f64) -> Vec<f64> {
        y.iter()
            .flat_map(|&yj| x.iter().map(move |&xi| (xi, yj)))
            .map(|(a, b)| f(a, b))
            .collect()
    }

    #[test]
    fn marching_squares_finds_the_unit_circle() {
        let x = linspace(-2.0, 2.0, 81);
        let y = linspace(-1.7, 1.9, 73);
        let v = field(&x, &y, |a, b| a * a + b * b - 1.0);
        let segs = contour_segments(&x, &y, &v, 0.0);
        assert!(segs.len() > 50);
        let mut length = 0.0;
        let mut octants = [false; 8];
        for [p, q] in &segs {
            for (a, b) in [p, q] {
                let r = (a * a + b * b).sqrt();
                // Linear interpolation of r² − 1 along an edge of 0.05: the
                // error in r is below h²/8 ≈ 3e-4.
                assert!((r - 1.0).abs() < 1e-3, "point ({a}, {b}) at r = {r}");
                let angle = b.atan2(*a) + std::f64::consts::PI;
                octants[((angle / (std::f64::consts::PI / 4.0)) as usize).min(7)] = true;
            }
            length += ((q.0 - p.0).powi(2) + (q.1 - p.1).powi(2)).sqrt();
        }
        assert!(octants.iter().all(|&o| o), "contour covers every octant");
        // A polygon inscribed in the circle: perimeter just under 2π.
        let two_pi = 2.0 * std::f64::consts::PI;
        assert!(
            length < two_pi && length > 0.999 * two_pi,
            "length {length}"
        );
    }

    #[test]
    fn marching_squares_skips_nan_and_handles_saddles() {
        // A saddle x·y = 0.1 on a 2×2 grid: four crossings, two segments.
        let x = [-1.0, 1.0];
        let y = [-1.0, 1.0];
        let v = field(&x, &y, |a, b| a * b);
        let segs = contour_segments(&x, &y, &v, 0.1);
        assert_eq!(segs.len(), 2);
        // Mean is 0 < 0.1: the above corners (−1,−1) and (1,1) are cut off,
        // so each segment stays in one quadrant of the sign of x·y > 0.
        for [p, q] in segs {
            assert!(p.0 * q.0 > 0.0 && p.1 * q.1 >= 0.0, "{p:?} {q:?}");
        }
        let v = [f64::NAN, 1.0, -1.0, 1.0];
        assert!(contour_segments(&x, &y, &v, 0.0).is_empty());
        assert!(contour_segments(&x, &y, &[1.0], 0.0).is_empty());
    }

    #[test]
    fn heat_map_writes_png_and_csvs() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("map.png");
        let x = linspace(-2.0, 2.0, 512);
        let y = linspace(-1.5, 1.5, 512);
        let mut v = field(&x, &y, |a, b| a * a + b * b - 1.0);
        // A NaN corner region (no metric there).
        for j in 0..40 {
            for i in 0..40 {
                v[j * 512 + i] = f64::NAN;
            }
        }
        heat_map(
            &path,
            "Spectral abscissa",
            "winglet stiffness k (N/m)",
            "damping c (N·s/m)",
            &x,
            &y,
            &MapValues::plain(
                &v,
                "winglet stiffness k (N/m)",
                "damping c (N·s/m)",
                "max Re λ (1/s)",
            ),
            Some(0.0),
            Some((0.3, -0.2)),
            false,
            false,
        )
        .unwrap();
        assert_eq!(png_size(&path), FIGURE_SIZE);
        assert!(
            file_len(&path) < 300_000,
            "PNG is {} bytes",
            file_len(&path)
        );
        let (header, rows) = read_csv(&dir.path().join("map.csv"));
        assert_eq!(
            header,
            [
                "winglet_stiffness_k_n_per_m",
                "damping_c_n_s_per_m",
                "max_re_lambda_1_per_s"
            ]
        );
        assert_eq!(rows.len(), 512 * 512);
        assert_eq!(rows[0][2], "");
        // Row-major, x fastest.
        assert_eq!(rows[1][0].parse::<f64>().unwrap(), x[1]);
        assert_eq!(rows[512][1].parse::<f64>().unwrap(), y[1]);
        let (_, contour) = read_csv(&dir.path().join("map_contour.csv"));
        assert!(contour.len() > 500);
        assert_no_temporaries(dir.path());
    }

    #[test]
    fn log_axes_and_all_nan() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("logmap.png");
        let x: Vec<f64> = (0..64)
            .map(|k| 10f64.powf(-1.0 + 3.0 * k as f64 / 63.0))
            .collect();
        let y: Vec<f64> = (0..48).map(|k| 10f64.powf(k as f64 / 47.0)).collect();
        let v = field(&x, &y, |a, b| (a * b).log10());
        heat_map(
            &path,
            "log",
            "k (N/m)",
            "c (N·s/m)",
            &x,
            &y,
            &MapValues::plain(&v, "k (N/m)", "c (N·s/m)", "log10 kc"),
            Some(0.5),
            Some((1.0, 3.0)),
            true,
            true,
        )
        .unwrap();
        assert_eq!(png_size(&path), FIGURE_SIZE);
        // On log axes the contour log10(x·y) = 0.5 is x·y = 10^0.5,
        // interpolated in log coordinates: exact up to rounding.
        let (_, contour) = read_csv(&dir.path().join("logmap_contour.csv"));
        assert!(!contour.is_empty());
        for r in contour {
            let (a, b): (f64, f64) = (r[0].parse().unwrap(), r[1].parse().unwrap());
            assert!(((a * b).log10() - 0.5).abs() < 1e-9);
        }
        let nan = vec![f64::NAN; 64 * 48];
        heat_map(
            &path,
            "none",
            "k",
            "c",
            &x,
            &y,
            &MapValues::plain(&nan, "k", "c", "v"),
            Some(0.0),
            None,
            true,
            false,
        )
        .unwrap();
    }

    #[test]
    fn bad_input_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.png");
        let x = [1.0, 2.0];
        let y = [1.0, 2.0, 3.0];
        let err = heat_map(
            &p,
            "t",
            "x",
            "y",
            &x,
            &y,
            &MapValues::plain(&[0.0; 5], "x", "y", "v"),
            None,
            None,
            false,
            false,
        )
        .unwrap_err();
        assert!(matches!(err, FigureError::InvalidInput { .. }), "{err:?}");
        let err = heat_map(
            &p,
            "t",
            "x",
            "y",
            &[2.0, 1.0],
            &y,
            &MapValues::plain(&[0.0; 6], "x", "y", "v"),
            None,
            None,
            false,
            false,
        )
        .unwrap_err();
        assert!(matches!(err, FigureError::InvalidInput { .. }));
        let err = heat_map(
            &p,
            "t",
            "x",
            "y",
            &[0.0, 1.0],
            &y,
            &MapValues::plain(&[0.0; 6], "x", "y", "v"),
            None,
            None,
            true,
            false,
        )
        .unwrap_err();
        assert!(matches!(err, FigureError::InvalidInput { .. }));
        let err = heat_map(
            &unwritable(dir.path()),
            "t",
            "x",
            "y",
            &x,
            &y,
            &MapValues::plain(&[0.0; 6], "x", "y", "v"),
            None,
            None,
            false,
            false,
        )
        .unwrap_err();
        assert!(matches!(err, FigureError::Io { .. }), "{err:?}");
    }

    #[test]
    fn a_range_within_rounding_is_one_colour() {
        // A damping ratio that does not depend on the grid, off by an ulp or
        // two from point to point: one colour, not a ramp of the noise.
        let v = [
            0.20794739927662187,
            0.20794739927662195,
            0.20794739927662198,
        ];
        let s = ColourScale::from_values(&v);
        assert!(s.lo < v[0] && v[2] < s.hi);
        let levels: Vec<usize> = v.iter().map(|&x| s.level(x)).collect();
        assert!(levels.iter().all(|&l| l == levels[0]), "{levels:?}");
        // A real range of 1e-9 relative still spreads over the scale.
        let w = [1.0, 1.0 + 1e-9];
        let s = ColourScale::from_values(&w);
        assert_eq!((s.level(w[0]), s.level(w[1])), (0, COLOUR_LEVELS - 1));
    }

    #[test]
    fn colour_scale_ignores_nan() {
        let s = ColourScale::from_values(&[f64::NAN, -1.0, 3.0, f64::INFINITY]);
        assert_eq!((s.lo, s.hi), (-1.0, 3.0));
        assert_eq!(s.level(-1.0), 0);
        assert_eq!(s.level(3.0), COLOUR_LEVELS - 1);
        assert_eq!(s.colour(f64::NAN), NO_VALUE_GREY);
        assert_eq!(colour_map(0.0), RGBColor(68, 1, 84));
        assert_eq!(colour_map(1.0), RGBColor(253, 231, 37));
    }
}
