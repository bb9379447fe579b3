//! `ridesweep sweep FILE`: run a sweep file on the GPU (or the CPU), stream the
//! records, draw the maps and write `summary.json`.
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use clap::{Args, ValueEnum};

use ridesweep::sweep::gpu::{AdapterSelection, GpuContext, GpuError, Precision};
use ridesweep::sweep::metrics::RecordLayout;
use ridesweep::sweep::output::{write_atomic, PointFiles};
use ridesweep::sweep::plan::Plan;
use ridesweep::sweep::run::{column_names, execute, metric_spec, Backend};
use ridesweep::sweep::{maps, summary};

use super::{print_json, CliError, CliResult, EXIT_DEVICE};

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum BackendChoice {
    /// The GPU if an adapter exists, else the CPU (with a message).
    Auto,
    /// wgpu compute shaders; an error if no adapter exists.
    Gpu,
    /// nalgebra reference path in f64, parallel over cores.
    Cpu,
}

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum PrecisionChoice {
    /// f64 where the adapter has SHADER_F64, else f32.
    Auto,
    F32,
    F64,
}

#[derive(Args, Debug)]
pub struct SweepArgs {
    /// Sweep file (TOML), e.g. sweeps/active-critical-gains.toml.
    pub file: PathBuf,
    /// Output directory (default: out/<sweep file stem>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Directory for the maps (default: the output directory).
    #[arg(long)]
    pub figures: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: BackendChoice,
    #[arg(long, value_enum, default_value = "auto")]
    pub precision: PrecisionChoice,
    /// GPU adapter index (see `ridesweep bench`); default: the first suitable one.
    #[arg(long)]
    pub adapter: Option<usize>,
    /// Recompute N random points on the CPU and report the worst differences.
    #[arg(long, default_value_t = 0)]
    pub verify: usize,
    /// Do not draw maps.
    #[arg(long)]
    pub no_maps: bool,
    /// Print summary.json on stdout instead of a human summary.
    #[arg(long)]
    pub json: bool,
}

/// Open the backend the user asked for.
pub fn open_backend(
    choice: BackendChoice,
    precision: PrecisionChoice,
    adapter: Option<usize>,
) -> Result<Backend, CliError> {
    if choice == BackendChoice::Cpu {
        return Ok(Backend::Cpu);
    }
    let selection = match adapter {
        Some(i) => AdapterSelection::Index(i),
        None => AdapterSelection::Default,
    };
    match GpuContext::new(selection) {
        Ok(ctx) => {
            let precision =
                match precision {
                    PrecisionChoice::F32 => Precision::F32,
                    PrecisionChoice::F64 if !ctx.supports_f64() => return Err(CliError {
                        error: anyhow::anyhow!(
                            "adapter `{}` has no SHADER_F64: use --precision f32 or --backend cpu",
                            ctx.adapter_name()
                        ),
                        code: EXIT_DEVICE,
                    }),
                    PrecisionChoice::F64 => Precision::F64,
                    PrecisionChoice::Auto if ctx.supports_f64() => Precision::F64,
                    PrecisionChoice::Auto => Precision::F32,
                };
            Ok(Backend::Gpu {
                ctx: Box::new(ctx),
                precision,
            })
        }
        Err(e @ GpuError::NoAdapter { .. }) if choice == BackendChoice::Auto => {
            eprintln!("note: {e}; falling back to the CPU backend (nalgebra, f64)");
            Ok(Backend::Cpu)
        }
        Err(e) => Err(CliError {
            error: e.into(),
            code: EXIT_DEVICE,
        }),
    }
}

