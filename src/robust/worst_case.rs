//! The worst point of a sweep file's box: the largest spectral abscissa (or the
//! worst ISO 2631 margin) over every combination of the axes' ranges, not just
//! over the grid's nodes.
//!
//! A grid sweep's worst node is only as good as its spacing. Here a coarse grid
//! (by default 32 nodes per axis, fewer when the axes are many, at most
//! [`WorstCaseOptions::max_points`] in all) is evaluated through the sweep
//! backend ([`Backend::evaluate`]: GPU or CPU), the best few local maxima of
//! the grid (then the best other nodes; never two grid neighbours) seed a
//! Nelder–Mead search (argmin) each, and each search maximises the metric with
//! the CPU f64 model:
//!
//! ```text
//!     spectral_abscissa(p) = max_i Re λ_i(A(p))          (Family::system, Schur; 1/τ_D)
//!     iso_margin(p)        = max_seats max_bands rms_band / ISO limit   (CPU sweep reference)
//! ```
//!
//! The search runs in unit-box coordinates u ∈ [0, 1]^d, x_k = lo_k + (hi_k − lo_k)
//! u_k (log axes: x_k = lo_k (hi_k/lo_k)^{u_k}); it minimises
//! −f(x(clamp(u))) + ‖u − clamp(u)‖², so the objective is defined everywhere,
//! constant-plus-penalty outside the box, and the answer (clamped) always lies in
//! the box, including on its faces and corners where worst cases often are. The
//! initial simplex is the seed and one coarse-grid cell along each axis. A point
//! the model cannot judge (non-finite matrix, no Schur convergence) costs +∞, as
//! does an unstable point for `iso_margin` (an unstable vehicle has no ride; the
//! result says how many coarse nodes were unstable). The answer is the best of
//! the refined points and the seeds re-evaluated on the CPU, so it is never worse
//! than the best seed.
use argmin::core::{CostFunction, Executor, State};
use argmin::solver::neldermead::NelderMead;

use crate::eval::cpu::evaluate_cpu;
use crate::eval::metrics::{GridAxis, MetricSpec, PointSet, RecordLayout};
use crate::family::parametric::ParametricSystem;
use crate::family::Family;
use crate::robust::{dominant_eigenvalue, RobustError};
use crate::sweep::plan::{Plan, Points};
use crate::sweep::run::Backend;
use crate::sweep::spec::{grid_axes, try_metric_spec};

/// What is maximised over the box.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WorstMetric {
    /// max Re λ (1/τ_D); ≥ 0 means unstable.
    SpectralAbscissa,
    /// Worst seat's worst one-third-octave band rms over its ISO 2631:1978
    /// boundary (dimensionless; > 1 exceeds the boundary), stable points only.
    IsoMargin,
}

impl WorstMetric {
    pub fn name(self) -> &'static str {
        match self {
            WorstMetric::SpectralAbscissa => "spectral_abscissa",
            WorstMetric::IsoMargin => "iso_margin",
        }
    }
    pub fn unit(self) -> &'static str {
        match self {
            WorstMetric::SpectralAbscissa => "1/tau_D",
            WorstMetric::IsoMargin => "x ISO boundary",
        }
    }
}

/// The search's sizes.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct WorstCaseOptions {
    /// Coarse nodes per axis (reduced until the grid fits `max_points`).
    pub steps: u32,
    /// Most coarse nodes in all.
    pub max_points: u64,
    /// Nelder–Mead searches (seeds).
    pub seeds: usize,
    /// Iterations per search.
    pub max_iters: u64,
}

impl Default for WorstCaseOptions {
    fn default() -> Self {
        WorstCaseOptions {
            steps: 32,
            max_points: 1 << 20,
            seeds: 4,
            max_iters: 400,
        }
    }
}

/// One local search.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Refinement {
    /// Seed parameters (the plan's order) and the metric there (CPU).
    pub start: Vec<f64>,
    pub start_value: f64,
    /// Best point found and its value (CPU).
    pub end: Vec<f64>,
    pub value: f64,
    pub iterations: u64,
}

