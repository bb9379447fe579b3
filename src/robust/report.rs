//! The JSON of the robustness commands — `disk-margins`, `margins`,
//! `sensitivity`, `worst-case`, `certify` and `design robust` with `--json` — built here,
//! beside the answers it reports, so that the binary and the Python package
//! (`python/`) give the same content from one function.
use serde_json::{json, Map, Value};

use crate::lti::model::Model;
use crate::robust::certify::{CertifyOptions, PlanCertificate};
use crate::robust::disk::{DiskMargin, DiskMargins, FeedbackLoop};
use crate::robust::margins::{Margin, MarginOptions};
use crate::robust::ride_certify::RideInterval;
use crate::robust::ride_plan::RideReport;
use crate::robust::robust_design::{Assessment, DesignReport};
use crate::robust::sensitivity::Sensitivities;
use crate::robust::worst_case::{WorstCase, WorstMetric};
use crate::robust::{frequency_hz, is_oscillatory, parameter_unit};
use crate::sweep::plan::Plan;
use crate::sweep::run::Backend;
use crate::vehicle::statespace::Suspension;

/// One disk margin (`label`: its loop's name) with its frequency in Hz.
fn disk_margin_json(label: &str, name: &str, d: &DiskMargin, seconds: f64) -> Value {
    json!({
        label: name,
        "disk_margin": d.disk_margin,
        "gain_margin_db": if d.gain_margin_db.is_finite() { json!(d.gain_margin_db) } else { Value::Null },
        "phase_margin_deg": d.phase_margin_deg,
        "frequency_hz": d.omega / (2.0 * std::f64::consts::PI * seconds),
    })
}

/// One side of the loop: each loop alone and all at once.
fn disk_side_json(d: &DiskMargins, names: &[String], seconds: f64) -> Value {
    json!({
        "loops": d.loops.iter().zip(names).map(|(m, n)| disk_margin_json("loop", n, m, seconds)).collect::<Vec<_>>(),
        "multiloop": disk_margin_json("loops", "all", &d.multiloop, seconds),
    })
}

/// `disk-margins --json`: the margins at the plant input and output of `l`.
pub fn disk_json(skew: f64, input: &DiskMargins, output: &DiskMargins, l: &FeedbackLoop) -> Value {
    let seconds = l.seconds_per_unit;
    json!({
        "skew": skew,
        "input": disk_side_json(input, &l.inputs, seconds),
        "output": disk_side_json(output, &l.states, seconds),
    })
}

/// One margin as JSON (the shape plus the bracket and search extent).
pub fn margin_json(m: &Margin) -> Value {
    json!({
        "param": m.param,
        "direction": m.direction.symbol(),
        "nominal": m.nominal,
        "unit": parameter_unit(&m.param),
        "absolute_steps": m.absolute,
        "boundary_scale": m.boundary_scale,
        "boundary_value": m.boundary_value,
        "bracket": m.bracket.map(|(a, b)| json!([a, b])),
        "crossing": m.crossing.map(|z| json!({"re": z.re, "im": z.im})),
        "kind": m.kind(),
        "frequency_hz": m.frequency_hz,
        "searched_to": m.searched_to,
        "stopped": m.stopped,
    })
}

/// `margins --json` of a TRACV suspension (`tau_d_s`: its time unit in s).
pub fn tracv_margins_json(
    suspension: Suspension,
    tau_d_s: f64,
    opts: &MarginOptions,
    margins: &[Margin],
) -> Value {
    json!({
        "suspension": suspension.name(),
        "range": [opts.lo, opts.hi],
        "tol": opts.tol,
        "eigenvalue_unit": "1/tau_D",
        "tau_d_s": tau_d_s,
        "margins": margins.iter().map(margin_json).collect::<Vec<_>>(),
    })
}

/// `margins --model FILE --json`.
pub fn model_margins_json(model: &Model, opts: &MarginOptions, margins: &[Margin]) -> Value {
    json!({
        "model": model.name,
        "range": [opts.lo, opts.hi],
        "tol": opts.tol,
        "eigenvalue_unit": format!("1/{}", model.time_unit),
        "margins": margins.iter().map(margin_json).collect::<Vec<_>>(),
    })
}

