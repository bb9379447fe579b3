//! The sound sub-box test of `certify`: a proof that every point of a box of
//! parameters gives a Hurwitz state matrix, with the rounding of every floating
//! point operation accounted for. This is the CPU twin of
//! `shaders/subbox_vertices.wgsl`.
//!
//! GPU twin: `shaders/subbox_vertices.wgsl`.
//!
//! The closed loop the sweeper evaluates is the exact expansion
//! A(δ) = Ā + Σ_V c_V Π_{k ∈ V} δ_k (`sweep::parametric`, every monomial) in
//! the variables z_k = p_k or 1/p_k. `family::exact` admits it only
//! when the family's expression tree, expanded in exact arithmetic, has every
//! exponent of p_k in {0, 1} (or {0, −1}): no monomial has a square, so A is
//! **multi-affine**: affine in each δ_k with the others fixed. A box in p is a
//! box in z (each map is monotone), and its vertices are the vertices in z.
//!
//! **Coordinates.** [`CertSystem::new`] first applies the diagonal
//! similarity D⁻¹ A D that balances the nominal matrix's off-diagonal part
//! (Osborne: every state's row and column norms equal, a fixed point that any
//! diagonal similarity of A shares): eigenvalues, and so what is proven, are
//! A's own, but a P for states of sizes 1 and 10⁶ is no longer
//! ill-conditioned, so a system and its diagonal similarity transforms get
//! the same interval in about the same time. D is whatever f64 diagonal the
//! iteration ends with (a real similarity, exact as a statement); the stored
//! coefficients c·fl(d_j/d_i) are within 2u more of D⁻¹AD's than the
//! conversion's 2u, which the rounding count below carries.
//!
//! **The test.** From the box centre c, P solves A(c)ᵀP + P A(c) = −I. If P ≻ 0
//! and M(δ) = A(δ)ᵀP + P A(δ) ≺ 0 at every vertex of the box, then V = xᵀPx is
//! a common Lyapunov function and every A(δ) of the box is Hurwitz. The vertices
//! suffice: M is multi-affine in δ (it is linear in A), λ_max is convex on
//! symmetric matrices, so along any coordinate line λ_max(M) is convex and its
//! maximum over a segment is at an end; by induction over the coordinates the
//! maximum over the box is at a vertex.
//!
//! **Rounding** (u = 2⁻⁵³, γ_k = k u / (1 − k u)). At a vertex the computed
//! Ã differs from the exact A(δ*) entrywise by at most R (`entry_bounds`): the
//! rounding of z = 1/p (4u|z|, covering a GPU divide) and δ = z − z̄, of each
//! coefficient's conversion from its exact rational and its scaling by
//! d_j/d_i (4u), of each term's d products and of the sum over an entry's T
//! terms (together γ_{T+d+7} times
//! the sum of absolute terms, d the entry's highest degree), plus `model_tol`
//! (0 for the exact expansions). Then for the exact vertex matrix
//!
//! ```text
//!   −M(δ*) ⪰ H − (E_form + E_A) I,   H = −fl(ÃᵀP + PÃ),
//!   E_form = 2 γ_{n+1} ‖Ã‖_F ‖P‖_F     (forming the products),
//!   E_A    = 2 ‖P‖_F ‖R‖_F             (‖ΔᵀP + PΔ‖₂ ≤ 2‖P‖₂‖Δ‖₂, |Δ| ≤ R).
//! ```
//!
//! A floating-point Cholesky factorisation of a symmetric H' that completes with
//! positive pivots proves λ_min(H') ≥ −γ_{n+1} tr(H') / (1 − γ_{n+1}) (Higham,
//! *Accuracy and Stability*, Thm 10.3, with ‖|R̃ᵀ||R̃|‖₂ ≤ ‖R̃‖²_F ≤ tr H'/(1−γ)).
//! So the vertex is accepted when the Cholesky factorisation of
//! H − s I succeeds with s = 2 (E_form + E_A + 4 γ_{n+2} tr H) + 1e-280: the
//! factor 4 on the Cholesky term covers a divide and square root of up to a
//! few ulps (the Vulkan bound for f64 on a GPU), the overall 2 the rounding of
//! the bounds themselves. P ≻ 0 is checked the same way on P − 8 γ_{n+2} tr(P) I.
//! P need not be accurate: any symmetric P with these two properties is a proof.
use nalgebra::DMatrix;

