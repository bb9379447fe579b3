//! What a sweep run concludes: `summary.json` (counts, speed, stable fraction,
//! worst point, Monte Carlo probability with its confidence interval), the
//! nominal design's distance to the stability boundary along each grid axis,
//! and the `--verify` comparison of GPU records with the CPU reference.
//!
//! Everything in the summary is concluded from the stored chunks in index order
//! (`run::Accumulator`), so a single run, a resumed run and a merge of shards
//! write the same summary.json except for [`RUN_SPECIFIC_KEYS`]: `elapsed_s`
//! (seconds spent computing, summed over the sessions of a resumed run and over
//! the shards of a merge), `points_per_s` (evaluated / elapsed_s) and `adapter`
//! (the distinct adapters that computed chunks, joined with "; "). The `files`
//! paths follow `--out` as written on the command line.
use serde_json::{json, Value};

use crate::analysis::probability::{clopper_pearson, samples_for_width};

use super::cpu::evaluate_cpu;
use super::metrics::{MetricSpec, PointSet, RecordLayout, SweepError};
use super::parametric::ParametricSystem;
use super::plan::{Plan, Points};
use super::run::{wilson_interval, RunStats};

/// The keys of summary.json that depend on the machine and the moment, not on
/// the plan: the only ones in which a merge of shards (or a resumed run) may
/// differ from a single run on the same backend.
pub const RUN_SPECIFIC_KEYS: [&str; 3] = ["elapsed_s", "points_per_s", "adapter"];

/// Distance from the nominal design to the stability boundary along one axis.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AxisBoundary {
    pub axis: String,
    pub nominal: f64,
    /// Nearest boundary below the nominal value within the axis range, if any.
    pub below: Option<f64>,
    /// Nearest boundary above.
    pub above: Option<f64>,
    /// below/nominal and above/nominal (the relative margins), for nonzero nominal.
    pub below_ratio: Option<f64>,
    pub above_ratio: Option<f64>,
}

/// Spectral abscissa at a single point (CPU reference; NaN-free: unconverged → +∞).
fn abscissa(sys: &ParametricSystem, spec: &MetricSpec, p: &[f64]) -> Result<f64, SweepError> {
    let layout = RecordLayout::new(sys.n_states, sys.n_outputs, spec);
    let mut rec = vec![0.0; layout.len()];
    evaluate_cpu(sys, spec, &PointSet::Samples { params: p }, &mut rec)?;
    Ok(if rec[RecordLayout::CONVERGED] == 1.0 {
        rec[RecordLayout::SPECTRAL_ABSCISSA]
    } else {
        f64::INFINITY
    })
}

/// Boundary crossings along each grid axis through the nominal point, found on a
/// 1025-point line and refined by 60 bisection steps on the spectral abscissa.
pub fn axis_boundaries(
    plan: &Plan,
    sys: &ParametricSystem,
) -> Result<Vec<AxisBoundary>, SweepError> {
    let Points::Grid(axes) = &plan.points else {
        return Ok(Vec::new());
    };
    let spec = MetricSpec {
        eigenvalues: false,
        ride: None,
        max_qr_iterations: 30 * sys.n_states as u32,
    };
    let nominal = plan.family.nominal();
    let mut out = Vec::new();
    for a in axes {
        let x0 = nominal[a.param];
        let n = 1025;
        let xs: Vec<f64> = (0..n)
            .map(|i| {
                let t = i as f64 / (n - 1) as f64;
                if a.log {
                    a.lo * (a.hi / a.lo).powf(t)
                } else {
                    a.lo + (a.hi - a.lo) * t
                }
            })
            .collect();
        let at = |x: f64| {
            let mut p = nominal.clone();
            p[a.param] = x;
            abscissa(sys, &spec, &p)
        };
        let vals: Vec<f64> = xs.iter().map(|&x| at(x)).collect::<Result<_, _>>()?;
        let mut below = None;
        let mut above = None;
        for i in 0..n - 1 {
            let (s1, s2) = (vals[i] < 0.0, vals[i + 1] < 0.0);
            if s1 == s2 {
                continue;
            }
            let (mut lo, mut hi) = (xs[i], xs[i + 1]);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if (at(mid)? < 0.0) == s1 {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let x = 0.5 * (lo + hi);
            if x <= x0 {
                below = Some(x); // keeps the last (nearest) crossing below
            } else if above.is_none() {
                above = Some(x);
            }
        }
        let ratio = |v: Option<f64>| v.filter(|_| x0 != 0.0).map(|v| v / x0);
        out.push(AxisBoundary {
            axis: a.name.clone(),
            nominal: x0,
            below,
            above,
            below_ratio: ratio(below),
            above_ratio: ratio(above),
        });
    }
    Ok(out)
}

/// Worst difference per metric between backend records and the CPU reference.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Verification {
    pub points: usize,
    /// (metric, worst absolute difference, worst relative difference, at index).
    pub worst: Vec<(String, f64, f64, u64)>,
    /// Points whose stability classification differs.
    pub classification_differences: usize,
    /// Of those, how many lie within `boundary_tolerance` of the boundary.
    pub within_tolerance: usize,
    pub boundary_tolerance: f64,
}

