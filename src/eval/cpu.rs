//! The CPU reference backend: every sweep metric in f64 with nalgebra.
//!
//! GPU twin: `shaders/closed_loop_eigen.wgsl`, `shaders/frequency_response.wgsl`.
//!
//! This file exists to be the independent twin of the GPU kernels. It is
//! deliberately *not* a transliteration of the shaders: eigenvalues come from
//! nalgebra's balancing and real Schur decomposition, the rms from
//! Bartels–Stewart on that Schur form, band integrals from its eigenvectors in
//! closed form (the kernels: Francis QR, a Kronecker Lyapunov solve and a
//! Hessenberg-elimination quadrature), so an algorithmic bug in either backend
//! shows up as a disagreement in `tests/gpu_vs_cpu.rs`. It is also the fallback backend when no
//! GPU adapter exists, so it is parallel (rayon, in chunks of points) and uses
//! fixed-size (stack) nalgebra matrices, one monomorphisation per state count.
//!
//! Per point (see [`crate::eval::metrics`] for the metric definitions):
//!
//! ```text
//!   S(p) = [A; C]                                   (ParametricSystem::evaluate)
//!   A_b  = D⁻¹ A D                                  (Parlett–Reinsch balancing)
//!   A_b  = Q T Qᵀ,  λ = eig of the 1×1 / 2×2 blocks of T   (nalgebra Schur, capped)
//!          only if that fails: λ by Francis QR with exceptional shifts
//!          (numeric::hqr, same cap) before the point is flagged
//!   X    = lyap(T, Qᵀ D⁻¹ d)                        (Bartels–Stewart on T; Kronecker
//!                                                    form on A_b where T is not
//!                                                    quasi-triangular)
//!   bands, W_k = closed-form integrals of the partial fractions of |y|²
//!          (`modal`; eigenvectors of T), checked against C X Cᵀ and guarded;
//!          a band the guard refuses: pole-placed quadrature, y(jω̃) = C (jω̃ I − T)⁻¹ b
//!          by block back substitution on T
//!   peak = Newton on the partial fractions from the best nodes of a coarse
//!          pole-placed set (golden section on y where there is no modal form)
//! ```
use crate::eval::metrics::{
    check_inputs, clear_ride_metrics, write_eigen_metrics, MetricSpec, PointSet, RecordLayout,
    RideSpec, SweepError,
};
use crate::eval::modal::{solve_upper, ModalForm};
use crate::eval::ride::{for_each_node, peak_iterations, poles_hz as ride_poles, Segment};
use crate::family::parametric::{ParametricSystem, MAX_OUTPUTS, MAX_STATES};
use crate::numeric::eig::{balance, power_of_two_exponent, MAX_ENTRY};
use crate::numeric::hqr::{self, HqrOptions};
use crate::numeric::lyapunov::bartels_stewart::lyapunov_quasi_triangular;
use crate::numeric::lyapunov::lyapunov_symmetric;
use crate::numeric::search::golden_max;
use nalgebra::{Complex, SMatrix, SVector};
use rayon::prelude::*;