/// The worst point of the box.
#[derive(Clone, Debug, serde::Serialize)]
pub struct WorstCase {
    pub metric: WorstMetric,
    /// Swept parameter names (the plan's order) and the box [lo, hi] of each.
    pub names: Vec<String>,
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
    /// The worst point, its value (CPU f64), whether it is unstable, and its
    /// spectral abscissa (1/τ_D).
    pub params: Vec<f64>,
    pub value: f64,
    pub unstable: bool,
    pub spectral_abscissa: f64,
    /// For `iso_margin`: the seat where it is attained.
    pub station: Option<String>,
    /// Coarse grid: nodes per axis, node count, best node value (backend) and
    /// its parameters, unstable and unjudgeable (unconverged) node counts.
    pub coarse_steps: Vec<u32>,
    pub coarse_points: u64,
    pub coarse_best: f64,
    pub coarse_best_params: Vec<f64>,
    pub coarse_unstable: u64,
    pub coarse_unconverged: u64,
    pub refinements: Vec<Refinement>,
}

/// The metric at one point with the CPU model, and the seat index for iso.
struct Evaluator<'a> {
    family: &'a Family,
    sys: &'a ParametricSystem,
    spec: &'a MetricSpec,
    layout: RecordLayout,
    metric: WorstMetric,
}

impl Evaluator<'_> {
    /// f(p), or None when it does not exist (unjudgeable; unstable for iso).
    fn value(&self, p: &[f64]) -> Option<(f64, Option<usize>)> {
        match self.metric {
            WorstMetric::SpectralAbscissa => {
                dominant_eigenvalue(&self.family.state_matrix(p)).map(|z| (z.re, None))
            }
            WorstMetric::IsoMargin => {
                let mut rec = vec![0.0; self.layout.len()];
                evaluate_cpu(
                    self.sys,
                    self.spec,
                    &PointSet::Samples { params: p },
                    &mut rec,
                )
                .ok()?;
                iso_of(&self.layout, &rec)
            }
        }
    }
}

/// Worst seat's iso margin of a record, and the seat; None if absent.
fn iso_of(layout: &RecordLayout, rec: &[f64]) -> Option<(f64, Option<usize>)> {
    let off = layout.iso_margin?;
    (0..layout.n_accel)
        .map(|i| (rec[off + i], i))
        .filter(|(v, _)| !v.is_nan())
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(v, i)| (v, Some(i)))
}

/// Box coordinates: u ∈ [0, 1] per free axis → parameter vector.
struct BoxMap<'a> {
    axes: &'a [GridAxis],
    nominal: &'a [f64],
    /// Axes that vary (more than one coarse node and lo ≠ hi).
    free: Vec<usize>,
}

impl BoxMap<'_> {
    fn point(&self, u: &[f64]) -> Vec<f64> {
        let mut p = self.nominal.to_vec();
        for a in self.axes {
            p[a.param] = a.lo;
        }
        for (&k, &t) in self.free.iter().zip(u) {
            let a = &self.axes[k];
            let t = t.clamp(0.0, 1.0);
            p[a.param] = if a.log {
                a.lo * (a.hi / a.lo).powf(t)
            } else {
                a.lo + (a.hi - a.lo) * t
            };
            // Land exactly on the faces.
            if t == 0.0 {
                p[a.param] = a.lo;
            } else if t == 1.0 {
                p[a.param] = a.hi;
            }
        }
        p
    }
}

struct Problem<'a> {
    eval: &'a Evaluator<'a>,
    map: &'a BoxMap<'a>,
}

impl CostFunction for Problem<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, u: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        let outside: f64 = u
            .iter()
            .map(|t| (t - t.clamp(0.0, 1.0)).powi(2))
            .sum::<f64>();
        Ok(match self.eval.value(&self.map.point(u)) {
            Some((v, _)) => -v + outside,
            None => f64::INFINITY,
        })
    }
}

/// Coarse nodes per axis: `steps` (1 for a fixed axis), reduced until the
/// product fits `max_points`.
fn coarse_steps(axes: &[GridAxis], opts: &WorstCaseOptions) -> Vec<u32> {
    let varying = |a: &GridAxis| a.steps > 1 && a.lo != a.hi;
    let mut per = opts.steps.max(2);
    let d = axes.iter().filter(|a| varying(a)).count() as u32;
    while per > 2 && (per as f64).powi(d as i32) > opts.max_points as f64 {
        per -= 1;
    }
    axes.iter()
        .map(|a| if varying(a) { per } else { 1 })
        .collect()
}

