//! The one dense eigenvalue path of the crate, for every layer above: refuse
//! what it cannot judge (an entry beyond ±[`MAX_ENTRY`] or not finite), scale by
//! an exact power of two, balance (bounded Parlett–Reinsch, [`balance`], also the
//! balancing of the sweep's fixed-size CPU reference), then a capped real Schur
//! iteration; eigenvectors from the smallest singular vector of A − λI.
//! The Francis QR fallback with its own stopping rules is [`crate::numeric::hqr`].
//!
//! Every loop here is bounded: a badly scaled matrix is an error
//! ([`NumericError::BadlyScaled`] or [`NumericError::NotConverged`]), never a
//! hang.
use nalgebra::allocator::Allocator;
use nalgebra::{Complex, Const, DMatrix, DVector, DefaultAllocator, Dim, OMatrix, OVector};

use crate::numeric::NumericError;

/// Cap on the Schur (Francis QR) iterations for an n × n matrix: 30 per eigenvalue.
pub fn schur_iteration_cap(n: usize) -> usize {
    30 * n.max(1)
}

/// Entries beyond this are refused, as the sweep's CPU reference does: no
/// physical matrix comes near it, and the balancing norms of a matrix that does
/// square it past f64.
pub const MAX_ENTRY: f64 = 1e150;

/// Cap on the balancing sweeps: each accepted rescaling lowers the row-plus-column
/// norm by ≥ 5 %, so a finite matrix scaled to max |a_ij| ∈ [1, 2) needs far fewer.
const BALANCE_SWEEPS: usize = 100;

/// Refuse a matrix the eigenvalue path cannot judge: a non-finite entry, or one
/// beyond ±[`MAX_ENTRY`].
pub fn check_finite(a: &DMatrix<f64>) -> Result<(), NumericError> {
    match a.iter().find(|x| !(x.is_finite() && x.abs() <= MAX_ENTRY)) {
        None => Ok(()),
        Some(&x) => Err(NumericError::BadlyScaled {
            value: x,
            limit: MAX_ENTRY,
        }),
    }
}

/// The exponent e of the exact power of two 2^e that brings a largest entry
/// `amax` into [1, 2) (0 for zero or non-finite `amax`): dividing by 2^e
/// rescales without any rounding, so every eigenvalue path scales with it
/// before balancing (whose norms square the entries) and Schur or QR (whose
/// products of subdiagonals underflow for tiny matrices).
pub fn power_of_two_exponent(amax: f64) -> i32 {
    if amax > 0.0 && amax.is_finite() {
        (amax.log2().floor() as i32).clamp(-1020, 1020)
    } else {
        0
    }
}

/// The exact power of two 2^e that brings max |a_ij| into [1, 2) (1 for a zero
/// matrix): dividing by it changes no eigenvalue direction and no rounding.
pub fn power_of_two_scale(a: &DMatrix<f64>) -> f64 {
    let amax = a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    2f64.powi(power_of_two_exponent(amax))
}

/// Parlett–Reinsch balancing D⁻¹AD with radix 2, in place, returning diag(D):
/// nalgebra's `balance_parlett_reinsch` step for step (so the two give the same
/// bits wherever that one ends), but with a cap on the sweeps and no rescaling of
/// a row or column whose norm is zero or not finite (nalgebra's loops without end
/// once a norm overflows). Exact (powers of two): the eigenvalues do not change.
/// Generic over the matrix size: the dense path here and the sweep's fixed-size
/// CPU reference both balance with it.
pub fn balance<D: Dim>(m: &mut OMatrix<f64, D, D>) -> OVector<f64, D>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    let dim = m.shape_generic().0;
    let n = dim.value();
    let mut d = OVector::from_element_generic(dim, Const::<1>, 1.0);
    for _ in 0..BALANCE_SWEEPS {
        let mut converged = true;
        for i in 0..n {
            let c2 = m.column(i).norm_squared();
            let r2 = m.row(i).norm_squared();
            let (mut c, mut r) = (c2.sqrt(), r2.sqrt());
            if !(c > 0.0 && r > 0.0 && c.is_finite() && r.is_finite()) {
                continue;
            }
            let s = c2 + r2;
            let mut f = 1.0f64;
            // At most ~2100 halvings/doublings span the f64 exponent range.
            for _ in 0..2100 {
                if c >= r / 2.0 {
                    break;
                }
                c *= 2.0;
                r /= 2.0;
                f *= 2.0;
            }
            for _ in 0..2100 {
                if c < r * 2.0 {
                    break;
                }
                c /= 2.0;
                r *= 2.0;
                f /= 2.0;
            }
            if c * c + r * r < 0.95 * s && f.is_finite() && f > 0.0 {
                converged = false;
                d[i] *= f;
                m.column_mut(i).scale_mut(f);
                m.row_mut(i).unscale_mut(f);
            }
        }
        if converged {
            break;
        }
    }
    d
}

