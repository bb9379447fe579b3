//! `ridesweep bench`: points/s of each backend present (CPU nalgebra f64, GPU
//! f32 and f64 where the adapter has it) on the TRACV's 6-state active and 8-state
//! passive closed loops, eigen-only and with the exact ride metrics; with
//! `--certify`, certify's sub-boxes/s on the shipped boxes. A benchmark, not a
//! test: it asserts nothing. `--model FILE` measures a model file instead, on
//! a grid over its first two parameters that change the closed loop.
use std::time::Instant;

use clap::Args;
use serde_json::json;

use ridesweep::model::vehicle::Vehicle;
use ridesweep::sweep::metrics::{GridAxis, MetricSpec, PointSet, RecordLayout};
use ridesweep::sweep::plan::Plan;
use ridesweep::sweep::run::Backend;
use ridesweep::sweep::spec::metric_spec;

use super::{print_json, CliError, CliResult};
use ridesweep::sweep::backends::{open_backend, BackendChoice, PrecisionChoice};

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Points per measurement for eigen-only metrics (ride metrics use a tenth).
    #[arg(long, default_value_t = 1 << 21, value_parser = clap::value_parser!(u64).range(1..))]
    pub points: u64,
    /// Skip the GPU.
    #[arg(long)]
    pub cpu_only: bool,
    /// Skip the CPU.
    #[arg(long)]
    pub gpu_only: bool,
    /// GPU adapter index.
    #[arg(long)]
    pub adapter: Option<usize>,
    /// Instead: certify's sub-boxes/s on each backend, on the critical-paths box
    /// to width 1e-3 and the eight-stability-derivative box to width 1e-2.
    #[arg(long)]
    pub certify: bool,
    /// Instead of the TRACV systems: a model file, on a 2048 × 2048 grid of
    /// ±10 % over its first two parameters that change its closed loop
    /// (ride metrics when it has one noise input).
    #[arg(long, value_name = "FILE", conflicts_with = "certify")]
    pub model: Option<std::path::PathBuf>,
    /// Print {"results": [...]} as JSON.
    #[arg(long)]
    pub json: bool,
}

const ACTIVE: &str = r#"
title = "bench: active closed loop"
suspension = "active"
[[axis]]
param = "path.h_r"
scale = [0.9, 1.0]
steps = 2048
[[axis]]
param = "path.th_r"
scale = [0.9, 1.0]
steps = 2048
[output]
format = "npy"
"#;

const PASSIVE: &str = r#"
title = "bench: passive winglets"
suspension = "passive"
[[axis]]
param = "passive.K1_ftlb_per_rad"
scale = [0.1, 10.0]
steps = 2048
spacing = "log"
[[axis]]
param = "passive.B1_ftlbs_per_rad"
scale = [0.1, 10.0]
steps = 2048
spacing = "log"
[output]
format = "npy"
"#;

/// Points/s over `points` grid points, and the stable fraction (unstable points
/// skip the ride metrics, so the grids are chosen stable: the active one is the
/// corner of the stable region below the nominal gains).
fn measure(
    backend: &mut Backend,
    plan: &Plan,
    sys: &ridesweep::sweep::parametric::ParametricSystem,
    ride: bool,
    points: u64,
) -> Result<(f64, f64), CliError> {
    let mut spec: MetricSpec = metric_spec(plan);
    if !ride {
        spec.ride = None;
    }
    spec.eigenvalues = false;
    let axes: Vec<GridAxis> = ridesweep::sweep::spec::grid_axes(plan);
    let nominal = plan.family.nominal();
    let layout = RecordLayout::new(sys.n_states, sys.n_outputs, &spec);
    let chunk = points.min(1 << 18);
    let mut out = vec![0.0; chunk as usize * layout.len()];
    let mut run = |first: u64, count: u64, out: &mut [f64]| {
        let pts = PointSet::Grid {
            axes: &axes,
            nominal: &nominal,
            first,
            count,
        };
        backend
            .evaluate(sys, &spec, &pts, &mut out[..count as usize * layout.len()])
            .map_err(|e| CliError::other(anyhow::anyhow!("{e}")))
    };
    run(0, chunk.min(4096), &mut out)?; // warm-up: pipelines, buffers
    let t = Instant::now();
    let mut done = 0;
    let mut stable = 0u64;
    while done < points {
        let n = chunk.min(points - done);
        run(done, n, &mut out)?;
        stable += out[..n as usize * layout.len()]
            .chunks(layout.len())
            .filter(|r| r[RecordLayout::STABLE] == 1.0)
            .count() as u64;
        done += n;
    }
    Ok((
        points as f64 / t.elapsed().as_secs_f64(),
        stable as f64 / points as f64,
    ))
}

