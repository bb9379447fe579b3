//! `ridesweep sweep FILE`: the options of a sweep run, and what it prints.
//! The run itself — plan, backends, checkpoint, chunks, outputs — is the
//! library's `sweep::driver::run_sweep`; this file turns the options into a
//! request, shows progress (a bar on stderr), stops on Ctrl-C, and prints the
//! typed outcome (a human summary, or `summary.json` with `--json`).
//! `print_assembled` is shared with `ridesweep merge`.
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use clap::{Args, ValueEnum};

use ridesweep::sweep::backends::{self, AdapterChoice, BackendRequest};
use ridesweep::sweep::driver::{
    run_sweep, RunObserver, RunStart, ShardReport, SweepOutcome, SweepRequest,
};
use ridesweep::sweep::outputs::assemble::Assembled;
use ridesweep::sweep::outputs::summary::Verification;
use ridesweep::sweep::plan::Plan;
use ridesweep::sweep::run::MAX_CHUNK_POINTS;
use ridesweep::sweep::shard::Shard;
use ridesweep::sweep::store::reduce::VERIFY_POOL;

use super::{print_json, progress, CliResult};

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
    #[arg(long, conflicts_with = "no_maps")]
    pub figures: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: BackendChoice,
    /// GPU precision: auto (f64 where the adapter has SHADER_F64, else f32), f32 or
    /// f64 (default auto; not with --backend cpu, which is f64).
    #[arg(long, value_enum)]
    pub precision: Option<PrecisionChoice>,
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

impl From<BackendChoice> for backends::BackendChoice {
    fn from(c: BackendChoice) -> Self {
        match c {
            BackendChoice::Auto => backends::BackendChoice::Auto,
            BackendChoice::Gpu => backends::BackendChoice::Gpu,
            BackendChoice::Cpu => backends::BackendChoice::Cpu,
        }
    }
}

impl From<PrecisionChoice> for backends::PrecisionChoice {
    fn from(c: PrecisionChoice) -> Self {
        match c {
            PrecisionChoice::Auto => backends::PrecisionChoice::Auto,
            PrecisionChoice::F32 => backends::PrecisionChoice::F32,
            PrecisionChoice::F64 => backends::PrecisionChoice::F64,
        }
    }
}

impl SweepArgs {
    fn request(&self) -> SweepRequest {
        SweepRequest {
            file: self.file.clone(),
            out: self.out.clone(),
            figures: self.figures.clone(),
            backends: BackendRequest {
                backend: self.backend.into(),
                precision: self.precision.unwrap_or(PrecisionChoice::Auto).into(),
                adapter: match self.adapter {
                    None => AdapterChoice::Default,
                    Some(AdapterArg::Index(i)) => AdapterChoice::Index(i),
                    Some(AdapterArg::All) => AdapterChoice::All,
                },
            },
            verify: self.verify,
            no_maps: self.no_maps,
            shard: self.shard,
            resume: self.resume,
            chunk_points: self.chunk_points,
        }
    }
}

/// Progress on stderr: notes, the run's first line (not with `--json`), a bar.
struct Terminal {
    json: bool,
    bar: indicatif::ProgressBar,
}

impl RunObserver for Terminal {
    fn note(&mut self, message: &str) {
        progress::note(&self.bar, &format!("note: {message}"));
    }
    fn start(&mut self, r: &RunStart) {
        // The first line before the bar is shown, on a line of its own;
        // the bar shows points only once points are being computed.
        if !self.json {
            progress::note(&self.bar, &first_line(r));
        }
        self.bar.set_length(r.points);
        self.bar.set_position(r.points_done);
        if !r.compiles_kernels {
            self.bar.set_draw_target(progress::draw_target());
            self.bar.tick();
        }
    }
    fn compiling_kernels(&mut self) {
        self.bar.set_style(progress::compiling_style());
        self.bar.set_draw_target(progress::draw_target());
        self.bar.tick();
        self.bar
            .enable_steady_tick(std::time::Duration::from_millis(100));
    }
    fn kernels_compiled(&mut self) {
        self.bar.disable_steady_tick();
        self.bar.set_style(points_style());
    }
    fn progress(&mut self, points: u64) {
        self.bar.inc(points);
    }
    fn computed(&mut self) {
        self.bar.finish_and_clear();
    }
}