/// The worst point of `plan`'s box (module doc). `backend` evaluates the
/// coarse grid; the refinement is on the CPU.
pub fn worst_case(
    plan: &Plan,
    metric: WorstMetric,
    backend: &mut Backend,
    opts: &WorstCaseOptions,
) -> Result<WorstCase, RobustError> {
    let (plan, spec) = worst_case_plan(plan, metric, opts)?;
    let family = &plan.family;
    let sys = family.parametric()?;
    let layout = RecordLayout::new(sys.n_states, sys.n_outputs, &spec);
    let nominal = family.nominal();
    let mut axes = grid_axes(&plan);
    let steps = coarse_steps(&axes, opts);
    for (a, &s) in axes.iter_mut().zip(&steps) {
        a.steps = s;
    }
    let total = coarse_total(&plan, &steps, opts)?;
    let coarse = CoarseGrid::evaluate(
        backend, &sys, &spec, &layout, &axes, &nominal, total, metric,
    )?;
    let order = ranked_nodes(&coarse.values, metric)?;
    let best_idx = order[0];
    let mut coarse_best_params = vec![0.0; nominal.len()];
    crate::eval::metrics::grid_point(&axes, &nominal, best_idx as u64, &mut coarse_best_params);
    let seeds = seed_nodes(&coarse.values, &order, &steps, opts.seeds);

    let eval = Evaluator {
        family,
        sys: &sys,
        spec: &spec,
        layout: layout.clone(),
        metric,
    };
    let free: Vec<usize> = (0..axes.len()).filter(|&k| steps[k] > 1).collect();
    let map = BoxMap {
        axes: &axes,
        nominal: &nominal,
        free: free.clone(),
    };
    let mut refinements = Vec::new();
    let mut best: Option<Judged> = None;
    for seed in &seeds {
        refinements.push(refine_seed(&eval, &map, &steps, seed, opts, &mut best)?);
    }
    let Some((params, value, seat)) = best else {
        return Err(RobustError::BadInput(format!(
            "the CPU model could not evaluate the {} at any seed",
            metric.name()
        )));
    };
    let abscissa = dominant_eigenvalue(&family.state_matrix(&params)).map_or(f64::NAN, |z| z.re);
    let names: Vec<String> = axes.iter().map(|a| family.names[a.param].clone()).collect();
    let pick = |p: &[f64]| axes.iter().map(|a| p[a.param]).collect::<Vec<f64>>();
    Ok(WorstCase {
        metric,
        names,
        lo: axes.iter().map(|a| a.lo).collect(),
        hi: axes.iter().map(|a| a.hi).collect(),
        params: pick(&params),
        value,
        unstable: !(abscissa < 0.0),
        spectral_abscissa: abscissa,
        station: seat.and_then(|i| family.judged().ok().map(|j| j.names[i].clone())),
        coarse_steps: steps,
        coarse_points: total,
        coarse_best: coarse.values[best_idx],
        coarse_best_params: pick(&coarse_best_params),
        coarse_unstable: coarse.unstable,
        coarse_unconverged: coarse.unconverged,
        refinements: refinements
            .into_iter()
            .map(|r| Refinement {
                start: pick(&r.start),
                end: pick(&r.end),
                ..r
            })
            .collect(),
    })
}

/// Check the request and prepare its plan: a grid sweep file, sizes that make
/// a search, and the metric (ride metrics only for `iso_margin`) computable.
fn worst_case_plan(
    plan: &Plan,
    metric: WorstMetric,
    opts: &WorstCaseOptions,
) -> Result<(Plan, MetricSpec), RobustError> {
    if !matches!(plan.points, Points::Grid(_)) {
        return Err(RobustError::BadInput(format!(
            "{}: worst-case needs a grid sweep file ([[axis]] entries define the box); this one draws [samples]",
            plan.source
        )));
    }
    if opts.steps < 2 || opts.seeds == 0 || opts.max_iters == 0 || opts.max_points < 4 {
        return Err(RobustError::BadInput(format!(
            "worst-case needs at least 2 nodes per axis, 1 seed, 1 iteration and 4 points (got {} nodes, {} seeds, {} iterations, {} points)",
            opts.steps, opts.seeds, opts.max_iters, opts.max_points
        )));
    }
    let mut plan = plan.clone();
    plan.metrics.ride = metric == WorstMetric::IsoMargin;
    plan.metrics.eigenvalues = false;
    let spec = try_metric_spec(&plan)
        .map_err(|e| RobustError::BadInput(format!("{}: {e}", plan.source)))?;
    if metric == WorstMetric::IsoMargin && !spec.ride.as_ref().is_some_and(|r| r.has_judged_bands())
    {
        return Err(RobustError::BadInput(format!(
            "{}: no ISO 2631 band is judged within the sweep's [metrics] f_min_hz..f_max_hz (the 1978 boundaries span 1-80 Hz), so iso_margin does not exist; widen the range or use --metric spectral_abscissa",
            plan.source
        )));
    }
    Ok((plan, spec))
}

