//! Sensitivity of every eigenvalue, of the spectral abscissa and of the rms c.g.
//! acceleration to every parameter at the nominal design.
//!
//! Margins say how far a parameter may move; sensitivities say which parameters
//! matter at all, ranked, from one linearisation instead of a sweep per
//! parameter.
//!
//! **∂A/∂p.** Each parameter gets a one-parameter [`Family`]; its exact
//! parametric expansion S(z) = S̄ + δ L (S = [A; C], δ = z − z̄, z = p or 1/p,
//! [`Family::parametric`], verified against direct assembly) gives the linear
//! term L, and the chain rule gives ∂S/∂p = L·dz/dp with dz/dp = 1 or −1/p²
//! (dampers). Every TRACV entry is affine in z for a single parameter, so L is
//! the exact derivative, not a difference quotient. Should the expansion ever be
//! refused, a central difference of [`Family::assemble`] with step 1e-6·|p| is
//! used instead, and the result says so.
//!
//! **Eigenvalues** (first-order perturbation theory, simple eigenvalues): with
//! right and left eigenvectors A v = λ v, wᴴ A = λ wᴴ,
//!
//! ```text
//!     ∂λ/∂p = wᴴ (∂A/∂p) v / (wᴴ v),      κ(λ) = ‖w‖ ‖v‖ / |wᴴ v|
//! ```
//!
//! v from [`eigenvector`] (A − λI), w = eigenvector(Aᵀ, λ̄). κ is the
//! eigenvalue's condition number; a large κ (nearly defective λ) warns that the
//! first-order derivative has a small region of validity. The spectral abscissa
//! α = max Re λ has ∂α/∂p = Re ∂λ*/∂p for the dominant eigenvalue λ*.
//!
//! **rms** of the c.g. acceleration y = cᵀx (in g: r = s·√(cᵀΣc), s = 1/C_L0):
//! Σ solves A Σ + Σ Aᵀ + d dᵀ = 0 with d independent of p, so differentiating,
//!
//! ```text
//!     A Σ' + Σ' Aᵀ + (A' Σ + Σ A'ᵀ) = 0,
//!     ∂r/∂p = s · (2 c'ᵀ Σ c + cᵀ Σ' c) / (2 √(cᵀ Σ c))
//! ```
//!
//! (c' = ∂c/∂p: the acceleration row is row 1 of A at the c.g.). The same
//! Kronecker-form solver as the rms ([`solve_lyapunov`]) gives Σ'.
//!
//! **Normalised (logarithmic) sensitivities**: p·∂λ/∂p (the change of λ per unit
//! relative change of p, 1/τ_D) and, for the rms, p·∂r/∂p (g) and
//! (p/r)·∂r/∂p = ∂ln r/∂ln p (dimensionless).
use std::path::{Path, PathBuf};

use nalgebra::{Complex, DMatrix, DVector};

use super::bars::{bar_chart, Bar};
use super::{cg_station, RobustError};
use crate::analysis::lyapunov::solve_lyapunov;
use crate::analysis::modes::{eigenvalues, eigenvector};
use crate::analysis::AnalysisError;
use crate::model::statespace::{Gains, Springs, Suspension};
use crate::model::vehicle::Vehicle;
use crate::sweep::family::Family;
use crate::sweep::parametric::VarMap;

/// Where ∂A/∂p came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum DerivativeSource {
    /// The linear term of the exact one-parameter expansion (chain rule for 1/p).
    #[serde(rename = "parametric linear term")]
    Parametric,
    /// A central difference of direct assembly, step 1e-6·|p| (fallback).
    #[serde(rename = "central difference")]
    CentralDifference,
}

/// ∂S/∂p for one parameter: the state matrix part and the c.g. acceleration row.
#[derive(Clone, Debug)]
pub struct MatrixDerivative {
    pub da: DMatrix<f64>,
    /// ∂c/∂p for the c.g. acceleration output row (nondimensional).
    pub dc: DVector<f64>,
    pub source: DerivativeSource,
}

