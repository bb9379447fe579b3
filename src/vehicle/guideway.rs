//! The guideway input: roughness Φ(Ω) = A/Ω² makes the guideway slope θ_g white
//! noise, and a second-order filter (report eq. 7–11a, C-20) approximates the
//! averaging of the slope over the vehicle's length.
//!
//! In dynamic time (prime = d/dt̃), with (2μ)^½ = τ_D/τ_A and filter time constants
//! a, b in τ_A units, G_p(s̃) = 1/((1 + a s̃/(2μ)^½)(1 + b s̃/(2μ)^½)) gives
//!
//! ```text
//!   θ_ga'' + (1/a + 1/b)(2μ)^½ θ_ga' + (2μ)/(ab) θ_ga = (2μ)^¾ Ā^½ k/(ab) · η(t̃)
//!   h̄_ga' = (2μ)^½ θ_ga
//! ```
//!
//! (1/a + 1/b = 6.944 and 1/(ab) = 11.574 for the report's 0.24 and 0.36), with
//! Ā = A/c and η white noise of unit intensity, E[η(t̃)η(s̃)] = δ(t̃ − s̃). The input
//! intensity scale k is the file's `guideway.rms_scale`.
use crate::vehicle::file::Vehicle;

/// Coefficients of the guideway filter θ_ga'' + c1 θ_ga' + c0 θ_ga = g η.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GuidewayFilter {
    /// Damping coefficient (1/a + 1/b)(2μ)^½.
    pub c1: f64,
    /// Stiffness coefficient 2μ/(ab).
    pub c0: f64,
    /// Input gain (2μ)^¾ Ā^½ k/(ab).
    pub gain: f64,
}

impl GuidewayFilter {
    pub fn of(v: &Vehicle) -> GuidewayFilter {
        let [a, b] = v.guideway.filter_time_constants;
        let two_mu = 2.0 * v.flight.relative_density;
        let a_bar = v.guideway.roughness_ft / v.geometry.chord_ft;
        GuidewayFilter {
            c1: (1.0 / a + 1.0 / b) * two_mu.sqrt(),
            c0: two_mu / (a * b),
            gain: two_mu.powf(0.75) * a_bar.sqrt() * v.guideway.rms_scale / (a * b),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn report_coefficients() {
        // Eq. C-20: 6.944 (2μ)^½ and 11.574 (2μ) with μ = 4.24.
        let f = GuidewayFilter::of(&Vehicle::tracv_1977());
        let s = (2.0f64 * 4.24).sqrt();
        assert!((f.c1 / s - 6.944).abs() < 1e-3);
        assert!((f.c0 / (2.0 * 4.24) - 11.574).abs() < 1e-3);
    }
}
