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
//! solution is the same. The residual and the closed-loop eigenvalues are
//! returned so that callers can check them; no stabilising solution is an error.
use nalgebra::{Complex, DMatrix};

use super::lyapunov::solve_lyapunov;
use super::modes::{check_finite, eigenvalues, spectral_abscissa};
use super::AnalysisError;

/// The stabilising solution and its checks.
#[derive(Clone, Debug)]
pub struct RiccatiSolution {
    pub p: DMatrix<f64>,
    /// Optimal feedback u = G x, G = −R⁻¹ (Nᵀ + Bᵀ P) (report eq. 33 with G = −Kᵀ).
    pub gain: DMatrix<f64>,
    /// ‖residual‖_F / max(‖Q‖_F, ‖P‖_F·‖A‖_F).
    pub relative_residual: f64,
    /// Eigenvalues of A + B G.
    pub closed_loop: Vec<Complex<f64>>,
    pub sign_iterations: usize,
}

/// Solve the CARE; `q` (n×n), `r` (m×m) symmetric, `n_cross` (n×m).
pub fn solve_care(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    n_cross: &DMatrix<f64>,
) -> Result<RiccatiSolution, AnalysisError> {
    let n = a.nrows();
    let r_inv = r
        .clone()
        .cholesky()
        .ok_or_else(|| {
            AnalysisError::NoStabilisingSolution(
                "R is not positive definite: give every control a positive weight".into(),
            )
        })?
        .inverse();
    let a_t = a - b * &r_inv * n_cross.transpose();
    let q_t = q - n_cross * &r_inv * n_cross.transpose();
    let s = b * &r_inv * b.transpose();

    let mut h = DMatrix::zeros(2 * n, 2 * n);
    h.view_mut((0, 0), (n, n)).copy_from(&a_t);
    h.view_mut((0, n), (n, n)).copy_from(&(-&s));
    h.view_mut((n, 0), (n, n)).copy_from(&(-&q_t));
    h.view_mut((n, n), (n, n)).copy_from(&(-a_t.transpose()));

    // A Hamiltonian beyond ±1e150 (a badly scaled model) is refused as the
    // eigenvalue path refuses it, before any iteration.
    check_finite(&h)?;
    check_finite(b)?;
    // Newton iteration for sign(H) with determinant scaling.
    let mut z = h;
    let mut iterations = 0;
    let max_iter = 100;
    loop {
        iterations += 1;
        let lu = z.clone().lu();
        let det = lu.determinant();
        let z_inv = lu.try_inverse().ok_or_else(|| {
            AnalysisError::NoStabilisingSolution(
                "the Hamiltonian has eigenvalues on the imaginary axis (the plant is not stabilisable or detectable with these weights)".into(),
            )
        })?;
        let c = det.abs().powf(-1.0 / (2.0 * n as f64));
        let c = if c.is_finite() && c > 0.0 { c } else { 1.0 };
        let next = (&z * c + z_inv / c) * 0.5;
        let change = (&next - &z).norm() / next.norm();
        z = next;
        if change < 1e-13 {
            break;
        }
        if iterations >= max_iter || !change.is_finite() {
            return Err(AnalysisError::NoStabilisingSolution(format!(
                "the sign-function iteration did not converge in {iterations} iterations"
            )));
        }
    }
    // Stable invariant subspace: (W + I) [I; P] = 0 → [W12; W22 + I] P = −[W11 + I; W21].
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
        .ok_or(AnalysisError::NotConverged { iterations: cap })?
        .solve(&rhs, 1e-14)
        .map_err(|e| {
            AnalysisError::NoStabilisingSolution(format!("least-squares step failed: {e}"))
        })?;
    if !p.iter().all(|x| x.is_finite()) {
        return Err(AnalysisError::NoStabilisingSolution(
            "the stable invariant subspace gives a non-finite solution (the model is too badly scaled)"
                .into(),
        ));
    }
    let mut p = (&p + p.transpose()) * 0.5;

    // Newton–Kleinman polish: (Ã − S P_k)ᵀ P + P (Ã − S P_k) = −(Q̃ + P_k S P_k).
    for _ in 0..3 {
        let ak = &a_t - &s * &p;
        let w = &q_t + &p * &s * &p;
        match solve_lyapunov(&ak.transpose(), &w) {
            Ok((next, _)) => p = next,
            Err(_) => break,
        }
    }

    let gain = -(&r_inv * (n_cross.transpose() + b.transpose() * &p));
    let pbn = &p * b + n_cross;
    let residual = a.transpose() * &p + &p * a - &pbn * &r_inv * pbn.transpose() + q;
    let scale = q.norm().max(p.norm() * a.norm()).max(f64::MIN_POSITIVE);
    let relative_residual = residual.norm() / scale;
    let closed_loop = eigenvalues(&(a + b * &gain))?;
    if !(spectral_abscissa(&closed_loop) < 0.0) {
        return Err(AnalysisError::NoStabilisingSolution(format!(
            "the solution found does not stabilise the plant (max Re λ = {:.3e})",
            spectral_abscissa(&closed_loop)
        )));
    }
    if !(relative_residual < 1e-8) {
        return Err(AnalysisError::NoStabilisingSolution(format!(
            "the Riccati residual is too large ({relative_residual:.2e} relative)"
        )));
    }
    Ok(RiccatiSolution {
        p,
        gain,
        relative_residual,
        closed_loop,
        sign_iterations: iterations,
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
            matches!(e, Err(AnalysisError::NoStabilisingSolution(_))),
            "{e:?}"
        );
    }
}