/// One parameter's sensitivities.
#[derive(Clone, Debug)]
pub struct ParamSensitivity {
    /// Sweep-file name, e.g. `derivatives.CL_h`.
    pub param: String,
    /// Nominal value (the parameter's unit).
    pub nominal: f64,
    /// ∂λ_i/∂p for each nominal eigenvalue, in [`Sensitivities::eigenvalues`] order
    /// (1/τ_D per unit of p).
    pub eigen: Vec<Complex<f64>>,
    /// ∂α/∂p, α the spectral abscissa (1/τ_D per unit of p).
    pub abscissa: f64,
    /// ∂r/∂p, r the rms c.g. acceleration (g per unit of p); None if no rms.
    pub rms: Option<f64>,
    pub source: DerivativeSource,
}

impl ParamSensitivity {
    /// p·∂α/∂p (1/τ_D).
    pub fn abscissa_normalised(&self) -> f64 {
        self.nominal * self.abscissa
    }
    /// p·∂λ_i/∂p (1/τ_D).
    pub fn eigen_normalised(&self, i: usize) -> Complex<f64> {
        self.eigen[i] * self.nominal
    }
    /// p·∂r/∂p (g).
    pub fn rms_normalised(&self) -> Option<f64> {
        self.rms.map(|d| self.nominal * d)
    }
}

/// Sensitivities of a suspension's eigenvalues and rms at its nominal design.
#[derive(Clone, Debug)]
pub struct Sensitivities {
    pub suspension: Suspension,
    /// Nominal eigenvalues (1/τ_D), [`eigenvalues`] order.
    pub eigenvalues: Vec<Complex<f64>>,
    /// Condition number κ(λ_i) = ‖w‖‖v‖/|wᴴv| of each.
    pub condition: Vec<f64>,
    /// Index of the dominant eigenvalue (largest Re, Im ≥ 0 of a pair).
    pub dominant: usize,
    /// rms c.g. acceleration (g), or why there is none.
    pub rms_cg_g: Result<f64, String>,
    /// One per applicable parameter, ranked by |p·∂α/∂p| (largest first).
    pub params: Vec<ParamSensitivity>,
    /// τ_D (s), to turn eigenvalues into Hz.
    pub tau_d: f64,
}

/// Right eigenvectors v, left eigenvectors w and wᴴv of every eigenvalue of A.
struct EigenBasis {
    v: Vec<DVector<Complex<f64>>>,
    w: Vec<DVector<Complex<f64>>>,
    wv: Vec<Complex<f64>>,
}

impl EigenBasis {
    fn new(a: &DMatrix<f64>, ev: &[Complex<f64>]) -> Result<EigenBasis, AnalysisError> {
        let at = a.transpose();
        let mut b = EigenBasis {
            v: Vec::new(),
            w: Vec::new(),
            wv: Vec::new(),
        };
        for &l in ev {
            let v = eigenvector(a, l)?;
            let w = eigenvector(&at, l.conj())?;
            b.wv.push(w.dotc(&v));
            b.v.push(v);
            b.w.push(w);
        }
        Ok(b)
    }

    /// ∂λ_i/∂p = wᴴ A' v / (wᴴ v).
    fn derivative(&self, i: usize, da: &DMatrix<f64>) -> Complex<f64> {
        let dac = da.map(|x| Complex::new(x, 0.0));
        self.w[i].dotc(&(&dac * &self.v[i])) / self.wv[i]
    }

    /// κ = ‖w‖‖v‖/|wᴴv| (the vectors are unit).
    fn condition(&self, i: usize) -> f64 {
        self.v[i].norm() * self.w[i].norm() / self.wv[i].norm()
    }
}

/// Eigenvalue derivatives ∂λ_i/∂p = wᴴ A' v / (wᴴ v) for the eigenvalues `ev`
/// of `a` (module doc).
pub fn eigenvalue_derivatives(
    a: &DMatrix<f64>,
    da: &DMatrix<f64>,
    ev: &[Complex<f64>],
) -> Result<Vec<Complex<f64>>, AnalysisError> {
    let b = EigenBasis::new(a, ev)?;
    Ok((0..ev.len()).map(|i| b.derivative(i, da)).collect())
}

