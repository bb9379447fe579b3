//! `analyze --model FILE` and `design lqr --model FILE`: the analyses of any
//! linear system written as a model file (`ridesweep::lti`), printed as
//! tables or as one JSON object.
use std::path::Path;

use serde_json::{json, Map, Value};

use nalgebra::{Complex, DMatrix};
use ridesweep::analysis::iso2631::{Boundary1978, Exposure};
use ridesweep::lti::analysis::{analyze as analyze_model, ModelAnalysis};
use ridesweep::lti::model::{ControlLaw, Model};
use ridesweep::numeric::eig::{eigenvalues, spectral_abscissa};
use ridesweep::numeric::format_eigenvalues;

use super::{print_json, CliError, CliResult};

fn rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|i| m.row(i).iter().copied().collect())
        .collect()
}

/// One line per input: its name and its row of K.
fn print_gain_rows(model: &Model, k: &DMatrix<f64>) {
    for (name, row) in model.inputs.iter().zip(rows(k)) {
        let cells: String = row.iter().map(|v| format!(" {v:>13.6e}")).collect();
        println!("  {name:>12}{cells}");
    }
}

fn eig_json(ev: &[Complex<f64>]) -> Vec<Value> {
    ev.iter().map(|z| json!({"re": z.re, "im": z.im})).collect()
}

/// The closed loop is unstable: exit 3 after the report is printed.
fn unstable_error(model: &Model, bad: &[Complex<f64>]) -> CliError {
    CliError::numerical(anyhow::anyhow!(
        "{}: the closed loop is unstable, so it has no steady-state rms; unstable eigenvalues (1/{}): {}",
        model.source,
        model.time_unit,
        format_eigenvalues(bad)
    ))
}

pub fn analyze(path: &Path, json: bool, boundary: Boundary1978, exposure: Exposure) -> CliResult {
    let model = Model::load(path)?;
    let r = analyze_model(&model, &model.nominal, boundary, exposure)?;
    if json {
        print_json(&analysis_json(&model, &r, boundary, exposure));
    } else {
        print_analysis(&model, &r, boundary, exposure);
    }
    if !r.unstable.is_empty() {
        return Err(unstable_error(&model, &r.unstable));
    }
    Ok(())
}

fn law_name(model: &Model) -> &'static str {
    match model.law {
        ControlLaw::Open => "open loop",
        ControlLaw::Feedback(_) => "feedback u = K x",
        ControlLaw::Lqr { .. } => "LQR u = K x",
    }
}

fn analysis_json(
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
            "re": m.re, "im": m.im, "frequency_hz": m.frequency_hz,
            "period_s": m.period_s, "damping_ratio": m.damping,
        })).collect::<Vec<_>>(),
        "stable": r.unstable.is_empty(),
    });
    if let Some(rms) = &r.rms {
        let map: Map<String, Value> = model
            .outputs
            .iter()
            .zip(rms)
            .map(|(n, v)| (n.clone(), json!(v)))
            .collect();
        s["rms"] = json!(map);
        s["units"] = json!(model
            .outputs
            .iter()
            .zip(&model.output_units)
            .map(|(n, u)| (n.clone(), json!(u)))
            .collect::<Map<String, Value>>());
        s["lyapunov_relative_residual"] = json!(r.lyapunov_residual);
    }
    if let Some(k) = &r.closed.gain {
        s["gains"] = json!(rows(k));
    }
    if let Some(ric) = &r.closed.riccati {
        s["riccati_relative_residual"] = json!(ric.relative_residual);
    }
    if !r.iso.is_empty() {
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
        s["iso2631"] = json!(iso);
    }
    s
}

