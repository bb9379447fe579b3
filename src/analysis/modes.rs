//! Eigenvalues and natural modes (report Tables I–III): period, frequency,
//! damping ratio and the heave/pitch mode ratio h̄_r/θ_r of each oscillatory mode,
//! time constants of the real ones.
//!
//! Eigenvalues come from nalgebra's Schur decomposition after Parlett–Reinsch
//! balancing, with a capped iteration count; eigenvectors (nalgebra has none for
//! general matrices) from the right singular vector of A − λI belonging to its
//! smallest singular value.
use nalgebra::{Complex, DMatrix, DVector};

use super::AnalysisError;
use crate::model::statespace::{System, H_R, TH_R};

/// Cap on the Schur (Francis QR) iterations for an n × n matrix: 30 per eigenvalue.
pub fn schur_iteration_cap(n: usize) -> usize {
    30 * n.max(1)
}

/// Eigenvalues of a real square matrix, sorted by descending imaginary part then
/// descending real part (conjugate pairs adjacent, +Im first).
pub fn eigenvalues(a: &DMatrix<f64>) -> Result<Vec<Complex<f64>>, AnalysisError> {
    let mut m = a.clone();
    nalgebra::linalg::balancing::balance_parlett_reinsch(&mut m);
    let cap = schur_iteration_cap(a.nrows());
    let schur = nalgebra::Schur::try_new(m, f64::EPSILON, cap)
        .ok_or(AnalysisError::NotConverged { iterations: cap })?;
    let mut ev: Vec<Complex<f64>> = schur.complex_eigenvalues().iter().copied().collect();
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
/// vector of A − λI with the smallest singular value.
pub fn eigenvector(a: &DMatrix<f64>, lambda: Complex<f64>) -> DVector<Complex<f64>> {
    let n = a.nrows();
    let m = DMatrix::from_fn(n, n, |r, c| {
        Complex::new(a[(r, c)], 0.0)
            - if r == c {
                lambda
            } else {
                Complex::new(0.0, 0.0)
            }
    });
    let svd = m.svd(false, true);
    let v_t = svd.v_t.expect("v_t was requested");
    let k = svd
        .singular_values
        .iter()
        .enumerate()
        .min_by(|x, y| x.1.total_cmp(y.1))
        .map(|(i, _)| i)
        .unwrap_or(0);
    v_t.row(k).transpose().map(|z| z.conj())
}

/// One natural mode.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Mode {
    /// Eigenvalue in 1/τ_D (for a pair, the one with Im > 0).
    pub re: f64,
    pub im: f64,
    /// Real-time period 2π τ_D / Im λ (s), oscillatory modes only.
    pub period_s: Option<f64>,
    /// Frequency Im λ / (2π τ_D) (Hz), oscillatory modes only.
    pub frequency_hz: Option<f64>,
    /// Damping ratio −Re λ / |λ|.
    pub damping: f64,
    /// Time constant −τ_D / Re λ (s), real modes only.
    pub time_constant_s: Option<f64>,
    /// |h̄_r/θ_r| of the eigenvector, oscillatory modes only.
    pub ratio_mag: Option<f64>,
    /// Phase of h̄_r/θ_r in degrees, oscillatory modes only.
    pub ratio_deg: Option<f64>,
}

/// The modes of a suspension, oscillatory first (by descending frequency), then
/// real modes; `tau_d` is τ_D in seconds.
pub fn modes(sys: &System, tau_d: f64) -> Result<Vec<Mode>, AnalysisError> {
    let ev = eigenvalues(&sys.a)?;
    let scale = sys.a.norm().max(1.0);
    let mut out = Vec::new();
    for &z in &ev {
        let oscillatory = z.im.abs() > 1e-9 * scale;
        if oscillatory && z.im < 0.0 {
            continue; // the conjugate is listed
        }
        let damping = -z.re / z.norm();
        if oscillatory {
            let v = eigenvector(&sys.a, z);
            let ratio = v[H_R] / v[TH_R];
            out.push(Mode {
                re: z.re,
                im: z.im,
                period_s: Some(2.0 * std::f64::consts::PI * tau_d / z.im),
                frequency_hz: Some(z.im / (2.0 * std::f64::consts::PI * tau_d)),
                damping,
                time_constant_s: None,
                ratio_mag: Some(ratio.norm()),
                ratio_deg: Some(ratio.arg().to_degrees()),
            });
        } else {
            out.push(Mode {
                re: z.re,
                im: 0.0,
                period_s: None,
                frequency_hz: None,
                damping: if z.re == 0.0 { 0.0 } else { -z.re.signum() },
                time_constant_s: (z.re != 0.0).then(|| -tau_d / z.re),
                ratio_mag: None,
                ratio_deg: None,
            });
        }
    }
    Ok(out)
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
        let v = eigenvector(&a, ev[0]);
        let r = &a.map(|x| Complex::new(x, 0.0)) * &v - &v * ev[0];
        assert!(r.norm() < 1e-10);
    }
}