/// Σ' solving A Σ' + Σ' Aᵀ + (A' Σ + Σ A'ᵀ) = 0, the derivative of the
/// stationary covariance.
pub fn covariance_derivative(
    a: &DMatrix<f64>,
    sigma: &DMatrix<f64>,
    da: &DMatrix<f64>,
) -> Result<DMatrix<f64>, RobustError> {
    let w = da * sigma + sigma * da.transpose();
    if w.iter().all(|x| *x == 0.0) {
        return Ok(DMatrix::zeros(a.nrows(), a.ncols()));
    }
    Ok(solve_lyapunov(a, &w)?.0)
}

/// ∂r/∂p for r = scale·√(cᵀΣc): scale·(2 c'ᵀΣc + cᵀΣ'c) / (2√(cᵀΣc)).
pub fn rms_derivative(
    sigma: &DMatrix<f64>,
    dsigma: &DMatrix<f64>,
    c: &DVector<f64>,
    dc: &DVector<f64>,
    scale: f64,
) -> f64 {
    let ms = (c.transpose() * sigma * c)[(0, 0)];
    let dms = 2.0 * (dc.transpose() * sigma * c)[(0, 0)] + (c.transpose() * dsigma * c)[(0, 0)];
    scale * dms / (2.0 * ms.sqrt())
}

/// ∂A/∂p and ∂c/∂p of a one-parameter family at its nominal (module doc).
pub fn matrix_derivative(family: &Family) -> Result<MatrixDerivative, RobustError> {
    let p0 = family.nominal();
    if p0.len() != 1 {
        return Err(RobustError::BadInput(format!(
            "matrix_derivative needs a one-parameter family, got {}",
            p0.len()
        )));
    }
    let n = family.n_states();
    let (s0, _) = family.assemble(&p0);
    let (ds, source) = match family.parametric() {
        Ok(sys) => {
            let mut l = vec![0.0; s0.len()];
            for t in sys.terms.iter().filter(|t| t.a == 1 && t.b == 0) {
                l[t.entry as usize] += t.coef;
            }
            let dz_dp = match sys.vars[0].0 {
                VarMap::Identity => 1.0,
                VarMap::Reciprocal => -1.0 / (p0[0] * p0[0]),
            };
            (
                l.iter().map(|x| x * dz_dp).collect::<Vec<_>>(),
                DerivativeSource::Parametric,
            )
        }
        Err(_) => {
            let h = if p0[0] != 0.0 {
                1e-6 * p0[0].abs()
            } else {
                1e-6
            };
            let (plus, _) = family.assemble(&[p0[0] + h]);
            let (minus, _) = family.assemble(&[p0[0] - h]);
            (
                plus.iter()
                    .zip(&minus)
                    .map(|(a, b)| (a - b) / (2.0 * h))
                    .collect(),
                DerivativeSource::CentralDifference,
            )
        }
    };
    let da = DMatrix::from_row_slice(n, n, &ds[..n * n]);
    // Output 0 is the acceleration at the family's first station (the c.g.).
    let dc = DVector::from_row_slice(&ds[n * n..n * n + n]);
    Ok(MatrixDerivative { da, dc, source })
}

/// Sensitivities of `suspension` at the vehicle's base design (module doc).
pub fn sensitivities(
    vehicle: &Vehicle,
    suspension: Suspension,
) -> Result<Sensitivities, RobustError> {
    let (gains, springs) = super::base_design(vehicle, suspension)?;
    sensitivities_of(vehicle, suspension, &gains, &springs)
}

