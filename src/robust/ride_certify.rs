//! Certified worst-case ride over a box of parameters: for an output's rms
//! (or the `[lqr]` cost) the interval [lower, upper] that holds its maximum
//! over every point of the box, with `lower` the value at a real point and
//! `upper` a proof. `certify --ride` prints it; `design robust` and
//! `report --robust` call [`ride_interval`] and [`bound_sub_box`].
//!
//! **The bound.** With x' = A(δ)x + e(δ)w, w unit white noise, the steady
//! covariance X(δ) solves A X + X Aᵀ + e eᵀ = 0. If P satisfies
//!
//! ```text
//!   F_v(P) = [[A_v P + P A_vᵀ, e_v], [e_vᵀ, −1]] ≺ 0     at every vertex v of a sub-box,
//! ```
//!
//! then F(δ, P) ≺ 0 on the whole sub-box: F is multi-affine in δ (A and e are,
//! `family::exact`; F is linear in them for fixed P), and a multi-affine
//! function is at each point of the box a convex combination of its vertex
//! values (the weights Π_k (1 − t_k or t_k) ≥ 0 sum to 1), so the strict LMI
//! holds there too. Its Schur complement is A P + P Aᵀ + e eᵀ ≺ 0; as
//! P ≻ 0 that also proves A(δ) Hurwitz, and then P − X solves
//! A(P − X) + (P − X)Aᵀ = −Q with Q ≻ 0, so X(δ) ≼ P. A quadratic target
//! J(δ) = Σ_r w_r ρ_r(δ) X ρ_r(δ)ᵀ (w_r ≥ 0; an output's mean square:
//! one row c_i, w = scale², as `eval::metrics` defines rms; the `[lqr]` cost:
//! the rows of the PSD factor of its weight) is then at most
//! Σ_r w_r ρ_r P ρ_rᵀ, and with rows ρ_r multi-affine that function is convex
//! in each δ_k separately (a convex quadratic of an affine function), so its
//! maximum over the sub-box is at a vertex: J ≤ max_v Σ_r w_r ρ_{r,v} P ρ_{r,v}ᵀ.
//! The SDP minimises t subject to those vertex constraints (Clarabel,
//! interior point, PSD cones of size n + 1 per vertex).
//!
//! **Scaling** (the SDP is solved at order one): the states are first
//! balanced by a diagonal similarity x = D x', A' = D⁻¹AD, e' = D⁻¹e,
//! ρ' = ρD (covariances and targets unchanged), D_i the nominal rms of
//! state i (√X̄_ii, so X̄' has a unit diagonal: the TRACV passive
//! suspension's states differ in rms by orders of magnitude, and Clarabel
//! made no progress on them under Osborne's balance alone), or Osborne's
//! diagonal of `robust::subbox` where a state is not excited; then time by
//! α = ‖Ā'‖_F/√n and the covariance by σ = max_i X̄'_ii (the nominal's):
//! P = σ P̃ and the congruence diag(I/√(σα), 1) turn F into
//! [[Â P̃ + P̃ Âᵀ, ê], [êᵀ, −1]] with Â = A'/α, ê = e'/√(σα); the objective
//! is divided by the target's nominal value, so t ≈ 1 at the nominal.
//! Last, the solver works in the coordinates z = L⁻¹x' of the nominal's
//! scaled covariance X̃ = X̄'/σ = L Lᵀ (Cholesky; skipped where X̃ is not
//! positive definite): Â_z = L⁻¹ÂL, ê_z = L⁻¹ê, ρ_z = ρL, so the
//! nominal's own covariance is P_z = I. A unit diagonal is not enough where
//! the states are nearly dependent: a high-gain design (`design robust`'s
//! tuned TRACV gains put a pole at −1.4e4 1/τ_D) leaves X̃ nearly singular,
//! and the SDP found no P on sub-boxes 1e-9 of the box wide. The solver's
//! P_z is asked for a margin η (Â_z P_z + P_z Â_zᵀ + ê_z ê_zᵀ + η I ≼ 0,
//! i.e. η X̃ in the balanced coordinates; η = 1e-7, 1e-6, … 1e-3: the first
//! whose P passes the proof below; a larger η loosens the bound) and
//! mapped back, P̃ = L P_z Lᵀ.
//!
//! **Soundness does not trust the solver.** A status other than `Solved` or
//! `AlmostSolved` (Clarabel's reduced-accuracy answer) gives the sub-box no
//! bound (it is split); either answer is only a candidate P. A solved P = σ P̃ is then
//! verified in f64 with every rounding accounted for: the exact vertex
//! matrices are within the entrywise bound R of the computed ones (as
//! `subbox` bounds A's; the same count covers C's rows and e), and
//! −(A_v P + P A_vᵀ + e_v e_vᵀ) is proven positive definite by a Cholesky
//! factorisation with the slack of `subbox::vertex_proven` plus the terms
//! for e; P ≻ 0 likewise. The bound itself is evaluated from that P with
//! the rounding of ρ_v (its bound r) and of the products added:
//! ρPρᵀ ≤ fl(ρ̃Pρ̃ᵀ) + 2‖P‖_F‖ρ̃‖‖r‖ + ‖P‖_F‖r‖² + γ_{n²+2} Σ|ρ̃_i||P_ij||ρ̃_j|
//! (the flat sum of n² products of three factors).
//!
//! **Branch and bound.** The sub-box of largest bound is split in two along
//! its widest axis (widths relative to the box's, as `certify` does) until
//! (upper − lower)/upper ≤ gap (on the reported value: rms, or the cost), or
//! a sub-box/time limit (then `stopped`). The **lower** bound is the
//! reference value (direct assembly, Lyapunov by Bartels–Stewart) at real
//! points: candidates from a batched evaluation of the box on the sweep's
//! backend (`ride_plan::batched_candidates`: corners and seeded samples, the
//! largest batched values), the box's corners (the first 2^12), each new
//! sub-box's centre and its worst vertex, and a compass-search local ascent
//! from the best of them (at the start and at the end).
use std::cmp::Ordering;
use std::collections::BinaryHeap;
use std::time::{Duration, Instant};

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use nalgebra::DMatrix;

