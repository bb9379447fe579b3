//! `ridesweep certify --sweep FILE` (or `--box NAME=LO,HI ...`): a proof that every point of a grid sweep
//! file's box is stable, or a confirmed counterexample, and the certified robust
//! stability margin [lower, upper]. The search is `ridesweep::robust::certify`;
//! this file parses the options, draws the progress bar and renders the answer.
use std::path::PathBuf;
use std::time::Duration;

use clap::{Args, ValueEnum};
use serde_json::Value;

use ridesweep::robust::certify::{certify_plan, CertifyOptions, PlanCertificate};
use ridesweep::robust::certify_figures::{margin_bars, partition_figure};
use ridesweep::robust::certify_gpu::open_vertex_backend;
use ridesweep::robust::frequency_hz;
use ridesweep::robust::report::ride_json;
use ridesweep::robust::ride_certify::{RideOptions, RideTarget};
use ridesweep::robust::ride_plan::{certify_ride_batched, ride_targets, RideReport};
use ridesweep::sweep::backends::{open_backend, BackendChoice, PrecisionChoice};
use ridesweep::sweep::plan::Plan;
use ridesweep::vehicle::statespace::Suspension;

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
    /// With --box: the suspension (default active).
    #[arg(long, short, value_name = "NAME")]
    pub suspension: Option<ridesweep::vehicle::statespace::Suspension>,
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
    /// Also bound the worst-case ride over the box (scale 1) once it is proven
    /// stable: each output's rms and the `[lqr]` cost, as certified intervals.
    #[arg(long)]
    pub ride: bool,
    /// With --ride: only these outputs (repeat; default every output).
    #[arg(long = "output", value_name = "NAME", requires = "ride")]
    pub outputs: Vec<String>,
    /// With --ride: relative gap (upper − lower)/upper at which an interval is good enough.
    #[arg(long, default_value_t = 1e-2, requires = "ride")]
    pub gap: f64,
    /// With --ride: stop each interval after this many seconds with the interval reached.
    #[arg(long, value_name = "SECONDS", requires = "ride")]
    pub ride_time_limit: Option<f64>,
    /// With --ride: most sub-boxes (SDPs) per interval.
    #[arg(long, default_value_t = 20_000, requires = "ride")]
    pub ride_max_boxes: u64,
    /// Print one JSON object instead of a summary.
    #[arg(long)]
    pub json: bool,
}

/// Seconds → a limit; a bad value is named with its option.
fn seconds(option: &str, t: Option<f64>) -> Result<Option<Duration>, CliError> {
    match t {
        None => Ok(None),
        Some(t) if t.is_finite() && t > 0.0 => Ok(Some(Duration::from_secs_f64(t))),
        Some(t) => Err(CliError::bad_input(anyhow::anyhow!(
            "{option} {t}: write a positive number of seconds, e.g. 60"
        ))),
    }
}

/// `--backend` as the sweeper's choice (the vertex kernel and the ride's batch).
pub fn backend_choice(choice: CertifyBackend) -> BackendChoice {
    match choice {
        CertifyBackend::Auto => BackendChoice::Auto,
        CertifyBackend::Gpu => BackendChoice::Gpu,
        CertifyBackend::Cpu => BackendChoice::Cpu,
    }
}

/// The plan of a command-line box: a grid sweep file written from the
/// `--box` entries (two steps per axis), parsed and validated as any sweep file.
fn box_plan(args: &CertifyArgs) -> Result<Plan, CliError> {
    let quote = |s: &str| toml::Value::String(s.to_string()).to_string();
    let mut text = format!(
        "title = \"command-line box\"\nsuspension = {}\n",
        quote(args.suspension.unwrap_or(Suspension::Active).name())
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
            if args.suspension.is_some() {
                return Err(super::not_applicable(
                    "--suspension goes with --box; a sweep file names its suspension (or model) itself".to_string(),
                ));
            }
            Plan::from_file(path).map_err(CliError::bad_input)?
        }
        None => box_plan(&args)?,
    };
    let time_limit = seconds("--time-limit", args.time_limit)?;
    let ride_opts = ride_options(&args)?;
    // Named outputs are checked before the (long) stability search.
    let targets = if args.ride {
        Some(ride_targets(&plan, &args.outputs).map_err(CliError::from)?)
    } else {
        None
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
    let mut notes = Vec::new();
    let mut backend =
        open_vertex_backend(backend_choice(args.backend), &mut notes).map_err(CliError::from)?;
    for n in &notes {
        eprintln!("certify: {n}");
    }
    let bar = super::progress::bar(
        indicatif::ProgressStyle::with_template("{spinner} {elapsed} {msg}").expect("template"),
        args.json,
    );
    let mut progress = |p: &ridesweep::robust::certify::CertifyProgress| {
        if p.compiling_kernels {
            bar.enable_steady_tick(Duration::from_millis(100));
        }
        bar.set_message(match p.compiling_kernels {
            true => "compiling kernels".to_string(),
            false => format!(
                "margin in [{}, {}]  {} sub-boxes tested, {} proven, {} queued",
                num(p.lower),
                p.upper.map_or("-".into(), num),
                p.tested,
                p.proven,
                p.queued
            ),
        });
        bar.tick();
    };
    let pc = certify_plan(&plan, &opts, backend.as_mut(), &mut progress).map_err(CliError::from)?;
    let ride = match &targets {
        Some(targets) => ride_of(&plan, &pc, targets, &ride_opts, args.backend, &bar)?,
        None => None,
    };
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
    print_answer(&args, &plan, &pc, &opts, ride.as_ref());
    Ok(())
}

