//! `ridesweep report --robust`: the report's comparison of suspensions redone
//! over a box of the stability derivatives (`study::robust`): a table (or
//! JSON) of each design's nominal and certified worst-case c.g. rms
//! acceleration and the box's certified margin, and a bar chart of them.
use std::time::Duration;

use serde_json::json;

use ridesweep::robust::bars::{bar_chart, Bar};
use ridesweep::robust::certify_gpu::open_vertex_backend;
use ridesweep::study::robust::{
    derivative_parameters, robust_comparison, Design, DesignRow, RobustOptions,
};
use ridesweep::sweep::backends::{open_backend, PrecisionChoice};

use super::report::ReportArgs;
use super::{num, print_json, CliError, CliResult};

/// A positive number of seconds as a limit, named by its option if not.
fn limit(option: &str, t: f64) -> Result<Option<Duration>, CliError> {
    if t.is_finite() && t > 0.0 {
        Ok(Some(Duration::from_secs_f64(t)))
    } else {
        Err(CliError::bad_input(anyhow::anyhow!(
            "{option} {t}: write a positive number of seconds, e.g. 120"
        )))
    }
}

pub fn run(args: &ReportArgs) -> CliResult {
    if args.rms_scale.is_some() {
        return Err(super::not_applicable(
            "--rms-scale scales the nominal study's rms; the comparison under uncertainty uses the vehicle file's input".into(),
        ));
    }
    let mut opts = RobustOptions::defaults();
    opts.spread = args.spread;
    opts.parameters = derivative_parameters(matches!(
        args.derivatives,
        super::report::RobustDerivatives::All
    ));
    opts.certify.time_limit = limit("--time-limit", args.time_limit)?;
    opts.ride.time_limit = limit("--ride-time-limit", args.ride_time_limit)?;
    opts.tune.time_limit =
        limit("--tune-time-limit", args.tune_time_limit)?.expect("a positive limit");
    let designs = chosen_designs(&args.designs)?;
    let vehicle =
        match &args.common.vehicle {
            Some(p) => Some(std::path::absolute(p).map_err(|e| {
                CliError::bad_input(anyhow::anyhow!("--vehicle {}: {e}", p.display()))
            })?),
            None => None,
        };
    let choice = super::certify::backend_choice(args.backend);
    let mut notes = Vec::new();
    let mut vertices = open_vertex_backend(choice, &mut notes).map_err(CliError::from)?;
    for n in &notes {
        eprintln!("report: {n}");
    }
    let mut batch = open_backend(choice, PrecisionChoice::Auto, None, &mut Vec::new())?;
    let bar = super::progress::bar(
        indicatif::ProgressStyle::with_template("{spinner} {elapsed} {msg}").expect("template"),
        args.common.json,
    );
    bar.enable_steady_tick(Duration::from_millis(200));
    let rows = robust_comparison(
        &designs,
        vehicle.as_deref(),
        &opts,
        vertices.as_mut(),
        Some(&mut batch),
        &mut |name, stage| {
            bar.set_message(format!("{name}: {stage}"));
            bar.tick();
        },
    )
    .map_err(CliError::from)?;
    bar.finish_and_clear();
    let figure = if args.no_figures {
        None
    } else {
        Some(write_figure(args, &opts, &rows)?)
    };
    if args.common.json {
        print_json(&comparison_json(&opts, &rows, figure.as_deref()));
    } else {
        print_table(&opts, &rows);
        if let Some(f) = figure {
            println!("\nfigure written to {}", f.display());
        }
    }
    Ok(())
}

/// The designs `--designs` names, in the order given (all without it).
fn chosen_designs(names: &[String]) -> Result<Vec<Design>, CliError> {
    let all = Design::report_designs();
    if names.is_empty() {
        return Ok(all);
    }
    let mut chosen: Vec<Design> = Vec::new();
    for n in names {
        let Some(d) = all.iter().find(|d| d.name == *n) else {
            let known: Vec<&str> = all.iter().map(|d| d.name.as_str()).collect();
            return Err(CliError::bad_input(anyhow::anyhow!(
                "--designs: unknown design `{n}`; write some of {}",
                known.join(", ")
            )));
        };
        if chosen.iter().any(|c| c.name == *n) {
            return Err(CliError::bad_input(anyhow::anyhow!(
                "--designs: `{n}` is named twice"
            )));
        }
        chosen.push(d.clone());
    }
    Ok(chosen)
}

