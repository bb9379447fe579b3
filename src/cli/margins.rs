//! `ridesweep margins`: the nominal design's distance to the stability boundary
//! along every parameter direction, both signs, ranked (the report's "gain
//! margin" table). The search is `ridesweep::robust::margins`; this file parses
//! the options and renders the table or the JSON.
use clap::Args;
use std::path::PathBuf;

use ridesweep::family::model_parameters;
use ridesweep::lti::model::Model;
use ridesweep::robust::margins::{all_margins, margins_of_family, Margin, MarginOptions};
use ridesweep::robust::report::{model_margins_json, tracv_margins_json};
use ridesweep::robust::{parameter_unit, RobustError};
use ridesweep::vehicle::statespace::Suspension;

use super::{load_vehicle, num, print_json, CliError, CliResult};
use crate::Common;

#[derive(Args, Debug)]
pub struct MarginsArgs {
    #[command(flatten)]
    pub common: Common,
    /// Suspension: rigid, passive, active (full state feedback) or blind (default active; not with --model).
    #[arg(long, short, value_name = "NAME")]
    pub suspension: Option<Suspension>,
    /// A model file instead of the built-in vehicle: every parameter of the
    /// file and every gain entry K[i,j] that changes its closed loop.
    #[arg(long, value_name = "FILE", conflicts_with = "vehicle")]
    pub model: Option<PathBuf>,
    /// Scale factors searched, LO,HI (must contain 1): "+" moves each parameter
    /// from 1× nominal up to HI×, "-" down to LO× (a zero nominal moves by ±(s − 1)).
    #[arg(
        long,
        value_name = "LO,HI",
        value_delimiter = ',',
        allow_hyphen_values = true,
        default_value = "0.0,4.0"
    )]
    pub range: Vec<f64>,
    /// Bisection tolerance on the scale factor.
    #[arg(long, default_value_t = 1e-6)]
    pub tol: f64,
    /// March steps per direction before bisection (quadratic spacing, dense near 1).
    #[arg(long, default_value_t = 1000)]
    pub steps: usize,
}

/// `--suspension` picks one of the vehicle's suspensions: refused with `--model`.
pub fn refuse_suspension_with_model(s: Option<Suspension>) -> CliResult {
    match s {
        None => Ok(()),
        Some(s) => Err(super::not_applicable(format!(
            "--suspension {s} picks a suspension of the built-in vehicle and does not apply to --model: \
             a model file is the whole system, its feedback law included ([feedback] or [lqr]); drop --suspension"
        ))),
    }
}

/// A robustness error as the command's error (its kind decides the exit code).
pub fn robust_error(e: RobustError) -> CliError {
    CliError::from(e)
}

/// The options from the command line, validated.
pub fn options(range: &[f64], tol: f64, steps: usize) -> Result<MarginOptions, CliError> {
    let [lo, hi] = range else {
        return Err(CliError::bad_input(anyhow::anyhow!(
            "--range needs two scale factors LO,HI (e.g. 0.0,4.0), got {}",
            range.len()
        )));
    };
    let opts = MarginOptions {
        lo: *lo,
        hi: *hi,
        tol,
        steps,
    };
    opts.validate().map_err(robust_error)?;
    Ok(opts)
}

pub fn run(args: MarginsArgs) -> CliResult {
    let opts = options(&args.range, args.tol, args.steps)?;
    if let Some(path) = &args.model {
        refuse_suspension_with_model(args.suspension)?;
        return run_model(&args, path, &opts);
    }
    let suspension = args.suspension.unwrap_or(Suspension::Active);
    let v = load_vehicle(args.common.vehicle.as_deref())?;
    let margins = all_margins(&v, suspension, &opts).map_err(robust_error)?;
    if args.common.json {
        print_json(&tracv_margins_json(
            suspension,
            v.flight.tau_dynamic_s,
            &opts,
            &margins,
        ));
        return Ok(());
    }
    println!(
        "stability margins of the {} suspension of {}: each parameter scaled from 1x nominal to the first \
         crossing of max Re λ through 0 (searched {}x..{}x, bisection to ±{:.1e} on the scale)",
        suspension,
        v.name,
        opts.lo,
        opts.hi,
        opts.tol / 2.0
    );
    println!(
        "  {:>4}  {:<34} {:>3} {:>12} {:<11} {:>14} {:>11}  {:<24} {:>9}",
        "rank",
        "parameter",
        "dir",
        "nominal",
        "unit",
        "boundary x",
        "margin %",
        "crossing λ (1/tau_D)",
        "freq Hz"
    );
    for (i, m) in margins.iter().enumerate() {
        let (boundary, margin, crossing, freq) = columns(m);
        println!(
            "  {:>4}  {:<34} {:>3} {:>12} {:<11} {:>14} {:>11}  {:<24} {:>9}",
            i + 1,
            m.param,
            m.direction.symbol(),
            num(m.nominal),
            parameter_unit(&m.param),
            boundary,
            margin,
            crossing,
            freq
        );
    }
    print_notes(&margins);
    println!(
        "  (boundary x: scale factor on the nominal at the crossing; margin %: (x − 1)·100; \
         f = |Im λ|/(2π tau_D), tau_D = {} s; a real crossing is a divergence)",
        v.flight.tau_dynamic_s
    );
    Ok(())
}