/// Points per rayon task: large enough to amortise scheduling, small enough to
/// balance two to a few dozen cores.
const POINTS_PER_TASK: usize = 512;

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
    crate::eval::metrics::validate_system(sys).ok()?;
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
            fn scaled_balanced(a: &SMatrix<f64, N, N>) -> Balanced<N> {
                let amax = a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                let e = power_of_two_exponent(amax);
                let mut scaled = a * 2f64.powi(-e);
                let dsc = balance(&mut scaled);
                (scaled, dsc, e)
            }

            /// The eigenvalues of A by balancing and a capped real Schur
            /// decomposition; `None` if QR did not converge within `max_iter`
            /// iterations or the matrix is not finite (or beyond ±1e150).
            /// With them, the Schur form of [`scaled_balanced`]'s matrix where
            /// nalgebra's Schur gave the eigenvalues (`None` where
            /// `numeric::hqr` did) and that balanced matrix, for the ride
            /// metrics to reuse.
            fn eigenvalues(
                a: &SMatrix<f64, N, N>,
                max_iter: u32,
                out: &mut [(f64, f64)],
            ) -> Option<(Option<Schur<N>>, Balanced<N>)> {
                if !a.iter().all(|v| v.is_finite() && v.abs() <= MAX_ENTRY) {
                    return None;
                }
                // Scaled by a power of two first: nalgebra rescales T before
                // `complex_eigenvalues`, whose h_{k+1,k}·h_{k,k+1} underflows
                // (a complex pair of a 1e-170 matrix became a real double
                // root) and whose balancing norms square the entries.
                let bal = scaled_balanced(a);
                let (balanced, e) = (bal.0, bal.2);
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
                        return Some((Some(schur), bal));
                    }
                }
                let balanced = nalgebra::DMatrix::from_fn(N, N, |i, j| balanced[(i, j)]);
                second_eigenvalue_algorithm(&balanced, max_iter, scale, out).map(|()| (None, bal))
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
                let Some((schur, balanced)) = found else {
                    return;
                };
                ride_metrics(
                    sys,
                    ride,
                    layout,
                    balanced,
                    schur,
                    &s[N * N..],
                    &eigs[..N],
                    rec,
                );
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
                (scaled, dsc, e): Balanced<N>,
                schur: Option<Schur<N>>,
                c: &[f64],
                eigs: &[(f64, f64)],
                rec: &mut [f64],
            ) {
                // The balanced A (balanced on a copy scaled by a power of
                // two: D is scale invariant, and the norms of the unscaled
                // matrix could overflow).
                let a_b = scaled * 2f64.powi(e);
                let m = sys.n_outputs;
                // `c` holds C's rows, then the noise column d.
                let b_b = SVector::<f64, N>::from_fn(|i, _| c[m * N + i] / dsc[i]);
                let c_b = |r: usize, j: usize| c[r * N + j] * dsc[j];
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
                let hess = HessenbergSystem::<N>::new(
                    std::array::from_fn(|i| std::array::from_fn(|j| h[(i, j)])),
                    std::array::from_fn(|i| hb[i]),
                    std::array::from_fn(|r| {
                        std::array::from_fn(|j| {
                            if r < m {
                                (0..N).map(|k| c_b(r, k) * q[(k, j)]).sum()
                            } else {
                                0.0
                            }
                        })
                    }),
                    m,
                );
                // c_i X c_iᵀ per output: Bartels–Stewart on the Schur form,
                // else the Kronecker form on the balanced A.
                let lyap = if hess.quasi_triangular {
                    lyapunov_quasi_triangular(&hess.h, &hess.b)
                        .map(|x| output_mean_squares(&x, &hess.c, m))
                } else {
                    lyapunov_symmetric(&a_b, &b_b).map(|x| {
                        let x: [[f64; N]; N] =
                            std::array::from_fn(|i| std::array::from_fn(|j| x[(i, j)]));
                        let c_rows: [[f64; N]; MAX_OUTPUTS] = std::array::from_fn(|r| {
                            std::array::from_fn(|j| if r < m { c_b(r, j) } else { 0.0 })
                        });
                        output_mean_squares(&x, &c_rows, m)
                    })
                };
                write_ride_metrics(ride, layout, &hess, lyap, eigs, rec);
            }
        }
    };
}

