//! The CPU reference backend: every sweep metric in f64 with nalgebra.
//!
//! This file exists to be the independent twin of the GPU kernels. It is
//! deliberately *not* a transliteration of the shaders: eigenvalues come from
//! nalgebra's balancing and real Schur decomposition, frequency responses from a
//! complex LU solve, so an algorithmic bug in either backend shows up as a
//! disagreement in `tests/gpu_vs_cpu.rs`. It is also the fallback backend when no
//! GPU adapter exists, so it is parallel (rayon, in chunks of points) and uses
//! fixed-size (stack) nalgebra matrices, one monomorphisation per state count.
//!
//! Per point (see [`super::metrics`] for the metric definitions):
//!
//! ```text
//!   S(p) = [A; C]                                   (ParametricSystem::evaluate)
//!   A_b  = D⁻¹ A D                                  (Parlett–Reinsch balancing)
//!   A_b  = Q T Qᵀ,  λ = eig of the 1×1 / 2×2 blocks of T   (nalgebra Schur, capped)
//!          only if that fails: λ by Francis QR with exceptional shifts
//!          (analysis::hqr, same cap) before the point is flagged
//!   x(ω̃) = (jω̃ I − A)⁻¹ d,  y = C x                (complex LU, partial pivoting)
//! ```
use super::metrics::{
    check_inputs, clear_ride_metrics, write_eigen_metrics, MetricSpec, PointSet, RecordLayout,
    RideSpec, SweepError,
};
use super::parametric::{ParametricSystem, MAX_OUTPUTS, MAX_STATES};
use super::ride::{
    for_each_node, peak_iterations, poles_hz as ride_poles, refine_peak, PeakTracker,
};
use crate::analysis::hqr::{self, HqrOptions};
use crate::analysis::power_of_two_exponent;
use nalgebra::linalg::balancing::balance_parlett_reinsch;
use nalgebra::{Complex, SMatrix, SVector};
use rayon::prelude::*;

/// Points per rayon task: large enough to amortise scheduling, small enough to
/// balance two to a few dozen cores.
const POINTS_PER_TASK: usize = 512;

/// Entries larger than this make a point "not converged": their squares would
/// overflow the balancing norms (and no physical TRACV matrix comes near it).
const MAX_ENTRY: f64 = 1e150;

/// Evaluate every metric of `spec` at every point of `points`, writing
/// `count × layout.len()` f64 values to `out` in [`RecordLayout`] order.
///
/// Errors only on malformed input (see [`check_inputs`]); numerical failure at a
/// point is a record with `converged = 0`.
pub fn evaluate_cpu(
    sys: &ParametricSystem,
    spec: &MetricSpec,
    points: &PointSet,
    out: &mut [f64],
) -> Result<(), SweepError> {
    let (layout, count) = check_inputs(sys, spec, points, out.len())?;
    if count == 0 {
        return Ok(());
    }
    let stride = layout.len();
    let n_params = sys.vars.len();
    // S = [A; C], then the noise column d.
    let entries = (sys.n_states + sys.n_outputs + 1) * sys.n_states;
    out.par_chunks_mut(stride * POINTS_PER_TASK)
        .enumerate()
        .for_each(|(task, block)| {
            let mut params = vec![0.0; n_params];
            let mut s = [0.0f64; (MAX_STATES + MAX_OUTPUTS + 1) * MAX_STATES];
            for (j, rec) in block.chunks_mut(stride).enumerate() {
                let i = (task * POINTS_PER_TASK + j) as u64;
                points.point(i, &mut params);
                sys.evaluate(&params, &mut s[..entries]);
                evaluate_point(sys, spec, &layout, &s[..entries], rec);
            }
        });
    Ok(())
}

/// Output frequency response y(jω̃) = C (jω̃ I − A)⁻¹ d of the system at
/// parameters `params` (for tests and diagnostics). `None` if jω̃ I − A is
/// singular or the inputs are malformed.
pub fn frequency_response(
    sys: &ParametricSystem,
    params: &[f64],
    omega: f64,
) -> Option<Vec<Complex<f64>>> {
    super::metrics::validate_system(sys).ok()?;
    if params.len() != sys.vars.len() {
        return None;
    }
    let mut s = vec![0.0; (sys.n_states + sys.n_outputs + 1) * sys.n_states];
    sys.evaluate(params, &mut s);
    let n = sys.n_states;
    let d0 = (n + sys.n_outputs) * n;
    let m = nalgebra::DMatrix::from_fn(n, n, |i, j| {
        let diag = if i == j {
            Complex::new(0.0, omega)
        } else {
            Complex::new(0.0, 0.0)
        };
        diag - Complex::new(s[i * n + j], 0.0)
    });
    let d = nalgebra::DVector::from_fn(n, |i, _| Complex::new(s[d0 + i], 0.0));
    let x = m.lu().solve(&d)?;
    Some(
        (0..sys.n_outputs)
            .map(|r| (0..n).map(|j| x[j] * s[(n + r) * n + j]).sum())
            .collect(),
    )
}

