//! `ridesweep worst-case --sweep FILE`: the worst point of a grid sweep file's
//! box (largest spectral abscissa or worst ISO margin), from a coarse grid on the
//! chosen backend refined by Nelder–Mead on the CPU model. The search is
//! `ridesweep::robust::worst_case`; this file renders it.
use std::path::PathBuf;

use clap::{Args, ValueEnum};
use ridesweep::robust::report::{worst_case_json, worst_case_unit};
use ridesweep::robust::worst_case::{worst_case, WorstCase, WorstCaseOptions, WorstMetric};
use ridesweep::sweep::plan::Plan;
use ridesweep::sweep::run::Backend;

use super::margins::robust_error;
use ridesweep::sweep::backends::open_backend;

use super::sweep::{BackendChoice, PrecisionChoice};
use super::{num, print_json, CliError, CliResult};

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum MetricChoice {
    /// max Re λ (1/tau_D): ≥ 0 is unstable.
    #[value(name = "spectral_abscissa", alias = "spectral-abscissa")]
    SpectralAbscissa,
    /// Worst seat's one-third-octave rms over the ISO 2631:1978 boundary (stable points).
    #[value(name = "iso_margin", alias = "iso-margin")]
    IsoMargin,
}

#[derive(Args, Debug)]
pub struct WorstCaseArgs {
    /// Grid sweep file (TOML, sweeps/*.toml format); its axes' ranges are the box.
    #[arg(long, value_name = "FILE")]
    pub sweep: PathBuf,
    #[arg(long, value_enum, default_value = "spectral_abscissa")]
    pub metric: MetricChoice,
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: BackendChoice,
    /// GPU precision: auto, f32 or f64 (default auto; not with --backend cpu).
    #[arg(long, value_enum)]
    pub precision: Option<PrecisionChoice>,
    /// Coarse grid nodes per axis (fewer when the grid would exceed 2^20 points).
    #[arg(long, default_value_t = 32)]
    pub steps: u32,
    /// Local searches started from the best coarse nodes.
    #[arg(long, default_value_t = 4)]
    pub seeds: usize,
    /// Nelder–Mead iterations per search.
    #[arg(long, default_value_t = 400)]
    pub max_iters: u64,
    /// Print one JSON object instead of a summary.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: WorstCaseArgs) -> CliResult {
    super::sweep::refuse_gpu_options_on_cpu(args.backend, args.precision, false)?;
    let plan = Plan::from_file(&args.sweep).map_err(CliError::bad_input)?;
    let metric = match args.metric {
        MetricChoice::SpectralAbscissa => WorstMetric::SpectralAbscissa,
        MetricChoice::IsoMargin => WorstMetric::IsoMargin,
    };
    let opts = WorstCaseOptions {
        steps: args.steps,
        seeds: args.seeds,
        max_iters: args.max_iters,
        ..WorstCaseOptions::default()
    };
    if args.steps < 2 || args.seeds == 0 || args.max_iters == 0 {
        return Err(CliError::bad_input(anyhow::anyhow!(
            "--steps must be ≥ 2, --seeds ≥ 1 and --max-iters ≥ 1 (got {}, {}, {})",
            args.steps,
            args.seeds,
            args.max_iters
        )));
    }
    let mut notes = Vec::new();
    let precision = args.precision.unwrap_or(PrecisionChoice::Auto);
    let mut backend = open_backend(args.backend.into(), precision.into(), None, &mut notes)?;
    for n in &notes {
        eprintln!("note: {n}");
    }
    let w = worst_case(&plan, metric, &mut backend, &opts).map_err(robust_error)?;
    let unit = worst_case_unit(&plan, metric);
    if args.json {
        print_json(&worst_case_json(&plan, &w, &unit, &backend));
        return Ok(());
    }
    print_search(&plan, metric, &w, &unit, &backend);
    print_verdict(&plan, metric, &w);
    Ok(())
}

/// The box searched, the coarse grid, each local search, and the worst point.
fn print_search(plan: &Plan, metric: WorstMetric, w: &WorstCase, unit: &str, backend: &Backend) {
    println!(
        "{}: worst {} over the box of {} ({})",
        plan.title,
        metric.name(),
        plan.source,
        plan.family.label()
    );
    for (k, name) in w.names.iter().enumerate() {
        let (a, b) = (w.lo[k].min(w.hi[k]), w.lo[k].max(w.hi[k]));
        println!(
            "  {name:<34} in [{}, {}] {}",
            num(a),
            num(b),
            ridesweep::robust::parameter_unit(name)
        );
    }
    println!(
        "coarse grid: {} points ({} per axis) on {} [{}, {}]: best {} {}, {} unstable, {} unconverged",
        w.coarse_points,
        w.coarse_steps
            .iter()
            .map(|s| s.to_string())
            .collect::<Vec<_>>()
            .join("x"),
        backend.name(),
        backend.adapter(),
        backend.precision(),
        num(w.coarse_best),
        unit,
        w.coarse_unstable,
        w.coarse_unconverged
    );
    for (i, r) in w.refinements.iter().enumerate() {
        println!(
            "  search {}: {} -> {} {} in {} Nelder-Mead iterations",
            i + 1,
            num(r.start_value),
            num(r.value),
            unit,
            r.iterations
        );
    }
    println!(
        "worst point: {}",
        w.names
            .iter()
            .zip(&w.params)
            .map(|(k, x)| format!("{k} = {}", num(*x)))
            .collect::<Vec<_>>()
            .join(", ")
    );
}

/// The worst value found and what it means: stable or not, within the ISO
/// boundary or not.
fn print_verdict(plan: &Plan, metric: WorstMetric, w: &WorstCase) {
    match metric {
        WorstMetric::SpectralAbscissa => println!(
            "worst max Re λ = {:.6} 1/{}: {}",
            w.value,
            plan.family.time_unit_name(),
            if w.unstable {
                "UNSTABLE (the box contains divergent designs)"
            } else {
                "stable everywhere in the box"
            }
        ),
        WorstMetric::IsoMargin => {
            println!(
                "worst iso_margin = {:.5} x the ISO 2631:1978 boundary at {} ({}); max Re λ there = {:.6} 1/{}",
                w.value,
                w.station.as_deref().unwrap_or("?"),
                if w.value > 1.0 { "exceeds it" } else { "within it" },
                w.spectral_abscissa,
                plan.family.time_unit_name()
            );
            if w.coarse_unstable > 0 {
                println!(
                    "note: {} coarse nodes are unstable: there the ride is unbounded (iso_margin is taken over stable points only)",
                    w.coarse_unstable
                );
            }
        }
    }
}
