//! The continuous algebraic Riccati equation with cross terms (report eq. 34),
//!
//! ```text
//!   Aᵀ P + P A − (P B + N) R⁻¹ (Bᵀ P + Nᵀ) + Q = 0,
//! ```
//!
//! solved by the matrix sign function of the Hamiltonian of the reduced problem
//! Ã = A − B R⁻¹ Nᵀ, Q̃ = Q − N R⁻¹ Nᵀ, S = B R⁻¹ Bᵀ,
//! H = [[Ã, −S], [−Q̃, −Ãᵀ]], then polished by Newton–Kleinman steps. The report
//! integrated the differential Riccati equation backwards; the stabilising
//! solution is the same.
//!
//! A stabilising solution exists only if H has no eigenvalue on the imaginary
//! axis (then exactly n lie left of it), so H's spectrum is checked first, as
//! SLICOT's SB02MD and scipy do; where it fails, the message names the
//! eigenvalues and the condition behind them: an indefinite cost
//! [[Q, N], [Nᵀ, R]], a mode the inputs cannot reach, or a mode on the axis
//! that the cost does not see. The sign iteration stops when its change is at
//! rounding level (below 1e-13, or no longer shrinking once below 1e-8), and
//! the Newton steps run until the residual stops falling; the answer is judged
//! by its residual relative to the size of the equation's terms
//! ([`RiccatiSolution::relative_residual`]), never by the iteration count.
use nalgebra::{Complex, DMatrix};

use crate::numeric::eig::{check_finite, eigenvalues, spectral_abscissa};
use crate::numeric::lyapunov::solve_lyapunov;
use crate::numeric::{format_eigenvalues, NumericError};

/// The stabilising solution and its checks.
#[derive(Clone, Debug)]
pub struct RiccatiSolution {
    pub p: DMatrix<f64>,
    /// Optimal feedback u = G x, G = −R⁻¹ (Nᵀ + Bᵀ P) (report eq. 33 with G = −Kᵀ).
    pub gain: DMatrix<f64>,
    /// ‖residual‖_F / (‖Q‖_F + 2‖P A‖_F + ‖(P B + N) R⁻¹ (Bᵀ P + Nᵀ)‖_F): the
    /// residual relative to the terms it is the sum of (a backward error).
    pub relative_residual: f64,
    /// Eigenvalues of A + B G.
    pub closed_loop: Vec<Complex<f64>>,
    pub sign_iterations: usize,
}

/// A solution whose relative residual is above this is refused.
const RESIDUAL_LIMIT: f64 = 1e-8;

/// The CARE's data and its reduced form.
struct Care<'a> {
    a: &'a DMatrix<f64>,
    b: &'a DMatrix<f64>,
    q: &'a DMatrix<f64>,
    r: &'a DMatrix<f64>,
    n_cross: &'a DMatrix<f64>,
    r_inv: DMatrix<f64>,
    a_t: DMatrix<f64>,
    q_t: DMatrix<f64>,
    s: DMatrix<f64>,
}

impl Care<'_> {
    fn hamiltonian(&self) -> DMatrix<f64> {
        let n = self.a.nrows();
        let mut h = DMatrix::zeros(2 * n, 2 * n);
        h.view_mut((0, 0), (n, n)).copy_from(&self.a_t);
        h.view_mut((0, n), (n, n)).copy_from(&(-&self.s));
        h.view_mut((n, 0), (n, n)).copy_from(&(-&self.q_t));
        h.view_mut((n, n), (n, n))
            .copy_from(&(-self.a_t.transpose()));
        h
    }

    /// [`RiccatiSolution::relative_residual`] of a candidate P.
    fn relative_residual(&self, p: &DMatrix<f64>) -> f64 {
        let pa = p * self.a;
        let pbn = p * self.b + self.n_cross;
        let quad = &pbn * &self.r_inv * pbn.transpose();
        let residual = pa.transpose() + &pa - &quad + self.q;
        let scale = self.q.norm() + 2.0 * pa.norm() + quad.norm();
        residual.norm() / scale.max(f64::MIN_POSITIVE)
    }
}

