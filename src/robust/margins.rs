//! Stability margins along every parameter direction: the report's "gain
//! margin" table, with exact answers from the CPU f64 model.
//!
//! A grid sweep shows where the stability boundary lies to within a grid cell;
//! the reader wants one number per parameter: by what factor may it grow (or
//! shrink) before the vehicle diverges? Along direction `+` the parameter p_k
//! moves from its nominal value x₀ outward as
//!
//! ```text
//!     p_k(s) = x₀ + (s − 1)·u,    u = x₀ (x₀ ≠ 0),  u = 1 (x₀ = 0: absolute steps)
//! ```
//!
//! so s is the scale factor on the nominal (s·x₀), s running from 1 to the range's
//! upper end (`+`) or lower end (`−`), every other parameter at nominal. With
//! α(s) = max_i Re λ_i(A(p(s))) the spectral abscissa (1/τ_D), the margin is the
//! first s with α(s) ≥ 0:
//!
//! 1. march outward on offsets t_j = D·(j/N)², j = 0..N (D the distance from 1 to
//!    the range end, N = [`MarginOptions::steps`]), dense near nominal where the
//!    interesting margins are, until α(s_j) ≥ 0;
//! 2. bisect [s_{j−1}, s_j] on the sign of α until the bracket is no wider than
//!    `tol`; the boundary is the bracket's midpoint (error ≤ tol/2);
//! 3. the crossing eigenvalue is the eigenvalue of largest real part at the
//!    bracket's unstable end: real (a divergence, 0 Hz) or a complex pair (a
//!    flutter-like oscillation at |Im λ|/(2π τ_D) Hz).
//!
//! A trial point whose matrix is not finite (a damper scaled to 0) or whose Schur
//! iteration does not converge ends the march there; the margin then reports how
//! far the search got (`searched_to`). Two crossings within one march step would
//! be missed; the steps are small (≤ 2D/N) and the tests check the result
//! against a 20001-point scan.
use nalgebra::Complex;

use crate::family::Family;
use crate::robust::{dominant_eigenvalue, frequency_hz, is_oscillatory, RobustError};
use crate::vehicle::file::Vehicle;
use crate::vehicle::statespace::{Gains, Springs, Suspension};

/// Which way a parameter is moved from nominal.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum Direction {
    /// Toward the range's upper end (s > 1).
    #[serde(rename = "+")]
    Up,
    /// Toward the range's lower end (s < 1).
    #[serde(rename = "-")]
    Down,
}

impl Direction {
    pub fn sign(self) -> f64 {
        match self {
            Direction::Up => 1.0,
            Direction::Down => -1.0,
        }
    }
    pub fn symbol(self) -> &'static str {
        match self {
            Direction::Up => "+",
            Direction::Down => "-",
        }
    }
}

/// The search: scale factors in [lo, hi] (1 inside), bisection tolerance on s,
/// number of march steps per direction.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct MarginOptions {
    pub lo: f64,
    pub hi: f64,
    pub tol: f64,
    pub steps: usize,
}

impl Default for MarginOptions {
    fn default() -> Self {
        MarginOptions {
            lo: 0.0,
            hi: 4.0,
            tol: 1e-6,
            steps: 1000,
        }
    }
}

impl MarginOptions {
    /// Refuse ranges that do not contain 1, non-finite values, a tolerance that
    /// is not positive or not smaller than the range, and fewer than 2 steps.
    pub fn validate(&self) -> Result<(), RobustError> {
        let bad = |m: String| Err(RobustError::BadInput(m));
        if !(self.lo.is_finite() && self.hi.is_finite()) {
            return bad(format!(
                "--range {},{}: write two finite scale factors, e.g. 0.0,4.0",
                self.lo, self.hi
            ));
        }
        if !(self.lo <= 1.0 && self.hi >= 1.0 && self.hi > self.lo) {
            return bad(format!(
                "--range {},{}: the range of scale factors must contain the nominal 1 (lo ≤ 1 ≤ hi, lo < hi), e.g. 0.0,4.0",
                self.lo, self.hi
            ));
        }
        if !(self.tol.is_finite() && self.tol > 0.0 && self.tol < self.hi - self.lo) {
            return bad(format!(
                "--tol {}: write a positive tolerance on the scale factor smaller than the range, e.g. 1e-6",
                self.tol
            ));
        }
        if !(2..=10_000_000).contains(&self.steps) {
            return bad(format!(
                "{} march steps: use 2 to 10000000 (1000 is the default)",
                self.steps
            ));
        }
        Ok(())
    }
}

