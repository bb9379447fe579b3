//! One sweep, start to finish, as a library call: read and check the sweep
//! file (every bad input refused before a checkpoint exists), open the
//! backends, open or continue the checkpoint, compute the chunks still to do
//! (storing each as it completes, folding it into the reductions, saving the
//! progress), and — for a whole run — assemble the outputs (`assemble.rs`).
//! A `--shard` run stops at its stored chunks; `merge.rs` joins the shards.
//!
//! The caller sees the run through a [`RunObserver`] (notes, the start,
//! progress) and gets a typed [`SweepOutcome`] to print; Ctrl-C is a flag the
//! caller sets.
//!
//! ```no_run
//! # fn main() -> Result<(), ridesweep::error::Error> {
//! use std::sync::atomic::AtomicBool;
//! use ridesweep::sweep::backends::{AdapterChoice, BackendChoice, BackendRequest, PrecisionChoice};
//! use ridesweep::sweep::driver::{run_sweep, StderrNotes, SweepOutcome, SweepRequest};
//!
//! let request = SweepRequest {
//!     file: "sweeps/passive-spring-damper.toml".into(),
//!     out: Some("out/passive".into()),
//!     figures: None,
//!     backends: BackendRequest {
//!         backend: BackendChoice::Cpu,
//!         precision: PrecisionChoice::Auto,
//!         adapter: AdapterChoice::Default,
//!     },
//!     verify: 0,
//!     no_maps: true,
//!     shard: None,
//!     resume: false,
//!     chunk_points: None,
//! };
//! let outcome = run_sweep(&request, &AtomicBool::new(false), &mut StderrNotes)?;
//! if let SweepOutcome::Whole { assembled, .. } = &outcome {
//!     println!("{} points, {} stable", assembled.stats.evaluated, assembled.summary["stable_fraction"]);
//! }
//! outcome.status()?; // interrupted (exit 130) or a failed --verify (exit 3)
//! # Ok(())
//! # }
//! ```
use std::cell::Cell;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Mutex;
use std::time::Instant;

use crate::error::{Error, ErrorKind, Kinded};

use crate::eval::metrics::{validate_system, MetricSpec, RecordLayout};
use crate::eval::precision::Precision;
use crate::family::parametric::ParametricSystem;
use crate::sweep::backends::{open_backends, BackendChoice, BackendRequest};
use crate::sweep::outputs::assemble::{assemble, Assembled, Assembly, Source};
use crate::sweep::plan::{Plan, PlanError, Points};
use crate::sweep::run::{
    check_distribution, compute, default_chunk_points, Backend, ChunkError, RunError,
};
use crate::sweep::shard::Shard;
use crate::sweep::spec::{column_names, try_metric_spec};
use crate::sweep::store::checkpoint::{
    self, Checkpoint, CheckpointError, ChunkSet, Manifest, Progress, Session, SweepIdentity,
    REDUCTION_SAVE_INTERVAL_S, REDUCTION_SMALL_BYTES,
};
use crate::sweep::store::output::{create_dir, DirLock};
use crate::sweep::store::reduce::Accumulator;

/// What to run, as the `sweep` command's options say it.
#[derive(Clone, Debug)]
pub struct SweepRequest {
    /// The sweep file (TOML).
    pub file: PathBuf,
    /// Output directory (default: `out/<sweep file stem>`).
    pub out: Option<PathBuf>,
    /// Directory for the maps (default: the output directory).
    pub figures: Option<PathBuf>,
    pub backends: BackendRequest,
    /// Points of the seeded pool to recompute on the CPU reference.
    pub verify: usize,
    pub no_maps: bool,
    /// Compute only this shard's chunks into the checkpoint.
    pub shard: Option<Shard>,
    /// Continue the checkpointed run in the output directory.
    pub resume: bool,
    /// Points per chunk (default: [`default_chunk_points`]).
    pub chunk_points: Option<u64>,
}

/// How a run is going, for whoever is watching it. Only `note` must be
/// written: a note says something the user should know.
pub trait RunObserver {
    /// Something the user should know that is not an error (a fallback, a
    /// damaged chunk deleted and recomputed).
    fn note(&mut self, message: &str);
    /// The run is about to compute.
    fn start(&mut self, _run: &RunStart) {}
    /// The GPU kernels are compiling (seconds on a CPU driver): no point is
    /// computed until [`RunObserver::kernels_compiled`].
    fn compiling_kernels(&mut self) {}
    /// The kernels are compiled; points follow.
    fn kernels_compiled(&mut self) {}
    /// `points` more points are computed and stored.
    fn progress(&mut self, _points: u64) {}
    /// Computing has ended (finished, interrupted or failed).
    fn computed(&mut self) {}
}

