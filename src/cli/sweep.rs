//! `ridesweep sweep FILE`: run a sweep file on the GPU (or the CPU), one or all
//! adapters, the whole plan or one `--shard K/N`, checkpointing every chunk so
//! that `--resume` finishes a killed run; then (whole runs) assemble the points
//! files, draw the maps and write `summary.json`. `write_outputs` is shared
//! with `ridesweep merge`.
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use clap::{Args, ValueEnum};

use ridesweep::sweep::checkpoint::{
    self, Checkpoint, CheckpointError, ChunkSet, Manifest, Progress, Session, SweepIdentity,
    REDUCTION_SAVE_INTERVAL_S, REDUCTION_SMALL_BYTES,
};
use ridesweep::sweep::gpu::context::list_adapters;
use ridesweep::sweep::gpu::{AdapterSelection, GpuContext, GpuError, Precision};
use ridesweep::sweep::metrics::{validate_system, MetricSpec, RecordLayout};
use ridesweep::sweep::output::{create_dir, write_atomic, DirLock, PointFiles};
use ridesweep::sweep::parametric::ParametricSystem;
use ridesweep::sweep::plan::{Plan, PlanError, Points};
use ridesweep::sweep::reduce::{Accumulator, VERIFY_POOL};
use ridesweep::sweep::run::{
    check_distribution, compute, default_chunk_points, replay, Backend, ChunkError,
    MAX_CHUNK_POINTS,
};
use ridesweep::sweep::shard::Shard;
use ridesweep::sweep::spec::{column_names, try_metric_spec};
use ridesweep::sweep::{maps, summary};

use super::{print_json, CliError, CliResult, ErrorKind};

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

/// `--adapter`: an index, or `all`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum AdapterArg {
    Index(usize),
    All,
}

fn parse_adapter(s: &str) -> Result<AdapterArg, String> {
    if s.eq_ignore_ascii_case("all") {
        return Ok(AdapterArg::All);
    }
    s.parse()
        .map(AdapterArg::Index)
        .map_err(|_| format!("`{s}`: write an adapter index (see `ridesweep bench`) or `all`"))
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
    /// GPU adapter index (see `ridesweep bench`), or `all` to share the chunks
    /// among every GPU of this host; default: the first suitable one.
    #[arg(long, value_parser = parse_adapter, value_name = "INDEX|all")]
    pub adapter: Option<AdapterArg>,
    /// Recompute N random points (at most 1000) on the CPU and report the worst differences.
    #[arg(long, default_value_t = 0, value_parser = verify_count)]
    pub verify: usize,
    /// Do not draw maps.
    #[arg(long)]
    pub no_maps: bool,
    /// Print summary.json on stdout instead of a human summary.
    #[arg(long)]
    pub json: bool,
    /// Compute only shard K of N (a contiguous range of whole chunks) into the
    /// output directory's checkpoint/; join the N directories with
    /// `ridesweep merge`.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<Shard>,
    /// Continue the run checkpointed in the output directory (refused if the
    /// sweep file, vehicle, backend or precision changed); starts afresh if
    /// there is no checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Points per chunk, the unit of checkpoints and shards (default 65536
    /// with ride metrics, 262144 without; multiples of 65536 draw Monte Carlo
    /// samples fastest). The records do not depend on it.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=MAX_CHUNK_POINTS))]
    pub chunk_points: Option<u64>,
}

/// `--verify N`: 0 ..= [`VERIFY_POOL`] (every run keeps the records of that
/// many seeded points, so shards and reductions-only runs can be verified).
pub fn verify_count(s: &str) -> Result<usize, String> {
    let n: usize = s
        .parse()
        .map_err(|_| format!("`{s}` is not a number of points"))?;
    if n > VERIFY_POOL {
        return Err(format!(
            "{n} points: --verify checks at most {VERIFY_POOL} (a seeded sample every run keeps)"
        ));
    }
    Ok(n)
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
            let precision = match precision {
                PrecisionChoice::F32 => Precision::F32,
                PrecisionChoice::F64 if !ctx.supports_f64() => {
                    return Err(CliError::device(anyhow::anyhow!(
                        "adapter `{}` has no SHADER_F64: use --precision f32 or --backend cpu",
                        ctx.adapter_name()
                    )))
                }
                PrecisionChoice::F64 => Precision::F64,
                PrecisionChoice::Auto if ctx.supports_f64() => Precision::F64,
                PrecisionChoice::Auto => Precision::F32,
            };
            Ok(Backend::Gpu {
                ctx: Box::new(ctx),
                precision,
            })
        }
        Err(GpuError::NoAdapter { .. }) if adapter.is_some() => {
            Err(CliError::bad_input(anyhow::anyhow!(
                "--adapter {}: no such adapter; {}",
                adapter.unwrap_or_default(),
                available_adapters()
            )))
        }
        Err(e @ GpuError::NoAdapter { .. }) if choice == BackendChoice::Auto => {
            eprintln!("note: {e}; falling back to the CPU backend (nalgebra, f64)");
            Ok(Backend::Cpu)
        }
        Err(e) => Err(CliError::from(e)),
    }
}

