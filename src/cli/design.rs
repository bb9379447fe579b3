//! `ridesweep design`: the active regulator (LQR, report eq. 25–35), the
//! passive spring/damper optimiser (eq. 23–24), or a robust state feedback
//! over a sweep file's box (`design robust`, in `cli::design_robust`).
use clap::{Args, ValueEnum};
use serde_json::json;

use ridesweep::design::{lqr, passive};
use ridesweep::numeric::eig::spectral_abscissa;
use ridesweep::study::report::springs_text;
use ridesweep::vehicle::file::Vehicle;
use ridesweep::vehicle::statespace::{Springs, RIGID_STATES};

use super::{load_vehicle, print_json, CliResult};
use crate::Common;

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum What {
    /// Optimal regulator gains from the vehicle file's weights.
    Lqr,
    /// Passive springs and dampers minimising the report's cost, from several starts.
    Passive,
    /// A state feedback for the uncertainty box of --sweep FILE, certified
    /// (worst-case cost and rms, stability margin) beside the baseline design.
    Robust,
}

/// How `design robust` finds the gain.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum RobustMethod {
    /// The worst-case cost over the box's corners and samples minimised over
    /// the gain's free entries (structured gains allowed), then certified.
    Tuned,
    /// The convex guaranteed-cost (H2) state feedback over the box's vertices.
    Lmi,
}

#[derive(Args, Debug)]
pub struct DesignArgs {
    #[command(flatten)]
    pub common: Common,
    /// What to design.
    pub what: What,
    /// `lqr` only: design from a model file's [lqr] table instead of the vehicle.
    #[arg(long, value_name = "FILE")]
    pub model: Option<std::path::PathBuf>,
    /// Passive optimiser: iterations per start (default 2000).
    #[arg(long)]
    pub max_iters: Option<u64>,
    /// Passive optimiser: search within this factor either side of the file's K and B (default 10).
    #[arg(long)]
    pub box_factor: Option<f64>,
    /// Passive optimiser: reject designs with a mode slower than this (s; default 60).
    #[arg(long)]
    pub max_time_constant: Option<f64>,
    /// `robust` only: the grid sweep file whose box is the plant's uncertainty.
    #[arg(long, value_name = "FILE")]
    pub sweep: Option<std::path::PathBuf>,
    /// `robust` only: how the gain is found.
    #[arg(long, value_enum, default_value = "tuned")]
    pub method: RobustMethod,
    /// `robust --method tuned` only: stop tuning (all starts) after this many seconds.
    #[arg(long, value_name = "SECONDS", default_value_t = 300.0)]
    pub tune_time_limit: f64,
    /// `robust` only: design over the box scaled by each of these factors
    /// about the nominal (comma-separated), with the baseline beside it; writes
    /// a CSV and a PNG of nominal and certified worst-case cost to --figures.
    #[arg(long, value_name = "K1,K2,...", value_delimiter = ',')]
    pub pareto: Vec<f64>,
    /// `robust --pareto` only: the directory of its CSV and PNG.
    #[arg(long, value_name = "DIR", default_value = "figures")]
    pub figures: std::path::PathBuf,
    /// `robust` only: the backend of the tuning's batched evaluation of the box.
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: super::certify::CertifyBackend,
    /// `robust` only: relative gap (upper − lower)/upper of each certified interval.
    #[arg(long, default_value_t = 1e-2)]
    pub gap: f64,
    /// `robust` only: stop each certified interval after this many seconds.
    #[arg(long, value_name = "SECONDS")]
    pub ride_time_limit: Option<f64>,
    /// `robust` only: most sub-boxes (SDPs) per certified interval.
    #[arg(long, default_value_t = 20_000)]
    pub ride_max_boxes: u64,
    /// `robust` only: write the design as a model file (a model sweep) or a
    /// vehicle file with `active.gains` (TRACV) that analyze, sweep and certify read.
    #[arg(long, value_name = "FILE")]
    pub out: Option<std::path::PathBuf>,
}

/// The passive optimiser's options refused for `design lqr`.
fn refuse_optimiser_options(args: &DesignArgs) -> CliResult {
    let given = [
        ("--max-iters", args.max_iters.is_some()),
        ("--box-factor", args.box_factor.is_some()),
        ("--max-time-constant", args.max_time_constant.is_some()),
    ];
    match (args.what, given.iter().find(|(_, on)| *on)) {
        (What::Lqr, Some((name, _))) => Err(super::not_applicable(format!(
            "{name} sets the passive optimiser and applies only to `design passive`; \
             `design lqr` solves the Riccati equation directly (its weights are the vehicle file's [weights] or the model's [lqr])"
        ))),
        _ => Ok(()),
    }
}

pub fn run(args: DesignArgs) -> CliResult {
    refuse_optimiser_options(&args)?;
    if let What::Robust = args.what {
        return run_robust(&args);
    }
    if args.sweep.is_some() || args.out.is_some() {
        return Err(super::not_applicable(
            "--sweep and --out apply to `design robust`, which designs over a sweep file's box"
                .into(),
        ));
    }
    if let Some(path) = &args.model {
        if !matches!(args.what, What::Lqr) || args.common.vehicle.is_some() {
            return Err(super::CliError::bad_input(anyhow::anyhow!(
                "--model designs the model file's [lqr] regulator: use `design lqr --model FILE` (without --vehicle)"
            )));
        }
        return super::model::design_lqr(path, args.common.json);
    }
    let v = load_vehicle(args.common.vehicle.as_deref())?;
    match args.what {
        What::Lqr => design_lqr(&v, args.common.json),
        What::Passive => design_passive(&v, &args),
        What::Robust => run_robust(&args),
    }
}