/// `sensitivity --json` (without the `files` the command adds).
pub fn sensitivity_json(s: &Sensitivities) -> Value {
    let eig: Vec<Value> = s
        .eigenvalues
        .iter()
        .zip(&s.condition)
        .map(|(z, k)| {
            json!({"re": z.re, "im": z.im, "condition": k,
                   "frequency_hz": is_oscillatory(*z).then(|| frequency_hz(*z, s.seconds_per_time_unit))})
        })
        .collect();
    let r = s.rms.as_ref().ok().copied();
    let params: Vec<Value> = s
        .params
        .iter()
        .map(|p| {
            json!({
                "param": p.param,
                "nominal": p.nominal,
                "unit": p.unit,
                "dA_dp": p.source,
                "abscissa": {"derivative": p.abscissa, "normalised": p.abscissa_normalised()},
                "rms": p.rms.map(|d| json!({
                    "derivative": d,
                    "normalised": p.nominal * d,
                    "logarithmic": r.map(|r| p.nominal * d / r),
                })),
                "eigenvalues": p.eigen.iter().enumerate().map(|(i, d)| {
                    let n = p.eigen_normalised(i);
                    json!({"re": d.re, "im": d.im, "normalised_re": n.re, "normalised_im": n.im})
                }).collect::<Vec<_>>(),
            })
        })
        .collect();
    let mut obj = json!({
        "system": s.system,
        "suspension": s.suspension.map(|x| x.name()),
        "eigenvalue_unit": format!("1/{}", s.time_unit),
        "method": {
            "dA_dp": "linear term L of the one-parameter exact polynomial expansion Family::polynomial (chain rule dz/dp = -1/p^2 where the entry is affine in 1/p); a central difference with step 1e-6|p| where there is none (each parameter's dA_dp says which)",
            "eigenvalues": "first-order perturbation dλ/dp = wᴴ A' v / (wᴴ v), left and right eigenvectors",
            "rms": "derivative of the Lyapunov solution: A Σ' + Σ' Aᵀ + (A'Σ + ΣA'ᵀ + d'dᵀ + dd'ᵀ) = 0",
        },
        "eigenvalues": eig,
        "dominant": s.dominant,
        "rms": {"output": s.rms_output, "unit": s.rms_unit, "value": r},
        "parameters": params,
    });
    if let Err(why) = &s.rms {
        obj["rms_unavailable"] = json!(why);
    }
    obj
}

/// The unit of a worst-case metric for this plan.
pub fn worst_case_unit(plan: &Plan, metric: WorstMetric) -> String {
    match metric {
        WorstMetric::SpectralAbscissa => format!("1/{}", plan.family.time_unit_name()),
        WorstMetric::IsoMargin => metric.unit().to_string(),
    }
}

/// `worst-case --json`: the search's result with the sweep, backend and worst point.
pub fn worst_case_json(plan: &Plan, w: &WorstCase, unit: &str, backend: &Backend) -> Value {
    let mut v = json!(w);
    v["sweep_file"] = json!(plan.source);
    v["suspension"] = json!(plan.family.suspension().map(|s| s.name()));
    v["model"] = json!(plan.family.model().map(|m| m.model.name.clone()));
    v["unit"] = json!(unit);
    v["backend"] = json!(backend.name());
    v["adapter"] = json!(backend.adapter());
    v["precision"] = json!(backend.precision());
    v["worst_point"] = json!(w
        .names
        .iter()
        .zip(&w.params)
        .map(|(k, x)| (k.clone(), json!(x)))
        .collect::<Map<_, _>>());
    v
}

/// The values of a certificate's box axes at the parameter vector `p`.
pub fn certificate_params_json(pc: &PlanCertificate, p: &[f64]) -> Value {
    json!(pc
        .axes
        .iter()
        .map(|a| (a.name.clone(), json!(p[a.param])))
        .collect::<Map<_, _>>())
}