impl<'a> Care<'a> {
    /// The data and its reduced form; an error when R is not positive definite.
    fn new(
        a: &'a DMatrix<f64>,
        b: &'a DMatrix<f64>,
        q: &'a DMatrix<f64>,
        r: &'a DMatrix<f64>,
        n_cross: &'a DMatrix<f64>,
    ) -> Result<Self, NumericError> {
        let r_inv = r
            .clone()
            .cholesky()
            .ok_or_else(|| {
                NumericError::NoStabilisingSolution(
                    "R is not positive definite: give every control a positive weight".into(),
                )
            })?
            .inverse();
        Ok(Care {
            a_t: a - b * &r_inv * n_cross.transpose(),
            q_t: q - n_cross * &r_inv * n_cross.transpose(),
            s: b * &r_inv * b.transpose(),
            r_inv,
            a,
            b,
            q,
            r,
            n_cross,
        })
    }

    /// Newton–Kleinman polish of P, (Ã − S P_k)ᵀ P + P (Ã − S P_k) = −(Q̃ + P_k S P_k),
    /// while the residual falls (at most 10 steps): the polished P and its
    /// relative residual.
    fn newton_kleinman(&self, mut p: DMatrix<f64>) -> (DMatrix<f64>, f64) {
        let mut residual = self.relative_residual(&p);
        for _ in 0..10 {
            let ak = &self.a_t - &self.s * &p;
            let w = &self.q_t + &p * &self.s * &p;
            let Ok((next, _)) = solve_lyapunov(&ak.transpose(), &w) else {
                break;
            };
            let next = (&next + next.transpose()) * 0.5;
            let next_residual = self.relative_residual(&next);
            if !(next_residual < residual) {
                break;
            }
            let done = next_residual > 0.5 * residual;
            (p, residual) = (next, next_residual);
            if done {
                break;
            }
        }
        (p, residual)
    }
}

/// Solve the CARE; `q` (n×n), `r` (m×m) symmetric, `n_cross` (n×m).
pub fn solve_care(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    n_cross: &DMatrix<f64>,
) -> Result<RiccatiSolution, NumericError> {
    let n = a.nrows();
    let care = Care::new(a, b, q, r, n_cross)?;
    let h = care.hamiltonian();
    // A Hamiltonian beyond ±1e150 (a badly scaled model) is refused as the
    // eigenvalue path refuses it, before any iteration.
    check_finite(&h)?;
    check_finite(b)?;

    // Eigenvalues on the axis, to within the rounding of a simple eigenvalue
    // (a few ε‖H‖), mean no stabilising solution: say why before iterating.
    let h_eigs = hamiltonian_eigenvalues(&h, n);
    let h_norm = h.norm();
    let on_axis = near_axis(&h_eigs, 1e3 * (2 * n) as f64 * f64::EPSILON * h_norm);
    if !on_axis.is_empty() {
        return Err(no_solution(&care, &on_axis));
    }
    // Otherwise a failure below is reported with the eigenvalues nearest the
    // axis to within √ε‖H‖ (a defective pair splits by that much).
    let fail = |detail: String| {
        let close = near_axis(&h_eigs, f64::EPSILON.sqrt() * h_norm);
        if !close.is_empty() {
            return no_solution(&care, &close);
        }
        NumericError::NoStabilisingSolution(match unreachable_mode(&care) {
            Some(why) => format!("{why} ({detail})"),
            None => detail,
        })
    };

    let (z, iterations) = sign_function(h).map_err(&fail)?;
    let p = stable_subspace_solution(&z, n)?;
    let (p, residual) = care.newton_kleinman(p);

    let gain = -(&care.r_inv * (n_cross.transpose() + b.transpose() * &p));
    let closed_loop = eigenvalues(&(a + b * &gain))?;
    if !(spectral_abscissa(&closed_loop) < 0.0) {
        return Err(fail(format!(
            "the solution found does not stabilise the plant (max Re λ = {:.3e})",
            spectral_abscissa(&closed_loop)
        )));
    }
    if !(residual < RESIDUAL_LIMIT) {
        return Err(fail(format!(
            "the Riccati residual is too large ({residual:.2e} relative, limit {RESIDUAL_LIMIT:.0e})"
        )));
    }
    Ok(RiccatiSolution {
        p,
        gain,
        relative_residual: residual,
        closed_loop,
        sign_iterations: iterations,
    })
}

/// H's eigenvalues for the axis check. nalgebra's Schur can stall on a
/// Hamiltonian's ± pairs: then the Francis QR of `hqr`; if both fail, none
/// (the check is skipped, never the solve).
fn hamiltonian_eigenvalues(h: &DMatrix<f64>, n: usize) -> Vec<Complex<f64>> {
    eigenvalues(h)
        .ok()
        .or_else(|| {
            crate::numeric::hqr::eigenvalues(
                h,
                crate::numeric::hqr::HqrOptions::capped(60 * 2 * n.max(1)),
            )
        })
        .unwrap_or_default()
}

