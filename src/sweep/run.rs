//! Executing a [`Plan`]: the metric specification, the backends (GPU or CPU),
//! the chunk loop that hands every completed chunk to the checkpoint
//! (`checkpoint.rs`: a chunk file of rows, or a fold into the reduction state
//! of `reduce.rs`; one or several adapters, Ctrl-C), and the replay of stored
//! chunk files into the point files and the reductions.
use crate::error::{ErrorKind, Kinded};
use std::ops::Range;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution as _, Normal};

use crate::eval::cpu::evaluate_cpu;
use crate::eval::gpu::{GpuContext, GpuError, Precision};
use crate::eval::metrics::{MetricSpec, PointSet, RecordLayout, SweepError};
use crate::family::parametric::ParametricSystem;
use crate::sweep::plan::{Distribution, Plan, Points};
use crate::sweep::spec::grid_axes;
use crate::sweep::store::checkpoint::{Checkpoint, CheckpointError, Manifest};
use crate::sweep::store::output::RecordSink;
use crate::sweep::store::reduce::Accumulator;

/// Samples are drawn in blocks of this many points, each block from its own
/// random stream, so the same seed gives the same points whatever the chunking.
pub const SAMPLE_BLOCK: u64 = 1 << 16;

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Sweep(#[from] SweepError),
    #[error(transparent)]
    Gpu(#[from] GpuError),
    #[error(transparent)]
    Family(#[from] crate::family::FamilyError),
}

/// Why computing chunks into a checkpoint, or assembling them, failed.
#[derive(Debug, thiserror::Error)]
pub enum ChunkError {
    #[error(transparent)]
    Run(#[from] RunError),
    /// Reading or writing a file (the message names it).
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
}

/// Fault injection for tests: with this environment variable set to N, each
/// GPU backend destroys its device after computing N chunks, so that the next
/// chunk fails as it would on a lost device (the real wgpu error path).
pub const FAULT_DEVICE_LOST_AFTER: &str = "RIDESWEEP_FAULT_DEVICE_LOST_AFTER";

fn device_loss_after() -> Option<u64> {
    std::env::var(FAULT_DEVICE_LOST_AFTER).ok()?.parse().ok()
}

/// Which backend evaluates the points.
pub enum Backend {
    Cpu,
    Gpu {
        ctx: Box<GpuContext>,
        precision: Precision,
    },
}

impl Backend {
    pub fn name(&self) -> &'static str {
        match self {
            Backend::Cpu => "cpu",
            Backend::Gpu { .. } => "gpu",
        }
    }

    /// Adapter (device) name, or "nalgebra (N threads)" for the CPU.
    pub fn adapter(&self) -> String {
        match self {
            Backend::Cpu => format!("nalgebra on {} threads", rayon::current_num_threads()),
            Backend::Gpu { ctx, .. } => ctx.adapter_name().to_string(),
        }
    }

    /// The backend's precision (the CPU reference computes in f64).
    pub fn precision(&self) -> Precision {
        match self {
            Backend::Cpu => Precision::F64,
            Backend::Gpu { precision, .. } => *precision,
        }
    }

    /// Whether [`Self::compile_kernels`] has work to do (a GPU compiles its
    /// kernels; the CPU reference has none).
    pub fn compiles(&self) -> bool {
        matches!(self, Backend::Gpu { .. })
    }

    /// Compiles the kernels `evaluate` will run for `sys` and `spec`, so
    /// the first chunk does not (a no-op on the CPU).
    pub fn compile_kernels(
        &mut self,
        sys: &ParametricSystem,
        spec: &MetricSpec,
    ) -> Result<(), RunError> {
        match self {
            Backend::Cpu => Ok(()),
            Backend::Gpu { ctx, precision } => Ok(ctx.compile_kernels(sys, spec, *precision)?),
        }
    }

    pub fn evaluate(
        &mut self,
        sys: &ParametricSystem,
        spec: &MetricSpec,
        points: &PointSet,
        out: &mut [f64],
    ) -> Result<(), RunError> {
        match self {
            Backend::Cpu => Ok(evaluate_cpu(sys, spec, points, out)?),
            Backend::Gpu { ctx, precision } => {
                Ok(ctx.evaluate(sys, spec, points, *precision, out)?)
            }
        }
    }
}

/// Why distribution `d` cannot be sampled, if it cannot: parameters that are
/// not finite, a range whose width overflows, or a spread so wide that samples
/// overflow (the plan's validation lets `normal = 1e308` through).
pub fn check_distribution(d: &Distribution) -> Result<(), String> {
    let ok = match *d {
        Distribution::Normal { mean, sigma } => {
            sigma > 0.0
                && (mean.abs() + 40.0 * sigma).is_finite()
                && Normal::new(mean, sigma).is_ok()
        }
        Distribution::Uniform { lo, hi } => lo < hi && (hi - lo).is_finite(),
    };
    if ok {
        Ok(())
    } else {
        Err(format!(
            "{d:?} cannot be sampled: its parameters must be finite and its spread well inside the range of f64"
        ))
    }
}

/// Draw samples `first .. first + count` (row-major, one row of P values each).
/// Each block of [`SAMPLE_BLOCK`] samples comes from its own ChaCha8 stream,
/// so a sample does not depend on how the run is chunked or sharded.
pub fn draw_samples(
    dists: &[Distribution],
    seed: u64,
    first: u64,
    count: u64,
    out: &mut Vec<f64>,
) -> Result<(), SweepError> {
    for (k, d) in dists.iter().enumerate() {
        check_distribution(d)
            .map_err(|m| SweepError::InvalidPoints(format!("sample parameter {k}: {m}")))?;
    }
    out.clear();
    let p = dists.len();
    let mut i = first;
    while i < first + count {
        let block = i / SAMPLE_BLOCK;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(block);
        // Skip to i within the block: draw (and drop) the earlier points.
        let start = block * SAMPLE_BLOCK;
        let end = ((block + 1) * SAMPLE_BLOCK).min(first + count);
        for j in start..end {
            for d in dists {
                let x = match *d {
                    Distribution::Normal { mean, sigma } => Normal::new(mean, sigma)
                        .map_err(|e| SweepError::InvalidPoints(e.to_string()))?
                        .sample(&mut rng),
                    Distribution::Uniform { lo, hi } => rng.random_range(lo..hi),
                };
                if j >= i {
                    out.push(x);
                }
            }
        }
        i = end;
    }
    debug_assert_eq!(out.len() as u64, count * p as u64);
    Ok(())
}

/// Most points per chunk `--chunk-points` accepts.
pub const MAX_CHUNK_POINTS: u64 = 1 << 24;

/// Points per chunk unless the user picks another size: the same for every
/// backend (a chunk is the unit of checkpoints and shards), a multiple of
/// [`SAMPLE_BLOCK`] so that each chunk draws whole sample blocks.
pub fn default_chunk_points(spec: &MetricSpec) -> u64 {
    if spec.ride.is_some() {
        SAMPLE_BLOCK
    } else {
        4 * SAMPLE_BLOCK
    }
}

/// Compute the rows of points `first .. first + count`: parameters (drawn for
/// samples, expanded on the CPU for grids; the backends form grid points
/// themselves), then each point's record.
#[allow(clippy::too_many_arguments)]
fn chunk_rows(
    plan: &Plan,
    sys: &ParametricSystem,
    spec: &MetricSpec,
    backend: &mut Backend,
    first: u64,
    count: u64,
    bufs: &mut (Vec<f64>, Vec<f64>),
    rows: &mut Vec<f64>,
) -> Result<(), RunError> {
    let layout = RecordLayout::new(sys.n_states, sys.n_outputs, spec);
    let stride = layout.len();
    let np = sys.vars.len();
    let axes = grid_axes(plan);
    let nominal = plan.family.nominal();
    let (params, records) = bufs;
    let n = count as usize;
    match &plan.points {
        Points::Samples(s) => draw_samples(&s.distributions, s.seed, first, count, params)?,
        Points::Grid(_) => {
            params.resize(n * np, 0.0);
            for (j, row) in params.chunks_mut(np.max(1)).enumerate().take(n) {
                crate::eval::metrics::grid_point(&axes, &nominal, first + j as u64, row);
            }
        }
    }
    records.resize(n * stride, 0.0);
    let points = match &plan.points {
        Points::Samples(_) => PointSet::Samples { params },
        Points::Grid(_) => PointSet::Grid {
            axes: &axes,
            nominal: &nominal,
            first,
            count,
        },
    };
    backend.evaluate(sys, spec, &points, records)?;
    rows.clear();
    rows.reserve(n * (np + stride));
    for j in 0..n {
        rows.extend_from_slice(&params[j * np..(j + 1) * np]);
        rows.extend_from_slice(&records[j * stride..(j + 1) * stride]);
    }
    Ok(())
}

/// Where a computed chunk goes: `store(chunk, first point, rows)`.
pub type StoreChunk<'a> = dyn Fn(u64, u64, &[f64]) -> Result<(), ChunkError> + Sync + 'a;

/// Compute the chunks `todo` of the plan and hand each to `store` (on the
/// worker thread that computed it: rows mode writes its chunk file, reductions
/// mode folds it into the shared state). With several backends (`--adapter
/// all`) each takes the next undone chunk when it is free, so fast adapters do
/// more; the records do not depend on which adapter computed them beyond the
/// adapter's own rounding.
///
/// `on_chunk(chunk, points)` runs on the calling thread after each chunk is
/// stored (progress bar, `progress.json`, saving the reduction state). `stop`
/// (Ctrl-C) lets the chunks in flight finish and starts no more. Returns
/// whether it stopped early. On an error (a device lost, a full disk) the
/// other chunks in flight still finish and are stored, no more are started,
/// and everything stored stays valid for `--resume`.
#[allow(clippy::too_many_arguments)]
pub fn compute(
    plan: &Plan,
    sys: &ParametricSystem,
    spec: &MetricSpec,
    backends: &mut [Backend],
    manifest: &Manifest,
    todo: &[u64],
    stop: &AtomicBool,
    store: &StoreChunk,
    on_chunk: &mut dyn FnMut(u64, u64) -> Result<(), ChunkError>,
) -> Result<bool, ChunkError> {
    let next = AtomicUsize::new(0);
    let halt = AtomicBool::new(false);
    let (tx, rx) = mpsc::channel::<Result<(u64, u64), ChunkError>>();
    let mut done = 0usize;
    let mut first_error = None;
    std::thread::scope(|scope| {
        for backend in backends.iter_mut() {
            let tx = tx.clone();
            let (next, halt) = (&next, &halt);
            scope.spawn(move || {
                let mut bufs = (Vec::new(), Vec::new());
                let mut rows = Vec::new();
                let lose_after = device_loss_after();
                let mut computed = 0u64;
                loop {
                    if let (Some(n), Backend::Gpu { ctx, .. }) = (lose_after, &*backend) {
                        if computed == n {
                            ctx.destroy_device();
                        }
                    }
                    if stop.load(Ordering::SeqCst) || halt.load(Ordering::SeqCst) {
                        break;
                    }
                    let Some(&c) = todo.get(next.fetch_add(1, Ordering::SeqCst)) else {
                        break;
                    };
                    let (first, count) = manifest.chunk_span(c);
                    let r =
                        chunk_rows(plan, sys, spec, backend, first, count, &mut bufs, &mut rows)
                            .map_err(ChunkError::from)
                            .and_then(|()| store(c, first, &rows))
                            .map(|()| (c, count));
                    computed += 1;
                    let failed = r.is_err();
                    if tx.send(r).is_err() || failed {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for msg in rx {
            let r = msg.and_then(|(c, count)| on_chunk(c, count));
            match r {
                Ok(()) => done += 1,
                Err(e) => {
                    halt.store(true, Ordering::SeqCst);
                    first_error.get_or_insert(e);
                }
            }
        }
    });
    match first_error {
        Some(e) => Err(e),
        None => Ok(done < todo.len()),
    }
}

/// Read chunks `chunks` in order from whichever of `ckpts` holds each, and
/// give their rows to `acc` and `sink`.
pub fn replay(
    ckpts: &[Checkpoint],
    chunks: Range<u64>,
    acc: &mut Accumulator,
    sink: &mut dyn RecordSink,
) -> Result<(), ChunkError> {
    let mut rows = Vec::new();
    for c in chunks {
        let ck = ckpts
            .iter()
            .find(|k| k.manifest.chunks().contains(&c))
            .ok_or_else(|| {
                RunError::from(SweepError::InvalidPoints(format!(
                    "no shard holds chunk {c}"
                )))
            })?;
        ck.read_chunk(c, &mut rows)?;
        let (first, _) = ck.manifest.chunk_span(c);
        sink.write(first, &rows)?;
        acc.add(first, &rows);
    }
    Ok(())
}

impl Kinded for RunError {
    fn kind(&self) -> ErrorKind {
        match self {
            RunError::Sweep(e) => e.kind(),
            RunError::Gpu(e) => e.kind(),
            RunError::Family(e) => e.kind(),
        }
    }
}

impl Kinded for ChunkError {
    fn kind(&self) -> ErrorKind {
        match self {
            ChunkError::Run(e) => e.kind(),
            ChunkError::Io(_) => ErrorKind::Io,
            ChunkError::Checkpoint(e) => e.kind(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_do_not_depend_on_chunking() {
        let d = vec![
            Distribution::Normal {
                mean: 1.0,
                sigma: 0.1,
            },
            Distribution::Uniform { lo: -1.0, hi: 2.0 },
        ];
        let mut all = Vec::new();
        draw_samples(&d, 7, 0, 200_000, &mut all).unwrap();
        let mut part = Vec::new();
        draw_samples(&d, 7, 123_457, 70_000, &mut part).unwrap();
        assert_eq!(&all[123_457 * 2..(123_457 + 70_000) * 2], &part[..]);
    }

    #[test]
    fn unsamplable_distributions_are_errors() {
        let mut out = Vec::new();
        for d in [
            Distribution::Normal {
                mean: 1.0,
                sigma: f64::INFINITY,
            },
            Distribution::Normal {
                mean: 1e308,
                sigma: 1e307,
            },
            Distribution::Uniform {
                lo: -1e308,
                hi: 1e308,
            },
            Distribution::Uniform { lo: 1.0, hi: 1.0 },
            Distribution::Uniform {
                lo: f64::NAN,
                hi: 1.0,
            },
        ] {
            assert!(check_distribution(&d).is_err(), "{d:?}");
            assert!(draw_samples(&[d], 1, 0, 10, &mut out).is_err());
        }
    }
}
