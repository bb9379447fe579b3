//! `design robust --method tuned`: the gain's free entries tuned to minimise
//! the worst-case `[lqr]` cost over the box, by a nonsmooth local method
//! (`numeric::bfgs`, BFGS with a weak Wolfe line search as HIFOO runs it)
//! from several starts. Only a search: the tuned gain is certified
//! afterwards exactly as the LMI design is (`robust::robust_design::assess`).
//!
//! **The worst case of a candidate K** is the largest cost over a finite set
//! S of real points of the box: every corner (the first 2^12), seeded
//! uniform samples and the nominal, each costed on the CPU by Lyapunov from
//! the design plant's own matrices ([`CostPoint`]); an unstable point costs
//! +∞, so the search stays where every point of S is stable. After each
//! minimisation over S the set grows (an exchange method): points found by
//! a local ascent in the box from S's worst points, and the worst points of
//! a batched evaluation of the whole box (the sweep's backend, GPU or CPU,
//! `robust::ride_plan::batched_candidates`), each recomputed here, are added
//! where they cost more than S's worst, and the minimisation restarts from
//! where it stopped; it ends when no point above S's worst is found.
//!
//! **The cost and its gradient at one point** (A, B, E, cost rows
//! z = (C_a + C_b K) x weighed by W): with A_K = A + B K,
//! A_K X + X A_Kᵀ + E Eᵀ = 0, Q_K = (C_a + C_b K)ᵀ W (C_a + C_b K) and
//! A_Kᵀ P + P A_K + Q_K = 0,
//!
//! ```text
//!   J(K) = tr(Q_K X),     ∂J/∂K = 2 (Bᵀ P + C_bᵀ W (C_a + C_b K)) X,
//! ```
//!
//! (the first term from dX through P, the second from dQ_K), checked
//! against finite differences in tests/design_robust.rs.
//!
//! **Variables**: the free entries (`DesignPlant::free`) divided by their
//! natural size at the baseline design, σ_u_i / σ_x_j from the nominal
//! covariance, and the cost divided by the first start's nominal cost, so
//! that BFGS starts on numbers of order one.
//!
//! **A start not stable over S** (the TRACV's LQR survives a small part of
//! ±10 %) is first driven into the pole region below at every point of S
//! by minimising the region's largest violation over S (its gradient by
//! central differences); a start whose nominal is unstable is rejected.
//!
//! **The pole region** ([`pole_region`]): a closed loop counts only with
//! every Re λ < −δ and every |λ| < ω. δ is 1 % of the baseline's nominal
//! decay rate: the blind TRACV's cost does not see every mode, and without
//! δ the tuning drove one onto the imaginary axis at a corner. ω is
//! `TuneOptions::speed` (10) times the fastest pole of the baseline's
//! closed loop (or of the open loop) at the nominal: the report's cost
//! weighs the winglets' deflections but not their rates, and the model has
//! no actuator, so without ω the tuning bought a little cost with gains of
//! 4e3 and a pole at −1.4e4 1/τ_D (1.5 kHz), a design no winglet could fly
//! and whose cost no sub-box SDP could bound.
use std::time::{Duration, Instant};

use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::numeric::bfgs::{minimise, BfgsOptions};
use crate::numeric::lyapunov::solve_lyapunov;
use crate::robust::certify::BoxAxis;
use crate::robust::design_lmi::box_vertices;
use crate::robust::design_plant::DesignPlant;
use crate::robust::dominant_eigenvalue;
use crate::robust::RobustError;

/// Limits of the tuning.
#[derive(Clone, Copy, Debug)]
pub struct TuneOptions {
    /// Wall-clock limit of the whole tuning (all starts).
    pub time_limit: Duration,
    /// Seeded uniform samples of the box in S (beyond its corners).
    pub samples: usize,
    /// Most exchange rounds (minimise over S, grow S) per start.
    pub rounds: usize,
    /// The poles' speed limit: |λ| below this many times the baseline's
    /// fastest pole at the nominal (module doc).
    pub speed: f64,
    pub bfgs: BfgsOptions,
}

impl Default for TuneOptions {
    fn default() -> Self {
        TuneOptions {
            time_limit: Duration::from_secs(300),
            samples: 256,
            rounds: 4,
            speed: 10.0,
            bfgs: BfgsOptions::default(),
        }
    }
}

/// One start of the tuning.
#[derive(Clone, Debug)]
pub struct TuneStart {
    pub name: String,
    pub gain: DMatrix<f64>,
}

