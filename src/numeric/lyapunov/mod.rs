//! Steady-state covariance and rms by the Lyapunov equation.
//!
//! For x' = A x + d η with η white noise of unit intensity (dynamic time), the
//! stationary covariance Σ solves A Σ + Σ Aᵀ + d dᵀ = 0, and an output y = cᵀx has
//! mean square cᵀ Σ c. The equation is solved in Kronecker form
//! (I ⊗ A + A ⊗ I) vec Σ = −vec W, which is small and exact for n ≤ 10
//! ([`solve_lyapunov`]; [`lyapunov_symmetric`] is the same with the symmetry of
//! a rank-one W used, on fixed-size matrices), or on a real Schur form by
//! Bartels–Stewart ([`bartels_stewart`]).
pub mod bartels_stewart;

use nalgebra::{DMatrix, DVector, SMatrix, SVector};

use crate::numeric::eig::{eigenvalues, unstable};
use crate::numeric::NumericError;

/// Solve A X + X Aᵀ + W = 0 for X (any square A without eigenvalue pairs
/// λ_i + λ_j = 0). Returns the solution and the relative residual
/// ‖A X + X Aᵀ + W‖ / ‖W‖.
pub fn solve_lyapunov(
    a: &DMatrix<f64>,
    w: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, f64), NumericError> {
    let n = a.nrows();
    let eye = DMatrix::<f64>::identity(n, n);
    // vec(A X) = (I ⊗ A) vec X, vec(X Aᵀ) = (A ⊗ I) vec X (column-major vec).
    let big = eye.kronecker(a) + a.kronecker(&eye);
    let rhs = DVector::from_iterator(n * n, w.iter().map(|x| -x));
    let lu = big.lu();
    let x = lu.solve(&rhs).ok_or_else(|| NumericError::Singular {
        what: "Lyapunov",
        detail: "A has eigenvalues with λ_i + λ_j = 0".into(),
    })?;
    let x = DMatrix::from_column_slice(n, n, x.as_slice());
    let x = (&x + x.transpose()) * 0.5;
    let res = (a * &x + &x * a.transpose() + w).norm() / w.norm().max(f64::MIN_POSITIVE);
    if !(x.iter().all(|v| v.is_finite()) && res.is_finite()) {
        return Err(NumericError::Singular {
            what: "Lyapunov",
            detail: "the solution is not finite (the model is too badly scaled)".into(),
        });
    }
    Ok((x, res))
}

/// Stationary state covariance P of ẋ = A x + E w under unit-intensity white
/// noise w (A P + P Aᵀ + E Eᵀ = 0), with its relative residual. An unstable A
/// is refused with its unstable eigenvalues, a residual above
/// [`MAX_COVARIANCE_RESIDUAL`] as too badly scaled.
pub fn covariance(a: &DMatrix<f64>, e: &DMatrix<f64>) -> Result<(DMatrix<f64>, f64), NumericError> {
    let ev = eigenvalues(a)?;
    let bad = unstable(&ev);
    if !bad.is_empty() {
        return Err(NumericError::Unstable {
            eigenvalues: bad,
            unit: crate::numeric::A_TIME_UNIT,
        });
    }
    let w = e * e.transpose();
    let (x, res) = solve_lyapunov(a, &w)?;
    if !(res <= MAX_COVARIANCE_RESIDUAL) {
        return Err(NumericError::Singular {
            what: "Lyapunov",
            detail: format!(
                "the solution's relative residual is {res:.2e} (above {MAX_COVARIANCE_RESIDUAL:e}): the model is too badly scaled for an rms"
            ),
        });
    }
    Ok((x, res))
}

/// A covariance whose Lyapunov residual is above this is not an answer (a badly
/// scaled model), so no rms is given from it.
pub const MAX_COVARIANCE_RESIDUAL: f64 = 1e-6;

/// rms √(cᵀ P c) of the output y = cᵀ x under state covariance P.
pub fn output_rms(cov: &DMatrix<f64>, row: &DVector<f64>) -> f64 {
    (row.transpose() * cov * row)[(0, 0)].max(0.0).sqrt()
}

/// Solve A X + X Aᵀ + b bᵀ = 0 for symmetric X in its n(n+1)/2 unknowns (the
/// Kronecker form of [`solve_lyapunov`] with the symmetry used; the sweep's CPU
/// reference on fixed-size matrices, where no Schur form is at hand)
/// x_ij (i ≤ j) by nalgebra's LU: row (i, j) holds Σ_k a_ik x_kj + Σ_k a_jk x_ik.
/// `None` if singular or not finite (not for a stable A).
pub fn lyapunov_symmetric<const N: usize>(
    a: &SMatrix<f64, N, N>,
    b: &SVector<f64, N>,
) -> Option<DMatrix<f64>> {
    let idx = |i: usize, j: usize| {
        let (i, j) = if i <= j { (i, j) } else { (j, i) };
        i * N - i * (i + 1) / 2 + j
    };
    let nl = N * (N + 1) / 2;
    let mut l = DMatrix::<f64>::zeros(nl, nl);
    let mut rhs = DVector::<f64>::zeros(nl);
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
    let full = DMatrix::from_fn(N, N, |i, j| x[idx(i, j)]);
    full.iter().all(|v| v.is_finite()).then_some(full)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_order_variance_is_one_over_two_a() {
        let a = DMatrix::from_element(1, 1, -0.7);
        let w = DMatrix::from_element(1, 1, 1.0);
        let (x, res) = solve_lyapunov(&a, &w).unwrap();
        assert!((x[(0, 0)] - 1.0 / 1.4).abs() < 1e-14 && res < 1e-14);
    }

    #[test]
    fn oscillator_variances_match_closed_form() {
        // x'' + 2ζω x' + ω² x = η: var x = 1/(4ζω³), var x' = 1/(4ζω).
        let (z, w0) = (0.1, 3.0);
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -w0 * w0, -2.0 * z * w0]);
        let d = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let (x, res) = solve_lyapunov(&a, &(&d * d.transpose())).unwrap();
        assert!((x[(0, 0)] - 1.0 / (4.0 * z * w0.powi(3))).abs() < 1e-12);
        assert!((x[(1, 1)] - 1.0 / (4.0 * z * w0)).abs() < 1e-12);
        assert!(x[(0, 1)].abs() < 1e-12 && res < 1e-12);
    }
}
