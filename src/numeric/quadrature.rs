//! Adaptive numerical integration for PSD integrals.
//!
//! Mean squares in this crate are integrals of one-sided power spectral
//! densities: smooth rational functions of frequency whose resonance peaks
//! can be sharp (damping ratios down to about 0.05, so a peak of height
//! ~1/(4ζ²) and width ~2ζ). A fixed grid either wastes points or misses the
//! peak, so this module provides a globally adaptive Gauss–Kronrod rule
//! (the 7-point Gauss / 15-point Kronrod pair of QUADPACK's `QAG`): the
//! interval with the largest error estimate is bisected until the summed
//! estimate meets the requested relative tolerance.
//!
//! Three entry points cover the ranges that occur:
//! - [`integrate`]: a finite interval `[a, b]`;
//! - [`integrate_log`]: a finite interval spanning decades (`a > 0`),
//!   integrated in `u = ln x`, where a PSD looks much more uniform;
//! - [`integrate_to_infinity`]: `[a, ∞)` through `x = a + t/(1 − t)`.
//!
//! Failures (tolerance not met within the subdivision budget, a non-finite
//! integrand value, bad arguments) are [`QuadratureError`] values, never
//! panics and never a silent NaN.

use thiserror::Error;

/// Largest number of bisections before [`integrate`] gives up.
pub const MAX_SUBDIVISIONS: usize = 2000;

/// Why an integral could not be computed to the requested accuracy.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum QuadratureError {
    /// The integrand returned NaN or ±∞. `x` is the abscissa in the
    /// caller's variable (before any substitution).
    #[error("integrand is not finite at x = {x:e} (value {value})")]
    NonFinite {
        /// Where the integrand was evaluated.
        x: f64,
        /// What it returned.
        value: f64,
    },
    /// The subdivision budget ran out before the error estimate met the
    /// tolerance.
    #[error(
        "tolerance not met after {subdivisions} subdivisions: estimate {estimate:e}, \
         error estimate {error:e}, requested relative {rel_tol:e}; worst interval \
         [{worst_lo:e}, {worst_hi:e}]"
    )]
    ToleranceNotMet {
        /// Best estimate of the integral reached.
        estimate: f64,
        /// Its absolute error estimate.
        error: f64,
        /// The relative tolerance that was requested.
        rel_tol: f64,
        /// Number of bisections performed.
        subdivisions: usize,
        /// Lower end of the interval with the largest error (caller's variable).
        worst_lo: f64,
        /// Upper end of that interval.
        worst_hi: f64,
    },
    /// Bad bounds or tolerance.
    #[error("invalid quadrature input: {0}")]
    InvalidInput(String),
}

/// Kronrod abscissae on [−1, 1] (non-negative half, descending), QUADPACK `qk15`.
#[allow(clippy::excessive_precision)] // QUADPACK's published digits, verbatim
const XGK: [f64; 8] = [
    0.991_455_371_120_812_639_206_854_697_526_329,
    0.949_107_912_342_758_524_526_189_684_047_851,
    0.864_864_423_359_769_072_789_712_788_640_926,
    0.741_531_185_599_394_439_863_864_773_280_788,
    0.586_087_235_467_691_130_294_144_845_693_013,
    0.405_845_151_377_397_166_906_606_412_076_961,
    0.207_784_955_007_898_467_600_689_403_773_245,
    0.0,
];

/// Kronrod weights matching [`XGK`].
#[allow(clippy::excessive_precision)] // QUADPACK's published digits, verbatim
const WGK: [f64; 8] = [
    0.022_935_322_010_529_224_963_732_008_058_970,
    0.063_092_092_629_978_553_290_700_663_189_204,
    0.104_790_010_322_250_183_839_876_322_541_518,
    0.140_653_259_715_525_918_745_189_590_510_238,
    0.169_004_726_639_267_902_826_583_426_598_550,
    0.190_350_578_064_785_409_913_256_402_421_014,
    0.204_432_940_075_298_892_414_161_999_234_649,
    0.209_482_141_084_727_828_012_999_174_891_714,
];