/// The second eigenvalue algorithm, tried only where nalgebra's Schur did not
/// converge (it has no exceptional shifts) or gave a non-finite value: LAPACK
/// `dlahqr`-style Francis QR with exceptional shifts ([`hqr`]) on the same
/// scaled, balanced matrix, under the same cap of `max_iter` Francis steps.
/// `None` here is what makes a point `converged = 0`.
fn second_eigenvalue_algorithm(
    balanced: &nalgebra::DMatrix<f64>,
    max_iter: u32,
    scale: f64,
    out: &mut [(f64, f64)],
) -> Option<()> {
    let eig = hqr::eigenvalues(balanced, HqrOptions::capped(max_iter.max(1) as usize))?;
    for (slot, e) in out.iter_mut().zip(&eig) {
        *slot = (e.re * scale, e.im * scale);
    }
    out.iter()
        .all(|e| e.0.is_finite() && e.1.is_finite())
        .then_some(())
}

/// One point: dispatch on the state count to a fixed-size implementation.
fn evaluate_point(
    sys: &ParametricSystem,
    spec: &MetricSpec,
    layout: &RecordLayout,
    s: &[f64],
    rec: &mut [f64],
) {
    match sys.n_states {
        1 => fixed1::point(sys, spec, layout, s, rec),
        2 => fixed2::point(sys, spec, layout, s, rec),
        3 => fixed3::point(sys, spec, layout, s, rec),
        4 => fixed4::point(sys, spec, layout, s, rec),
        5 => fixed5::point(sys, spec, layout, s, rec),
        6 => fixed6::point(sys, spec, layout, s, rec),
        7 => fixed7::point(sys, spec, layout, s, rec),
        8 => fixed8::point(sys, spec, layout, s, rec),
        9 => fixed9::point(sys, spec, layout, s, rec),
        10 => fixed10::point(sys, spec, layout, s, rec),
        11 => fixed11::point(sys, spec, layout, s, rec),
        _ => fixed12::point(sys, spec, layout, s, rec),
    }
}

