//! `ridesweep bench`: points/s of each backend present (CPU nalgebra f64, GPU
//! f32 and f64 where the adapter has it) on the TRACV's 6-state active and 8-state
//! passive closed loops, eigen-only and with the exact ride metrics; with
//! `--certify`, certify's sub-boxes/s on the shipped boxes; with `--design`,
//! `design robust`'s evaluations/s and times (`cli::bench_design`). A benchmark, not a
//! test: it asserts nothing. `--model FILE` measures a model file instead, on
//! a grid over its first two parameters that change the closed loop.
use clap::Args;
use serde_json::json;

use ridesweep::sweep::backends::{open_backend, BackendChoice, PrecisionChoice};
use ridesweep::sweep::plan::Plan;
use ridesweep::sweep::run::Backend;
use ridesweep::sweep::throughput::{forms, measure, model_plan, tracv_plans};

use super::{print_json, CliError, CliResult};

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Points per measurement for eigen-only metrics (ride metrics use a tenth).
    #[arg(long, default_value_t = 1 << 21, value_parser = clap::value_parser!(u64).range(1..))]
    pub points: u64,
    /// Skip the GPU.
    #[arg(long, conflicts_with_all = ["gpu_only", "adapter"])]
    pub cpu_only: bool,
    /// Skip the CPU.
    #[arg(long)]
    pub gpu_only: bool,
    /// GPU adapter index.
    #[arg(long)]
    pub adapter: Option<usize>,
    /// Instead: certify's sub-boxes/s on each backend, on the critical-paths box
    /// to width 1e-3 and the eight-stability-derivative box to width 1e-2.
    #[arg(long, conflicts_with_all = ["points", "adapter"])]
    pub certify: bool,
    /// Instead of the TRACV systems: a model file, on a 2048 × 2048 grid of
    /// ±10 % over its first two parameters that change its closed loop
    /// (ride metrics when it has one noise input).
    #[arg(long, value_name = "FILE", conflicts_with = "certify")]
    pub model: Option<std::path::PathBuf>,
    /// Instead: `design robust` on the TRACV's eight stability derivatives
    /// ±10 %: worst-case cost evaluations/s (CPU and batched), and the time of
    /// `--method lmi` and `--method tuned` end to end (several minutes).
    #[arg(long, conflicts_with_all = ["points", "adapter", "certify", "model"])]
    pub design: bool,
    /// Print {"results": [...]} as JSON.
    #[arg(long)]
    pub json: bool,
}

/// A shipped sweep file built into the binary; one of a model file
/// (`model`: its path relative to the sweep file and its text) is read from
/// a temporary copy of the two, since a plan loads its model from disk.
fn builtin_plan(name: &str, text: &str, model: Option<(&str, &str)>) -> Result<Plan, CliError> {
    let Some((path, model_text)) = model else {
        return Plan::from_toml(text, name, None).map_err(CliError::other);
    };
    let dir = std::env::temp_dir().join(format!("ridesweep-bench-{}", std::process::id()));
    let file = dir.join(path);
    let written = file
        .parent()
        .map_or(Ok(()), std::fs::create_dir_all)
        .and_then(|()| std::fs::write(&file, model_text));
    let plan = written
        .map_err(CliError::other)
        .and_then(|()| Plan::from_toml(text, name, Some(&dir)).map_err(CliError::other));
    let _ = std::fs::remove_dir_all(&dir);
    plan
}

/// The certify benchmark (`--certify`): the shipped boxes, each backend.
fn bench_certify(args: &BenchArgs) -> CliResult {
    use ridesweep::robust::certify::{certify_plan, CertifyOptions, CpuVertices, VertexBackend};
    let boxes = [
        (
            "active-critical-gains",
            include_str!("../../sweeps/active-critical-gains.toml"),
            None,
            1e-3,
        ),
        (
            "certify-stability-derivatives",
            include_str!("../../sweeps/certify-stability-derivatives.toml"),
            None,
            1e-2,
        ),
        (
            "certify-companion-sextic",
            include_str!("../../sweeps/certify-companion-sextic.toml"),
            Some((
                "models/companion-sextic.toml",
                include_str!("../../sweeps/models/companion-sextic.toml"),
            )),
            1e-3,
        ),
    ];
    let mut backends: Vec<Box<dyn VertexBackend>> = Vec::new();
    if !args.gpu_only {
        backends.push(Box::new(CpuVertices));
    }
    if !args.cpu_only {
        match ridesweep::robust::certify_gpu::GpuVertices::open() {
            Ok(g) => backends.push(Box::new(g)),
            Err(e) => eprintln!("note: no f64 GPU vertex backend: {e}"),
        }
    }
    let mut results = Vec::new();
    for backend in &mut backends {
        for (name, text, model, width) in boxes {
            let plan = builtin_plan(name, text, model)?;
            let opts = CertifyOptions {
                width,
                ..CertifyOptions::default()
            };
            let pc = certify_plan(&plan, &opts, backend.as_mut(), &mut |_| {})
                .map_err(CliError::from)?;
            let c = &pc.certificate;
            if !args.json {
                println!(
                    "{:<60} {:<34} width {width:.0e}: [{:.6}, {}] in {:.2} s, {:.0} sub-boxes/s ({} tested, {} proven by the coefficient test)",
                    c.backend,
                    name,
                    c.lower,
                    c.upper.map_or("-".into(), |u| format!("{u:.6}")),
                    c.elapsed_s,
                    c.boxes_per_s,
                    c.tested,
                    c.boxes.proven_by_coefficients
                );
            }
            results.push(json!({"backend": c.backend, "box": name, "width": width,
                "lower": c.lower, "upper": c.upper, "elapsed_s": c.elapsed_s,
                "sub_boxes_per_s": c.boxes_per_s, "tested": c.tested,
                "proven_by_coefficients": c.boxes.proven_by_coefficients}));
        }
    }
    if !args.gpu_only {
        results.push(bench_ride(args.json)?);
    }
    if args.json {
        print_json(&json!({ "results": results }));
    }
    Ok(())
}

