//! The report's analyses on the CPU in f64: modes, Lyapunov rms, spectra,
//! one-third-octave bands, ISO 2631 criteria, time histories.
use nalgebra::Complex;

pub mod hqr;
pub mod iso2631;
pub mod lyapunov;
pub mod modes;
pub mod octave;
pub mod probability;
pub mod quadrature;
pub mod riccati;
pub mod spectra;
pub mod transient;

/// A numerical failure of an analysis: a value, never a panic or a silent NaN.
#[derive(Debug, thiserror::Error)]
pub enum AnalysisError {
    #[error("the eigenvalue (Schur) iteration did not converge within {iterations} iterations")]
    NotConverged { iterations: usize },
    #[error(
        "the system matrix has an entry {value:e}, beyond ±{limit:e} (or not finite): the model is too badly scaled to analyse; check the vehicle or model file's values"
    )]
    BadlyScaled { value: f64, limit: f64 },
    #[error("{what} overflows f64 (a value {value}): the model is too badly scaled or too unstable to integrate")]
    Overflow { what: &'static str, value: f64 },
    #[error(
        "the system is unstable, so it has no steady state (no rms, no disk margins); unstable eigenvalues ({unit}): {}",
        format_eigenvalues(.eigenvalues)
    )]
    Unstable {
        eigenvalues: Vec<Complex<f64>>,
        /// The eigenvalues' unit: [`A_TIME_UNIT`] where the caller knows no
        /// better ([`AnalysisError::in_seconds`] converts).
        unit: &'static str,
    },
    #[error("the {what} equation is singular: {detail}")]
    Singular { what: &'static str, detail: String },
    #[error("no stabilising Riccati solution: {0}")]
    NoStabilisingSolution(String),
    #[error(transparent)]
    Quadrature(#[from] quadrature::QuadratureError),
}

/// The unit of eigenvalues of a matrix whose time unit is not known here.
pub const A_TIME_UNIT: &str = "1/time unit of A";

impl AnalysisError {
    /// [`AnalysisError::Unstable`] with its eigenvalues said to be in `unit`
    /// (the caller knows A's time unit); any other error unchanged.
    pub fn in_unit(self, unit: &'static str) -> Self {
        match self {
            AnalysisError::Unstable { eigenvalues, .. } => {
                AnalysisError::Unstable { eigenvalues, unit }
            }
            e => e,
        }
    }

    /// [`AnalysisError::Unstable`] with its eigenvalues converted to 1/s, A's
    /// time unit being `seconds_per_unit` s; any other error unchanged.
    pub fn in_seconds(self, seconds_per_unit: f64) -> Self {
        match self {
            AnalysisError::Unstable { eigenvalues, .. } => AnalysisError::Unstable {
                eigenvalues: eigenvalues.iter().map(|z| z / seconds_per_unit).collect(),
                unit: "1/s",
            },
            e => e,
        }
    }
}

/// `a ± bi` list for messages.
pub fn format_eigenvalues(ev: &[Complex<f64>]) -> String {
    ev.iter()
        .map(|z| format!("{:.4}{:+.4}i", z.re, z.im))
        .collect::<Vec<_>>()
        .join(", ")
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
