//! `analyze --model FILE` and `design lqr --model FILE`: the analyses of any
//! linear system written as a model file (`ridesweep::lti`), printed as
//! tables or as one JSON object.
use std::path::Path;

use nalgebra::{Complex, DMatrix};
use ridesweep::analysis::iso2631::{Boundary1978, Exposure};
use ridesweep::lti::analysis::{
    analyze as analyze_model, impulse_responses, spectrum, ImpulseResponses, ModelAnalysis,
    Spectrum, HISTORY_STEPS,
};
use ridesweep::lti::model::acceleration_unit_ms2;
use ridesweep::lti::model::{ControlLaw, Model};
use ridesweep::lti::report::{
    analysis_json, history_json, law_name, lqr_design, rows, spectrum_json,
};
use ridesweep::numeric::eig::spectral_abscissa;
use ridesweep::numeric::format_eigenvalues;

use super::{num, print_json, CliError, CliResult};

/// One line per input: its name and its row of K.
fn print_gain_rows(model: &Model, k: &DMatrix<f64>) {
    for (name, row) in model.inputs.iter().zip(rows(k)) {
        let cells: String = row.iter().map(|v| format!(" {v:>13.6e}")).collect();
        println!("  {name:>12}{cells}");
    }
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

/// What `analyze --model` was asked for (from `AnalyzeArgs`).
pub struct AnalyzeRequest {
    pub json: bool,
    pub boundary: Boundary1978,
    pub exposure: Exposure,
    /// `--boundary` or `--exposure` given on the command line.
    pub boundary_given: bool,
    /// `--set NAME=VALUE`, in order.
    pub sets: Vec<(String, f64)>,
    pub spectrum: bool,
    pub bands: bool,
    pub history: bool,
}

/// The model's nominal parameters with each `--set` applied; an unknown name
/// is refused, listing the model's parameters.
pub fn parameter_values(model: &Model, sets: &[(String, f64)]) -> Result<Vec<f64>, CliError> {
    let mut p = model.nominal.clone();
    for (name, value) in sets {
        let Some(i) = model.param_names.iter().position(|n| n == name) else {
            return Err(CliError::bad_input(anyhow::anyhow!(
                "--set {name}={value}: {} has no parameter `{name}`; its parameters are {}",
                model.source,
                model.param_names.join(", ")
            )));
        };
        p[i] = *value;
    }
    Ok(p)
}

/// Options that need something this model lacks (noises, acceleration
/// outputs) are refused, saying why.
fn refuse_inapplicable(model: &Model, req: &AnalyzeRequest) -> Result<(), CliError> {
    let refuse = |msg: String| Err(super::not_applicable(msg));
    if model.noises.is_empty() {
        if let Some(name) = [("--spectrum", req.spectrum), ("--history", req.history)]
            .iter()
            .find(|(_, on)| *on)
            .map(|(n, _)| n)
        {
            return refuse(format!(
                "{name}: {} has no noise inputs ([system] noises), so there is nothing to \
                 respond to; the modes are printed without it",
                model.source
            ));
        }
    }
    let has_accel = model
        .output_units
        .iter()
        .any(|u| acceleration_unit_ms2(u).is_some());
    if !has_accel && (req.bands || req.boundary_given) {
        let name = if req.bands {
            "--bands"
        } else {
            "--boundary/--exposure"
        };
        return refuse(format!(
            "{name}: the ISO 2631 comparison applies to acceleration outputs (unit m/s^2, g, ft/s^2 or in/s^2), \
             and {} has none; --spectrum gives every output's PSD",
            model.source
        ));
    }
    Ok(())
}

/// `analyze --model FILE`: the report at the nominal or `--set` parameters,
/// then the spectra and impulse responses asked for.
pub fn analyze(path: &Path, req: &AnalyzeRequest) -> CliResult {
    let model = Model::load(path)?;
    refuse_inapplicable(&model, req)?;
    let p = parameter_values(&model, &req.sets)?;
    let r = analyze_model(&model, &p, req.boundary, req.exposure)?;
    let stable = r.unstable.is_empty();
    let spec = (req.spectrum && stable).then(|| spectrum(&r.closed, model.seconds_per_unit));
    let hist = match req.history && stable {
        true => Some(impulse_responses(
            &r.closed,
            &r.eigenvalues,
            model.seconds_per_unit,
        )?),
        false => None,
    };
    if req.json {
        let mut obj = analysis_json(&model, &r, req.boundary, req.exposure);
        if !req.sets.is_empty() {
            let set: serde_json::Map<String, serde_json::Value> = req
                .sets
                .iter()
                .map(|(n, v)| (n.clone(), serde_json::json!(v)))
                .collect();
            obj["set"] = serde_json::Value::Object(set);
        }
        if let Some(s) = &spec {
            obj["spectrum"] = spectrum_json(&model, s);
        }
        if let Some(h) = &hist {
            obj["history"] = history_json(&model, h);
        }
        print_json(&obj);
    } else {
        print_sets(&req.sets);
        print_analysis(&model, &r, req.boundary, req.exposure);
        if req.bands {
            print_bands(&model, &r);
        }
        if let Some(s) = &spec {
            print_spectrum(&model, s);
        }
        if let Some(h) = &hist {
            print_history(&model, h);
        }
    }
    if !stable {
        return Err(unstable_error(&model, &r.unstable));
    }
    Ok(())
}

/// The `--set` values, one line, before the report.
fn print_sets(sets: &[(String, f64)]) {
    if !sets.is_empty() {
        let list: Vec<String> = sets.iter().map(|(n, v)| format!("{n} = {v}")).collect();
        println!("parameters set: {}", list.join(", "));
    }
}

/// `--bands`: each acceleration output's one-third-octave band rms and its
/// ratio to the boundary.
fn print_bands(model: &Model, r: &ModelAnalysis) {
    for o in &r.iso {
        println!(
            "\none-third-octave bands of {} (m/s²):",
            model.outputs[o.output]
        );
        println!("  {:>8} {:>12} {:>10}", "band Hz", "rms m/s²", "ratio");
        for (i, b) in o.bands.iter().enumerate() {
            let ratio = o.comparison.ratios[i].map_or("-".to_string(), |x| format!("{x:.4}"));
            println!(
                "  {:>8} {:>12} {:>10}",
                b.nominal_hz,
                num(o.band_rms_ms2[i]),
                ratio
            );
        }
    }
}

/// `--spectrum`: every output's one-sided PSD, unit²/Hz.
fn print_spectrum(model: &Model, s: &Spectrum) {
    println!("\none-sided PSD of each output (its unit²/Hz):");
    let names: String = model.outputs.iter().map(|n| format!("{n:>16}")).collect();
    println!("  {:>10}{names}", "f Hz");
    for (k, f) in s.f_hz.iter().enumerate() {
        let row: String = s.psd.iter().map(|p| format!("{:>16}", num(p[k]))).collect();
        println!("  {f:>10.4}{row}");
    }
}

/// `--history`: each output's impulse response to each noise, every fifth sample.
fn print_history(model: &Model, h: &ImpulseResponses) {
    for (noise, ys) in model.noises.iter().zip(&h.y) {
        println!(
            "\nimpulse response to noise {noise} (x(0) = E column {noise}; {} steps, every fifth shown; outputs in their units):",
            HISTORY_STEPS
        );
        let names: String = model.outputs.iter().map(|n| format!("{n:>16}")).collect();
        println!("  {:>10}{names}", "t s");
        for k in (0..h.t_s.len()).step_by(5) {
            let row: String = ys.iter().map(|y| format!("{:>16}", num(y[k]))).collect();
            println!("  {:>10.4}{row}", h.t_s[k]);
        }
    }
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
        "modes as `damp` lists them (a pair once, by its eigenvalue with Im > 0; eigenvalue in 1/{}, natural frequency |λ| in rad/s and Hz, damped frequency |Im λ|/2π in Hz, period in s):",
        model.time_unit
    );
    println!(
        "  {:>14} {:>14} {:>9} {:>13} {:>12} {:>12} {:>12}",
        "Re", "Im", "zeta", "wn rad/s", "wn Hz", "wd Hz", "period s"
    );
    for m in &r.modes {
        println!(
            "  {:>14.6e} {:>14.6e} {:>9.5} {:>13.6e} {:>12.5} {:>12.5} {:>12}",
            m.re,
            m.im,
            m.damping,
            m.natural_frequency_rad_s,
            m.natural_frequency_hz,
            m.damped_frequency_hz,
            m.period_s.map_or("-".to_string(), |p| format!("{p:.5}")),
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
    let design = lqr_design(&model, &model.nominal)?;
    let (k, ric, poles) = (design.gain(), design.riccati(), design.poles());
    if json {
        print_json(&design.json(&model));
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
            spectral_abscissa(poles),
            model.time_unit
        );
        println!(
            "closed-loop eigenvalues (1/{}): {}",
            model.time_unit,
            format_eigenvalues(poles)
        );
    }
    Ok(())
}