/// The coarse grid's node count, an error when it exceeds the cap.
fn coarse_total(plan: &Plan, steps: &[u32], opts: &WorstCaseOptions) -> Result<u64, RobustError> {
    steps
        .iter()
        .try_fold(1u64, |acc, &s| acc.checked_mul(u64::from(s)))
        .filter(|&t| t <= opts.max_points)
        .ok_or_else(|| {
            RobustError::BadInput(format!(
                "{}: {} varying axes need at least 2^{} coarse nodes, more than the cap of {}; sweep fewer parameters together",
                plan.source,
                steps.iter().filter(|&&s| s > 1).count(),
                steps.iter().filter(|&&s| s > 1).count(),
                opts.max_points
            ))
        })
}

/// The metric at every coarse node (NaN where it does not exist) and the
/// unstable and unjudgeable node counts.
struct CoarseGrid {
    values: Vec<f64>,
    unstable: u64,
    unconverged: u64,
}

impl CoarseGrid {
    /// Evaluate the coarse grid through the backend, 2^16 nodes a call.
    #[allow(clippy::too_many_arguments)]
    fn evaluate(
        backend: &mut Backend,
        sys: &ParametricSystem,
        spec: &MetricSpec,
        layout: &RecordLayout,
        axes: &[GridAxis],
        nominal: &[f64],
        total: u64,
        metric: WorstMetric,
    ) -> Result<CoarseGrid, RobustError> {
        let stride = layout.len();
        let mut values = vec![f64::NAN; total as usize];
        let (mut unstable, mut unconverged) = (0u64, 0u64);
        let chunk: u64 = 1 << 16;
        let mut rec = Vec::new();
        let mut first = 0u64;
        while first < total {
            let count = chunk.min(total - first);
            rec.resize(count as usize * stride, 0.0);
            let points = PointSet::Grid {
                axes,
                nominal,
                first,
                count,
            };
            backend.evaluate(sys, spec, &points, &mut rec)?;
            for (j, r) in rec.chunks(stride).enumerate() {
                let converged = r[RecordLayout::CONVERGED] == 1.0;
                if !converged {
                    unconverged += 1;
                    continue;
                }
                if r[RecordLayout::STABLE] != 1.0 {
                    unstable += 1;
                }
                values[(first as usize) + j] = match metric {
                    WorstMetric::SpectralAbscissa => r[RecordLayout::SPECTRAL_ABSCISSA],
                    WorstMetric::IsoMargin => iso_of(layout, r).map_or(f64::NAN, |x| x.0),
                };
            }
            first += count;
        }
        Ok(CoarseGrid {
            values,
            unstable,
            unconverged,
        })
    }
}

/// The judged coarse nodes, best first; an error when there is none.
fn ranked_nodes(values: &[f64], metric: WorstMetric) -> Result<Vec<usize>, RobustError> {
    let mut order: Vec<usize> = (0..values.len()).filter(|&i| !values[i].is_nan()).collect();
    order.sort_by(|&a, &b| values[b].total_cmp(&values[a]));
    if order.is_empty() {
        return Err(RobustError::BadInput(format!(
            "no node of the coarse grid ({} points) has a {}: every point is unstable or unjudgeable",
            values.len(),
            metric.name()
        )));
    }
    Ok(order)
}

/// Node `i`'s index along each axis (axis 0 varies fastest).
fn multi_index(steps: &[u32], i: usize) -> Vec<i64> {
    let mut rest = i as u64;
    steps
        .iter()
        .map(|&s| {
            let j = rest % u64::from(s);
            rest /= u64::from(s);
            j as i64
        })
        .collect::<Vec<i64>>()
}

