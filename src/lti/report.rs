//! The JSON of a model's analyses — `analyze --model --json` and
//! `design lqr --model --json` — built here, beside the analyses it reports,
//! so that the binary and the Python package (`python/`) give the same
//! content from one function.
use nalgebra::{Complex, DMatrix};
use serde_json::{json, Map, Value};

use crate::analysis::iso2631::{Boundary1978, Exposure};
use crate::error::Error;
use crate::lti::analysis::{ImpulseResponses, ModelAnalysis, Spectrum};
use crate::lti::model::{ClosedLoop, ControlLaw, Model};
use crate::numeric::eig::eigenvalues;
use crate::numeric::riccati::RiccatiSolution;

/// A matrix as its rows.
pub fn rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|i| m.row(i).iter().copied().collect())
        .collect()
}

/// Eigenvalues as `[{"re", "im"}]`.
pub fn eig_json(ev: &[Complex<f64>]) -> Vec<Value> {
    ev.iter().map(|z| json!({"re": z.re, "im": z.im})).collect()
}

/// How the model's inputs are driven, in words.
pub fn law_name(model: &Model) -> &'static str {
    match model.law {
        ControlLaw::Open => "open loop",
        ControlLaw::Feedback(_) => "feedback u = K x",
        ControlLaw::Lqr { .. } => "LQR u = K x",
    }
}

/// `analyze --model --json`: modes, rms with units, gains and the ISO 2631
/// comparison of the acceleration outputs.
pub fn analysis_json(
    model: &Model,
    r: &ModelAnalysis,
    boundary: Boundary1978,
    exposure: Exposure,
) -> Value {
    let mut s = json!({
        "model": model.name,
        "model_file": model.source,
        "time_unit": model.time_unit,
        "states": model.states,
        "control": law_name(model),
        "eigenvalue_unit": format!("1/{}", model.time_unit),
        "eigenvalues": eig_json(&r.eigenvalues),
        "modes": r.modes.iter().map(|m| json!({
            "eigenvalue": {"re": m.re, "im": m.im},
            "natural_frequency_rad_s": m.natural_frequency_rad_s,
            "natural_frequency_hz": m.natural_frequency_hz,
            "damped_frequency_hz": m.damped_frequency_hz,
            "damping_ratio": m.damping,
            "period_s": m.period_s,
        })).collect::<Vec<_>>(),
        "stable": r.unstable.is_empty(),
    });
    if let Some(rms) = &r.rms {
        let named = |values: Vec<Value>| -> Map<String, Value> {
            model.outputs.iter().cloned().zip(values).collect()
        };
        s["rms"] = json!(named(rms.iter().map(|v| json!(v)).collect()));
        s["units"] = json!(named(model.output_units.iter().map(|u| json!(u)).collect()));
        s["lyapunov_relative_residual"] = json!(r.lyapunov_residual);
    }
    if let Some(k) = &r.closed.gain {
        s["gains"] = json!(rows(k));
    }
    if let Some(ric) = &r.closed.riccati {
        s["riccati_relative_residual"] = json!(ric.relative_residual);
    }
    if !r.iso.is_empty() {
        s["iso2631"] = iso_json(model, r, boundary, exposure);
    }
    s
}

/// `analyze --model --spectrum --json`: `{"f_hz": [...], "psd_per_hz_<output>":
/// [...]}`, each PSD in its output's unit²/Hz (one-sided).
pub fn spectrum_json(model: &Model, s: &Spectrum) -> Value {
    let mut obj = Map::new();
    obj.insert("f_hz".into(), json!(s.f_hz));
    for (name, values) in model.outputs.iter().zip(&s.psd) {
        obj.insert(format!("psd_per_hz_{name}"), json!(values));
    }
    Value::Object(obj)
}