/// What became of one start.
#[derive(Clone, Debug, serde::Serialize)]
pub struct StartSummary {
    pub name: String,
    /// The worst case over S at the start (None: unstable at a point of S)
    /// and at its end, both over the final S (None: rejected).
    pub initial: Option<f64>,
    pub tuned: Option<f64>,
    pub iterations: usize,
    /// Why it ended (or why it was rejected).
    pub stop: String,
}

/// The tuned gain and how it was found.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TuneResult {
    #[serde(skip)]
    pub gain: DMatrix<f64>,
    /// The best start's worst case over the final S: a lower bound on the
    /// tuned gain's true worst case (S holds real points of the box).
    pub worst_case_sampled: f64,
    pub starts: Vec<StartSummary>,
    pub iterations: usize,
    /// Cost evaluations at single points (each a Lyapunov solve).
    pub evaluations: u64,
    /// Points in the final S.
    pub points: usize,
}

/// The free entries of K and their sizes (module doc).
#[derive(Clone, Debug)]
pub struct GainSpace {
    pub rows: usize,
    pub cols: usize,
    pub free: Vec<(usize, usize)>,
    pub scale: Vec<f64>,
}

impl GainSpace {
    /// The plant's free entries, sized by the baseline at the nominal.
    pub fn new(plant: &DesignPlant, nominal: &[f64]) -> GainSpace {
        let pt = plant.at(nominal);
        let k = &plant.baseline;
        let acl = &pt.a + &pt.b * k;
        let x = solve_lyapunov(&acl, &(&pt.e * pt.e.transpose())).map(|r| r.0);
        let scale = plant
            .free
            .iter()
            .map(|&(i, j)| {
                let s = x
                    .as_ref()
                    .map(|x| ((k * x * k.transpose())[(i, i)] / x[(j, j)]).sqrt())
                    .unwrap_or(f64::NAN);
                if s.is_finite() && s > 0.0 {
                    s
                } else {
                    1.0
                }
            })
            .collect();
        GainSpace {
            rows: plant.inputs,
            cols: plant.n,
            free: plant.free.clone(),
            scale,
        }
    }

    /// The scaled free entries of `k`.
    pub fn vector(&self, k: &DMatrix<f64>) -> Vec<f64> {
        self.free
            .iter()
            .zip(&self.scale)
            .map(|(&(i, j), s)| k[(i, j)] / s)
            .collect()
    }

    /// The gain of scaled free entries `x` (every other entry 0).
    pub fn gain(&self, x: &[f64]) -> DMatrix<f64> {
        let mut k = DMatrix::zeros(self.rows, self.cols);
        for ((&(i, j), s), v) in self.free.iter().zip(&self.scale).zip(x) {
            k[(i, j)] = v * s;
        }
        k
    }

    /// ∂/∂x of a function whose gradient in K is `g`.
    fn gradient(&self, g: &DMatrix<f64>) -> Vec<f64> {
        self.free
            .iter()
            .zip(&self.scale)
            .map(|(&(i, j), s)| g[(i, j)] * s)
            .collect()
    }
}

/// One plant point prepared for the cost (module doc).
#[derive(Clone, Debug)]
pub struct CostPoint {
    pub p: Vec<f64>,
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    ee: DMatrix<f64>,
    ca: DMatrix<f64>,
    cb: DMatrix<f64>,
    w: DMatrix<f64>,
    /// The closed loop's admissible poles (every pole stable from
    /// [`CostPoint::new`]; the tuning's region, module doc).
    pub region: PoleRegion,
}

/// Where the tuning admits a closed loop's poles: Re λ < −min_decay and
/// |λ| < max_modulus (module doc).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoleRegion {
    pub min_decay: f64,
    pub max_modulus: f64,
}

impl PoleRegion {
    /// Every stable pole.
    pub const STABLE: PoleRegion = PoleRegion {
        min_decay: 0.0,
        max_modulus: f64::INFINITY,
    };

    /// max over the poles of max(Re λ + min_decay, |λ| − max_modulus): < 0
    /// exactly when every pole is in the region (+∞ where the eigenvalues
    /// fail).
    pub fn violation(&self, acl: &DMatrix<f64>) -> f64 {
        if !acl.iter().all(|x| x.is_finite()) {
            return f64::INFINITY;
        }
        let Ok(ev) = crate::numeric::eig::eigenvalues(acl) else {
            return f64::INFINITY;
        };
        ev.iter()
            .map(|z| (z.re + self.min_decay).max(z.norm() - self.max_modulus))
            .fold(f64::NEG_INFINITY, f64::max)
    }
}