use crate::family::parametric::{ParametricSystem, Term, VarMap};
use crate::numeric::lyapunov::solve_lyapunov;
use crate::robust::certify::BoxAxis;
use crate::robust::subbox::{
    cholesky_succeeds, gamma, osborne_diagonal, proven_positive_definite, ExactForm, SubBox, U,
};
use crate::robust::{dominant_eigenvalue, RobustError};

/// What a target's value is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetKind {
    /// An output's rms: reported as √J.
    Rms,
    /// The `[lqr]` cost E[xᵀQx + 2xᵀNu + uᵀRu (+ yᵀQ_y y)]: reported as J.
    Cost,
}

/// One row ρ = Σ_s g_s S_s + h of a target (S = [A; C] of the family, rows
/// in original coordinates), weighed by w ≥ 0.
#[derive(Clone, Debug)]
pub struct TargetRow {
    /// g: one coefficient per row of S (n + m).
    pub s_coef: Vec<f64>,
    /// h: n.
    pub constant: Vec<f64>,
    pub weight: f64,
}

/// A quadratic target J(δ) = Σ_r w_r ρ_r X ρ_rᵀ.
#[derive(Clone, Debug)]
pub struct RideTarget {
    pub name: String,
    pub unit: String,
    pub kind: TargetKind,
    pub rows: Vec<TargetRow>,
}

impl RideTarget {
    /// Output `i` (row n + i of S) with mean-square factor `scale²`.
    pub fn output(name: &str, unit: &str, n: usize, m: usize, i: usize, scale: f64) -> Self {
        let mut s_coef = vec![0.0; n + m];
        s_coef[n + i] = 1.0;
        RideTarget {
            name: name.into(),
            unit: unit.into(),
            kind: TargetKind::Rms,
            rows: vec![TargetRow {
                s_coef,
                constant: vec![0.0; n],
                weight: scale * scale,
            }],
        }
    }

    /// The reported value of J: √J for an rms, J for a cost.
    pub fn reported(&self, j: f64) -> f64 {
        match self.kind {
            TargetKind::Rms => j.max(0.0).sqrt(),
            TargetKind::Cost => j,
        }
    }

    /// The reported value of an upper bound on J, rounded up.
    fn reported_up(&self, j: f64) -> f64 {
        match self.kind {
            TargetKind::Rms => j.max(0.0).sqrt() * (1.0 + 4.0 * U),
            TargetKind::Cost => j,
        }
    }

    /// ρ_r for S (row-major, (n + m) × n) and the target's rows.
    fn row_values(&self, n: usize, s: &[f64]) -> Vec<Vec<f64>> {
        self.rows
            .iter()
            .map(|row| {
                let mut rho = row.constant.clone();
                for (k, &g) in row.s_coef.iter().enumerate().filter(|(_, g)| **g != 0.0) {
                    for j in 0..n {
                        rho[j] += g * s[k * n + j];
                    }
                }
                rho
            })
            .collect()
    }

    /// J = Σ w ρ X ρᵀ for S and X (n × n).
    fn value(&self, n: usize, s: &[f64], x: &DMatrix<f64>) -> f64 {
        self.row_values(n, s)
            .iter()
            .zip(&self.rows)
            .map(|(rho, row)| row.weight * quadratic(rho, x.as_slice(), n))
            .sum()
    }
}

/// ρ X ρᵀ for a symmetric n × n X (either storage order).
fn quadratic(rho: &[f64], x: &[f64], n: usize) -> f64 {
    let mut sum = 0.0;
    for i in 0..n {
        for j in 0..n {
            sum += rho[i] * x[i * n + j] * rho[j];
        }
    }
    sum
}

