//! Certified robust stability over a whole box of parameters, and the certified
//! robust stability margin: the largest factor k for which the box scaled by k
//! about the nominal is stable for every point, as an interval [lower, upper].
//!
//! Grids, Monte Carlo and `worst_case` find trouble; this proves its absence.
//! Coordinates: axis i of the box spans [p̄_i − a_i, p̄_i + b_i] (a_i, b_i ≥ 0,
//! the nominal p̄ inside), and a point's **scale** is
//!
//! ```text
//!   ν(p) = max_i ν_i(p_i),   ν_i = (p_i − p̄_i)/b_i above the nominal, (p̄_i − p_i)/a_i below,
//! ```
//!
//! so the box scaled by k is {ν ≤ k}, and the margin is k* = inf{ν(p) : A(p) not Hurwitz}.
//!
//! **Branch and bound**, best first, over the region {ν ≤ K} (K = `max_scale`):
//! the open sub-box of smallest inner scale d(B) = min_{p∈B} ν(p) is taken next
//! (a batch of them at a time: the batch's vertex checks run in one backend
//! call, on the GPU or the CPU twin). Each is
//!
//! - **proven** by the common-Lyapunov vertex test of [`crate::robust::subbox`] (sound
//!   with rounding; P from the sub-box centre), or, where the characteristic
//!   polynomial is multi-affine in the parameters, by the coefficient hull and
//!   Kharitonov's theorem of [`crate::robust::kharitonov`] (exact for interval
//!   polynomials, where a common quadratic Lyapunov function is weak near a
//!   Hopf crossing), and dropped; or
//! - **split** in two along its widest axis (widths relative to a_i + b_i),
//!   after the eigenvalues at its centre and at its first failing vertex are
//!   checked by the CPU reference: an unstable one is a counterexample.
//!
//! A counterexample x is confirmed by the reference model (direct assembly,
//! nalgebra Schur: max Re λ > 1e-10 · max(1, ‖A‖_F)) and moved in along the ray
//! from the nominal by bisection to the smallest confirmed scale; the upper bound
//! U is the least confirmed ν (the best is improved by Nelder–Mead over the
//! ray's direction). Sub-boxes with d ≥ U cannot lower the margin and are
//! pruned; a sub-box taken from the queue is first clipped to the box scaled by
//! the current target t (U·(1 − width), at least 1 while U > 1), since no
//! point beyond t is needed for the answer. The lower bound is
//! L = min(U, t, min d over the open sub-boxes): every point with ν < L lies in
//! a proven sub-box. The search stops when
//! U − L ≤ width · U and the question "stable on the box itself (k = 1)?" is
//! decided (L ≥ 1 or U ≤ 1), or at the time or sub-box limit with the interval
//! reached so far (anytime). Without a counterexample in the region, the upper
//! bound is absent and K stands in for U: a sub-box with d ≥ K(1 − width) that
//! fails is not split but kept open (back in the queue if a counterexample
//! turns up), so the search ends with L ≥ K(1 − width) even when the margin
//! is K exactly (boxes touching the boundary can never be proven), and with
//! L = K when every box is proven.
use std::cmp::Ordering;
use std::collections::BinaryHeap;
use std::time::{Duration, Instant};

use argmin::core::{CostFunction, Executor, State};
use argmin::solver::neldermead::NelderMead;
use nalgebra::{Complex, DMatrix};
use rayon::prelude::*;

use crate::family::{FamilyError, Scope};
use crate::robust::margins::{margin_along_at, value_at, Direction, MarginOptions};
use crate::robust::subbox::{
    first_failing_vertex, lyapunov_certificate, CertSystem, SubBox, VertexJob, MAX_FREE_AXES,
};
use crate::robust::{dominant_eigenvalue, kharitonov, RobustError};
use crate::sweep::plan::{Plan, Points};
use rand::{Rng, SeedableRng};

/// One axis of the box: the parameter (index into the family's parameters), its
/// nominal and its extents below and above it at scale 1.
#[derive(Clone, Debug, serde::Serialize)]
pub struct BoxAxis {
    pub name: String,
    pub param: usize,
    pub nominal: f64,
    pub below: f64,
    pub above: f64,
}

/// The question: a multi-affine family, its nominal, the box's axes.
pub struct CertifyProblem<'a> {
    pub sys: CertSystem,
    /// Every parameter of the family at its nominal value (fixed ones stay there).
    pub nominal: Vec<f64>,
    pub axes: Vec<BoxAxis>,
    /// The reference state matrix at a parameter vector (direct model assembly),
    /// which confirms counterexamples.
    pub reference: &'a (dyn Fn(&[f64]) -> DMatrix<f64> + Sync),
}

/// The search's settings.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct CertifyOptions {
    /// Relative width (U − L)/U at which the margin is good enough.
    pub width: f64,
    /// Scale K of the searched region (≥ 1).
    pub max_scale: f64,
    /// Wall-clock limit.
    pub time_limit: Option<Duration>,
    /// Most sub-boxes tested.
    pub max_boxes: u64,
    /// Sub-boxes per backend batch.
    pub batch: usize,
    /// Keep the proven sub-boxes (for the partition figure), up to this many.
    pub keep_boxes: usize,
}

impl Default for CertifyOptions {
    fn default() -> Self {
        CertifyOptions {
            width: 1e-3,
            max_scale: 2.0,
            time_limit: None,
            max_boxes: 100_000_000,
            batch: 512,
            keep_boxes: 0,
        }
    }
}

/// Checks the vertices of a batch of sub-boxes: for each, the first failing
/// vertex index (over its free axes) or `None` when all pass.
pub trait VertexBackend {
    fn check(
        &mut self,
        sys: &CertSystem,
        jobs: &[VertexJob],
    ) -> Result<Vec<Option<u64>>, RobustError>;
    fn name(&self) -> String;
    /// Compiles what checking systems like `sys` needs before the search
    /// starts (the GPU's kernel), calling `compiling` first when there is
    /// something to compile; the CPU twin has nothing to compile.
    fn prepare(
        &mut self,
        _sys: &CertSystem,
        _compiling: &mut dyn FnMut(),
    ) -> Result<(), RobustError> {
        Ok(())
    }
}