impl CostPoint {
    /// The open loop and cost rows of `plant` at `p`.
    pub fn new(plant: &DesignPlant, p: &[f64]) -> CostPoint {
        let pt = plant.at(p);
        let rows = plant.cost.rows_at(&pt);
        let ca = DMatrix::from_fn(rows.len(), plant.n, |r, c| rows[r].0[c]);
        let cb = DMatrix::from_fn(rows.len(), plant.inputs, |r, c| rows[r].1[c]);
        let w = DMatrix::from_diagonal(&DVector::from_iterator(
            rows.len(),
            rows.iter().map(|r| r.2),
        ));
        CostPoint {
            p: p.to_vec(),
            ee: &pt.e * pt.e.transpose(),
            a: pt.a,
            b: pt.b,
            ca,
            cb,
            w,
            region: PoleRegion::STABLE,
        }
    }

    /// The same point with the pole region `r`.
    pub fn with_region(mut self, r: PoleRegion) -> CostPoint {
        self.region = r;
        self
    }

    /// A + B K, if its poles are in the region.
    fn closed_loop(&self, k: &DMatrix<f64>) -> Option<DMatrix<f64>> {
        let acl = &self.a + &self.b * k;
        (self.region.violation(&acl) < 0.0).then_some(acl)
    }

    /// Q_K and X of gain `k` (None: unstable).
    fn weight_and_covariance(
        &self,
        k: &DMatrix<f64>,
    ) -> Option<(DMatrix<f64>, DMatrix<f64>, DMatrix<f64>)> {
        let acl = self.closed_loop(k)?;
        let (x, _) = solve_lyapunov(&acl, &self.ee).ok()?;
        let m = &self.ca + &self.cb * k;
        let q = m.transpose() * &self.w * &m;
        Some((acl, q, x))
    }

    /// J(K) (None: unstable).
    pub fn cost(&self, k: &DMatrix<f64>) -> Option<f64> {
        let (_, q, x) = self.weight_and_covariance(k)?;
        Some((q * x).trace()).filter(|j| j.is_finite())
    }

    /// J(K) and ∂J/∂K (module doc; None: unstable).
    pub fn cost_and_gradient(&self, k: &DMatrix<f64>) -> Option<(f64, DMatrix<f64>)> {
        let (acl, q, x) = self.weight_and_covariance(k)?;
        let (p, _) = solve_lyapunov(&acl.transpose(), &q).ok()?;
        let m = &self.ca + &self.cb * k;
        let g = 2.0 * (self.b.transpose() * &p + self.cb.transpose() * &self.w * m) * &x;
        Some(((q * x).trace(), g)).filter(|(j, _)| j.is_finite())
    }

    /// How far A + B K's poles are outside the region ([`PoleRegion::violation`]).
    fn violation(&self, k: &DMatrix<f64>) -> f64 {
        self.region.violation(&(&self.a + &self.b * k))
    }
}

/// The worst case over a set of points.
struct PointSet {
    points: Vec<CostPoint>,
    evaluations: u64,
    /// Every point's pole region.
    region: PoleRegion,
}

impl PointSet {
    /// Every point's cost (None: unstable there).
    fn costs(&mut self, k: &DMatrix<f64>) -> Vec<Option<f64>> {
        self.evaluations += self.points.len() as u64;
        self.points.par_iter().map(|p| p.cost(k)).collect()
    }

    /// (max cost, its index), +∞ if unstable anywhere.
    fn worst(&mut self, k: &DMatrix<f64>) -> (f64, Option<usize>) {
        let costs = self.costs(k);
        let mut best = (f64::NEG_INFINITY, None);
        for (i, c) in costs.iter().enumerate() {
            match c {
                None => return (f64::INFINITY, None),
                Some(c) if *c > best.0 => best = (*c, Some(i)),
                _ => {}
            }
        }
        best
    }

    /// The worst case and its gradient (the active point's).
    fn worst_and_gradient(&mut self, k: &DMatrix<f64>) -> (f64, Option<DMatrix<f64>>) {
        let (f, at) = self.worst(k);
        let g = at
            .and_then(|i| self.points[i].cost_and_gradient(k))
            .map(|r| r.1);
        self.evaluations += 1;
        (f, g)
    }