/// Gauss weights for the 7-point rule, at `XGK[1], XGK[3], XGK[5], XGK[7]`.
#[allow(clippy::excessive_precision)] // QUADPACK's published digits, verbatim
const WG: [f64; 4] = [
    0.129_484_966_168_869_693_270_611_432_679_082,
    0.279_705_391_489_276_667_901_467_771_423_780,
    0.381_830_050_505_118_944_950_369_775_488_975,
    0.417_959_183_673_469_387_755_102_040_816_327,
];

/// One interval of the adaptive partition with its K15 estimate.
#[derive(Debug, Clone, Copy)]
struct Segment {
    lo: f64,
    hi: f64,
    value: f64,
    error: f64,
    /// ∫|f| over the segment (K15), the scale for the round-off floor.
    abs: f64,
}

/// The K15 estimate on `[lo, hi]` with QUADPACK's error estimate
/// `err = ρ·min(1, (200·|K15 − G7|/ρ)^1.5)`, ρ = K15 of |f − mean|,
/// floored at `50·ε·∫|f|`.
///
/// `g` is the integrand in the integration variable; `to_x` maps that
/// variable back to the caller's `x` for error messages.
fn kronrod15<G, M>(g: &G, to_x: &M, lo: f64, hi: f64) -> Result<Segment, QuadratureError>
where
    G: Fn(f64) -> f64,
    M: Fn(f64) -> f64,
{
    let centre = 0.5 * (lo + hi);
    let half = 0.5 * (hi - lo);
    let eval = |t: f64| -> Result<f64, QuadratureError> {
        let v = g(t);
        if v.is_finite() {
            Ok(v)
        } else {
            Err(QuadratureError::NonFinite {
                x: to_x(t),
                value: v,
            })
        }
    };

    let fc = eval(centre)?;
    let mut fv1 = [0.0_f64; 7];
    let mut fv2 = [0.0_f64; 7];
    let mut res_k = WGK[7] * fc;
    let mut res_g = WG[3] * fc;
    let mut res_abs = WGK[7] * fc.abs();
    for j in 0..7 {
        let dx = half * XGK[j];
        let f1 = eval(centre - dx)?;
        let f2 = eval(centre + dx)?;
        fv1[j] = f1;
        fv2[j] = f2;
        res_k += WGK[j] * (f1 + f2);
        res_abs += WGK[j] * (f1.abs() + f2.abs());
        if j % 2 == 1 {
            res_g += WG[j / 2] * (f1 + f2);
        }
    }
    let mean = 0.5 * res_k;
    let mut res_asc = WGK[7] * (fc - mean).abs();
    for j in 0..7 {
        res_asc += WGK[j] * ((fv1[j] - mean).abs() + (fv2[j] - mean).abs());
    }
    let value = res_k * half;
    let abs = res_abs * half.abs();
    let asc = res_asc * half.abs();
    let mut error = ((res_k - res_g) * half).abs();
    if asc != 0.0 && error != 0.0 {
        error = asc * (200.0 * error / asc).powf(1.5).min(1.0);
    }
    if abs > f64::MIN_POSITIVE / (50.0 * f64::EPSILON) {
        error = error.max(50.0 * f64::EPSILON * abs);
    }
    Ok(Segment {
        lo,
        hi,
        value,
        error,
        abs,
    })
}