/// sign(H) by Newton's iteration with determinant scaling, stopped when the
/// change is at rounding level: below 1e-13, or below 1e-8 and no longer
/// halving (quadratic convergence has stalled on rounding).
fn sign_function(h: DMatrix<f64>) -> Result<(DMatrix<f64>, usize), String> {
    const MAX_ITER: usize = 100;
    let dim = h.nrows();
    let mut z = h;
    let mut previous = f64::INFINITY;
    for iterations in 1..=MAX_ITER {
        let lu = z.clone().lu();
        let det = lu.determinant();
        let z_inv = lu
            .try_inverse()
            .ok_or_else(|| "the sign-function iteration met a singular matrix".to_string())?;
        let c = det.abs().powf(-1.0 / dim as f64);
        let c = if c.is_finite() && c > 0.0 { c } else { 1.0 };
        let next = (&z * c + z_inv / c) * 0.5;
        let change = (&next - &z).norm() / next.norm();
        z = next;
        if !change.is_finite() {
            break;
        }
        if change < 1e-13 || (change < 1e-8 && change > 0.5 * previous) {
            return Ok((z, iterations));
        }
        previous = change;
    }
    Err(format!(
        "the sign-function iteration did not converge in {MAX_ITER} iterations"
    ))
}

/// P from the stable invariant subspace of H: (W + I) [I; P] = 0 with W =
/// sign(H), i.e. [W12; W22 + I] P = −[W11 + I; W21], by least squares.
fn stable_subspace_solution(z: &DMatrix<f64>, n: usize) -> Result<DMatrix<f64>, NumericError> {
    let eye = DMatrix::<f64>::identity(n, n);
    let mut lhs = DMatrix::zeros(2 * n, n);
    lhs.view_mut((0, 0), (n, n))
        .copy_from(&z.view((0, n), (n, n)));
    lhs.view_mut((n, 0), (n, n))
        .copy_from(&(z.view((n, n), (n, n)) + &eye));
    let mut rhs = DMatrix::zeros(2 * n, n);
    rhs.view_mut((0, 0), (n, n))
        .copy_from(&(-(z.view((0, 0), (n, n)) + &eye)));
    rhs.view_mut((n, 0), (n, n))
        .copy_from(&(-z.view((n, 0), (n, n))));
    // A capped SVD (nalgebra's `svd` iterates without a cap; same ε as `svd`).
    let cap = 100 * 2 * n.max(1);
    let p = nalgebra::SVD::try_new(lhs, true, true, 5.0 * f64::EPSILON, cap)
        .ok_or(NumericError::NotConverged { iterations: cap })?
        .solve(&rhs, 1e-14)
        .map_err(|e| {
            NumericError::NoStabilisingSolution(format!("least-squares step failed: {e}"))
        })?;
    if !p.iter().all(|x| x.is_finite()) {
        return Err(NumericError::NoStabilisingSolution(
            "the stable invariant subspace gives a non-finite solution (the model is too badly scaled)"
                .into(),
        ));
    }
    Ok((&p + p.transpose()) * 0.5)
}

/// The eigenvalues with |Re λ| ≤ `tol`, upper half-plane (and real) ones only.
fn near_axis(eigs: &[Complex<f64>], tol: f64) -> Vec<Complex<f64>> {
    let mut v: Vec<_> = eigs
        .iter()
        .filter(|z| z.re.abs() <= tol && z.im >= 0.0)
        .map(|z| Complex::new(0.0, z.im))
        .collect();
    v.sort_by(|x, y| y.im.total_cmp(&x.im));
    v.dedup_by(|x, y| (x.im - y.im).abs() <= tol);
    v
}

/// The error for a Hamiltonian with eigenvalues `on_axis` on the imaginary
/// axis, naming the condition that fails.
fn no_solution(care: &Care, on_axis: &[Complex<f64>]) -> NumericError {
    let list = on_axis
        .iter()
        .map(|z| format!("±{:.4}j", z.im))
        .collect::<Vec<_>>()
        .join(", ")
        .replace("±0.0000j", "0");
    let mut why = format!("the Hamiltonian has eigenvalues on the imaginary axis ({list})");
    let reason = indefinite_cost(care)
        .or_else(|| unreachable_mode(care))
        .or_else(|| unweighted_mode(care, on_axis));
    match reason {
        Some(r) => why += &format!(": {r}"),
        None => why += ": the weights give this plant no optimal stabilising feedback",
    }
    NumericError::NoStabilisingSolution(why)
}