    /// The largest violation of the pole region over the points.
    fn violation(&mut self, k: &DMatrix<f64>) -> f64 {
        self.evaluations += self.points.len() as u64;
        self.points
            .par_iter()
            .map(|p| p.violation(k))
            .reduce(|| f64::NEG_INFINITY, f64::max)
    }
}

/// The tuning's pole region (module doc): Re λ < −δ with δ 1 % of the
/// baseline's decay rate at the nominal (|max Re λ| of A + B K_baseline; 0
/// where the baseline is not stable there), and |λ| below `speed` times the
/// fastest pole of the baseline's closed loop or of the open loop at the
/// nominal, whichever is faster.
pub fn pole_region(plant: &DesignPlant, nominal: &[f64], speed: f64) -> PoleRegion {
    let pt = plant.at(nominal);
    let closed = &pt.a + &pt.b * &plant.baseline;
    let min_decay = dominant_eigenvalue(&closed)
        .filter(|z| z.re < 0.0)
        .map_or(0.0, |z| 0.01 * -z.re);
    let fastest = |m: &DMatrix<f64>| {
        crate::numeric::eig::eigenvalues(m)
            .map(|ev| ev.iter().map(|z| z.norm()).fold(0.0, f64::max))
            .unwrap_or(0.0)
    };
    let reference = fastest(&closed).max(fastest(&pt.a));
    PoleRegion {
        min_decay,
        max_modulus: match reference > 0.0 && reference.is_finite() {
            true => speed * reference,
            false => f64::INFINITY,
        },
    }
}

/// The initial S: the nominal, the corners (first 2^12) and `samples`
/// seeded uniform points (ChaCha8, seed 25).
pub fn initial_points(nominal: &[f64], axes: &[BoxAxis], samples: usize) -> Vec<Vec<f64>> {
    let mut pts = vec![nominal.to_vec()];
    if axes.is_empty() {
        return pts;
    }
    pts.extend(box_vertices(nominal, &axes[..axes.len().min(12)], 1.0));
    let mut rng = ChaCha8Rng::seed_from_u64(25);
    for _ in 0..samples {
        let mut p = nominal.to_vec();
        for a in axes {
            p[a.param] = rng.random_range(a.nominal - a.below..=a.nominal + a.above);
        }
        pts.push(p);
    }
    pts
}

/// Tune from each start (module doc). `batch` gives a gain's candidate worst
/// points from the batched backend (empty without one).
pub fn tune(
    plant: &DesignPlant,
    nominal: &[f64],
    axes: &[BoxAxis],
    starts: &[TuneStart],
    opts: &TuneOptions,
    batch: &mut dyn FnMut(&DMatrix<f64>) -> Vec<Vec<f64>>,
    progress: &mut dyn FnMut(&str),
) -> Result<TuneResult, RobustError> {
    let deadline = Instant::now() + opts.time_limit;
    let space = GainSpace::new(plant, nominal);
    let region = pole_region(plant, nominal, opts.speed);
    let mut set = PointSet {
        points: initial_points(nominal, axes, opts.samples)
            .iter()
            .map(|p| CostPoint::new(plant, p).with_region(region))
            .collect(),
        evaluations: 0,
        region,
    };
    let nominal_point = CostPoint::new(plant, nominal).with_region(region);
    let f0 = starts
        .iter()
        .find_map(|s| nominal_point.cost(&space.gain(&space.vector(&s.gain))))
        .filter(|c| *c > 0.0)
        .unwrap_or(1.0);
    let mut ends: Vec<StartEnd> = Vec::new();
    let mut best = f64::INFINITY;
    let mut iterations = 0;
    for (si, start) in starts.iter().enumerate() {
        let x0 = space.vector(&start.gain);
        let share = deadline.saturating_duration_since(Instant::now()) / (starts.len() - si) as u32;
        let start_deadline = Instant::now() + share;
        let label = format!("start {}/{} ({})", si + 1, starts.len(), start.name);
        if nominal_point.cost(&space.gain(&x0)).is_none() {
            ends.push((
                summary(&start.name, 0, "rejected: unstable at the nominal"),
                None,
                None,
            ));
            continue;
        }
        let mut it_count = 0;
        let mut x = x0.clone();
        let mut stop = String::new();
        for _round in 0..opts.rounds.max(1) {
            // A start, or a point S gained, may be unstable: stabilise first.
            match stabilise(&space, &mut set, &x, opts, start_deadline, &mut it_count) {
                Some(xs) => x = xs,
                None => {
                    stop = "rejected: not made stable at every point of S".into();
                    break;
                }
            }
            let n_points = set.points.len();
            let mut obj = |v: &[f64]| {
                let (f, g) = set.worst_and_gradient(&space.gain(v));
                match g {
                    Some(g) => (f / f0, space.gradient(&g)),
                    None => (f64::INFINITY, vec![0.0; v.len()]),
                }
            };
            let best_before = best;
            let r = minimise(&mut obj, &x, &opts.bfgs, &mut |it, f| {
                progress(&format!(
                    "tuning {label}: iteration {}, worst-case cost over {} points {:.6e} (best {:.6e})",
                    it_count + it,
                    n_points,
                    f * f0,
                    best_before.min(f * f0)
                ));
                Instant::now() > start_deadline
            });
            it_count += r.iterations;
            x = r.x;
            stop = r.stop.to_string();
            best = best.min(r.f * f0);
            if Instant::now() > start_deadline {
                stop = "time limit".into();
                break;
            }
            progress(&format!(
                "tuning {label}: searching the box for worse points"
            ));
            let k = space.gain(&x);
            let mut candidates = ascend(plant, axes, &k, &mut set, 4);
            candidates.extend(batch(&k));
            if !grow(plant, &mut set, &k, r.f * f0, &candidates) {
                break;
            }
        }
        iterations += it_count;
        ends.push((summary(&start.name, it_count, &stop), Some(x0), Some(x)));
    }
    finish(&space, &mut set, ends, iterations)
}