/// The benchmark plan of a model file: a 2048² grid of ±10 % over its first
/// two parameters that change the closed loop.
fn model_plan(path: &std::path::Path) -> Result<(String, Plan), CliError> {
    let model = ridesweep::lti::model::Model::load(path)?;
    let family = ridesweep::robust::model_parameters(&model).map_err(CliError::from)?;
    let names = &family.names;
    if names.is_empty() {
        return Err(CliError::bad_input(anyhow::anyhow!(
            "{}: no parameter changes the closed loop, so there is nothing to sweep",
            model.source
        )));
    }
    let file = std::fs::canonicalize(path)
        .map_err(|e| CliError::other(anyhow::anyhow!("{}: {e}", path.display())))?;
    let mut text = format!(
        "title = \"bench: {}\"\nmodel = {:?}\n[metrics]\nride = {}\n[output]\nformat = \"npy\"\n",
        model.name,
        file.display().to_string(),
        model.noises.len() == 1
    );
    for name in names.iter().take(2) {
        text.push_str(&format!(
            "[[axis]]\nparam = {name:?}\nscale = [0.9, 1.1]\nsteps = 2048\n"
        ));
    }
    let plan = Plan::from_toml(&text, "bench", None).map_err(CliError::other)?;
    let label = format!("{}-{}-state", model.name, model.n_states());
    Ok((label, plan))
}

/// The certify benchmark (`--certify`): the shipped boxes, each backend.
fn bench_certify(args: &BenchArgs) -> CliResult {
    use ridesweep::robust::certify::{certify_plan, CertifyOptions, CpuVertices, VertexBackend};
    let boxes = [
        (
            "active-critical-gains",
            include_str!("../../sweeps/active-critical-gains.toml"),
            1e-3,
        ),
        (
            "certify-stability-derivatives",
            include_str!("../../sweeps/certify-stability-derivatives.toml"),
            1e-2,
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
        for (name, text, width) in boxes {
            let plan = Plan::from_toml(text, name, None).map_err(CliError::other)?;
            let opts = CertifyOptions {
                width,
                ..CertifyOptions::default()
            };
            let pc = certify_plan(&plan, &opts, backend.as_mut(), &mut |_| {})
                .map_err(CliError::from)?;
            let c = &pc.certificate;
            if !args.json {
                println!(
                    "{:<60} {:<34} width {width:.0e}: [{:.6}, {}] in {:.2} s, {:.0} sub-boxes/s ({} tested)",
                    c.backend,
                    name,
                    c.lower,
                    c.upper.map_or("-".into(), |u| format!("{u:.6}")),
                    c.elapsed_s,
                    c.boxes_per_s,
                    c.tested
                );
            }
            results.push(json!({"backend": c.backend, "box": name, "width": width,
                "lower": c.lower, "upper": c.upper, "elapsed_s": c.elapsed_s,
                "sub_boxes_per_s": c.boxes_per_s, "tested": c.tested}));
        }
    }
    if args.json {
        print_json(&json!({ "results": results }));
    }
    Ok(())
}

pub fn run(args: BenchArgs) -> CliResult {
    if args.certify {
        return bench_certify(&args);
    }
    let _ = Vehicle::tracv_1977();
    let plans = match &args.model {
        Some(path) => vec![model_plan(path)?],
        None => vec![
            (
                "active-6-state".to_string(),
                Plan::from_toml(ACTIVE, "bench", None).map_err(CliError::other)?,
            ),
            (
                "passive-8-state".to_string(),
                Plan::from_toml(PASSIVE, "bench", None).map_err(CliError::other)?,
            ),
        ],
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
            // A model measures the form the sweep chooses and, when that is
            // the polynomial, the same family as expression programs.
            let auto = plan.family.parametric().map_err(CliError::other)?;
            let mut forms = vec![("", auto)];
            if plan.family.model().is_some() && forms[0].1.programs.is_empty() {
                let p = plan.family.programmed().map_err(CliError::other)?;
                forms.push((" (programs)", p));
            }
            for (form, sys) in &forms {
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