/// The cost [[Q, N], [Nᵀ, R]] is indefinite: the LQR problem has no minimum.
fn indefinite_cost(care: &Care) -> Option<String> {
    let (n, m) = (care.a.nrows(), care.b.ncols());
    let mut w = DMatrix::zeros(n + m, n + m);
    w.view_mut((0, 0), (n, n)).copy_from(care.q);
    w.view_mut((0, n), (n, m)).copy_from(care.n_cross);
    w.view_mut((n, 0), (m, n))
        .copy_from(&care.n_cross.transpose());
    w.view_mut((n, n), (m, m)).copy_from(care.r);
    let w = (&w + w.transpose()) * 0.5;
    let lowest = w.symmetric_eigenvalues().min();
    (lowest < -1e-12 * w.norm()).then(|| {
        format!(
            "the cost [[Q, N], [Nᵀ, R]] is indefinite (smallest eigenvalue {lowest:.4e}); \
             an LQR cost must be positive semidefinite: reduce N or raise Q and R"
        )
    })
}

/// Smallest singular value of a complex matrix (capped SVD; ∞ if it fails).
fn sigma_min(m: DMatrix<Complex<f64>>) -> f64 {
    let cap = 100 * m.nrows().max(m.ncols()).max(1);
    nalgebra::SVD::try_new(m, false, false, 5.0 * f64::EPSILON, cap)
        .map_or(f64::INFINITY, |s| s.singular_values.min())
}

/// PBH: whether [λI − M, X] (`beside`) or [λI − M; X] loses rank (its
/// smallest singular value within 1e-10 of the data's size).
fn loses_rank(m: &DMatrix<f64>, x: &DMatrix<f64>, beside: bool, l: Complex<f64>) -> bool {
    let n = m.nrows();
    let c = |a: &DMatrix<f64>| a.map(|v| Complex::new(v, 0.0));
    let mut shifted = c(m).map(|v| -v);
    for i in 0..n {
        shifted[(i, i)] += l;
    }
    let (r, k) = if beside {
        (n, n + x.ncols())
    } else {
        (n + x.nrows(), n)
    };
    let mut pbh = DMatrix::zeros(r, k);
    pbh.view_mut((0, 0), (n, n)).copy_from(&shifted);
    if beside {
        pbh.view_mut((0, n), (n, x.ncols())).copy_from(&c(x));
    } else {
        pbh.view_mut((n, 0), (x.nrows(), n)).copy_from(&c(x));
    }
    let scale = m.norm() + x.norm() + l.norm();
    sigma_min(pbh) <= 1e-10 * scale.max(f64::MIN_POSITIVE)
}

/// A mode of A with Re λ ≥ 0 that B cannot reach (PBH: [λI − A, B] loses rank).
fn unreachable_mode(care: &Care) -> Option<String> {
    let scale = care.a.norm() + care.b.norm();
    let eigs = eigenvalues(care.a).ok()?;
    let bad: Vec<_> = eigs
        .into_iter()
        .filter(|l| l.re >= -1e-9 * scale.max(1.0) && l.im >= 0.0)
        .filter(|&l| loses_rank(care.a, care.b, true, l))
        .collect();
    (!bad.is_empty()).then(|| {
        format!(
            "the plant is not stabilisable: the inputs cannot reach its mode(s) {}",
            format_eigenvalues(&bad)
        )
    })
}