/// The family's [A; C] and noise column in balanced coordinates, with the
/// rounding bounds of `subbox` (module doc), and the SDP's scale factors.
#[derive(Clone, Debug)]
pub struct RideSystem {
    pub n: usize,
    pub m: usize,
    /// [A'; C'] then e', balanced.
    nominal: Vec<f64>,
    terms: Vec<Term>,
    rounding_count: Vec<u32>,
    vars: Vec<(VarMap, f64)>,
    /// The balancing diagonal D.
    pub balance: Vec<f64>,
    /// Time scale α and covariance scale σ (module doc).
    pub alpha: f64,
    pub sigma: f64,
    /// L with L Lᵀ = X̄'/σ (the nominal's scaled covariance; the identity
    /// where it is not positive definite), and L⁻¹: the SDP's coordinates.
    shape: DMatrix<f64>,
    shape_inv: DMatrix<f64>,
}

impl RideSystem {
    /// From the exact multi-affine form of the whole family (refused when it
    /// has expression programs).
    pub fn new(sys: &ParametricSystem) -> Result<RideSystem, String> {
        if !sys.programs.is_empty() {
            return Err("the output rows or the noise column are not multi-affine in the box's parameters (they need expression programs), so their vertices do not bound the box; sweep parameters that enter as p or 1/p".into());
        }
        let (n, m) = (sys.n_states, sys.n_outputs);
        let len = (n + m) * n + n;
        let mut nominal = sys.nominal.clone();
        nominal.extend_from_slice(&sys.noise);
        let d = balancing(n, &nominal, &sys.terms);
        let factor = |e: usize| -> f64 {
            if e < n * n {
                d[e % n] / d[e / n]
            } else if e < (n + m) * n {
                d[e % n]
            } else {
                1.0 / d[e - (n + m) * n]
            }
        };
        let nominal: Vec<f64> = (0..len).map(|e| nominal[e] * factor(e)).collect();
        let terms: Vec<Term> = sys
            .terms
            .iter()
            .map(|t| Term {
                coef: t.coef * factor(t.entry as usize),
                ..*t
            })
            .collect();
        if !nominal
            .iter()
            .chain(terms.iter().map(|t| &t.coef))
            .all(|x| x.is_finite())
        {
            return Err("the balanced system has a non-finite coefficient".into());
        }
        let mut count = vec![0u32; len];
        let mut degree = vec![0u32; len];
        for t in &terms {
            count[t.entry as usize] += 1;
            degree[t.entry as usize] = degree[t.entry as usize].max(t.degree() as u32);
        }
        let mut rs = RideSystem {
            n,
            m,
            nominal,
            terms,
            rounding_count: count.iter().zip(&degree).map(|(c, d)| c + d + 7).collect(),
            vars: sys.vars.clone(),
            balance: d,
            alpha: 1.0,
            sigma: 1.0,
            shape: DMatrix::identity(n, n),
            shape_inv: DMatrix::identity(n, n),
        };
        rs.set_scales()?;
        Ok(rs)
    }

    /// α = ‖Ā'‖_F/√n, σ = max diag of the nominal covariance X̄', and the
    /// Cholesky factor of X̄'/σ.
    fn set_scales(&mut self) -> Result<(), String> {
        let n = self.n;
        let a = DMatrix::from_row_slice(n, n, &self.nominal[..n * n]);
        let e = nalgebra::DVector::from_column_slice(&self.nominal[(n + self.m) * n..]);
        let x = stable_covariance(&a, &e).ok_or("the nominal system is not stable")?;
        self.alpha = a.norm() / (n as f64).sqrt();
        self.sigma = (0..n).map(|i| x[(i, i)]).fold(0.0, f64::max);
        if !(self.alpha > 0.0 && self.sigma > 0.0 && self.sigma.is_finite()) {
            return Err("the noise column is zero at the nominal, so every rms is zero: there is no ride to bound".into());
        }
        let factor = (x / self.sigma).cholesky().map(|c| c.l());
        if let Some(l) = factor.filter(|l| l.iter().all(|v| v.is_finite())) {
            if let Some(inv) = l.clone().solve_lower_triangular(&DMatrix::identity(n, n)) {
                if inv.iter().all(|v| v.is_finite()) {
                    (self.shape, self.shape_inv) = (l, inv);
                }
            }
        }
        Ok(())
    }

    /// Entries at parameter vector p (balanced) and their rounding bounds.
    fn at(&self, p: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let form = ExactForm {
            nominal: &self.nominal,
            terms: &self.terms,
            rounding_count: &self.rounding_count,
            vars: &self.vars,
            model_tol: 0.0,
        };
        let mut v = vec![0.0; self.nominal.len()];
        let mut r = vec![0.0; self.nominal.len()];
        form.values_with_bounds(p, &mut v, &mut r);
        (v, r)
    }

    /// A target's rows in balanced coordinates: ρ' = ρD = Σ_{s<n} g_s d_s A'_s
    /// + Σ_{s≥n} g_s C'_s + hD.
    fn balanced_target(&self, t: &RideTarget) -> RideTarget {
        let n = self.n;
        let d = &self.balance;
        let rows = t
            .rows
            .iter()
            .map(|r| TargetRow {
                s_coef: (0..n + self.m)
                    .map(|s| {
                        if s < n {
                            r.s_coef[s] * d[s]
                        } else {
                            r.s_coef[s]
                        }
                    })
                    .collect(),
                constant: (0..n).map(|j| r.constant[j] * d[j]).collect(),
                weight: r.weight,
            })
            .collect();
        RideTarget { rows, ..t.clone() }
    }
}