/// As [`sensitivities`] for a given base design.
pub fn sensitivities_of(
    vehicle: &Vehicle,
    suspension: Suspension,
    gains: &Gains,
    springs: &Springs,
) -> Result<Sensitivities, RobustError> {
    let names = super::applicable_parameters(vehicle, suspension, gains, springs)?;
    let station = cg_station(vehicle);
    let one = |name: &String| {
        Family::new(
            vehicle.clone(),
            suspension,
            std::slice::from_ref(name),
            vec![station.clone()],
            Some(*gains),
            Some(*springs),
        )
    };
    // The nominal system (any one-parameter family at its nominal is it).
    let base = Family::new(
        vehicle.clone(),
        suspension,
        &[],
        vec![station.clone()],
        Some(*gains),
        Some(*springs),
    )?;
    let sys = base.tracv().expect("a TRACV family").system(&[]);
    let (s0, _) = base.assemble(&[]);
    let n = sys.n();
    let c = DVector::from_row_slice(&s0[n * n..n * n + n]);
    let scale = base.output_scales()[0];
    let ev = eigenvalues(&sys.a)?;
    let dominant = (0..ev.len())
        .max_by(|&i, &j| {
            ev[i]
                .re
                .total_cmp(&ev[j].re)
                .then(ev[i].im.total_cmp(&ev[j].im))
        })
        .unwrap_or(0);
    let basis = EigenBasis::new(&sys.a, &ev)?;
    let stable = ev.iter().all(|z| z.re < 0.0);
    let sigma = if stable {
        let w = &sys.d * sys.d.transpose();
        Some(solve_lyapunov(&sys.a, &w)?.0)
    } else {
        None
    };
    let rms_cg_g = match &sigma {
        Some(s) => Ok(scale * (c.transpose() * s * &c)[(0, 0)].max(0.0).sqrt()),
        None => Err(format!(
            "the nominal {suspension} system is unstable (max Re λ = {:.6} 1/tau_D): no rms",
            ev[dominant].re
        )),
    };
    let mut params = Vec::with_capacity(names.len());
    for name in &names {
        let fam = one(name)?;
        let d = matrix_derivative(&fam)?;
        let eigen: Vec<Complex<f64>> = (0..ev.len()).map(|i| basis.derivative(i, &d.da)).collect();
        let rms = match &sigma {
            Some(s) => {
                let ds = covariance_derivative(&sys.a, s, &d.da)?;
                Some(rms_derivative(s, &ds, &c, &d.dc, scale))
            }
            None => None,
        };
        params.push(ParamSensitivity {
            param: name.clone(),
            nominal: fam.nominal()[0],
            abscissa: eigen[dominant].re,
            eigen,
            rms,
            source: d.source,
        });
    }
    params.sort_by(|a, b| {
        b.abscissa_normalised()
            .abs()
            .total_cmp(&a.abscissa_normalised().abs())
    });
    Ok(Sensitivities {
        suspension,
        condition: (0..ev.len()).map(|i| basis.condition(i)).collect(),
        eigenvalues: ev,
        dominant,
        rms_cg_g,
        params,
        tau_d: vehicle.flight.tau_dynamic_s,
    })
}