/// `margins --model FILE`.
fn run_model(args: &MarginsArgs, path: &std::path::Path, opts: &MarginOptions) -> CliResult {
    let model = Model::load(path)?;
    let family = model_parameters(&model).map_err(|e| robust_error(e.into()))?;
    let margins = margins_of_family(&family, opts).map_err(robust_error)?;
    let unit = &model.time_unit;
    if args.common.json {
        print_json(&model_margins_json(&model, opts, &margins));
        return Ok(());
    }
    println!(
        "stability margins of the model `{}` ({}): each parameter scaled from 1x nominal to the first \
         crossing of max Re λ through 0 (searched {}x..{}x, bisection to ±{:.1e} on the scale)",
        model.name,
        model.source,
        opts.lo,
        opts.hi,
        opts.tol / 2.0
    );
    println!(
        "  {:>4}  {:<20} {:>3} {:>12} {:>14} {:>11}  {:<24} {:>9}",
        "rank",
        "parameter",
        "dir",
        "nominal",
        "boundary x",
        "margin %",
        format!("crossing λ (1/{unit})"),
        "freq Hz"
    );
    for (i, m) in margins.iter().enumerate() {
        let (boundary, margin, crossing, freq) = columns(m);
        println!(
            "  {:>4}  {:<20} {:>3} {:>12} {:>14} {:>11}  {:<24} {:>9}",
            i + 1,
            m.param,
            m.direction.symbol(),
            num(m.nominal),
            boundary,
            margin,
            crossing,
            freq
        );
    }
    print_notes(&margins);
    println!(
        "  (boundary x: scale factor on the nominal at the crossing; margin %: (x − 1)·100; \
         f = |Im λ|/(2π·{} s); a real crossing is a divergence; a zero nominal moves by ±(x − 1))",
        model.seconds_per_unit
    );
    Ok(())
}

/// The boundary, margin, crossing and frequency cells of one margin's row.
fn columns(m: &Margin) -> (String, String, String, String) {
    let (boundary, margin) = match m.boundary_scale {
        Some(s) => (format!("{s:.7}"), format!("{:+.4}", 100.0 * (s - 1.0))),
        None if m.stopped.is_some() => (
            format!("none to {}", num(m.searched_to)),
            "(stopped)".into(),
        ),
        None => ("none".into(), "-".into()),
    };
    let crossing = match m.crossing {
        Some(z) if m.kind() == Some("oscillatory") => {
            format!("{:.2e} ± {:.4}i", z.re, z.im.abs())
        }
        Some(z) => format!("{:.2e} (real)", z.re),
        None => "-".into(),
    };
    let freq = match (m.frequency_hz, m.kind()) {
        (Some(_), Some("real")) => "0 (real)".to_string(),
        (Some(f), _) => format!("{f:.4}"),
        _ => "-".into(),
    };
    (boundary, margin, crossing, freq)
}

/// A note for every search that stopped before its range ended.
fn print_notes(margins: &[Margin]) {
    let stopped: Vec<&Margin> = margins.iter().filter(|m| m.stopped.is_some()).collect();
    for m in stopped {
        println!(
            "  note: {} {}: {}",
            m.param,
            m.direction.symbol(),
            m.stopped.as_deref().unwrap_or("")
        );
    }
}