/// An observer that writes the notes to stderr ("note: …") and nothing else.
pub struct StderrNotes;

impl RunObserver for StderrNotes {
    fn note(&mut self, message: &str) {
        eprintln!("note: {message}");
    }
}

/// What a run is about to compute.
pub struct RunStart {
    pub title: String,
    /// Points of the whole plan.
    pub plan_points: u64,
    /// This shard and its chunks of the plan's `n_chunks`, if a shard run.
    pub shard: Option<(Shard, Range<u64>, u64)>,
    /// The family and its parameters, in words.
    pub family: String,
    pub backend: &'static str,
    pub adapter: String,
    pub precision: Precision,
    /// Whether per-point rows are written (else the reductions only).
    pub rows: bool,
    /// Chunks already stored of this run's chunks.
    pub chunks_done: u64,
    pub chunks: u64,
    /// Points of this run (shard) and those already stored.
    pub points: u64,
    pub points_done: u64,
    /// Whether GPU kernels compile before the first point
    /// ([`RunObserver::compiling_kernels`] follows).
    pub compiles_kernels: bool,
}

/// A shard run's stored chunks.
pub struct ShardReport {
    pub shard: Shard,
    pub chunks: Range<u64>,
    pub points: u64,
    pub chunks_done: u64,
    pub chunks_total: u64,
    pub checkpoint: PathBuf,
    pub elapsed_s: f64,
    /// The command that continues this run.
    pub resume_command: String,
}

impl ShardReport {
    pub fn complete(&self) -> bool {
        self.chunks_done == self.chunks_total
    }
}

/// What a sweep produced.
pub enum SweepOutcome {
    /// A `--shard` run: its chunks are in the checkpoint.
    Shard(ShardReport),
    /// A whole run: its outputs are written.
    Whole {
        plan: Box<Plan>,
        assembled: Box<Assembled>,
        /// Set when the run stopped early: what the output directory holds.
        interrupted: Option<String>,
        out: PathBuf,
        /// The command that continues this run.
        resume_command: String,
    },
}

impl SweepOutcome {
    /// The run's verdict once its outputs are written and reported: an
    /// interrupted run (exit 130) or a failed `--verify` (exit 3) is an error.
    pub fn status(&self) -> Result<(), Error> {
        match self {
            SweepOutcome::Shard(r) if !r.complete() => Err(Error::interrupted(anyhow::anyhow!(
                "interrupted: {} of {} chunks of shard {} are stored in {}; continue with {}",
                r.chunks_done,
                r.chunks_total,
                r.shard,
                r.checkpoint.display(),
                r.resume_command
            ))),
            SweepOutcome::Shard(_) => Ok(()),
            SweepOutcome::Whole {
                assembled,
                interrupted,
                out,
                resume_command,
                ..
            } => {
                assembled.verdict()?;
                match interrupted {
                    Some(what) => Err(Error::interrupted(anyhow::anyhow!(
                        "interrupted: {} holds {what}; continue with {resume_command}",
                        out.display()
                    ))),
                    None => Ok(()),
                }
            }
        }
    }
}

/// The metric specification of a user's plan, and a check that its Monte
/// Carlo distributions can be sampled and that the backends will accept it:
/// bad input (exit 2) before any work or checkpoint.
pub fn checked_spec(plan: &Plan, sys: &ParametricSystem) -> Result<MetricSpec, Error> {
    let refuse = |m: String| Error::bad_input(anyhow::anyhow!("{}: {m}", plan.source));
    if let Points::Grid(axes) = &plan.points {
        for a in axes {
            let width = if a.grid.log {
                a.grid.hi / a.grid.lo
            } else {
                a.grid.hi - a.grid.lo
            };
            if !width.is_finite() {
                return Err(refuse(format!(
                    "axis `{}`: the range [{:?}, {:?}] is too wide for f64 arithmetic: narrow it",
                    a.name, a.grid.lo, a.grid.hi
                )));
            }
        }
    }
    if let Points::Samples(s) = &plan.points {
        for (d, name) in s.distributions.iter().zip(&plan.family.names) {
            check_distribution(d).map_err(|m| refuse(format!("samples.param `{name}`: {m}")))?;
        }
    }
    let spec = try_metric_spec(plan).map_err(|e| {
        refuse(format!(
            "[metrics]: {e}: use a narrower f_min_hz .. f_max_hz"
        ))
    })?;
    // What the backends would refuse at compute time (sizes, term indices,
    // iteration cap), refused here instead.
    validate_system(sys)
        .and_then(|()| spec.validate(sys))
        .map_err(|e| refuse(e.to_string()))?;
    Ok(spec)
}

