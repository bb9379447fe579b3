//! Eigenvalues in the complex plane: pole maps and Monte-Carlo clouds.
//!
//! Stability is read off the sign of the real parts, so the plot is real
//! part against imaginary part (both in 1/τ_D, dynamic time) with the axes through zero
//! drawn in. A pole map compares a few sets (passive, active, partially
//! blind); a pole cloud shows the scatter of the eigenvalues over random
//! parameter draws, subsampled deterministically so the PNG stays small and
//! reruns give the same picture.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::figures::{
    cell, csv_path, extent, linear_chart, padded_range, render_png, series_colour, write_csv,
    DrawResult, FigureError, LinearChart, Series, FIGURE_SIZE,
};

const RE_LABEL: &str = "real part (1/τ_D)";
const IM_LABEL: &str = "imaginary part (1/τ_D)";

/// Axis ranges covering the points and the origin, padded 5 %.
fn ranges(points: impl Iterator<Item = (f64, f64)> + Clone) -> ((f64, f64), (f64, f64)) {
    let with_zero =
        |e: Option<(f64, f64)>| e.map(|(lo, hi): (f64, f64)| (lo.min(0.0), hi.max(0.0)));
    let xr = padded_range(with_zero(extent(points.clone().map(|p| p.0))), false);
    let yr = padded_range(with_zero(extent(points.map(|p| p.1))), false);
    (xr, yr)
}

/// Draws axes (mesh, zero lines) on a pole chart and returns it.
fn pole_axes<'a, 'b>(
    root: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    title: &str,
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
) -> Result<LinearChart<'a, 'b>, Box<dyn std::error::Error + Send + Sync>> {
    let mut chart = linear_chart(root, title, (RE_LABEL, IM_LABEL), (x0, x1), (y0, y1))?;
    let axis = RGBColor(90, 90, 90).stroke_width(1);
    chart.draw_series([
        PathElement::new(vec![(x0, 0.0), (x1, 0.0)], axis),
        PathElement::new(vec![(0.0, y0), (0.0, y1)], axis),
    ])?;
    Ok(chart)
}

/// Pole map: each set of eigenvalues `(re, im)` as markers of its own
/// colour and shape, with a legend and the lines re = 0 and im = 0.
///
/// Non-finite points are skipped. Writes `path` (PNG) and `<stem>.csv`
/// with columns `set,re_per_tau_d,im_per_tau_d`, one row per drawn pole.
///
/// # Errors
/// [`FigureError::Io`] naming the file; [`FigureError::Draw`] from plotters.
pub fn pole_map(path: &Path, title: &str, sets: &[Series]) -> Result<(), FigureError> {
    let drawn: Vec<Vec<(f64, f64)>> = sets
        .iter()
        .map(|s| {
            s.points
                .iter()
                .copied()
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .collect()
        })
        .collect();
    let header = [
        "set".to_string(),
        "re_per_tau_d".to_string(),
        "im_per_tau_d".to_string(),
    ];
    crate::figures::write_series_csv(path, header, sets, &drawn)?;
    let (xr, yr) = ranges(drawn.iter().flatten().copied());

    render_png(path, FIGURE_SIZE, |root| -> DrawResult {
        let mut chart = pole_axes(root, title, xr, yr)?;
        let mut any_label = false;
        for (i, (s, pts)) in sets.iter().zip(&drawn).enumerate() {
            let colour = series_colour(i);
            let label = (!s.label.is_empty()).then_some(s.label.as_str());
            any_label |= label.is_some();
            // Shape cycles independently of colour: circle, cross, triangle.
            match i % 3 {
                0 => {
                    let ann = chart
                        .draw_series(pts.iter().map(|&p| Circle::new(p, 5, colour.filled())))?;
                    if let Some(l) = label {
                        ann.label(l)
                            .legend(move |(x, y)| Circle::new((x + 10, y), 5, colour.filled()));
                    }
                }
                1 => {
                    let style = colour.stroke_width(2);
                    let ann = chart.draw_series(pts.iter().map(|&p| Cross::new(p, 5, style)))?;
                    if let Some(l) = label {
                        ann.label(l)
                            .legend(move |(x, y)| Cross::new((x + 10, y), 5, style));
                    }
                }
                _ => {
                    let ann = chart.draw_series(
                        pts.iter()
                            .map(|&p| TriangleMarker::new(p, 6, colour.filled())),
                    )?;
                    if let Some(l) = label {
                        ann.label(l).legend(move |(x, y)| {
                            TriangleMarker::new((x + 10, y), 6, colour.filled())
                        });
                    }
                }
            }
        }
        if any_label {
            crate::figures::draw_legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
        }
        Ok(())
    })
}

/// Indices of a deterministic, evenly spread subsample: `k·n/m` for
/// k = 0 … m−1 (all indices when n ≤ m).
pub(crate) fn subsample_indices(n: usize, m: usize) -> Vec<usize> {
    if n <= m {
        return (0..n).collect();
    }
    (0..m)
        .map(|k| ((k as u128 * n as u128) / m as u128) as usize)
        .collect()
}