/// A scaled by 2^(−e), balanced: (that matrix, the balancing D, e).
type Balanced<const N: usize> = (SMatrix<f64, N, N>, SVector<f64, N>, i32);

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
    /// partial pivoting (`modal::solve_upper` at s = jω̃, no pivot floor, so
    /// a singular matrix gives a non-finite y). T is real, so the sums are
    /// real × complex: about a quarter of the arithmetic of
    /// [`Self::solve_hessenberg`].
    fn solve_quasi_triangular(&self, omega: f64) -> ([f64; S], [f64; S]) {
        let mut y: [Complex<f64>; S] = std::array::from_fn(|k| Complex::new(self.b[k], 0.0));
        solve_upper(&self.h, Complex::new(0.0, omega), S, &mut y, 0.0);
        (y.map(|v| v.re), y.map(|v| v.im))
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

/// c_i X c_iᵀ for the first `m` output rows (NaN beyond).
fn output_mean_squares<const S: usize>(
    x: &[[f64; S]; S],
    c: &[[f64; S]; MAX_OUTPUTS],
    m: usize,
) -> [f64; MAX_OUTPUTS] {
    std::array::from_fn(|r| {
        if r >= m {
            return f64::NAN;
        }
        let mut q = 0.0;
        for i in 0..S {
            let mut xi = 0.0;
            for j in 0..S {
                xi += x[i][j] * c[r][j];
            }
            q += c[r][i] * xi;
        }
        q
    })
}

/// Write the ride columns of one stable point from its Hessenberg system, the
/// mean squares c_i X c_iᵀ of its outputs (Lyapunov), and its eigenvalues.
///
/// Band and W_k mean squares come from the partial fractions of
/// [`ModalForm`] where T is quasi-triangular, the residues reproduce the
/// Lyapunov totals and the guard holds; every other band (or the W_k range)
/// is integrated by the pole-placed quadrature of `ride`. The peak search
/// visits the quadrature nodes of the peak range as one segment.
fn write_ride_metrics<const S: usize>(
    ride: &RideSpec,
    layout: &RecordLayout,
    sys: &HessenbergSystem<S>,
    lyap: Option<[f64; MAX_OUTPUTS]>,
    eigs: &[(f64, f64)],
    rec: &mut [f64],
) {
    let m = sys.m;
    let na = layout.n_accel;
    let have_lyap = lyap.is_some();
    let lyap = lyap.unwrap_or([f64::NAN; MAX_OUTPUTS]);
    write_rms(ride, layout, m, &lyap, rec);
    if na == 0 {
        return;
    }
    let ws = ride.omega_scale;
    let mut sums = RideSums::new(ride, na);
    let modal = (sys.quasi_triangular && have_lyap)
        .then(|| ModalForm::new(&sys.h, &sys.b, &sys.c, m))
        .flatten()
        .filter(|f| f.totals_agree(&lyap[..na], LYAPUNOV_AGREEMENT));
    if let Some(form) = &modal {
        sums.add_modal(ride, form, na);
    }
    let psd = |f: f64, out: &mut [f64; MAX_OUTPUTS]| {
        sys.response(ws * f, out);
        for (i, v) in out.iter_mut().enumerate().take(m) {
            *v *= ride.psd_scale[i];
        }
    };
    let exact = sums.add_quadrature(ride, eigs, na, &psd);
    if let (Some(op), Some(of)) = (layout.peak_psd, layout.peak_freq_hz) {
        // Its nodes follow the PSD's own poles (the weighting's do not enter it).
        let own_poles = ride_poles(eigs, ws, &[]);
        let peaks = peak_search(ride, &own_poles, modal.as_ref(), na, |f, out| psd(f, out));
        for (i, (f, v)) in peaks.iter().enumerate().take(na) {
            rec[op + i] = *v;
            rec[of + i] = *f;
        }
    }
    sums.write_iso_and_wk(ride, layout, na, exact, rec);
}

/// The rms columns: √(scale_i · max(0, c_i X c_iᵀ)), NaN (no covariance) kept.
fn write_rms(
    ride: &RideSpec,
    layout: &RecordLayout,
    m: usize,
    lyap: &[f64; MAX_OUTPUTS],
    rec: &mut [f64],
) {
    if let Some(off) = layout.rms {
        for i in 0..m {
            // NaN (no covariance) stays NaN.
            rec[off + i] = if lyap[i].is_nan() {
                f64::NAN
            } else {
                (ride.mean_square_scale(i) * lyap[i].max(0.0)).sqrt()
            };
        }
    }
}

/// One point's band and W_k mean squares of the `na` judged outputs, and
/// which of them are still left to the quadrature.
struct RideSums {
    /// Band b, output i at b·na + i.
    band: Vec<f64>,
    wk: [f64; MAX_OUTPUTS],
    band_by_quadrature: Vec<bool>,
    weighted_by_quadrature: bool,
}

impl RideSums {
    /// Zero sums, every band (and W_k, when asked for) left to the quadrature.
    fn new(ride: &RideSpec, na: usize) -> Self {
        let nb = ride.n_bands();
        RideSums {
            band: vec![0.0f64; nb * na],
            wk: [0.0f64; MAX_OUTPUTS],
            band_by_quadrature: vec![true; nb],
            weighted_by_quadrature: ride.weighted.is_some(),
        }
    }

    /// The bands and the W_k range that the partial fractions of `form` give.
    fn add_modal(&mut self, ride: &RideSpec, form: &ModalForm, na: usize) {
        let ws = ride.omega_scale;
        let mut inc = [Complex::new(0.0, 0.0); MAX_STATES];
        for (b, &(lo, hi, _)) in ride.bands.iter().enumerate() {
            form.log_increments(ws * lo, ws * hi, &mut inc);
            let mut v = [0.0f64; MAX_OUTPUTS];
            if (0..na).all(|i| form.band(i, &inc).map(|x| v[i] = x).is_some()) {
                for (i, &vi) in v.iter().enumerate().take(na) {
                    self.band[b * na + i] = ride.psd_scale[i] / ws * vi;
                }
                self.band_by_quadrature[b] = false;
            }
        }
        if let Some(w) = &ride.weighted {
            let mut v = [0.0f64; MAX_OUTPUTS];
            if form.weighted(w, ws, ws * w.lo_hz, ws * w.hi_hz, &mut v[..na]) {
                for (i, &vi) in v.iter().enumerate().take(na) {
                    self.wk[i] = ride.psd_scale[i] / ws * vi;
                }
                self.weighted_by_quadrature = false;
            }
        }
    }

    /// The quadrature of `psd` on the segments the partial fractions did not
    /// give; false when a subdivision limit stopped it ([`for_each_node`]).
    fn add_quadrature(
        &mut self,
        ride: &RideSpec,
        eigs: &[(f64, f64)],
        na: usize,
        psd: &impl Fn(f64, &mut [f64; MAX_OUTPUTS]),
    ) -> bool {
        let extra: &[(f64, f64)] = ride.weighted.as_ref().map_or(&[], |w| &w.poles_hz);
        let poles = ride_poles(eigs, ride.omega_scale, extra);
        let mut g = [0.0f64; MAX_OUTPUTS];
        let segments: Vec<Segment> = ride
            .segments
            .iter()
            .map(|seg| Segment {
                band: seg.band.filter(|&b| self.band_by_quadrature[b]),
                weighted: seg.weighted && self.weighted_by_quadrature,
                peak: false,
                ..*seg
            })
            .filter(|seg| seg.band.is_some() || seg.weighted)
            .collect();
        let (band, wk) = (&mut self.band, &mut self.wk);
        for_each_node(&ride.rule, &segments, &poles, |si, f, w| {
            let seg = &segments[si];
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
        })
    }

    /// The ISO 2631 margin and W_k rms columns (NaN unless `exact`).
    fn write_iso_and_wk(
        &self,
        ride: &RideSpec,
        layout: &RecordLayout,
        na: usize,
        exact: bool,
        rec: &mut [f64],
    ) {
        let nb = ride.n_bands();
        if let Some(off) = layout.iso_margin {
            for i in 0..na {
                rec[off + i] = if exact {
                    (0..nb)
                        .map(|b| self.band[b * na + i].sqrt() / ride.bands[b].2)
                        .fold(f64::NEG_INFINITY, f64::max)
                } else {
                    f64::NAN
                };
            }
        }
        if let (Some(off), Some(w)) = (layout.wk_rms, &ride.weighted) {
            for i in 0..na {
                rec[off + i] = if exact {
                    w.unit_factor * self.wk[i].sqrt()
                } else {
                    f64::NAN
                };
            }
        }
    }
}

/// Most local maxima of the peak-search nodes refined per output.
const MAX_PEAK_CANDIDATES: usize = 8;

/// The largest PSD of each of the first `na` outputs over the peak range,
/// (f_hz, value): nodes of `ride.peak_rule` on the whole range plus its two
/// ends; every local maximum of the node values at least half the largest
/// (the [`MAX_PEAK_CANDIDATES`] largest of them) is refined inside its
/// bracket [previous node, next node] (Newton on the partial fractions where
/// `modal` is given and its derivatives are finite, golden section on `psd`
/// otherwise), and the largest of the refined and node values, each
/// evaluated by `psd`, is the peak.
fn peak_search(
    ride: &RideSpec,
    poles: &[(f64, f64)],
    modal: Option<&ModalForm>,
    na: usize,
    psd: impl Fn(f64, &mut [f64; MAX_OUTPUTS]),
) -> [(f64, f64); MAX_OUTPUTS] {
    let (start, end) = ride.peak_range_hz;
    let ws = ride.omega_scale;
    let range = [Segment {
        lo_hz: start,
        hi_hz: end,
        band: None,
        weighted: false,
        peak: true,
    }];
    let mut freqs = vec![start];
    for_each_node(&ride.peak_rule, &range, poles, |_, f, _| freqs.push(f));
    freqs.push(end);
    let nf = freqs.len();
    let mut vals = vec![0.0f64; nf * na];
    let mut g = [0.0f64; MAX_OUTPUTS];
    for (j, &f) in freqs.iter().enumerate() {
        match modal {
            Some(form) => {
                form.psd_unscaled(ws * f, &mut g[..na]);
                for (v, s) in g.iter_mut().zip(&ride.psd_scale).take(na) {
                    *v *= s;
                }
            }
            None => psd(f, &mut g),
        }
        vals[j * na..(j + 1) * na].copy_from_slice(&g[..na]);
    }
    let mut peaks = [(start, f64::NEG_INFINITY); MAX_OUTPUTS];
    for (i, peak) in peaks.iter_mut().enumerate().take(na) {
        let v = |j: usize| vals[j * na + i];
        let best = (0..nf).map(v).fold(f64::NEG_INFINITY, f64::max);
        let mut consider = |f: f64, g: &mut [f64; MAX_OUTPUTS]| {
            psd(f, g);
            if g[i] > peak.1 || peak.1.is_nan() {
                *peak = (f, g[i]);
            }
        };
        // The local maxima of at least half the largest node value, largest
        // first.
        let mut candidates: Vec<usize> = (0..nf)
            .filter(|&j| {
                let rising = j == 0 || v(j) > v(j - 1);
                let falling = j + 1 == nf || v(j) >= v(j + 1);
                rising && falling && v(j) > 0.0 && v(j) >= 0.5 * best
            })
            .collect();
        candidates.sort_by(|&a, &b| v(b).total_cmp(&v(a)));
        candidates.truncate(MAX_PEAK_CANDIDATES);
        for &j in &candidates {
            let (a, b) = (freqs[j.saturating_sub(1)], freqs[(j + 1).min(nf - 1)]);
            let newton = modal.and_then(|form| form.refine_max(i, ws * a, ws * b, ws * freqs[j]));
            let f = match newton {
                Some(w) => w / ws,
                None => {
                    golden_max(a, b, peak_iterations(true), |f| {
                        psd(f, &mut g);
                        g[i]
                    })
                    .0
                }
            };
            consider(f, &mut g);
            // A range end is its own candidate; so is a node the refinement
            // fell below (it should not, inside a bracket of one maximum).
            if j == 0 || j + 1 == nf || g[i] < v(j) {
                consider(freqs[j], &mut g);
            }
        }
        if candidates.is_empty() {
            // No positive node value: the largest node's (zero) value.
            let j = (0..nf).max_by(|&a, &b| v(a).total_cmp(&v(b))).unwrap_or(0);
            consider(freqs[j], &mut g);
        }
    }
    peaks
}

/// How closely the partial fractions' totals must reproduce the Lyapunov
/// values before their band integrals are used (relative).
const LYAPUNOV_AGREEMENT: f64 = 1e-9;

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
    use crate::eval::metrics::GridAxis;
    use crate::family::parametric::{Term, VarMap};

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

    /// A seeded random stable quasi-triangular T (S = 6): complex pairs
    /// σ ± jω with ω from 0.3 to 60 and ζ log-uniform from 1e-5 to 1, real
    /// eigenvalues, and (for `close`) two pairs 1e-7 apart and coupled, so
    /// that the eigenvectors are near-defective. Returns T and its
    /// eigenvalues (re, im).
    #[allow(clippy::needless_range_loop)] // matrix code reads best with indices
    fn random_quasi_triangular(
        rng: &mut rand_chacha::ChaCha8Rng,
        close: bool,
    ) -> ([[f64; 6]; 6], Vec<(f64, f64)>) {
        use rand::Rng;
        let mut t = [[0.0f64; 6]; 6];
        let mut eigs = Vec::new();
        let mut k = 0;
        let mut first_pair = None;
        while k < 6 {
            if k + 1 < 6 && rng.random_bool(0.7) {
                let (mut w, zeta) = (
                    10f64.powf(rng.random_range(-0.5..1.8)),
                    10f64.powf(rng.random_range(-5.0..0.0)),
                );
                if close {
                    if let Some(w0) = first_pair {
                        w = w0 * (1.0 + 1e-7);
                    }
                    first_pair.get_or_insert(w);
                }
                let sigma = -zeta * w / (1.0 - zeta * zeta).max(1e-12).sqrt();
                let g = rng.random_range(0.3..3.0);
                t[k][k] = sigma;
                t[k + 1][k + 1] = sigma;
                t[k][k + 1] = w * g;
                t[k + 1][k] = -w / g;
                eigs.push((sigma, w));
                eigs.push((sigma, -w));
                k += 2;
            } else {
                let sigma = -10f64.powf(rng.random_range(-1.0..1.5));
                t[k][k] = sigma;
                eigs.push((sigma, 0.0));
                k += 1;
            }
        }
        for i in 0..6 {
            for j in i + 1..6 {
                if !(j == i + 1 && t[j][i] != 0.0) {
                    t[i][j] = rng.random_range(-3.0..3.0);
                }
            }
        }
        (t, eigs)
    }

    /// The fast path of `write_ride_metrics` (band and W_k integrals by
    /// partial fractions, rms by Bartels–Stewart, peaks by Newton on the
    /// partial fractions) against its fallback on the same system (every
    /// band and W_k by the pole-placed quadrature, peaks by golden section,
    /// frequency responses by elimination), and each exact band against the
    /// quadrature of that band cut in 16, on seeded random systems with ζ from
    /// 1e-5 to 1, a quarter of them near-defective.
    #[test]
    fn partial_fractions_match_the_quadrature() {
        use crate::analysis::iso2631::Weighting;
        use crate::eval::ride::WeightedRmsSpec;
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let tau = std::f64::consts::TAU;
        let bands: Vec<(f64, f64, f64)> = (0..24)
            .map(|k| {
                let lo = 0.1 * 2f64.powf(k as f64 / 3.0);
                (lo, lo * 2f64.powf(1.0 / 3.0), 1.0)
            })
            .collect();
        let weighted = WeightedRmsSpec::new(Weighting::Wk, 0.5, 80.0, 1.0);
        let ride =
            RideSpec::new((0.02, 30.0), tau, vec![2.0, 0.5], 2, &bands, Some(weighted)).unwrap();
        let spec = MetricSpec {
            eigenvalues: false,
            ride: Some(ride.clone()),
            max_qr_iterations: 60,
        };
        let layout = RecordLayout::new(6, 2, &spec);
        let (mut exact_bands, mut all_bands, mut modal_points) = (0, 0, 0);
        let mut worst_band = 0.0f64;
        for case in 0..120 {
            let close = case % 4 == 3;
            let (t, eigs) = random_quasi_triangular(&mut rng, close);
            let b: [f64; 6] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let mut c = [[0.0; 6]; MAX_OUTPUTS];
            for row in c.iter_mut().take(2) {
                *row = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            }
            let fast = HessenbergSystem::<6>::new(t, b, c, 2);
            assert!(fast.quasi_triangular);
            let mut slow = HessenbergSystem::<6>::new(t, b, c, 2);
            slow.quasi_triangular = false;
            let x = lyapunov_quasi_triangular(&t, &b).unwrap();
            let lyap = output_mean_squares(&x, &c, 2);
            let mut rec_fast = vec![f64::NAN; layout.len()];
            let mut rec_slow = vec![f64::NAN; layout.len()];
            write_ride_metrics(&ride, &layout, &fast, Some(lyap), &eigs, &mut rec_fast);
            write_ride_metrics(&ride, &layout, &slow, Some(lyap), &eigs, &mut rec_slow);
            let rel = |a: f64, b: f64| (a - b).abs() / b.abs();
            for i in 0..2 {
                for (name, off, tol) in [
                    // The rule's own accuracy (see tests/gpu_vs_cpu.rs).
                    ("iso_margin", layout.iso_margin.unwrap(), 1e-8),
                    ("wk_rms", layout.wk_rms.unwrap(), 1e-8),
                    ("peak_psd", layout.peak_psd.unwrap(), 1e-9),
                ] {
                    let (f, s) = (rec_fast[off + i], rec_slow[off + i]);
                    assert!(
                        rel(f, s) <= tol,
                        "case {case} output {i}: {name} fast {f} vs fallback {s}"
                    );
                }
            }
            let Some(form) = ModalForm::new(&t, &b, &c, 2) else {
                continue;
            };
            if !form.totals_agree(&lyap[..2], LYAPUNOV_AGREEMENT) {
                assert!(close, "case {case}: totals disagree on a well-separated T");
                continue;
            }
            modal_points += 1;
            let poles = ride_poles(&eigs, tau, &[]);
            let mut inc = [Complex::new(0.0, 0.0); MAX_STATES];
            for &(lo, hi, _) in &bands {
                form.log_increments(tau * lo, tau * hi, &mut inc);
                // The band cut in 16: the rule's error falls far below the
                // 1e-10 nominal that it only approaches on one interval.
                let seg: Vec<Segment> = (0..16)
                    .map(|k| Segment {
                        lo_hz: lo + (hi - lo) * k as f64 / 16.0,
                        hi_hz: lo + (hi - lo) * (k + 1) as f64 / 16.0,
                        band: Some(0),
                        weighted: false,
                        peak: false,
                    })
                    .collect();
                let mut quad = [0.0; 2];
                let mut g = [0.0; MAX_OUTPUTS];
                for_each_node(&ride.rule, &seg, &poles, |_, f, w| {
                    slow.response(tau * f, &mut g);
                    for i in 0..2 {
                        quad[i] += w * tau * g[i];
                    }
                });
                for (i, q) in quad.iter().enumerate() {
                    all_bands += 1;
                    if let Some(v) = form.band(i, &inc) {
                        exact_bands += 1;
                        worst_band = worst_band.max(rel(v, *q));
                        assert!(
                            rel(v, *q) <= 2e-9,
                            "case {case} output {i} band [{lo}, {hi}]: {v} vs quadrature {q}"
                        );
                    }
                }
            }
        }
        eprintln!(
            "{modal_points} of 120 points by partial fractions; {exact_bands} of {all_bands} bands exact, worst {worst_band:.2e} from the quadrature"
        );
        assert!(modal_points >= 80, "{modal_points}");
        // Bands far down a steep flank of a ζ = 1e-5 resonance cancel by up to
        // 1e15 and go to the quadrature: about half of these random ones.
        assert!(exact_bands * 3 >= all_bands, "{exact_bands} of {all_bands}");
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
                .map(|i| Term::linear((i * n + i) as u32, 0, 1.0))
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
        crate::eval::metrics::sort_eigenvalues(&mut eigs);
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
            terms: vec![Term::linear(0, 0, 1.0)], // A = −a + p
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