fn print_analysis(model: &Model, r: &ModelAnalysis, boundary: Boundary1978, exposure: Exposure) {
    println!(
        "{} ({}): {} states, {} inputs, {} noises, {} outputs; {}",
        model.name,
        model.source,
        model.states.len(),
        model.inputs.len(),
        model.noises.len(),
        model.outputs.len(),
        law_name(model)
    );
    if let Some(k) = &r.closed.gain {
        println!(
            "gains K (u = K x), rows {}, columns {}:",
            model.inputs.join(", "),
            model.states.join(", ")
        );
        print_gain_rows(model, k);
    }
    println!(
        "modes (eigenvalues in 1/{}, frequency in Hz, period in s):",
        model.time_unit
    );
    println!(
        "  {:>14} {:>14} {:>12} {:>12} {:>9}",
        "Re", "Im", "freq Hz", "period s", "zeta"
    );
    for m in &r.modes {
        println!(
            "  {:>14.6e} {:>14.6e} {:>12.5} {:>12} {:>9.5}",
            m.re,
            m.im,
            m.frequency_hz,
            m.period_s.map_or("-".to_string(), |p| format!("{p:.5}")),
            m.damping
        );
    }
    match &r.rms {
        Some(rms) => {
            println!("rms (Lyapunov, unit-intensity white noise inputs):");
            for ((n, v), u) in model.outputs.iter().zip(rms).zip(&model.output_units) {
                println!("  {n:>16} {v:>14.6e} {u}");
            }
        }
        None if model.noises.is_empty() => println!("no noise inputs: no rms"),
        None => println!("unstable: no steady-state rms"),
    }
    for o in &r.iso {
        println!(
            "ISO 2631 at {}: W_k-weighted rms {:.5} m/s² (0.5–80 Hz); worst one-third-octave band {:.4} × the {} {} boundary at {} Hz",
            model.outputs[o.output],
            o.weighted_rms_ms2,
            o.comparison.worst_ratio.unwrap_or(f64::NAN),
            boundary.name(),
            exposure.name(),
            o.comparison
                .worst_band
                .map_or("-".to_string(), |i| format!("{:.3}", o.bands[i].centre_hz))
        );
    }
}

/// `design lqr --model FILE`: the file's `[lqr]` design at its nominal
/// parameters.
pub fn design_lqr(path: &Path, json: bool) -> CliResult {
    let model = Model::load(path)?;
    if !matches!(model.law, ControlLaw::Lqr { .. }) {
        return Err(CliError::bad_input(anyhow::anyhow!(
            "{}: `design lqr` needs an [lqr] table (Q or Qy, R, optional N)",
            model.source
        )));
    }
    let cl = model.closed_loop(&model.nominal)?;
    let ric = cl
        .riccati
        .as_ref()
        .expect("an [lqr] law has a Riccati solution");
    let k = cl.gain.as_ref().expect("an [lqr] law has a gain");
    let poles = eigenvalues(&cl.a)?;
    if json {
        print_json(&json!({
            "model": model.name,
            "gains": rows(k),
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
            "closed_loop_eigenvalues": eig_json(&poles),
            "eigenvalue_unit": format!("1/{}", model.time_unit),
        }));
    } else {
        let kept = match &model.law {
            ControlLaw::Lqr {
                feedback_states: Some(keep),
                ..
            } => format!(
                ", then only the columns of {} kept (lqr.feedback_states)",
                keep.iter()
                    .map(|&j| model.states[j].as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            _ => String::new(),
        };
        println!(
            "LQR gains u = K x, K = -R^-1 (B^T P + N^T){kept}, for {}:",
            model.name
        );
        println!(
            "  {:>12}{}",
            "",
            model
                .states
                .iter()
                .map(|s| format!(" {s:>13}"))
                .collect::<String>()
        );
        print_gain_rows(&model, k);
        println!(
            "Riccati relative residual {:.2e} ({} sign-function iterations); closed loop max Re λ = {:.6} 1/{}",
            ric.relative_residual,
            ric.sign_iterations,
            spectral_abscissa(&poles),
            model.time_unit
        );
        println!(
            "closed-loop eigenvalues (1/{}): {}",
            model.time_unit,
            format_eigenvalues(&poles)
        );
    }
    Ok(())
}