/// The states' nominal rms, d_i = √X̄_ii (so that the balanced nominal
/// covariance has a unit diagonal), where the nominal is stable and every
/// state is excited; else Osborne's diagonal for A's pattern ([`osborne`]).
fn balancing(n: usize, nominal: &[f64], terms: &[Term]) -> Vec<f64> {
    let a = DMatrix::from_row_slice(n, n, &nominal[..n * n]);
    let e = nalgebra::DVector::from_column_slice(&nominal[nominal.len() - n..]);
    let rms: Option<Vec<f64>> =
        stable_covariance(&a, &e).map(|x| (0..n).map(|i| x[(i, i)].sqrt()).collect());
    match rms {
        Some(d) if d.iter().all(|v: &f64| v.is_normal()) => d,
        _ => osborne(n, nominal, terms),
    }
}

/// Osborne's diagonal for A's pattern (|Ā_ij|, or Σ|c_V| where Ā_ij = 0),
/// as `subbox` balances; 1s if it cannot.
fn osborne(n: usize, nominal: &[f64], terms: &[Term]) -> Vec<f64> {
    let mut size: Vec<f64> = nominal[..n * n].iter().map(|x| x.abs()).collect();
    for t in terms.iter().filter(|t| (t.entry as usize) < n * n) {
        if nominal[t.entry as usize] == 0.0 {
            size[t.entry as usize] += t.coef.abs();
        }
    }
    osborne_diagonal(n, &size).unwrap_or_else(|| vec![1.0; n])
}

/// X with A X + X Aᵀ + e eᵀ = 0 when A is Hurwitz (else None).
fn stable_covariance(a: &DMatrix<f64>, e: &nalgebra::DVector<f64>) -> Option<DMatrix<f64>> {
    if !(dominant_eigenvalue(a)?.re < 0.0) {
        return None;
    }
    let (x, _) = solve_lyapunov(a, &(e * e.transpose())).ok()?;
    let x = 0.5 * (&x + x.transpose());
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Direct assembly: S = [A; C] row-major and the noise column at a point.
pub type Assembly<'a> = dyn Fn(&[f64]) -> (Vec<f64>, Vec<f64>) + Sync + 'a;

/// The problem: the family's form, the box, and the direct assembly that
/// the lower bound and the checks use.
pub struct RideProblem<'a> {
    pub sys: RideSystem,
    /// Every parameter of the family at its nominal value.
    pub nominal: Vec<f64>,
    pub axes: Vec<BoxAxis>,
    /// S = [A; C] row-major and the noise column at a parameter vector.
    pub reference: &'a Assembly<'a>,
}

impl RideProblem<'_> {
    /// J at p by the reference (direct assembly, Lyapunov); None if unstable.
    pub fn reference_value(&self, target: &RideTarget, p: &[f64]) -> Option<f64> {
        let n = self.sys.n;
        let (s, noise) = (self.reference)(p);
        let a = DMatrix::from_row_slice(n, n, &s[..n * n]);
        let x = stable_covariance(&a, &nalgebra::DVector::from_column_slice(&noise))?;
        Some(target.value(n, &s, &x))
    }

    /// The box at scale 1.
    pub fn whole_box(&self) -> SubBox {
        let mut lo = self.nominal.clone();
        let mut hi = self.nominal.clone();
        for a in &self.axes {
            lo[a.param] = a.nominal - a.below;
            hi[a.param] = a.nominal + a.above;
        }
        SubBox { lo, hi }
    }
}

/// A proven bound on one sub-box: J ≤ `value` at every point, and the vertex
/// where the bound's maximum is attained.
#[derive(Clone, Debug)]
pub struct SubBoxBound {
    pub value: f64,
    pub worst_vertex: Vec<f64>,
}

/// One vertex's balanced matrices and their rounding bounds.
struct Vertex {
    p: Vec<f64>,
    a: Vec<f64>,
    ra: Vec<f64>,
    e: Vec<f64>,
    re: Vec<f64>,
    rho: Vec<Vec<f64>>,
    rrho: Vec<Vec<f64>>,
}

/// The vertices of `bx` with A', e', the target's rows ρ' and their bounds.
fn vertices(sys: &RideSystem, target: &RideTarget, bx: &SubBox) -> Vec<Vertex> {
    let n = sys.n;
    let free = bx.free_axes();
    let es = (n + sys.m) * n;
    (0..1u64 << free.len())
        .map(|idx| {
            let mut p = bx.lo.clone();
            bx.vertex(&free, idx, &mut p);
            let (v, r) = sys.at(&p);
            let rho = target.row_values(n, &v[..es]);
            let rrho = target
                .rows
                .iter()
                .zip(&rho)
                .map(|(row, rho)| row_rounding(row, n, &v, &r, rho))
                .collect();
            Vertex {
                a: v[..n * n].to_vec(),
                ra: r[..n * n].to_vec(),
                e: v[es..].to_vec(),
                re: r[es..].to_vec(),
                rho,
                rrho,
                p,
            }
        })
        .collect()
}