/// The bar while points are computed.
fn points_style() -> indicatif::ProgressStyle {
    indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} points  {per_sec}  eta {eta}")
        .expect("valid template")
}

/// The run's first line: what is computed, where, and how.
fn first_line(r: &RunStart) -> String {
    format!(
        "{}: {} points{}, {}, backend {} ({}, {}){}{}",
        r.title,
        r.plan_points,
        r.shard
            .as_ref()
            .map(|(s, range, n_chunks)| format!(
                " (shard {s}: chunks {}..{} of {n_chunks})",
                range.start, range.end
            ))
            .unwrap_or_default(),
        r.family,
        r.backend,
        r.adapter,
        r.precision,
        if r.rows {
            ""
        } else {
            "; reductions only (no per-point rows)"
        },
        if r.chunks_done == 0 {
            String::new()
        } else {
            format!(
                "; resuming with {} of {} chunks done",
                r.chunks_done, r.chunks
            )
        }
    )
}

/// `--precision` and `--adapter` choose among GPUs: refused with `--backend cpu`.
pub fn refuse_gpu_options_on_cpu(
    backend: BackendChoice,
    precision: Option<PrecisionChoice>,
    adapter: bool,
) -> CliResult {
    // `--precision f64` (and `auto`) is what the CPU computes in: it applies.
    let f32_asked = matches!(precision, Some(PrecisionChoice::F32));
    let name = match (f32_asked, adapter) {
        (true, _) => "--precision f32",
        (false, true) => "--adapter",
        _ => return Ok(()),
    };
    if backend != BackendChoice::Cpu {
        return Ok(());
    }
    Err(super::not_applicable(format!(
        "{name} chooses how the GPU computes and does not apply to --backend cpu \
         (the CPU reference is always f64 on every core): drop it, or use --backend gpu or auto"
    )))
}

pub fn run(args: SweepArgs) -> CliResult {
    refuse_gpu_options_on_cpu(args.backend, args.precision, args.adapter.is_some())?;
    let stop = Arc::new(AtomicBool::new(false));
    // Hidden until `start` or `compiling_kernels` shows it.
    let bar = progress::bar(points_style(), true);
    install_ctrlc(stop.clone(), bar.clone());
    let mut terminal = Terminal {
        json: args.json,
        bar,
    };
    let outcome = run_sweep(&args.request(), &stop, &mut terminal)?;
    match &outcome {
        SweepOutcome::Shard(r) => print_shard(r, args.json),
        SweepOutcome::Whole {
            plan,
            assembled,
            interrupted,
            resume_command,
            ..
        } => {
            let hint = interrupted
                .as_ref()
                .map(|_| format!("continue with {resume_command}"));
            print_assembled(plan, assembled, args.json, hint.as_deref());
        }
    }
    outcome.status()
}

/// What a `--shard` run says when it ends: where its chunks are, and what next.
fn print_shard(r: &ShardReport, json: bool) {
    let shard = r.shard;
    if json {
        print_json(&serde_json::json!({
            "shard": shard.to_string(),
            "chunks": [r.chunks.start, r.chunks.end],
            "points": r.points,
            "complete": r.complete(),
            "checkpoint": r.checkpoint.display().to_string(),
            "elapsed_s": r.elapsed_s,
        }));
    } else if r.complete() {
        println!(
            "shard {shard}: chunks {}..{} ({} points) in {:.2} s; stored in {}; join the {} shard directories with `ridesweep merge DIR... --out OUT`",
            r.chunks.start,
            r.chunks.end,
            r.points,
            r.elapsed_s,
            r.checkpoint.display(),
            shard.n
        );
    } else {
        println!(
            "shard {shard}: interrupted with {} of {} chunks stored in {}; continue with {}",
            r.chunks_done,
            r.chunks_total,
            r.checkpoint.display(),
            r.resume_command
        );
    }
}

