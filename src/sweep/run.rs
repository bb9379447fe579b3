//! Executing a [`Plan`]: the metric specification, the backend (GPU or CPU), the
//! chunk loop with progress and Ctrl-C, and the per-run accumulators (stable
//! fraction, worst point, map grids, histograms, verification sample).
use std::f64::consts::PI;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution as _, Normal};

use super::cpu::evaluate_cpu;
use super::gpu::{GpuContext, GpuError, Precision};
use super::metrics::{GridAxis, MetricSpec, PointSet, RecordLayout, RideSpec, SweepError};
use super::parametric::ParametricSystem;
use super::plan::{Distribution, Plan, Points};
use crate::analysis::iso2631::{boundary_ms2, G_MS2};
use crate::analysis::octave::third_octave_bands;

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
    Family(#[from] super::family::FamilyError),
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

    pub fn precision(&self) -> &'static str {
        match self {
            Backend::Cpu => "f64",
            Backend::Gpu {
                precision: Precision::F64,
                ..
            } => "f64",
            Backend::Gpu {
                precision: Precision::F32,
                ..
            } => "f32",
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

/// The metric specification of a plan (frequency grid, PSD scales, ISO bands).
pub fn metric_spec(plan: &Plan) -> MetricSpec {
    let v = &plan.family.vehicle;
    let tau = v.flight.tau_dynamic_s;
    let n = plan.family.system(&plan.family.nominal()).n();
    let m = &plan.metrics;
    let ride = m.ride.then(|| {
        let scales = plan.family.output_scales();
        let psd_scale: Vec<f64> = scales.iter().map(|s| 2.0 * tau * s * s).collect();
        let bands: Vec<(f64, f64, f64)> = third_octave_bands(1.0, 80.0)
            .iter()
            .filter(|b| b.lo_hz >= m.f_min_hz && b.hi_hz <= m.f_max_hz * (1.0 + 1e-9))
            .filter_map(|b| {
                boundary_ms2(m.boundary, m.exposure, b.centre_hz)
                    .map(|a| (b.lo_hz, b.hi_hz, a / G_MS2))
            })
            .collect();
        RideSpec::new(
            m.f_min_hz,
            m.f_max_hz,
            m.frequencies,
            2.0 * PI * tau,
            psd_scale,
            plan.family.stations.len(),
            &bands,
        )
        .expect("validated plan gives a valid ride spec")
    });
    MetricSpec {
        eigenvalues: m.eigenvalues || matches!(plan.points, Points::Samples(_)),
        ride,
        max_qr_iterations: if m.max_qr_iterations > 0 {
            m.max_qr_iterations
        } else {
            30 * n as u32
        },
    }
}

/// Output column names: swept parameters, then metrics named after the outputs.
pub fn column_names(plan: &Plan, layout: &RecordLayout) -> (Vec<String>, Vec<String>) {
    let outputs = plan.family.output_names();
    let stations: Vec<String> = plan
        .family
        .stations
        .iter()
        .map(|s| s.name.clone())
        .collect();
    let metrics = layout
        .columns
        .iter()
        .map(|c| {
            let idx = |p: &str| c.strip_prefix(p).and_then(|i| i.parse::<usize>().ok());
            if let Some(i) = idx("rms_") {
                format!("rms_{}", outputs[i])
            } else if let Some(i) = idx("peak_psd_") {
                format!("peak_psd_g2_per_hz_{}", stations[i])
            } else if let Some(i) = idx("peak_freq_hz_") {
                format!("peak_freq_hz_{}", stations[i])
            } else if let Some(i) = idx("iso_margin_") {
                format!("iso_margin_{}", stations[i])
            } else {
                c.clone()
            }
        })
        .collect();
    (plan.family.names.clone(), metrics)
}

/// Grid axes in the metric module's form.
pub fn grid_axes(plan: &Plan) -> Vec<GridAxis> {
    match &plan.points {
        Points::Grid(axes) => axes
            .iter()
            .map(|a| GridAxis {
                param: a.param,
                lo: a.lo,
                hi: a.hi,
                steps: a.steps,
                log: a.log,
            })
            .collect(),
        Points::Samples(_) => Vec::new(),
    }
}

/// Draw samples `first .. first + count` (row-major, one row of P values each).
pub fn draw_samples(dists: &[Distribution], seed: u64, first: u64, count: u64, out: &mut Vec<f64>) {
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
                        .expect("sigma > 0")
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
}

/// Everything a run produced besides the streamed records.
pub struct RunStats {
    pub evaluated: u64,
    pub stable: u64,
    pub unconverged: u64,
    pub elapsed_s: f64,
    pub interrupted: bool,
    /// Point with the largest spectral abscissa: (index, params, abscissa).
    pub worst: Option<(u64, Vec<f64>, f64)>,
    /// Worst-over-the-other-axes value of each map metric on the first two axes.
    pub maps: Vec<(String, Vec<f64>)>,
    /// Monte Carlo: (spectral abscissa, rms c.g.) per sample, up to a cap.
    pub histograms: Vec<(String, Vec<f64>)>,
    /// Monte Carlo: eigenvalues of the first samples, for the pole cloud.
    pub poles: Vec<(f64, f64)>,
    /// Records of the verification points: (index, params, record).
    pub verify: Vec<(u64, Vec<f64>, Vec<f64>)>,
}

/// Where the records go as they are computed.
pub trait RecordSink {
    /// `params`: count × P, `records`: count × layout.len().
    fn write(&mut self, first: u64, params: &[f64], records: &[f64]) -> std::io::Result<()>;
}

/// Metrics drawn as maps (grids) or histograms (samples), when present.
pub const MAP_METRICS: [&str; 4] = [
    "spectral_abscissa",
    "min_damping",
    "rms_accel_g_cg",
    "iso_margin_cg",
];
const MAX_MAP_CELLS: u64 = 1 << 24;
const MAX_HISTOGRAM: usize = 2_000_000;
const MAX_POLE_SAMPLES: usize = 20_000;

/// Run the plan through `backend`, streaming records to `sink`.
pub fn execute(
    plan: &Plan,
    sys: &ParametricSystem,
    spec: &MetricSpec,
    backend: &mut Backend,
    sink: &mut dyn RecordSink,
    verify: usize,
    stop: Arc<AtomicBool>,
    progress: &indicatif::ProgressBar,
) -> Result<RunStats, RunError> {
    let layout = RecordLayout::new(sys.n_states, sys.n_outputs, spec);
    let (_, metric_names) = column_names(plan, &layout);
    let stride = layout.len();
    let total = plan.count();
    let np = sys.vars.len();
    let axes = grid_axes(plan);
    let nominal = plan.family.nominal();
    let chunk: u64 = if spec.ride.is_some() {
        1 << 16
    } else {
        1 << 18
    };
    let chunk = chunk.min(total.max(1));

    let map_idx: Vec<(usize, &str)> = MAP_METRICS
        .iter()
        .filter_map(|m| metric_names.iter().position(|c| c == m).map(|i| (i, *m)))
        .collect();
    let (mx, my) = match axes.as_slice() {
        [a, b, ..] => (a.steps as u64, b.steps as u64),
        [a] => (a.steps as u64, 1),
        [] => (0, 0),
    };
    let do_maps = !axes.is_empty() && mx * my <= MAX_MAP_CELLS;
    let mut maps: Vec<(String, Vec<f64>)> = if do_maps {
        map_idx
            .iter()
            .map(|(_, m)| (m.to_string(), vec![f64::NAN; (mx * my) as usize]))
            .collect()
    } else {
        Vec::new()
    };
    let samples = match &plan.points {
        Points::Samples(s) => Some(s),
        Points::Grid(_) => None,
    };
    let mut histograms: Vec<(String, Vec<f64>)> = if samples.is_some() {
        map_idx
            .iter()
            .map(|(_, m)| (m.to_string(), Vec::new()))
            .collect()
    } else {
        Vec::new()
    };
    let mut poles = Vec::new();
    let mut verify_idx: Vec<u64> = {
        let mut rng = ChaCha8Rng::seed_from_u64(0x5EED);
        let mut v: Vec<u64> = (0..verify)
            .map(|_| rng.random_range(0..total.max(1)))
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    };
    verify_idx.reverse(); // pop from the back in increasing order
    let mut verify_out = Vec::new();

    let started = Instant::now();
    let mut stats = RunStats {
        evaluated: 0,
        stable: 0,
        unconverged: 0,
        elapsed_s: 0.0,
        interrupted: false,
        worst: None,
        maps: Vec::new(),
        histograms: Vec::new(),
        poles: Vec::new(),
        verify: Vec::new(),
    };
    let mut params = Vec::new();
    let mut records = Vec::new();
    let mut first = 0u64;
    while first < total {
        if stop.load(Ordering::SeqCst) {
            stats.interrupted = true;
            break;
        }
        let count = chunk.min(total - first);
        // Parameters of the chunk: drawn for samples, expanded on the CPU for the
        // record files only (the backends form grid points themselves).
        match samples {
            Some(s) => draw_samples(&s.distributions, s.seed, first, count, &mut params),
            None => {
                params.resize((count as usize) * np, 0.0);
                for (j, row) in params
                    .chunks_mut(np.max(1))
                    .enumerate()
                    .take(count as usize)
                {
                    super::metrics::grid_point(&axes, &nominal, first + j as u64, row);
                }
            }
        }
        records.resize(count as usize * stride, 0.0);
        let points = match samples {
            Some(_) => PointSet::Samples { params: &params },
            None => PointSet::Grid {
                axes: &axes,
                nominal: &nominal,
                first,
                count,
            },
        };
        backend.evaluate(sys, spec, &points, &mut records)?;
        sink.write(first, &params, &records)
            .map_err(|e| SweepError::InvalidPoints(format!("writing records failed: {e}")))?;

        for (j, rec) in records.chunks(stride).enumerate() {
            let i = first + j as u64;
            let a = rec[RecordLayout::SPECTRAL_ABSCISSA];
            if rec[RecordLayout::STABLE] == 1.0 {
                stats.stable += 1;
            }
            if rec[RecordLayout::CONVERGED] != 1.0 {
                stats.unconverged += 1;
            }
            if stats.worst.as_ref().is_none_or(|w| a > w.2) {
                stats.worst = Some((i, params[j * np..(j + 1) * np].to_vec(), a));
            }
            if do_maps {
                let cell = (i % (mx * my)) as usize;
                for ((col, _), (_, grid)) in map_idx.iter().zip(maps.iter_mut()) {
                    let x = rec[*col];
                    if !x.is_nan() && (grid[cell].is_nan() || x > grid[cell]) {
                        grid[cell] = x;
                    }
                }
            }
            for ((col, _), (_, h)) in map_idx.iter().zip(histograms.iter_mut()) {
                if h.len() < MAX_HISTOGRAM && !rec[*col].is_nan() {
                    h.push(rec[*col]);
                }
            }
            if samples.is_some() && (i as usize) < MAX_POLE_SAMPLES {
                if let Some(e) = layout.eigenvalues {
                    for k in 0..layout.n_states {
                        poles.push((rec[e + 2 * k], rec[e + 2 * k + 1]));
                    }
                }
            }
            while verify_idx.last() == Some(&i) {
                verify_idx.pop();
                verify_out.push((i, params[j * np..(j + 1) * np].to_vec(), rec.to_vec()));
            }
        }
        stats.evaluated += count;
        progress.inc(count);
        first += count;
    }
    stats.elapsed_s = started.elapsed().as_secs_f64();
    stats.maps = maps;
    stats.histograms = histograms;
    stats.poles = poles;
    stats.verify = verify_out;
    Ok(stats)
}

/// Wilson score interval for a binomial proportion k/n at normal quantile z.
pub fn wilson_interval(k: u64, n: u64, z: f64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let n = n as f64;
    let p = k as f64 / n;
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_a_tabulated_case() {
        // 10 of 100 at z = 1.96: centre 0.11480, half-width 0.05957 (worked by hand).
        let (lo, hi) = wilson_interval(10, 100, 1.959964);
        assert!(
            (lo - 0.0552).abs() < 5e-4 && (hi - 0.1744).abs() < 5e-4,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson_interval(0, 1000, 1.959964);
        assert_eq!(lo, 0.0);
        assert!(hi > 0.0 && hi < 0.005);
    }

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
        draw_samples(&d, 7, 0, 200_000, &mut all);
        let mut part = Vec::new();
        draw_samples(&d, 7, 123_457, 70_000, &mut part);
        assert_eq!(&all[123_457 * 2..(123_457 + 70_000) * 2], &part[..]);
    }
}