/// Bound on |ρ̃ − ρ| of a combination ρ = Σ g_s S_s + h: the entries' own
/// bounds carried through, and the rounding of the sum.
fn row_rounding(row: &TargetRow, n: usize, v: &[f64], r: &[f64], rho: &[f64]) -> Vec<f64> {
    let k = row.s_coef.len() + 3;
    (0..n)
        .map(|j| {
            let mut carried = 0.0;
            let mut size = row.constant[j].abs();
            for (s, &g) in row.s_coef.iter().enumerate() {
                carried += g.abs() * r[s * n + j];
                size += g.abs() * v[s * n + j].abs();
            }
            1.01 * (carried + gamma(k) * (size + rho[j].abs()))
        })
        .collect()
}

/// The proven bound of `target` over `bx` (module doc), or None when no SDP
/// was solved and verified there. `nominal_j` scales the objective.
pub fn bound_sub_box(
    sys: &RideSystem,
    target: &RideTarget,
    nominal_j: f64,
    bx: &SubBox,
) -> Option<SubBoxBound> {
    let target = sys.balanced_target(target);
    let verts = vertices(sys, &target, bx);
    for eta in [1e-7, 1e-6, 1e-5, 1e-4, 1e-3] {
        let Some(pt) = solve_sdp(sys, &target, nominal_j, &verts, eta) else {
            continue;
        };
        let n = sys.n;
        let p: Vec<f64> = pt.iter().map(|x| x * sys.sigma).collect();
        if !proven_positive_definite(&p, n) {
            continue;
        }
        if !verts.iter().all(|v| covariance_vertex_proven(v, &p, n)) {
            continue;
        }
        return verts
            .iter()
            .map(|v| (vertex_bound(&target, v, &p, n), v))
            .max_by(|a, b| a.0.total_cmp(&b.0))
            .filter(|(b, _)| b.is_finite())
            .map(|(value, v)| SubBoxBound {
                value,
                worst_vertex: v.p.clone(),
            });
    }
    None
}

/// Σ_r w_r ρ P ρᵀ at a vertex, bounded above with every rounding (module doc).
fn vertex_bound(target: &RideTarget, v: &Vertex, p: &[f64], n: usize) -> f64 {
    let pf = frobenius(p);
    let mut total = 0.0;
    for ((row, rho), r) in target.rows.iter().zip(&v.rho).zip(&v.rrho) {
        let (rn, rr) = (norm2(rho), norm2(r));
        let mut abs = 0.0;
        for i in 0..n {
            for j in 0..n {
                abs += (rho[i] * p[i * n + j] * rho[j]).abs();
            }
        }
        let q = quadratic(rho, p, n) + 2.0 * pf * rn * rr + pf * rr * rr + gamma(n * n + 2) * abs;
        total += row.weight * q * (1.0 + 4.0 * U);
    }
    total * (1.0 + gamma(target.rows.len() + 2))
}

fn norm2(x: &[f64]) -> f64 {
    x.iter().map(|v| v * v).sum::<f64>().sqrt()
}

fn frobenius(x: &[f64]) -> f64 {
    norm2(x)
}

/// Proves −(A P + P Aᵀ + e eᵀ) ≻ 0 for the exact vertex matrices (within
/// their bounds of the computed ones): Cholesky of H − sI, s as in
/// `subbox::vertex_proven` plus the noise column's terms.
fn covariance_vertex_proven(v: &Vertex, p: &[f64], n: usize) -> bool {
    let mut h = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            let mut ap = 0.0;
            let mut pa = 0.0;
            for k in 0..n {
                ap += v.a[i * n + k] * p[k * n + j];
                pa += p[i * n + k] * v.a[j * n + k];
            }
            h[i * n + j] = -(ap + pa + v.e[i] * v.e[j]);
        }
    }
    let (af, pf, ef) = (frobenius(&v.a), frobenius(p), norm2(&v.e));
    let (raf, ref_) = (frobenius(&v.ra), norm2(&v.re));
    // Each entry: two sums of n products, then three terms added.
    let e_form = 2.0 * gamma(n + 3) * af * pf + 2.0 * gamma(3) * ef * ef;
    let e_a = 2.0 * pf * raf;
    let e_e = 2.0 * ef * ref_ + ref_ * ref_;
    let trace: f64 = (0..n).map(|i| h[i * n + i]).sum();
    if !(trace > 0.0 && trace.is_finite()) {
        return false;
    }
    let s = 2.0 * (e_form + e_a + e_e + 4.0 * gamma(n + 2) * trace) + 1e-280;
    for i in 0..n {
        h[i * n + i] -= s;
    }
    cholesky_succeeds(&mut h, n)
}

/// Index of P̃_ij (i ≤ j) in the SDP's variables: column-major upper triangle.
fn var_index(i: usize, j: usize) -> usize {
    let (i, j) = (i.min(j), i.max(j));
    j * (j + 1) / 2 + i
}

extern "C" {
    /// OpenBLAS's own setter (the system library `openblas-src` links).
    fn openblas_set_num_threads(n: std::os::raw::c_int);
}