/// `design robust --sweep FILE`.
fn run_robust(args: &DesignArgs) -> CliResult {
    if args.model.is_some() || args.common.vehicle.is_some() {
        return Err(super::not_applicable(
            "design robust takes its model or vehicle from the sweep file (model = or vehicle =); drop --model/--vehicle".into(),
        ));
    }
    let Some(sweep) = &args.sweep else {
        return Err(super::CliError::bad_input(anyhow::anyhow!(
            "design robust needs --sweep FILE: a grid sweep file whose axes are the plant's uncertainty"
        )));
    };
    let method = match args.method {
        RobustMethod::Lmi => ridesweep::robust::robust_design::Method::Lmi,
        RobustMethod::Tuned => ridesweep::robust::robust_design::Method::Tuned,
    };
    super::design_robust::run(&super::design_robust::RobustRequest {
        sweep,
        method,
        gap: args.gap,
        ride_time_limit: args.ride_time_limit,
        ride_max_boxes: args.ride_max_boxes,
        tune_time_limit: args.tune_time_limit,
        backend: args.backend,
        pareto: &args.pareto,
        figures: &args.figures,
        out: args.out.as_deref(),
        json: args.common.json,
    })
}

/// `design lqr`: the regulator from the vehicle file's weights, its gains
/// and closed loop.
fn design_lqr(v: &Vehicle, json: bool) -> CliResult {
    let l = lqr::design(v, &v.weights)?;
    let g = l.gains;
    if json {
        print_json(&json!({
            "gains": [(0..6).map(|c| g[(0, c)]).collect::<Vec<_>>(), (0..6).map(|c| g[(1, c)]).collect::<Vec<_>>()],
            "states": RIGID_STATES,
            "riccati_relative_residual": l.riccati.relative_residual,
            "closed_loop_eigenvalues": l.riccati.closed_loop.iter().map(|z| json!({"re": z.re, "im": z.im})).collect::<Vec<_>>(),
        }));
    } else {
        println!(
            "LQR gains u = G x (nondimensional), weights {:?}",
            v.weights.as_array()
        );
        println!(
            "  {:>6}{}",
            "",
            RIGID_STATES
                .iter()
                .map(|n| format!("{n:>11}"))
                .collect::<String>()
        );
        for (r, name) in ["dw1", "dw2"].iter().enumerate() {
            println!(
                "  {name:>6}{}",
                (0..6)
                    .map(|c| format!("{:>11.4}", g[(r, c)]))
                    .collect::<String>()
            );
        }
        println!(
            "Riccati relative residual {:.2e} ({} sign-function iterations); closed loop max Re λ = {:.4} 1/tau_D",
            l.riccati.relative_residual,
            l.riccati.sign_iterations,
            spectral_abscissa(&l.riccati.closed_loop)
        );
    }
    Ok(())
}

/// `design passive`: the springs and dampers minimising the report's cost
/// from several starts, beside the vehicle file's own.
fn design_passive(v: &Vehicle, args: &DesignArgs) -> CliResult {
    let file = Springs::of(v);
    let j_file = passive::passive_cost(v, &file)?;
    let box_factor = args.box_factor.unwrap_or(10.0);
    let max_time_constant = args.max_time_constant.unwrap_or(60.0);
    if !(box_factor.is_finite() && box_factor > 1.0) || !(max_time_constant > 0.0) {
        return Err(super::CliError::bad_input(anyhow::anyhow!(
            "--box-factor must be > 1 and --max-time-constant > 0 (got {box_factor} and {max_time_constant})"
        )));
    }
    let bounds = passive::SearchBounds {
        box_factor,
        max_time_constant_s: max_time_constant,
    };
    let max_iters = args.max_iters.unwrap_or(2000);
    let opt = passive::optimise(v, &passive::default_starts(v), bounds, max_iters)?;
    if args.common.json {
        print_json(
            &json!({"best": opt.best, "cost": opt.cost, "file": file, "file_cost": j_file, "runs": opt.runs}),
        );
        return Ok(());
    }
    println!(
        "passive cost J = (rms accel c.g./0.01 g)² + (rms gap LE/0.33 in)² + (rms gap TE/0.33 in)²"
    );
    match j_file {
        Some(j) => println!("  vehicle file: {}  J = {j:.4}", springs_text(&file)),
        None => println!("  vehicle file: {}  unstable", springs_text(&file)),
    }
    for r in &opt.runs {
        println!(
            "  start {}\n     -> {}  J = {:.4} ({} iterations{}{})",
            springs_text(&r.start),
            springs_text(&r.best),
            r.cost,
            r.iterations,
            if r.converged { "" } else { ", NOT converged" },
            if r.on_box.is_empty() {
                String::new()
            } else {
                format!(", on the box: {}", r.on_box.join(" "))
            }
        );
    }
    println!("best: {}  J = {:.4}", springs_text(&opt.best), opt.cost);
    println!(
        "(search box: x{} either side of the file's values, modes faster than {} s; optimum on the box for: {})",
        opt.bounds.box_factor,
        opt.bounds.max_time_constant_s,
        if opt.on_box.is_empty() { "none".to_string() } else { opt.on_box.join(", ") }
    );
    Ok(())
}
