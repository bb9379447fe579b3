//! Tick marks and their labels, chosen here rather than by plotters so that
//! an engineer can read them: a log axis is labelled at every decade and at
//! 2 and 5 between (0.1 0.2 0.5 1 2 5 10), a linear axis at a 1-2-5 step,
//! and every label is a plain decimal on the baseline ("0.05", never "5e-2",
//! whose hyphen the small font draws as a centred dot), with as many
//! decimals as its axis's step needs and no more ("0.05 0.10 0.15").
//! Numbers too small or large for a plain decimal (|v| < 1e-4 or ≥ 1e6)
//! are written as powers of ten with superscripts ("2×10⁻⁷", "10⁹"), and a
//! negative sign is the minus sign "−".
//!
//! [`TickedAxis`] is a plotters coordinate (linear, or log10 of the value)
//! that draws its bold lines and labels at [`Ticks::labelled`] and its light
//! lines at [`Ticks::light`].
use std::ops::Range;

use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, Ranged};
use plotters::coord::types::RangedCoordf64;

/// Smallest and largest magnitudes written as plain decimals.
const PLAIN_MIN: f64 = 1e-4;
const PLAIN_MAX: f64 = 1e6;

/// The ticks of one axis and how to write them.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Ticks {
    /// Labelled ticks (bold grid lines), increasing.
    pub labelled: Vec<f64>,
    /// Unlabelled ticks (light grid lines).
    pub light: Vec<f64>,
    /// Decimals of every label on a linear axis (from its step); `None` on
    /// a log axis, where each label has the digits of its own value.
    decimals: Option<usize>,
}

impl Ticks {
    /// Ticks of a linear axis over `[lo, hi]` at a 1, 2 or 5 × 10ᵏ step,
    /// at most `max_labels` of them.
    pub fn linear(lo: f64, hi: f64, max_labels: usize) -> Ticks {
        if !(hi > lo) || !lo.is_finite() || !hi.is_finite() {
            return Ticks {
                labelled: vec![lo],
                light: vec![],
                decimals: Some(decimals_of_step(lo.abs().max(1.0))),
            };
        }
        let step = nice_step((hi - lo) / max_labels.max(1) as f64);
        let (k0, k1) = ((lo / step - 1e-9).ceil(), (hi / step + 1e-9).floor());
        let labelled: Vec<f64> = (0..=(k1 - k0).max(0.0) as usize)
            .map(|i| (k0 + i as f64) * step)
            .map(|v| if v.abs() < 1e-9 * step { 0.0 } else { v })
            .collect();
        Ticks {
            labelled,
            light: vec![],
            decimals: Some(decimals_of_step(step)),
        }
    }

    /// Ticks of a count axis over `[0, hi]`: as [`Ticks::linear`], at
    /// whole numbers.
    pub fn counts(hi: f64, max_labels: usize) -> Ticks {
        let t = Ticks::linear(0.0, hi, max_labels);
        match t.decimals {
            Some(0) => t,
            _ => Ticks {
                labelled: (0..=hi.floor() as usize).map(|k| k as f64).collect(),
                light: vec![],
                decimals: Some(0),
            },
        }
    }