/// The CPU twin: [`first_failing_vertex`] per box, rayon-parallel.
pub struct CpuVertices;

impl VertexBackend for CpuVertices {
    fn check(
        &mut self,
        sys: &CertSystem,
        jobs: &[VertexJob],
    ) -> Result<Vec<Option<u64>>, RobustError> {
        Ok(jobs
            .par_iter()
            .map(|j| first_failing_vertex(sys, j))
            .collect())
    }
    fn name(&self) -> String {
        "cpu".into()
    }
}

/// A confirmed unstable point.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Counterexample {
    /// Every parameter of the family.
    pub params: Vec<f64>,
    /// Its scale ν.
    pub scale: f64,
    /// The eigenvalue of largest real part there (reference model).
    #[serde(serialize_with = "complex")]
    pub eigenvalue: Complex<f64>,
}

fn complex<S: serde::Serializer>(z: &Complex<f64>, s: S) -> Result<S::Ok, S::Error> {
    use serde::ser::SerializeStruct;
    let mut st = s.serialize_struct("eigenvalue", 2)?;
    st.serialize_field("re", &z.re)?;
    st.serialize_field("im", &z.im)?;
    st.end()
}

/// Sub-box counts.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct BoxCounts {
    /// Proven stable.
    pub proven: u64,
    /// Of those, proven by the coefficient test of [`crate::robust::kharitonov`]
    /// after the Lyapunov test failed (0 where that test does not apply).
    pub proven_by_coefficients: u64,
    /// Split in two.
    pub split: u64,
    /// Left undecided with d < U (they hold the lower bound down).
    pub open: u64,
    /// Dropped because no point in them can lower the margin (d ≥ U).
    pub pruned: u64,
}

/// The answer.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Certificate {
    /// Every point of the box (k = 1) is stable: true (proven), false (a
    /// confirmed counterexample in it), None (undecided at a limit).
    pub stable_for_all: Option<bool>,
    /// Certified margin: lower (proven), upper (counterexample; None when none
    /// was found up to `max_scale`).
    pub lower: f64,
    pub upper: Option<f64>,
    pub counterexample: Option<Counterexample>,
    pub boxes: BoxCounts,
    /// Sub-boxes tested, and per second.
    pub tested: u64,
    pub boxes_per_s: f64,
    pub elapsed_s: f64,
    /// Why the search stopped before the width was reached, if it did.
    pub stopped: Option<String>,
    /// Proven sub-boxes kept for a figure (at most `keep_boxes`).
    #[serde(skip)]
    pub proven_boxes: Vec<SubBox>,
    /// Sub-boxes still open at the end (for a figure, at most `keep_boxes`).
    #[serde(skip)]
    pub open_boxes: Vec<SubBox>,
    pub backend: String,
}

/// A sub-box in the queue, ordered by inner scale (smallest first).
struct Queued {
    d: f64,
    id: u64,
    bx: SubBox,
}
impl PartialEq for Queued {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == Ordering::Equal
    }
}
impl Eq for Queued {}
impl PartialOrd for Queued {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Queued {
    fn cmp(&self, o: &Self) -> Ordering {
        // BinaryHeap is a max-heap: reverse for smallest d first, then oldest.
        o.d.total_cmp(&self.d).then(o.id.cmp(&self.id))
    }
}

/// Progress of the search, for a bar.
#[derive(Clone, Copy, Debug)]
pub struct CertifyProgress {
    /// The backend's kernels are compiling (the search has not started:
    /// the numbers below are the ones it starts from).
    pub compiling_kernels: bool,
    pub lower: f64,
    pub upper: Option<f64>,
    pub tested: u64,
    pub proven: u64,
    pub queued: usize,
}

impl CertifyProblem<'_> {
    /// ν(p) over the box's axes.
    pub fn scale_of(&self, p: &[f64]) -> f64 {
        self.axes
            .iter()
            .map(|a| axis_scale(a, p[a.param]))
            .fold(0.0, f64::max)
    }

    /// d(B) = min ν over the sub-box.
    pub fn inner_scale(&self, b: &SubBox) -> f64 {
        self.axes
            .iter()
            .map(|a| {
                let (lo, hi) = (b.lo[a.param], b.hi[a.param]);
                if lo > a.nominal {
                    axis_scale(a, lo)
                } else if hi < a.nominal {
                    axis_scale(a, hi)
                } else {
                    0.0
                }
            })
            .fold(0.0, f64::max)
    }

    /// The box scaled by k.
    pub fn scaled_box(&self, k: f64) -> SubBox {
        let mut lo = self.nominal.clone();
        let mut hi = self.nominal.clone();
        for a in &self.axes {
            lo[a.param] = a.nominal - k * a.below;
            hi[a.param] = a.nominal + k * a.above;
        }
        SubBox { lo, hi }
    }

    /// max Re λ and that eigenvalue at p by the reference, if judgeable.
    fn reference_eigenvalue(&self, p: &[f64]) -> Option<Complex<f64>> {
        dominant_eigenvalue(&(self.reference)(p))
    }

    /// Whether p is confirmed unstable: max Re λ > 1e-10 · max(1, ‖A‖_F).
    fn confirmed_unstable(&self, p: &[f64]) -> Option<Complex<f64>> {
        let a = (self.reference)(p);
        let z = dominant_eigenvalue(&a)?;
        (z.re > 1e-10 * a.norm().max(1.0)).then_some(z)
    }

