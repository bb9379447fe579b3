//! `ridesweep certify --sweep FILE` (or `--box NAME=LO,HI ...`): a proof that every point of a grid sweep
//! file's box is stable, or a confirmed counterexample, and the certified robust
//! stability margin [lower, upper]. The search is `ridesweep::robust::certify`;
//! this file parses the options, draws the progress bar and renders the answer.
use std::path::PathBuf;
use std::time::Duration;

use clap::{Args, ValueEnum};
use serde_json::{json, Value};

use ridesweep::robust::certify::{
    certify_plan, CertifyOptions, CpuVertices, PlanCertificate, VertexBackend,
};
use ridesweep::robust::certify_figures::{margin_bars, partition_figure};
use ridesweep::robust::frequency_hz;
use ridesweep::sweep::plan::Plan;

use super::{num, print_json, CliError, CliResult};

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum CertifyBackend {
    /// The GPU vertex kernel (f64) where an adapter has f64, else the CPU.
    Auto,
    /// The GPU vertex kernel in f64; an error without an f64 adapter.
    Gpu,
    /// The CPU twin (rayon), everywhere.
    Cpu,
}

#[derive(Args, Debug)]
#[command(group(clap::ArgGroup::new("the_box").required(true).args(["sweep", "box_axes"])))]
pub struct CertifyArgs {
    /// Grid sweep file (TOML, sweeps/*.toml format); its axes' ranges are the box.
    #[arg(long, value_name = "FILE")]
    pub sweep: Option<PathBuf>,
    /// The box on the command line instead: one axis per `--box NAME=LO,HI`
    /// (scale factors on the nominal, as a sweep file's `scale`), e.g.
    /// `--box derivatives.CM_theta=0.9,1.1`.
    #[arg(long = "box", id = "box_axes", value_name = "NAME=LO,HI")]
    pub box_axes: Vec<String>,
    /// With --box: the suspension.
    #[arg(long, short, value_name = "NAME", default_value = "active")]
    pub suspension: ridesweep::vehicle::statespace::Suspension,
    /// With --box: a vehicle file instead of the built-in TRACV.
    #[arg(long, value_name = "FILE")]
    pub vehicle: Option<PathBuf>,
    /// Relative width (upper − lower)/upper at which the margin interval is good enough.
    #[arg(long, default_value_t = 1e-3)]
    pub width: f64,
    /// Scale of the searched region: margins up to this factor on the box are bracketed.
    #[arg(long, default_value_t = 2.0)]
    pub max_scale: f64,
    /// Stop after this many seconds with the interval reached so far.
    #[arg(long, value_name = "SECONDS")]
    pub time_limit: Option<f64>,
    /// Stop after this many sub-boxes tested.
    #[arg(long, default_value_t = 100_000_000)]
    pub max_boxes: u64,
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: CertifyBackend,
    /// Write the figures here: the margin bar chart, and the partition for a 2-D box.
    #[arg(long, value_name = "DIR")]
    pub figures: Option<PathBuf>,
    /// Print one JSON object instead of a summary.
    #[arg(long)]
    pub json: bool,
}

fn open_vertex_backend(choice: CertifyBackend) -> Result<Box<dyn VertexBackend>, CliError> {
    match choice {
        CertifyBackend::Cpu => Ok(Box::new(CpuVertices)),
        CertifyBackend::Gpu | CertifyBackend::Auto => {
            match ridesweep::robust::certify_gpu::GpuVertices::open() {
                Ok(g) if choice == CertifyBackend::Auto && g.is_software() => {
                    eprintln!(
                        "certify: {}",
                        ridesweep::sweep::backends::software_adapter_note(&g.adapter_name())
                    );
                    Ok(Box::new(CpuVertices))
                }
                Ok(g) => Ok(Box::new(g)),
                Err(e) if choice == CertifyBackend::Auto => {
                    eprintln!("certify: no f64 GPU adapter ({e}); using the CPU twin");
                    Ok(Box::new(CpuVertices))
                }
                Err(e) => Err(CliError::from(ridesweep::sweep::run::RunError::Gpu(e))),
            }
        }
    }
}