/// A start's summary, its first and last scaled gain (None: none).
type StartEnd = (StartSummary, Option<Vec<f64>>, Option<Vec<f64>>);

fn summary(name: &str, iterations: usize, stop: &str) -> StartSummary {
    StartSummary {
        name: name.into(),
        initial: None,
        tuned: None,
        iterations,
        stop: stop.into(),
    }
}

/// Every start's worst case over the final S, and the best one's gain.
fn finish(
    space: &GainSpace,
    set: &mut PointSet,
    ends: Vec<StartEnd>,
    iterations: usize,
) -> Result<TuneResult, RobustError> {
    let mut starts = Vec::new();
    let mut best: Option<(f64, DMatrix<f64>)> = None;
    for (mut s, x0, x) in ends {
        let finite = |f: f64| f.is_finite().then_some(f);
        s.initial = x0.and_then(|x0| finite(set.worst(&space.gain(&x0)).0));
        if let Some(x) = x {
            let k = space.gain(&x);
            s.tuned = finite(set.worst(&k).0);
            if let Some(f) = s.tuned {
                if best.as_ref().is_none_or(|b| f < b.0) {
                    best = Some((f, k));
                }
            }
        }
        starts.push(s);
    }
    let Some((worst, gain)) = best else {
        return Err(RobustError::BadInput(format!(
            "design robust --method tuned: no start could be made stable at every corner and sample of the box ({}); shrink the box",
            starts.iter().map(|s| format!("{}: {}", s.name, s.stop)).collect::<Vec<_>>().join("; ")
        )));
    };
    Ok(TuneResult {
        gain,
        worst_case_sampled: worst,
        starts,
        iterations,
        evaluations: set.evaluations,
        points: set.points.len(),
    })
}

/// x0 itself if every point of S is stable, else the end of a minimisation
/// of the largest spectral abscissa over S once every point is stable (None
/// if it never is).
fn stabilise(
    space: &GainSpace,
    set: &mut PointSet,
    x0: &[f64],
    opts: &TuneOptions,
    deadline: Instant,
    iterations: &mut usize,
) -> Option<Vec<f64>> {
    if set.worst(&space.gain(x0)).0.is_finite() {
        return Some(x0.to_vec());
    }
    let h = 1e-6;
    let mut obj = |v: &[f64]| {
        let f = set.violation(&space.gain(v));
        let g = (0..v.len())
            .map(|i| {
                let mut up = v.to_vec();
                let mut down = v.to_vec();
                up[i] += h;
                down[i] -= h;
                (set.violation(&space.gain(&up)) - set.violation(&space.gain(&down))) / (2.0 * h)
            })
            .collect();
        (f, g)
    };
    let mut found = None;
    let r = minimise(&mut obj, x0, &opts.bfgs, &mut |_, f| {
        Instant::now() > deadline || f < 0.0
    });
    *iterations += r.iterations;
    if r.f < 0.0 {
        found = Some(r.x);
    }
    found.filter(|x| set.worst(&space.gain(x)).0.is_finite())
}