/// `certify --json`: the certificate, its margin interval and counterexample
/// (the command adds `"ride"` with `--ride`).
pub fn certificate_json(plan: &Plan, pc: &PlanCertificate, opts: &CertifyOptions) -> Value {
    let c = &pc.certificate;
    json!({
        "sweep_file": plan.source,
        "suspension": plan.family.suspension().map(|s| s.name()),
        "model": plan.family.model().map(|m| m.model.name.clone()),
        "stable_for_all": c.stable_for_all,
        "margin": {"lower": c.lower, "upper": c.upper, "width": opts.width, "max_scale": opts.max_scale,
                   "unit": "x the box's half-widths about the nominal"},
        "counterexample": c.counterexample.as_ref().map(|x| json!({
            "params": certificate_params_json(pc, &x.params),
            "scale": x.scale,
            "eigenvalue": {"re": x.eigenvalue.re, "im": x.eigenvalue.im},
            "eigenvalue_unit": format!("1/{}", plan.family.time_unit_name()),
            "frequency_hz": frequency_hz(x.eigenvalue, pc.tau_d_s),
        })),
        "boxes": c.boxes,
        "tested": c.tested,
        "boxes_per_s": c.boxes_per_s,
        "elapsed_s": c.elapsed_s,
        "stopped": c.stopped,
        "backend": c.backend,
        "axes": pc.axes,
        "axis_margins": pc.axis_margins,
        "expansion_error": pc.expansion_error,
    })
}

/// One interval of `certify --ride --json`.
fn interval_json(pc: &PlanCertificate, r: &RideInterval) -> Value {
    json!({
        "unit": r.unit, "nominal": r.nominal, "lower": r.lower, "upper": r.upper,
        "at": certificate_params_json(pc, &r.at), "stopped": r.stopped,
        "sub_boxes": r.boxes, "unbounded_sub_boxes": r.unbounded, "elapsed_s": r.elapsed_s,
    })
}

/// `"ride"`: the gap, each output's interval, the cost's (or null and why).
pub fn ride_json(pc: &PlanCertificate, r: &RideReport) -> Value {
    let outputs: serde_json::Map<String, Value> = r
        .outputs
        .iter()
        .map(|o| (o.name.clone(), interval_json(pc, o)))
        .collect();
    json!({
        "gap": r.gap,
        "outputs": outputs,
        "cost": r.cost.as_ref().map(|c| interval_json(pc, c)),
        "cost_absent": r.cost_absent,
        "batch": r.batch,
        "batch_absent": r.batch_absent,
    })
}

/// One interval of `design robust --json` (no `at`: the box is the design's).
fn design_interval_json(r: &RideInterval) -> Value {
    json!({"unit": r.unit, "nominal": r.nominal, "lower": r.lower, "upper": r.upper, "stopped": r.stopped})
}

/// One design's keys: gains, cost, rms, margin, stable_for_all, check.
pub fn assessment_json(a: &Assessment) -> Value {
    let gains: Vec<Vec<f64>> = a
        .gain
        .row_iter()
        .map(|r| r.iter().copied().collect())
        .collect();
    let rms: serde_json::Map<String, Value> = a
        .rms
        .iter()
        .map(|r| (r.name.clone(), design_interval_json(r)))
        .collect();
    // Without a certified box the cost's nominal is still the check's.
    let cost = a.cost.as_ref().map_or_else(
        || json!({"nominal": a.check.nominal_cost, "lower": null, "upper": null}),
        design_interval_json,
    );
    json!({
        "gains": gains,
        "cost": cost,
        "rms": rms,
        "margin": {"lower": a.margin_lower, "upper": a.margin_upper},
        "stable_for_all": a.stable_for_all,
        "check": a.check,
    })
}

/// `design robust --json`: the answer as one JSON object (the robust
/// design's keys at the top, the baseline's under `"baseline"`).
pub fn design_json(r: &DesignReport) -> Value {
    let mut v = assessment_json(&r.robust);
    v["method"] = json!(r.method);
    v["baseline"] = assessment_json(&r.baseline);
    v["lmi_bound"] = json!(r.lmi_bound);
    v["vertices"] = json!(r.vertices);
    v["box"] = json!(r
        .axes
        .iter()
        .map(|a| json!({"name": a.name, "nominal": a.nominal, "lo": a.nominal - a.below, "hi": a.nominal + a.above}))
        .collect::<Vec<_>>());
    v["states"] = json!(r.plant.state_names);
    v["inputs"] = json!(r.plant.input_names);
    v["design_s"] = json!(r.design_s);
    if let Some(t) = &r.tuning {
        v["tuning"] = json!({
            "starts": t.starts,
            "iterations": t.iterations,
            "evaluations": t.evaluations,
            "points": t.points,
            "worst_case_sampled": t.worst_case_sampled,
        });
    }
    v["elapsed_s"] = json!(r.elapsed_s);
    v
}
