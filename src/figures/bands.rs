//! One-third-octave band rms against the ISO 2631 boundaries, log–log.
//!
//! The report's ride-quality verdict is this picture: band rms
//! acceleration of each suspension (markers joined by lines) under the
//! 1978 boundary curves (dashed). Drawing both from the same data the
//! analysis used keeps the figure and the band comparison consistent.

use std::path::Path;

use plotters::prelude::*;

use crate::analysis::octave::{band_index, nominal_centre_hz};

use crate::figures::spectrum::positive_points;
use crate::figures::ticks::Ticks;
use crate::figures::{
    cell, column_name, csv_path, extent, label_font, padded_range, render_png, series_colour,
    tick_font, tick_label, title_font, write_csv, DrawResult, FigureError, Series, FIGURE_SIZE,
    GRID_GREY, Y_LABELS,
};

/// Colours of boundary curves: dark and neutral so they read as limits.
const BOUNDARY_COLOURS: [RGBColor; 4] = [
    RGBColor(0, 0, 0),
    RGBColor(110, 110, 110),
    RGBColor(150, 30, 30),
    RGBColor(60, 60, 140),
];

/// Ratio of a one-third-octave band edge to its centre, 10^(1/20).
const HALF_BAND: f64 = 1.122_018_454_301_963_3;

/// Band plot: `series` (band rms against band centre, markers and lines)
/// and `boundaries` (criterion curves, dashed), log x (Hz) and log y.
///
/// `band_centres_hz` sets the x extent, from the lower edge of the first
/// band to the upper edge of the last (centre·10^(∓1/20)); a faint
/// vertical grid line is drawn at each centre and every third band (the
/// octaves 1, 2, 4, 8 … Hz) is labelled with its nominal centre (IEC
/// 61260-1: 31.5, not 31.62); each series carries its own
/// `(f_hz, value)` points. Points that are not finite and positive are
/// skipped. Writes `path` (PNG) and `<stem>.csv` with columns
/// `kind,series,f_hz,<y column>` (`kind` = `band` or `boundary`), one row
/// per drawn point.
///
/// # Errors
/// [`FigureError::Io`] naming the file; [`FigureError::Draw`] from plotters.
pub fn band_plot(
    path: &Path,
    title: &str,
    y_label: &str,
    band_centres_hz: &[f64],
    series: &[Series],
    boundaries: &[Series],
) -> Result<(), FigureError> {
    let drawn: Vec<Vec<(f64, f64)>> = series.iter().map(positive_points).collect();
    let drawn_b: Vec<Vec<(f64, f64)>> = boundaries.iter().map(positive_points).collect();
    let centres: Vec<f64> = band_centres_hz
        .iter()
        .copied()
        .filter(|f| f.is_finite() && *f > 0.0)
        .collect();
    write_band_csv(path, y_label, series, &drawn, boundaries, &drawn_b)?;

    let all = || drawn.iter().chain(&drawn_b).flatten();
    let (x0, x1) = match extent(centres.iter().copied()) {
        Some((lo, hi)) => (lo / HALF_BAND, hi * HALF_BAND),
        None => padded_range(extent(all().map(|p| p.0)), true),
    };
    let (y0, y1) = padded_range(extent(all().map(|p| p.1)), true);
    let labelled = labelled_centres(&centres);
    let x_ticks = |v: &f64| match band_index(*v) {
        Some(n) if (nominal_centre_hz(n) / v - 1.0).abs() < 0.03 => {
            tick_label(nominal_centre_hz(n))
        }
        _ => tick_label(*v),
    };

    let yt = Ticks::log(y0, y1, Y_LABELS);
    render_png(path, FIGURE_SIZE, |root| {
        let x_axis = (x0..x1)
            .log_scale()
            .with_key_points(labelled.clone())
            .with_light_points(centres.iter().copied());
        let mut chart = ChartBuilder::on(root)
            .caption(title, title_font())
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(80)
            .build_cartesian_2d(x_axis, yt.axis(y0, y1, true))?;
        chart
            .configure_mesh()
            .x_desc("one-third-octave band centre frequency (Hz)")
            .y_desc(y_label)
            .axis_desc_style(label_font())
            .label_style(tick_font())
            .x_label_formatter(&x_ticks)
            .y_label_formatter(&|v| yt.label(*v))
            .light_line_style(RGBColor(242, 242, 242))
            .y_max_light_lines(0)
            .bold_line_style(GRID_GREY)
            .draw()?;
        draw_band_curves(&mut chart, series, &drawn, boundaries, &drawn_b)
    })
}