use crate::family::parametric::{ParametricSystem, Term, VarMap, MAX_OUTPUTS, MAX_STATES};
use crate::numeric::lyapunov::solve_lyapunov;
use crate::robust::dominant_eigenvalue;

/// Osborne's balancing of the n × n pattern `size` (row-major, ≥ 0): the d
/// with ‖row i‖ = ‖column i‖ of D⁻¹ S D off the diagonal (to 1e-6), found by
/// d_i ← d_i (r_i / c_i)^½ sweeps (at most 200); a state with an empty row or
/// column keeps d_i = 1. `None` if the pattern is not finite or a factor is.
pub(crate) fn osborne_diagonal(n: usize, size: &[f64]) -> Option<Vec<f64>> {
    if !size.iter().all(|x| x.is_finite()) {
        return None;
    }
    let amax = size.iter().fold(0.0f64, |m, &x| m.max(x));
    if amax == 0.0 {
        return Some(vec![1.0; n]);
    }
    let mut m: Vec<f64> = size.iter().map(|x| x / amax).collect();
    let mut d = vec![1.0; n];
    for _ in 0..200 {
        let mut converged = true;
        for i in 0..n {
            let (mut r, mut c) = (0.0f64, 0.0f64);
            for k in (0..n).filter(|&k| k != i) {
                r += m[i * n + k] * m[i * n + k];
                c += m[k * n + i] * m[k * n + i];
            }
            if !(r > 0.0 && c > 0.0) {
                continue;
            }
            let f = (r / c).sqrt().sqrt();
            if !(f.is_finite() && f > 0.0) {
                return None;
            }
            if (f - 1.0).abs() > 1e-6 {
                converged = false;
            }
            for k in 0..n {
                m[k * n + i] *= f;
                m[i * n + k] /= f;
            }
            d[i] *= f;
        }
        if converged {
            break;
        }
    }
    d.iter().all(|x| x.is_normal()).then_some(d)
}

/// Unit roundoff of f64.
pub(crate) const U: f64 = f64::EPSILON / 2.0;

/// γ_k = k u / (1 − k u).
pub(crate) fn gamma(k: usize) -> f64 {
    let ku = k as f64 * U;
    ku / (1.0 - ku)
}

/// The most free axes of one box: 2^20 vertices.
pub const MAX_FREE_AXES: usize = 20;

/// The state matrix part of a parametric family, ready for vertex checks.
#[derive(Clone, Debug)]
pub struct CertSystem {
    /// States n.
    pub n: usize,
    /// Ā, n × n row-major.
    pub nominal: Vec<f64>,
    /// The terms of A's entries (entry < n²), `Term` convention: every
    /// monomial of the exact multi-affine expansion.
    pub terms: Vec<Term>,
    /// Per entry, the k of the γ_k that bounds its rounding (module doc):
    /// its term count + its highest degree + 7.
    pub rounding_count: Vec<u32>,
    /// Variable maps and nominal z̄, one per parameter.
    pub vars: Vec<(VarMap, f64)>,
    /// An absolute bound per entry added to R for anything the expansion
    /// does not represent exactly (0 for the exact expansions of
    /// `family`, which carry their coefficients' rounding in γ).
    pub model_tol: f64,
}

impl CertSystem {
    /// The A rows of `sys`. Refused when an entry of A is an expression
    /// program (not multi-affine).
    pub fn new(sys: &ParametricSystem, model_tol: f64) -> Result<CertSystem, String> {
        let n = sys.n_states;
        if n > MAX_STATES {
            return Err(format!("{n} states: at most {MAX_STATES}"));
        }
        if let Some(e) = sys
            .programs
            .entries
            .iter()
            .find(|e| (e.target as usize) < n * n)
        {
            return Err(format!(
                "entry {} of A is an expression program (not polynomial in the box's variables): the vertex test is sound only for a multi-affine state matrix; certify a box over parameters that enter A as p or 1/p",
                e.target
            ));
        }
        let terms: Vec<Term> = sys
            .terms
            .iter()
            .copied()
            .filter(|t| (t.entry as usize) < n * n)
            .collect();
        let mut count = vec![0u32; n * n];
        let mut degree = vec![0u32; n * n];
        for t in &terms {
            count[t.entry as usize] += 1;
            degree[t.entry as usize] = degree[t.entry as usize].max(t.degree() as u32);
        }
        Ok(CertSystem {
            n,
            nominal: sys.nominal[..n * n].to_vec(),
            terms,
            rounding_count: count.iter().zip(&degree).map(|(c, d)| c + d + 7).collect(),
            vars: sys.vars.clone(),
            model_tol,
        }
        .balanced())
    }