/// The per-point code for one state count `N`, on stack matrices
/// (`SMatrix<f64, N, N>`): nalgebra's generic bounds are only satisfied for
/// concrete sizes, so a macro stamps out one module per N.
macro_rules! fixed_size_point {
    ($module:ident, $n:literal) => {
        mod $module {
            use super::*;
            const N: usize = $n;

            /// A scaled by an exact power of two to max |a_ij| ∈ [1, 2), then
            /// balanced: (that matrix, the balancing D, the exponent e). The
            /// eigenvalues and the ride basis both start from it.
            fn scaled_balanced(
                a: &SMatrix<f64, N, N>,
            ) -> (SMatrix<f64, N, N>, SVector<f64, N>, i32) {
                let amax = a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                let e = power_of_two_exponent(amax);
                let mut scaled = a * 2f64.powi(-e);
                let dsc = balance_parlett_reinsch(&mut scaled);
                (scaled, dsc, e)
            }

            /// The eigenvalues of A by balancing and a capped real Schur
            /// decomposition; `None` if QR did not converge within `max_iter`
            /// iterations or the matrix is not finite (or beyond ±1e150).
            /// `Some(schur)` holds the Schur form of [`scaled_balanced`]'s
            /// matrix where nalgebra's Schur gave the eigenvalues (`None`
            /// where `analysis::hqr` did), for the ride metrics to reuse.
            fn eigenvalues(
                a: &SMatrix<f64, N, N>,
                max_iter: u32,
                out: &mut [(f64, f64)],
            ) -> Option<Option<Schur<N>>> {
                if !a.iter().all(|v| v.is_finite() && v.abs() <= MAX_ENTRY) {
                    return None;
                }
                // Scaled by a power of two first: nalgebra rescales T before
                // `complex_eigenvalues`, whose h_{k+1,k}·h_{k,k+1} underflows
                // (a complex pair of a 1e-170 matrix became a real double
                // root) and whose balancing norms square the entries.
                let (balanced, _, e) = scaled_balanced(a);
                let scale = 2f64.powi(e);
                // nalgebra gives up when its pass count *reaches* `max_niter`
                // (even on the pass that converged): + 1 makes the cap "more
                // than max_iter passes", as MetricSpec documents.
                let cap = max_iter.max(1).saturating_add(1) as usize;
                if let Some(schur) = nalgebra::Schur::try_new(balanced, f64::EPSILON, cap) {
                    let eig = schur.complex_eigenvalues();
                    for (slot, e) in out.iter_mut().zip(eig.iter()) {
                        *slot = (e.re * scale, e.im * scale);
                    }
                    if out.iter().all(|e| e.0.is_finite() && e.1.is_finite()) {
                        return Some(Some(schur));
                    }
                }
                let balanced = nalgebra::DMatrix::from_fn(N, N, |i, j| balanced[(i, j)]);
                second_eigenvalue_algorithm(&balanced, max_iter, scale, out).map(|()| None)
            }

            pub(super) fn point(
                sys: &ParametricSystem,
                spec: &MetricSpec,
                layout: &RecordLayout,
                s: &[f64],
                rec: &mut [f64],
            ) {
                let a = SMatrix::<f64, N, N>::from_fn(|i, j| s[i * N + j]);
                let mut eigs = [(0.0, 0.0); MAX_STATES];
                let found = eigenvalues(&a, spec.max_qr_iterations, &mut eigs[..N]);
                let stable =
                    write_eigen_metrics(layout, found.is_some().then_some(&mut eigs[..N]), rec);
                let Some(ride) = &spec.ride else { return };
                let c_ok = s[N * N..].iter().all(|v| v.is_finite());
                if !stable || !c_ok {
                    clear_ride_metrics(layout, rec);
                    return;
                }
                let schur = found.flatten();
                ride_metrics(sys, ride, layout, &a, schur, &s[N * N..], &eigs[..N], rec);
            }

            /// Ride metrics of a stable point (see `metrics` and `ride`):
            /// balance (nalgebra), real Schur form T = Qᵀ A_b Q (`schur` from
            /// the eigenvalues where there is one, else nalgebra's Schur
            /// here, else the Hessenberg form), the Lyapunov equation for the
            /// totals, and the pole-placed quadrature with one solve per node.
            #[allow(clippy::too_many_arguments)]
            fn ride_metrics(
                sys: &ParametricSystem,
                ride: &RideSpec,
                layout: &RecordLayout,
                a: &SMatrix<f64, N, N>,
                schur: Option<Schur<N>>,
                c: &[f64],
                eigs: &[(f64, f64)],
                rec: &mut [f64],
            ) {
                // Balance on a copy scaled by a power of two (D is scale
                // invariant; the norms of the unscaled matrix could overflow).
                let (scaled, dsc, e) = scaled_balanced(a);
                let a_b = scaled * 2f64.powi(e);
                let m = sys.n_outputs;
                // `c` holds C's rows, then the noise column d.
                let b_b = SVector::<f64, N>::from_fn(|i, _| c[m * N + i] / dsc[i]);
                let c_b = nalgebra::DMatrix::<f64>::from_fn(m, N, |r, j| c[r * N + j] * dsc[j]);
                // The real Schur form T = Qᵀ A_b Q (of the scaled copy, then
                // scaled back by the exact power of two), else the
                // Hessenberg form: both are upper Hessenberg, and a
                // quasi-triangular T makes every frequency node a back
                // substitution (see `HessenbergSystem::response`).
                let schur =
                    schur.or_else(|| nalgebra::Schur::try_new(scaled, f64::EPSILON, 100 * N));
                let (q, mut h) = match schur {
                    Some(schur) => {
                        let (q, t) = schur.unpack();
                        (q, t * 2f64.powi(e))
                    }
                    None => {
                        let q = nalgebra::linalg::Hessenberg::new(a_b).q();
                        (q, q.transpose() * a_b * q)
                    }
                };
                for i in 0..N {
                    for j in 0..i.saturating_sub(1) {
                        h[(i, j)] = 0.0;
                    }
                }
                let hb = q.transpose() * b_b;
                let hc = &c_b * q;
                let hess = HessenbergSystem::<N>::new(
                    std::array::from_fn(|i| std::array::from_fn(|j| h[(i, j)])),
                    std::array::from_fn(|i| hb[i]),
                    std::array::from_fn(|r| {
                        std::array::from_fn(|j| if r < m { hc[(r, j)] } else { 0.0 })
                    }),
                    m,
                );
                let x = lyapunov_symmetric(&a_b, &b_b);
                write_ride_metrics(
                    ride,
                    layout,
                    &hess,
                    x.as_ref().map(|x| (x, &c_b)),
                    eigs,
                    rec,
                );
            }
        }
    };
}

/// nalgebra's real Schur decomposition of an N × N stack matrix.
type Schur<const N: usize> = nalgebra::Schur<f64, nalgebra::Const<N>>;

/// A point's system in orthogonal coordinates: H = Qᵀ A Q upper Hessenberg
/// (the real Schur form where it converged), b = Qᵀ D⁻¹ d, C ← C D Q (`m`
/// outputs used). Sized by the state count `S`, so that the per-node solves
/// below run on fixed-size stack arrays.
struct HessenbergSystem<const S: usize> {
    m: usize,
    h: [[f64; S]; S],
    b: [f64; S],
    c: [[f64; S]; MAX_OUTPUTS],
    /// No two consecutive subdiagonal entries are non-zero: H is
    /// quasi-triangular (1 × 1 and 2 × 2 diagonal blocks).
    quasi_triangular: bool,
}

impl<const S: usize> HessenbergSystem<S> {
    fn new(
        h: [[f64; S]; S],
        b: [f64; S],
        c: [[f64; S]; MAX_OUTPUTS],
        m: usize,
    ) -> HessenbergSystem<S> {
        let quasi_triangular = (2..S).all(|k| h[k][k - 1] == 0.0 || h[k - 1][k - 2] == 0.0);
        HessenbergSystem {
            m,
            h,
            b,
            c,
            quasi_triangular,
        }
    }