/// The stability margin of one parameter in one direction.
#[derive(Clone, Debug)]
pub struct Margin {
    /// Sweep-file name, e.g. `path.h_r`.
    pub param: String,
    pub direction: Direction,
    /// Nominal value x₀ (the parameter's unit; 1 for a path scale).
    pub nominal: f64,
    /// Whether steps are absolute (x₀ = 0: p = s − 1) rather than relative.
    pub absolute: bool,
    /// Scale factor s of the first crossing (midpoint of the final bracket).
    pub boundary_scale: Option<f64>,
    /// Parameter value there, p(s).
    pub boundary_value: Option<f64>,
    /// Final bisection bracket [stable s, unstable s].
    pub bracket: Option<(f64, f64)>,
    /// Eigenvalue of largest real part at the bracket's unstable end (1/τ_D).
    pub crossing: Option<Complex<f64>>,
    /// Its frequency |Im λ|/(2π τ_D) (Hz; 0 for a real crossing).
    pub frequency_hz: Option<f64>,
    /// How far the march got: the range end, or the last judgeable point.
    pub searched_to: f64,
    /// Why the march stopped before the range end, if it did.
    pub stopped: Option<String>,
    /// Spectral-abscissa evaluations used.
    pub evaluations: usize,
}

impl Margin {
    /// |s − 1|: the size of the margin (∞ when no boundary was found).
    pub fn distance(&self) -> f64 {
        self.boundary_scale
            .map(|s| (s - 1.0).abs())
            .unwrap_or(f64::INFINITY)
    }

    /// "real" or "oscillatory" crossing.
    pub fn kind(&self) -> Option<&'static str> {
        self.crossing.map(|z| {
            if is_oscillatory(z) {
                "oscillatory"
            } else {
                "real"
            }
        })
    }
}

/// Parameter value at scale s: x₀ + (s − 1)·u, u = x₀ or 1 for x₀ = 0.
pub fn value_at(nominal: f64, s: f64) -> f64 {
    let u = if nominal != 0.0 { nominal } else { 1.0 };
    nominal + (s - 1.0) * u
}

/// Spectral abscissa along one parameter at scale s, with the dominant eigenvalue;
/// `None` when the point cannot be judged (non-finite A, no Schur convergence).
pub fn abscissa_at(
    family: &Family,
    nominal: &[f64],
    k: usize,
    s: f64,
) -> Option<(f64, Complex<f64>)> {
    let mut p = nominal.to_vec();
    p[k] = value_at(nominal[k], s);
    dominant_eigenvalue(&family.state_matrix(&p)).map(|z| (z.re, z))
}

/// The margin of parameter `k` of `family` in direction `dir` (module doc).
pub fn margin_along(
    family: &Family,
    k: usize,
    dir: Direction,
    opts: &MarginOptions,
) -> Result<Margin, RobustError> {
    margin_along_at(family, &family.nominal(), k, dir, opts)
}

