//! `ridesweep design robust --sweep FILE`: a state feedback for the sweep
//! file's box of plant uncertainty, with its certified worst-case cost, rms
//! and stability margin beside the baseline's (`ridesweep::robust::robust_design`);
//! this file parses the options, draws the progress spinner, prints the table
//! or the JSON and writes `--out`.
use std::path::Path;
use std::time::Duration;

use serde_json::{json, Value};

use ridesweep::family::Source;
use ridesweep::lti::expr::Expr;
use ridesweep::lti::model::{ControlLaw, ExprMatrix};
use ridesweep::robust::design_pareto::{design_pareto, pareto_figure, ParetoPoint};
use ridesweep::robust::design_tuned::TuneOptions;
use ridesweep::robust::report::{assessment_json, design_json};
use ridesweep::robust::ride_certify::{RideInterval, RideOptions};
use ridesweep::robust::robust_design::{
    design_robust_batched, Assessment, DesignOptions, DesignReport, Method,
};
use ridesweep::sweep::backends::{open_backend, PrecisionChoice};
use ridesweep::sweep::plan::Plan;
use ridesweep::vehicle::file::BUILTIN_TRACV_1977;

use super::{num, print_json, CliError, CliResult};

/// What `design robust` was asked for (from `DesignArgs`).
pub struct RobustRequest<'a> {
    pub sweep: &'a Path,
    pub method: Method,
    pub gap: f64,
    pub ride_time_limit: Option<f64>,
    pub ride_max_boxes: u64,
    pub tune_time_limit: f64,
    pub backend: super::certify::CertifyBackend,
    /// `--pareto`: the box's scales (empty: the box as written).
    pub pareto: &'a [f64],
    /// Where `--pareto` writes its CSV and PNG.
    pub figures: &'a Path,
    pub out: Option<&'a Path>,
    pub json: bool,
}

pub fn run(req: &RobustRequest) -> CliResult {
    let plan = Plan::from_file(req.sweep).map_err(CliError::bad_input)?;
    if !(req.gap > 0.0 && req.gap < 1.0) {
        return Err(CliError::bad_input(anyhow::anyhow!(
            "--gap {}: write a relative gap in (0, 1), e.g. 1e-2",
            req.gap
        )));
    }
    let time_limit = match req.ride_time_limit {
        None => None,
        Some(t) if t.is_finite() && t > 0.0 => Some(Duration::from_secs_f64(t)),
        Some(t) => {
            return Err(CliError::bad_input(anyhow::anyhow!(
                "--ride-time-limit {t}: write a positive number of seconds, e.g. 60"
            )))
        }
    };
    if !req.pareto.is_empty() && req.out.is_some() {
        return Err(CliError::bad_input(anyhow::anyhow!(
            "--out writes one design, --pareto designs one per scale: drop one of them"
        )));
    }
    if !(req.tune_time_limit.is_finite() && req.tune_time_limit > 0.0) {
        return Err(CliError::bad_input(anyhow::anyhow!(
            "--tune-time-limit {}: write a positive number of seconds, e.g. 300",
            req.tune_time_limit
        )));
    }
    let opts = DesignOptions {
        method: req.method,
        ride: RideOptions {
            gap: req.gap,
            time_limit,
            max_boxes: req.ride_max_boxes,
        },
        width: 1e-3,
        tune: TuneOptions {
            time_limit: Duration::from_secs_f64(req.tune_time_limit),
            ..TuneOptions::default()
        },
    };
    // The tuning's batched evaluation of the box (GPU where there is one).
    let mut notes = Vec::new();
    let mut batch = match req.method {
        Method::Tuned => Some(open_backend(
            super::certify::backend_choice(req.backend),
            PrecisionChoice::Auto,
            None,
            &mut notes,
        )?),
        Method::Lmi => None,
    };
    let bar = super::progress::bar(
        indicatif::ProgressStyle::with_template("{spinner} {elapsed} {msg}").expect("template"),
        req.json,
    );
    let mut progress = |what: &str| {
        bar.set_message(what.to_string());
        bar.tick();
    };
    for n in &notes {
        super::progress::note(&bar, &format!("design robust: {n}"));
    }
    if !req.pareto.is_empty() {
        let points = design_pareto(&plan, &opts, req.pareto, batch.as_mut(), &mut progress);
        bar.finish_and_clear();
        return write_pareto(req, &plan, &points?);
    }
    let report = design_robust_batched(&plan, &opts, batch.as_mut(), &mut progress);
    bar.finish_and_clear();
    let report = report?;
    if let Some(path) = req.out {
        write_design(&plan, req.sweep, &report, path)?;
    }
    if req.json {
        print_json(&design_json(&report));
    } else {
        print_report(&plan, &report, req.out);
    }
    Ok(())
}

/// The cost's columns: its interval, or without a certified box the
/// check's nominal cost (or "unstable") and no worst case.
fn cost_cells(a: &Assessment) -> String {
    a.cost.as_ref().map_or_else(
        || {
            format!(
                "{:>11} {:>11} {:>11}",
                a.check.nominal_cost.map_or("unstable".into(), num),
                "-",
                "-"
            )
        },
        |c| interval_text(Some(c)),
    )
}

