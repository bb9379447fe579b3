//! Sensitivity of every eigenvalue, of the spectral abscissa and of the rms of
//! the headline output (TRACV: the c.g. acceleration; a model file: its first
//! acceleration output, else its first output) to every parameter at the
//! nominal design.
//!
//! Margins say how far a parameter may move; sensitivities say which parameters
//! matter at all, ranked, from one linearisation instead of a sweep per
//! parameter.
//!
//! **∂A/∂p.** Each parameter gets a one-parameter [`Family`]; its exact
//! polynomial expansion S(z) = S̄ + δ L + … (S = [A; C] and the noise column d,
//! δ = z − z̄, z = p or 1/p, [`Family::polynomial`], verified against direct
//! assembly) gives the linear term L, and the chain rule gives ∂S/∂p = L·dz/dp
//! with dz/dp = 1 or −1/p² (dampers, `ks/ms` in ms). Every TRACV entry is
//! affine in z for a single parameter, so L is the exact derivative, not a
//! difference quotient. Where there is no such expansion (a model entry such
//! as `sqrt(ks*ms)` or `4^road_class`), a central difference of
//! [`Family::assemble`] with step 1e-6·|p| is used instead, and the result says
//! so.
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
//! **rms** of the headline output y = cᵀx (r = s·√(cᵀΣc); TRACV: s = 1/C_L0
//! for g, a model's outputs are in their own unit, s = 1): Σ solves
//! A Σ + Σ Aᵀ + d dᵀ = 0, so differentiating,
//!
//! ```text
//!     A Σ' + Σ' Aᵀ + (A' Σ + Σ A'ᵀ + d' dᵀ + d d'ᵀ) = 0,
//!     ∂r/∂p = s · (2 c'ᵀ Σ c + cᵀ Σ' c) / (2 √(cᵀ Σ c))
//! ```
//!
//! (c' = ∂c/∂p, d' = ∂d/∂p: TRACV's acceleration row is row 1 of A at the
//! c.g., and its d depends on no parameter; a model's E may, e.g. through the
//! road's speed). The same Kronecker-form solver as the rms
//! ([`solve_lyapunov`]) gives Σ'. A model with other than one noise input has
//! eigenvalue sensitivities but no rms.
//!
//! **Normalised (logarithmic) sensitivities**: p·∂λ/∂p (the change of λ per unit
//! relative change of p, 1/time unit) and, for the rms, p·∂r/∂p (the output's
//! unit) and (p/r)·∂r/∂p = ∂ln r/∂ln p (dimensionless).
use std::path::{Path, PathBuf};

use nalgebra::{Complex, DMatrix, DVector};

use crate::family::parametric::VarMap;
use crate::family::Family;
use crate::lti::model::Model;
use crate::numeric::eig::{eigenvalues, eigenvector};
use crate::numeric::lyapunov::solve_lyapunov;
use crate::numeric::NumericError;
use crate::robust::bars::{bar_chart, Bar};
use crate::robust::{cg_station, parameter_unit, RobustError};
use crate::vehicle::file::Vehicle;
use crate::vehicle::statespace::{Gains, Springs, Suspension};

/// Where ∂A/∂p came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum DerivativeSource {
    /// The linear term of the exact one-parameter expansion (chain rule for 1/p).
    #[serde(rename = "parametric linear term")]
    Parametric,
    /// A central difference of direct assembly, step 1e-6·|p| (where there is
    /// no polynomial expansion).
    #[serde(rename = "central difference")]
    CentralDifference,
}

/// ∂S/∂p for one parameter: the state matrix, the headline output row and the
/// noise column.
#[derive(Clone, Debug)]
pub struct MatrixDerivative {
    pub da: DMatrix<f64>,
    /// ∂c/∂p for the headline output row (TRACV: the c.g. acceleration,
    /// nondimensional).
    pub dc: DVector<f64>,
    /// ∂d/∂p for the noise column.
    pub dd: DVector<f64>,
    pub source: DerivativeSource,
}