/// The adapters `--adapter INDEX` counts, for a message: "the adapters are
/// 0: NAME (BACKEND, TYPE), ..." or "there is no adapter".
fn available_adapters() -> String {
    // `--adapter` counts among the adapters WGPU_ADAPTER_NAME keeps.
    let filter = std::env::var("WGPU_ADAPTER_NAME")
        .ok()
        .map(|f| f.to_lowercase())
        .filter(|f| !f.is_empty());
    let names: Vec<String> = list_adapters()
        .into_iter()
        .filter(|a| {
            filter
                .as_ref()
                .is_none_or(|f| a.name.to_lowercase().contains(f))
        })
        .enumerate()
        .map(|(i, a)| format!("{i}: {} ({}, {})", a.name, a.backend, a.device_type))
        .collect();
    let scope = match &filter {
        Some(f) => format!(" (those whose name contains `{f}`, WGPU_ADAPTER_NAME)"),
        None => String::new(),
    };
    if names.is_empty() {
        format!("there is no adapter{scope}: use --backend cpu")
    } else {
        format!(
            "the adapters{scope} are {}; or use --backend cpu",
            names.join(", ")
        )
    }
}

/// Every GPU of this host for `--adapter all`: the adapters of the first
/// hardware adapter's API (a GPU seen through Vulkan and DX12 counts once), CPU
/// adapters such as lavapipe only when there is nothing else. One precision
/// for all of them.
fn open_all(choice: BackendChoice, precision: PrecisionChoice) -> Result<Vec<Backend>, CliError> {
    let device = CliError::device;
    let mut ctxs: Vec<GpuContext> = Vec::new();
    for i in 0..64 {
        match GpuContext::new(AdapterSelection::Index(i)) {
            Ok(ctx) => ctxs.push(ctx),
            Err(GpuError::NoAdapter { .. }) => break,
            Err(e) => eprintln!("note: adapter {i} skipped: {e}"),
        }
    }
    let is_cpu = |c: &GpuContext| c.adapter_info().device_type == wgpu::DeviceType::Cpu;
    if ctxs.iter().any(|c| !is_cpu(c)) {
        ctxs.retain(|c| !is_cpu(c));
    }
    if let Some(api) = ctxs.first().map(|c| c.adapter_info().backend) {
        ctxs.retain(|c| c.adapter_info().backend == api);
    }
    if ctxs.is_empty() {
        if choice == BackendChoice::Auto {
            eprintln!(
                "note: no GPU adapter found; falling back to the CPU backend (nalgebra, f64)"
            );
            return Ok(vec![Backend::Cpu]);
        }
        return Err(device(anyhow::anyhow!(
            "no GPU adapter found for --adapter all"
        )));
    }
    let all_f64 = ctxs.iter().all(|c| c.supports_f64());
    let precision = match precision {
        PrecisionChoice::F32 => Precision::F32,
        PrecisionChoice::F64 if !all_f64 => {
            return Err(device(anyhow::anyhow!(
                "not every adapter has SHADER_F64: use --precision f32, one --adapter INDEX, or --backend cpu"
            )))
        }
        PrecisionChoice::F64 => Precision::F64,
        PrecisionChoice::Auto if all_f64 => Precision::F64,
        PrecisionChoice::Auto => Precision::F32,
    };
    Ok(ctxs
        .into_iter()
        .map(|ctx| Backend::Gpu {
            ctx: Box::new(ctx),
            precision,
        })
        .collect())
}

/// The backends the user asked for: one, or every GPU for `--adapter all`.
pub fn open_backends(
    choice: BackendChoice,
    precision: PrecisionChoice,
    adapter: Option<&AdapterArg>,
) -> Result<Vec<Backend>, CliError> {
    match adapter {
        Some(AdapterArg::All) if choice != BackendChoice::Cpu => open_all(choice, precision),
        Some(AdapterArg::Index(i)) => Ok(vec![open_backend(choice, precision, Some(*i))?]),
        _ => Ok(vec![open_backend(choice, precision, None)?]),
    }
}

