//! What a plan asks of the backends: its metric specification (which
//! metrics, the ride rule's frequency segments, PSD scales, ISO bands and the
//! W_k filter), its grid axes in the kernels' form, and the names of the
//! record's columns. Shared by the run, the reductions, the summary, merge and
//! worst case, so that none of them depends on another for it.
use std::f64::consts::PI;

use crate::analysis::iso2631::{boundary_ms2, Weighting};
use crate::analysis::octave::third_octave_bands;
use crate::eval::metrics::{GridAxis, MetricSpec, RecordLayout, RideSpec, SweepError};
use crate::eval::ride::WeightedRmsSpec;
use crate::sweep::plan::{Plan, Points};

/// The metric specification of a plan (frequency grid, PSD scales, ISO bands),
/// or why the plan's frequency range gives none (e.g. `f_max_hz / f_min_hz`
/// beyond f64, which the plan's validation lets through).
pub fn try_metric_spec(plan: &Plan) -> Result<MetricSpec, SweepError> {
    let tau = plan.family.seconds_per_time_unit();
    let n = plan.family.n_states();
    let m = &plan.metrics;
    let ride = if m.ride {
        // A plan with ride metrics has judged outputs of one unit (plan.rs).
        let judged = plan.family.judged().map_err(SweepError::InvalidSpec)?;
        let scales = plan.family.output_scales();
        let psd_scale: Vec<f64> = scales.iter().map(|s| 2.0 * tau * s * s).collect();
        let bands: Vec<(f64, f64, f64)> = third_octave_bands(1.0, 80.0)
            .iter()
            .filter(|b| b.lo_hz >= m.f_min_hz && b.hi_hz <= m.f_max_hz * (1.0 + 1e-9))
            .filter_map(|b| {
                boundary_ms2(m.boundary, m.exposure, b.centre_hz)
                    .map(|a| (b.lo_hz, b.hi_hz, a / judged.unit_ms2))
            })
            .collect();
        // The W_k-weighted rms over the standard's 0.5–80 Hz, as `analyze`
        // prints it (the judged outputs' unit → m/s²).
        let weighted = WeightedRmsSpec::new(
            Weighting::Wk,
            crate::analysis::iso2631::WEIGHTED_LO_HZ,
            crate::analysis::iso2631::WEIGHTED_HI_HZ,
            judged.unit_ms2,
        );
        Some(RideSpec::new(
            (m.f_min_hz, m.f_max_hz),
            2.0 * PI * tau,
            psd_scale,
            judged.names.len(),
            &bands,
            Some(weighted),
        )?)
    } else {
        None
    };
    Ok(MetricSpec {
        eigenvalues: m.eigenvalues || matches!(plan.points, Points::Samples(_)),
        ride,
        max_qr_iterations: if m.max_qr_iterations > 0 {
            m.max_qr_iterations
        } else {
            30 * n as u32
        },
    })
}

/// [`try_metric_spec`] for plans known to be sound (the built-in benchmarks).
///
/// # Panics
/// If the plan's frequency range gives no ride specification: code that takes
/// a user's sweep file calls [`try_metric_spec`].
pub fn metric_spec(plan: &Plan) -> MetricSpec {
    try_metric_spec(plan).expect("validated plan gives a valid ride spec")
}

/// Output column names: swept parameters, then metrics named after the outputs.
pub fn column_names(plan: &Plan, layout: &RecordLayout) -> (Vec<String>, Vec<String>) {
    let outputs = plan.family.output_names();
    let (stations, peak_psd) = match plan.family.judged() {
        Ok(j) => (j.names, j.peak_psd_prefix),
        Err(_) => (Vec::new(), ""),
    };
    let metrics = layout
        .columns
        .iter()
        .map(|c| {
            let idx = |p: &str| c.strip_prefix(p).and_then(|i| i.parse::<usize>().ok());
            if let Some(i) = idx("rms_") {
                format!("rms_{}", outputs[i])
            } else if let Some(i) = idx("peak_psd_") {
                format!("{peak_psd}{}", stations[i])
            } else if let Some(i) = idx("peak_freq_hz_") {
                format!("peak_freq_hz_{}", stations[i])
            } else if let Some(i) = idx("iso_margin_") {
                format!("iso_margin_{}", stations[i])
            } else if let Some(i) = idx("wk_rms_") {
                format!("wk_rms_ms2_{}", stations[i])
            } else {
                c.clone()
            }
        })
        .collect();
    (plan.family.names.clone(), metrics)
}

/// The unit of every column of [`column_names`], in the same order: the
/// swept parameters' ([`crate::family::Family::parameter_units`]: "" where
/// a model file's `[parameters.units]` states none), then each metric's: `1/<time unit>` for the
/// spectral abscissa, `1` for ratios (damping, ISO margin), `0 or 1` for the
/// flags, each output's own unit for its rms, its square per Hz for a peak
/// PSD, `Hz`, and `m/s^2` for the W_k-weighted rms.
pub fn column_units(plan: &Plan, layout: &RecordLayout) -> Vec<String> {
    let units = plan.family.output_units();
    let params = plan.family.parameter_units().into_iter();
    let metrics = layout.columns.iter().map(|c| {
        let idx = |p: &str| c.strip_prefix(p).and_then(|i| i.parse::<usize>().ok());
        let squared_per_hz = |u: &str| match u {
            "" => "1/Hz".to_string(),
            u if u.contains(['/', '*', ' ']) => format!("({u})^2/Hz"),
            u => format!("{u}^2/Hz"),
        };
        if let Some(i) = idx("rms_") {
            units[i].clone()
        } else if let Some(i) = idx("peak_psd_") {
            squared_per_hz(&units[i])
        } else if c.starts_with("peak_freq_hz_") {
            "Hz".into()
        } else if c.starts_with("iso_margin_") || c == "min_damping" {
            "1".into()
        } else if c.starts_with("wk_rms_") {
            "m/s^2".into()
        } else if c == "spectral_abscissa" {
            format!("1/{}", plan.family.time_unit_name())
        } else if c == "stable" || c == "converged" {
            "0 or 1".into()
        } else {
            String::new()
        }
    });
    params.chain(metrics).collect()
}

/// Grid axes in the metric module's form.
pub fn grid_axes(plan: &Plan) -> Vec<GridAxis> {
    match &plan.points {
        Points::Grid(axes) => axes.iter().map(|a| a.grid).collect(),
        Points::Samples(_) => Vec::new(),
    }
}
