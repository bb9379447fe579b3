//! Horizontal bar charts of named values (parameter sensitivities), in the
//! style of `src/figures/`: embedded font, atomic PNG, the plotted numbers in a
//! CSV beside it.
//!
//! `crate::figures` has line, band, map, pole and histogram plots but no bar
//! chart; a ranked sensitivity is a list of (parameter, value) pairs whose
//! labels are long (`control_derivatives.CL_dw1`), so the bars run
//! horizontally, one row per parameter, the first bar at the top, positive
//! values in blue and negative in vermillion, with a line at zero. The figure is
//! 900 px wide and 600 px high, taller when there are more than 22 bars
//! (22 px a bar), so that every label stays readable.
use std::path::Path;

use plotters::coord::ranged1d::SegmentedCoord;
use plotters::coord::types::RangedCoordi32;
use plotters::prelude::*;

use crate::figures::ticks::{TickedAxis, Ticks};
use crate::figures::{
    column_name, csv_path, extent, label_font, padded_range, render_png, series_colour, tick_font,
    title_font, write_csv, DrawResult, FigureError, FIGURE_SIZE, GRID_GREY, X_LABELS,
};

/// One bar: a label and its value (NaN: no bar, empty CSV cell).
#[derive(Clone, Debug, PartialEq)]
pub struct Bar {
    pub label: String,
    pub value: f64,
}

impl Bar {
    pub fn new(label: &str, value: f64) -> Bar {
        Bar {
            label: label.to_string(),
            value,
        }
    }
}

/// Pixel size for `n` bars: 900 × max(600, 130 + 22 n).
pub fn bar_chart_size(n: usize) -> (u32, u32) {
    let h = 130 + 22 * n as u32;
    (FIGURE_SIZE.0, FIGURE_SIZE.1.max(h))
}

/// Draw `bars` (top to bottom, in the order given) to `path` (PNG) and write
/// `<stem>.csv` with columns `label,<column>`; `column` defaults (empty) to
/// [`column_name`] of `value_label`.
///
/// # Errors
/// [`FigureError::InvalidInput`] for no bars; [`FigureError::Io`] naming the
/// file; [`FigureError::Draw`] from plotters.
pub fn bar_chart(
    path: &Path,
    title: &str,
    value_label: &str,
    column: &str,
    bars: &[Bar],
) -> Result<(), FigureError> {
    if bars.is_empty() {
        return Err(FigureError::InvalidInput {
            path: path.to_path_buf(),
            reason: "no bars; pass at least one (label, value)".to_string(),
        });
    }
    write_bar_csv(path, value_label, column, bars)?;

    let n = bars.len();
    let finite = bars
        .iter()
        .map(|b| b.value)
        .filter(|v| v.is_finite())
        .chain(std::iter::once(0.0));
    let (x0, x1) = padded_range(extent(finite), false);
    let longest = bars
        .iter()
        .map(|b| b.label.chars().count())
        .max()
        .unwrap_or(1);
    let label_area = (20 + 8 * longest as u32).clamp(80, 340);
    let labels: Vec<String> = bars.iter().map(|b| b.label.clone()).collect();
    let last = n as i32 - 1;
    let xt = Ticks::linear(x0, x1, X_LABELS);
    render_png(path, bar_chart_size(n), |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, title_font())
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(label_area)
            .build_cartesian_2d(xt.axis(x0, x1, false), (0..last).into_segmented())?;
        chart
            .configure_mesh()
            .x_desc(value_label)
            .axis_desc_style(label_font())
            .label_style(tick_font())
            .x_label_formatter(&|v| xt.label(*v))
            .y_labels(n)
            .y_label_formatter(&|v| match v {
                SegmentValue::CenterOf(j) | SegmentValue::Exact(j) => usize::try_from(last - *j)
                    .ok()
                    .and_then(|i| labels.get(i).cloned())
                    .unwrap_or_default(),
                SegmentValue::Last => String::new(),
            })
            .disable_y_mesh()
            .light_line_style(WHITE)
            .bold_line_style(GRID_GREY)
            .draw()?;
        draw_bars(&mut chart, bars, last)
    })
}

/// The chart of [`bar_chart`]: values across, one segment per bar down.
type BarChart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<TickedAxis, SegmentedCoord<RangedCoordi32>>>;

