//! Generic dense f64 numerics below every layer that uses them, grouped by
//! decomposition, not by caller, and knowing no physics: the eigenvalue path
//! ([`eig`], with the Francis QR of [`hqr`]), Lyapunov equations by Kronecker
//! form and by Bartels–Stewart ([`lyapunov`]), the Riccati equation
//! ([`riccati`]), quadrature ([`quadrature`]), one-dimensional search
//! ([`search`]), binomial confidence intervals ([`probability`]), exact
//! Laurent polynomials ([`polynomial`], behind the exact multi-affine forms of
//! `certify` and the sweep kernels) and outward-rounded interval arithmetic
//! ([`interval`], behind `certify`'s coefficient test). Their failures are one type, [`NumericError`].
use crate::error::{ErrorKind, Kinded};
use nalgebra::Complex;

pub mod bfgs;
pub mod eig;
pub mod hqr;
pub mod interval;
pub mod lyapunov;
pub mod polynomial;
pub mod probability;
pub mod quadrature;
pub mod riccati;
pub mod search;

/// A numerical failure of an analysis: a value, never a panic or a silent NaN.
#[derive(Debug, thiserror::Error)]
pub enum NumericError {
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
        /// better ([`NumericError::in_seconds`] converts).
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

impl NumericError {
    /// [`NumericError::Unstable`] with its eigenvalues said to be in `unit`
    /// (the caller knows A's time unit); any other error unchanged.
    pub fn in_unit(self, unit: &'static str) -> Self {
        match self {
            NumericError::Unstable { eigenvalues, .. } => {
                NumericError::Unstable { eigenvalues, unit }
            }
            e => e,
        }
    }

    /// [`NumericError::Unstable`] with its eigenvalues converted to 1/s, A's
    /// time unit being `seconds_per_unit` s; any other error unchanged.
    pub fn in_seconds(self, seconds_per_unit: f64) -> Self {
        match self {
            NumericError::Unstable { eigenvalues, .. } => NumericError::Unstable {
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

impl Kinded for NumericError {
    fn kind(&self) -> ErrorKind {
        ErrorKind::Numerical
    }
}
