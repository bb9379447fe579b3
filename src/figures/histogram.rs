//! Histograms of sampled metrics, with an optional marker line.
//!
//! Robustness sweeps draw many random parameter sets and report a metric
//! (spectral abscissa, rms acceleration) for each; the distribution, with
//! the nominal design's value marked, shows how typical the nominal is.

use std::path::Path;

use plotters::prelude::*;

use crate::figures::{
    column_name, csv_path, extent, label_font, padded_range, render_png, series_colour, tick_font,
    tick_label, ticks::Ticks, title_font, write_csv, FigureError, FIGURE_SIZE, GRID_GREY, X_LABELS,
    Y_LABELS,
};

/// Equal-width bins over `[lo, hi]`: edges lo + (hi − lo)·k/bins, counts of
/// the values in each (the last bin includes `hi`). Values outside are not
/// counted.
pub(crate) fn bin_counts(values: &[f64], lo: f64, hi: f64, bins: usize) -> (Vec<f64>, Vec<u64>) {
    let edges: Vec<f64> = (0..=bins)
        .map(|k| lo + (hi - lo) * (k as f64) / (bins as f64))
        .collect();
    let mut counts = vec![0u64; bins];
    let width = hi - lo;
    for &v in values {
        if !(v >= lo && v <= hi) {
            continue;
        }
        let k = (((v - lo) / width) * bins as f64).floor();
        // k ∈ [0, bins]; v == hi lands in the last bin.
        let k = (k.max(0.0) as usize).min(bins - 1);
        counts[k] += 1;
    }
    (edges, counts)
}

/// Histogram of the finite `values` in `bins` equal bins spanning their
/// range, count on the y axis; `marker` (e.g. the nominal design's value)
/// is drawn as a vertical line and the x axis widened to show it.
///
/// Writes `path` (PNG) and `<stem>.csv` with columns
/// `<x column>_lo,<x column>_hi,count`, one row per bin. If all values are
/// equal the bins span value ± 0.5 (or ± 5 % of it).
///
/// # Errors
/// [`FigureError::InvalidInput`] for `bins == 0`; [`FigureError::Io`]
/// naming the file; [`FigureError::Draw`] from plotters.
pub fn histogram(
    path: &Path,
    title: &str,
    x_label: &str,
    values: &[f64],
    bins: usize,
    marker: Option<f64>,
) -> Result<(), FigureError> {
    if bins == 0 {
        return Err(FigureError::InvalidInput {
            path: path.to_path_buf(),
            reason: "bins is 0; pass at least 1 (e.g. 50)".to_string(),
        });
    }
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    let (lo, hi) = match extent(finite.iter().copied()) {
        Some((lo, hi)) if hi > lo => (lo, hi),
        Some((v, _)) => {
            let pad = if v == 0.0 { 0.5 } else { 0.05 * v.abs() };
            (v - pad, v + pad)
        }
        None => (0.0, 1.0),
    };
    let (edges, counts) = bin_counts(&finite, lo, hi, bins);

    let col = column_name(x_label);
    let header = vec![
        format!("{col}_lo"),
        format!("{col}_hi"),
        "count".to_string(),
    ];
    let rows: Vec<Vec<String>> = counts
        .iter()
        .enumerate()
        .map(|(k, c)| {
            vec![
                format!("{}", edges[k]),
                format!("{}", edges[k + 1]),
                c.to_string(),
            ]
        })
        .collect();
    write_csv(&csv_path(path), &header, &rows)?;

    let marker = marker.filter(|m| m.is_finite());
    let x_extent = match marker {
        Some(m) => (lo.min(m), hi.max(m)),
        None => (lo, hi),
    };
    let (x0, x1) = padded_range(Some(x_extent), false);
    let max_count = counts.iter().copied().max().unwrap_or(0).max(1) as f64;
    let y1 = max_count * 1.08;

    let (xt, yt) = (Ticks::linear(x0, x1, X_LABELS), Ticks::counts(y1, Y_LABELS));
    render_png(path, FIGURE_SIZE, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, title_font())
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(80)
            .build_cartesian_2d(xt.axis(x0, x1, false), yt.axis(0.0, y1, false))?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc("count")
            .axis_desc_style(label_font())
            .label_style(tick_font())
            .x_label_formatter(&|v| xt.label(*v))
            .y_label_formatter(&|v| yt.label(*v))
            .disable_x_mesh()
            .light_line_style(WHITE)
            .bold_line_style(GRID_GREY)
            .draw()?;
        let fill = series_colour(0);
        chart.draw_series(
            counts
                .iter()
                .enumerate()
                .filter(|(_, c)| **c > 0)
                .map(|(k, c)| {
                    Rectangle::new([(edges[k], 0.0), (edges[k + 1], *c as f64)], fill.filled())
                }),
        )?;
        if let Some(m) = marker {
            let red = series_colour(1);
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(m, 0.0), (m, y1)],
                    red.stroke_width(2),
                )))?
                .label(format!("marker = {}", tick_label(m)))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], red.stroke_width(2))
                });
            crate::figures::draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        }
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
    fn bins_count_every_value_once() {
        let values: Vec<f64> = (0..=100).map(f64::from).collect();
        let (edges, counts) = bin_counts(&values, 0.0, 100.0, 10);
        assert_eq!(edges.len(), 11);
        assert_eq!(edges[10], 100.0);
        // [0,10) … [90,100]: 10 each, the last also holds 100.
        assert_eq!(counts[..9], [10; 9]);
        assert_eq!(counts[9], 11);
        assert_eq!(counts.iter().sum::<u64>(), 101);
    }

    #[test]
    fn writes_histogram_and_csv() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("hist.png");
        // Deterministic pseudo-normal sample: sum of 12 LCG uniforms − 6.
        let mut state: u64 = 12345;
        let mut uniform = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut values: Vec<f64> = (0..10_000)
            .map(|_| (0..12).map(|_| uniform()).sum::<f64>() - 6.0)
            .collect();
        values.push(f64::NAN);
        histogram(
            &path,
            "Spectral abscissa",
            "max Re λ (1/s)",
            &values,
            40,
            Some(0.25),
        )
        .unwrap();
        assert_eq!(png_size(&path), FIGURE_SIZE);
        assert!(file_len(&path) < 200_000);
        let (header, rows) = read_csv(&dir.path().join("hist.csv"));
        assert_eq!(
            header,
            [
                "max_re_lambda_1_per_s_lo",
                "max_re_lambda_1_per_s_hi",
                "count"
            ]
        );
        assert_eq!(rows.len(), 40);
        let total: u64 = rows.iter().map(|r| r[2].parse::<u64>().unwrap()).sum();
        assert_eq!(total, 10_000);
        assert_no_temporaries(dir.path());
    }

    #[test]
    fn degenerate_input() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("h.png");
        histogram(&path, "constant", "x (m)", &[2.0; 5], 3, None).unwrap();
        let (_, rows) = read_csv(&dir.path().join("h.csv"));
        assert_eq!(rows.len(), 3);
        histogram(&path, "empty", "x (m)", &[], 3, Some(1.0)).unwrap();
        assert!(matches!(
            histogram(&path, "no bins", "x", &[1.0], 0, None),
            Err(FigureError::InvalidInput { .. })
        ));
        assert!(matches!(
            histogram(&unwritable(dir.path()), "t", "x", &[1.0], 3, None),
            Err(FigureError::Io { .. })
        ));
    }
}
