//! Power spectral densities on log–log axes.
//!
//! The report's ride-quality figures are acceleration PSDs against
//! frequency over several decades, for several suspensions or body points
//! at once; a log–log plot is the only readable form. Non-positive values
//! cannot be drawn on a log axis and are skipped (also from the CSV, which
//! holds exactly what was drawn).

use std::path::Path;

use plotters::prelude::*;

use crate::figures::ticks::Ticks;
pub use crate::figures::Series;
use crate::figures::{
    column_name, draw_lines_with_legend, extent, label_font, padded_range, render_png, tick_font,
    title_font, FigureError, FIGURE_SIZE, GRID_GREY, X_LABELS, Y_LABELS,
};

/// Points of a series that can be drawn on log–log axes (finite, > 0).
pub(crate) fn positive_points(s: &Series) -> Vec<(f64, f64)> {
    s.points
        .iter()
        .copied()
        .filter(|&(x, y)| x.is_finite() && y.is_finite() && x > 0.0 && y > 0.0)
        .collect()
}

/// PSD plot: each series as a line on log x and log y axes, with a legend.
///
/// Writes `path` (PNG, [`FIGURE_SIZE`]) and `<stem>.csv` with columns
/// `series,<x column>,<y column>` (column names from the axis labels, e.g.
/// "PSD (g²/Hz)" → `psd_g2_per_hz`), one row per drawn point. Points with
/// x ≤ 0, y ≤ 0 or non-finite are skipped. Put units in the labels, e.g.
/// `x_label = "frequency (Hz)"`, `y_label = "PSD (g²/Hz)"`.
///
/// # Errors
/// [`FigureError::Io`] naming the file if it cannot be written;
/// [`FigureError::Draw`] if plotters fails.
pub fn psd_plot(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<(), FigureError> {
    let drawn: Vec<Vec<(f64, f64)>> = series.iter().map(positive_points).collect();

    let header = [
        "series".to_string(),
        column_name(x_label),
        column_name(y_label),
    ];
    crate::figures::write_series_csv(path, header, series, &drawn)?;

    let (x0, x1) = padded_range(extent(drawn.iter().flatten().map(|p| p.0)), true);
    let (y0, y1) = padded_range(extent(drawn.iter().flatten().map(|p| p.1)), true);

    render_png(path, FIGURE_SIZE, |root| {
        let (xt, yt) = (Ticks::log(x0, x1, X_LABELS), Ticks::log(y0, y1, Y_LABELS));
        let mut chart = ChartBuilder::on(root)
            .caption(title, title_font())
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(80)
            .build_cartesian_2d(xt.axis(x0, x1, true), yt.axis(y0, y1, true))?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .axis_desc_style(label_font())
            .label_style(tick_font())
            .x_label_formatter(&|v| xt.label(*v))
            .y_label_formatter(&|v| yt.label(*v))
            .light_line_style(RGBColor(242, 242, 242))
            .bold_line_style(GRID_GREY)
            .draw()?;
        draw_lines_with_legend(&mut chart, series, &drawn)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::test_util::{
        assert_no_temporaries, file_len, png_size, read_csv, unwritable,
    };

    fn resonance(f: f64) -> f64 {
        let r = f / 1.5;
        1e-3 / ((1.0 - r * r).powi(2) + (0.1 * r).powi(2))
    }

    #[test]
    fn writes_png_and_csv_of_drawn_points() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("psd.png");
        let freqs: Vec<f64> = (0..400)
            .map(|k| 0.01 * 10f64.powf(k as f64 / 100.0))
            .collect();
        let a = Series::new("cg", freqs.iter().map(|&f| (f, resonance(f))).collect());
        // 3 points that cannot be drawn on log axes: skipped.
        let mut pts: Vec<(f64, f64)> = freqs.iter().map(|&f| (f, 0.5 * resonance(f))).collect();
        pts.push((0.0, 1.0));
        pts.push((1.0, -1.0));
        pts.push((2.0, f64::NAN));
        let b = Series::new("front, x = 10 m", pts);
        psd_plot(
            &path,
            "Heave acceleration PSD",
            "frequency (Hz)",
            "PSD (g²/Hz)",
            &[a, b],
        )
        .unwrap();
        assert_eq!(png_size(&path), FIGURE_SIZE);
        assert!(
            file_len(&path) < 200_000,
            "PNG is {} bytes",
            file_len(&path)
        );
        let (header, rows) = read_csv(&dir.path().join("psd.csv"));
        assert_eq!(header, ["series", "frequency_hz", "psd_g2_per_hz"]);
        assert_eq!(rows.len(), 800);
        // The comma in a label survives the round trip.
        assert_eq!(rows[400][0], "front, x = 10 m");
        let f: f64 = rows[1][1].parse().unwrap();
        assert_eq!(f, freqs[1]);
        assert_no_temporaries(dir.path());
    }

    #[test]
    fn empty_series_still_draw() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("empty.png");
        psd_plot(&path, "nothing", "f (Hz)", "G", &[Series::new("", vec![])]).unwrap();
        assert_eq!(png_size(&path), FIGURE_SIZE);
        let (_, rows) = read_csv(&dir.path().join("empty.csv"));
        assert!(rows.is_empty());
    }

    #[test]
    fn unwritable_path_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let bad = unwritable(dir.path());
        let s = Series::new("a", vec![(1.0, 1.0), (2.0, 2.0)]);
        let err = psd_plot(&bad, "t", "f (Hz)", "G", &[s]).unwrap_err();
        assert!(matches!(err, FigureError::Io { .. }), "{err:?}");
        assert!(err.to_string().contains("no-such-dir"), "{err}");
    }
}