/// One parameter's sensitivities.
#[derive(Clone, Debug)]
pub struct ParamSensitivity {
    /// Sweep-file name, e.g. `derivatives.CL_h`, `ks` or `K[1,3]`.
    pub param: String,
    /// Its unit ("" where a model file declares none).
    pub unit: String,
    /// Nominal value (the parameter's unit).
    pub nominal: f64,
    /// ∂λ_i/∂p for each nominal eigenvalue, in [`Sensitivities::eigenvalues`] order
    /// (1/time unit per unit of p).
    pub eigen: Vec<Complex<f64>>,
    /// ∂α/∂p, α the spectral abscissa (1/time unit per unit of p).
    pub abscissa: f64,
    /// ∂r/∂p, r the headline rms (its unit per unit of p); None if no rms.
    pub rms: Option<f64>,
    pub source: DerivativeSource,
}

impl ParamSensitivity {
    /// p·∂α/∂p (1/time unit).
    pub fn abscissa_normalised(&self) -> f64 {
        self.nominal * self.abscissa
    }
    /// p·∂λ_i/∂p (1/time unit).
    pub fn eigen_normalised(&self, i: usize) -> Complex<f64> {
        self.eigen[i] * self.nominal
    }
    /// p·∂r/∂p (the output's unit).
    pub fn rms_normalised(&self) -> Option<f64> {
        self.rms.map(|d| self.nominal * d)
    }
}

/// Sensitivities of a system's eigenvalues and rms at its nominal design.
#[derive(Clone, Debug)]
pub struct Sensitivities {
    /// What was linearised, for titles: "active suspension of tracv-1977",
    /// "model `quarter-car`".
    pub system: String,
    /// TRACV's suspension (None for a model file).
    pub suspension: Option<Suspension>,
    /// Nominal eigenvalues (1/time unit), [`eigenvalues`] order.
    pub eigenvalues: Vec<Complex<f64>>,
    /// Condition number κ(λ_i) = ‖w‖‖v‖/|wᴴv| of each.
    pub condition: Vec<f64>,
    /// Index of the dominant eigenvalue (largest Re, Im ≥ 0 of a pair).
    pub dominant: usize,
    /// The output whose rms is differentiated, and its unit.
    pub rms_output: String,
    pub rms_unit: String,
    /// Its rms, or why there is none.
    pub rms: Result<f64, String>,
    /// One per applicable parameter, ranked by |p·∂α/∂p| (largest first).
    pub params: Vec<ParamSensitivity>,
    /// The eigenvalues' time unit (TRACV: tau_D) and its length in s, to turn
    /// eigenvalues into Hz.
    pub time_unit: String,
    pub seconds_per_time_unit: f64,
}

/// Right eigenvectors v, left eigenvectors w and wᴴv of every eigenvalue of A.
struct EigenBasis {
    v: Vec<DVector<Complex<f64>>>,
    w: Vec<DVector<Complex<f64>>>,
    wv: Vec<Complex<f64>>,
}