    /// A confirmed counterexample at `x` moved in along the ray from the
    /// nominal to the smallest confirmed scale found by 50 bisection steps.
    fn counterexample_on_ray(&self, x: &[f64]) -> Option<Counterexample> {
        let z = self.confirmed_unstable(x)?;
        let at = |t: f64| -> Vec<f64> {
            self.nominal
                .iter()
                .zip(x)
                .map(|(&c, &e)| c + t * (e - c))
                .collect()
        };
        let (mut lo, mut hi, mut best) = (0.0f64, 1.0f64, (x.to_vec(), z));
        for _ in 0..50 {
            let mid = 0.5 * (lo + hi);
            let p = at(mid);
            match self.confirmed_unstable(&p) {
                Some(z) => {
                    hi = mid;
                    best = (p, z);
                }
                None => lo = mid,
            }
        }
        let scale = self.scale_of(&best.0);
        Some(Counterexample {
            params: best.0,
            scale,
            eigenvalue: best.1,
        })
    }
}

/// The ray search behind [`refine_counterexample`]: a direction w (scaled so
/// that ν(p̄ + w) = max |w_i| in box units) → the least confirmed unstable scale
/// along it, found by bisection on [0, t_hi]; +∞ when p̄ + t_hi w is stable.
struct RayProblem<'a, 'b> {
    problem: &'a CertifyProblem<'b>,
    t_hi: f64,
}

impl RayProblem<'_, '_> {
    fn point(&self, w: &[f64], t: f64) -> Vec<f64> {
        let mut p = self.problem.nominal.clone();
        for (a, &wi) in self.problem.axes.iter().zip(w) {
            let extent = if wi >= 0.0 { a.above } else { a.below };
            p[a.param] = a.nominal + t * wi * extent;
        }
        p
    }

    /// (scale, point, eigenvalue) of the crossing along w, if confirmed.
    fn crossing(&self, w: &[f64]) -> Option<Counterexample> {
        let norm = w.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        if !(norm > 0.0 && norm.is_finite()) {
            return None;
        }
        let w: Vec<f64> = w.iter().map(|x| x / norm).collect();
        let hi_p = self.point(&w, self.t_hi);
        let mut best = (hi_p.clone(), self.problem.confirmed_unstable(&hi_p)?);
        let (mut lo, mut hi) = (0.0, self.t_hi);
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            let p = self.point(&w, mid);
            match self.problem.confirmed_unstable(&p) {
                Some(z) => {
                    hi = mid;
                    best = (p, z);
                }
                None => lo = mid,
            }
        }
        Some(Counterexample {
            scale: self.problem.scale_of(&best.0),
            params: best.0,
            eigenvalue: best.1,
        })
    }
}

impl CostFunction for RayProblem<'_, '_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, w: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        Ok(self.crossing(w).map_or(f64::INFINITY, |c| c.scale))
    }
}

/// Lower a confirmed counterexample's scale: Nelder–Mead over the direction of
/// the ray from the nominal (300 iterations), each direction's crossing found
/// by bisection. Returns the best confirmed point (never worse than `c`).
fn refine_counterexample(problem: &CertifyProblem, c: Counterexample) -> Counterexample {
    let w0: Vec<f64> = problem
        .axes
        .iter()
        .map(|a| {
            let d = c.params[a.param] - a.nominal;
            let extent = if d >= 0.0 { a.above } else { a.below };
            if extent > 0.0 {
                d / extent
            } else {
                0.0
            }
        })
        .collect();
    let norm = w0.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    if !(norm > 0.0) {
        return c;
    }
    let w0: Vec<f64> = w0.iter().map(|x| x / norm).collect();
    let mut simplex = vec![w0.clone()];
    for i in 0..w0.len() {
        let mut w = w0.clone();
        w[i] += if w[i] > 0.0 { -0.2 } else { 0.2 };
        simplex.push(w);
    }
    let ray = RayProblem {
        problem,
        t_hi: 1.5 * c.scale,
    };
    let Ok(solver) = NelderMead::new(simplex).with_sd_tolerance(1e-10) else {
        return c;
    };
    let best = Executor::new(ray, solver)
        .configure(|s| s.max_iters(300))
        .run()
        .ok()
        .and_then(|r| r.state().get_best_param().cloned());
    let ray = RayProblem {
        problem,
        t_hi: 1.5 * c.scale,
    };
    match best.and_then(|w| ray.crossing(&w)) {
        Some(r) if r.scale < c.scale => r,
        _ => c,
    }
}

fn axis_scale(a: &BoxAxis, x: f64) -> f64 {
    if x > a.nominal {
        if a.above > 0.0 {
            (x - a.nominal) / a.above
        } else {
            f64::INFINITY
        }
    } else if x < a.nominal {
        if a.below > 0.0 {
            (a.nominal - x) / a.below
        } else {
            f64::INFINITY
        }
    } else {
        0.0
    }
}

/// Clip `b` to the box scaled by `t` (it meets it: d(b) < t).
fn clip(problem: &CertifyProblem, b: &mut SubBox, t: f64) {
    for a in &problem.axes {
        let k = a.param;
        b.lo[k] = b.lo[k].max(a.nominal - t * a.below);
        b.hi[k] = b.hi[k].min(a.nominal + t * a.above);
    }
}

/// Split `b` at the middle of its widest axis (relative to the axis's extent at
/// scale 1); `None` when it cannot be split further.
fn split(problem: &CertifyProblem, b: &SubBox) -> Option<(SubBox, SubBox)> {
    // The axis along which A changes most over the box: ‖∂A/∂z_k‖_F at the
    // centre times the box's width in z_k (axes narrower than 1e-13 of their
    // extent are not split).
    let influence = problem.sys.influence(&b.centre(), &b.lo, &b.hi);
    let (k, _) = problem
        .axes
        .iter()
        .filter(|a| (b.hi[a.param] - b.lo[a.param]) / (a.below + a.above) > 1e-13)
        .map(|a| (a.param, influence[a.param]))
        .max_by(|x, y| x.1.total_cmp(&y.1))?;
    let mid = 0.5 * (b.lo[k] + b.hi[k]);
    if mid <= b.lo[k] || mid >= b.hi[k] {
        return None;
    }
    let mut left = b.clone();
    let mut right = b.clone();
    left.hi[k] = mid;
    right.lo[k] = mid;
    Some((left, right))
}