    /// The same family in the coordinates D⁻¹ A(δ) D (module doc), D from
    /// [`osborne_diagonal`] of its size pattern (|Ā_ij|, or Σ |c_V| where
    /// Ā_ij = 0). Left as it is if a scaled coefficient would leave the
    /// normal range.
    fn balanced(self) -> CertSystem {
        let n = self.n;
        let mut size = vec![0.0; n * n];
        for (e, x) in self.nominal.iter().enumerate() {
            size[e] = x.abs();
        }
        for t in &self.terms {
            let e = t.entry as usize;
            if self.nominal[e] == 0.0 {
                size[e] += t.coef.abs();
            }
        }
        let Some(d) = osborne_diagonal(n, &size) else {
            return self;
        };
        let factor: Vec<f64> = (0..n * n).map(|e| d[e % n] / d[e / n]).collect();
        let scaled = |x: f64, e: usize| {
            let y = x * factor[e];
            (x == 0.0 || y.is_normal()).then_some(y)
        };
        let nominal: Option<Vec<f64>> = (0..n * n).map(|e| scaled(self.nominal[e], e)).collect();
        let terms: Option<Vec<Term>> = self
            .terms
            .iter()
            .map(|t| scaled(t.coef, t.entry as usize).map(|coef| Term { coef, ..*t }))
            .collect();
        match (nominal, terms) {
            (Some(nominal), Some(terms)) => CertSystem {
                nominal,
                terms,
                ..self
            },
            _ => self,
        }
    }

    /// A(p) in f64, row-major.
    pub fn a_at(&self, p: &[f64], a: &mut [f64]) {
        let mut delta = [0.0; 1 + 64];
        let mut err = [0.0; 1 + 64];
        deltas(&self.vars, p, &mut delta, &mut err);
        a.copy_from_slice(&self.nominal);
        for t in &self.terms {
            a[t.entry as usize] += t.value(&delta);
        }
    }

    /// A(p) and the entrywise bound R on |Ã − A(δ*)| (module doc).
    pub fn a_with_bounds(&self, p: &[f64], a: &mut [f64], r: &mut [f64]) {
        let form = ExactForm {
            nominal: &self.nominal,
            terms: &self.terms,
            rounding_count: &self.rounding_count,
            vars: &self.vars,
            model_tol: self.model_tol,
        };
        form.values_with_bounds(p, a, r);
    }

    /// For each variable k, ‖∂A/∂z_k‖_F at `centre` times the width of z_k
    /// over [lo, hi]: how much A changes along that axis of the box.
    pub fn influence(&self, centre: &[f64], lo: &[f64], hi: &[f64]) -> Vec<f64> {
        let nv = self.vars.len();
        let mut delta = [0.0; 1 + 64];
        let mut err = [0.0; 1 + 64];
        deltas(&self.vars, centre, &mut delta, &mut err);
        let mut grad = vec![0.0; nv * self.n * self.n];
        let nn = self.n * self.n;
        for t in &self.terms {
            let e = t.entry as usize;
            // ∂/∂δ_k of coef Π δ_j is coef Π_{j ≠ k} δ_j.
            for k in t.variables() {
                let rest = t
                    .variables()
                    .filter(|&j| j != k)
                    .fold(t.coef, |x, j| x * delta[j + 1]);
                grad[k * nn + e] += rest;
            }
        }
        (0..nv)
            .map(|k| {
                let z = |p: f64| match self.vars[k].0 {
                    VarMap::Identity => p,
                    VarMap::Reciprocal => 1.0 / p,
                };
                frobenius(&grad[k * nn..(k + 1) * nn]) * (z(hi[k]) - z(lo[k])).abs()
            })
            .collect()
    }