/// Print an assembled run: `summary.json` with `json`, else the human
/// summary (`resume_hint` follows "interrupted").
pub fn print_assembled(plan: &Plan, a: &Assembled, json: bool, resume_hint: Option<&str>) {
    if json {
        print_json(&a.summary);
        return;
    }
    print_run_totals(plan, a, resume_hint);
    if let Some(p) = a.summary.get("probability_unstable") {
        print_probability(p);
    }
    print_worst_and_boundaries(plan, a);
    if let Some(v) = &a.verification {
        print_verification(v);
    }
    println!(
        "wrote {} and {}",
        a.written.join(", "),
        a.summary_path.display()
    );
}

/// Points, time, throughput and backend; the stable fraction; whether rows
/// were written.
fn print_run_totals(plan: &Plan, a: &Assembled, resume_hint: Option<&str>) {
    println!(
        "{} of {} points in {:.2} s ({:.3e} points/s) on {} [{}, {}]{}",
        a.stats.evaluated,
        plan.count(),
        a.stats.elapsed_s,
        a.summary["points_per_s"].as_f64().unwrap_or(0.0),
        a.backend,
        a.adapter,
        a.precision,
        if a.stats.interrupted {
            format!(
                " — interrupted, files hold the completed chunks; {}",
                resume_hint.unwrap_or("")
            )
        } else {
            String::new()
        }
    );
    println!(
        "stable fraction {:.6}; unconverged eigenvalue iterations {}",
        a.summary["stable_fraction"].as_f64().unwrap_or(0.0),
        a.stats.unconverged
    );
    if !plan.formats.rows {
        println!(
            "no per-point rows written ({} points; [output] points = true writes them): the reductions only",
            plan.count()
        );
    }
}

/// Monte Carlo: P(unstable) with its intervals, and the samples a given
/// interval width needs (`p`: the summary's `probability_unstable`).
fn print_probability(p: &serde_json::Value) {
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

/// The worst point (or why there is none) and the stability boundary along
/// each axis.
fn print_worst_and_boundaries(plan: &Plan, a: &Assembled) {
    if let Some(why) = a.summary["worst_point_absent"].as_str() {
        println!("worst point: none ({why})");
    }
    if let Some((i, p, abscissa)) = &a.stats.worst {
        let params: Vec<String> = plan
            .family
            .names
            .iter()
            .zip(p)
            .map(|(k, v)| format!("{k} = {v:.6}"))
            .collect();
        println!(
            "worst point #{i}: max Re λ = {abscissa:.5} 1/{} at {}",
            plan.family.time_unit_name(),
            params.join(", ")
        );
    }
    for b in &a.boundaries {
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
}

/// `--verify`: the verdict and each column's worst difference.
fn print_verification(v: &Verification) {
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

/// Ctrl-C: the first stops the run after the chunks in flight (the files then
/// hold the completed chunks); a second exits at once, which is safe because
/// every stored chunk is complete.
fn install_ctrlc(stop: Arc<AtomicBool>, bar: indicatif::ProgressBar) {
    // A second handler cannot be installed (tests call run twice): ignore that.
    let _ = ctrlc::set_handler(move || {
        if stop.swap(true, Ordering::SeqCst) {
            progress::note(
                &bar,
                "interrupted again: exiting now; the checkpoint holds the completed chunks",
            );
            std::process::exit(130);
        }
        progress::note(
            &bar,
            "interrupted: finishing the chunks in flight (Ctrl-C again to exit now)",
        );
    });
}