/// Validate the problem and options.
fn validate(problem: &CertifyProblem, opts: &CertifyOptions) -> Result<(), RobustError> {
    let bad = |m: String| Err(RobustError::BadInput(m));
    if !(opts.width > 0.0 && opts.width < 1.0) {
        return bad(format!(
            "--width {}: the relative width of the margin interval must be in (0, 1), e.g. 1e-3",
            opts.width
        ));
    }
    if !(opts.max_scale >= 1.0 && opts.max_scale.is_finite()) {
        return bad(format!(
            "--max-scale {}: the searched region must contain the box itself (a finite scale ≥ 1), e.g. 2",
            opts.max_scale
        ));
    }
    if problem.axes.is_empty() {
        return bad("the box has no axis that varies".into());
    }
    if problem.axes.len() > MAX_FREE_AXES {
        return bad(format!(
            "{} axes: certify checks the 2^d vertices of every sub-box and takes at most {MAX_FREE_AXES} axes",
            problem.axes.len()
        ));
    }
    for a in &problem.axes {
        if !(a.below >= 0.0 && a.above >= 0.0 && a.below + a.above > 0.0) {
            return bad(format!(
                "{}: the box [{}, {}] must contain the nominal {} and have a width",
                a.name,
                a.nominal - a.below,
                a.nominal + a.above,
                a.nominal
            ));
        }
    }
    let region = problem.scaled_box(opts.max_scale);
    for (k, &(map, _)) in problem.sys.vars.iter().enumerate() {
        if map == crate::family::parametric::VarMap::Reciprocal && !(region.lo[k] > 0.0) {
            let name = problem
                .axes
                .iter()
                .find(|a| a.param == k)
                .map_or(format!("parameter {k}"), |a| a.name.clone());
            return bad(format!(
                "{name} enters as its reciprocal and the region scaled by --max-scale {} reaches {} ≤ 0; lower --max-scale",
                opts.max_scale, region.lo[k]
            ));
        }
    }
    Ok(())
}

/// Lets the backend compile its kernels before the clock starts, the bar
/// told while it compiles and told again, with the search's starting point,
/// when it is done.
fn prepare_backend(
    problem: &CertifyProblem,
    backend: &mut dyn VertexBackend,
    progress: &mut dyn FnMut(&CertifyProgress),
) -> Result<(), RobustError> {
    let starting = |compiling_kernels| CertifyProgress {
        compiling_kernels,
        lower: 0.0,
        upper: None,
        tested: 0,
        proven: 0,
        queued: 0,
    };
    let mut compiled = false;
    backend.prepare(&problem.sys, &mut || {
        compiled = true;
        progress(&starting(true));
    })?;
    if compiled {
        progress(&starting(false));
    }
    Ok(())
}

/// Certify `problem` (module doc). `seeds` are points to try as counterexamples
/// first (e.g. each parameter's own margin); `progress` is called after every batch.
pub fn certify(
    problem: &CertifyProblem,
    opts: &CertifyOptions,
    backend: &mut dyn VertexBackend,
    seeds: &[Vec<f64>],
    progress: &mut dyn FnMut(&CertifyProgress),
) -> Result<Certificate, RobustError> {
    validate(problem, opts)?;
    prepare_backend(problem, backend, progress)?;
    let start = Instant::now();
    let mut cert = Certificate {
        stable_for_all: None,
        lower: 0.0,
        upper: None,
        counterexample: None,
        boxes: BoxCounts::default(),
        tested: 0,
        boxes_per_s: 0.0,
        elapsed_s: 0.0,
        stopped: None,
        proven_boxes: Vec::new(),
        open_boxes: Vec::new(),
        backend: backend.name(),
    };
    if let Some(c) = unstable_nominal(problem)? {
        cert.stable_for_all = Some(false);
        cert.upper = Some(0.0);
        cert.counterexample = Some(c);
        return Ok(cert);
    }
    let k_max = opts.max_scale;
    let region = problem.scaled_box(k_max);
    let mut best: Option<Counterexample> = None;
    offer(
        problem,
        k_max,
        seed_counterexample(problem, &region, seeds),
        &mut best,
    );
    let mut search = Search::new(problem, region, best);
    let coefficients = kharitonov::applies(&problem.sys);
    loop {
        let t = search.target(opts);
        let batch = search.take_batch(problem, t, opts.batch);
        if batch.is_empty() {
            break;
        }
        if let Some(why) = limit_reached(cert.tested, opts, start) {
            cert.stopped = Some(why);
            search.heap.extend(batch);
            break;
        }
        let (centres, verdicts, by_coefficients) =
            check_batch(problem, backend, &batch, coefficients)?;
        cert.tested += batch.len() as u64;
        cert.boxes.proven_by_coefficients += by_coefficients;
        let (to_split, cands) = sort_verdicts(&mut cert, opts, batch, centres, verdicts);
        let found = search.counterexample_among(problem, &cands);
        offer(problem, k_max, found, &mut search.best);
        if search.best.is_some() {
            search.heap.extend(search.retired.drain(..));
        }
        search.split_failed(problem, opts, to_split, &mut cert.boxes);
        progress(&search.progress(k_max, &cert));
    }
    search.finish(&mut cert, opts);
    cert.elapsed_s = start.elapsed().as_secs_f64();
    cert.boxes_per_s = cert.tested as f64 / cert.elapsed_s.max(1e-9);
    Ok(cert)
}