    /// A(p) as a matrix.
    pub fn matrix(&self, p: &[f64]) -> DMatrix<f64> {
        let mut a = vec![0.0; self.n * self.n];
        self.a_at(p, &mut a);
        DMatrix::from_row_slice(self.n, self.n, &a)
    }
}

/// δ (index 0 is the constant 1) and a bound on each δ's rounding error.
pub(crate) fn deltas(vars: &[(VarMap, f64)], p: &[f64], delta: &mut [f64], err: &mut [f64]) {
    delta[0] = 1.0;
    err[0] = 0.0;
    for (k, (&x, &(map, centre))) in p.iter().zip(vars).enumerate() {
        let (z, ez) = match map {
            VarMap::Identity => (x, 0.0),
            VarMap::Reciprocal => {
                // 4u: a GPU's f64 divide may be off by up to ~2.5 ulp.
                let z = 1.0 / x;
                (z, 4.0 * U * z.abs())
            }
        };
        let d = z - centre;
        delta[k + 1] = d;
        err[k + 1] = ez + 2.0 * U * (d.abs() + ez);
    }
}

/// The most entries an [`ExactForm`] holds: [A; C] and the noise column.
pub(crate) const FORM_ENTRIES_MAX: usize = (MAX_STATES + MAX_OUTPUTS) * MAX_STATES + MAX_STATES;

/// Any list of multi-affine entries (nominal + sparse terms), as
/// [`CertSystem`] holds A's and `robust::ride_certify` the whole [A; C] and
/// the noise column: their values at a point with the module doc's entrywise
/// rounding bound R.
pub(crate) struct ExactForm<'a> {
    pub nominal: &'a [f64],
    pub terms: &'a [Term],
    /// Per entry: its term count + its highest degree + 7.
    pub rounding_count: &'a [u32],
    pub vars: &'a [(VarMap, f64)],
    pub model_tol: f64,
}

impl ExactForm<'_> {
    /// The entries at p and the bound R on |computed − exact| of each.
    pub fn values_with_bounds(&self, p: &[f64], a: &mut [f64], r: &mut [f64]) {
        let mut delta = [0.0; 1 + 64];
        let mut err = [0.0; 1 + 64];
        deltas(self.vars, p, &mut delta, &mut err);
        a.copy_from_slice(self.nominal);
        // r first accumulates Σ|coef| Π g_k (g = |δ| + its error), and
        // `exact` Σ|coef Π δ_k| for the propagated part.
        // On the stack: this runs once per vertex in certify's inner loop.
        let mut stack = [0.0f64; FORM_ENTRIES_MAX];
        let exact = &mut stack[..self.nominal.len()];
        for (e, x) in exact.iter_mut().enumerate() {
            *x = self.nominal[e].abs();
        }
        r.copy_from_slice(exact);
        for t in self.terms {
            let e = t.entry as usize;
            let value = t.value(&delta);
            a[e] += value;
            let g = t
                .variables()
                .fold(t.coef.abs(), |x, k| x * (delta[k + 1].abs() + err[k + 1]));
            r[e] += g;
            exact[e] += value.abs();
        }
        for e in 0..r.len() {
            let propagated = r[e] - exact[e];
            let sum_rounding = gamma(self.rounding_count[e] as usize) * r[e];
            r[e] = 1.01 * (propagated.max(0.0) + sum_rounding) + self.model_tol;
        }
    }
}

/// Pivots above this are refused (as the kernel does: its `HUGE²` in f64).
pub const PIVOT_MAX: f64 = 1e300;

/// Cholesky factorisation in place of the symmetric n × n row-major `h` (lower
/// triangle used); true when every pivot is positive and finite.
pub fn cholesky_succeeds(h: &mut [f64], n: usize) -> bool {
    for j in 0..n {
        let mut d = h[j * n + j];
        for k in 0..j {
            d -= h[j * n + k] * h[j * n + k];
        }
        if !(d > 0.0 && d <= PIVOT_MAX) {
            return false;
        }
        let d = d.sqrt();
        h[j * n + j] = d;
        for i in j + 1..n {
            let mut s = h[i * n + j];
            for k in 0..j {
                s -= h[i * n + k] * h[j * n + k];
            }
            h[i * n + j] = s / d;
        }
    }
    true
}