/// A mode of Ã on the imaginary axis that the cost Q̃ does not see (PBH:
/// [λI − Ã; Q̃] loses rank).
fn unweighted_mode(care: &Care, on_axis: &[Complex<f64>]) -> Option<String> {
    let bad: Vec<_> = on_axis
        .iter()
        .copied()
        .filter(|&l| loses_rank(&care.a_t, &care.q_t, false, l))
        .collect();
    (!bad.is_empty()).then(|| {
        format!(
            "the cost does not weight the mode(s) {} on the imaginary axis: give them weight in Q",
            format_eigenvalues(&bad)
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scalar_care_has_the_closed_form() {
        // a p + p a − p² b²/r + q = 0 → p = r(a + √(a² + b²q/r))/b².
        let (a, b, q, r) = (0.5, 2.0, 3.0, 0.7);
        let s = solve_care(
            &DMatrix::from_element(1, 1, a),
            &DMatrix::from_element(1, 1, b),
            &DMatrix::from_element(1, 1, q),
            &DMatrix::from_element(1, 1, r),
            &DMatrix::zeros(1, 1),
        )
        .unwrap();
        let p = r * (a + (a * a + b * b * q / r).sqrt()) / (b * b);
        assert!((s.p[(0, 0)] - p).abs() < 1e-12 * p);
        assert!(s.relative_residual < 1e-12);
    }

    #[test]
    fn double_integrator_with_cross_term() {
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let q = DMatrix::identity(2, 2);
        let r = DMatrix::from_element(1, 1, 1.0);
        let n = DMatrix::from_row_slice(2, 1, &[0.2, 0.1]);
        let s = solve_care(&a, &b, &q, &r, &n).unwrap();
        assert!(s.relative_residual < 1e-10);
        assert!(s.closed_loop.iter().all(|z| z.re < 0.0));
    }

    #[test]
    fn unstabilisable_plant_is_an_error() {
        // An unstable mode that the input cannot reach.
        let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, -1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let e = solve_care(
            &a,
            &b,
            &DMatrix::identity(2, 2),
            &DMatrix::identity(1, 1),
            &DMatrix::zeros(2, 1),
        );
        assert!(
            matches!(&e, Err(NumericError::NoStabilisingSolution(m)) if m.contains("not stabilisable") && m.contains("1.0000+0.0000i")),
            "{e:?}"
        );
    }

    fn m(rows: usize, v: &[f64]) -> DMatrix<f64> {
        DMatrix::from_row_slice(rows, v.len() / rows, v)
    }

    /// python-control's statefbk_test case with an indefinite [[Q, N], [Nᵀ,
    /// R]]: its Hamiltonian has eigenvalues ±2.40480525j and ±1.33975086j
    /// and the cost's smallest eigenvalue is −1.44948974 (numpy's `eigvals`
    /// and `eigvalsh`), so there is no stabilising solution, and the message
    /// says so and why.
    #[test]
    fn an_indefinite_cost_is_named_with_the_axis_eigenvalues() {
        let e = solve_care(
            &m(3, &[-2.0, 3.0, 1.0, -1.0, 0.0, 0.0, 0.0, 1.0, 0.0]),
            &m(3, &[-1.0, 0.0, 0.0]),
            &DMatrix::identity(3, 3),
            &m(1, &[1.0]),
            &m(3, &[1.0, 1.0, 2.0]),
        )
        .unwrap_err()
        .to_string();
        for want in [
            "imaginary axis",
            "±2.4048j",
            "±1.3398j",
            "indefinite",
            "-1.4495",
        ] {
            assert!(e.contains(want), "{want}: {e}");
        }
        assert!(!e.contains("residual"), "{e}");
    }

    /// An undamped oscillator that the cost does not weight (Q = 0): H has
    /// ±1j (twice), and the stabilising solution does not exist.
    #[test]
    fn an_unweighted_mode_on_the_axis_is_named() {
        let e = solve_care(
            &m(2, &[0.0, 1.0, -1.0, 0.0]),
            &m(2, &[0.0, 1.0]),
            &DMatrix::zeros(2, 2),
            &m(1, &[1.0]),
            &DMatrix::zeros(2, 1),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("±1.0000j") && e.contains("does not weight"),
            "{e}"
        );
    }

    /// The scalar closed form at control weights from 1 down to 1e-12: the
    /// iteration stops on rounding, not on a count, and the residual is at
    /// rounding level relative to the equation's terms.
    #[test]
    fn tiny_control_weights_converge_to_the_closed_form() {
        let (a, b, q) = (0.5, 2.0, 3.0);
        for k in 0..=12 {
            let r = 10f64.powi(-k);
            let s = solve_care(
                &m(1, &[a]),
                &m(1, &[b]),
                &m(1, &[q]),
                &m(1, &[r]),
                &DMatrix::zeros(1, 1),
            )
            .unwrap();
            let p = r * (a + (a * a + b * b * q / r).sqrt()) / (b * b);
            assert!(
                (s.p[(0, 0)] - p).abs() < 1e-12 * p,
                "R = {r}: {} vs {p}",
                s.p[(0, 0)]
            );
            assert!(
                s.relative_residual < 1e-14,
                "R = {r}: {}",
                s.relative_residual
            );
        }
    }
}