/// The nominal's verdict: `Some` counterexample (at scale 0) when it is not
/// Hurwitz, an error when it cannot be judged.
fn unstable_nominal(problem: &CertifyProblem) -> Result<Option<Counterexample>, RobustError> {
    match problem.reference_eigenvalue(&problem.nominal) {
        Some(z) if z.re < 0.0 => Ok(None),
        Some(z) => Ok(Some(Counterexample {
            params: problem.nominal.clone(),
            scale: 0.0,
            eigenvalue: z,
        })),
        None => Err(RobustError::BadInput(
            "the nominal system cannot be judged (non-finite matrix or no Schur convergence)"
                .into(),
        )),
    }
}

/// Make `c` the best counterexample (refined by [`refine_counterexample`]) when
/// it lies in the region and below the best so far.
fn offer(
    problem: &CertifyProblem,
    k_max: f64,
    c: Option<Counterexample>,
    best: &mut Option<Counterexample>,
) {
    if let Some(c) = c {
        if c.scale <= k_max && best.as_ref().is_none_or(|b| c.scale < b.scale) {
            *best = Some(refine_counterexample(problem, c));
        }
    }
}

/// The least counterexample found from the seeds and, when they are few, the
/// region's vertices (each moved in along its ray from the nominal).
fn seed_counterexample(
    problem: &CertifyProblem,
    region: &SubBox,
    seeds: &[Vec<f64>],
) -> Option<Counterexample> {
    let free: Vec<usize> = problem.axes.iter().map(|a| a.param).collect();
    let mut candidates: Vec<Vec<f64>> = seeds.to_vec();
    if free.len() <= 12 {
        let mut v = problem.nominal.clone();
        for idx in 0..1u64 << free.len() {
            region.vertex(&free, idx, &mut v);
            candidates.push(v.clone());
        }
    }
    let unstable: Vec<Vec<f64>> = candidates
        .into_par_iter()
        .filter(|p| problem.confirmed_unstable(p).is_some())
        .collect();
    let mut found: Vec<Counterexample> = unstable
        .par_iter()
        .take_any(4096)
        .filter_map(|p| problem.counterexample_on_ray(p))
        .collect();
    found.sort_by(|a, b| a.scale.total_cmp(&b.scale));
    found.into_iter().next()
}

/// Why the search must stop before testing another batch (the sub-box limit,
/// then the time limit), if it must.
fn limit_reached(tested: u64, opts: &CertifyOptions, start: Instant) -> Option<String> {
    if tested >= opts.max_boxes {
        return Some(format!(
            "the sub-box limit ({}) was reached",
            opts.max_boxes
        ));
    }
    if let Some(limit) = opts.time_limit {
        if start.elapsed() >= limit {
            return Some(format!(
                "the time limit ({} s) was reached",
                limit.as_secs_f64()
            ));
        }
    }
    None
}

/// A batch's vertex test: the Lyapunov certificate at each sub-box's centre
/// (CPU), then the backend's vertex check of those that have one. Returns the
/// centres and per sub-box `None` (no certificate) or the backend's verdict.
#[allow(clippy::type_complexity)]
fn lyapunov_batch(
    problem: &CertifyProblem,
    backend: &mut dyn VertexBackend,
    batch: &[Queued],
) -> Result<(Vec<Vec<f64>>, Vec<Option<Option<u64>>>), RobustError> {
    let prepared: Vec<(Vec<f64>, Option<Vec<f64>>)> = batch
        .par_iter()
        .map(|q| {
            let c = q.bx.centre();
            let p = lyapunov_certificate(&problem.sys, &c);
            (c, p)
        })
        .collect();
    let mut jobs = Vec::new();
    let mut job_of = Vec::with_capacity(batch.len());
    for (q, (_, p)) in batch.iter().zip(&prepared) {
        job_of.push(p.as_ref().map(|p| {
            jobs.push(VertexJob {
                bx: q.bx.clone(),
                p: p.clone(),
            });
            jobs.len() - 1
        }));
    }
    let verdicts = backend.check(&problem.sys, &jobs)?;
    let verdicts = job_of.iter().map(|j| j.map(|j| verdicts[j])).collect();
    let centres = prepared.into_iter().map(|(c, _)| c).collect();
    Ok((centres, verdicts))
}

/// A batch's two tests: the Lyapunov test of [`lyapunov_batch`], then, where
/// `coefficients` (the family qualifies, [`kharitonov::applies`]), the
/// coefficient test on each sub-box it did not prove. Returns the centres,
/// the verdicts (a sub-box the second test proves becomes `Some(None)`) and
/// how many the second test proved.
#[allow(clippy::type_complexity)]
fn check_batch(
    problem: &CertifyProblem,
    backend: &mut dyn VertexBackend,
    batch: &[Queued],
    coefficients: bool,
) -> Result<(Vec<Vec<f64>>, Vec<Option<Option<u64>>>, u64), RobustError> {
    let (centres, mut verdicts) = lyapunov_batch(problem, backend, batch)?;
    if !coefficients {
        return Ok((centres, verdicts, 0));
    }
    let proven: Vec<bool> = batch
        .par_iter()
        .zip(&verdicts)
        .map(|(q, v)| *v != Some(None) && kharitonov::coefficients_proven(&problem.sys, &q.bx))
        .collect();
    for (v, &p) in verdicts.iter_mut().zip(&proven) {
        if p {
            *v = Some(None);
        }
    }
    let count = proven.iter().filter(|&&p| p).count() as u64;
    Ok((centres, verdicts, count))
}

/// Count the proven sub-boxes of a batch (keeping some for the figure) and
/// return the others, to be split, with their candidate counterexamples: the
/// first failing vertex, or the centre when there is no certificate.
fn sort_verdicts(
    cert: &mut Certificate,
    opts: &CertifyOptions,
    batch: Vec<Queued>,
    centres: Vec<Vec<f64>>,
    verdicts: Vec<Option<Option<u64>>>,
) -> (Vec<Queued>, Vec<Vec<f64>>) {
    let mut to_split = Vec::new();
    let mut cands = Vec::new();
    for ((q, centre), verdict) in batch.into_iter().zip(centres).zip(verdicts) {
        match verdict {
            Some(None) => {
                cert.boxes.proven += 1;
                if cert.proven_boxes.len() < opts.keep_boxes {
                    cert.proven_boxes.push(q.bx);
                }
            }
            Some(Some(vertex)) => {
                let free = q.bx.free_axes();
                let mut v = q.bx.lo.clone();
                q.bx.vertex(&free, vertex, &mut v);
                cands.push(v);
                to_split.push(q);
            }
            None => {
                cands.push(centre);
                to_split.push(q);
            }
        }
    }
    (to_split, cands)
}