/// A failure while computing or assembling chunks, with its kind (files: I/O;
/// the backend: device, or bad input it refused).
pub fn chunk_error(e: ChunkError) -> CliError {
    CliError::from(e)
}

fn checkpoint_error(e: CheckpointError) -> CliError {
    CliError::from(e)
}

/// Everything needed to assemble a run's final files from stored chunks.
pub struct Assembly<'a> {
    pub plan: &'a Plan,
    pub sys: &'a ParametricSystem,
    pub spec: &'a MetricSpec,
    pub out: &'a Path,
    pub figures: Option<&'a Path>,
    /// File name stem for maps written to `figures`.
    pub stem: &'a str,
    pub no_maps: bool,
    pub verify: usize,
    pub json: bool,
    pub backend: &'a str,
    pub adapter: &'a str,
    pub precision: Precision,
    pub elapsed_s: f64,
    pub interrupted: bool,
    /// What to say after "interrupted" (how to resume).
    pub resume_hint: String,
}

/// Where a run's conclusions come from.
pub enum Source<'a> {
    /// Rows mode: these chunks, in order, from whichever checkpoint holds
    /// each (all of them, or the completed prefix); the points files are
    /// written from them.
    Chunks {
        ckpts: &'a [Checkpoint],
        chunks: Range<u64>,
    },
    /// Reductions mode: the folded state (no points files).
    State(Box<Accumulator>),
}

