//! Free response after an initial disturbance (report Figs. 4, 7, 10):
//! x(t̃) = e^{A t̃} x₀, sampled by powers of the exact one-step transition matrix
//! e^{A Δt̃} (nalgebra's Padé matrix exponential, with a bounded scaling and
//! squaring of our own for large ‖A Δt̃‖), not by a numerical integrator.
use nalgebra::{DMatrix, DVector};

use crate::numeric::eig::check_finite;
use crate::numeric::NumericError;

/// A sampled time history.
#[derive(Clone, Debug)]
pub struct History {
    /// Real time, s.
    pub t_s: Vec<f64>,
    /// State at each sample.
    pub x: Vec<DVector<f64>>,
}

impl History {
    /// State `k` at each sample.
    pub fn state(&self, k: usize) -> Vec<f64> {
        self.x.iter().map(|x| x[k]).collect()
    }
}

/// ‖·‖₁ above which [`expm`] scales by 2^s itself before calling nalgebra: its
/// Padé choice takes ‖A⁴‖^¼ … ‖A¹⁰‖^⅒, which overflow for a large finite A and
/// then ask for 2⁶⁴ squarings (a hang). Below it nalgebra's own choice is kept.
const EXPM_DIRECT_NORM: f64 = 1e6;

/// e^M by scaling and squaring, bounded: M/2^s has ‖·‖₁ ≤ 1 (s ≤ ~1100 for any
/// finite M), and a square that overflows stops with an error.
pub fn expm(m: &DMatrix<f64>) -> Result<DMatrix<f64>, NumericError> {
    check_finite(m)?;
    let norm1 = (0..m.ncols())
        .map(|c| m.column(c).iter().map(|x| x.abs()).sum::<f64>())
        .fold(0.0f64, f64::max);
    if norm1 <= EXPM_DIRECT_NORM {
        let e = m.exp();
        return finite_or_overflow(e);
    }
    let s = norm1.log2().ceil().max(0.0) as i32;
    let mut e = (m * 2f64.powi(-s)).exp();
    for _ in 0..s {
        e = &e * &e;
        if !e.iter().all(|x| x.is_finite()) {
            break;
        }
    }
    finite_or_overflow(e)
}

fn finite_or_overflow(e: DMatrix<f64>) -> Result<DMatrix<f64>, NumericError> {
    match e.iter().find(|x| !x.is_finite()) {
        None => Ok(e),
        Some(&x) => Err(NumericError::Overflow {
            what: "the transition matrix e^(A dt)",
            value: x,
        }),
    }
}

/// Response of ẋ = A x (time in units of `tau_d` seconds) from x0 over
/// `duration_s` real seconds in `steps` equal steps. An exponential or a
/// state that overflows f64 is an error, not a history of inf.
pub fn free_response(
    a: &DMatrix<f64>,
    x0: &DVector<f64>,
    tau_d: f64,
    duration_s: f64,
    steps: usize,
) -> Result<History, NumericError> {
    let dt = duration_s / steps as f64;
    let phi = expm(&(a * (dt / tau_d)))?;
    let mut t_s = Vec::with_capacity(steps + 1);
    let mut x = Vec::with_capacity(steps + 1);
    let mut cur = x0.clone();
    for k in 0..=steps {
        if let Some(&v) = cur.iter().find(|v| !v.is_finite()) {
            return Err(NumericError::Overflow {
                what: "the free response",
                value: v,
            });
        }
        t_s.push(k as f64 * dt);
        x.push(cur.clone());
        cur = &phi * &cur;
    }
    Ok(History { t_s, x })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_closed_form_of_a_damped_oscillator() {
        let (z, w) = (0.2, 2.0);
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -w * w, -2.0 * z * w]);
        let x0 = DVector::from_vec(vec![1.0, 0.0]);
        let h = free_response(&a, &x0, 1.0, 5.0, 500).unwrap();
        let wd = w * (1.0f64 - z * z).sqrt();
        for (t, x) in h.t_s.iter().zip(&h.x) {
            let exact = (-z * w * t).exp() * ((wd * t).cos() + z * w / wd * (wd * t).sin());
            assert!((x[0] - exact).abs() < 1e-10, "t = {t}");
        }
    }
}