/// Recompute the verification points on the CPU and compare.
pub fn verify(
    sys: &ParametricSystem,
    spec: &MetricSpec,
    metric_names: &[String],
    points: &[(u64, Vec<f64>, Vec<f64>)],
    precision_eps: f64,
) -> Result<Verification, SweepError> {
    let layout = RecordLayout::new(sys.n_states, sys.n_outputs, spec);
    let stride = layout.len();
    let params: Vec<f64> = points.iter().flat_map(|p| p.1.iter().copied()).collect();
    let mut cpu = vec![0.0; points.len() * stride];
    if !points.is_empty() {
        evaluate_cpu(sys, spec, &PointSet::Samples { params: &params }, &mut cpu)?;
    }
    let norm = sys.nominal.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    let tol = 100.0 * precision_eps * norm * sys.n_states as f64;
    let mut worst: Vec<(String, f64, f64, u64)> = metric_names
        .iter()
        .map(|m| (m.clone(), 0.0, 0.0, 0))
        .collect();
    let (mut differ, mut near) = (0, 0);
    for (j, (idx, _, rec)) in points.iter().enumerate() {
        let c = &cpu[j * stride..(j + 1) * stride];
        for k in 0..stride {
            let (a, b) = (rec[k], c[k]);
            if a.is_nan() && b.is_nan() {
                continue;
            }
            let abs = if a.is_nan() != b.is_nan() {
                f64::INFINITY
            } else {
                (a - b).abs()
            };
            let rel = abs / b.abs().max(1e-300);
            if abs > worst[k].1 {
                worst[k].1 = abs;
                worst[k].3 = *idx;
            }
            if rel > worst[k].2 && b.abs() > tol {
                worst[k].2 = rel;
            }
        }
        if rec[RecordLayout::STABLE] != c[RecordLayout::STABLE] {
            differ += 1;
            if c[RecordLayout::SPECTRAL_ABSCISSA].abs() <= tol {
                near += 1;
            }
        }
    }
    Ok(Verification {
        points: points.len(),
        worst,
        classification_differences: differ,
        within_tolerance: near,
        boundary_tolerance: tol,
    })
}

/// The summary object.
#[allow(clippy::too_many_arguments)]
pub fn summary_json(
    plan: &Plan,
    stats: &RunStats,
    backend: &str,
    adapter: &str,
    precision: &str,
    boundaries: &[AxisBoundary],
    verification: Option<&Verification>,
    files: &[String],
) -> Value {
    let n = stats.evaluated;
    let unstable = n - stats.stable;
    let mut s = json!({
        "title": plan.title,
        "sweep_file": plan.source,
        "suspension": plan.family.suspension.name(),
        "parameters": plan.family.names,
        "points": plan.count(),
        "evaluated": n,
        "interrupted": stats.interrupted,
        "backend": backend,
        "adapter": adapter,
        "precision": precision,
        "elapsed_s": stats.elapsed_s,
        "points_per_s": if stats.elapsed_s > 0.0 { n as f64 / stats.elapsed_s } else { 0.0 },
        "stable_fraction": if n > 0 { stats.stable as f64 / n as f64 } else { 0.0 },
        "unconverged": stats.unconverged,
        "eigenvalue_unit": "1/tau_D",
        "worst_point": stats.worst.as_ref().map(|(i, p, a)| json!({
            "index": i,
            "params": plan.family.names.iter().zip(p).map(|(k, v)| (k.clone(), json!(v))).collect::<serde_json::Map<_, _>>(),
            "spectral_abscissa": a,
        })),
        "nominal": plan.family.names.iter().zip(plan.family.nominal()).map(|(k, v)| (k.clone(), json!(v))).collect::<serde_json::Map<_, _>>(),
        "files": files,
    });
    if matches!(plan.points, Points::Samples(_)) {
        let (lo, hi) = wilson_interval(unstable, n, 1.959964);
        s["probability_unstable"] = json!({
            "estimate": if n > 0 { unstable as f64 / n as f64 } else { 0.0 },
            "unstable": unstable,
            "samples": n,
            "wilson_95": [lo, hi],
        });
        if let Ok((cl, ch)) = clopper_pearson(unstable, n, 0.95) {
            s["probability_unstable"]["clopper_pearson_95"] = json!([cl, ch]);
        }
        // Samples a 95 % interval of a given full width would need at this estimate.
        let p = if n > 0 {
            unstable as f64 / n as f64
        } else {
            0.5
        };
        let needed: serde_json::Map<String, Value> = [0.01, 0.001, 0.0001]
            .iter()
            .filter_map(|&w| {
                samples_for_width(p, w, 1.959964)
                    .ok()
                    .map(|k| (format!("{w}"), json!(k)))
            })
            .collect();
        s["probability_unstable"]["samples_for_width_95"] = json!(needed);
        if let Points::Samples(samples) = &plan.points {
            if let Some(w) = samples.interval_width {
                let (lo, hi) = wilson_interval(unstable, n, 1.959964);
                s["probability_unstable"]["requested_width"] = json!({
                    "width": w,
                    "samples_needed": samples_for_width(p, w, 1.959964).ok(),
                    "met": hi - lo <= w,
                });
            }
        }
    }
    if !boundaries.is_empty() {
        s["nominal_distance_to_boundary"] = json!(boundaries);
    }
    if let Some(v) = verification {
        s["verify"] = json!(v);
    }
    s
}