/// Draw the two bar charts in `dir`: `sensitivity_abscissa.png` (p·∂α/∂p,
/// 1/τ_D) and, when the rms exists, `sensitivity_rms.png` ((p/r)·∂r/∂p), each
/// with its CSV. Bars are ranked by magnitude. Returns the files written.
pub fn write_figures(s: &Sensitivities, dir: &Path) -> Result<Vec<PathBuf>, RobustError> {
    let mut written = Vec::new();
    let mut bars: Vec<Bar> = s
        .params
        .iter()
        .map(|p| Bar::new(&p.param, p.abscissa_normalised()))
        .collect();
    bars.sort_by(|a, b| b.value.abs().total_cmp(&a.value.abs()));
    let path = dir.join("sensitivity_abscissa.png");
    bar_chart(
        &path,
        &format!(
            "{} suspension: sensitivity of the spectral abscissa",
            s.suspension
        ),
        "p·∂(max Re λ)/∂p (1/tau_D)",
        "p_dabscissa_dp_per_tau_d",
        &bars,
    )?;
    written.push(path.clone());
    written.push(crate::figures::csv_path(&path));
    if let Ok(r) = s.rms_cg_g {
        let mut bars: Vec<Bar> = s
            .params
            .iter()
            .filter_map(|p| p.rms_normalised().map(|d| Bar::new(&p.param, d / r)))
            .collect();
        bars.sort_by(|a, b| b.value.abs().total_cmp(&a.value.abs()));
        let path = dir.join("sensitivity_rms.png");
        bar_chart(
            &path,
            &format!(
                "{} suspension: sensitivity of rms c.g. acceleration ({:.3e} g)",
                s.suspension, r
            ),
            "(p/r)·∂r/∂p (dimensionless)",
            "dln_rms_dln_p",
            &bars,
        )?;
        written.push(path.clone());
        written.push(crate::figures::csv_path(&path));
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::lyapunov::{covariance, rms};
    use crate::model::statespace::outputs;

    #[test]
    fn eigenvalue_derivatives_of_a_known_matrix() {
        // A(p) = [[p, 1], [-4, -1]]: λ² − (p − 1)λ + (4 − p) = 0 (trace p − 1,
        // determinant 4 − p). Compare with a central difference of the closed-form
        // root (truncation h²·|λ'''|/6 ≈ 1e-12, rounding 1e-16/h ≈ 1e-10).
        let a = |p: f64| DMatrix::from_row_slice(2, 2, &[p, 1.0, -4.0, -1.0]);
        let root = |p: f64| {
            let tr = p - 1.0;
            let det = -p + 4.0;
            let disc = Complex::new(tr * tr - 4.0 * det, 0.0).sqrt();
            (Complex::new(tr, 0.0) + disc) / 2.0
        };
        let ev = eigenvalues(&a(0.0)).unwrap();
        let mut da = DMatrix::zeros(2, 2);
        da[(0, 0)] = 1.0;
        let d = eigenvalue_derivatives(&a(0.0), &da, &ev).unwrap();
        let h = 1e-6;
        let want = (root(h) - root(-h)) / (2.0 * h);
        let i = ev.iter().position(|z| z.im > 0.0).unwrap();
        assert!((d[i] - want).norm() < 1e-8, "{} vs {want}", d[i]);
        // The trace is the sum of the eigenvalues: Σ ∂λ/∂p = tr A' = 1.
        let sum: Complex<f64> = d.iter().sum();
        assert!((sum - 1.0).norm() < 1e-12, "{sum}");
    }

    #[test]
    fn rms_derivative_matches_central_difference() {
        let v = Vehicle::tracv_1977();
        let (g, sp) = super::super::base_design(&v, Suspension::Active).unwrap();
        let s = sensitivities_of(&v, Suspension::Active, &g, &sp).unwrap();
        let r0 = *s.rms_cg_g.as_ref().unwrap();
        let cg = cg_station(&v);
        for p in s.params.iter().take(6) {
            let fam = Family::new(
                v.clone(),
                Suspension::Active,
                std::slice::from_ref(&p.param),
                vec![cg.clone()],
                Some(g),
                Some(sp),
            )
            .unwrap();
            let r_at = |x: f64| {
                let sys = fam.tracv().unwrap().system(&[x]);
                let (cov, _) = covariance(&sys).unwrap();
                rms(&cov, &outputs(&v, &sys, std::slice::from_ref(&cg))[0])
            };
            assert!((r_at(p.nominal) - r0).abs() < 1e-12 * r0);
            let h = 1e-5 * p.nominal.abs();
            let d1 = (r_at(p.nominal + h) - r_at(p.nominal - h)) / (2.0 * h);
            let d2 = (r_at(p.nominal + 2.0 * h) - r_at(p.nominal - 2.0 * h)) / (4.0 * h);
            // Truncation error of d1 ≈ |d2 − d1|/3; rounding ≈ 1e-13·r/h.
            let tol = (d2 - d1).abs() + 1e-12 * r0 / h + 1e-9 * d1.abs();
            let got = p.rms.unwrap();
            assert!(
                (got - d1).abs() <= tol,
                "{}: {got} vs {d1} (tol {tol})",
                p.param
            );
        }
        // The derivatives are not all zero (a test that cannot fail is a defect).
        assert!(s.params.iter().any(|p| p.rms.unwrap().abs() > 0.0));
    }
}
