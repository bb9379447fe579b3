//! `analyze --model FILE` and `design lqr --model FILE`: the analyses of any
//! linear system written as a model file (`ridesweep::lti`), printed as
//! tables or as one JSON object.
use std::path::Path;

use nalgebra::{Complex, DMatrix};
use ridesweep::analysis::iso2631::{Boundary1978, Exposure};
use ridesweep::lti::analysis::{analyze as analyze_model, ModelAnalysis};
use ridesweep::lti::model::{ControlLaw, Model};
use ridesweep::lti::report::{analysis_json, law_name, lqr_design, rows};
use ridesweep::numeric::eig::spectral_abscissa;
use ridesweep::numeric::format_eigenvalues;

use super::{print_json, CliError, CliResult};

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
