//! Time histories on linear axes.
//!
//! Initial-condition responses (heave, pitch, winglet deflections after a
//! disturbance) are compared by eye for decay and overshoot, several
//! signals on one set of axes with a legend. Signals of different units
//! share the axis, so each series label should carry its unit.

use std::path::Path;

use plotters::prelude::*;

use crate::figures::{
    column_name, draw_lines_with_legend, extent, linear_chart, padded_range, render_png,
    FigureError, Series, FIGURE_SIZE,
};

/// Label of the shared y axis (the units are in the legend).
const Y_LABEL: &str = "response (units in legend)";

/// Time-history plot: each series as a line on linear axes, with a legend.
///
/// Put the unit of each signal in its label ("heave (m)", "pitch (rad)")
/// and the time unit in `x_label` ("time (s)"). Non-finite points are
/// skipped. Writes `path` (PNG) and `<stem>.csv` with columns
/// `series,<x column>,value`, one row per drawn point.
///
/// # Errors
/// [`FigureError::Io`] naming the file; [`FigureError::Draw`] from plotters.
pub fn time_history(
    path: &Path,
    title: &str,
    x_label: &str,
    series: &[Series],
) -> Result<(), FigureError> {
    let drawn: Vec<Vec<(f64, f64)>> = series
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
        "series".to_string(),
        column_name(x_label),
        "value".to_string(),
    ];
    crate::figures::write_series_csv(path, header, series, &drawn)?;

    let (x0, x1) = match extent(drawn.iter().flatten().map(|p| p.0)) {
        // Time axes start where the data start: no left margin.
        Some((lo, hi)) if hi > lo => (lo, hi),
        other => padded_range(other, false),
    };
    let (y0, y1) = padded_range(extent(drawn.iter().flatten().map(|p| p.1)), false);

    render_png(path, FIGURE_SIZE, |root| {
        let mut chart = linear_chart(root, title, (x_label, Y_LABEL), (x0, x1), (y0, y1))?;
        if y0 < 0.0 && y1 > 0.0 {
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(x0, 0.0), (x1, 0.0)],
                RGBColor(160, 160, 160).stroke_width(1),
            )))?;
        }
        draw_lines_with_legend(&mut chart, series, &drawn)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::test_util::{
        assert_no_temporaries, file_len, png_size, read_csv, unwritable,
    };

    #[test]
    fn writes_history_and_csv() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("history.png");
        let t: Vec<f64> = (0..=500).map(|k| f64::from(k) * 0.01).collect();
        let heave = Series::new(
            "heave (m)",
            t.iter()
                .map(|&t| (t, 0.1 * (-0.8 * t).exp() * (6.0 * t).cos()))
                .collect(),
        );
        let pitch = Series::new(
            "pitch (rad)",
            t.iter()
                .map(|&t| (t, 0.05 * (-0.3 * t).exp() * (3.0 * t).sin()))
                .collect(),
        );
        time_history(
            &path,
            "Response to a 0.1 m heave offset",
            "time (s)",
            &[heave, pitch],
        )
        .unwrap();
        assert_eq!(png_size(&path), FIGURE_SIZE);
        assert!(file_len(&path) < 200_000);
        let (header, rows) = read_csv(&dir.path().join("history.csv"));
        assert_eq!(header, ["series", "time_s", "value"]);
        assert_eq!(rows.len(), 1002);
        assert_no_temporaries(dir.path());
    }

    #[test]
    fn unwritable_path_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let err = time_history(&unwritable(dir.path()), "t", "time (s)", &[]).unwrap_err();
        assert!(matches!(err, FigureError::Io { .. }), "{err:?}");
    }
}
