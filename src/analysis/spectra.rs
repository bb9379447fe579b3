//! Output power spectral densities from the frequency response.
//!
//! The transfer function from the unit-intensity white noise η to an output
//! y = scale · cᵀx is H(jω̃) = cᵀ (jω̃ I − A)⁻¹ d in the system's time unit of
//! τ_D seconds (ω̃ = 2π f τ_D).
//! Convention used throughout ridesweep: the **one-sided PSD per Hz** in the
//! output's unit squared,
//!
//! ```text
//!   S(f) = 2 τ_D · scale² · |H(j 2π f τ_D)|²        (g²/Hz for accelerations)
//! ```
//!
//! so that ∫₀^∞ S(f) df is the Lyapunov mean square (the two-sided unit-intensity
//! PSD in dynamic time, folded to f ≥ 0 and converted from ω̃ to Hz).
use nalgebra::{Complex, DMatrix, DVector};

use crate::numeric::quadrature;
use crate::numeric::NumericError;

/// Precomputed complex copies of A and d for repeated frequency responses.
pub struct FrequencyResponse {
    a: DMatrix<Complex<f64>>,
    d: DVector<Complex<f64>>,
    tau_d: f64,
}

impl FrequencyResponse {
    /// The responses of ẋ = A x + d η, time in units of `tau_d` seconds.
    pub fn new(a: &DMatrix<f64>, d: &DVector<f64>, tau_d: f64) -> Self {
        FrequencyResponse {
            a: a.map(|x| Complex::new(x, 0.0)),
            d: d.map(|x| Complex::new(x, 0.0)),
            tau_d,
        }
    }

    /// State response x(jω̃) = (jω̃ I − A)⁻¹ d at f Hz (None at a pole).
    pub fn state(&self, f_hz: f64) -> Option<DVector<Complex<f64>>> {
        let w = 2.0 * std::f64::consts::PI * f_hz * self.tau_d;
        let n = self.a.nrows();
        let m = DMatrix::from_fn(n, n, |r, c| {
            let jw = if r == c {
                Complex::new(0.0, w)
            } else {
                Complex::new(0.0, 0.0)
            };
            jw - self.a[(r, c)]
        });
        m.lu().solve(&self.d)
    }

    /// One-sided PSD of the output scale · cᵀx (`row` = c) at f Hz, in unit²/Hz.
    pub fn psd(&self, row: &DVector<f64>, scale: f64, f_hz: f64) -> f64 {
        match self.state(f_hz) {
            Some(x) => {
                let h: Complex<f64> = row.iter().zip(x.iter()).map(|(c, x)| x * *c).sum();
                2.0 * self.tau_d * scale * scale * h.norm_sqr()
            }
            None => f64::INFINITY,
        }
    }

    /// ∫ S df over [f_lo, f_hi] (f_hi may be infinite), relative tolerance `tol`.
    pub fn mean_square(
        &self,
        row: &DVector<f64>,
        scale: f64,
        f_lo: f64,
        f_hi: f64,
        tol: f64,
    ) -> Result<f64, NumericError> {
        let f = |x: f64| self.psd(row, scale, x);
        let v = if f_hi.is_infinite() {
            let split = 1.0;
            let low = if f_lo < split {
                quadrature::integrate(f, f_lo, split, tol)?
            } else {
                0.0
            };
            low + quadrature::integrate_to_infinity(f, f_lo.max(split), tol)?
        } else {
            quadrature::integrate(f, f_lo, f_hi, tol)?
        };
        Ok(v)
    }
}

/// Logarithmically spaced frequencies from f_lo to f_hi (Hz), `n` ≥ 2 points.
pub fn log_grid(f_lo: f64, f_hi: f64, n: usize) -> Vec<f64> {
    let r = (f_hi / f_lo).ln();
    (0..n)
        .map(|i| f_lo * (r * i as f64 / (n - 1) as f64).exp())
        .collect()
}