/// [`margin_along`] from the parameter vector `nominal` instead of the family's.
pub fn margin_along_at(
    family: &Family,
    nominal: &[f64],
    k: usize,
    dir: Direction,
    opts: &MarginOptions,
) -> Result<Margin, RobustError> {
    opts.validate()?;
    let tau = family.seconds_per_time_unit();
    let x0 = nominal[k];
    let end = match dir {
        Direction::Up => opts.hi,
        Direction::Down => opts.lo,
    };
    let span = (end - 1.0).abs();
    let mut m = Margin {
        param: family.names[k].clone(),
        direction: dir,
        nominal: x0,
        absolute: x0 == 0.0,
        boundary_scale: None,
        boundary_value: None,
        bracket: None,
        crossing: None,
        frequency_hz: None,
        searched_to: 1.0,
        stopped: None,
        evaluations: 0,
    };
    let evaluations = std::cell::Cell::new(0usize);
    let eval = |s: f64| {
        evaluations.set(evaluations.get() + 1);
        abscissa_at(family, nominal, k, s)
    };
    check_nominal_stable(family, nominal, &eval)?;
    if span == 0.0 {
        m.evaluations = evaluations.get();
        return Ok(m);
    }
    let (stable_s, unstable_s) = march(&eval, dir, span, end, opts.steps, x0, &mut m.stopped);
    m.searched_to = stable_s;
    let Some(hi) = unstable_s else {
        m.evaluations = evaluations.get();
        return Ok(m);
    };
    let (lo, hi) = bisect(&eval, stable_s, hi, opts.tol);
    let crossing = eval(hi).map(|(_, z)| z);
    m.searched_to = hi;
    let s = 0.5 * (lo + hi);
    m.boundary_scale = Some(s);
    m.boundary_value = Some(value_at(x0, s));
    m.bracket = Some((lo, hi));
    m.crossing = crossing;
    m.frequency_hz = crossing.map(|z| {
        if is_oscillatory(z) {
            frequency_hz(z, tau)
        } else {
            0.0
        }
    });
    m.evaluations = evaluations.get();
    Ok(m)
}

/// The abscissa along the parameter at a scale (counted), as in [`abscissa_at`].
type Abscissa<'a> = dyn Fn(f64) -> Option<(f64, Complex<f64>)> + 'a;

/// The nominal (s = 1) must be stable: an unstable one is
/// [`RobustError::NominalUnstable`], an unjudgeable one the analysis path's error.
fn check_nominal_stable(
    family: &Family,
    nominal: &[f64],
    eval: &Abscissa,
) -> Result<(), RobustError> {
    match eval(1.0) {
        Some((a, _)) if a < 0.0 => Ok(()),
        Some((a, _)) => Err(RobustError::NominalUnstable {
            system: family.label(),
            abscissa: a,
            time_unit: family.time_unit_name(),
        }),
        None => {
            // The analysis path's own error (an entry beyond 1e150, no Schur
            // convergence): a numerical failure, as `analyze` reports it.
            let a = family.state_matrix(nominal);
            Err(match crate::numeric::eig::eigenvalues(&a) {
                Err(e) => RobustError::Analysis(e),
                Ok(_) => RobustError::Analysis(crate::numeric::NumericError::NotConverged {
                    iterations: crate::numeric::eig::schur_iteration_cap(a.nrows()),
                }),
            })
        }
    }
}

/// March from s = 1 towards `end` in `n` steps growing quadratically: the last
/// stable scale and the first unstable one, if any; an unjudgeable point stops
/// the march and says why in `stopped`.
fn march(
    eval: &Abscissa,
    dir: Direction,
    span: f64,
    end: f64,
    n: usize,
    x0: f64,
    stopped: &mut Option<String>,
) -> (f64, Option<f64>) {
    let mut stable_s = 1.0;
    let mut unstable_s = None;
    for j in 1..=n {
        let t = span * (j as f64 / n as f64).powi(2);
        let s = if j == n { end } else { 1.0 + dir.sign() * t };
        match eval(s) {
            None => {
                *stopped = Some(format!(
                    "the model cannot be evaluated at scale {s} (value {}): non-finite matrix or no eigenvalue convergence",
                    value_at(x0, s)
                ));
                break;
            }
            Some((a, _)) if a >= 0.0 => {
                unstable_s = Some(s);
                break;
            }
            Some(_) => stable_s = s,
        }
    }
    (stable_s, unstable_s)
}

/// Bisection on the sign of α down to `tol`: lo stays stable, hi unstable (or
/// unjudgeable points, which are treated as the end of the stable set).
fn bisect(eval: &Abscissa, mut lo: f64, mut hi: f64, tol: f64) -> (f64, f64) {
    while (hi - lo).abs() > tol {
        let mid = 0.5 * (lo + hi);
        if mid == lo || mid == hi {
            break;
        }
        match eval(mid) {
            Some((a, _)) if a < 0.0 => lo = mid,
            _ => hi = mid,
        }
    }
    (lo, hi)
}