impl EigenBasis {
    fn new(a: &DMatrix<f64>, ev: &[Complex<f64>]) -> Result<EigenBasis, NumericError> {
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
) -> Result<Vec<Complex<f64>>, NumericError> {
    let b = EigenBasis::new(a, ev)?;
    Ok((0..ev.len()).map(|i| b.derivative(i, da)).collect())
}

/// Σ' solving A Σ' + Σ' Aᵀ + (A' Σ + Σ A'ᵀ + d' dᵀ + d d'ᵀ) = 0, the
/// derivative of the stationary covariance.
pub fn covariance_derivative(
    a: &DMatrix<f64>,
    sigma: &DMatrix<f64>,
    da: &DMatrix<f64>,
    d: &DVector<f64>,
    dd: &DVector<f64>,
) -> Result<DMatrix<f64>, RobustError> {
    let ddt = dd * d.transpose();
    let w = da * sigma + sigma * da.transpose() + &ddt + ddt.transpose();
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

/// ∂A/∂p, ∂c/∂p of output row `row` and ∂d/∂p of a one-parameter family at
/// its nominal (module doc).
pub fn matrix_derivative(family: &Family, row: usize) -> Result<MatrixDerivative, RobustError> {
    let p0 = family.nominal();
    if p0.len() != 1 {
        return Err(RobustError::BadInput(format!(
            "matrix_derivative needs a one-parameter family, got {}",
            p0.len()
        )));
    }
    let n = family.n_states();
    let (s0, d0) = family.assemble(&p0);
    let (ds, source) = match family.polynomial() {
        Ok(sys) => {
            // S's entries, then the noise column's.
            let mut l = vec![0.0; s0.len() + d0.len()];
            for t in sys.terms.iter().filter(|t| t.vars == 1) {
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
            let stacked = |x: f64| {
                let (mut s, d) = family.assemble(&[x]);
                s.extend(d);
                s
            };
            let (plus, minus) = (stacked(p0[0] + h), stacked(p0[0] - h));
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
    let at = n * (n + row);
    let dc = DVector::from_row_slice(&ds[at..at + n]);
    let dd = DVector::from_row_slice(&ds[s0.len()..]);
    Ok(MatrixDerivative { da, dc, dd, source })
}

/// Sensitivities of `suspension` at the vehicle's base design (module doc).
pub fn sensitivities(
    vehicle: &Vehicle,
    suspension: Suspension,
) -> Result<Sensitivities, RobustError> {
    let (gains, springs) = crate::robust::base_design(vehicle, suspension)?;
    sensitivities_of(vehicle, suspension, &gains, &springs)
}

/// As [`sensitivities`] for a given base design.
pub fn sensitivities_of(
    vehicle: &Vehicle,
    suspension: Suspension,
    gains: &Gains,
    springs: &Springs,
) -> Result<Sensitivities, RobustError> {
    let names = crate::robust::applicable_parameters(vehicle, suspension, gains, springs)?;
    let station = cg_station(vehicle);
    let family = |names: &[String]| {
        Family::new(
            vehicle.clone(),
            suspension,
            names,
            vec![station.clone()],
            Some(*gains),
            Some(*springs),
        )
    };
    let units: Vec<String> = names.iter().map(|n| parameter_unit(n).into()).collect();
    let mut s = linearise(
        &family(&[])?,
        &names,
        &units,
        |name| Ok(family(std::slice::from_ref(name))?),
        0,
        "g",
    )?;
    s.system = format!("{suspension} suspension of {}", vehicle.name);
    s.suspension = Some(suspension);
    Ok(s)
}

/// Sensitivities of a model file's closed loop at its nominal parameters, to
/// every parameter and every gain entry `K[i,j]` that changes the closed
/// loop or its noise input (an `[lqr]` gain is held at its nominal design,
/// as in a sweep). The rms is that of `output` (default: the first
/// acceleration output, else the first output).
pub fn model_sensitivities(
    model: &Model,
    output: Option<&str>,
) -> Result<Sensitivities, RobustError> {
    let one = |name: &String| Family::from_model(model.clone(), std::slice::from_ref(name));
    let base = Family::from_model(model.clone(), &[])?;
    // What changes the closed loop or its noise input (S or d).
    let names = crate::family::model_parameter_names(model, |f, x0, x1| {
        f.assemble(&[x0]) != f.assemble(&[x1])
    })?;
    let rows = base.output_names();
    let row = match output {
        None => 0,
        Some(o) => rows.iter().position(|x| x == o).ok_or_else(|| {
            RobustError::BadInput(format!(
                "--output {o}: `{o}` is not an output of {} (the outputs are {})",
                model.source,
                model.outputs.join(", ")
            ))
        })?,
    };
    let rms_unit = model
        .outputs
        .iter()
        .position(|x| *x == rows[row])
        .map(|i| model.output_units[i].clone())
        .unwrap_or_default();
    let mut s = linearise(
        &base,
        &names,
        &vec![String::new(); names.len()],
        |name| Ok(one(name)?),
        row,
        &rms_unit,
    )?;
    s.system = format!("model `{}`", model.name);
    if model.noises.len() != 1 {
        s.rms = Err(format!(
            "the model has {} noise inputs; the rms sensitivity takes exactly one",
            model.noises.len()
        ));
        for p in &mut s.params {
            p.rms = None;
        }
    }
    Ok(s)
}

/// The linearisation of `base` in each of `names` (module doc): `one(name)`
/// is the one-parameter family of that name, `units` the parameters' units,
/// `row` the output row whose rms is differentiated and `rms_unit` its unit.
fn linearise(
    base: &Family,
    names: &[String],
    units: &[String],
    one: impl Fn(&String) -> Result<Family, RobustError>,
    row: usize,
    rms_unit: &str,
) -> Result<Sensitivities, RobustError> {
    let (s0, d0) = base.assemble(&[]);
    let n = base.n_states();
    let a = DMatrix::from_row_slice(n, n, &s0[..n * n]);
    let d = DVector::from_row_slice(&d0);
    let at = n * (n + row);
    let c = DVector::from_row_slice(&s0[at..at + n]);
    let scale = base.output_scales()[row];
    let rms_output = base.output_names()[row].clone();
    let time_unit = base.time_unit_name();
    let ev = eigenvalues(&a)?;
    let dominant = (0..ev.len())
        .max_by(|&i, &j| {
            ev[i]
                .re
                .total_cmp(&ev[j].re)
                .then(ev[i].im.total_cmp(&ev[j].im))
        })
        .unwrap_or(0);
    let basis = EigenBasis::new(&a, &ev)?;
    let stable = ev.iter().all(|z| z.re < 0.0);
    let sigma = if !stable {
        Err(format!(
            "the nominal system is unstable (max Re λ = {:.6} 1/{time_unit}): no rms",
            ev[dominant].re
        ))
    } else if d.iter().all(|x| *x == 0.0) {
        Err("the system has no noise input: no rms".to_string())
    } else {
        Ok(solve_lyapunov(&a, &(&d * d.transpose()))?.0)
    };
    let rms = sigma
        .as_ref()
        .map(|s| scale * (c.transpose() * s * &c)[(0, 0)].max(0.0).sqrt())
        .map_err(Clone::clone);
    let mut params = Vec::with_capacity(names.len());
    for (name, unit) in names.iter().zip(units) {
        let fam = one(name)?;
        let m = matrix_derivative(&fam, row)?;
        let eigen: Vec<Complex<f64>> = (0..ev.len()).map(|i| basis.derivative(i, &m.da)).collect();
        let rms = match &sigma {
            Ok(s) => {
                let ds = covariance_derivative(&a, s, &m.da, &d, &m.dd)?;
                Some(rms_derivative(s, &ds, &c, &m.dc, scale))
            }
            Err(_) => None,
        };
        params.push(ParamSensitivity {
            param: name.clone(),
            unit: unit.clone(),
            nominal: fam.nominal()[0],
            abscissa: eigen[dominant].re,
            eigen,
            rms,
            source: m.source,
        });
    }
    params.sort_by(|a, b| {
        b.abscissa_normalised()
            .abs()
            .total_cmp(&a.abscissa_normalised().abs())
    });
    Ok(Sensitivities {
        system: base.label(),
        suspension: None,
        condition: (0..ev.len()).map(|i| basis.condition(i)).collect(),
        eigenvalues: ev,
        dominant,
        rms_output,
        rms_unit: rms_unit.to_string(),
        rms,
        params,
        seconds_per_time_unit: base.seconds_per_time_unit(),
        time_unit,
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
        &format!("{}: sensitivity of the spectral abscissa", s.system),
        &format!("p·∂(max Re λ)/∂p (1/{})", s.time_unit),
        &format!("p_dabscissa_dp_per_{}", s.time_unit.to_lowercase()),
        &bars,
    )?;
    written.push(path.clone());
    written.push(crate::figures::csv_path(&path));
    if let Ok(r) = s.rms {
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
                "{}: sensitivity of rms {} ({:.3e} {})",
                s.system, s.rms_output, r, s.rms_unit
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
    use crate::vehicle::statespace::outputs;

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
        let (g, sp) = crate::robust::base_design(&v, Suspension::Active).unwrap();
        let s = sensitivities_of(&v, Suspension::Active, &g, &sp).unwrap();
        let r0 = *s.rms.as_ref().unwrap();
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
                let (cov, _) = sys.covariance().unwrap();
                outputs(&v, &sys, std::slice::from_ref(&cg))[0].rms(&cov)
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