fn frobenius(x: &[f64]) -> f64 {
    x.iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// Whether the symmetric `p` is proven positive definite (module doc).
pub fn proven_positive_definite(p: &[f64], n: usize) -> bool {
    let tr: f64 = (0..n).map(|i| p[i * n + i]).sum();
    if !(tr > 0.0) {
        return false;
    }
    let s = 8.0 * gamma(n + 2) * tr + 1e-280;
    let mut h = p.to_vec();
    for i in 0..n {
        h[i * n + i] -= s;
    }
    cholesky_succeeds(&mut h, n)
}

/// Whether the exact A at the vertex whose computed matrix is `a` (bound `r`)
/// satisfies AᵀP + PA ≺ 0, proven with rounding accounted for.
pub fn vertex_proven(a: &[f64], r: &[f64], p: &[f64], n: usize) -> bool {
    // P is symmetric, so AᵀP = (PA)ᵀ and −M = −(X + Xᵀ) with X = PA.
    let mut x = [0.0; MAX_STATES * MAX_STATES];
    for i in 0..n {
        let prow = &p[i * n..(i + 1) * n];
        let xrow = &mut x[i * n..(i + 1) * n];
        for (k, &pik) in prow.iter().enumerate() {
            for (xv, &av) in xrow.iter_mut().zip(&a[k * n..(k + 1) * n]) {
                *xv += pik * av;
            }
        }
    }
    let mut h = [0.0; MAX_STATES * MAX_STATES];
    for i in 0..n {
        for j in 0..=i {
            let v = -(x[i * n + j] + x[j * n + i]);
            h[i * n + j] = v;
            h[j * n + i] = v;
        }
    }
    let tr: f64 = (0..n).map(|i| h[i * n + i]).sum();
    if !(tr > 0.0) {
        return false;
    }
    let pf = frobenius(&p[..n * n]);
    let e_form = 2.0 * gamma(n + 1) * frobenius(&a[..n * n]) * pf;
    let e_a = 2.0 * pf * frobenius(&r[..n * n]);
    let s = 2.0 * (e_form + e_a + 4.0 * gamma(n + 2) * tr) + 1e-280;
    for i in 0..n {
        h[i * n + i] -= s;
    }
    cholesky_succeeds(&mut h[..n * n], n)
}

/// A sub-box: lower and upper parameter vectors (every parameter of the
/// family; a fixed one has lo = hi).
#[derive(Clone, Debug, PartialEq)]
pub struct SubBox {
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
}

impl SubBox {
    /// The midpoint.
    pub fn centre(&self) -> Vec<f64> {
        self.lo
            .iter()
            .zip(&self.hi)
            .map(|(a, b)| 0.5 * (a + b))
            .collect()
    }

    /// Parameters that vary in this box.
    pub fn free_axes(&self) -> Vec<usize> {
        (0..self.lo.len())
            .filter(|&k| self.lo[k] < self.hi[k])
            .collect()
    }

    /// Vertex `v` of the free axes `free` (bit j of v picks hi on `free[j]`).
    pub fn vertex(&self, free: &[usize], v: u64, out: &mut [f64]) {
        out.copy_from_slice(&self.lo);
        for (j, &k) in free.iter().enumerate() {
            if v >> j & 1 == 1 {
                out[k] = self.hi[k];
            }
        }
    }
}

/// One box's job for a vertex-check batch: the box and its Lyapunov matrix P.
#[derive(Clone, Debug)]
pub struct VertexJob {
    pub bx: SubBox,
    /// n × n row-major, symmetric, proven positive definite.
    pub p: Vec<f64>,
}

/// P from the box centre: A(c)ᵀP + PA(c) = −I, symmetrised; `None` when the
/// centre is not stable or P is not proven positive definite.
pub fn lyapunov_certificate(sys: &CertSystem, centre: &[f64]) -> Option<Vec<f64>> {
    let a = sys.matrix(centre);
    let z = dominant_eigenvalue(&a)?;
    if z.re >= 0.0 {
        return None;
    }
    let n = sys.n;
    let (x, _) = solve_lyapunov(&a.transpose(), &DMatrix::identity(n, n)).ok()?;
    let mut p = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            p[i * n + j] = 0.5 * (x[(i, j)] + x[(j, i)]);
        }
    }
    proven_positive_definite(&p, n).then_some(p)
}

