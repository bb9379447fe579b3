//! The convex guaranteed-cost (H2) state feedback over a box's vertices:
//! `design robust --method lmi`.
//!
//! **The LMIs.** With Y ≻ 0, W = K Y and at every vertex v of the box
//!
//! ```text
//!   [[A_v Y + B_v W + (A_v Y + B_v W)ᵀ, e_v], [e_vᵀ, −1]] ≼ 0,
//!   [[Z_v, C_z,v Y + D_z,v W], [(·)ᵀ, Y]] ≽ 0,      tr Z_v ≤ t,
//! ```
//!
//! minimise t (one Z per vertex, a common t). Both blocks are affine in the
//! plant's A, B, e, C_z, D_z for fixed (Y, W, Z), and those are multi-affine in
//! the box's parameters (`robust::design_plant`), so each LMI holds on the
//! whole box when it holds at the vertices (a multi-affine function is a
//! convex combination of its vertex values). The first is, by its Schur
//! complement, (A + BK) Y + Y (A + BK)ᵀ + e eᵀ ≼ 0: the closed loop's
//! covariance is X ≼ Y wherever it is stable. The second gives
//! C_z,cl Y C_z,clᵀ ≼ Z with C_z,cl = C_z + D_z K, so the cost is at most
//! tr(C_z,cl Y C_z,clᵀ), convex in each parameter separately (a convex
//! quadratic of a multi-affine row), hence at most its largest vertex value,
//! at most t. The optimum t* is `lmi_bound`; K = W Y⁻¹. The bound is the
//! solver's; the design is then certified from scratch (`robust_design`).
//!
//! **Scaling** (solved at order one, as `robust::ride_certify`): the states
//! by Osborne's diagonal D of the baseline design's nominal closed loop
//! (x = D x'), time by α = ‖Ā'_cl‖_F/√n, the covariance by σ = max_i X̄'_ii of
//! the baseline's nominal covariance, each input by κ_i = α/‖B̄'_i‖ (u = κ ũ),
//! the cost by its baseline nominal value J̄: Y = σ D Ỹ D, K = diag(κ) K̃ D⁻¹,
//! W̃ = K̃ Ỹ, and the LMIs in Â = D⁻¹AD/α, B̂ = D⁻¹B diag(κ)/α,
//! ê = D⁻¹e/√(σα), C̃_z = √(σ/J̄) C_z D, D̃_z = √(σ/J̄) D_z diag(κ), so that
//! t ≈ 1 for a design as good as the baseline. The first block carries a
//! margin η = 1e-9 on the diagonal (Y ≻ 0 and strict stability). Where
//! Clarabel does not report `Solved` (the TRACV's states differ in rms by
//! orders of magnitude), the same problem is tried with D also dividing each
//! state by its nominal rms (a unit-diagonal covariance), first at the
//! tolerance 1e-10, then at Clarabel's default 1e-8.
//!
//! **Infeasible** (no common quadratic Lyapunov function for any state
//! feedback): the box scale s ∈ [0, 1] about the nominal is bisected (16
//! halvings) for the largest scale at which the SDP is solved.
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use nalgebra::{DMatrix, DVector};

use crate::robust::certify::BoxAxis;
use crate::robust::design_plant::{DesignPlant, PlantPoint};
use crate::robust::subbox::osborne_diagonal;
use crate::robust::{dominant_eigenvalue, RobustError};

/// The LMI design.
#[derive(Clone, Debug)]
pub struct LmiDesign {
    /// K (inputs × n), u = K x.
    pub gain: DMatrix<f64>,
    /// t* J̄: the SDP's bound on the worst-case cost over the box.
    pub bound: f64,
    /// Vertices of the box (2^axes).
    pub vertices: usize,
    /// Interior-point iterations of the final solve.
    pub iterations: u32,
}

/// Why the LMI design failed.
#[derive(Clone, Debug)]
pub enum LmiFailure {
    /// No (Y, W) at scale 1; the largest scale found feasible (None: not even
    /// the nominal alone).
    Infeasible { largest_feasible: Option<f64> },
}