/// Globally adaptive G7/K15 on `[lo, hi]` in the integration variable.
fn adaptive<G, M>(g: G, to_x: M, lo: f64, hi: f64, rel_tol: f64) -> Result<f64, QuadratureError>
where
    G: Fn(f64) -> f64,
    M: Fn(f64) -> f64,
{
    let mut segments = vec![kronrod15(&g, &to_x, lo, hi)?];
    let mut subdivisions = 0usize;
    loop {
        let total: f64 = segments.iter().map(|s| s.value).sum();
        let error: f64 = segments.iter().map(|s| s.error).sum();
        let abs: f64 = segments.iter().map(|s| s.abs).sum();
        // Converged when the error meets the relative tolerance, or when it is
        // at the round-off level of ∫|f| (e.g. an integral that is exactly 0).
        if error <= rel_tol * total.abs() || error <= 100.0 * f64::EPSILON * abs {
            if !total.is_finite() {
                return Err(QuadratureError::NonFinite {
                    x: to_x(0.5 * (lo + hi)),
                    value: total,
                });
            }
            return Ok(total);
        }
        // Bisect the interval with the largest error estimate.
        let (worst, _) =
            segments
                .iter()
                .enumerate()
                .fold((0usize, f64::NEG_INFINITY), |(bi, be), (i, s)| {
                    if s.error > be {
                        (i, s.error)
                    } else {
                        (bi, be)
                    }
                });
        let seg = segments[worst];
        let mid = 0.5 * (seg.lo + seg.hi);
        // Below ~1000 ulp the K15 nodes stop being distinct (and, in the
        // infinite-range substitution, would round onto t = 1).
        let scale = seg.lo.abs().max(seg.hi.abs());
        let unresolvable =
            !(mid > seg.lo && mid < seg.hi) || seg.hi - seg.lo <= 1000.0 * f64::EPSILON * scale;
        if subdivisions >= MAX_SUBDIVISIONS || unresolvable {
            return Err(QuadratureError::ToleranceNotMet {
                estimate: total,
                error,
                rel_tol,
                subdivisions,
                worst_lo: to_x(seg.lo),
                worst_hi: to_x(seg.hi),
            });
        }
        let left = kronrod15(&g, &to_x, seg.lo, mid)?;
        let right = kronrod15(&g, &to_x, mid, seg.hi)?;
        segments[worst] = left;
        segments.push(right);
        subdivisions += 1;
    }
}

/// Checks the tolerance: finite and no finer than 50·ε (unattainable in f64).
fn check_tol(rel_tol: f64) -> Result<(), QuadratureError> {
    if rel_tol.is_finite() && rel_tol >= 50.0 * f64::EPSILON {
        Ok(())
    } else {
        Err(QuadratureError::InvalidInput(format!(
            "relative tolerance must be finite and at least {:e}, got {rel_tol}",
            50.0 * f64::EPSILON
        )))
    }
}

/// ∫_a^b f(x) dx by globally adaptive Gauss–Kronrod (G7/K15) with bisection.
///
/// Converges when Σ err_i ≤ `rel_tol`·|Σ I_i| (or the error is at the
/// round-off level 100·ε·∫|f|, which covers integrals that vanish), within
/// [`MAX_SUBDIVISIONS`] bisections. The result carries the units of f × x
/// (e.g. a PSD in m²/s⁴/Hz over Hz gives a mean square in m²/s⁴).
///
/// `a` and `b` must be finite; `a == b` gives 0 and `a > b` gives −∫_b^a.
/// The integrand is only evaluated strictly inside `(a, b)`.
///
/// # Errors
/// [`QuadratureError::NonFinite`] with the abscissa if `f` returns NaN/±∞;
/// [`QuadratureError::ToleranceNotMet`] if the budget runs out;
/// [`QuadratureError::InvalidInput`] for non-finite bounds or a tolerance
/// below 50·ε.
pub fn integrate(
    f: impl Fn(f64) -> f64,
    a: f64,
    b: f64,
    rel_tol: f64,
) -> Result<f64, QuadratureError> {
    check_tol(rel_tol)?;
    if !(a.is_finite() && b.is_finite()) {
        return Err(QuadratureError::InvalidInput(format!(
            "bounds must be finite, got [{a}, {b}]"
        )));
    }
    if a == b {
        return Ok(0.0);
    }
    if a > b {
        return integrate(f, b, a, rel_tol).map(|v| -v);
    }
    adaptive(f, |x| x, a, b, rel_tol)
}

/// ∫_a^b f(x) dx on the substitution x = e^u: ∫_{ln a}^{ln b} f(e^u)·e^u du.
///
/// For ranges spanning decades (PSDs from 0.01 Hz to 100 Hz): a peak of
/// relative width 2ζ is as wide in u at any frequency, so the adaptive rule
/// spends its points evenly. Requires `0 < a` and finite bounds; `a == b`
/// gives 0 and `a > b` gives −∫_b^a. Units as [`integrate`].
///
/// # Errors
/// As [`integrate`], plus [`QuadratureError::InvalidInput`] if `a ≤ 0` or
/// `b ≤ 0`. Non-finite values are reported at x (not u).
pub fn integrate_log(
    f: impl Fn(f64) -> f64,
    a: f64,
    b: f64,
    rel_tol: f64,
) -> Result<f64, QuadratureError> {
    check_tol(rel_tol)?;
    if !(a.is_finite() && b.is_finite() && a > 0.0 && b > 0.0) {
        return Err(QuadratureError::InvalidInput(format!(
            "logarithmic integration needs finite positive bounds, got [{a}, {b}]"
        )));
    }
    if a == b {
        return Ok(0.0);
    }
    if a > b {
        return integrate_log(f, b, a, rel_tol).map(|v| -v);
    }
    let g = |u: f64| {
        let x = u.exp();
        f(x) * x
    };
    adaptive(g, f64::exp, a.ln(), b.ln(), rel_tol)
}