/// Margins of every applicable parameter of a suspension, both directions,
/// ranked by |s − 1| (smallest first; none found last).
pub fn all_margins(
    vehicle: &Vehicle,
    suspension: Suspension,
    opts: &MarginOptions,
) -> Result<Vec<Margin>, RobustError> {
    opts.validate()?;
    let (gains, springs) = crate::robust::base_design(vehicle, suspension)?;
    all_margins_of(vehicle, suspension, &gains, &springs, opts)
}

/// As [`all_margins`] for a given base design.
pub fn all_margins_of(
    vehicle: &Vehicle,
    suspension: Suspension,
    gains: &Gains,
    springs: &Springs,
    opts: &MarginOptions,
) -> Result<Vec<Margin>, RobustError> {
    opts.validate()?;
    let names = crate::robust::applicable_parameters(vehicle, suspension, gains, springs)?;
    let family = Family::new(
        vehicle.clone(),
        suspension,
        &names,
        vec![crate::robust::cg_station(vehicle)],
        Some(*gains),
        Some(*springs),
    )?;
    margins_of_family(&family, opts)
}

/// Margins of every parameter of `family`, both directions, ranked by
/// |s − 1| (smallest first; none found last).
pub fn margins_of_family(
    family: &Family,
    opts: &MarginOptions,
) -> Result<Vec<Margin>, RobustError> {
    opts.validate()?;
    let names = &family.names;
    let mut out = Vec::with_capacity(2 * names.len());
    for k in 0..names.len() {
        for dir in [Direction::Up, Direction::Down] {
            out.push(margin_along(family, k, dir, opts)?);
        }
    }
    out.sort_by(|a, b| a.distance().total_cmp(&b.distance()));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn family(names: &[&str]) -> Family {
        let v = Vehicle::tracv_1977();
        let names: Vec<String> = names.iter().map(|s| s.to_string()).collect();
        Family::new(
            v.clone(),
            Suspension::Active,
            &names,
            vec![crate::robust::cg_station(&v)],
            None,
            None,
        )
        .unwrap()
    }

    #[test]
    fn options_are_validated() {
        let ok = MarginOptions::default();
        assert!(ok.validate().is_ok());
        for bad in [
            MarginOptions { lo: 1.5, ..ok },
            MarginOptions { hi: 0.5, ..ok },
            MarginOptions { lo: f64::NAN, ..ok },
            MarginOptions { tol: 0.0, ..ok },
            MarginOptions { tol: 10.0, ..ok },
            MarginOptions { steps: 1, ..ok },
        ] {
            assert!(matches!(bad.validate(), Err(RobustError::BadInput(_))));
        }
    }

    #[test]
    fn bracket_holds_the_boundary_and_is_within_tol() {
        let f = family(&["path.h_r"]);
        let opts = MarginOptions {
            tol: 1e-9,
            ..Default::default()
        };
        let m = margin_along(&f, 0, Direction::Up, &opts).unwrap();
        let (lo, hi) = m.bracket.expect("a boundary above nominal");
        assert!(hi - lo <= 1e-9 && lo < hi, "{lo} {hi}");
        let nominal = f.nominal();
        assert!(abscissa_at(&f, &nominal, 0, lo).unwrap().0 < 0.0);
        assert!(abscissa_at(&f, &nominal, 0, hi).unwrap().0 >= 0.0);
        // The crossing eigenvalue sits on the imaginary axis to within the
        // slope of α times the bracket.
        assert!(m.crossing.unwrap().re.abs() < 1e-6, "{:?}", m.crossing);
    }

    #[test]
    fn zero_nominal_steps_are_absolute() {
        assert_eq!(value_at(0.0, 1.25), 0.25);
        assert_eq!(value_at(0.0, 0.5), -0.5);
        assert_eq!(value_at(-2.0, 1.5), -3.0);
    }
}