/// Assemble the points files, maps and summary.json from the chunks, call
/// `written` (which may delete the checkpoint: everything is on disk by then,
/// and printing can still fail on a closed pipe), and print the summary. A
/// single run and `ridesweep merge` both end here.
pub fn write_outputs(
    a: &Assembly,
    source: Source,
    written_hook: impl FnOnce() -> CliResult,
) -> CliResult {
    let (plan, sys, spec, out) = (a.plan, a.sys, a.spec, a.out);
    let layout = RecordLayout::new(sys.n_states, sys.n_outputs, spec);
    let (param_names, metric_names) = column_names(plan, &layout);
    let header: Vec<String> = param_names.iter().chain(&metric_names).cloned().collect();
    let io = |e: std::io::Error| CliError::io(anyhow::anyhow!("cannot write outputs: {e}"));
    let (stats, mut written) = match source {
        Source::Chunks { ckpts, chunks } => {
            let mut files =
                PointFiles::create(out, &header, plan.formats.csv, plan.formats.npy).map_err(io)?;
            let mut acc = Accumulator::new(plan, sys, spec);
            replay(ckpts, chunks, &mut acc, &mut files).map_err(chunk_error)?;
            let written: Vec<String> = files
                .finish()
                .map_err(io)?
                .iter()
                .map(|p| p.display().to_string())
                .collect();
            (acc.finish(a.elapsed_s, a.interrupted, a.verify), written)
        }
        Source::State(acc) => (acc.finish(a.elapsed_s, a.interrupted, a.verify), Vec::new()),
    };

    let boundaries = if stats.interrupted {
        Vec::new()
    } else {
        summary::axis_boundaries(plan, sys).map_err(CliError::other)?
    };
    let verification = if a.verify > 0 {
        Some(summary::verify(
            sys,
            spec,
            &metric_names,
            &stats.verify,
            a.precision,
        )?)
    } else {
        None
    };
    if !a.no_maps && !stats.interrupted {
        let dir = a.figures.unwrap_or(out);
        create_dir(dir).map_err(io)?;
        let prefix = if a.figures.is_some() {
            format!("{}_", a.stem)
        } else {
            String::new()
        };
        for p in maps::draw(plan, &stats, dir, &prefix).map_err(CliError::other)? {
            written.push(p.display().to_string());
        }
    }
    let s = summary::summary_json(
        plan,
        &stats,
        a.backend,
        a.adapter,
        a.precision,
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
    written_hook()?;
    // A failed verification ends the run with exit 3, after every output is
    // written; stderr names the first disagreements (summary.json has them too).
    let verdict = match &verification {
        Some(v) if !v.passed => {
            for d in &v.first_failures {
                eprintln!(
                    "verify: point {} {}: {} {} vs CPU reference {} (tolerance {:.3e})",
                    d.index, d.column, a.backend, d.backend, d.reference, d.tolerance
                );
            }
            Err(CliError::numerical(anyhow::anyhow!(
                "--verify: {} disagreement(s) beyond tolerance between the {} backend ({}) and the CPU reference over {} points (first: point {}, {}); see `verify` in {}",
                v.failures,
                a.backend,
                a.precision,
                v.points,
                v.first_failures.first().map_or(0, |d| d.index),
                v.first_failures.first().map_or("", |d| d.column.as_str()),
                summary_path.display()
            )))
        }
        _ => Ok(()),
    };
    if a.json {
        print_json(&s);
        return verdict;
    }
    println!(
        "{} of {} points in {:.2} s ({:.3e} points/s) on {} [{}, {}]{}",
        stats.evaluated,
        plan.count(),
        stats.elapsed_s,
        s["points_per_s"].as_f64().unwrap_or(0.0),
        a.backend,
        a.adapter,
        a.precision,
        if stats.interrupted {
            format!(
                " — interrupted, files hold the completed chunks; {}",
                a.resume_hint
            )
        } else {
            String::new()
        }
    );
    println!(
        "stable fraction {:.6}; unconverged eigenvalue iterations {}",
        s["stable_fraction"].as_f64().unwrap_or(0.0),
        stats.unconverged
    );
    if !plan.formats.rows {
        println!(
            "no per-point rows written ({} points; [output] points = true writes them): the reductions only",
            plan.count()
        );
    }
    if let Some(p) = s.get("probability_unstable") {
        println!(
            "P(unstable) = {:.3e}, 95 % Wilson interval [{:.3e}, {:.3e}] ({} of {} samples)",
            p["estimate"].as_f64().unwrap_or(0.0),
            p["wilson_95"][0].as_f64().unwrap_or(0.0),
            p["wilson_95"][1].as_f64().unwrap_or(0.0),
            p["unstable"],
            p["samples"]
        );
        println!(
            "  Clopper-Pearson 95 % [{:.3e}, {:.3e}]; samples a 95 % interval of full width 0.01 / 0.001 would need here: {} / {}",
            p["clopper_pearson_95"][0].as_f64().unwrap_or(f64::NAN),
            p["clopper_pearson_95"][1].as_f64().unwrap_or(f64::NAN),
            p["samples_for_width_95"]["0.01"],
            p["samples_for_width_95"]["0.001"]
        );
        if let Some(r) = p.get("requested_width") {
            println!(
                "  requested interval width {}: {} samples needed ({})",
                r["width"],
                r["samples_needed"],
                if r["met"] == true {
                    "met by this run"
                } else {
                    "not met by this run"
                }
            );
        }
    }
    if let Some(why) = s["worst_point_absent"].as_str() {
        println!("worst point: none ({why})");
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
            "worst point #{i}: max Re λ = {a:.5} 1/{} at {}",
            plan.family.time_unit_name(),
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
            "verify: {} points recomputed on the CPU: {}; {} classifications differ ({} within the boundary band, ≤ {:.1e})",
            v.points,
            if v.passed {
                "all within tolerance".to_string()
            } else {
                format!("{} disagreement(s) beyond tolerance", v.failures)
            },
            v.classification_differences,
            v.within_tolerance,
            v.boundary_tolerance
        );
        for c in &v.columns {
            println!(
                "  {:<28} worst |diff| {:.3e} (relative {:.3e}), {:.2e} of its tolerance{}",
                c.column,
                c.worst_abs,
                c.worst_rel,
                c.worst_ratio,
                c.worst_index
                    .map(|i| format!(" at point {i}"))
                    .unwrap_or_default()
            );
        }
    }
    println!(
        "wrote {} and {}",
        written.join(", "),
        summary_path.display()
    );
    verdict
}

/// `--verify` recomputes points on the CPU reference: a CPU run has nothing
/// independent to compare with.
fn refuse_cpu_verify(verify: usize, backend: &str) -> CliResult {
    if verify > 0 && backend == "cpu" {
        return Err(CliError::bad_input(anyhow::anyhow!(
            "--verify {verify} checks a GPU run against the CPU reference (nalgebra, f64); this run is on the CPU backend, and there is no independent path to check the CPU reference against: drop --verify, or run on the GPU (--backend gpu)"
        )));
    }
    Ok(())
}