/// Pole cloud: Monte-Carlo eigenvalues `(re, im)` as small dots, with the
/// lines re = 0 and im = 0.
///
/// Non-finite points are dropped, then at most `max_points` are kept by a
/// deterministic even-stride subsample (index k·n/max_points), so the same
/// input always gives the same figure. Writes `path` (PNG) and
/// `<stem>.csv` with columns `re_per_tau_d,im_per_tau_d`, one row per drawn
/// point. The title should say how many points were drawn out of how many.
///
/// # Errors
/// [`FigureError::InvalidInput`] if `max_points` is 0;
/// [`FigureError::Io`] naming the file; [`FigureError::Draw`] from plotters.
pub fn pole_cloud(
    path: &Path,
    title: &str,
    points: &[(f64, f64)],
    max_points: usize,
) -> Result<(), FigureError> {
    if max_points == 0 {
        return Err(FigureError::InvalidInput {
            path: path.to_path_buf(),
            reason: "max_points is 0; pass at least 1 (e.g. 20000)".to_string(),
        });
    }
    let finite: Vec<(f64, f64)> = points
        .iter()
        .copied()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect();
    let drawn: Vec<(f64, f64)> = subsample_indices(finite.len(), max_points)
        .into_iter()
        .map(|i| finite[i])
        .collect();
    let header = vec!["re_per_tau_d".to_string(), "im_per_tau_d".to_string()];
    let rows: Vec<Vec<String>> = drawn.iter().map(|&(x, y)| vec![cell(x), cell(y)]).collect();
    write_csv(&csv_path(path), &header, &rows)?;
    let (xr, yr) = ranges(drawn.iter().copied());

    render_png(path, FIGURE_SIZE, |root| -> DrawResult {
        let mut chart = pole_axes(root, title, xr, yr)?;
        let colour = series_colour(0);
        chart.draw_series(drawn.iter().map(|&p| Circle::new(p, 1, colour.filled())))?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::test_util::{
        assert_no_temporaries, file_len, png_size, read_csv, unwritable,
    };

    #[test]
    fn pole_map_writes_png_and_csv() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("poles.png");
        let passive = Series::new(
            "passive",
            vec![(-0.5, 6.0), (-0.5, -6.0), (-2.0, 0.0), (f64::NAN, 1.0)],
        );
        let active = Series::new("active", vec![(-3.0, 4.0), (-3.0, -4.0)]);
        let blind = Series::new("partially blind", vec![(0.2, 9.0), (0.2, -9.0)]);
        pole_map(&path, "Closed-loop poles", &[passive, active, blind]).unwrap();
        assert_eq!(png_size(&path), FIGURE_SIZE);
        assert!(file_len(&path) < 200_000);
        let (header, rows) = read_csv(&dir.path().join("poles.csv"));
        assert_eq!(header, ["set", "re_per_tau_d", "im_per_tau_d"]);
        assert_eq!(rows.len(), 7);
        assert_no_temporaries(dir.path());
    }

    #[test]
    fn subsample_is_deterministic_and_spread() {
        assert_eq!(subsample_indices(5, 10), vec![0, 1, 2, 3, 4]);
        assert_eq!(subsample_indices(10, 5), vec![0, 2, 4, 6, 8]);
        let idx = subsample_indices(1_000_003, 1000);
        assert_eq!(idx.len(), 1000);
        assert!(idx.windows(2).all(|w| w[1] > w[0]));
        assert!(*idx.last().unwrap() >= 1_000_003 - 1001);
    }

    #[test]
    fn pole_cloud_subsamples() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cloud.png");
        // 50 000 points on a spiral, every 7th one NaN.
        let pts: Vec<(f64, f64)> = (0..50_000)
            .map(|k| {
                if k % 7 == 0 {
                    (f64::NAN, 0.0)
                } else {
                    let t = f64::from(k) * 1e-3;
                    (-1.0 + 0.02 * t * t.cos(), 5.0 + 0.1 * t * t.sin())
                }
            })
            .collect();
        pole_cloud(&path, "Monte-Carlo poles", &pts, 5000).unwrap();
        assert_eq!(png_size(&path), FIGURE_SIZE);
        assert!(file_len(&path) < 200_000, "{}", file_len(&path));
        let (_, rows) = read_csv(&dir.path().join("cloud.csv"));
        assert_eq!(rows.len(), 5000);
        // Fewer points than the cap: all finite ones are drawn.
        pole_cloud(&path, "few", &pts[..70], 5000).unwrap();
        let (_, rows) = read_csv(&dir.path().join("cloud.csv"));
        assert_eq!(rows.len(), 60);
        assert!(matches!(
            pole_cloud(&path, "none", &pts, 0),
            Err(FigureError::InvalidInput { .. })
        ));
    }

    #[test]
    fn unwritable_path_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let bad = unwritable(dir.path());
        assert!(matches!(
            pole_map(&bad, "t", &[]),
            Err(FigureError::Io { .. })
        ));
        assert!(matches!(
            pole_cloud(&bad, "t", &[(0.0, 1.0)], 10),
            Err(FigureError::Io { .. })
        ));
    }
}