/// Write `<stem>.csv` beside `path`: columns `label,<column>` (module doc).
fn write_bar_csv(
    path: &Path,
    value_label: &str,
    column: &str,
    bars: &[Bar],
) -> Result<(), FigureError> {
    let column = if column.is_empty() {
        column_name(value_label)
    } else {
        column.to_string()
    };
    let header = vec!["label".to_string(), column];
    let rows: Vec<Vec<String>> = bars
        .iter()
        .map(|b| vec![b.label.clone(), crate::figures::cell(b.value)])
        .collect();
    write_csv(&csv_path(path), &header, &rows)
}

/// The bars (finite values only; blue positive, vermillion negative) and the
/// line at zero. Bar i sits in segment last − i, so the first bar is at the top.
fn draw_bars(chart: &mut BarChart<'_, '_>, bars: &[Bar], last: i32) -> DrawResult {
    let segment = |i: usize| last - i as i32;
    let top = |j: i32| {
        if j == last {
            SegmentValue::Last
        } else {
            SegmentValue::Exact(j + 1)
        }
    };
    chart.draw_series(
        bars.iter()
            .enumerate()
            .filter(|(_, b)| b.value.is_finite())
            .map(|(i, b)| {
                let j = segment(i);
                let colour = if b.value >= 0.0 {
                    series_colour(0)
                } else {
                    series_colour(1)
                };
                let mut r = Rectangle::new(
                    [(0.0, SegmentValue::Exact(j)), (b.value, top(j))],
                    colour.filled(),
                );
                r.set_margin(3, 3, 0, 0);
                r
            }),
    )?;
    chart.draw_series(std::iter::once(PathElement::new(
        vec![(0.0, SegmentValue::Exact(0)), (0.0, SegmentValue::Last)],
        BLACK.stroke_width(1),
    )))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png_size(path: &Path) -> (u32, u32) {
        let b = std::fs::read(path).unwrap();
        assert_eq!(&b[..8], b"\x89PNG\r\n\x1a\n");
        (
            u32::from_be_bytes([b[16], b[17], b[18], b[19]]),
            u32::from_be_bytes([b[20], b[21], b[22], b[23]]),
        )
    }

    #[test]
    fn writes_png_and_csv() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bars.png");
        let bars: Vec<Bar> = (0..30)
            .map(|i| {
                Bar::new(
                    &format!("control_derivatives.p{i}"),
                    (i as f64 - 10.0) * 0.3,
                )
            })
            .chain(std::iter::once(Bar::new("absent", f64::NAN)))
            .collect();
        bar_chart(
            &path,
            "sensitivity",
            "p·∂α/∂p (1/tau_D)",
            "p_dalpha_dp",
            &bars,
        )
        .unwrap();
        assert_eq!(png_size(&path), bar_chart_size(31));
        assert_eq!(bar_chart_size(31), (900, 130 + 22 * 31));
        let mut r = csv::Reader::from_path(dir.path().join("bars.csv")).unwrap();
        let header: Vec<String> = r.headers().unwrap().iter().map(str::to_string).collect();
        assert_eq!(header, ["label", "p_dalpha_dp"]);
        let rows: Vec<csv::StringRecord> = r.records().map(|x| x.unwrap()).collect();
        assert_eq!(rows.len(), 31);
        assert_eq!(&rows[0][0], "control_derivatives.p0");
        assert_eq!(rows[0][1].parse::<f64>().unwrap(), -3.0);
        assert_eq!(&rows[30][1], "");
        // No temporaries left beside the figure.
        for e in std::fs::read_dir(dir.path()).unwrap() {
            let name = e.unwrap().file_name();
            assert!(!name.to_string_lossy().contains(".tmp."), "{name:?}");
        }
    }

    #[test]
    fn small_and_bad_input() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("one.png");
        bar_chart(&path, "one", "x (g)", "", &[Bar::new("only", 2.0)]).unwrap();
        let mut r = csv::Reader::from_path(dir.path().join("one.csv")).unwrap();
        assert_eq!(&r.headers().unwrap()[1], "x_g");
        assert_eq!(png_size(&path), FIGURE_SIZE);
        assert!(matches!(
            bar_chart(&path, "none", "x", "", &[]),
            Err(FigureError::InvalidInput { .. })
        ));
        let bad = dir.path().join("missing").join("b.png");
        assert!(matches!(
            bar_chart(&bad, "t", "x", "", &[Bar::new("a", 1.0)]),
            Err(FigureError::Io { .. })
        ));
    }
}