/// Ctrl-C: the first stops the run after the chunks in flight (the files then
/// hold the completed chunks); a second exits at once, which is safe because
/// every stored chunk is complete.
fn install_ctrlc(stop: Arc<AtomicBool>) {
    // A second handler cannot be installed (tests call run twice): ignore that.
    let _ = ctrlc::set_handler(move || {
        if stop.swap(true, Ordering::SeqCst) {
            eprintln!(
                "\ninterrupted again: exiting now; the checkpoint holds the completed chunks"
            );
            std::process::exit(130);
        }
        eprintln!("\ninterrupted: finishing the chunks in flight (Ctrl-C again to exit now)");
    });
}

/// The metric specification of a user's plan, and a check that its Monte
/// Carlo distributions can be sampled: bad input (exit 2) before any work.
pub fn sweep_spec(plan: &Plan, sys: &ParametricSystem) -> Result<MetricSpec, CliError> {
    if let Points::Grid(axes) = &plan.points {
        for a in axes {
            let width = if a.log { a.hi / a.lo } else { a.hi - a.lo };
            if !width.is_finite() {
                return Err(CliError::bad_input(anyhow::anyhow!(
                    "{}: axis `{}`: the range [{:?}, {:?}] is too wide for f64 arithmetic: narrow it",
                    plan.source,
                    a.name,
                    a.lo,
                    a.hi
                )));
            }
        }
    }
    if let Points::Samples(s) = &plan.points {
        for (d, name) in s.distributions.iter().zip(&plan.family.names) {
            check_distribution(d).map_err(|m| {
                CliError::bad_input(anyhow::anyhow!(
                    "{}: samples.param `{name}`: {m}",
                    plan.source
                ))
            })?;
        }
    }
    let spec = try_metric_spec(plan).map_err(|e| {
        CliError::bad_input(anyhow::anyhow!(
            "{}: [metrics]: {e}: use a narrower f_min_hz .. f_max_hz",
            plan.source
        ))
    })?;
    // What the backends would refuse at compute time (sizes, term indices,
    // iteration cap), refused here instead: before any checkpoint exists.
    validate_system(sys)
        .and_then(|()| spec.validate(sys))
        .map_err(|e| CliError::bad_input(anyhow::anyhow!("{}: {e}", plan.source)))?;
    Ok(spec)
}

/// The checkpoint a run continues (`--resume`, same plan, shard, backend and
/// precision) or starts; an existing one is never overwritten.
fn open_checkpoint(
    out: &Path,
    existing: Option<Checkpoint>,
    resume: bool,
    manifest: Manifest,
    quiet: bool,
) -> Result<Checkpoint, CliError> {
    let shard = manifest.shard;
    match (existing, resume) {
        (Some(c), true) => {
            if let Some(why) = c.manifest.plan_mismatch(&manifest) {
                return Err(CliError::bad_input(anyhow::anyhow!(
                    "cannot resume from {}: it {why}; use another --out or delete {} to start again",
                    c.dir.display(),
                    c.dir.display()
                )));
            }
            if c.manifest.shard != shard {
                return Err(CliError::bad_input(anyhow::anyhow!(
                    "cannot resume from {}: it holds shard {} (pass --shard {}), not {}",
                    c.dir.display(),
                    c.manifest.shard,
                    c.manifest.shard,
                    shard
                )));
            }
            Ok(c)
        }
        (Some(c), false) => {
            let done = c.completed().map_err(checkpoint_error)?.len();
            Err(CliError::bad_input(anyhow::anyhow!(
                "{} already holds a checkpointed run ({} of {} chunks of shard {} done): pass --resume to continue it, or delete {} to start again",
                out.display(),
                done,
                c.manifest.end_chunk - c.manifest.first_chunk,
                c.manifest.shard,
                c.dir.display()
            )))
        }
        (None, resume) => {
            if resume && !quiet {
                eprintln!(
                    "note: no checkpoint in {}: starting from the beginning",
                    out.display()
                );
            }
            Checkpoint::create(out, manifest).map_err(checkpoint_error)
        }
    }
}

/// What a `--shard` run says when it ends: where its chunks are, and what next.
fn report_shard(ckpt: &Checkpoint, progress: &Progress, json: bool, resume_cmd: &str) {
    let m = &ckpt.manifest;
    let (shard, range) = (m.shard, m.chunks());
    let points = m.points_in(m.chunks());
    let complete = progress.chunks_done == progress.chunks;
    if json {
        print_json(&serde_json::json!({
            "shard": shard.to_string(),
            "chunks": [range.start, range.end],
            "points": points,
            "complete": complete,
            "checkpoint": ckpt.dir.display().to_string(),
            "elapsed_s": progress.elapsed_s(),
        }));
    } else if complete {
        println!(
            "shard {shard}: chunks {}..{} ({points} points) in {:.2} s; stored in {}; join the {} shard directories with `ridesweep merge DIR... --out OUT`",
            range.start,
            range.end,
            progress.elapsed_s(),
            ckpt.dir.display(),
            shard.n
        );
    } else {
        println!(
            "shard {shard}: interrupted with {} of {} chunks stored in {}; continue with {resume_cmd}",
            progress.chunks_done,
            progress.chunks,
            ckpt.dir.display()
        );
    }
}