/// ∫_a^∞ f(x) dx on the substitution x = a + t/(1 − t), dx = dt/(1 − t)²:
/// ∫_0^1 f(a + t/(1−t)) / (1−t)² dt.
///
/// The integrand must decay fast enough for the integral to exist (faster
/// than 1/x); a PSD of a proper transfer function does. The endpoint t = 1
/// is never evaluated. Units as [`integrate`].
///
/// # Errors
/// As [`integrate`]; [`QuadratureError::InvalidInput`] if `a` is not finite.
/// A divergent integral shows up as [`QuadratureError::ToleranceNotMet`].
pub fn integrate_to_infinity(
    f: impl Fn(f64) -> f64,
    a: f64,
    rel_tol: f64,
) -> Result<f64, QuadratureError> {
    check_tol(rel_tol)?;
    if !a.is_finite() {
        return Err(QuadratureError::InvalidInput(format!(
            "lower bound must be finite, got {a}"
        )));
    }
    let to_x = move |t: f64| a + t / (1.0 - t);
    let g = |t: f64| {
        let one_minus = 1.0 - t;
        f(to_x(t)) / (one_minus * one_minus)
    };
    adaptive(g, to_x, 0.0, 1.0, rel_tol)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs()
    }

    #[test]
    fn polynomials_are_exact() {
        // ∫_0^2 x^k dx = 2^(k+1)/(k+1); K15 is exact to degree 22.
        for k in 0..=20 {
            let got = integrate(|x| x.powi(k), 0.0, 2.0, 1e-12).unwrap();
            let want = 2f64.powi(k + 1) / f64::from(k + 1);
            assert!(rel(got, want) < 1e-13, "k={k}: {got} vs {want}");
        }
        // 3x² − 2x + 5 on [1, 4]: [x³ − x² + 5x] = (64−16+20) − (1−1+5) = 63.
        let got = integrate(|x| 3.0 * x * x - 2.0 * x + 5.0, 1.0, 4.0, 1e-12).unwrap();
        assert!(rel(got, 63.0) < 1e-14, "{got}");
    }

    #[test]
    fn reversed_and_empty_intervals() {
        let fwd = integrate(|x| x * x, 0.0, 3.0, 1e-12).unwrap();
        let back = integrate(|x| x * x, 3.0, 0.0, 1e-12).unwrap();
        assert!(rel(fwd, 9.0) < 1e-14);
        assert!(rel(back, -9.0) < 1e-14);
        assert_eq!(integrate(|x| x, 2.0, 2.0, 1e-9).unwrap(), 0.0);
    }

    #[test]
    fn vanishing_integral_converges() {
        // ∫_{-1}^{1} x³ dx = 0: only the round-off criterion can be met.
        let got = integrate(|x| x.powi(3), -1.0, 1.0, 1e-10).unwrap();
        assert!(got.abs() < 1e-14, "{got}");
    }

    #[test]
    fn lorentzian_peak_to_infinity() {
        // ∫_0^∞ dx / ((1 − x²)² + (2ζx)²) = π/(4ζ) (mean square of a unit
        // oscillator driven by white noise).
        for zeta in [0.05, 0.2, 0.7] {
            let f = |x: f64| 1.0 / ((1.0 - x * x).powi(2) + (2.0 * zeta * x).powi(2));
            let got = integrate_to_infinity(f, 0.0, 1e-10).unwrap();
            let want = PI / (4.0 * zeta);
            assert!(rel(got, want) < 1e-9, "ζ={zeta}: {got} vs {want}");
        }
    }

    #[test]
    fn lorentzian_peak_log_substitution() {
        // The same peak on [1e-3, 1e3] in log coordinates; the tails beyond
        // contribute ≈ 1e-3 (below) and ≈ 1e-9/3 (above), so compare with
        // π/(4ζ) − ∫_0^1e-3 − ∫_1e3^∞, each tail from its leading term.
        let zeta = 0.05;
        let f = |x: f64| 1.0 / ((1.0 - x * x).powi(2) + (2.0 * zeta * x).powi(2));
        let got = integrate_log(f, 1e-3, 1e3, 1e-11).unwrap();
        let below = 1e-3; // f ≈ 1 for x ≪ 1
        let above = 1.0 / (3.0 * 1e9); // f ≈ x⁻⁴
        let want = PI / (4.0 * zeta) - below - above;
        assert!(rel(got, want) < 1e-8, "{got} vs {want}");
    }

    #[test]
    fn arctangent_integrals() {
        // ∫_0^∞ 1/(1+x²) dx = π/2 ; ∫_1^∞ = π/4 ; ∫_0^1 = π/4.
        let f = |x: f64| 1.0 / (1.0 + x * x);
        assert!(rel(integrate_to_infinity(f, 0.0, 1e-12).unwrap(), PI / 2.0) < 1e-12);
        assert!(rel(integrate_to_infinity(f, 1.0, 1e-12).unwrap(), PI / 4.0) < 1e-12);
        assert!(rel(integrate(f, 0.0, 1.0, 1e-12).unwrap(), PI / 4.0) < 1e-13);
        assert!(rel(integrate_log(f, 1.0, 1e6, 1e-12).unwrap(), PI / 4.0 - 1e-6) < 1e-11);
    }

    #[test]
    fn nan_integrand_is_reported_with_location() {
        let err = integrate(|x| if x > 0.5 { f64::NAN } else { x }, 0.0, 1.0, 1e-9).unwrap_err();
        match err {
            QuadratureError::NonFinite { x, value } => {
                assert!(x > 0.5 && x < 1.0, "x = {x}");
                assert!(value.is_nan());
            }
            other => panic!("expected NonFinite, got {other:?}"),
        }
        // Through the substitutions the abscissa is given in x.
        let err = integrate_log(
            |x| if x > 10.0 { f64::INFINITY } else { 1.0 },
            1.0,
            100.0,
            1e-9,
        )
        .unwrap_err();
        assert!(matches!(err, QuadratureError::NonFinite { x, .. } if x > 10.0 && x < 100.0));
        let err =
            integrate_to_infinity(|x| if x > 5.0 { f64::NAN } else { 0.0 }, 0.0, 1e-9).unwrap_err();
        assert!(matches!(err, QuadratureError::NonFinite { x, .. } if x > 5.0));
    }

    #[test]
    fn unattainable_tolerance_and_bad_input_are_errors() {
        // ∫_0^∞ 1/(1+x) dx diverges (logarithmically): the error estimate
        // never shrinks, so the budget runs out.
        let err = integrate_to_infinity(|x| 1.0 / (1.0 + x), 0.0, 1e-10).unwrap_err();
        assert!(
            matches!(err, QuadratureError::ToleranceNotMet { .. }),
            "{err:?}"
        );
        assert!(matches!(
            integrate(|x| x, 0.0, f64::INFINITY, 1e-9),
            Err(QuadratureError::InvalidInput(_))
        ));
        assert!(matches!(
            integrate_log(|x| x, 0.0, 1.0, 1e-9),
            Err(QuadratureError::InvalidInput(_))
        ));
        assert!(matches!(
            integrate(|x| x, 0.0, 1.0, 0.0),
            Err(QuadratureError::InvalidInput(_))
        ));
        assert!(matches!(
            integrate(|x| x, 0.0, 1.0, f64::NAN),
            Err(QuadratureError::InvalidInput(_))
        ));
    }

    #[test]
    fn integrable_endpoint_singularity() {
        // ∫_0^1 x^(-1/2) dx = 2: bisection towards 0 resolves it.
        let got = integrate(|x| 1.0 / x.sqrt(), 0.0, 1.0, 1e-8).unwrap();
        assert!(rel(got, 2.0) < 1e-8, "{got}");
    }
}