/// `--verify` recomputes points on the CPU reference: a CPU run has nothing
/// independent to compare with.
fn refuse_cpu_verify(verify: usize, backend: &str) -> Result<(), Error> {
    if verify > 0 && backend == "cpu" {
        return Err(Error::bad_input(anyhow::anyhow!(
            "--verify {verify} checks a GPU run against the CPU reference (nalgebra, f64); this run is on the CPU backend, and there is no independent path to check the CPU reference against: drop --verify, or run on the GPU (--backend gpu)"
        )));
    }
    Ok(())
}

/// The checkpoint a run continues (`--resume`, same plan, shard, backend and
/// precision) or starts; an existing one is never overwritten.
fn open_checkpoint(
    out: &Path,
    existing: Option<Checkpoint>,
    resume: bool,
    manifest: Manifest,
    observer: &mut dyn RunObserver,
) -> Result<Checkpoint, Error> {
    let shard = manifest.shard;
    match (existing, resume) {
        (Some(c), true) => {
            if let Some(why) = c.manifest.plan_mismatch(&manifest) {
                return Err(Error::bad_input(anyhow::anyhow!(
                    "cannot resume from {}: it {why}; use another --out or delete {} to start again",
                    c.dir.display(),
                    c.dir.display()
                )));
            }
            if c.manifest.shard != shard {
                return Err(Error::bad_input(anyhow::anyhow!(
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
            let done = c.completed()?.len();
            Err(Error::bad_input(anyhow::anyhow!(
                "{} already holds a checkpointed run ({} of {} chunks of shard {} done): pass --resume to continue it, or delete {} to start again",
                out.display(),
                done,
                c.manifest.end_chunk - c.manifest.first_chunk,
                c.manifest.shard,
                c.dir.display()
            )))
        }
        (None, resume) => {
            if resume {
                observer.note(&format!(
                    "no checkpoint in {}: starting from the beginning",
                    out.display()
                ));
            }
            Ok(Checkpoint::create(out, manifest)?)
        }
    }
}

/// Reductions mode: the state stored in the checkpoint and the chunks it
/// holds, or an empty one. A damaged, foreign or inconsistent
/// `reduction.bin` is deleted (its chunks are recomputed), with a note.
fn stored_reduction(
    ckpt: &Checkpoint,
    plan: &Plan,
    sys: &ParametricSystem,
    spec: &MetricSpec,
    observer: &mut dyn RunObserver,
) -> Result<(Accumulator, ChunkSet), Error> {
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
        Err(e) => return Err(e.into()),
    };
    let path = ckpt.reduction_path();
    observer.note(&format!(
        "{}: {why}: deleted, recomputing every chunk of this run",
        path.display()
    ));
    std::fs::remove_file(&path)
        .map_err(|e| Error::io(anyhow::anyhow!("{}: {e}", path.display())))?;
    Ok((fresh, ChunkSet::default()))
}

/// Run the sweep `req` asks for; `stop` set (Ctrl-C) ends it after the
/// chunks in flight, with the completed ones stored and assembled.
pub fn run_sweep(
    req: &SweepRequest,
    stop: &AtomicBool,
    observer: &mut dyn RunObserver,
) -> Result<SweepOutcome, Error> {
    let checked = read_plan(req)?;
    let mut run = open_run(req, &checked, observer)?;
    // What is already stored, every byte checked: damaged chunk files (or a
    // damaged reduction state) are deleted and recomputed.
    let (fold, done) = stored_chunks(&run.ckpt, &checked, observer)?;
    let (interrupted, progress) =
        compute_chunks(req, &checked, &mut run, &fold, &done, stop, observer)?;
    if req.shard.is_some() {
        return Ok(shard_report(run, &progress));
    }
    assemble_whole(req, checked, run, fold, interrupted, &progress)
}

/// A sweep file read and checked: its text and name (the checkpoint's
/// identity), the plan, its polynomial system and its metric specification.
struct CheckedPlan {
    text: String,
    origin: String,
    plan: Plan,
    sys: ParametricSystem,
    spec: MetricSpec,
}

/// An opened run: its output directory (locked), backends and checkpoint,
/// and the chunks it computes.
struct OpenRun {
    out: PathBuf,
    stem: String,
    backends: Vec<Backend>,
    adapter: String,
    backend_name: &'static str,
    precision: Precision,
    shard: Shard,
    n_chunks: u64,
    range: Range<u64>,
    /// The command that continues this run.
    resume_command: String,
    ckpt: Checkpoint,
    /// One run per output directory, held until the run ends (dropped last).
    _lock: DirLock,
}

/// The reductions-mode state (`None` when per-point rows are stored).
type Fold = Option<Mutex<(Accumulator, ChunkSet)>>;

/// An output that cannot be written.
fn output_io(e: std::io::Error) -> Error {
    Error::other(anyhow::anyhow!("cannot write outputs: {e}"))
}

/// Read and check the sweep file and the request: every bad input refused
/// before anything is written.
fn read_plan(req: &SweepRequest) -> Result<CheckedPlan, Error> {
    let origin = req.file.display().to_string();
    let text = std::fs::read_to_string(&req.file).map_err(|source| {
        Error::bad_input(PlanError::Io {
            path: origin.clone(),
            source,
        })
    })?;
    let plan = Plan::from_toml(&text, &origin, req.file.parent()).map_err(Error::bad_input)?;
    let sys = plan.family.parametric().map_err(Error::bad_input)?;
    let spec = checked_spec(&plan, &sys)?;
    if req.shard.is_some() && req.verify > 0 {
        return Err(Error::bad_input(anyhow::anyhow!(
            "--verify applies to whole runs: pass it to `ridesweep merge`, not to a --shard run"
        )));
    }
    if req.backends.backend == BackendChoice::Cpu {
        refuse_cpu_verify(req.verify, "cpu")?;
    }
    Ok(CheckedPlan {
        text,
        origin,
        plan,
        sys,
        spec,
    })
}

/// Open the run: the output directories, the backends, and the checkpoint it
/// continues or starts.
fn open_run(
    req: &SweepRequest,
    checked: &CheckedPlan,
    observer: &mut dyn RunObserver,
) -> Result<OpenRun, Error> {
    let CheckedPlan {
        text,
        origin,
        plan,
        sys,
        spec,
    } = checked;
    let (out, stem, lock) = open_outputs(req)?;
    let existing = Checkpoint::open(&out)?;
    let (backends, adapter) = open_run_backends(req, observer)?;
    let chunk_points = req
        .chunk_points
        .or(existing
            .as_ref()
            .filter(|_| req.resume)
            .map(|c| c.manifest.chunk_points))
        .unwrap_or_else(|| default_chunk_points(spec));
    let shard = req.shard.unwrap_or(Shard::WHOLE);
    let n_chunks = plan.count().div_ceil(chunk_points);
    let range = shard.chunks(n_chunks);
    let base = req.file.parent().map(|p| {
        if p.as_os_str().is_empty() {
            Path::new(".")
        } else {
            p
        }
    });
    let (backend_name, precision) = (backends[0].name(), backends[0].precision());
    let layout = RecordLayout::new(sys.n_states, sys.n_outputs, spec);
    let (param_names, metric_names) = column_names(plan, &layout);
    let header: Vec<String> = param_names.iter().chain(&metric_names).cloned().collect();
    let manifest = Manifest {
        format: checkpoint::FORMAT,
        ridesweep_version: env!("CARGO_PKG_VERSION").to_string(),
        sweep: SweepIdentity::new(text, origin, base, plan),
        points: plan.count(),
        chunk_points,
        columns: header,
        shard,
        first_chunk: range.start,
        end_chunk: range.end,
        backend: backend_name.to_string(),
        precision,
        rows: plan.formats.rows,
    };
    let resume_command = resume_command(req, &out, backend_name, precision);
    let ckpt = open_checkpoint(&out, existing, req.resume, manifest, observer)?;
    ckpt.remove_temps().map_err(output_io)?;
    Ok(OpenRun {
        out,
        stem,
        backends,
        adapter,
        backend_name,
        precision,
        shard,
        n_chunks,
        range,
        resume_command,
        ckpt,
        _lock: lock,
    })
}

/// The output directory (default `out/<stem>`) and the maps' directory,
/// created now so that a run fails before computing if they cannot be, and
/// the output directory locked.
fn open_outputs(req: &SweepRequest) -> Result<(PathBuf, String, DirLock), Error> {
    let stem = req
        .file
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("sweep")
        .to_string();
    let out = req
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join(&stem));
    create_dir(&out).map_err(output_io)?;
    if let (Some(f), false, None) = (&req.figures, req.no_maps, req.shard) {
        create_dir(f).map_err(output_io)?;
    }
    // One run per output directory.
    let lock = DirLock::acquire(&out)?;
    Ok((out, stem, lock))
}

/// Open the backends (their notes told) and name their adapters; a CPU
/// backend refuses `--verify`.
fn open_run_backends(
    req: &SweepRequest,
    observer: &mut dyn RunObserver,
) -> Result<(Vec<Backend>, String), Error> {
    let opened = open_backends(req.backends)?;
    for n in &opened.notes {
        observer.note(n);
    }
    let backends = opened.backends;
    // `--backend auto` may have fallen back to the CPU.
    refuse_cpu_verify(req.verify, backends[0].name())?;
    let adapter = backends
        .iter()
        .map(|b| b.adapter())
        .collect::<Vec<_>>()
        .join(" + ");
    Ok((backends, adapter))
}

/// The command that continues this run.
fn resume_command(
    req: &SweepRequest,
    out: &Path,
    backend_name: &str,
    precision: Precision,
) -> String {
    format!(
        "`ridesweep sweep {} --out {}{} --backend {backend_name}{} --resume`",
        req.file.display(),
        out.display(),
        req.shard
            .map(|s| format!(" --shard {s}"))
            .unwrap_or_default(),
        match backend_name {
            "gpu" => format!(" --precision {precision}"),
            _ => String::new(),
        }
    )
}

/// What the checkpoint already holds: the reduction state (reductions mode)
/// and the chunks stored, damaged chunk files deleted with a note.
fn stored_chunks(
    ckpt: &Checkpoint,
    checked: &CheckedPlan,
    observer: &mut dyn RunObserver,
) -> Result<(Fold, Vec<u64>), Error> {
    let fold = if ckpt.manifest.rows {
        None
    } else {
        Some(Mutex::new(stored_reduction(
            ckpt,
            &checked.plan,
            &checked.sys,
            &checked.spec,
            observer,
        )?))
    };
    let done: Vec<u64> = match &fold {
        None => {
            let (whole, damaged) = ckpt.check_chunks()?;
            for (path, why) in &damaged {
                observer.note(&format!(
                    "{}: {why}: deleted, recomputing it",
                    path.display()
                ));
            }
            whole
        }
        Some(m) => m.lock().expect("not poisoned").1.iter().collect(),
    };
    Ok((fold, done))
}

/// The chunks still to compute, and the progress with this invocation's
/// session begun.
fn begin_session(ckpt: &Checkpoint, done: &[u64], adapter: &str) -> (Vec<u64>, Progress) {
    let todo: Vec<u64> = ckpt
        .manifest
        .chunks()
        .filter(|c| done.binary_search(c).is_err())
        .collect();
    let mut progress = ckpt.read_progress();
    progress.chunks = ckpt.manifest.chunks().count() as u64;
    progress.chunks_done = done.len() as u64;
    progress.sessions.push(Session {
        adapter: adapter.to_string(),
        ..Session::default()
    });
    (todo, progress)
}

/// What the run is about to compute, for the observer.
fn run_start(
    req: &SweepRequest,
    plan: &Plan,
    run: &OpenRun,
    done: &[u64],
    todo: &[u64],
    progress: &Progress,
) -> RunStart {
    let manifest = &run.ckpt.manifest;
    let shard_points = manifest.points_in(manifest.chunks());
    let todo_points: u64 = todo.iter().map(|&c| manifest.chunk_span(c).1).sum();
    RunStart {
        title: plan.title.clone(),
        plan_points: plan.count(),
        shard: req.shard.map(|s| (s, run.range.clone(), run.n_chunks)),
        family: plan.family.label(),
        backend: run.backend_name,
        adapter: run.adapter.clone(),
        precision: run.precision,
        rows: plan.formats.rows,
        chunks_done: done.len() as u64,
        chunks: progress.chunks,
        points: shard_points,
        points_done: shard_points - todo_points,
        compiles_kernels: !todo.is_empty() && run.backends.iter().any(Backend::compiles),
    }
}

/// Compile every GPU backend's kernels before the first chunk, the observer
/// told while they compile (nothing to do with no chunk left or on the CPU).
fn compile_kernels(
    checked: &CheckedPlan,
    backends: &mut [Backend],
    todo: &[u64],
    observer: &mut dyn RunObserver,
) -> Result<(), RunError> {
    if todo.is_empty() || !backends.iter().any(Backend::compiles) {
        return Ok(());
    }
    observer.compiling_kernels();
    for b in backends.iter_mut() {
        b.compile_kernels(&checked.sys, &checked.spec)?;
    }
    observer.kernels_compiled();
    Ok(())
}

/// Compute the chunks not yet stored, storing (or folding in) each as it
/// completes and saving the progress; returns whether `stop` ended the run.
fn compute_chunks(
    req: &SweepRequest,
    checked: &CheckedPlan,
    run: &mut OpenRun,
    fold: &Fold,
    done: &[u64],
    stop: &AtomicBool,
    observer: &mut dyn RunObserver,
) -> Result<(bool, Progress), Error> {
    let (todo, mut progress) = begin_session(&run.ckpt, done, &run.adapter);
    observer.start(&run_start(req, &checked.plan, run, done, &todo, &progress));
    let compiled = compile_kernels(checked, &mut run.backends, &todo, observer);
    let ckpt = &run.ckpt;
    let started = Instant::now();
    // Reductions mode: the state is saved after every chunk while it is
    // small, at most every REDUCTION_SAVE_INTERVAL_S when large, and at the end.
    let small_state = fold.as_ref().is_some_and(|m| {
        m.lock().expect("not poisoned").0.to_bytes().len() <= REDUCTION_SMALL_BYTES
    });
    let mut last_save = Instant::now();
    // Chunks of the reduction state last written to disk.
    let on_disk = Cell::new(done.len() as u64);
    let save_state = |m: &Mutex<(Accumulator, ChunkSet)>| -> std::io::Result<()> {
        let g = m.lock().expect("not poisoned");
        ckpt.write_reduction(&g.1, &g.0.to_bytes())?;
        on_disk.set(g.1.len());
        Ok(())
    };
    let store = |c: u64, first: u64, rows: &[f64]| -> Result<(), ChunkError> {
        match fold {
            None => Ok(ckpt.write_chunk(c, rows)?),
            Some(m) => {
                let mut g = m.lock().expect("not poisoned");
                g.0.add(first, rows);
                g.1.insert(c);
                Ok(())
            }
        }
    };
    let result = compiled.map_err(ChunkError::from).and_then(|()| {
        compute(
            &checked.plan,
            &checked.sys,
            &checked.spec,
            &mut run.backends,
            &ckpt.manifest,
            &todo,
            stop,
            &store,
            &mut |_, count| {
                observer.progress(count);
                progress.chunks_done += 1;
                if let Some(s) = progress.sessions.last_mut() {
                    s.chunks += 1;
                    s.points += count;
                    s.elapsed_s = started.elapsed().as_secs_f64();
                }
                if let Some(m) = fold {
                    if small_state || last_save.elapsed().as_secs_f64() >= REDUCTION_SAVE_INTERVAL_S
                    {
                        save_state(m)?;
                        last_save = Instant::now();
                    }
                }
                Ok(ckpt.write_progress(&progress)?)
            },
        )
    });
    observer.computed();
    // Whatever happened, keep every chunk that was folded in.
    let saved = fold.as_ref().map_or(Ok(()), save_state);
    if let Some(s) = progress.sessions.last_mut() {
        s.elapsed_s = started.elapsed().as_secs_f64();
    }
    let stored = fold.as_ref().map(|_| on_disk.get());
    let interrupted = end_session(run, stored, &mut progress, result, saved)?;
    Ok((interrupted, progress))
}

/// Close this invocation's session in the progress file (`stored`: the
/// chunks of the saved reduction state, in reductions mode); a failed
/// computation says what is kept and how to continue.
fn end_session(
    run: &OpenRun,
    stored: Option<u64>,
    progress: &mut Progress,
    result: Result<bool, ChunkError>,
    saved: std::io::Result<()>,
) -> Result<bool, Error> {
    let ckpt = &run.ckpt;
    // An invocation that computed nothing (all chunks were done) is no session.
    if progress.sessions.last().is_some_and(|s| s.chunks == 0) {
        progress.sessions.pop();
    }
    let stored = match stored {
        Some(on_disk) => on_disk,
        None => ckpt.completed().map(|c| c.len() as u64).unwrap_or(0),
    };
    progress.chunks_done = stored;
    let interrupted = match result {
        Ok(interrupted) => interrupted,
        Err(e) => {
            let _ = ckpt.write_progress(progress);
            return Err(Error::new(
                e.kind(),
                anyhow::anyhow!(
                    "{e}\n{stored} of {} chunks of this run are stored in {} (the chunks in flight were lost); continue with {}",
                    progress.chunks,
                    ckpt.dir.display(),
                    run.resume_command
                ),
            ));
        }
    };
    saved.map_err(output_io)?;
    ckpt.write_progress(progress).map_err(output_io)?;
    Ok(interrupted)
}

/// A shard run's outcome: its chunks are in the checkpoint.
fn shard_report(run: OpenRun, progress: &Progress) -> SweepOutcome {
    let m = &run.ckpt.manifest;
    SweepOutcome::Shard(ShardReport {
        shard: run.shard,
        chunks: m.chunks(),
        points: m.points_in(m.chunks()),
        chunks_done: progress.chunks_done,
        chunks_total: progress.chunks,
        checkpoint: run.ckpt.dir.clone(),
        elapsed_s: progress.elapsed_s(),
        resume_command: run.resume_command,
    })
}

/// A whole run: assemble the completed prefix of chunk files (all chunks
/// unless interrupted), or the folded state, and remove the checkpoint of a
/// finished run.
fn assemble_whole(
    req: &SweepRequest,
    checked: CheckedPlan,
    run: OpenRun,
    fold: Fold,
    interrupted: bool,
    progress: &Progress,
) -> Result<SweepOutcome, Error> {
    let CheckedPlan {
        plan, sys, spec, ..
    } = checked;
    let ckpt = &run.ckpt;
    let resume_command = &run.resume_command;
    let (source, complete, what) = assembly_source(ckpt, fold, run.n_chunks)?;
    let interrupted = interrupted || !complete;
    let assembly = Assembly {
        plan: &plan,
        sys: &sys,
        spec: &spec,
        out: &run.out,
        figures: req.figures.as_deref(),
        stem: &run.stem,
        no_maps: req.no_maps,
        verify: req.verify,
        backend: run.backend_name,
        adapter: &progress.adapters().join("; "),
        precision: run.precision,
        elapsed_s: progress.elapsed_s(),
        interrupted,
    };
    let assembled = assemble(&assembly, source, || {
        if !interrupted {
            ckpt.clone().remove().map_err(output_io)?;
        }
        Ok(())
    })
    .map_err(|e| match e.kind() {
        // A full disk or an unwritable file: the checkpoint is intact.
        ErrorKind::Io if ckpt.dir.exists() => Error::io(anyhow::anyhow!(
            "{e}\nevery completed chunk is kept in {}: make room and continue with {resume_command}",
            ckpt.dir.display()
        )),
        _ => e,
    })?;
    Ok(SweepOutcome::Whole {
        plan: Box::new(plan),
        assembled: Box::new(assembled),
        interrupted: interrupted.then_some(what),
        out: run.out.clone(),
        resume_command: run.resume_command.clone(),
    })
}

/// What a whole run assembles: the completed prefix of chunk files or the
/// folded state, whether that is every chunk, and what it holds in words.
fn assembly_source(
    ckpt: &Checkpoint,
    fold: Fold,
    n_chunks: u64,
) -> Result<(Source<'_>, bool, String), Error> {
    Ok(match fold {
        None => {
            let mut prefix = 0;
            while prefix < n_chunks && ckpt.has_chunk(prefix)? {
                prefix += 1;
            }
            (
                Source::Chunks {
                    ckpts: std::slice::from_ref(ckpt),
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
    })
}