/// The branch-and-bound state between batches.
struct Search {
    /// Open sub-boxes, smallest inner scale first.
    heap: BinaryHeap<Queued>,
    next_id: u64,
    /// Sub-boxes that could be neither proven nor split, with their inner scale.
    stuck: Vec<(f64, SubBox)>,
    /// Failed sub-boxes within width of K while there is no counterexample.
    retired: Vec<Queued>,
    /// Sub-boxes are clipped to the box scaled by the target when taken: the
    /// parts beyond it are never tested, so the proof covers ν < clipped_at.
    clipped_at: f64,
    /// The least confirmed counterexample so far.
    best: Option<Counterexample>,
}

impl Search {
    /// The queue holding the whole region.
    fn new(problem: &CertifyProblem, region: SubBox, best: Option<Counterexample>) -> Self {
        let mut search = Search {
            heap: BinaryHeap::new(),
            next_id: 0,
            stuck: Vec::new(),
            retired: Vec::new(),
            clipped_at: f64::INFINITY,
            best,
        };
        search.push(problem.inner_scale(&region), region);
        search
    }

    /// Queue a sub-box of inner scale `d`.
    fn push(&mut self, d: f64, bx: SubBox) {
        self.heap.push(Queued {
            d,
            id: self.next_id,
            bx,
        });
        self.next_id += 1;
    }

    /// The target t (module doc): no point beyond it is needed for the answer.
    fn target(&self, opts: &CertifyOptions) -> f64 {
        match &self.best {
            Some(c) if c.scale > 1.0 => (c.scale * (1.0 - opts.width)).max(1.0).min(c.scale),
            Some(c) => c.scale * (1.0 - opts.width),
            None => opts.max_scale,
        }
    }

    /// Take the batch: the smallest inner scales below the target `t`, each
    /// clipped to the box scaled by `t`.
    fn take_batch(&mut self, problem: &CertifyProblem, t: f64, size: usize) -> Vec<Queued> {
        let mut batch = Vec::new();
        while batch.len() < size {
            match self.heap.peek() {
                Some(q) if q.d < t => {
                    let mut q = self.heap.pop().expect("peeked");
                    clip(problem, &mut q.bx, t);
                    batch.push(q);
                }
                _ => break,
            }
        }
        self.clipped_at = self.clipped_at.min(t);
        batch
    }

    /// The least counterexample found from the candidates below the best
    /// scale so far.
    fn counterexample_among(
        &self,
        problem: &CertifyProblem,
        cands: &[Vec<f64>],
    ) -> Option<Counterexample> {
        let bound = self.best.as_ref().map_or(f64::INFINITY, |c| c.scale);
        let mut found: Vec<Counterexample> = cands
            .par_iter()
            .filter(|p| problem.scale_of(p) < bound)
            .filter_map(|p| problem.counterexample_on_ray(p))
            .collect();
        found.sort_by(|a, b| a.scale.total_cmp(&b.scale));
        found.into_iter().next()
    }

    /// Split the failed sub-boxes and queue the halves; without a
    /// counterexample, those within width of K are retired instead, and those
    /// that cannot be split are stuck.
    fn split_failed(
        &mut self,
        problem: &CertifyProblem,
        opts: &CertifyOptions,
        to_split: Vec<Queued>,
        counts: &mut BoxCounts,
    ) {
        for q in to_split {
            if self.best.is_none() && q.d >= opts.max_scale * (1.0 - opts.width) {
                self.retired.push(q);
                continue;
            }
            match split(problem, &q.bx) {
                Some((l, r)) => {
                    counts.split += 1;
                    for b in [l, r] {
                        self.push(problem.inner_scale(&b), b);
                    }
                }
                None => self.stuck.push((q.d, q.bx)),
            }
        }
    }

    /// The interval so far, for the progress bar.
    fn progress(&self, k_max: f64, cert: &Certificate) -> CertifyProgress {
        let lower = self
            .heap
            .peek()
            .map_or(f64::INFINITY, |q| q.d)
            .min(self.stuck.iter().map(|s| s.0).fold(f64::INFINITY, f64::min))
            .min(
                self.retired
                    .iter()
                    .map(|q| q.d)
                    .fold(f64::INFINITY, f64::min),
            );
        CertifyProgress {
            compiling_kernels: false,
            lower: lower
                .min(self.clipped_at)
                .min(self.best.as_ref().map_or(k_max, |c| c.scale)),
            upper: self.best.as_ref().map(|c| c.scale),
            tested: cert.tested,
            proven: cert.boxes.proven,
            queued: self.heap.len(),
        }
    }

    /// The result: the margin interval, the open and pruned sub-boxes, the
    /// verdict on the box itself and the counterexample.
    fn finish(self, cert: &mut Certificate, opts: &CertifyOptions) {
        let Search {
            mut heap,
            stuck,
            retired,
            clipped_at,
            best,
            ..
        } = self;
        let upper = best.as_ref().map(|c| c.scale);
        let u = upper.unwrap_or(opts.max_scale);
        heap.extend(retired);
        let open_min = heap
            .iter()
            .map(|q| q.d)
            .chain(stuck.iter().map(|s| s.0))
            .fold(f64::INFINITY, f64::min);
        cert.lower = open_min.min(u).min(clipped_at);
        for q in heap.iter() {
            if q.d < u {
                cert.boxes.open += 1;
                if cert.open_boxes.len() < opts.keep_boxes {
                    cert.open_boxes.push(q.bx.clone());
                }
            } else {
                cert.boxes.pruned += 1;
            }
        }
        cert.boxes.open += stuck.len() as u64;
        if !stuck.is_empty() && cert.stopped.is_none() {
            cert.stopped = Some(format!(
                "{} sub-boxes could not be proven or split further (width below 1e-13 of the box)",
                stuck.len()
            ));
        }
        cert.upper = upper;
        cert.stable_for_all = if cert.lower >= 1.0 {
            Some(true)
        } else if upper.is_some_and(|u| u <= 1.0) {
            Some(false)
        } else {
            None
        };
        cert.counterexample = best;
    }
}