/// Local ascent of the cost over the box from S's `from` worst points
/// (projected gradient steps in the box's unit coordinates, the gradient
/// by forward differences, halving a step until it gains): the points it
/// ends at.
fn ascend(
    plant: &DesignPlant,
    axes: &[BoxAxis],
    k: &DMatrix<f64>,
    set: &mut PointSet,
    from: usize,
) -> Vec<Vec<f64>> {
    if axes.is_empty() {
        return Vec::new();
    }
    let costs = set.costs(k);
    let mut order: Vec<usize> = (0..costs.len()).filter(|&i| costs[i].is_some()).collect();
    order.sort_by(|&a, &b| costs[b].unwrap_or(0.0).total_cmp(&costs[a].unwrap_or(0.0)));
    let starts: Vec<Vec<f64>> = order
        .iter()
        .take(from)
        .map(|&i| set.points[i].p.clone())
        .collect();
    let (ends, evaluations): (Vec<Vec<f64>>, Vec<u64>) = starts
        .par_iter()
        .map(|p| ascend_from(plant, axes, k, p, set.region))
        .unzip();
    set.evaluations += evaluations.iter().sum::<u64>();
    ends
}

/// [`ascend`] from one point: (its end, evaluations).
fn ascend_from(
    plant: &DesignPlant,
    axes: &[BoxAxis],
    k: &DMatrix<f64>,
    p0: &[f64],
    region: PoleRegion,
) -> (Vec<f64>, u64) {
    let width: Vec<f64> = axes.iter().map(|a| a.below + a.above).collect();
    let lo: Vec<f64> = axes.iter().map(|a| a.nominal - a.below).collect();
    let to_point = |u: &[f64]| {
        let mut p = p0.to_vec();
        for (j, a) in axes.iter().enumerate() {
            p[a.param] = lo[j] + width[j] * u[j].clamp(0.0, 1.0);
        }
        p
    };
    let mut evaluations = 0;
    let mut cost = |u: &[f64]| {
        evaluations += 1;
        CostPoint::new(plant, &to_point(u))
            .with_region(region)
            .cost(k)
            .unwrap_or(f64::INFINITY)
    };
    let mut u: Vec<f64> = axes
        .iter()
        .enumerate()
        .map(|(j, a)| {
            if width[j] > 0.0 {
                (p0[a.param] - lo[j]) / width[j]
            } else {
                0.0
            }
        })
        .collect();
    let mut f = cost(&u);
    for _ in 0..8 {
        if !f.is_finite() {
            break;
        }
        let h = 1e-5;
        let g: Vec<f64> = (0..u.len())
            .map(|j| {
                let mut v = u.clone();
                let dir = if u[j] + h <= 1.0 { h } else { -h };
                v[j] += dir;
                (cost(&v) - f) / dir
            })
            .collect();
        let norm = g.iter().map(|x| x * x).sum::<f64>().sqrt();
        if !(norm > 0.0 && norm.is_finite()) {
            break;
        }
        let mut t = 0.25;
        let mut moved = false;
        for _ in 0..6 {
            let v: Vec<f64> = u
                .iter()
                .zip(&g)
                .map(|(a, b)| (a + t * b / norm).clamp(0.0, 1.0))
                .collect();
            let fv = cost(&v);
            if fv > f {
                (u, f, moved) = (v, fv, true);
                break;
            }
            t *= 0.5;
        }
        if !moved {
            break;
        }
    }
    (to_point(&u), evaluations)
}

/// Add the candidates that cost more than `worst` (or are unstable) to S;
/// whether any was.
fn grow(
    plant: &DesignPlant,
    set: &mut PointSet,
    k: &DMatrix<f64>,
    worst: f64,
    candidates: &[Vec<f64>],
) -> bool {
    let new: Vec<CostPoint> = candidates
        .par_iter()
        .map(|p| CostPoint::new(plant, p).with_region(set.region))
        .filter(|c| c.cost(k).is_none_or(|j| j > worst * (1.0 + 1e-9)))
        .collect();
    set.evaluations += candidates.len() as u64;
    let grew = !new.is_empty();
    set.points.extend(new);
    grew
}