    /// |y_r(jω̃)|² for every output r, y = (jω̃ I − H)⁻¹ b: by block back
    /// substitution where H is quasi-triangular, else by elimination.
    fn response(&self, omega: f64, out: &mut [f64; MAX_OUTPUTS]) {
        let (yr, yi) = if self.quasi_triangular {
            self.solve_quasi_triangular(omega)
        } else {
            self.solve_hessenberg(omega)
        };
        for (slot, c) in out.iter_mut().zip(&self.c).take(self.m) {
            let (mut zr, mut zi) = (0.0, 0.0);
            for j in 0..S {
                zr += c[j] * yr[j];
                zi += c[j] * yi[j];
            }
            let v = zr * zr + zi * zi;
            *slot = if v.is_finite() { v } else { f64::INFINITY };
        }
    }

    /// (jω̃ I − T) y = b for quasi-triangular T, bottom up: a 1 × 1 block
    /// divides by jω̃ − t_kk, a 2 × 2 block is solved by elimination with
    /// partial pivoting. T is real, so the sums are real × complex: about a
    /// quarter of the arithmetic of [`Self::solve_hessenberg`].
    fn solve_quasi_triangular(&self, omega: f64) -> ([f64; S], [f64; S]) {
        let h = &self.h;
        let mut yr = [0.0f64; S];
        let mut yi = [0.0f64; S];
        // b_k − Σ_{j ≥ from} (jω̃ I − T)_kj y_j = b_k + Σ_{j ≥ from} t_kj y_j.
        let residual = |k: usize, from: usize, yr: &[f64; S], yi: &[f64; S]| {
            let (mut rr, mut ri) = (self.b[k], 0.0);
            for j in from..S {
                rr += h[k][j] * yr[j];
                ri += h[k][j] * yi[j];
            }
            Complex::new(rr, ri)
        };
        let mut k = S;
        while k > 0 {
            let lo = k - 1;
            if lo > 0 && h[lo][lo - 1] != 0.0 {
                let p = lo - 1;
                let mut r1 = residual(p, k, &yr, &yi);
                let mut r2 = residual(lo, k, &yr, &yi);
                // [[jω̃ − t_pp, −t_p,lo], [−t_lo,p, jω̃ − t_lo,lo]] [y_p, y_lo] = [r1, r2].
                let mut m11 = Complex::new(-h[p][p], omega);
                let mut m12 = Complex::new(-h[p][lo], 0.0);
                let mut m21 = Complex::new(-h[lo][p], 0.0);
                let mut m22 = Complex::new(-h[lo][lo], omega);
                if m21.norm_sqr() > m11.norm_sqr() {
                    std::mem::swap(&mut m11, &mut m21);
                    std::mem::swap(&mut m12, &mut m22);
                    std::mem::swap(&mut r1, &mut r2);
                }
                let mu = m21 / m11;
                let y2 = (r2 - mu * r1) / (m22 - mu * m12);
                let y1 = (r1 - m12 * y2) / m11;
                (yr[p], yi[p], yr[lo], yi[lo]) = (y1.re, y1.im, y2.re, y2.im);
                k = p;
            } else {
                let r = residual(lo, k, &yr, &yi);
                let y = r / Complex::new(-h[lo][lo], omega);
                (yr[lo], yi[lo]) = (y.re, y.im);
                k = lo;
            }
        }
        (yr, yi)
    }