/// Eigenvalues of a real square matrix, sorted by descending imaginary part then
/// descending real part (conjugate pairs adjacent, +Im first).
///
/// As the sweep's CPU reference: entries beyond ±1e150 are refused, the matrix
/// is scaled by an exact power of two to max |a_ij| ∈ [1, 2) (so no norm
/// overflows or underflows), balanced with a bounded sweep count, and reduced by
/// a capped Schur iteration; the eigenvalues are scaled back.
pub fn eigenvalues(a: &DMatrix<f64>) -> Result<Vec<Complex<f64>>, NumericError> {
    check_finite(a)?;
    let scale = power_of_two_scale(a);
    let mut m = a / scale;
    balance(&mut m);
    let cap = schur_iteration_cap(a.nrows());
    let schur = nalgebra::Schur::try_new(m, f64::EPSILON, cap)
        .ok_or(NumericError::NotConverged { iterations: cap })?;
    let mut ev: Vec<Complex<f64>> = schur
        .complex_eigenvalues()
        .iter()
        .map(|z| z * scale)
        .collect();
    if ev.iter().any(|z| !(z.re.is_finite() && z.im.is_finite())) {
        return Err(NumericError::NotConverged { iterations: cap });
    }
    ev.sort_by(|x, y| y.im.total_cmp(&x.im).then(y.re.total_cmp(&x.re)));
    Ok(ev)
}

/// max Re λ (1/τ_D).
pub fn spectral_abscissa(ev: &[Complex<f64>]) -> f64 {
    ev.iter().map(|z| z.re).fold(f64::NEG_INFINITY, f64::max)
}

/// Eigenvalues with Re λ ≥ 0.
pub fn unstable(ev: &[Complex<f64>]) -> Vec<Complex<f64>> {
    ev.iter().copied().filter(|z| z.re >= 0.0).collect()
}

/// Unit right eigenvector of `a` for eigenvalue `lambda`: the right singular
/// vector of A − λI with the smallest singular value. A − λI is scaled by an
/// exact power of two first, and the SVD iteration is capped: a failure is
/// [`NumericError::NotConverged`], never an endless loop.
pub fn eigenvector(
    a: &DMatrix<f64>,
    lambda: Complex<f64>,
) -> Result<DVector<Complex<f64>>, NumericError> {
    check_finite(a)?;
    let n = a.nrows();
    let m = DMatrix::from_fn(n, n, |r, c| {
        Complex::new(a[(r, c)], 0.0)
            - if r == c {
                lambda
            } else {
                Complex::new(0.0, 0.0)
            }
    });
    let amax = m.iter().fold(0.0f64, |x, z| x.max(z.norm()));
    let scale = 2f64.powi(power_of_two_exponent(amax));
    let m = m.unscale(scale);
    let cap = 100 * n.max(1);
    let svd = nalgebra::SVD::try_new(m, false, true, 5.0 * f64::EPSILON, cap)
        .ok_or(NumericError::NotConverged { iterations: cap })?;
    let v_t = svd.v_t.expect("v_t was requested");
    let k = svd
        .singular_values
        .iter()
        .enumerate()
        .min_by(|x, y| x.1.total_cmp(y.1))
        .map(|(i, _)| i)
        .unwrap_or(0);
    let v = v_t.row(k).transpose().map(|z| z.conj());
    if v.iter().any(|z| !(z.re.is_finite() && z.im.is_finite())) {
        return Err(NumericError::NotConverged { iterations: cap });
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eigenvalues_of_a_known_block_matrix() {
        // Blocks [[a, b], [-b, a]] have eigenvalues a ± bi; a similarity keeps them.
        let mut d = DMatrix::zeros(4, 4);
        d[(0, 0)] = -1.0;
        d[(0, 1)] = 2.0;
        d[(1, 0)] = -2.0;
        d[(1, 1)] = -1.0;
        d[(2, 2)] = -0.5;
        d[(3, 3)] = 3.0;
        let t = DMatrix::from_fn(4, 4, |r, c| {
            if r == c {
                2.0
            } else {
                0.1 * (r + 2 * c) as f64
            }
        });
        let a = &t * d * t.clone().try_inverse().unwrap();
        let ev = eigenvalues(&a).unwrap();
        let want = [
            Complex::new(-1.0, 2.0),
            Complex::new(3.0, 0.0),
            Complex::new(-0.5, 0.0),
            Complex::new(-1.0, -2.0),
        ];
        for (g, w) in ev.iter().zip(want) {
            assert!((g - w).norm() < 1e-10, "{g} vs {w}");
        }
        assert_eq!(unstable(&ev).len(), 1);
        let v = eigenvector(&a, ev[0]).unwrap();
        let r = &a.map(|x| Complex::new(x, 0.0)) * &v - &v * ev[0];
        assert!(r.norm() < 1e-10);
    }
}
