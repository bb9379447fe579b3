//! `ridesweep sensitivity`: the derivative of every eigenvalue, of the spectral
//! abscissa and of the headline rms (TRACV's c.g. acceleration; a model file's
//! first acceleration output) with respect to every parameter at the nominal
//! design, raw and normalised, ranked; bar charts with `--out`. The
//! computation is `ridesweep::robust::sensitivity`; this file renders it.
use std::path::PathBuf;

use clap::Args;
use serde_json::json;

use ridesweep::lti::model::Model;
use ridesweep::robust::report::sensitivity_json;
use ridesweep::robust::sensitivity::{
    model_sensitivities, sensitivities, write_figures, DerivativeSource, Sensitivities,
};
use ridesweep::robust::{frequency_hz, is_oscillatory};
use ridesweep::vehicle::statespace::Suspension;

use super::margins::robust_error;
use super::{load_vehicle, num, print_json, CliError, CliResult};
use crate::Common;

#[derive(Args, Debug)]
pub struct SensitivityArgs {
    #[command(flatten)]
    pub common: Common,
    /// Suspension: rigid, passive, active (full state feedback) or blind (default active; not with --model).
    #[arg(long, short, value_name = "NAME")]
    pub suspension: Option<Suspension>,
    /// A model file instead of the built-in vehicle: every parameter of the
    /// file and every gain entry K[i,j] that changes its closed loop or noise.
    #[arg(long, value_name = "FILE", conflicts_with = "vehicle")]
    pub model: Option<PathBuf>,
    /// With --model: the output whose rms is differentiated (default: the
    /// first acceleration output, else the first output).
    #[arg(long, value_name = "NAME", requires = "model")]
    pub output: Option<String>,
    /// Write the bar charts (sensitivity_abscissa.png, sensitivity_rms.png, each
    /// with its CSV) in this directory (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

pub fn run(args: SensitivityArgs) -> CliResult {
    let s = match &args.model {
        Some(path) => {
            super::margins::refuse_suspension_with_model(args.suspension)?;
            model_sensitivities(&Model::load(path)?, args.output.as_deref())
                .map_err(robust_error)?
        }
        None => {
            let v = load_vehicle(args.common.vehicle.as_deref())?;
            let suspension = args.suspension.unwrap_or(Suspension::Active);
            sensitivities(&v, suspension).map_err(robust_error)?
        }
    };
    let mut files = Vec::new();
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).map_err(|e| {
            CliError::other(anyhow::anyhow!("cannot create {}: {e}", dir.display()))
        })?;
        files = write_figures(&s, dir)
            .map_err(robust_error)?
            .iter()
            .map(|p| p.display().to_string())
            .collect();
    }
    if args.common.json {
        let mut obj = sensitivity_json(&s);
        obj["files"] = json!(files);
        print_json(&obj);
        return Ok(());
    }
    print_tables(&s);
    if !files.is_empty() {
        println!("wrote {}", files.join(", "));
    }
    Ok(())
}

fn print_tables(s: &Sensitivities) {
    let tu = &s.time_unit;
    println!("sensitivities of the {} at its nominal design", s.system);
    println!("\nnominal eigenvalues (1/{tu}) and condition numbers κ = ‖w‖‖v‖/|wᴴv|:");
    for (i, (z, k)) in s.eigenvalues.iter().zip(&s.condition).enumerate() {
        if z.im < 0.0 && is_oscillatory(*z) {
            continue;
        }
        let value = if is_oscillatory(*z) {
            format!(
                "{:>9.4} ± {:.4}i  ({:.4} Hz)",
                z.re,
                z.im.abs(),
                frequency_hz(*z, s.seconds_per_time_unit)
            )
        } else {
            format!("{:>9.4} (real)", z.re)
        };
        println!(
            "  λ{i} = {value}, κ = {k:.3}{}",
            if i == s.dominant { "  <- dominant" } else { "" }
        );
    }
    let unit = if s.rms_unit.is_empty() {
        "its unit".to_string()
    } else {
        s.rms_unit.clone()
    };
    match &s.rms {
        Ok(r) => println!("rms {} r = {} {}", s.rms_output, num(*r), s.rms_unit),
        Err(why) => println!("no rms: {why}"),
    }
    println!(
        "\nranked by |p·∂α/∂p| (α = max Re λ, 1/{tu}; r = rms {}, {unit}):",
        s.rms_output
    );
    println!(
        "  {:>4}  {:<34} {:>12} {:<11} {:>12} {:>12} {:>12} {:>12} {:>10}",
        "rank",
        "parameter",
        "nominal",
        "unit",
        "∂α/∂p",
        "p·∂α/∂p",
        "∂r/∂p",
        "p·∂r/∂p",
        "(p/r)∂r/∂p"
    );
    let r = s.rms.as_ref().ok().copied();
    for (i, p) in s.params.iter().enumerate() {
        let opt = |x: Option<f64>| x.map(num).unwrap_or_else(|| "-".into());
        println!(
            "  {:>4}  {:<34} {:>12} {:<11} {:>12} {:>12} {:>12} {:>12} {:>10}",
            i + 1,
            p.param,
            num(p.nominal),
            if p.unit.is_empty() { "-" } else { &p.unit },
            num(p.abscissa),
            num(p.abscissa_normalised()),
            opt(p.rms),
            opt(p.rms_normalised()),
            opt(p.rms_normalised().zip(r).map(|(d, r)| d / r)),
        );
    }
    let shown: Vec<usize> = (0..s.eigenvalues.len())
        .filter(|&i| !(s.eigenvalues[i].im < 0.0 && is_oscillatory(s.eigenvalues[i])))
        .collect();
    println!("\nnormalised eigenvalue sensitivities p·∂λ/∂p (1/{tu}; conjugates mirror):");
    print!("  {:<34}", "parameter");
    for &i in &shown {
        print!(" {:>20}", format!("λ{i}"));
    }
    println!();
    for p in &s.params {
        print!("  {:<34}", p.param);
        for &i in &shown {
            let d = p.eigen_normalised(i);
            let cell = if is_oscillatory(s.eigenvalues[i]) {
                format!("{:+.3e}{:+.3e}i", d.re, d.im)
            } else {
                format!("{:+.3e}", d.re)
            };
            print!(" {cell:>20}");
        }
        println!();
    }
    println!(
        "  (∂A/∂p: linear term of the exact one-parameter expansion{}; ∂λ/∂p = wᴴA'v/(wᴴv); \
         ∂r/∂p from the derivative of the Lyapunov equation)",
        if s.params
            .iter()
            .any(|p| p.source == DerivativeSource::CentralDifference)
        {
            ", or a central difference (step 1e-6|p|) where there is none: see --json"
        } else {
            ""
        }
    );
}