    /// (jω̃ I − H) y = b for upper Hessenberg H by Gaussian elimination with
    /// partial pivoting between neighbouring rows (O(n²)); not finite where
    /// the matrix is singular.
    ///
    /// The same steps, in split real and imaginary parts, as `response` in
    /// `shaders/frequency_response.wgsl`: the current pivot row (c) meets the
    /// next row of jω̃ I − H (n), the larger |·| of their k-th entries becomes
    /// row k of U, and 1/U_kk is kept so that back substitution multiplies.
    fn solve_hessenberg(&self, omega: f64) -> ([f64; S], [f64; S]) {
        let h = &self.h;
        let mut cr: [f64; S] = std::array::from_fn(|j| -h[0][j]);
        let mut ci = [0.0f64; S];
        ci[0] = omega;
        let (mut rhs_r, mut rhs_i) = (self.b[0], 0.0f64);
        let mut ur = [[0.0f64; S]; S];
        let mut ui = [[0.0f64; S]; S];
        let mut yr = [0.0f64; S];
        let mut yi = [0.0f64; S];
        let mut dr = [0.0f64; S];
        let mut di = [0.0f64; S];
        for k in 0..S - 1 {
            // Row k + 1 of jω̃ I − H: zero left of column k (H is Hessenberg).
            let mut nr: [f64; S] = std::array::from_fn(|j| -h[k + 1][j]);
            let mut ni = [0.0f64; S];
            ni[k + 1] = omega;
            let (mut nrhs_r, mut nrhs_i) = (self.b[k + 1], 0.0f64);
            if nr[k] * nr[k] > cr[k] * cr[k] + ci[k] * ci[k] {
                for j in k..S {
                    std::mem::swap(&mut cr[j], &mut nr[j]);
                    std::mem::swap(&mut ci[j], &mut ni[j]);
                }
                std::mem::swap(&mut rhs_r, &mut nrhs_r);
                std::mem::swap(&mut rhs_i, &mut nrhs_i);
            }
            // inv = 1/c_k, μ = n_k·inv; row k+1 ← row k+1 − μ·row k.
            let den = 1.0 / (cr[k] * cr[k] + ci[k] * ci[k]);
            let (inv_r, inv_i) = (cr[k] * den, -ci[k] * den);
            let mu_r = nr[k] * inv_r - ni[k] * inv_i;
            let mu_i = nr[k] * inv_i + ni[k] * inv_r;
            for j in k + 1..S {
                nr[j] -= mu_r * cr[j] - mu_i * ci[j];
                ni[j] -= mu_r * ci[j] + mu_i * cr[j];
            }
            ur[k][k..].copy_from_slice(&cr[k..]);
            ui[k][k..].copy_from_slice(&ci[k..]);
            nrhs_r -= mu_r * rhs_r - mu_i * rhs_i;
            nrhs_i -= mu_r * rhs_i + mu_i * rhs_r;
            (yr[k], yi[k], dr[k], di[k]) = (rhs_r, rhs_i, inv_r, inv_i);
            (cr, ci, rhs_r, rhs_i) = (nr, ni, nrhs_r, nrhs_i);
        }
        let k = S - 1;
        ur[k][k] = cr[k];
        ui[k][k] = ci[k];
        let den = 1.0 / (cr[k] * cr[k] + ci[k] * ci[k]);
        (yr[k], yi[k], dr[k], di[k]) = (rhs_r, rhs_i, cr[k] * den, -ci[k] * den);
        // Back substitution, bottom up: y_k = (rhs_k − Σ_{j>k} U_kj y_j)·(1/U_kk).
        for k in (0..S).rev() {
            let (mut tr, mut ti) = (yr[k], yi[k]);
            for j in k + 1..S {
                tr -= ur[k][j] * yr[j] - ui[k][j] * yi[j];
                ti -= ur[k][j] * yi[j] + ui[k][j] * yr[j];
            }
            yr[k] = tr * dr[k] - ti * di[k];
            yi[k] = tr * di[k] + ti * dr[k];
        }
        (yr, yi)
    }
}

/// Solve A X + X Aᵀ + b bᵀ = 0 for symmetric X in its n(n+1)/2 unknowns
/// x_ij (i ≤ j) by nalgebra's LU: row (i, j) holds Σ_k a_ik x_kj + Σ_k a_jk x_ik.
/// `None` if singular or not finite (not for a stable A).
fn lyapunov_symmetric<const N: usize>(
    a: &SMatrix<f64, N, N>,
    b: &SVector<f64, N>,
) -> Option<nalgebra::DMatrix<f64>> {
    let idx = |i: usize, j: usize| {
        let (i, j) = if i <= j { (i, j) } else { (j, i) };
        i * N - i * (i + 1) / 2 + j
    };
    let nl = N * (N + 1) / 2;
    let mut l = nalgebra::DMatrix::<f64>::zeros(nl, nl);
    let mut rhs = nalgebra::DVector::<f64>::zeros(nl);
    for i in 0..N {
        for j in i..N {
            let r = idx(i, j);
            for k in 0..N {
                l[(r, idx(k, j))] += a[(i, k)];
                l[(r, idx(i, k))] += a[(j, k)];
            }
            rhs[r] = -b[i] * b[j];
        }
    }
    let x = l.lu().solve(&rhs)?;
    let full = nalgebra::DMatrix::from_fn(N, N, |i, j| x[idx(i, j)]);
    full.iter().all(|v| v.is_finite()).then_some(full)
}