/// The interval's columns: nominal, worst-case lower and upper.
fn interval_text(r: Option<&RideInterval>) -> String {
    match r {
        None => format!("{:>11} {:>11} {:>11}", "-", "-", "-"),
        Some(r) => format!(
            "{:>11} {:>11} {:>11}",
            num(r.nominal),
            num(r.lower),
            r.upper.map_or("none".into(), num),
        ),
    }
}

/// " (stopped: why)" when an interval ended at a limit.
fn stopped_text(r: Option<&RideInterval>) -> String {
    r.and_then(|r| r.stopped.as_ref())
        .map_or(String::new(), |s| format!("  (stopped: {s})"))
}

fn print_report(plan: &Plan, r: &DesignReport, out: Option<&Path>) {
    println!(
        "{}: robust state feedback ({:?}) of {} over the box of {} ({} vertices)",
        plan.title,
        r.method,
        plan.family.label(),
        plan.source,
        r.vertices
    );
    for a in &r.axes {
        println!(
            "  {:<28} {} in [{}, {}]",
            a.name,
            num(a.nominal),
            num(a.nominal - a.below),
            num(a.nominal + a.above)
        );
    }
    for (title, a) in [("robust", &r.robust), ("baseline", &r.baseline)] {
        println!("{title} gains u = K x:");
        println!(
            "  {:>10}{}",
            "",
            r.plant
                .state_names
                .iter()
                .map(|s| format!(" {s:>12}"))
                .collect::<String>()
        );
        for (name, row) in r.plant.input_names.iter().zip(a.gain.row_iter()) {
            let cells: String = row.iter().map(|v| format!(" {v:>12.5e}")).collect();
            println!("  {name:>10}{cells}");
        }
    }
    println!("certified over the box (worst case: lower = a real point, upper = a proof):");
    println!(
        "  {:<22} {:<9} {:>11} {:>11} {:>11}  unit",
        "", "design", "nominal", "lower", "upper"
    );
    for (title, a) in [("robust", &r.robust), ("baseline", &r.baseline)] {
        println!(
            "  {:<22} {title:<9} {}  {}{}",
            "cost",
            cost_cells(a),
            r.plant.cost.unit,
            stopped_text(a.cost.as_ref())
        );
    }
    for (i, o) in r.robust.rms.iter().enumerate() {
        for (title, a) in [("robust", &r.robust), ("baseline", &r.baseline)] {
            println!(
                "  {:<22} {title:<9} {}  {} rms{}",
                format!("rms {}", o.name),
                interval_text(a.rms.get(i)),
                o.unit,
                stopped_text(a.rms.get(i))
            );
        }
    }
    for (title, a) in [("robust", &r.robust), ("baseline", &r.baseline)] {
        println!(
            "  stability margin {:<9} [{}, {}] x the box about the nominal; stable for all: {}",
            title,
            a.margin_lower.map_or("-".into(), num),
            a.margin_upper.map_or(
                if a.margin_lower.is_some() {
                    "> 2".into()
                } else {
                    "-".into()
                },
                num
            ),
            match a.stable_for_all {
                Some(true) => "proven",
                Some(false) => "no",
                None => "undecided",
            }
        );
    }
    if let Some(t) = &r.tuning {
        println!(
            "tuning: {} iterations, {} point evaluations, worst case over {} points of the box {}",
            t.iterations,
            t.evaluations,
            t.points,
            num(t.worst_case_sampled)
        );
        for s in &t.starts {
            println!(
                "  start {:<30} worst case {} -> {}  ({} iterations; {})",
                s.name,
                s.initial.map_or("unstable".into(), num),
                s.tuned.map_or("-".into(), num),
                s.iterations,
                s.stop
            );
        }
    }
    if let Some(b) = r.lmi_bound {
        println!(
            "LMI bound on the {} worst-case cost: {} ({})",
            match r.method {
                Method::Lmi => "robust design's",
                Method::Tuned => "LMI start's",
            },
            num(b),
            r.plant.cost.unit
        );
    }
    for (title, a) in [("robust", &r.robust), ("baseline", &r.baseline)] {
        println!(
            "check of the {title} design by direct assembly and Lyapunov at the nominal and {} corners: {}",
            a.check.points - 1,
            match (a.check.stable, a.check.max_corner_cost) {
                (true, Some(c)) => format!("all stable, largest corner cost {}", num(c)),
                _ => "UNSTABLE at one of them".into(),
            }
        );
    }
    if let Some(p) = out {
        println!("design written to {}", p.display());
    }
    println!(
        "elapsed {:.2} s ({:.2} s finding the gain, the rest certifying both designs)",
        r.elapsed_s, r.design_s
    );
}