/// One OpenBLAS thread: the LAPACK calls of the PSD cones are on matrices of
/// order n + 1 ≤ 13, where OpenBLAS's thread pool only contends (measured:
/// the TRACV 8-derivative box ran 5× slower in wall time with its default
/// threads on two shared cores).
pub(crate) fn single_threaded_blas() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    // SAFETY: a plain setter of OpenBLAS's global thread count, called once
    // before any solve; it takes an int and touches no Rust memory.
    ONCE.call_once(|| unsafe { openblas_set_num_threads(1) });
}

/// The normalised SDP (module doc) at margin η: P̃ (n × n row-major, the
/// solver's) when Clarabel reports `Solved`.
fn solve_sdp(
    sys: &RideSystem,
    target: &RideTarget,
    nominal_j: f64,
    verts: &[Vertex],
    eta: f64,
) -> Option<Vec<f64>> {
    single_threaded_blas();
    let n = sys.n;
    let nt = n * (n + 1) / 2;
    let (alpha, sigma) = (sys.alpha, sys.sigma);
    let e_scale = 1.0 / (sigma * alpha).sqrt();
    let w_scale = sigma / nominal_j;
    let (mut ri, mut ci, mut vals) = (Vec::new(), Vec::new(), Vec::new());
    let mut b = Vec::new();
    let mut cones = Vec::new();
    let mut row = 0;
    // The solver's coordinates z = L⁻¹x' (module doc): Â_z = L⁻¹ÂL,
    // ê_z = L⁻¹ê, ρ_z = ρL; its P_z maps back to P̃ = L P_z Lᵀ.
    let (l, l_inv) = (&sys.shape, &sys.shape_inv);
    for v in verts {
        let a = DMatrix::from_row_slice(n, n, &v.a) / alpha;
        let a_z = l_inv * a * l;
        let a_hat: Vec<f64> = a_z.transpose().iter().copied().collect();
        let e_z = l_inv * nalgebra::DVector::from_column_slice(&v.e) * e_scale;
        let e_hat: Vec<f64> = e_z.iter().copied().collect();
        row = lmi_block(
            n,
            &a_hat,
            &e_hat,
            eta,
            row,
            (&mut ri, &mut ci, &mut vals),
            &mut b,
        );
        cones.push(SupportedConeT::PSDTriangleConeT(n + 1));
    }
    for v in verts {
        for (r, rho) in target.rows.iter().zip(&v.rho) {
            let w = r.weight * w_scale;
            let rho_z = nalgebra::RowDVector::from_row_slice(rho) * l;
            let rho = rho_z.as_slice();
            for j in 0..n {
                for i in 0..=j {
                    let c = if i == j {
                        w * rho[i] * rho[i]
                    } else {
                        2.0 * w * rho[i] * rho[j]
                    };
                    if c != 0.0 {
                        ri.push(row);
                        ci.push(var_index(i, j));
                        vals.push(c);
                    }
                }
            }
        }
        ri.push(row);
        ci.push(nt);
        vals.push(-1.0);
        b.push(0.0);
        row += 1;
    }
    cones.push(SupportedConeT::NonnegativeConeT(verts.len()));
    let a = CscMatrix::new_from_triplets(row, nt + 1, ri, ci, vals);
    let pm = CscMatrix::zeros((nt + 1, nt + 1));
    let mut c = vec![0.0; nt + 1];
    c[nt] = 1.0;
    let settings = DefaultSettings {
        verbose: false,
        max_iter: 200,
        ..DefaultSettings::default()
    };
    let mut solver = DefaultSolver::new(&pm, &c, &a, &b, &cones, settings).ok()?;
    solver.solve();
    // A reduced-accuracy answer is still a candidate: the f64 proof decides.
    if !matches!(
        solver.solution.status,
        SolverStatus::Solved | SolverStatus::AlmostSolved
    ) {
        return None;
    }
    let x = &solver.solution.x;
    let pz = DMatrix::from_fn(n, n, |i, j| x[var_index(i, j)]);
    let pt = l * pz * l.transpose();
    let pt = 0.5 * (&pt + pt.transpose());
    Some(pt.transpose().iter().copied().collect())
}

/// One vertex's PSD block s = svec(−[[Â P̃ + P̃ Âᵀ + ηI, ê], [êᵀ, −1]]) =
/// b − A x, in Clarabel's column-major upper triangle with √2 off the
/// diagonal; returns the next row.
#[allow(clippy::needless_range_loop)] // (k, l) index the block, not e_hat
fn lmi_block(
    n: usize,
    a_hat: &[f64],
    e_hat: &[f64],
    eta: f64,
    first_row: usize,
    (ri, ci, vals): (&mut Vec<usize>, &mut Vec<usize>, &mut Vec<f64>),
    b: &mut Vec<f64>,
) -> usize {
    let sqrt2 = std::f64::consts::SQRT_2;
    let mut row = first_row;
    for l in 0..=n {
        for k in 0..=l {
            let scale = if k == l { 1.0 } else { sqrt2 };
            if l == n {
                b.push(if k == n { 1.0 } else { -scale * e_hat[k] });
            } else {
                b.push(if k == l { -eta } else { 0.0 });
                // L(B_ij)_kl with L(B) = ÂB + BÂᵀ, B_ij = e_i e_jᵀ + e_j e_iᵀ.
                for j in 0..n {
                    for i in 0..=j {
                        let mut val = lyap_basis(a_hat, n, i, j, k, l);
                        if i != j {
                            val += lyap_basis(a_hat, n, j, i, k, l);
                        }
                        if val != 0.0 {
                            ri.push(row);
                            ci.push(var_index(i, j));
                            vals.push(scale * val);
                        }
                    }
                }
            }
            row += 1;
        }
    }
    row
}