/// `analyze --model --history --json`: `{"t_s": [...], "impulse": {"<noise>":
/// {"<output>": [...]}}}`, each output in its own unit.
pub fn history_json(model: &Model, h: &ImpulseResponses) -> Value {
    let impulse: Map<String, Value> = model
        .noises
        .iter()
        .zip(&h.y)
        .map(|(noise, ys)| {
            let by_output: Map<String, Value> = model
                .outputs
                .iter()
                .zip(ys)
                .map(|(o, y)| (o.clone(), json!(y)))
                .collect();
            (noise.clone(), Value::Object(by_output))
        })
        .collect();
    json!({"t_s": h.t_s, "impulse": impulse})
}

/// The ISO 2631 comparison of each acceleration output, by output name.
fn iso_json(model: &Model, r: &ModelAnalysis, boundary: Boundary1978, exposure: Exposure) -> Value {
    let iso: Map<String, Value> = r
        .iso
        .iter()
        .map(|o| {
            (
                model.outputs[o.output].clone(),
                json!({
                    "boundary": boundary.name(),
                    "exposure": exposure.name(),
                    "bands": o.bands.iter().zip(&o.band_rms_ms2).zip(&o.comparison.ratios).map(|((b, rms), ratio)| json!({
                        "centre_hz": b.centre_hz, "rms_ms2": rms, "ratio_to_boundary": ratio,
                    })).collect::<Vec<_>>(),
                    "worst_ratio": o.comparison.worst_ratio,
                    "worst_band_hz": o.comparison.worst_band.map(|i| o.bands[i].centre_hz),
                    "wk_weighted_rms_ms2": o.weighted_rms_ms2,
                }),
            )
        })
        .collect();
    json!(iso)
}

/// A model's `[lqr]` design at some parameter values: its closed loop (with
/// the gain and the Riccati solution) and the closed-loop eigenvalues.
pub struct LqrDesign {
    closed: ClosedLoop,
    poles: Vec<Complex<f64>>,
}

/// Design the model's `[lqr]` regulator at `p`; a model without one is refused.
pub fn lqr_design(model: &Model, p: &[f64]) -> Result<LqrDesign, Error> {
    if !matches!(model.law, ControlLaw::Lqr { .. }) {
        return Err(Error::bad_input(anyhow::anyhow!(
            "{}: `design lqr` needs an [lqr] table (Q or Qy, R, optional N)",
            model.source
        )));
    }
    let closed = model.closed_loop(p)?;
    if closed.gain.is_none() || closed.riccati.is_none() {
        return Err(Error::other(anyhow::anyhow!(
            "{}: the [lqr] design returned no gain",
            model.source
        )));
    }
    let poles = eigenvalues(&closed.a)?;
    Ok(LqrDesign { closed, poles })
}

impl LqrDesign {
    /// The closed loop A + BK, C + DK.
    pub fn closed(&self) -> &ClosedLoop {
        &self.closed
    }

    /// The closed-loop eigenvalues (1/time unit).
    pub fn poles(&self) -> &[Complex<f64>] {
        &self.poles
    }

    /// The Riccati solution of the design.
    pub fn riccati(&self) -> &RiccatiSolution {
        self.closed.riccati.as_ref().expect("lqr_design checked it")
    }

    /// The gain K (u = K x).
    pub fn gain(&self) -> &DMatrix<f64> {
        self.closed
            .gain
            .as_ref()
            .expect("lqr_design checked the gain")
    }

    /// `design lqr --model --json`.
    pub fn json(&self, model: &Model) -> Value {
        let ric = self.riccati();
        json!({
            "model": model.name,
            "gains": rows(self.gain()),
            "inputs": model.inputs,
            "states": model.states,
            "riccati_solution": rows(&ric.p),
            "riccati_relative_residual": ric.relative_residual,
            "feedback_states": match &model.law {
                ControlLaw::Lqr { feedback_states: Some(keep), .. } => {
                    json!(keep.iter().map(|&j| &model.states[j]).collect::<Vec<_>>())
                }
                _ => json!(model.states),
            },
            "closed_loop_eigenvalues": eig_json(&self.poles),
            "eigenvalue_unit": format!("1/{}", model.time_unit),
        })
    }
}