/// The scale factors of the module doc.
struct Scaling {
    d: Vec<f64>,
    alpha: f64,
    sigma: f64,
    kappa: Vec<f64>,
    cost: f64,
}

/// One vertex in the scaled coordinates.
struct ScaledVertex {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    e: DVector<f64>,
    cz: DMatrix<f64>,
    dz: DMatrix<f64>,
}

/// The box's vertices at scale `s` about `nominal` (every parameter).
pub fn box_vertices(nominal: &[f64], axes: &[BoxAxis], s: f64) -> Vec<Vec<f64>> {
    (0..1usize << axes.len())
        .map(|v| {
            let mut p = nominal.to_vec();
            for (j, a) in axes.iter().enumerate() {
                p[a.param] = if v >> j & 1 == 1 {
                    a.nominal + s * a.above
                } else {
                    a.nominal - s * a.below
                };
            }
            p
        })
        .collect()
}

/// The guaranteed-cost design over the box at scale 1 (module doc).
pub fn lmi_design(
    plant: &DesignPlant,
    nominal: &[f64],
    axes: &[BoxAxis],
) -> Result<Result<LmiDesign, LmiFailure>, RobustError> {
    if let Some(why) = &plant.structure {
        return Err(RobustError::BadInput(format!(
            "--method lmi designs a full state feedback (W = K Y), but {why}; use --method tuned for a structured gain"
        )));
    }
    if axes.len() > 12 {
        return Err(RobustError::BadInput(format!(
            "--method lmi takes one LMI pair per vertex; a box of {} axes has 2^{} vertices (at most 12 axes)",
            axes.len(),
            axes.len()
        )));
    }
    let scalings = [
        scaling(plant, nominal, false)?,
        scaling(plant, nominal, true)?,
    ];
    // (K, t* J̄, iterations) from the first (tolerance, scaling) that Clarabel solves.
    let solve_at = |s: f64| {
        let points = box_vertices(nominal, axes, s);
        let plants: Vec<PlantPoint> = points.iter().map(|p| plant.at(p)).collect();
        let scaled: Vec<Vec<ScaledVertex>> = scalings
            .iter()
            .map(|sc| {
                plants
                    .iter()
                    .map(|pt| scaled_vertex(plant, pt, sc))
                    .collect()
            })
            .collect();
        [1e-10, 1e-8].iter().find_map(|&tol| {
            scaled.iter().zip(&scalings).find_map(|(verts, sc)| {
                let (kt, t, it) = solve(verts, plant.n, plant.inputs, tol)?;
                Some((unscale_gain(&kt, sc), t * sc.cost, it))
            })
        })
    };
    if let Some((gain, bound, iterations)) = solve_at(1.0) {
        return Ok(Ok(LmiDesign {
            gain,
            bound,
            vertices: 1 << axes.len(),
            iterations,
        }));
    }
    if solve_at(0.0).is_none() {
        return Ok(Err(LmiFailure::Infeasible {
            largest_feasible: None,
        }));
    }
    let (mut lo, mut hi) = (0.0, 1.0);
    for _ in 0..16 {
        let mid = 0.5 * (lo + hi);
        if solve_at(mid).is_some() {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(Err(LmiFailure::Infeasible {
        largest_feasible: Some(lo),
    }))
}

/// D, α, σ, κ and J̄ from the baseline design at the nominal; with
/// `by_covariance`, each state of Osborne's balance is also divided by its
/// nominal rms.
fn scaling(
    plant: &DesignPlant,
    nominal: &[f64],
    by_covariance: bool,
) -> Result<Scaling, RobustError> {
    let n = plant.n;
    let pt = plant.at(nominal);
    let acl = &pt.a + &pt.b * &plant.baseline;
    let unstable = || RobustError::NominalUnstable {
        system: format!("the baseline design of {}", plant.family.label()),
        abscissa: dominant_eigenvalue(&acl).map_or(f64::NAN, |z| z.re),
        time_unit: plant.family.time_unit_name(),
    };
    if !dominant_eigenvalue(&acl).is_some_and(|z| z.re < 0.0) {
        return Err(unstable());
    }
    let size: Vec<f64> = acl.transpose().iter().map(|x| x.abs()).collect();
    let mut d = osborne_diagonal(n, &size).unwrap_or_else(|| vec![1.0; n]);
    // Then each state by its own nominal rms (where it has one), so that the
    // scaled covariance has a unit diagonal.
    let x = balanced_covariance(&acl, &pt.e, &d)?;
    for (i, di) in d.iter_mut().enumerate() {
        if by_covariance && x[(i, i)] > 0.0 && x[(i, i)].is_finite() {
            *di *= x[(i, i)].sqrt();
        }
    }
    let dinv = DMatrix::from_diagonal(&DVector::from_iterator(n, d.iter().map(|x| 1.0 / x)));
    let a_bal = &dinv * &acl * DMatrix::from_diagonal(&DVector::from_vec(d.clone()));
    let x = balanced_covariance(&acl, &pt.e, &d)?;
    let alpha = a_bal.norm() / (n as f64).sqrt();
    let sigma = (0..n).map(|i| x[(i, i)]).fold(0.0, f64::max);
    let b_bal = &dinv * &pt.b;
    let kappa = (0..plant.inputs)
        .map(|i| {
            let c = b_bal.column(i).norm();
            if c > 0.0 {
                alpha / c
            } else {
                1.0
            }
        })
        .collect();
    let cost = plant
        .reference_cost(&plant.baseline, nominal)
        .ok_or_else(unstable)?;
    if !(cost > 0.0 && sigma > 0.0 && alpha > 0.0 && cost.is_finite() && sigma.is_finite()) {
        return Err(RobustError::BadInput(format!(
            "the cost of {}'s baseline design is {cost} at the nominal (covariance scale {sigma}): a robust design needs a noise that excites a weighed output",
            plant.family.label()
        )));
    }
    Ok(Scaling {
        d,
        alpha,
        sigma,
        kappa,
        cost,
    })
}

/// The covariance of x' = D⁻¹x for x' = A x + e w.
fn balanced_covariance(
    a: &DMatrix<f64>,
    e: &DVector<f64>,
    d: &[f64],
) -> Result<DMatrix<f64>, RobustError> {
    let n = a.nrows();
    let dm = DMatrix::from_diagonal(&DVector::from_column_slice(d));
    let dinv = DMatrix::from_diagonal(&DVector::from_iterator(n, d.iter().map(|x| 1.0 / x)));
    let a_bal = &dinv * a * dm;
    let e_bal = &dinv * e;
    let (x, _) = crate::numeric::lyapunov::solve_lyapunov(&a_bal, &(&e_bal * e_bal.transpose()))?;
    Ok(x)
}

/// A plant point in the scaled coordinates, with the cost rows stacked into
/// C̃_z, D̃_z (each row times √w).
fn scaled_vertex(plant: &DesignPlant, pt: &PlantPoint, s: &Scaling) -> ScaledVertex {
    let n = plant.n;
    let ni = plant.inputs;
    let rows = plant.cost.rows_at(pt);
    let cw = (s.sigma / s.cost).sqrt();
    let mut cz = DMatrix::zeros(rows.len(), n);
    let mut dz = DMatrix::zeros(rows.len(), ni);
    for (r, (a, b, w)) in rows.iter().enumerate() {
        for j in 0..n {
            cz[(r, j)] = cw * w.sqrt() * a[j] * s.d[j];
        }
        for i in 0..ni {
            dz[(r, i)] = cw * w.sqrt() * b[i] * s.kappa[i];
        }
    }
    ScaledVertex {
        a: DMatrix::from_fn(n, n, |i, j| pt.a[(i, j)] * s.d[j] / s.d[i] / s.alpha),
        b: DMatrix::from_fn(n, ni, |i, j| pt.b[(i, j)] * s.kappa[j] / s.d[i] / s.alpha),
        e: DVector::from_fn(n, |i, _| pt.e[i] / s.d[i] / (s.sigma * s.alpha).sqrt()),
        cz,
        dz,
    }
}

/// K = diag(κ) K̃ D⁻¹.
fn unscale_gain(kt: &DMatrix<f64>, s: &Scaling) -> DMatrix<f64> {
    DMatrix::from_fn(kt.nrows(), kt.ncols(), |i, j| {
        s.kappa[i] * kt[(i, j)] / s.d[j]
    })
}

/// Variables: svec(Ỹ) (column-major upper triangle), W̃ row-major, each
/// vertex's svec(Z̃_v), then t.
struct Layout {
    n: usize,
    ni: usize,
    nz: usize,
    vertices: usize,
}

impl Layout {
    fn y(&self, i: usize, j: usize) -> usize {
        tri(i, j)
    }
    fn w(&self, i: usize, j: usize) -> usize {
        self.n * (self.n + 1) / 2 + i * self.n + j
    }
    fn z(&self, v: usize, i: usize, j: usize) -> usize {
        self.w(self.ni, 0) + v * self.nz * (self.nz + 1) / 2 + tri(i, j)
    }
    fn t(&self) -> usize {
        self.z(self.vertices, 0, 0)
    }
}

/// Index of (i, j) in a column-major upper triangle.
fn tri(i: usize, j: usize) -> usize {
    let (i, j) = (i.min(j), i.max(j));
    j * (j + 1) / 2 + i
}

/// A symmetric matrix affine in the variables, M = M₀ + Σ x_k M_k, by its
/// upper-triangle entries (column-major): the constant and (variable, coefficient).
struct AffineBlock {
    size: usize,
    constant: Vec<f64>,
    linear: Vec<Vec<(usize, f64)>>,
}

impl AffineBlock {
    fn new(size: usize) -> Self {
        let len = size * (size + 1) / 2;
        AffineBlock {
            size,
            constant: vec![0.0; len],
            linear: vec![Vec::new(); len],
        }
    }
    fn add(&mut self, i: usize, j: usize, var: usize, coef: f64) {
        if coef != 0.0 {
            self.linear[tri(i, j)].push((var, coef));
        }
    }
    fn add_const(&mut self, i: usize, j: usize, c: f64) {
        self.constant[tri(i, j)] += c;
    }
    /// M ≽ 0 as Clarabel's s = b − A x ∈ PSD (√2 on the off-diagonal).
    fn emit(&self, first_row: usize, t: &mut Triplets, b: &mut Vec<f64>) -> usize {
        let mut row = first_row;
        for l in 0..self.size {
            for k in 0..=l {
                let scale = if k == l {
                    1.0
                } else {
                    std::f64::consts::SQRT_2
                };
                let e = tri(k, l);
                b.push(scale * self.constant[e]);
                for &(var, c) in &self.linear[e] {
                    t.push(row, var, -scale * c);
                }
                row += 1;
            }
        }
        row
    }
}

#[derive(Default)]
struct Triplets {
    rows: Vec<usize>,
    cols: Vec<usize>,
    vals: Vec<f64>,
}

impl Triplets {
    fn push(&mut self, r: usize, c: usize, v: f64) {
        self.rows.push(r);
        self.cols.push(c);
        self.vals.push(v);
    }
}

/// −[[Â Ỹ + B̂ W̃ + (·)ᵀ + ηI, ê], [êᵀ, −1]] ≽ 0.
fn stability_block(v: &ScaledVertex, lay: &Layout, eta: f64) -> AffineBlock {
    let (n, ni) = (lay.n, lay.ni);
    let mut m = AffineBlock::new(n + 1);
    for l in 0..n {
        for k in 0..=l {
            // (ÂỸ)_kl + (ÂỸ)_lk + (B̂W̃)_kl + (B̂W̃)_lk, negated.
            for i in 0..n {
                m.add(k, l, lay.y(i, l), -v.a[(k, i)]);
                m.add(k, l, lay.y(i, k), -v.a[(l, i)]);
            }
            for j in 0..ni {
                m.add(k, l, lay.w(j, l), -v.b[(k, j)]);
                m.add(k, l, lay.w(j, k), -v.b[(l, j)]);
            }
            if k == l {
                m.add_const(k, l, -eta);
            }
        }
        m.add_const(l, n, -v.e[l]);
    }
    m.add_const(n, n, 1.0);
    m
}

/// [[Z̃_v, C̃_z Ỹ + D̃_z W̃], [(·)ᵀ, Ỹ]] ≽ 0.
fn cost_block(v: &ScaledVertex, lay: &Layout, vertex: usize) -> AffineBlock {
    let (n, ni, nz) = (lay.n, lay.ni, lay.nz);
    let mut m = AffineBlock::new(nz + n);
    for l in 0..nz {
        for k in 0..=l {
            m.add(k, l, lay.z(vertex, k, l), 1.0);
        }
    }
    for r in 0..nz {
        for l in 0..n {
            for i in 0..n {
                m.add(r, nz + l, lay.y(i, l), v.cz[(r, i)]);
            }
            for j in 0..ni {
                m.add(r, nz + l, lay.w(j, l), v.dz[(r, j)]);
            }
        }
    }
    for l in 0..n {
        for k in 0..=l {
            m.add(nz + k, nz + l, lay.y(k, l), 1.0);
        }
    }
    m
}

/// The SDP of the module doc over `verts` at gap and feasibility tolerance
/// `tol`: (K̃, t*, iterations) when Clarabel reports `Solved`. (K is
/// determined to about the square root of the objective's error, as the
/// objective is quadratic about its optimum: 1e-5 relative at 1e-10,
/// measured against the Riccati solution on a box of one point.)
fn solve(
    verts: &[ScaledVertex],
    n: usize,
    ni: usize,
    tol: f64,
) -> Option<(DMatrix<f64>, f64, u32)> {
    crate::robust::ride_certify::single_threaded_blas();
    solve_at_tolerance(verts, n, ni, tol)
}

/// [`solve`] at one tolerance.
fn solve_at_tolerance(
    verts: &[ScaledVertex],
    n: usize,
    ni: usize,
    tol: f64,
) -> Option<(DMatrix<f64>, f64, u32)> {
    let lay = Layout {
        n,
        ni,
        nz: verts.first()?.cz.nrows(),
        vertices: verts.len(),
    };
    let mut t = Triplets::default();
    let mut b = Vec::new();
    let mut cones = Vec::new();
    let mut row = 0;
    for (k, v) in verts.iter().enumerate() {
        row = stability_block(v, &lay, 1e-9).emit(row, &mut t, &mut b);
        cones.push(SupportedConeT::PSDTriangleConeT(n + 1));
        row = cost_block(v, &lay, k).emit(row, &mut t, &mut b);
        cones.push(SupportedConeT::PSDTriangleConeT(lay.nz + n));
    }
    // t − tr Z̃_v ≥ 0.
    for k in 0..verts.len() {
        t.push(row, lay.t(), -1.0);
        for r in 0..lay.nz {
            t.push(row, lay.z(k, r, r), 1.0);
        }
        b.push(0.0);
        row += 1;
    }
    cones.push(SupportedConeT::NonnegativeConeT(verts.len()));
    let nvar = lay.t() + 1;
    let a = CscMatrix::new_from_triplets(row, nvar, t.rows, t.cols, t.vals);
    let p = CscMatrix::zeros((nvar, nvar));
    let mut c = vec![0.0; nvar];
    c[lay.t()] = 1.0;
    let settings = DefaultSettings {
        verbose: false,
        max_iter: 200,
        tol_gap_abs: tol,
        tol_gap_rel: tol,
        tol_feas: tol,
        tol_ktratio: 100.0 * tol,
        ..DefaultSettings::default()
    };
    let mut solver = DefaultSolver::new(&p, &c, &a, &b, &cones, settings).ok()?;
    solver.solve();
    if solver.solution.status != SolverStatus::Solved {
        return None;
    }
    let x = &solver.solution.x;
    let y = DMatrix::from_fn(n, n, |i, j| x[lay.y(i, j)]);
    let w = DMatrix::from_fn(ni, n, |i, j| x[lay.w(i, j)]);
    let k = w * y.clone().try_inverse()?;
    Some((k, x[lay.t()], solver.solution.iterations))
}