    /// Ticks of a log axis over `[lo, hi]` (both > 0): 1, 2 and 5 of every
    /// decade labelled while that makes at most `max_labels`, the other
    /// integers light; wider ranges label every decade (or every k-th),
    /// 2 and 5 light. A range holding fewer than two such ticks gets
    /// linear ticks.
    pub fn log(lo: f64, hi: f64, max_labels: usize) -> Ticks {
        if !(hi > lo && lo > 0.0 && hi.is_finite()) {
            return Ticks::linear(lo, hi, max_labels);
        }
        let (d0, d1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
        let decades = (hi / lo).log10();
        let inside = |v: &f64| *v >= lo * (1.0 - 1e-12) && *v <= hi * (1.0 + 1e-12);
        let at = |m: u32, d: i32| f64::from(m) * 10f64.powi(d);
        let (mut labelled, mut light) = (Vec::new(), Vec::new());
        if 3.0 * decades <= max_labels as f64 {
            for d in d0..=d1 {
                for m in 1..=9 {
                    let v = at(m, d);
                    match [1, 2, 5].contains(&m) {
                        true => labelled.push(v),
                        false => light.push(v),
                    }
                }
            }
        } else {
            let every = (decades / max_labels.max(1) as f64).ceil().max(1.0) as i32;
            for d in d0..=d1 {
                match d.rem_euclid(every) == 0 {
                    true => labelled.push(at(1, d)),
                    false => light.push(at(1, d)),
                }
                if decades <= 2.0 * max_labels as f64 {
                    light.extend([at(2, d), at(5, d)]);
                }
            }
        }
        labelled.retain(inside);
        light.retain(inside);
        if labelled.len() < 2 {
            let t = Ticks::linear(lo, hi, max_labels.min(6));
            return Ticks { light: vec![], ..t };
        }
        Ticks {
            labelled,
            light,
            decimals: None,
        }
    }

    /// The label of tick `v` (module doc).
    pub fn label(&self, v: f64) -> String {
        match self.decimals {
            Some(d) => number_label(v, Some(d)),
            None => number_label(v, None),
        }
    }

    /// A plotters axis over `[lo, hi]` (`log`: drawn in log10) with these ticks.
    pub fn axis(&self, lo: f64, hi: f64, log: bool) -> TickedAxis {
        let inner = match log {
            true => RangedCoordf64::from(lo.ln()..hi.ln()),
            false => RangedCoordf64::from(lo..hi),
        };
        TickedAxis {
            lo,
            hi,
            log,
            inner,
            labelled: self.labelled.clone(),
            light: self.light.clone(),
        }
    }
}

/// The 1, 2 or 5 × 10ᵏ at or above `raw`.
fn nice_step(raw: f64) -> f64 {
    let mag = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw * (1.0 - 1e-12))
        .unwrap_or(10.0 * mag)
}

/// Decimals that write multiples of `step` exactly (a 1-2-5 step: its
/// decade's, 0 for steps ≥ 1).
fn decimals_of_step(step: f64) -> usize {
    (-(step.log10() + 1e-9).floor()).max(0.0) as usize
}

/// `v` as a plain decimal (with `decimals`, or the fewest that write it to
/// 4 significant digits), or as m×10ⁿ outside [`PLAIN_MIN`, `PLAIN_MAX`);
/// "−" for a negative sign.
pub(crate) fn number_label(v: f64, decimals: Option<usize>) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    let plain = (PLAIN_MIN * (1.0 - 1e-12)..PLAIN_MAX).contains(&a);
    let text = if a != 0.0 && !plain {
        power_of_ten(a)
    } else {
        let d = decimals.unwrap_or_else(|| match a {
            0.0 => 0,
            _ => {
                let s = format!("{a:.*}", (3 - a.log10().floor() as i32).max(0) as usize);
                s.split_once('.')
                    .map_or(0, |(_, f)| f.trim_end_matches('0').len())
            }
        });
        format!("{a:.d$}")
    };
    let nonzero = text.chars().any(|c| c.is_ascii_digit() && c != '0');
    match v < 0.0 && nonzero {
        true => format!("−{text}"),
        false => text,
    }
}

/// `a` > 0 as "m×10ⁿ" (m to 3 significant digits, "10ⁿ" for m = 1).
fn power_of_ten(a: f64) -> String {
    let mut n = a.log10().floor() as i32;
    let mut m = a / 10f64.powi(n);
    if format!("{m:.2}").starts_with("10") {
        n += 1;
        m /= 10.0;
    }
    let m = format!("{m:.2}");
    let m = m.trim_end_matches('0').trim_end_matches('.');
    let exp: String = n
        .to_string()
        .chars()
        .map(|c| match c {
            '-' => '⁻',
            d => ['⁰', '¹', '²', '³', '⁴', '⁵', '⁶', '⁷', '⁸', '⁹'][d as usize - '0' as usize],
        })
        .collect();
    match m {
        "1" => format!("10{exp}"),
        m => format!("{m}×10{exp}"),
    }
}

/// A plotters coordinate with the ticks of a [`Ticks`] (module doc).
#[derive(Clone)]
pub(crate) struct TickedAxis {
    lo: f64,
    hi: f64,
    log: bool,
    /// The linear map of the value, or of its natural log.
    inner: RangedCoordf64,
    labelled: Vec<f64>,
    light: Vec<f64>,
}