pub fn run(args: SweepArgs) -> CliResult {
    let origin = args.file.display().to_string();
    let text = std::fs::read_to_string(&args.file).map_err(|source| {
        CliError::bad_input(PlanError::Io {
            path: origin.clone(),
            source,
        })
    })?;
    let plan = Plan::from_toml(&text, &origin, args.file.parent()).map_err(CliError::bad_input)?;
    let sys = plan.family.parametric().map_err(CliError::bad_input)?;
    let spec = sweep_spec(&plan, &sys)?;
    if args.shard.is_some() && args.verify > 0 {
        return Err(CliError::bad_input(anyhow::anyhow!(
            "--verify applies to whole runs: pass it to `ridesweep merge`, not to a --shard run"
        )));
    }
    if args.backend == BackendChoice::Cpu {
        refuse_cpu_verify(args.verify, "cpu")?;
    }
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
    let io = |e: std::io::Error| CliError::other(anyhow::anyhow!("cannot write outputs: {e}"));
    // Fail before computing if the outputs cannot be written.
    create_dir(&out).map_err(io)?;
    if let (Some(f), false, None) = (&args.figures, args.no_maps, args.shard) {
        create_dir(f).map_err(io)?;
    }
    // One run per output directory, held until this function returns.
    let _lock = DirLock::acquire(&out)?;
    let existing = Checkpoint::open(&out).map_err(checkpoint_error)?;
    let mut backends = open_backends(args.backend, args.precision, args.adapter.as_ref())?;
    // `--backend auto` may have fallen back to the CPU.
    refuse_cpu_verify(args.verify, backends[0].name())?;
    let adapter = backends
        .iter()
        .map(|b| b.adapter())
        .collect::<Vec<_>>()
        .join(" + ");
    let chunk_points = args
        .chunk_points
        .or(existing
            .as_ref()
            .filter(|_| args.resume)
            .map(|c| c.manifest.chunk_points))
        .unwrap_or_else(|| default_chunk_points(&spec));
    let shard = args.shard.unwrap_or(Shard::WHOLE);
    let n_chunks = plan.count().div_ceil(chunk_points);
    let range = shard.chunks(n_chunks);
    let base = args.file.parent().map(|p| {
        if p.as_os_str().is_empty() {
            Path::new(".")
        } else {
            p
        }
    });
    let manifest = Manifest {
        format: checkpoint::FORMAT,
        ridesweep_version: env!("CARGO_PKG_VERSION").to_string(),
        sweep: SweepIdentity::new(&text, &origin, base, &plan),
        points: plan.count(),
        chunk_points,
        columns: header,
        shard,
        first_chunk: range.start,
        end_chunk: range.end,
        backend: backends[0].name().to_string(),
        precision: backends[0].precision(),
        rows: plan.formats.rows,
    };
    let resume_cmd = format!(
        "`ridesweep sweep {} --out {}{} --backend {}{} --resume`",
        args.file.display(),
        out.display(),
        args.shard
            .map(|s| format!(" --shard {s}"))
            .unwrap_or_default(),
        backends[0].name(),
        match backends[0].name() {
            "gpu" => format!(" --precision {}", backends[0].precision()),
            _ => String::new(),
        }
    );
    let ckpt = open_checkpoint(&out, existing, args.resume, manifest, args.json)?;
    ckpt.remove_temps().map_err(io)?;
    // What is already stored, every byte checked: damaged chunk files (or a
    // damaged reduction state) are deleted and recomputed.
    let fold = if ckpt.manifest.rows {
        None
    } else {
        Some(std::sync::Mutex::new(stored_reduction(
            &ckpt, &plan, &sys, &spec,
        )?))
    };
    let done: Vec<u64> = match &fold {
        None => {
            let (whole, damaged) = ckpt.check_chunks().map_err(checkpoint_error)?;
            for (path, why) in &damaged {
                eprintln!("note: {}: {why}: deleted, recomputing it", path.display());
            }
            whole
        }
        Some(m) => m.lock().expect("not poisoned").1.iter().collect(),
    };
    let todo: Vec<u64> = ckpt
        .manifest
        .chunks()
        .filter(|c| done.binary_search(c).is_err())
        .collect();
    let mut progress = ckpt.read_progress();
    progress.chunks = ckpt.manifest.chunks().count() as u64;
    progress.chunks_done = done.len() as u64;
    progress.sessions.push(Session {
        adapter: adapter.clone(),
        ..Session::default()
    });

    let stop = Arc::new(AtomicBool::new(false));
    install_ctrlc(stop.clone());
    let shard_points = ckpt.manifest.points_in(ckpt.manifest.chunks());
    let bar = indicatif::ProgressBar::new(shard_points);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} points  {per_sec}  eta {eta}",
        )
        .expect("valid template"),
    );
    bar.set_position(
        shard_points
            - todo
                .iter()
                .map(|&c| ckpt.manifest.chunk_span(c).1)
                .sum::<u64>(),
    );
    if !args.json {
        eprintln!(
            "{}: {} points{}, {}, backend {} ({}, {}){}{}",
            plan.title,
            plan.count(),
            args.shard
                .map(|s| format!(
                    " (shard {s}: chunks {}..{} of {n_chunks})",
                    range.start, range.end
                ))
                .unwrap_or_default(),
            plan.family.label(),
            backends[0].name(),
            adapter,
            backends[0].precision(),
            if plan.formats.rows {
                ""
            } else {
                "; reductions only (no per-point rows)"
            },
            if done.is_empty() {
                String::new()
            } else {
                format!(
                    "; resuming with {} of {} chunks done",
                    done.len(),
                    progress.chunks
                )
            }
        );
    }
    let started = Instant::now();
    // Reductions mode: the state is saved after every chunk while it is
    // small, at most every REDUCTION_SAVE_INTERVAL_S when large, and at the end.
    let small_state = fold.as_ref().is_some_and(|m| {
        m.lock().expect("not poisoned").0.to_bytes().len() <= REDUCTION_SMALL_BYTES
    });
    let mut last_save = Instant::now();
    // Chunks of the reduction state last written to disk.
    let on_disk = std::cell::Cell::new(done.len() as u64);
    let save_state = |m: &std::sync::Mutex<(Accumulator, ChunkSet)>| -> std::io::Result<()> {
        let g = m.lock().expect("not poisoned");
        ckpt.write_reduction(&g.1, &g.0.to_bytes())?;
        on_disk.set(g.1.len());
        Ok(())
    };
    let store = |c: u64, first: u64, rows: &[f64]| -> Result<(), ChunkError> {
        match &fold {
            None => Ok(ckpt.write_chunk(c, rows)?),
            Some(m) => {
                let mut g = m.lock().expect("not poisoned");
                g.0.add(first, rows);
                g.1.insert(c);
                Ok(())
            }
        }
    };
    let result = compute(
        &plan,
        &sys,
        &spec,
        &mut backends,
        &ckpt.manifest,
        &todo,
        &stop,
        &store,
        &mut |_, count| {
            bar.inc(count);
            progress.chunks_done += 1;
            if let Some(s) = progress.sessions.last_mut() {
                s.chunks += 1;
                s.points += count;
                s.elapsed_s = started.elapsed().as_secs_f64();
            }
            if let Some(m) = &fold {
                if small_state || last_save.elapsed().as_secs_f64() >= REDUCTION_SAVE_INTERVAL_S {
                    save_state(m)?;
                    last_save = Instant::now();
                }
            }
            Ok(ckpt.write_progress(&progress)?)
        },
    );
    bar.finish_and_clear();
    // Whatever happened, keep every chunk that was folded in.
    let saved = fold.as_ref().map_or(Ok(()), save_state);
    if let Some(s) = progress.sessions.last_mut() {
        s.elapsed_s = started.elapsed().as_secs_f64();
    }
    // An invocation that computed nothing (all chunks were done) is no session.
    if progress.sessions.last().is_some_and(|s| s.chunks == 0) {
        progress.sessions.pop();
    }
    let stored = match &fold {
        Some(_) => on_disk.get(),
        None => ckpt.completed().map(|c| c.len() as u64).unwrap_or(0),
    };
    progress.chunks_done = stored;
    let interrupted = match result {
        Ok(interrupted) => interrupted,
        Err(e) => {
            let _ = ckpt.write_progress(&progress);
            return Err(CliError::new(
                e.kind(),
                anyhow::anyhow!(
                    "{e}\n{stored} of {} chunks of this run are stored in {} (the chunks in flight were lost); continue with {resume_cmd}",
                    progress.chunks,
                    ckpt.dir.display()
                ),
            ));
        }
    };
    saved.map_err(io)?;
    ckpt.write_progress(&progress).map_err(io)?;

    if args.shard.is_some() {
        report_shard(&ckpt, &progress, args.json, &resume_cmd);
        if progress.chunks_done < progress.chunks {
            return Err(CliError::interrupted(anyhow::anyhow!(
                "interrupted: {} of {} chunks of shard {} are stored in {}; continue with {resume_cmd}",
                progress.chunks_done,
                progress.chunks,
                shard,
                ckpt.dir.display()
            )));
        }
        return Ok(());
    }

    // A whole run: assemble the completed prefix of chunk files (all chunks
    // unless interrupted), or the folded state.
    let (source, complete, what) = match fold {
        None => {
            let mut prefix = 0;
            while prefix < n_chunks && ckpt.has_chunk(prefix).map_err(checkpoint_error)? {
                prefix += 1;
            }
            (
                Source::Chunks {
                    ckpts: std::slice::from_ref(&ckpt),
                    chunks: 0..prefix,
                },
                prefix == n_chunks,
                format!(
                    "the {prefix} of {n_chunks} completed chunks (points files and summary.json)"
                ),
            )
        }
        Some(m) => {
            let (acc, set) = m.into_inner().expect("not poisoned");
            let n = set.len();
            (
                Source::State(Box::new(acc)),
                n == n_chunks,
                format!("the reductions of {n} of {n_chunks} chunks (summary.json)"),
            )
        }
    };
    let assembly = Assembly {
        plan: &plan,
        sys: &sys,
        spec: &spec,
        out: &out,
        figures: args.figures.as_deref(),
        stem: &stem,
        no_maps: args.no_maps,
        verify: args.verify,
        json: args.json,
        backend: backends[0].name(),
        adapter: &progress.adapters().join("; "),
        precision: backends[0].precision(),
        elapsed_s: progress.elapsed_s(),
        interrupted: interrupted || !complete,
        resume_hint: format!("continue with {resume_cmd}"),
    };
    write_outputs(&assembly, source, || {
        if !assembly.interrupted {
            ckpt.clone().remove().map_err(io)?;
        }
        Ok(())
    })
    .map_err(|e| match e.kind() {
        // A full disk or an unwritable file: the checkpoint is intact.
        ErrorKind::Io if ckpt.dir.exists() => CliError::io(anyhow::anyhow!(
            "{e}\nevery completed chunk is kept in {}: make room and continue with {resume_cmd}",
            ckpt.dir.display()
        )),
        _ => e,
    })?;
    if assembly.interrupted {
        return Err(CliError::interrupted(anyhow::anyhow!(
            "interrupted: {} holds {what}; continue with {resume_cmd}",
            out.display()
        )));
    }
    Ok(())
}