/// Seeds: the best strict local maxima of the coarse grid (no neighbour along
/// any axis larger, at least one smaller, beyond rounding: plateaus do not
/// count), then the best other nodes; no two seeds grid neighbours. `order`
/// holds the judged nodes, best first.
fn seed_nodes(values: &[f64], order: &[usize], steps: &[u32], n_seeds: usize) -> Vec<Vec<i64>> {
    let strides: Vec<u64> = steps
        .iter()
        .scan(1u64, |acc, &s| {
            let here = *acc;
            *acc *= u64::from(s);
            Some(here)
        })
        .collect();
    let is_local_max = |i: usize| {
        let m = multi_index(steps, i);
        let v = values[i];
        let tol = 1e-9 * v.abs().max(1.0);
        let (mut larger, mut smaller) = (false, false);
        for k in 0..steps.len() {
            for d in [-1i64, 1] {
                let j = m[k] + d;
                if j < 0 || j >= i64::from(steps[k]) {
                    continue;
                }
                let other = values[(i as i64 + d * strides[k] as i64) as usize];
                larger |= other > v + tol;
                smaller |= other < v - tol || other.is_nan();
            }
        }
        !larger && smaller
    };
    let (maxima, rest): (Vec<usize>, Vec<usize>) = order.iter().partition(|&&i| is_local_max(i));
    let mut seeds: Vec<Vec<i64>> = Vec::new();
    for &i in maxima.iter().chain(&rest) {
        if seeds.len() >= n_seeds {
            break;
        }
        let m = multi_index(steps, i);
        let near = seeds
            .iter()
            .any(|s| s.iter().zip(&m).all(|(a, b)| (a - b).abs() <= 1));
        if !near {
            seeds.push(m);
        }
    }
    seeds
}

/// A judged point: parameters, metric value, seat (for iso).
type Judged = (Vec<f64>, f64, Option<usize>);

/// Keep `p` as the worst point when its value exists and beats `best`.
fn consider(best: &mut Option<Judged>, p: Vec<f64>, v: Option<(f64, Option<usize>)>) {
    if let Some((v, seat)) = v {
        if best.as_ref().is_none_or(|b| v > b.1) {
            *best = Some((p, v, seat));
        }
    }
}

/// One Nelder–Mead search from a coarse node (unit-box coordinates; the
/// simplex one coarse cell along each free axis); its start and end are
/// offered to `best`.
fn refine_seed(
    eval: &Evaluator,
    map: &BoxMap,
    steps: &[u32],
    seed: &[i64],
    opts: &WorstCaseOptions,
    best: &mut Option<Judged>,
) -> Result<Refinement, RobustError> {
    let free = &map.free;
    let u0: Vec<f64> = free
        .iter()
        .map(|&k| seed[k] as f64 / f64::from(steps[k] - 1))
        .collect();
    let start = map.point(&u0);
    let start_value = eval.value(&start);
    consider(best, start.clone(), start_value);
    let (end, value, iterations) = if free.is_empty() {
        (start.clone(), start_value, 0)
    } else {
        let mut simplex = vec![u0.clone()];
        for (i, &k) in free.iter().enumerate() {
            let h = 1.0 / f64::from(steps[k] - 1);
            let mut u = u0.clone();
            u[i] += if u[i] + h <= 1.0 { h } else { -h };
            simplex.push(u);
        }
        let solver = NelderMead::new(simplex)
            .with_sd_tolerance(1e-12)
            .map_err(|e| RobustError::Optimiser(e.to_string()))?;
        let res = Executor::new(Problem { eval, map }, solver)
            .configure(|s| s.max_iters(opts.max_iters))
            .run()
            .map_err(|e| RobustError::Optimiser(e.to_string()))?;
        let state = res.state();
        let u = state.get_best_param().cloned().unwrap_or(u0);
        let end = map.point(&u);
        let value = eval.value(&end);
        (end, value, state.get_iter())
    };
    consider(best, end.clone(), value);
    Ok(Refinement {
        start,
        start_value: start_value.map_or(f64::NAN, |x| x.0),
        end,
        value: value.map_or(f64::NAN, |x| x.0),
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coarse_steps_fit_the_cap() {
        let a = |steps| GridAxis {
            param: 0,
            lo: 0.0,
            hi: 1.0,
            steps,
            log: false,
        };
        let opts = WorstCaseOptions::default();
        assert_eq!(coarse_steps(&[a(512), a(512)], &opts), vec![32, 32]);
        assert_eq!(coarse_steps(&[a(512), a(1)], &opts), vec![32, 1]);
        let five = coarse_steps(&[a(9), a(9), a(9), a(9), a(9)], &opts);
        let total: u64 = five.iter().map(|&s| s as u64).product();
        assert!(total <= opts.max_points && five[0] >= 15, "{five:?}");
    }
}
