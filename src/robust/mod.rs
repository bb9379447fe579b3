//! Robustness answers beyond grids: how far the nominal design is from the
//! stability boundary along every parameter direction ([`margins`]), how fast
//! each eigenvalue and the ride move with each parameter ([`sensitivity`]), the
//! worst point of a sweep file's box ([`worst_case`]), and the exact binomial
//! intervals a Monte Carlo estimate needs (`numeric::probability`).
//!
//! A sweep evaluates a metric on a grid and leaves the reader to interpolate;
//! the questions the report closes with ("how much more gain before the vehicle
//! diverges?", "which derivative matters most?") have exact answers from the
//! CPU f64 model, found here by bracketing and bisection, first-order
//! perturbation theory and a local optimiser seeded by a coarse sweep.
//!
//! Everything here works on a [`Family`] (named parameters → direct model
//! assembly); nothing here knows clap. [`bars`] draws the sensitivity bar chart
//! with the [`crate::figures`] plumbing; [`report`] builds the commands' JSON.
use crate::error::{ErrorKind, Kinded};
use nalgebra::{Complex, DMatrix};

use crate::family::{parameter_names, Family, FamilyError};
use crate::numeric::eig::eigenvalues;
use crate::numeric::NumericError;
use crate::vehicle::file::{Station, Vehicle};
use crate::vehicle::statespace::{Gains, Springs, Suspension};

pub mod bars;
pub mod certify;
pub mod certify_figures;
pub mod certify_gpu;
pub mod design_lmi;
pub mod design_pareto;
pub mod design_plant;
pub mod design_tuned;
pub mod disk;
pub mod kharitonov;
pub mod margins;
pub mod report;
pub mod ride_certify;
pub mod ride_plan;
pub mod robust_design;
pub mod sensitivity;
pub mod subbox;
pub mod worst_case;