/// The plan of a command-line box: a grid sweep file written from the
/// `--box` entries (two steps per axis), parsed and validated as any sweep file.
fn box_plan(args: &CertifyArgs) -> Result<Plan, CliError> {
    let quote = |s: &str| toml::Value::String(s.to_string()).to_string();
    let mut text = format!(
        "title = \"command-line box\"\nsuspension = {}\n",
        quote(args.suspension.name())
    );
    if let Some(v) = &args.vehicle {
        let v = std::path::absolute(v).unwrap_or_else(|_| v.clone());
        text += &format!("vehicle = {}\n", quote(&v.display().to_string()));
    }
    for entry in &args.box_axes {
        let parsed = entry.split_once('=').and_then(|(name, range)| {
            let (lo, hi) = range.split_once(',')?;
            Some((
                name.trim(),
                lo.trim().parse::<f64>().ok()?,
                hi.trim().parse::<f64>().ok()?,
            ))
        });
        let Some((name, lo, hi)) = parsed.filter(|(_, lo, hi)| lo.is_finite() && hi.is_finite())
        else {
            return Err(CliError::bad_input(anyhow::anyhow!(
                "--box {entry}: write NAME=LO,HI with two finite scale factors, e.g. --box derivatives.CM_theta=0.9,1.1"
            )));
        };
        text += &format!(
            "\n[[axis]]\nparam = {}\nscale = [{lo:?}, {hi:?}]\nsteps = 2\n",
            quote(name)
        );
    }
    Plan::from_toml(&text, "--box", None).map_err(CliError::bad_input)
}

pub fn run(args: CertifyArgs) -> CliResult {
    let plan = match &args.sweep {
        Some(path) => {
            if args.vehicle.is_some() {
                return Err(CliError::bad_input(anyhow::anyhow!(
                    "--vehicle goes with --box; a sweep file names its vehicle itself"
                )));
            }
            Plan::from_file(path).map_err(CliError::bad_input)?
        }
        None => box_plan(&args)?,
    };
    let time_limit = match args.time_limit {
        None => None,
        Some(t) if t.is_finite() && t > 0.0 => Some(Duration::from_secs_f64(t)),
        Some(t) => {
            return Err(CliError::bad_input(anyhow::anyhow!(
                "--time-limit {t}: write a positive number of seconds, e.g. 60"
            )))
        }
    };
    let keep = if args.figures.is_some() { 200_000 } else { 0 };
    let opts = CertifyOptions {
        width: args.width,
        max_scale: args.max_scale,
        time_limit,
        max_boxes: args.max_boxes,
        keep_boxes: keep,
        ..CertifyOptions::default()
    };
    let mut backend = open_vertex_backend(args.backend)?;
    let bar = indicatif::ProgressBar::new_spinner();
    bar.set_style(
        indicatif::ProgressStyle::with_template("{spinner} {elapsed} {msg}").expect("template"),
    );
    if args.json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut progress = |p: &ridesweep::robust::certify::CertifyProgress| {
        bar.set_message(format!(
            "margin in [{}, {}]  {} sub-boxes tested, {} proven, {} queued",
            num(p.lower),
            p.upper.map_or("-".into(), num),
            p.tested,
            p.proven,
            p.queued
        ));
        bar.tick();
    };
    let pc = certify_plan(&plan, &opts, backend.as_mut(), &mut progress).map_err(CliError::from)?;
    bar.finish_and_clear();
    if let Some(dir) = &args.figures {
        std::fs::create_dir_all(dir).map_err(|e| {
            CliError::bad_input(anyhow::anyhow!("--figures {}: {e}", dir.display()))
        })?;
        let stem = args
            .sweep
            .as_ref()
            .and_then(|p| p.file_stem())
            .map_or("box".into(), |s| s.to_string_lossy().to_string());
        margin_bars(
            &dir.join(format!("{stem}_certify_margins.png")),
            &plan.title,
            &pc,
        )
        .map_err(CliError::from)?;
        if pc.axes.len() == 2 {
            partition_figure(
                &dir.join(format!("{stem}_certify_partition.png")),
                &plan.title,
                &plan.family,
                &pc,
            )
            .map_err(CliError::from)?;
        }
    }
    if args.json {
        print_json(&certificate_json(&plan, &pc, &opts));
    } else {
        print_summary(&plan, &pc, &opts);
    }
    Ok(())
}