/// The first vertex (index over the box's free axes) at which the test fails,
/// or `None` when every vertex passes (the box is proven stable). The CPU twin
/// of the GPU kernel: one vertex at a time, stopping at the first failure.
pub fn first_failing_vertex(sys: &CertSystem, job: &VertexJob) -> Option<u64> {
    let n = sys.n;
    let free = job.bx.free_axes();
    let mut v = vec![0.0; job.bx.lo.len()];
    let mut a = vec![0.0; n * n];
    let mut r = vec![0.0; n * n];
    for idx in 0..1u64 << free.len() {
        job.bx.vertex(&free, idx, &mut v);
        sys.a_with_bounds(&v, &mut a, &mut r);
        if !vertex_proven(&a, &r, &job.p, n) {
            return Some(idx);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn system(n: usize, nominal: Vec<f64>, terms: Vec<Term>, vars: usize) -> CertSystem {
        let sys = ParametricSystem {
            programs: Default::default(),
            n_states: n,
            n_outputs: 0,
            nominal,
            noise: vec![0.0; n],
            vars: vec![(VarMap::Identity, 0.0); vars],
            terms,
        };
        CertSystem::new(&sys, 0.0).unwrap()
    }

    #[test]
    fn cholesky_tells_definite_from_indefinite() {
        let mut h = vec![4.0, 2.0, 2.0, 3.0];
        assert!(cholesky_succeeds(&mut h, 2));
        assert!((h[0] - 2.0).abs() < 1e-15 && (h[2] - 1.0).abs() < 1e-15);
        let mut h = vec![1.0, 2.0, 2.0, 1.0];
        assert!(!cholesky_succeeds(&mut h, 2));
        let mut h = vec![1.0, 1.0, 1.0, 1.0]; // singular: not proven
        assert!(!proven_positive_definite(&h.clone(), 2));
        assert!(!cholesky_succeeds(&mut h, 2) || h[3] <= 1e-15);
    }

    #[test]
    fn a_box_straddling_the_boundary_is_never_proven() {
        // A = [[-1, δ1 δ2], [1, -1]]: eigenvalues -1 ± sqrt(δ1 δ2), unstable
        // for δ1 δ2 ≥ 1.
        let sys = system(
            2,
            vec![-1.0, 0.0, 1.0, -1.0],
            vec![Term::pair(1, 1, 0, 1.0)],
            2,
        );
        let bx = |h: f64| SubBox {
            lo: vec![-h, -h],
            hi: vec![h, h],
        };
        let p = lyapunov_certificate(&sys, &[0.0, 0.0]).unwrap();
        let small = VertexJob {
            bx: bx(0.3),
            p: p.clone(),
        };
        assert_eq!(first_failing_vertex(&sys, &small), None);
        let big = VertexJob { bx: bx(1.01), p };
        assert!(first_failing_vertex(&sys, &big).is_some());
    }

    #[test]
    fn the_margin_of_safety_refuses_a_matrix_on_the_boundary() {
        // A with an eigenvalue at exactly 0 has AᵀP + PA singular for a P that
        // proves nothing: the test must refuse it, not round it into a proof.
        let a = [0.0, 1.0, 0.0, -1.0];
        let r = [0.0; 4];
        let p = [1.0, 0.0, 0.0, 1.0];
        assert!(!vertex_proven(&a, &r, &p, 2));
        // A hair inside is still refused when the bound R says the entries
        // may be that far off.
        let a = [-1e-12, 0.0, 0.0, -1.0];
        assert!(vertex_proven(&a, &[0.0; 4], &p, 2));
        assert!(!vertex_proven(&a, &[1e-12, 0.0, 0.0, 0.0], &p, 2));
    }
}