pub fn run(args: SweepArgs) -> CliResult {
    let plan = Plan::from_file(&args.file).map_err(CliError::bad_input)?;
    let sys = plan.family.parametric().map_err(CliError::bad_input)?;
    let spec = metric_spec(&plan);
    let mut backend = open_backend(args.backend, args.precision, args.adapter)?;
    let stem = args
        .file
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("sweep")
        .to_string();
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join(&stem));
    let layout = RecordLayout::new(sys.n_states, sys.n_outputs, &spec);
    let (param_names, metric_names) = column_names(&plan, &layout);
    let header: Vec<String> = param_names.iter().chain(&metric_names).cloned().collect();
    let io = |e: std::io::Error| {
        CliError::other(anyhow::anyhow!("cannot write in {}: {e}", out.display()))
    };
    let mut files = PointFiles::create(
        &out,
        &header,
        param_names.len(),
        plan.formats.csv,
        plan.formats.npy,
    )
    .map_err(io)?;

    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // A second handler cannot be installed (tests call run twice): ignore that.
        let _ = ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst));
    }
    let bar = indicatif::ProgressBar::new(plan.count());
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} points  {per_sec}  eta {eta}",
        )
        .expect("valid template"),
    );
    if !args.json {
        eprintln!(
            "{}: {} points, {} suspension, backend {} ({}, {})",
            plan.title,
            plan.count(),
            plan.family.suspension,
            backend.name(),
            backend.adapter(),
            backend.precision()
        );
    }
    let stats = execute(
        &plan,
        &sys,
        &spec,
        &mut backend,
        &mut files,
        args.verify,
        stop.clone(),
        &bar,
    )
    .map_err(|e| CliError {
        error: e.into(),
        code: EXIT_DEVICE,
    })?;
    bar.finish_and_clear();
    let mut written: Vec<String> = files
        .finish()
        .map_err(io)?
        .iter()
        .map(|p| p.display().to_string())
        .collect();

    let boundaries = if stats.interrupted {
        Vec::new()
    } else {
        summary::axis_boundaries(&plan, &sys).map_err(CliError::other)?
    };
    let eps = if backend.precision() == "f32" {
        f32::EPSILON as f64
    } else {
        f64::EPSILON
    };
    let verification = if args.verify > 0 {
        Some(
            summary::verify(&sys, &spec, &metric_names, &stats.verify, eps)
                .map_err(CliError::other)?,
        )
    } else {
        None
    };
    if !args.no_maps && !stats.interrupted {
        let dir = args.figures.clone().unwrap_or_else(|| out.clone());
        std::fs::create_dir_all(&dir).map_err(io)?;
        let prefix = if args.figures.is_some() {
            format!("{stem}_")
        } else {
            String::new()
        };
        for p in maps::draw(&plan, &stats, &dir, &prefix).map_err(CliError::other)? {
            written.push(p.display().to_string());
        }
    }
    let s = summary::summary_json(
        &plan,
        &stats,
        backend.name(),
        &backend.adapter(),
        backend.precision(),
        &boundaries,
        verification.as_ref(),
        &written,
    );
    let summary_path = out.join("summary.json");
    write_atomic(
        &summary_path,
        serde_json::to_string_pretty(&s)
            .expect("serialises")
            .as_bytes(),
    )
    .map_err(io)?;
    if args.json {
        print_json(&s);
        return Ok(());
    }
    println!(
        "{} of {} points in {:.2} s ({:.3e} points/s) on {} [{}, {}]{}",
        stats.evaluated,
        plan.count(),
        stats.elapsed_s,
        s["points_per_s"].as_f64().unwrap_or(0.0),
        backend.name(),
        backend.adapter(),
        backend.precision(),
        if stats.interrupted {
            " — interrupted, files hold the completed chunks"
        } else {
            ""
        }
    );
    println!(
        "stable fraction {:.6}; unconverged eigenvalue iterations {}",
        s["stable_fraction"].as_f64().unwrap_or(0.0),
        stats.unconverged
    );
    if let Some(p) = s.get("probability_unstable") {
        println!(
            "P(unstable) = {:.3e}, 95 % Wilson interval [{:.3e}, {:.3e}] ({} of {} samples)",
            p["estimate"].as_f64().unwrap_or(0.0),
            p["wilson_95"][0].as_f64().unwrap_or(0.0),
            p["wilson_95"][1].as_f64().unwrap_or(0.0),
            p["unstable"],
            p["samples"]
        );
    }
    if let Some((i, p, a)) = &stats.worst {
        let params: Vec<String> = plan
            .family
            .names
            .iter()
            .zip(p)
            .map(|(k, v)| format!("{k} = {v:.6}"))
            .collect();
        println!(
            "worst point #{i}: max Re λ = {a:.5} 1/tau_D at {}",
            params.join(", ")
        );
    }
    for b in &boundaries {
        let f = |v: Option<f64>, r: Option<f64>| match (v, r) {
            (Some(v), Some(r)) => format!("{v:.6} ({r:.4} × nominal)"),
            (Some(v), None) => format!("{v:.6}"),
            _ => "none in range".into(),
        };
        println!(
            "boundary along {} from nominal {:.6}: below {}, above {}",
            b.axis,
            b.nominal,
            f(b.below, b.below_ratio),
            f(b.above, b.above_ratio)
        );
    }
    if let Some(v) = &verification {
        println!(
            "verify: {} points recomputed on the CPU; {} stability classifications differ ({} within {:.1e} of the boundary)",
            v.points, v.classification_differences, v.within_tolerance, v.boundary_tolerance
        );
        for (m, abs, rel, idx) in &v.worst {
            println!("  {m:<28} worst |diff| {abs:.3e} (relative {rel:.3e}) at point {idx}");
        }
    }
    println!(
        "wrote {} and {}",
        written.join(", "),
        summary_path.display()
    );
    Ok(())
}