/// Reductions mode: the state stored in the checkpoint and the chunks it
/// holds, or an empty one. A damaged, foreign or inconsistent
/// `reduction.bin` is deleted (its chunks are recomputed), with a note.
pub fn stored_reduction(
    ckpt: &Checkpoint,
    plan: &Plan,
    sys: &ParametricSystem,
    spec: &MetricSpec,
) -> Result<(Accumulator, ChunkSet), CliError> {
    let fresh = Accumulator::new(plan, sys, spec);
    let why = match ckpt.read_reduction() {
        Ok(None) => return Ok((fresh, ChunkSet::default())),
        Ok(Some((set, bytes))) => {
            let mut acc = fresh.clone();
            match acc.load(&bytes) {
                Ok(())
                    if acc.evaluated()
                        == set
                            .iter()
                            .map(|c| ckpt.manifest.chunk_span(c).1)
                            .sum::<u64>() =>
                {
                    return Ok((acc, set))
                }
                Ok(()) => "its point count disagrees with its chunks".to_string(),
                Err(e) => e,
            }
        }
        Err(CheckpointError::Corrupt { message, .. }) => message,
        Err(e) => return Err(checkpoint_error(e)),
    };
    let path = ckpt.reduction_path();
    eprintln!(
        "note: {}: {why}: deleted, recomputing every chunk of this run",
        path.display()
    );
    std::fs::remove_file(&path)
        .map_err(|e| CliError::io(anyhow::anyhow!("{}: {e}", path.display())))?;
    Ok((fresh, ChunkSet::default()))
}