/// (Â e_i e_jᵀ + e_i e_jᵀ Âᵀ)_kl = Â_ki δ_jl + δ_ki Â_lj.
fn lyap_basis(a: &[f64], n: usize, i: usize, j: usize, k: usize, l: usize) -> f64 {
    let mut v = 0.0;
    if j == l {
        v += a[k * n + i];
    }
    if k == i {
        v += a[l * n + j];
    }
    v
}

/// The search's limits.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct RideOptions {
    /// Relative gap (upper − lower)/upper at which an interval is good enough.
    pub gap: f64,
    /// Wall-clock limit per target.
    pub time_limit: Option<Duration>,
    /// Most SDPs (sub-boxes bounded) per target.
    pub max_boxes: u64,
}

impl Default for RideOptions {
    fn default() -> Self {
        RideOptions {
            gap: 1e-2,
            time_limit: None,
            max_boxes: 20_000,
        }
    }
}

/// A target's certified worst case over the box.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RideInterval {
    pub name: String,
    pub unit: String,
    pub kind: TargetKind,
    /// Reported values (rms, or the cost): at the nominal, the best real
    /// point found, and the proven bound (None when no sub-box cover was
    /// proven within the limits).
    pub nominal: f64,
    pub lower: f64,
    pub upper: Option<f64>,
    /// The point of `lower` (every parameter of the family).
    pub at: Vec<f64>,
    /// Sub-boxes bounded (SDPs), those without a verified bound, leaves left.
    pub boxes: u64,
    pub unbounded: u64,
    pub leaves: usize,
    pub elapsed_s: f64,
    /// Why the search ended before the gap was reached, if it did.
    pub stopped: Option<String>,
}