/// One parameter's own margin in box-scale units (every other parameter at
/// nominal): the first crossing below and above the nominal from
/// [`crate::robust::margins::margin_along`], None when there is none up to `max_scale`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AxisMargin {
    pub name: String,
    pub below: Option<f64>,
    pub above: Option<f64>,
    /// min(below, above).
    pub alone: Option<f64>,
}

/// A sweep file's certificate with the context a reader needs.
#[derive(Clone, Debug, serde::Serialize)]
pub struct PlanCertificate {
    pub certificate: Certificate,
    pub axes: Vec<BoxAxis>,
    /// Every parameter of the family (names, nominal).
    pub names: Vec<String>,
    pub nominal: Vec<f64>,
    pub axis_margins: Vec<AxisMargin>,
    /// Largest |exact form − direct f64 assembly| of A found at the region's
    /// vertices and 64 seeded points, relative to max |A|: a check of the
    /// implementation (both sides round), which the proof does not use — the
    /// form is the exact expansion and its coefficients' rounding is in the
    /// vertex bound.
    pub expansion_error: f64,
    /// The searched region's scale K.
    pub max_scale: f64,
    /// The eigenvalue unit (1/τ_D) and τ_D (s).
    pub tau_d_s: f64,
}

/// Certify the box of a grid sweep file's axes (module doc). An axis with one
/// step or lo = hi is held at its value.
pub fn certify_plan(
    plan: &Plan,
    opts: &CertifyOptions,
    backend: &mut dyn VertexBackend,
    progress: &mut dyn FnMut(&CertifyProgress),
) -> Result<PlanCertificate, RobustError> {
    let Points::Grid(grid) = &plan.points else {
        return Err(RobustError::BadInput(format!(
            "{}: certify needs a grid sweep file ([[axis]] entries define the box); this one draws [samples]",
            plan.source
        )));
    };
    let family = &plan.family;
    // Stability involves A alone: its entries must be multi-affine, whatever
    // the output rows and the noise column are.
    let psys = family.exact_form(Scope::StateMatrix).map_err(|e| match e {
        FamilyError::NotMultiAffine(why) => RobustError::BadInput(format!(
            "{}: certify needs a state matrix that is multi-affine in the box's parameters (each entering as p or 1/p, products of any number of them allowed), so that its vertices decide the whole box; {why}",
            plan.source
        )),
        e => e.into(),
    })?;
    let mut nominal = family.nominal();
    let axes = box_axes(plan, grid, &mut nominal)?;
    let reference = |p: &[f64]| family.state_matrix(p);
    let sys = CertSystem::new(&psys, 0.0).map_err(RobustError::BadInput)?;
    let problem = CertifyProblem {
        sys,
        nominal: nominal.clone(),
        axes: axes.clone(),
        reference: &reference,
    };
    validate(&problem, opts)?;
    let expansion_error = expansion_error(&problem, opts.max_scale);
    // Each parameter alone, which also seeds the counterexample search.
    let mut axis_margins = Vec::new();
    let mut seeds = Vec::new();
    for a in &axes {
        axis_margins.push(axis_margin(
            family,
            &nominal,
            a,
            opts.max_scale,
            &mut seeds,
        )?);
    }
    let certificate = certify(&problem, opts, backend, &seeds, progress)?;
    Ok(PlanCertificate {
        certificate,
        axes,
        names: family.names.clone(),
        nominal,
        axis_margins,
        expansion_error,
        max_scale: opts.max_scale,
        tau_d_s: family.seconds_per_time_unit(),
    })
}

/// The box's axes from the grid's: an axis with one step or lo = hi is held at
/// its value in `nominal` instead; each range must contain its nominal.
pub fn box_axes(
    plan: &Plan,
    grid: &[crate::sweep::plan::Axis],
    nominal: &mut [f64],
) -> Result<Vec<BoxAxis>, RobustError> {
    let mut axes = Vec::new();
    for a in grid {
        let (lo, hi) = (a.grid.lo.min(a.grid.hi), a.grid.lo.max(a.grid.hi));
        if a.grid.steps <= 1 || lo == hi {
            nominal[a.grid.param] = a.grid.lo;
            continue;
        }
        let x0 = nominal[a.grid.param];
        if !(lo <= x0 && x0 <= hi) {
            return Err(RobustError::BadInput(format!(
                "{}: axis {} spans [{lo}, {hi}], which does not contain its nominal {x0}; certify scales the box about the nominal, so the range must contain it",
                plan.source, a.name
            )));
        }
        axes.push(BoxAxis {
            name: a.name.clone(),
            param: a.grid.param,
            nominal: x0,
            below: x0 - lo,
            above: hi - x0,
        });
    }
    Ok(axes)
}