/// `{"box", "suspensions": [...], "figure"}`.
fn comparison_json(
    opts: &RobustOptions,
    rows: &[DesignRow],
    figure: Option<&std::path::Path>,
) -> serde_json::Value {
    let suspensions: Vec<_> = rows
        .iter()
        .map(|r| {
            let w = r.worst_rms_cg_g.as_ref();
            json!({
                "name": r.name,
                "suspension": r.suspension,
                "rms_cg_g": {
                    "nominal": r.nominal_rms_cg_g,
                    "lower": w.map(|w| w.lower),
                    "upper": w.and_then(|w| w.upper),
                    "at": w.map(|w| named(&opts.parameters, &w.at)),
                    "stopped": w.and_then(|w| w.stopped.clone()),
                },
                "margin": {"lower": r.margin_lower, "upper": r.margin_upper,
                           "stopped": r.margin_stopped,
                           "unit": "x the box's half-widths about the nominal"},
                "stable_for_all": r.stable_for_all,
                "robust_design": r.robust,
                "gains": r.gains,
            })
        })
        .collect();
    json!({
        "box": {"parameters": opts.parameters, "spread": opts.spread,
                "about": "each derivative within ±spread × its nominal; gains and springs at the design"},
        "suspensions": suspensions,
        "figure": figure.map(|p| p.display().to_string()),
    })
}

/// `{name: value}` of a parameter vector in the box's order.
fn named(names: &[String], p: &[f64]) -> serde_json::Value {
    names
        .iter()
        .zip(p)
        .map(|(k, v)| (k.clone(), json!(v)))
        .collect::<serde_json::Map<_, _>>()
        .into()
}

fn print_table(opts: &RobustOptions, rows: &[DesignRow]) {
    println!(
        "The comparison under uncertainty: the {} stability derivatives each within ±{} % of nominal",
        opts.parameters.len(),
        100.0 * opts.spread
    );
    println!(
        "  {:<14} {:>12} {:>26} {:>22}  proven stable",
        "suspension", "nominal g", "certified worst case g", "margin (x box)"
    );
    for r in rows {
        let worst = match &r.worst_rms_cg_g {
            Some(w) => format!(
                "[{}, {}]{}",
                num(w.lower),
                w.upper.map_or("none".into(), num),
                if w.stopped.is_some() { "*" } else { "" }
            ),
            None => "- (box not proven stable)".into(),
        };
        let margin = match r.margin_upper {
            Some(u) => format!("[{}, {}]", num(r.margin_lower), num(u)),
            None => format!("≥ {}", num(r.margin_lower)),
        } + if r.margin_stopped.is_some() { "*" } else { "" };
        let proven = match r.stable_for_all {
            Some(true) => "yes",
            Some(false) => "no (unstable point)",
            None => "undecided",
        };
        println!(
            "  {:<14} {:>12} {:>26} {:>22}  {proven}",
            r.name,
            num(r.nominal_rms_cg_g),
            worst,
            margin
        );
    }
    println!("  (* stopped at a time limit: the interval reached so far; margin ≥ x: proven to x, no unstable point found up to 2x the box)");
}

/// The bar chart of each design's nominal c.g. rms and its certified worst
/// case, both ends (no bar where the box is not proven stable).
fn write_figure(
    args: &ReportArgs,
    opts: &RobustOptions,
    rows: &[DesignRow],
) -> Result<std::path::PathBuf, CliError> {
    std::fs::create_dir_all(&args.out)
        .map_err(|e| CliError::bad_input(anyhow::anyhow!("--out {}: {e}", args.out.display())))?;
    let path = args.out.join("robust_comparison.png");
    let mut bars = Vec::new();
    for r in rows {
        bars.push(Bar::new(
            &format!("{}: nominal", r.name),
            r.nominal_rms_cg_g,
        ));
        let w = r.worst_rms_cg_g.as_ref();
        let lower = w.map_or(f64::NAN, |w| w.lower);
        let upper = w.and_then(|w| w.upper).unwrap_or(f64::NAN);
        bars.push(Bar::new(
            &format!("{}: worst case, real point", r.name),
            lower,
        ));
        bars.push(Bar::new(
            &format!("{}: worst case, proven bound", r.name),
            upper,
        ));
    }
    let title = format!(
        "c.g. rms over ±{} % of the {} stability derivatives",
        100.0 * opts.spread,
        opts.parameters.len()
    );
    bar_chart(
        &path,
        &title,
        "c.g. rms acceleration (g)",
        "rms_cg_g",
        &bars,
    )
    .map_err(CliError::other)?;
    Ok(path)
}