/// A leaf of the partition, ordered by its bound (largest first; no bound
/// = +∞ first of all).
struct Leaf {
    bound: f64,
    id: u64,
    bx: SubBox,
}
impl PartialEq for Leaf {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == Ordering::Equal
    }
}
impl Eq for Leaf {}
impl PartialOrd for Leaf {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Leaf {
    fn cmp(&self, o: &Self) -> Ordering {
        self.bound.total_cmp(&o.bound).then(o.id.cmp(&self.id))
    }
}

/// The open partition of the box and its counts.
struct Partition {
    heap: BinaryHeap<Leaf>,
    boxes: u64,
    unbounded: u64,
    nominal_j: f64,
}

impl Partition {
    /// Bound `bx` (no bound: +∞, to be split first) and offer its centre and
    /// worst vertex to `best`.
    fn push(&mut self, problem: &RideProblem, target: &RideTarget, bx: SubBox, best: &mut Best) {
        self.boxes += 1;
        best.offer(problem, target, &bx.centre());
        let bound = match bound_sub_box(&problem.sys, target, self.nominal_j, &bx) {
            Some(b) => {
                best.offer(problem, target, &b.worst_vertex);
                b.value
            }
            None => {
                self.unbounded += 1;
                f64::INFINITY
            }
        };
        self.heap.push(Leaf {
            bound,
            id: self.boxes,
            bx,
        });
    }
}

/// The best real point found so far (J and the point).
struct Best {
    j: f64,
    at: Vec<f64>,
}

impl Best {
    fn offer(&mut self, problem: &RideProblem, target: &RideTarget, p: &[f64]) {
        if let Some(j) = problem.reference_value(target, p) {
            if j > self.j {
                self.j = j;
                self.at = p.to_vec();
            }
        }
    }
}

/// The certified worst case of `target` over the problem's box (module doc).
/// The box must be certified stable first (`certify`).
pub fn ride_interval(
    problem: &RideProblem,
    target: &RideTarget,
    opts: &RideOptions,
) -> Result<RideInterval, RobustError> {
    ride_interval_from(problem, target, opts, &[])
}

/// [`ride_interval`] with `candidates` (points of the box, every parameter)
/// offered to the lower bound first: each is recomputed by the CPU
/// reference, so a candidate can only raise `lower` to a real point's value.
pub fn ride_interval_from(
    problem: &RideProblem,
    target: &RideTarget,
    opts: &RideOptions,
    candidates: &[Vec<f64>],
) -> Result<RideInterval, RobustError> {
    if !(opts.gap > 0.0 && opts.gap < 1.0) {
        return Err(RobustError::BadInput(format!(
            "--gap {}: write a relative gap in (0, 1), e.g. 1e-2",
            opts.gap
        )));
    }
    let start = Instant::now();
    let nominal_j = problem
        .reference_value(target, &problem.nominal)
        .filter(|j| *j > 0.0 && j.is_finite())
        .ok_or_else(|| {
            RobustError::BadInput(format!(
                "{} is zero or not finite at the nominal: no worst case to bound",
                target.name
            ))
        })?;
    let whole = problem.whole_box();
    let mut best = Best {
        j: nominal_j,
        at: problem.nominal.clone(),
    };
    for p in candidates {
        best.offer(problem, target, p);
    }
    corners_and_ascent(problem, target, &whole, &mut best);
    let mut part = Partition {
        heap: BinaryHeap::new(),
        boxes: 0,
        unbounded: 0,
        nominal_j,
    };
    part.push(problem, target, whole.clone(), &mut best);
    let stopped = loop {
        let top = part.heap.peek().expect("the partition is never empty");
        let upper = target.reported_up(top.bound);
        if upper.is_finite() && (upper - target.reported(best.j)) <= opts.gap * upper {
            break None;
        }
        if let Some(why) = limit_reached(opts, start, part.boxes, problem, &top.bx) {
            break Some(why);
        }
        let leaf = part.heap.pop().expect("peeked");
        let (a, b) = split(problem, &leaf.bx);
        part.push(problem, target, a, &mut best);
        part.push(problem, target, b, &mut best);
    };
    if stopped.is_some() {
        // A last local ascent from the best point, as a limit may come early.
        ascent(problem, target, &whole, &mut best);
    }
    let top = part
        .heap
        .peek()
        .expect("the partition is never empty")
        .bound;
    Ok(RideInterval {
        name: target.name.clone(),
        unit: target.unit.clone(),
        kind: target.kind,
        nominal: target.reported(nominal_j),
        lower: target.reported(best.j),
        upper: top.is_finite().then(|| target.reported_up(top)),
        at: best.at,
        boxes: part.boxes,
        unbounded: part.unbounded,
        leaves: part.heap.len(),
        elapsed_s: start.elapsed().as_secs_f64(),
        stopped,
    })
}

/// Why the search must stop now, if it must: time, sub-box count, or a
/// sub-box too small to split further.
fn limit_reached(
    opts: &RideOptions,
    start: Instant,
    boxes: u64,
    problem: &RideProblem,
    top: &SubBox,
) -> Option<String> {
    if opts.time_limit.is_some_and(|t| start.elapsed() >= t) {
        return Some(format!(
            "time limit of {:.0} s",
            opts.time_limit.unwrap_or_default().as_secs_f64()
        ));
    }
    if boxes + 2 > opts.max_boxes {
        return Some(format!("sub-box limit of {}", opts.max_boxes));
    }
    let widest = widest_axis(problem, top).map_or(0.0, |(_, w)| w);
    (widest < 1e-9).then(|| {
        "the worst sub-box is 1e-9 of the box wide and still has no bound within the gap".into()
    })
}

/// The free axis of widest relative width (hi − lo)/(below + above).
fn widest_axis(problem: &RideProblem, bx: &SubBox) -> Option<(usize, f64)> {
    problem
        .axes
        .iter()
        .map(|a| {
            (
                a.param,
                (bx.hi[a.param] - bx.lo[a.param]) / (a.below + a.above),
            )
        })
        .max_by(|x, y| x.1.total_cmp(&y.1))
}

/// `bx` halved along its widest axis.
fn split(problem: &RideProblem, bx: &SubBox) -> (SubBox, SubBox) {
    let (k, _) = widest_axis(problem, bx).expect("a box has an axis");
    let mid = 0.5 * (bx.lo[k] + bx.hi[k]);
    let mut a = bx.clone();
    let mut b = bx.clone();
    a.hi[k] = mid;
    b.lo[k] = mid;
    (a, b)
}

/// The box's corners (the first 2^12) offered to `best`, then a local ascent.
fn corners_and_ascent(problem: &RideProblem, target: &RideTarget, bx: &SubBox, best: &mut Best) {
    let free = bx.free_axes();
    let mut p = bx.lo.clone();
    for idx in 0..1u64 << free.len().min(12) {
        bx.vertex(&free, idx, &mut p);
        best.offer(problem, target, &p);
    }
    ascent(problem, target, bx, best);
}

/// Compass search from the best point, in box coordinates: steps of a
/// quarter of each axis, halved when no neighbour improves, down to 1e-4.
fn ascent(problem: &RideProblem, target: &RideTarget, bx: &SubBox, best: &mut Best) {
    let mut step = 0.25;
    let mut evaluations = 0;
    while step > 1e-4 && evaluations < 2000 {
        let mut improved = false;
        for a in &problem.axes {
            let k = a.param;
            let width = bx.hi[k] - bx.lo[k];
            for sign in [-1.0, 1.0] {
                let mut p = best.at.clone();
                p[k] = (p[k] + sign * step * width).clamp(bx.lo[k], bx.hi[k]);
                if p[k] == best.at[k] {
                    continue;
                }
                let before = best.j;
                best.offer(problem, target, &p);
                evaluations += 1;
                improved |= best.j > before;
            }
        }
        if !improved {
            step *= 0.5;
        }
    }
}