/// The JSON object or the summary, with the ride when asked for.
fn print_answer(
    args: &CertifyArgs,
    plan: &Plan,
    pc: &PlanCertificate,
    opts: &CertifyOptions,
    ride: Option<&RideReport>,
) {
    if args.json {
        let mut v = ridesweep::robust::report::certificate_json(plan, pc, opts);
        if args.ride {
            v["ride"] = ride.map_or(Value::Null, |r| ride_json(pc, r));
        }
        print_json(&v);
    } else {
        print_summary(plan, pc, opts);
        if args.ride {
            print_ride(pc, ride);
        }
    }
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

/// The --ride options, checked.
fn ride_options(args: &CertifyArgs) -> Result<RideOptions, CliError> {
    if args.ride && !(args.gap > 0.0 && args.gap < 1.0) {
        return Err(CliError::bad_input(anyhow::anyhow!(
            "--gap {}: write a relative gap in (0, 1), e.g. 1e-2",
            args.gap
        )));
    }
    Ok(RideOptions {
        gap: args.gap,
        time_limit: seconds("--ride-time-limit", args.ride_time_limit)?,
        max_boxes: args.ride_max_boxes,
    })
}

/// The worst-case ride of a certified box, the bar naming each target.
fn ride_of(
    plan: &Plan,
    pc: &PlanCertificate,
    (outputs, cost): &(Vec<RideTarget>, Result<RideTarget, String>),
    opts: &RideOptions,
    choice: CertifyBackend,
    bar: &indicatif::ProgressBar,
) -> Result<Option<RideReport>, CliError> {
    let mut progress = |name: &str| {
        bar.set_message(format!("worst-case ride: {name}"));
        bar.tick();
    };
    // The sweep's backend batches the lower bounds' candidates; under auto
    // its notes repeat the vertex backend's, already printed.
    let mut batch = open_backend(
        backend_choice(choice),
        PrecisionChoice::Auto,
        None,
        &mut Vec::new(),
    )?;
    certify_ride_batched(
        plan,
        pc,
        outputs,
        cost,
        opts,
        Some(&mut batch),
        &mut progress,
    )
    .map_err(CliError::from)
}

/// The worst-case ride table, or why there is none.
fn print_ride(pc: &PlanCertificate, ride: Option<&RideReport>) {
    let Some(r) = ride else {
        println!(
            "worst-case ride: not bounded, as the box is not proven stable; the certified margin [{}, {}] says how far it must shrink (scale the box by less than the lower end)",
            num(pc.certificate.lower),
            pc.certificate.upper.map_or("-".into(), num)
        );
        return;
    };
    println!(
        "certified worst-case ride over the box (target gap {:.0e}):",
        r.gap
    );
    println!(
        "  {:<22} {:>12} {:>12} {:>12} {:>8}  unit",
        "output", "nominal", "lower", "upper", "gap"
    );
    for o in r.outputs.iter().chain(r.cost.iter()) {
        let gap = o
            .upper
            .map_or("-".into(), |u| format!("{:.2}%", 100.0 * (u - o.lower) / u));
        println!(
            "  {:<22} {:>12} {:>12} {:>12} {:>8}  {}{}",
            o.name,
            num(o.nominal),
            num(o.lower),
            o.upper.map_or("none".into(), num),
            gap,
            o.unit,
            o.stopped
                .as_ref()
                .map_or(String::new(), |s| format!("  (stopped: {s})"))
        );
    }
    for o in r.outputs.iter().chain(r.cost.iter()) {
        let at: Vec<String> = pc
            .axes
            .iter()
            .map(|a| format!("{}={}", a.name, num(o.at[a.param])))
            .collect();
        println!("  lower of {} at {}", o.name, at.join(", "));
    }
    if let Some(why) = &r.cost_absent {
        println!("  no cost interval: {why}");
    }
    if let Some(b) = &r.batch {
        println!(
            "  lower bounds seeded by {} batched points on {} ({}) in {:.2} s, each recomputed on the CPU",
            b.points, b.backend, b.adapter, b.elapsed_s
        );
    }
    if let Some(why) = &r.batch_absent {
        println!("  no batched search for the lower bounds: {why}");
    }
}