/// Why a robustness analysis could not be carried out. Numerical trouble at one
/// trial point is never an error (it ends a search or is skipped); these are
/// malformed requests and failures of the nominal design itself.
#[derive(Debug, thiserror::Error)]
pub enum RobustError {
    /// An option is out of range; the message says what to write instead.
    #[error("{0}")]
    BadInput(String),
    /// The nominal design is unstable, so it has no margin and no rms.
    #[error(
        "{system} is unstable at its nominal point (max Re λ = {abscissa:.6} per {time_unit}): \
         it has no stability margin; start from a stable design"
    )]
    NominalUnstable {
        /// The family's label ("the active suspension", "the model `x`").
        system: String,
        abscissa: f64,
        time_unit: String,
    },
    #[error(transparent)]
    Family(#[from] FamilyError),
    #[error(transparent)]
    Analysis(#[from] NumericError),
    #[error(transparent)]
    Run(#[from] crate::sweep::run::RunError),
    #[error(transparent)]
    Figure(#[from] crate::figures::FigureError),
    /// The local optimiser failed (argmin's message).
    #[error("the local optimiser failed: {0}")]
    Optimiser(String),
    /// The robust design's LMIs have no solution over the box (the message
    /// gives the largest scale found feasible).
    #[error("{0}")]
    NoCommonLyapunov(String),
}

/// The c.g. station of a vehicle: the file's station called `cg`, or one at x̄_cg.
pub fn cg_station(v: &Vehicle) -> Station {
    v.station("cg").unwrap_or_else(|| Station {
        name: "cg".into(),
        x: v.geometry.x_cg,
    })
}

/// The base design of a suspension: the vehicle's gains (file or LQR) for active
/// and blind, its springs for passive.
pub fn base_design(v: &Vehicle, s: Suspension) -> Result<(Gains, Springs), RobustError> {
    let gains = match s {
        Suspension::Active | Suspension::Blind => crate::design::lqr::vehicle_gains(v)?,
        _ => Gains::zeros(),
    };
    Ok((gains, Springs::of(v)))
}

/// Every parameter that applies to suspension `s` and changes its state matrix,
/// in [`parameter_names`] order: stability and control derivatives, passive
/// springs, dampers and hinge-moment constants (passive), gain entries and path
/// scales (active, blind; for blind only those on h̄_r and θ_r, since the others
/// are not fed back). A parameter is dropped when scaling it by 1.5 (or setting
/// it to 1 from 0) leaves A unchanged.
pub fn applicable_parameters(
    v: &Vehicle,
    s: Suspension,
    gains: &Gains,
    springs: &Springs,
) -> Result<Vec<String>, RobustError> {
    let mut out = Vec::new();
    for name in parameter_names() {
        let fam = match Family::new(
            v.clone(),
            s,
            std::slice::from_ref(&name),
            vec![cg_station(v)],
            Some(*gains),
            Some(*springs),
        ) {
            Ok(f) => f,
            Err(FamilyError::NotApplicable { .. }) => continue,
            Err(e) => return Err(e.into()),
        };
        let x0 = fam.nominal()[0];
        let x1 = if x0 != 0.0 { 1.5 * x0 } else { 1.0 };
        if fam.state_matrix(&[x0]) != fam.state_matrix(&[x1]) {
            out.push(name);
        }
    }
    Ok(out)
}

/// Spectral abscissa max Re λ(A) (1/τ_D) and the eigenvalue that attains it
/// (for a conjugate pair, the member with Im ≥ 0). `None` when A is not finite or
/// the Schur iteration does not converge: the point cannot be judged.
pub fn dominant_eigenvalue(a: &DMatrix<f64>) -> Option<Complex<f64>> {
    if !a.iter().all(|x| x.is_finite()) {
        return None;
    }
    let ev = eigenvalues(a).ok()?;
    ev.into_iter()
        .max_by(|x, y| x.re.total_cmp(&y.re).then(x.im.total_cmp(&y.im)))
}

/// Unit of a TRACV parameter's value, for tables (defined with the
/// parameters, in `family::tracv`).
pub use crate::family::tracv::parameter_unit;

/// Frequency of an eigenvalue in Hz: |Im λ| / (2π τ_D), λ in 1/τ_D, τ_D in s.
pub fn frequency_hz(lambda: Complex<f64>, tau_d: f64) -> f64 {
    lambda.im.abs() / (2.0 * std::f64::consts::PI * tau_d)
}

/// Whether an eigenvalue is oscillatory: |Im λ| > 1e-9 · max(|λ|, 1), the sweep
/// metrics' threshold ([`crate::eval::metrics::OSCILLATORY_REL`]).
pub fn is_oscillatory(lambda: Complex<f64>) -> bool {
    lambda.im.abs() > crate::eval::metrics::OSCILLATORY_REL * lambda.norm().max(1.0)
}

impl Kinded for RobustError {
    fn kind(&self) -> ErrorKind {
        match self {
            RobustError::BadInput(_) => ErrorKind::BadInput,
            RobustError::Family(e) => e.kind(),
            RobustError::NominalUnstable { .. }
            | RobustError::Optimiser(_)
            | RobustError::NoCommonLyapunov(_) => ErrorKind::Numerical,
            RobustError::Analysis(e) => e.kind(),
            RobustError::Run(e) => e.kind(),
            RobustError::Figure(e) => e.kind(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn applicable_parameters_follow_the_suspension() {
        let v = Vehicle::tracv_1977();
        let (g, sp) = base_design(&v, Suspension::Active).unwrap();
        let active = applicable_parameters(&v, Suspension::Active, &g, &sp).unwrap();
        // 8 derivatives, 4 control derivatives, 12 gains, 6 paths.
        assert_eq!(active.len(), 30, "{active:?}");
        assert!(active.iter().all(|n| !n.starts_with("passive.")));
        let blind = applicable_parameters(&v, Suspension::Blind, &g, &sp).unwrap();
        // Only the gains and paths on h_r and th_r act: 12 + 4 + 2.
        assert_eq!(blind.len(), 18, "{blind:?}");
        assert!(blind.contains(&"gain.dw1.h_r".to_string()));
        assert!(!blind.contains(&"gain.dw1.h_v_dot".to_string()));
        let passive = applicable_parameters(&v, Suspension::Passive, &g, &sp).unwrap();
        assert_eq!(passive.len(), 8 + 4 + 6, "{passive:?}");
        let rigid = applicable_parameters(&v, Suspension::Rigid, &g, &sp).unwrap();
        assert_eq!(rigid.len(), 8, "{rigid:?}");
    }

    #[test]
    fn units_of_parameters() {
        assert_eq!(parameter_unit("passive.K1_ftlb_per_rad"), "ft·lb/rad");
        assert_eq!(parameter_unit("passive.B2_ftlbs_per_rad"), "ft·lb·s/rad");
        assert_eq!(parameter_unit("path.h_r"), "x nominal");
        assert_eq!(parameter_unit("derivatives.CL_h"), "nondim");
    }

    #[test]
    fn dominant_eigenvalue_refuses_non_finite_matrices() {
        let mut a = DMatrix::from_row_slice(2, 2, &[-1.0, 2.0, -2.0, -1.0]);
        let z = dominant_eigenvalue(&a).unwrap();
        assert!((z - Complex::new(-1.0, 2.0)).norm() < 1e-12, "{z}");
        assert!(is_oscillatory(z));
        a[(0, 1)] = f64::INFINITY;
        assert!(dominant_eigenvalue(&a).is_none());
    }
}