/// `--out`: a model file with the gain as its `[feedback]` law, or a vehicle
/// file with `active.gains` (the sweep's vehicle, or the built-in one).
fn write_design(plan: &Plan, sweep: &Path, r: &DesignReport, path: &Path) -> CliResult {
    let k = &r.robust.gain;
    let text = match &plan.family.source {
        Source::Model(mf) => {
            let mut model = mf.model.clone();
            model.law = ControlLaw::Feedback(ExprMatrix {
                rows: k.nrows(),
                cols: k.ncols(),
                entries: k.transpose().iter().map(|&x| Expr::Num(x)).collect(),
            });
            ridesweep::lti::write::model_toml(&model)
        }
        Source::Tracv(_) => vehicle_with_gains(sweep, k)?,
    };
    std::fs::write(path, text)
        .map_err(|e| CliError::bad_input(anyhow::anyhow!("--out {}: {e}", path.display())))
}

/// The sweep's vehicle file (or the built-in TRACV) with `[active] gains`.
fn vehicle_with_gains(sweep: &Path, k: &nalgebra::DMatrix<f64>) -> Result<String, CliError> {
    let bad = |e: String| CliError::bad_input(anyhow::anyhow!("{e}"));
    let sweep_text = std::fs::read_to_string(sweep).map_err(|e| bad(e.to_string()))?;
    let sweep_toml: toml::Table = toml::from_str(&sweep_text).map_err(|e| bad(e.to_string()))?;
    let vehicle_text = match sweep_toml.get("vehicle").and_then(|v| v.as_str()) {
        Some(v) => {
            let p = sweep.parent().unwrap_or(Path::new(".")).join(v);
            std::fs::read_to_string(&p).map_err(|e| bad(format!("{}: {e}", p.display())))?
        }
        None => BUILTIN_TRACV_1977.to_string(),
    };
    let mut t: toml::Table = toml::from_str(&vehicle_text).map_err(|e| bad(e.to_string()))?;
    let rows: Vec<toml::Value> = k
        .row_iter()
        .map(|r| toml::Value::Array(r.iter().map(|&x| toml::Value::Float(x)).collect()))
        .collect();
    let active = t
        .entry("active")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    if let Some(a) = active.as_table_mut() {
        a.insert("gains".into(), toml::Value::Array(rows));
    }
    Ok(format!(
        "# The built-in or sweep's vehicle with the gains of `ridesweep design robust`.\n{}",
        toml::to_string(&t).map_err(|e| bad(e.to_string()))?
    ))
}

/// `--pareto`: the CSV and PNG in `--figures`, then the JSON or the table.
fn write_pareto(req: &RobustRequest, plan: &Plan, points: &[ParetoPoint]) -> CliResult {
    let unit = ridesweep::robust::design_plant::DesignPlant::new(&plan.family, &plan.source)?
        .cost
        .unit;
    std::fs::create_dir_all(req.figures).map_err(|e| {
        CliError::bad_input(anyhow::anyhow!("--figures {}: {e}", req.figures.display()))
    })?;
    let stem = req
        .sweep
        .file_stem()
        .map_or("box".into(), |s| s.to_string_lossy().to_string());
    let png = req.figures.join(format!("{stem}_design_pareto.png"));
    pareto_figure(&png, &plan.title, &unit, points)?;
    if req.json {
        let v: Vec<Value> = points
            .iter()
            .map(|p| {
                let robust = match &p.robust {
                    Ok(r) => {
                        let mut v = assessment_json(&r.robust);
                        v["lmi_bound"] = json!(r.lmi_bound);
                        v["elapsed_s"] = json!(r.elapsed_s);
                        v
                    }
                    Err(why) => json!({"error": why}),
                };
                json!({"scale": p.scale, "robust": robust, "baseline": assessment_json(&p.baseline)})
            })
            .collect();
        print_json(&json!({
            "method": req.method,
            "unit": unit,
            "pareto": v,
            "csv": png.with_extension("csv").display().to_string(),
            "png": png.display().to_string(),
        }));
        return Ok(());
    }
    println!(
        "{}: robust design ({:?}) and baseline over the box scaled about the nominal ({unit}):",
        plan.title, req.method
    );
    println!(
        "  {:>6}  {:<9} {:>11} {:>11} {:>11}  stable for all",
        "scale", "design", "nominal", "lower", "upper"
    );
    for p in points {
        let rows: [(&str, Option<&Assessment>); 2] = [
            ("robust", p.robust.as_ref().ok().map(|r| &r.robust)),
            ("baseline", Some(&p.baseline)),
        ];
        for (name, a) in rows {
            let cells = match a {
                Some(a) => format!(
                    "{}  {}",
                    cost_cells(a),
                    match a.stable_for_all {
                        Some(true) => "proven",
                        Some(false) => "no",
                        None => "undecided",
                    }
                ),
                None => format!(
                    "none: {}",
                    p.robust.as_ref().err().map_or("", |s| s.as_str())
                ),
            };
            println!("  {:>6}  {name:<9} {cells}", p.scale);
        }
    }
    println!(
        "written: {} and {}",
        png.display(),
        png.with_extension("csv").display()
    );
    Ok(())
}