/// How far the exact form is from direct assembly over the region scaled by
/// `max_scale` ([`PlanCertificate::expansion_error`]): at its vertices (the
/// first 2^12) and 64 seeded random points.
fn expansion_error(problem: &CertifyProblem, max_scale: f64) -> f64 {
    let nominal = &problem.nominal;
    let region = problem.scaled_box(max_scale);
    let free: Vec<usize> = problem.axes.iter().map(|a| a.param).collect();
    let mut points = Vec::new();
    let mut v = nominal.clone();
    for idx in 0..(1u64 << free.len().min(12)) {
        region.vertex(&free, idx, &mut v);
        points.push(v.clone());
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0xCE27);
    for _ in 0..64 {
        let p: Vec<f64> = (0..nominal.len())
            .map(|k| {
                if region.lo[k] < region.hi[k] {
                    rng.random_range(region.lo[k]..=region.hi[k])
                } else {
                    region.lo[k]
                }
            })
            .collect();
        points.push(p);
    }
    let (worst, scale) = points
        .par_iter()
        .map(|p| {
            let direct = (problem.reference)(p);
            let mine = problem.sys.matrix(p);
            let diff = (&direct - &mine).amax();
            (diff, direct.amax())
        })
        .reduce(|| (0.0, 0.0), |a, b| (a.0.max(b.0), a.1.max(b.1)));
    worst / scale.max(f64::MIN_POSITIVE)
}

/// One axis's own margin in box-scale units, searched below and above the
/// nominal up to `max_scale`; each first unstable point found joins `seeds`.
fn axis_margin(
    family: &crate::family::Family,
    nominal: &[f64],
    a: &BoxAxis,
    max_scale: f64,
    seeds: &mut Vec<Vec<f64>>,
) -> Result<AxisMargin, RobustError> {
    let mut m = AxisMargin {
        name: a.name.clone(),
        below: None,
        above: None,
        alone: None,
    };
    for (sign, extent) in [(-1.0, a.below), (1.0, a.above)] {
        if extent == 0.0 {
            continue;
        }
        let end = a.nominal + sign * max_scale * extent;
        let u = if a.nominal != 0.0 { a.nominal } else { 1.0 };
        let s_end = 1.0 + (end - a.nominal) / u;
        let (dir, mopts) = if s_end > 1.0 {
            (
                Direction::Up,
                MarginOptions {
                    lo: 1.0,
                    hi: s_end,
                    tol: 1e-9 * (s_end - 1.0),
                    steps: 400,
                },
            )
        } else {
            (
                Direction::Down,
                MarginOptions {
                    lo: s_end,
                    hi: 1.0,
                    tol: 1e-9 * (1.0 - s_end),
                    steps: 400,
                },
            )
        };
        let margin = margin_along_at(family, nominal, a.param, dir, &mopts)?;
        if let Some((_, unstable)) = margin.bracket {
            let p = value_at(a.nominal, unstable);
            let mut x = nominal.to_vec();
            x[a.param] = p;
            seeds.push(x);
            let scale = axis_scale(
                a,
                value_at(a.nominal, margin.boundary_scale.unwrap_or(unstable)),
            );
            if sign < 0.0 {
                m.below = Some(scale);
            } else {
                m.above = Some(scale);
            }
        }
    }
    m.alone = match (m.below, m.above) {
        (Some(x), Some(y)) => Some(x.min(y)),
        (x, y) => x.or(y),
    };
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::family::parametric::{ParametricSystem, Term, VarMap};

    /// A = [[-1, δ1 δ2], [1, -1]]: unstable exactly where δ1 δ2 ≥ 1.
    fn bilinear() -> CertSystem {
        let sys = ParametricSystem {
            programs: Default::default(),
            n_states: 2,
            n_outputs: 0,
            nominal: vec![-1.0, 0.0, 1.0, -1.0],
            noise: vec![0.0; 2],
            vars: vec![(VarMap::Identity, 0.0); 2],
            terms: vec![Term::pair(1, 1, 0, 1.0)],
        };
        CertSystem::new(&sys, 0.0).unwrap()
    }

    fn axes(below: [f64; 2], above: [f64; 2]) -> Vec<BoxAxis> {
        (0..2)
            .map(|k| BoxAxis {
                name: format!("d{k}"),
                param: k,
                nominal: 0.0,
                below: below[k],
                above: above[k],
            })
            .collect()
    }

    fn run(below: [f64; 2], above: [f64; 2], width: f64) -> Certificate {
        let sys = bilinear();
        let reference = |p: &[f64]| sys.matrix(p);
        let problem = CertifyProblem {
            sys: sys.clone(),
            nominal: vec![0.0, 0.0],
            axes: axes(below, above),
            reference: &reference,
        };
        let opts = CertifyOptions {
            width,
            ..CertifyOptions::default()
        };
        certify(&problem, &opts, &mut CpuVertices, &[], &mut |_| {}).unwrap()
    }

    #[test]
    fn the_bilinear_margin_is_bracketed_to_the_width() {
        // Symmetric box ±1.5 × ±0.6: δ1 δ2 ≤ 0.9 k², so k* = 1/sqrt(0.9).
        let c = run([1.5, 0.6], [1.5, 0.6], 1e-3);
        let exact = 1.0 / 0.9f64.sqrt();
        let u = c.upper.unwrap();
        assert!(c.lower <= exact && exact <= u, "{} {exact} {u}", c.lower);
        assert!(u - c.lower <= 1e-3 * u, "{c:?}");
        assert_eq!(c.stable_for_all, Some(true));
        let z = c.counterexample.unwrap().eigenvalue;
        assert!(z.re > 0.0);
    }

    #[test]
    fn an_asymmetric_box_is_scaled_about_the_nominal() {
        // δ1 ∈ [-0.5k, 1.5k], δ2 ∈ [-2k, 0.6k]: max δ1 δ2 = max(0.9, 1.0) k², k* = 1.
        let c = run([0.5, 2.0], [1.5, 0.6], 1e-3);
        let u = c.upper.unwrap();
        assert!(c.lower <= 1.0 && 1.0 <= u, "{} {u}", c.lower);
        assert!(u - c.lower <= 1e-3 * u);
        // The counterexample is on the δ1 < 0, δ2 < 0 side.
        let x = &c.counterexample.unwrap().params;
        assert!(x[0] < 0.0 && x[1] < 0.0, "{x:?}");
    }
}