fn params_json(pc: &PlanCertificate, p: &[f64]) -> Value {
    json!(pc
        .axes
        .iter()
        .map(|a| (a.name.clone(), json!(p[a.param])))
        .collect::<serde_json::Map<_, _>>())
}

fn certificate_json(plan: &Plan, pc: &PlanCertificate, opts: &CertifyOptions) -> Value {
    let c = &pc.certificate;
    json!({
        "sweep_file": plan.source,
        "suspension": plan.family.suspension().map(|s| s.name()),
        "model": plan.family.model().map(|m| m.model.name.clone()),
        "stable_for_all": c.stable_for_all,
        "margin": {"lower": c.lower, "upper": c.upper, "width": opts.width, "max_scale": opts.max_scale,
                   "unit": "x the box's half-widths about the nominal"},
        "counterexample": c.counterexample.as_ref().map(|x| json!({
            "params": params_json(pc, &x.params),
            "scale": x.scale,
            "eigenvalue": {"re": x.eigenvalue.re, "im": x.eigenvalue.im},
            "eigenvalue_unit": format!("1/{}", plan.family.time_unit_name()),
            "frequency_hz": frequency_hz(x.eigenvalue, pc.tau_d_s),
        })),
        "boxes": c.boxes,
        "tested": c.tested,
        "boxes_per_s": c.boxes_per_s,
        "elapsed_s": c.elapsed_s,
        "stopped": c.stopped,
        "backend": c.backend,
        "axes": pc.axes,
        "axis_margins": pc.axis_margins,
        "expansion_error": pc.expansion_error,
    })
}

fn print_summary(plan: &Plan, pc: &PlanCertificate, opts: &CertifyOptions) {
    let c = &pc.certificate;
    println!(
        "{}: certified robust stability of {} over the box of {}",
        plan.title,
        plan.family.label(),
        plan.source
    );
    for a in &pc.axes {
        println!(
            "  {:<34} {} in [{}, {}]",
            a.name,
            num(a.nominal),
            num(a.nominal - a.below),
            num(a.nominal + a.above)
        );
    }
    let verdict = match c.stable_for_all {
        Some(true) => "PROVEN: every point of the box is stable".to_string(),
        Some(false) => "NOT STABLE: the box holds a confirmed unstable point".to_string(),
        None => "UNDECIDED at the limit".to_string(),
    };
    println!("{verdict}");
    println!(
        "robust stability margin (x the box about the nominal): [{}, {}]  (target width {:.0e}, region up to {}x)",
        num(c.lower),
        c.upper.map_or(format!("> {}", num(opts.max_scale)), num),
        opts.width,
        num(opts.max_scale)
    );
    if let Some(x) = &c.counterexample {
        println!(
            "counterexample at scale {}: max Re λ = {} 1/{} ({} Hz)",
            num(x.scale),
            num(x.eigenvalue.re),
            plan.family.time_unit_name(),
            num(frequency_hz(x.eigenvalue, pc.tau_d_s))
        );
        for a in &pc.axes {
            println!("  {:<34} {}", a.name, num(x.params[a.param]));
        }
    }
    println!("each parameter alone (x the box):");
    for m in &pc.axis_margins {
        println!(
            "  {:<34} below {}  above {}",
            m.name,
            m.below.map_or("-".into(), num),
            m.above.map_or("-".into(), num)
        );
    }
    println!(
        "sub-boxes: {} proven{}, {} split, {} open, {} pruned; {} tested in {:.2} s ({:.0}/s, {})",
        c.boxes.proven,
        match c.boxes.proven_by_coefficients {
            0 => String::new(),
            k => format!(" ({k} by the coefficient test)"),
        },
        c.boxes.split,
        c.boxes.open,
        c.boxes.pruned,
        c.tested,
        c.elapsed_s,
        c.boxes_per_s,
        c.backend
    );
    if let Some(s) = &c.stopped {
        println!("stopped early: {s}");
    }
}