/// `certify --ride`'s SDP sub-boxes/s (Clarabel, CPU): the quarter car's
/// (ks, cs, ms) box of tests/ride_certify.rs, body acceleration to a 1e-2 gap.
fn bench_ride(json_only: bool) -> Result<serde_json::Value, CliError> {
    use ridesweep::robust::certify::{certify_plan, CertifyOptions, CpuVertices};
    use ridesweep::robust::ride_certify::RideOptions;
    use ridesweep::robust::ride_plan::{certify_ride, ride_targets};
    // The box names its model by a relative path: both files go to a
    // scratch folder of this process.
    let dir = std::env::temp_dir().join(format!("ridesweep-bench-ride-{}", std::process::id()));
    let models = dir.join("sweeps/models");
    std::fs::create_dir_all(&models).map_err(CliError::other)?;
    let model = include_str!("../../sweeps/models/quarter-car.toml");
    std::fs::write(models.join("quarter-car.toml"), model).map_err(CliError::other)?;
    let boxes = dir.join("tests/data/ride");
    std::fs::create_dir_all(&boxes).map_err(CliError::other)?;
    let file = boxes.join("quarter-car-box.toml");
    let text = include_str!("../../tests/data/ride/quarter-car-box.toml");
    std::fs::write(&file, text).map_err(CliError::other)?;
    let plan = Plan::from_file(&file).map_err(CliError::other);
    let _ = std::fs::remove_dir_all(&dir);
    let plan = plan?;
    let pc = certify_plan(
        &plan,
        &CertifyOptions::default(),
        &mut CpuVertices,
        &mut |_| {},
    )
    .map_err(CliError::from)?;
    let (targets, _) = ride_targets(&plan, &["body_accel".into()]).map_err(CliError::from)?;
    let opts = RideOptions::default();
    let no_cost = Err("not benchmarked".into());
    let report = certify_ride(&plan, &pc, &targets, &no_cost, &opts, &mut |_| {})
        .map_err(CliError::from)?
        .ok_or_else(|| CliError::other(anyhow::anyhow!("the bench box is not proven stable")))?;
    let r = &report.outputs[0];
    let per_s = r.boxes as f64 / r.elapsed_s;
    if !json_only {
        println!(
            "{:<60} {:<34} gap {:.0e}: [{:.6}, {}] {} in {:.2} s, {:.0} ride sub-boxes/s ({} SDPs)",
            "cpu (Clarabel SDPs)",
            "ride quarter-car-box body_accel",
            opts.gap,
            r.lower,
            r.upper.map_or("-".into(), |u| format!("{u:.6}")),
            r.unit,
            r.elapsed_s,
            per_s,
            r.boxes
        );
    }
    Ok(
        json!({"backend": "cpu (Clarabel SDPs)", "box": "ride quarter-car-box body_accel",
        "gap": opts.gap, "lower": r.lower, "upper": r.upper, "unit": r.unit,
        "elapsed_s": r.elapsed_s, "ride_sub_boxes_per_s": per_s, "tested": r.boxes}),
    )
}

pub fn run(args: BenchArgs) -> CliResult {
    if args.certify {
        return bench_certify(&args);
    }
    if args.design {
        return super::bench_design::run(args.cpu_only, args.json);
    }
    let plans = match &args.model {
        Some(path) => vec![model_plan(path)?],
        None => tracv_plans()?,
    };
    let mut backends: Vec<Backend> = Vec::new();
    if !args.gpu_only {
        backends.push(Backend::Cpu);
    }
    if !args.cpu_only {
        let mut notes = Vec::new();
        match open_backend(
            BackendChoice::Gpu,
            PrecisionChoice::F32,
            args.adapter,
            &mut notes,
        ) {
            Ok(b) => backends.push(b),
            Err(e) => eprintln!("note: no GPU backend: {e}"),
        }
        if let Ok(b) = open_backend(
            BackendChoice::Gpu,
            PrecisionChoice::F64,
            args.adapter,
            &mut notes,
        ) {
            backends.push(b);
        }
    }
    let mut results = Vec::new();
    for backend in &mut backends {
        for (model, plan) in &plans {
            let rides: &[bool] = if plan.metrics.ride {
                &[false, true]
            } else {
                &[false]
            };
            for (form, sys) in &forms(plan)? {
                for &ride in rides {
                    let n = if ride {
                        (args.points / 10).max(1)
                    } else {
                        args.points
                    };
                    let (pps, stable) = measure(backend, plan, sys, ride, n)?;
                    let metrics = format!("{}{form}", if ride { "eigen+ride" } else { "eigen" });
                    if !args.json {
                        println!(
                            "{:<4} {:<28} {:<4} {:<16} {:<16} {:>12.4e} points/s  ({:.0} % stable)",
                            backend.name(),
                            backend.adapter(),
                            backend.precision(),
                            model,
                            metrics,
                            pps,
                            100.0 * stable
                        );
                    }
                    results.push(json!({"backend": backend.name(), "adapter": backend.adapter(), "precision": backend.precision(),
                    "model": model, "metrics": metrics, "points": n, "points_per_s": pps, "stable_fraction": stable}));
                }
            }
        }
    }
    if args.json {
        print_json(&json!({ "results": results }));
    }
    Ok(())
}