/// Write the ride columns of one stable point from its Hessenberg system, its
/// covariance X with the (balanced) output rows, and its eigenvalues.
fn write_ride_metrics<const S: usize>(
    ride: &RideSpec,
    layout: &RecordLayout,
    sys: &HessenbergSystem<S>,
    cov: Option<(&nalgebra::DMatrix<f64>, &nalgebra::DMatrix<f64>)>,
    eigs: &[(f64, f64)],
    rec: &mut [f64],
) {
    let m = sys.m;
    let na = layout.n_accel;
    if let Some(off) = layout.rms {
        for i in 0..m {
            rec[off + i] = match cov {
                Some((x, c)) => {
                    let row = c.row(i);
                    let q = (row * x * row.transpose())[(0, 0)];
                    (ride.mean_square_scale(i) * q.max(0.0)).sqrt()
                }
                None => f64::NAN,
            };
        }
    }
    if na == 0 {
        return;
    }
    let extra: &[(f64, f64)] = ride.weighted.as_ref().map_or(&[], |w| &w.poles_hz);
    let poles = ride_poles(eigs, ride.omega_scale, extra);
    let psd = |f: f64, out: &mut [f64; MAX_OUTPUTS]| {
        sys.response(ride.omega_scale * f, out);
        for (i, v) in out.iter_mut().enumerate().take(m) {
            *v *= ride.psd_scale[i];
        }
    };
    let nb = ride.n_bands();
    let mut band = vec![0.0f64; nb * na];
    let mut wk = [0.0f64; MAX_OUTPUTS];
    let start = ride.peak_range_hz.0;
    let mut peaks = [PeakTracker::new(start); MAX_OUTPUTS];
    let mut prev_peak_f = start;
    let mut g = [0.0f64; MAX_OUTPUTS];
    let exact = for_each_node(&ride.rule, &ride.segments, &poles, |si, f, w| {
        let seg = &ride.segments[si];
        psd(f, &mut g);
        if let Some(b) = seg.band {
            for i in 0..na {
                band[b * na + i] += w * g[i];
            }
        }
        if seg.weighted {
            let ww = ride
                .weighted
                .as_ref()
                .map_or(0.0, |s| s.magnitude_squared(f));
            for i in 0..na {
                wk[i] += w * ww * g[i];
            }
        }
        if seg.peak {
            for i in 0..na {
                peaks[i].offer(prev_peak_f, f, g[i]);
            }
            prev_peak_f = f;
        }
    });
    if let (Some(op), Some(of)) = (layout.peak_psd, layout.peak_freq_hz) {
        let iters = peak_iterations(true);
        for i in 0..na {
            let t = &mut peaks[i];
            t.finish(ride.peak_range_hz.1);
            let (f, v) = refine_peak(t, ride.peak_range_hz, iters, |f| {
                psd(f, &mut g);
                g[i]
            });
            rec[op + i] = v;
            rec[of + i] = f;
        }
    }
    if let Some(off) = layout.iso_margin {
        for i in 0..na {
            rec[off + i] = if exact {
                (0..nb)
                    .map(|b| band[b * na + i].sqrt() / ride.bands[b].2)
                    .fold(f64::NEG_INFINITY, f64::max)
            } else {
                f64::NAN
            };
        }
    }
    if let (Some(off), Some(w)) = (layout.wk_rms, &ride.weighted) {
        for i in 0..na {
            rec[off + i] = if exact {
                w.unit_factor * wk[i].sqrt()
            } else {
                f64::NAN
            };
        }
    }
}