/// The CSV beside the band plot: `kind,series,f_hz,<y column>`, one row per
/// drawn point, the bands' rows first.
fn write_band_csv(
    path: &Path,
    y_label: &str,
    series: &[Series],
    drawn: &[Vec<(f64, f64)>],
    boundaries: &[Series],
    drawn_b: &[Vec<(f64, f64)>],
) -> Result<(), FigureError> {
    let header = vec![
        "kind".to_string(),
        "series".to_string(),
        "f_hz".to_string(),
        column_name(y_label),
    ];
    let mut rows = Vec::new();
    for (kind, list, pts) in [("band", series, drawn), ("boundary", boundaries, drawn_b)] {
        for (s, p) in list.iter().zip(pts.iter()) {
            for &(x, y) in p {
                rows.push(vec![kind.to_string(), s.label.clone(), cell(x), cell(y)]);
            }
        }
    }
    write_csv(&csv_path(path), &header, &rows)
}

/// The centres given bold, labelled ticks: every third band, i.e. octaves
/// 1, 2, 4, 8, 16, 31.5, 63 Hz (all of them for six bands or fewer); faint
/// lines mark every band.
fn labelled_centres(centres: &[f64]) -> Vec<f64> {
    if centres.len() <= 6 {
        centres.to_vec()
    } else {
        centres
            .iter()
            .copied()
            .filter(|&f| band_index(f).is_some_and(|n| n.rem_euclid(3) == 0))
            .collect()
    }
}

/// Draw the boundaries (dashed, in the boundary colours) and then the band
/// series (lines and markers), with a legend of the labelled ones.
fn draw_band_curves<'a, 'b: 'a, X, Y>(
    chart: &mut ChartContext<'a, BitMapBackend<'b>, Cartesian2d<X, Y>>,
    series: &[Series],
    drawn: &[Vec<(f64, f64)>],
    boundaries: &[Series],
    drawn_b: &[Vec<(f64, f64)>],
) -> DrawResult
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    let mut any_label = false;
    for (i, (b, pts)) in boundaries.iter().zip(drawn_b).enumerate() {
        let colour = BOUNDARY_COLOURS[i % BOUNDARY_COLOURS.len()];
        let style = colour.stroke_width(1);
        let ann = chart.draw_series(DashedLineSeries::new(pts.iter().copied(), 8, 5, style))?;
        if !b.label.is_empty() {
            any_label = true;
            ann.label(b.label.as_str()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 8, y)], colour.stroke_width(1))
            });
        }
    }
    for (i, (s, pts)) in series.iter().zip(drawn).enumerate() {
        let colour = series_colour(i);
        chart.draw_series(LineSeries::new(pts.iter().copied(), colour.stroke_width(2)))?;
        let ann = chart.draw_series(pts.iter().map(|&p| Circle::new(p, 4, colour.filled())))?;
        if !s.label.is_empty() {
            any_label = true;
            ann.label(s.label.as_str()).legend(move |(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (20, 0)], colour.stroke_width(2))
                    + Circle::new((10, 0), 4, colour.filled())
            });
        }
    }
    if any_label {
        crate::figures::draw_legend(chart, SeriesLabelPosition::UpperMiddle)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::test_util::{
        assert_no_temporaries, file_len, png_size, read_csv, unwritable,
    };

    #[test]
    fn writes_band_plot_and_csv() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bands.png");
        let centres: Vec<f64> = (0..20).map(|n| 10f64.powf(f64::from(n) / 10.0)).collect();
        let rms = Series::new(
            "active",
            centres
                .iter()
                .map(|&f| (f, 0.1 / (1.0 + (f - 2.0).powi(2))))
                .collect(),
        );
        let fdp = Series::new(
            "FDP 8 h",
            centres
                .iter()
                .map(|&f| {
                    let a = if f < 4.0 {
                        0.315 * (4.0 / f).sqrt()
                    } else if f <= 8.0 {
                        0.315
                    } else {
                        0.315 * f / 8.0
                    };
                    (f, a)
                })
                .collect(),
        );
        let rc = Series::new(
            "reduced comfort 8 h",
            fdp.points.iter().map(|&(f, a)| (f, a / 3.15)).collect(),
        );
        band_plot(
            &path,
            "Band rms",
            "rms acceleration (m/s²)",
            &centres,
            &[rms],
            &[fdp, rc],
        )
        .unwrap();
        assert_eq!(png_size(&path), FIGURE_SIZE);
        assert!(file_len(&path) < 200_000);
        let (header, rows) = read_csv(&dir.path().join("bands.csv"));
        assert_eq!(
            header,
            ["kind", "series", "f_hz", "rms_acceleration_m_per_s2"]
        );
        assert_eq!(rows.len(), 60);
        assert_eq!(rows.iter().filter(|r| r[0] == "band").count(), 20);
        assert_no_temporaries(dir.path());
    }

    #[test]
    fn unwritable_path_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let err =
            band_plot(&unwritable(dir.path()), "t", "rms (m/s²)", &[1.0], &[], &[]).unwrap_err();
        assert!(matches!(err, FigureError::Io { .. }), "{err:?}");
    }
}