impl Ranged for TickedAxis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        match self.log {
            true => self.inner.map(&value.ln(), limit),
            false => self.inner.map(value, limit),
        }
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        match hint.weight().allow_light_points() {
            true => self.light.clone(),
            false => self.labelled.clone(),
        }
    }

    fn range(&self) -> Range<f64> {
        self.lo..self.hi
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A log axis over 0.05–80 Hz: 1, 2, 5 of every decade, plain decimals.
    #[test]
    fn log_axes_are_labelled_at_one_two_five() {
        let t = Ticks::log(0.05, 80.0, 20);
        let labels: Vec<String> = t.labelled.iter().map(|v| t.label(*v)).collect();
        assert_eq!(
            labels,
            ["0.05", "0.1", "0.2", "0.5", "1", "2", "5", "10", "20", "50"]
        );
        assert!(t.light.iter().any(|v| (v - 0.3).abs() < 1e-12));
        assert!(t.light.iter().all(|v| (0.05..=80.0).contains(v)));
    }

    /// Six decades of PSD: still 1-2-5 within 20 labels, powers of ten
    /// below 1e-4.
    #[test]
    fn small_values_are_powers_of_ten_not_e_notation() {
        let t = Ticks::log(1.5e-7, 0.04, 20);
        let labels: Vec<String> = t.labelled.iter().map(|v| t.label(*v)).collect();
        assert_eq!(labels[..4], ["2×10⁻⁷", "5×10⁻⁷", "10⁻⁶", "2×10⁻⁶"]);
        assert!(labels.contains(&"0.0001".to_string()));
        assert!(labels.contains(&"0.02".to_string()));
        assert!(labels.iter().all(|l| !l.contains('e')), "{labels:?}");
    }

    /// Wide log ranges label decades only (every k-th past `max_labels`).
    #[test]
    fn wide_log_ranges_label_decades() {
        let t = Ticks::log(1e-3, 1e9, 20);
        assert_eq!(t.labelled.len(), 13);
        assert_eq!(t.label(1e9), "10⁹");
        assert_eq!(t.label(1000.0), "1000");
        let t = Ticks::log(1e-100, 1e100, 20);
        assert!(t.labelled.len() <= 21, "{}", t.labelled.len());
    }

    /// Linear steps 1-2-5, every label with the step's decimals.
    #[test]
    fn linear_axes_share_the_steps_decimals() {
        let t = Ticks::linear(-0.02, 0.31, 8);
        let labels: Vec<String> = t.labelled.iter().map(|v| t.label(*v)).collect();
        assert_eq!(
            labels,
            ["0.00", "0.05", "0.10", "0.15", "0.20", "0.25", "0.30"]
        );
        let t = Ticks::linear(-3.3, 1.2, 10);
        let labels: Vec<String> = t.labelled.iter().map(|v| t.label(*v)).collect();
        assert_eq!(
            labels,
            ["−3.0", "−2.5", "−2.0", "−1.5", "−1.0", "−0.5", "0.0", "0.5", "1.0"]
        );
        let t = Ticks::linear(0.0, 64000.0, 8);
        assert_eq!(t.label(t.labelled[1]), "10000");
    }

    /// A log range inside one 1-2-5 step falls back to linear ticks.
    #[test]
    fn a_narrow_log_range_gets_linear_ticks() {
        let t = Ticks::log(3.0, 4.0, 20);
        assert!(t.labelled.len() >= 2);
        assert!(t.labelled.iter().all(|v| (3.0..=4.0).contains(v)));
    }

    #[test]
    fn labels_are_plain_decimals() {
        assert_eq!(number_label(0.05, None), "0.05");
        assert_eq!(number_label(0.315, None), "0.315");
        assert_eq!(number_label(12.5, None), "12.5");
        assert_eq!(number_label(-2.0, None), "−2");
        assert_eq!(number_label(2.5e6, None), "2.5×10⁶");
        assert_eq!(number_label(1e-6, None), "10⁻⁶");
        assert_eq!(number_label(9.999e-5, None), "10⁻⁴");
        assert_eq!(number_label(-0.0001, Some(4)), "−0.0001");
        assert_eq!(number_label(-1e-12, Some(2)), "−10⁻¹²");
        assert_eq!(number_label(-0.001, Some(1)), "0.0");
    }
}