fixed_size_point!(fixed1, 1);
fixed_size_point!(fixed2, 2);
fixed_size_point!(fixed3, 3);
fixed_size_point!(fixed4, 4);
fixed_size_point!(fixed5, 5);
fixed_size_point!(fixed6, 6);
fixed_size_point!(fixed7, 7);
fixed_size_point!(fixed8, 8);
fixed_size_point!(fixed9, 9);
fixed_size_point!(fixed10, 10);
fixed_size_point!(fixed11, 11);
fixed_size_point!(fixed12, 12);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sweep::metrics::GridAxis;
    use crate::sweep::parametric::{Term, VarMap};

    /// The per-node solve on the real Schur form (1 × 1 and 2 × 2 blocks)
    /// agrees with the Hessenberg elimination on the same T and with a dense
    /// complex LU of jω I − A in the original coordinates, on seeded random
    /// 6 × 6 systems (complex pairs and real eigenvalues) at frequencies from
    /// far below to far above the spectrum.
    #[test]
    fn schur_back_substitution_matches_elimination_and_dense_lu() {
        use rand::{Rng, SeedableRng};
        const S: usize = 6;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut blocks_seen = 0;
        for _ in 0..50 {
            let a = SMatrix::<f64, S, S>::from_fn(|_, _| rng.random_range(-1.0..1.0));
            let b = SVector::<f64, S>::from_fn(|_, _| rng.random_range(-1.0..1.0));
            let c = SVector::<f64, S>::from_fn(|_, _| rng.random_range(-1.0..1.0));
            let (q, t) = nalgebra::Schur::try_new(a, f64::EPSILON, 100 * S)
                .unwrap()
                .unpack();
            let (tb, tc) = (q.transpose() * b, q.transpose() * c);
            let mut cm = [[0.0; S]; MAX_OUTPUTS];
            cm[0] = std::array::from_fn(|j| tc[j]);
            let sys = HessenbergSystem::<S>::new(
                std::array::from_fn(|i| {
                    std::array::from_fn(|j| if i > j + 1 { 0.0 } else { t[(i, j)] })
                }),
                std::array::from_fn(|i| tb[i]),
                cm,
                1,
            );
            assert!(sys.quasi_triangular);
            blocks_seen += (1..S).filter(|&k| sys.h[k][k - 1] != 0.0).count();
            for &w in &[1e-4, 0.3, 1.0, 3.0, 1e4] {
                let (qr, qi) = sys.solve_quasi_triangular(w);
                let (hr, hi) = sys.solve_hessenberg(w);
                let m = nalgebra::DMatrix::<Complex<f64>>::from_fn(S, S, |i, j| {
                    Complex::new(-a[(i, j)], if i == j { w } else { 0.0 })
                });
                let rhs = nalgebra::DVector::from_fn(S, |i, _| Complex::new(b[i], 0.0));
                let y = m.lu().solve(&rhs).unwrap();
                let dense: Complex<f64> = (0..S).map(|i| y[i] * c[i]).sum();
                let scale = y.iter().map(|v| v.norm()).fold(0.0, f64::max);
                for j in 0..S {
                    let d = Complex::new(qr[j] - hr[j], qi[j] - hi[j]).norm();
                    assert!(d <= 1e-12 * scale, "ω {w}: y_{j} differs by {d:e}");
                }
                let yq: Complex<f64> = (0..S).map(|j| Complex::new(qr[j], qi[j]) * tc[j]).sum();
                let e = (yq - dense).norm();
                assert!(e <= 1e-12 * scale, "ω {w}: C y {yq} vs dense {dense}");
            }
        }
        assert!(blocks_seen > 20, "only {blocks_seen} 2 × 2 blocks");
    }

    /// A = V · blockdiag(λ) · V⁻¹ with λ = {−0.5 ± 2j, −1, 0.3, −2 ± 0.5j}.
    fn known_system() -> (ParametricSystem, Vec<(f64, f64)>) {
        let n = 6;
        let mut blocks = nalgebra::DMatrix::<f64>::zeros(n, n);
        let put2 = |m: &mut nalgebra::DMatrix<f64>, k: usize, s: f64, w: f64| {
            m[(k, k)] = s;
            m[(k, k + 1)] = w;
            m[(k + 1, k)] = -w;
            m[(k + 1, k + 1)] = s;
        };
        put2(&mut blocks, 0, -0.5, 2.0);
        blocks[(2, 2)] = -1.0;
        blocks[(3, 3)] = 0.3;
        put2(&mut blocks, 4, -2.0, 0.5);
        let v = nalgebra::DMatrix::from_fn(n, n, |i, j| {
            if i == j {
                2.0
            } else {
                ((i * 7 + j * 3) % 5) as f64 * 0.2 - 0.4
            }
        });
        let a = &v * blocks * v.clone().try_inverse().unwrap();
        let mut nominal: Vec<f64> = (0..n * n).map(|k| a[(k / n, k % n)]).collect();
        nominal.extend(std::iter::repeat_n(1.0, n)); // one output row
        let sys = ParametricSystem {
            programs: Default::default(),
            n_states: n,
            n_outputs: 1,
            nominal,
            noise: vec![1.0; n],
            vars: vec![(VarMap::Reciprocal, 1.0)],
            // A += δ·I shifts every eigenvalue by δ = 1/p − 1.
            terms: (0..n)
                .map(|i| Term {
                    entry: (i * n + i) as u32,
                    a: 1,
                    b: 0,
                    coef: 1.0,
                })
                .collect(),
        };
        let mut eigs = vec![
            (-0.5, 2.0),
            (-0.5, -2.0),
            (-1.0, 0.0),
            (0.3, 0.0),
            (-2.0, 0.5),
            (-2.0, -0.5),
        ];
        crate::sweep::metrics::sort_eigenvalues(&mut eigs);
        (sys, eigs)
    }

    #[test]
    fn eigenvalues_of_a_known_matrix() {
        let (sys, expected) = known_system();
        let spec = MetricSpec {
            eigenvalues: true,
            ride: None,
            max_qr_iterations: 200,
        };
        let layout = RecordLayout::new(6, 1, &spec);
        // p = 1 (δ = 0) and p = 0.5 (δ = 1: every eigenvalue + 1).
        let params = [1.0, 0.5];
        let mut out = vec![0.0; 2 * layout.len()];
        evaluate_cpu(
            &sys,
            &spec,
            &PointSet::Samples { params: &params },
            &mut out,
        )
        .unwrap();
        let off = layout.eigenvalues.unwrap();
        for (pt, shift) in [(0usize, 0.0), (1, 1.0)] {
            let rec = &out[pt * layout.len()..(pt + 1) * layout.len()];
            for (k, e) in expected.iter().enumerate() {
                let (re, im) = (rec[off + 2 * k], rec[off + 2 * k + 1]);
                assert!(
                    (re - e.0 - shift).abs() < 1e-10 && (im - e.1).abs() < 1e-10,
                    "point {pt} eigenvalue {k}: got {re}+{im}j, expected {}+{}j",
                    e.0 + shift,
                    e.1
                );
            }
            assert_eq!(rec[RecordLayout::CONVERGED], 1.0);
            assert!((rec[RecordLayout::SPECTRAL_ABSCISSA] - 0.3 - shift).abs() < 1e-10);
            assert_eq!(rec[RecordLayout::STABLE], 0.0);
        }
        // Damping of −0.5 ± 2j at δ = 0: 0.5/√4.25; of −2 ± 0.5j: 2/√4.25.
        let zeta = out[RecordLayout::MIN_DAMPING];
        assert!((zeta - 0.5 / 4.25f64.sqrt()).abs() < 1e-10, "{zeta}");
    }

    #[test]
    fn tiny_iteration_cap_is_flagged_not_converged() {
        let (sys, _) = known_system();
        let spec = MetricSpec {
            eigenvalues: true,
            ride: None,
            max_qr_iterations: 1,
        };
        let layout = RecordLayout::new(6, 1, &spec);
        let mut out = vec![0.0; layout.len()];
        evaluate_cpu(&sys, &spec, &PointSet::Samples { params: &[1.0] }, &mut out).unwrap();
        assert_eq!(out[RecordLayout::CONVERGED], 0.0);
        assert_eq!(out[RecordLayout::STABLE], 0.0);
        assert!(out[RecordLayout::SPECTRAL_ABSCISSA].is_nan());
        assert!(out[layout.eigenvalues.unwrap()].is_nan());
    }

    /// x' = −a x + η, y = x, unit-intensity η: the variance is exactly 1/(2a) =
    /// (1/π)∫₀^∞ dω/(ω² + a²) = ∫₀^∞ 2|H(j2πf)|² df, i.e. the one-sided PSD in Hz
    /// with ω̃ = 2π f is psd_scale·|H|² with psd_scale = 2.
    #[test]
    fn ride_rms_of_first_order_lag() {
        let a = 0.7;
        let sys = ParametricSystem {
            programs: Default::default(),
            n_states: 1,
            n_outputs: 1,
            nominal: vec![-a, 1.0],
            noise: vec![1.0],
            vars: vec![(VarMap::Identity, 0.0)],
            terms: vec![Term {
                entry: 0,
                a: 1,
                b: 0,
                coef: 1.0,
            }], // A = −a + p
        };
        let (f_lo, f_hi) = (1e-5, 1e4);
        let ride = RideSpec::new(
            (f_lo, f_hi),
            2.0 * std::f64::consts::PI,
            vec![2.0],
            1,
            &[(1e-5, 1.0, 1.0), (1.0, 1e4, 0.0)],
            None,
        )
        .unwrap();
        let spec = MetricSpec {
            eigenvalues: false,
            ride: Some(ride),
            max_qr_iterations: 10,
        };
        let layout = RecordLayout::new(1, 1, &spec);
        // p = 0 (stable, a = 0.7) and p = 1 (unstable: A = +0.3).
        let axes = [GridAxis {
            param: 0,
            lo: 0.0,
            hi: 1.0,
            steps: 2,
            log: false,
        }];
        let pts = PointSet::Grid {
            axes: &axes,
            nominal: &[0.0],
            first: 0,
            count: 2,
        };
        let mut out = vec![0.0; 2 * layout.len()];
        evaluate_cpu(&sys, &spec, &pts, &mut out).unwrap();
        let rms = out[layout.rms.unwrap()];
        // The total is the Lyapunov value: exact, not a truncated integral.
        let exact = 1.0 / (2.0 * a);
        let got = rms * rms;
        assert!(
            (got - exact).abs() < 1e-12 * exact,
            "ms {got} vs exact {exact}"
        );
        // PSD 2/((2πf)² + a²) decreases: the peak is at the range start.
        let peak = out[layout.peak_psd.unwrap()];
        assert!(
            (peak - 2.0 / (a * a + (2.0 * std::f64::consts::PI * f_lo).powi(2))).abs()
                < 1e-12 * peak
        );
        // The arg-max is the range start; golden-section search approaches it
        // to within the flatness of the PSD there (PSD(f) − PSD(f_lo) ~ f²).
        let f_peak = out[layout.peak_freq_hz.unwrap()];
        assert!(f_peak >= f_lo && f_peak - f_lo < 1e-3, "{f_peak}");
        assert!(out[layout.iso_margin.unwrap()] > 0.0);
        // The unstable point: converged, not stable, ride metrics absent (NaN).
        let rec = &out[layout.len()..];
        assert_eq!(rec[RecordLayout::CONVERGED], 1.0);
        assert_eq!(rec[RecordLayout::STABLE], 0.0);
        assert!(rec[layout.rms.unwrap()..].iter().all(|v| v.is_nan()));
        assert!(rec[RecordLayout::MIN_DAMPING].is_nan()); // no oscillatory eigenvalue
    }

    #[test]
    fn non_finite_matrix_is_not_converged() {
        let (sys, _) = known_system();
        let spec = MetricSpec {
            eigenvalues: false,
            ride: None,
            max_qr_iterations: 100,
        };
        let mut out = vec![0.0; 4];
        // p = 0 → δ = 1/0 − 1 = ∞.
        evaluate_cpu(&sys, &spec, &PointSet::Samples { params: &[0.0] }, &mut out).unwrap();
        assert_eq!(out[RecordLayout::CONVERGED], 0.0);
    }
}
