//! Binomial confidence intervals for Monte Carlo estimates of P(unstable), and
//! the sample count a requested interval width needs.
//!
//! A Monte Carlo sweep counts k unstable points of n. The Wilson interval
//! ([`wilson_interval`]) is the usual summary, but it is an
//! approximation whose coverage dips below the nominal level at small p, which is
//! exactly the case of a robust design. The Clopper–Pearson interval inverts the
//! binomial tails exactly, so its coverage is never below the nominal level: with
//! confidence 1 − a,
//!
//! ```text
//!     lower = B⁻¹(a/2; k, n − k + 1)        (0 when k = 0)
//!     upper = B⁻¹(1 − a/2; k + 1, n − k)    (1 when k = n)
//! ```
//!
//! where B⁻¹(y; a, b) is the inverse of the regularized incomplete beta function
//! I_x(a, b) = B(x; a, b)/B(a, b), the binomial tail identity being
//! P(X ≥ k | n, p) = I_p(k, n − k + 1). I_x is evaluated by its continued fraction
//! (modified Lentz), from the side where it converges fast:
//!
//! ```text
//!     I_x(a, b) = x^a (1 − x)^b / (a B(a, b)) · 1/(1 + d₁/(1 + d₂/(1 + …)))   for x < (a + 1)/(a + b + 2)
//!     d_{2m+1} = −(a + m)(a + b + m) x / ((a + 2m)(a + 2m + 1)),   d_{2m} = m (b − m) x / ((a + 2m − 1)(a + 2m))
//!     I_x(a, b) = 1 − I_{1−x}(b, a)                                         otherwise
//! ```
//!
//! and inverted by bisection on [0, 1] (I_x is increasing in x), to the last bit.
//! [`samples_for_width`] solves the Wilson width for n.
/// A request the interval formulas cannot answer (the message says what to pass).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct ProbabilityError(pub String);

/// ln Γ(x) for x > 0 (Lanczos, g = 7, 9 terms; relative error ≈ 1e-15).
pub fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection: Γ(x)Γ(1 − x) = π / sin(πx).
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).abs().ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + G + 0.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Continued fraction of the incomplete beta (modified Lentz), x < (a+1)/(a+b+2).
fn beta_cf(a: f64, b: f64, x: f64) -> f64 {
    const TINY: f64 = 1e-300;
    const EPS: f64 = 1e-16;
    // Convergence takes O(√max(a, b)) terms; allow plenty.
    let max_iter = 1000 + 10 * (a.max(b).sqrt() as usize);
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..=max_iter {
        let m = m as f64;
        let m2 = 2.0 * m;
        let aa = m * (b - m) * x / ((qam + m2) * (a + m2));
        d = 1.0 + aa * d;
        if d.abs() < TINY {
            d = TINY;
        }
        c = 1.0 + aa / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        h *= d * c;
        let aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
        d = 1.0 + aa * d;
        if d.abs() < TINY {
            d = TINY;
        }
        c = 1.0 + aa / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        let del = d * c;
        h *= del;
        if (del - 1.0).abs() < EPS {
            break;
        }
    }
    h
}

/// The regularized incomplete beta function I_x(a, b), a, b > 0, x ∈ [0, 1]
/// (NaN outside the domain).
pub fn incomplete_beta(x: f64, a: f64, b: f64) -> f64 {
    let positive = |v: f64| v > 0.0 && v.is_finite();
    if !(positive(a) && positive(b) && (0.0..=1.0).contains(&x)) {
        return f64::NAN;
    }
    if x == 0.0 {
        return 0.0;
    }
    if x == 1.0 {
        return 1.0;
    }
    let ln_front = ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (-x).ln_1p();
    let front = ln_front.exp();
    if x < (a + 1.0) / (a + b + 2.0) {
        (front * beta_cf(a, b, x) / a).clamp(0.0, 1.0)
    } else {
        (1.0 - front * beta_cf(b, a, 1.0 - x) / b).clamp(0.0, 1.0)
    }
}

/// The x ∈ [0, 1] with I_x(a, b) = y, by bisection to adjacent doubles.
pub fn inverse_incomplete_beta(y: f64, a: f64, b: f64) -> f64 {
    if !(a > 0.0 && b > 0.0 && (0.0..=1.0).contains(&y)) {
        return f64::NAN;
    }
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    for _ in 0..1100 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if incomplete_beta(mid, a, b) < y {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Check k ≤ n, n ≥ 1 and 0 < confidence < 1.
fn check(k: u64, n: u64, confidence: f64) -> Result<(), ProbabilityError> {
    if n == 0 {
        return Err(ProbabilityError(
            "no samples (n = 0): an interval needs at least one".into(),
        ));
    }
    if k > n {
        return Err(ProbabilityError(format!(
            "{k} successes out of {n} samples: k must not exceed n"
        )));
    }
    if !(confidence > 0.0 && confidence < 1.0) {
        return Err(ProbabilityError(format!(
            "confidence {confidence}: write a level between 0 and 1, e.g. 0.95"
        )));
    }
    Ok(())
}

/// Exact (Clopper–Pearson) interval for a binomial proportion: k of n at
/// `confidence` (e.g. 0.95); module doc for the formula.
pub fn clopper_pearson(k: u64, n: u64, confidence: f64) -> Result<(f64, f64), ProbabilityError> {
    check(k, n, confidence)?;
    let alpha = 1.0 - confidence;
    let (kf, nf) = (k as f64, n as f64);
    let lower = if k == 0 {
        0.0
    } else {
        inverse_incomplete_beta(alpha / 2.0, kf, nf - kf + 1.0)
    };
    let upper = if k == n {
        1.0
    } else {
        inverse_incomplete_beta(1.0 - alpha / 2.0, kf + 1.0, nf - kf)
    };
    Ok((lower, upper))
}

/// Full width of the Wilson score interval at proportion p, n samples, quantile z
/// (before clipping to [0, 1]):
///
/// ```text
///     W(n) = 2 z √(p(1 − p) n + z²/4) / (n + z²)
/// ```
pub fn wilson_width(p: f64, n: f64, z: f64) -> f64 {
    2.0 * z * (p * (1.0 - p) * n + z * z / 4.0).sqrt() / (n + z * z)
}

/// The smallest n whose Wilson interval at proportion `p_guess` and normal
/// quantile `z` (1.959964 for 95 %) is no wider than `width`.
///
/// W(n) decreases in n (W'(n) ∝ −p(1 − p)n/2 + z²(2p(1 − p) − 1)/4 < 0), and
/// W(n) = w is the quadratic
///
/// ```text
///     w² n² + (2 w² z² − 4 z² p(1 − p)) n + (w² − 1) z⁴ = 0
/// ```
///
/// whose positive root is rounded up (then nudged by one either way against
/// rounding). Use p_guess = 0.5 for the worst case.
pub fn samples_for_width(p_guess: f64, width: f64, z: f64) -> Result<u64, ProbabilityError> {
    if !(0.0..=1.0).contains(&p_guess) {
        return Err(ProbabilityError(format!(
            "p_guess {p_guess}: write a proportion in [0, 1] (0.5 is the worst case)"
        )));
    }
    if !(width > 0.0 && width < 1.0) {
        return Err(ProbabilityError(format!(
            "width {width}: write a full interval width between 0 and 1, e.g. 0.01"
        )));
    }
    if !(z.is_finite() && z > 0.0) {
        return Err(ProbabilityError(format!(
            "z {z}: write a positive normal quantile, e.g. 1.959964 for 95 %"
        )));
    }
    let pq = p_guess * (1.0 - p_guess);
    let (w2, z2) = (width * width, z * z);
    let (qa, qb, qc) = (w2, 2.0 * w2 * z2 - 4.0 * z2 * pq, (w2 - 1.0) * z2 * z2);
    let root = (-qb + (qb * qb - 4.0 * qa * qc).sqrt()) / (2.0 * qa);
    if !(root.is_finite() && root < 1.8e19) {
        return Err(ProbabilityError(format!(
            "width {width} needs more than 1.8e19 samples"
        )));
    }
    let mut n = root.ceil().max(1.0) as u64;
    while n > 1 && wilson_width(p_guess, (n - 1) as f64, z) <= width {
        n -= 1;
    }
    while wilson_width(p_guess, n as f64, z) > width {
        n += 1;
    }
    Ok(n)
}

/// Wilson score interval for a binomial proportion k/n at normal quantile z.
pub fn wilson_interval(k: u64, n: u64, z: f64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let n = n as f64;
    let p = k as f64 / n;
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    // The bounds at k = 0 and k = n are exactly 0 and 1 (rounding aside).
    let lo = if k == 0 {
        0.0
    } else {
        (centre - half).max(0.0)
    };
    let hi = if p == 1.0 {
        1.0
    } else {
        (centre + half).min(1.0)
    };
    (lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_a_tabulated_case() {
        // 10 of 100 at z = 1.96: centre 0.11480, half-width 0.05957 (worked by hand).
        let (lo, hi) = wilson_interval(10, 100, 1.959964);
        assert!(
            (lo - 0.0552).abs() < 5e-4 && (hi - 0.1744).abs() < 5e-4,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson_interval(0, 1000, 1.959964);
        assert_eq!(lo, 0.0);
        assert!(hi > 0.0 && hi < 0.005);
        let (lo, hi) = wilson_interval(1000, 1000, 1.959964);
        assert_eq!(hi, 1.0);
        assert!(lo < 1.0 && lo > 0.995);
    }

    #[test]
    fn ln_gamma_of_known_values() {
        // Γ(n) = (n − 1)!, Γ(1/2) = √π.
        let mut fact = 1.0f64;
        for n in 1..25 {
            assert!(
                (ln_gamma(n as f64) - fact.ln()).abs() < 1e-13 * fact.ln().max(1.0),
                "{n}"
            );
            fact *= n as f64;
        }
        let want = std::f64::consts::PI.sqrt().ln();
        assert!((ln_gamma(0.5) - want).abs() < 1e-14);
        assert!((ln_gamma(0.25) - 1.288_022_524_698_077_5).abs() < 1e-13);
    }

    #[test]
    fn incomplete_beta_closed_forms() {
        for &x in &[0.0, 1e-9, 0.1, 0.37, 0.5, 0.9, 1.0 - 1e-9, 1.0] {
            // I_x(1, 1) = x; I_x(a, 1) = x^a; I_x(1, b) = 1 − (1 − x)^b.
            assert!((incomplete_beta(x, 1.0, 1.0) - x).abs() < 1e-14, "{x}");
            assert!(
                (incomplete_beta(x, 3.5, 1.0) - x.powf(3.5)).abs() < 1e-14,
                "{x}"
            );
            let want = 1.0 - (1.0 - x).powf(7.0);
            assert!((incomplete_beta(x, 1.0, 7.0) - want).abs() < 1e-14, "{x}");
        }
        // Symmetry: I_½(a, a) = ½, and I_x(a, b) = 1 − I_{1−x}(b, a).
        // The front factor carries ln Γ(80) ≈ 253 at relative 1e-15: ~1e-12 absolute.
        let e = (incomplete_beta(0.5, 40.0, 40.0) - 0.5).abs();
        assert!(e < 2e-12, "{e:e}");
        let (x, a, b) = (0.3, 2.5, 9.0);
        assert!((incomplete_beta(x, a, b) + incomplete_beta(1.0 - x, b, a) - 1.0).abs() < 1e-14);
        assert!(incomplete_beta(-0.1, 1.0, 1.0).is_nan());
        assert!(incomplete_beta(0.5, 0.0, 1.0).is_nan());
        // Inverse round trip, large parameters included.
        for &(y, a, b) in &[(0.025, 5.0, 6.0), (0.975, 1.0, 1e6), (0.5, 300.0, 7e5)] {
            let x = inverse_incomplete_beta(y, a, b);
            assert!(
                (incomplete_beta(x, a, b) - y).abs() < 1e-12,
                "{y} {a} {b}: {x}"
            );
        }
    }

    /// P(X ≤ k) for X ~ Binomial(n, p), summed directly in log space.
    fn binomial_cdf(k: u64, n: u64, p: f64) -> f64 {
        (0..=k)
            .map(|j| {
                let (j, nf) = (j as f64, n as f64);
                (ln_gamma(nf + 1.0) - ln_gamma(j + 1.0) - ln_gamma(nf - j + 1.0)
                    + j * p.ln()
                    + (nf - j) * (1.0 - p).ln())
                .exp()
            })
            .sum()
    }

    #[test]
    fn clopper_pearson_known_values() {
        // k = 0, n = 10: upper = 1 − 0.025^(1/10).
        let (lo, hi) = clopper_pearson(0, 10, 0.95).unwrap();
        assert_eq!(lo, 0.0);
        assert!((hi - (1.0 - 0.025f64.powf(0.1))).abs() < 1e-12, "{hi}");
        // k = 5, n = 10: [0.187086, 0.812914] (tables).
        let (lo, hi) = clopper_pearson(5, 10, 0.95).unwrap();
        assert!(
            (lo - 0.187_086).abs() < 1e-6 && (hi - 0.812_914).abs() < 1e-6,
            "{lo} {hi}"
        );
        // k = n: lower = 0.025^(1/n), upper 1.
        let (lo, hi) = clopper_pearson(10, 10, 0.95).unwrap();
        assert!((lo - 0.025f64.powf(0.1)).abs() < 1e-12 && hi == 1.0);
        // Defining property at the bounds: P(X ≥ k | lower) = P(X ≤ k | upper) = a/2.
        let (k, n) = (7, 50);
        let (lo, hi) = clopper_pearson(k, n, 0.9).unwrap();
        assert!((1.0 - binomial_cdf(k - 1, n, lo) - 0.05).abs() < 1e-10);
        assert!((binomial_cdf(k, n, hi) - 0.05).abs() < 1e-10);
        // A Monte Carlo size: 0 of 10⁶ gives upper 1 − 0.025^(1e-6) ≈ 3.689e-6.
        let (_, hi) = clopper_pearson(0, 1_000_000, 0.95).unwrap();
        let want = -(0.025f64.ln() * 1e-6).exp_m1();
        assert!((hi - want).abs() < 1e-9 * want, "{hi} vs {want}");
        // Rule of three: the one-sided 97.5 % bound is close to 3.689/n.
        assert!((hi * 1e6 - 3.689).abs() < 1e-3);
    }

    #[test]
    fn clopper_pearson_refuses_bad_input() {
        assert!(clopper_pearson(3, 2, 0.95).is_err());
        assert!(clopper_pearson(0, 0, 0.95).is_err());
        assert!(clopper_pearson(1, 2, 1.0).is_err());
        assert!(clopper_pearson(1, 2, f64::NAN).is_err());
    }

    #[test]
    fn samples_for_width_is_the_smallest_sufficient_n() {
        let z = 1.959964;
        // Worst case p = ½, ±1 %: the Wald count z²/(4·0.01²) = 9604, Wilson slightly less.
        let n = samples_for_width(0.5, 0.02, z).unwrap();
        assert!((9590..=9604).contains(&n), "{n}");
        for &(p, w) in &[(0.5, 0.02), (0.01, 0.002), (0.0, 1e-4), (0.3, 0.1)] {
            let n = samples_for_width(p, w, z).unwrap();
            assert!(wilson_width(p, n as f64, z) <= w, "{p} {w} {n}");
            assert!(
                n == 1 || wilson_width(p, (n - 1) as f64, z) > w,
                "{p} {w} {n}"
            );
        }
        // Agrees with run.rs's interval where p·n is whole and nothing is clipped.
        let n = samples_for_width(0.5, 0.02, z).unwrap();
        let k = n / 2;
        let (lo, hi) = wilson_interval(k, 2 * k, z);
        assert!((hi - lo - wilson_width(0.5, (2 * k) as f64, z)).abs() < 1e-12);
        assert!(samples_for_width(0.5, 0.0, z).is_err());
        assert!(samples_for_width(1.5, 0.1, z).is_err());
        assert!(samples_for_width(0.5, 0.1, -1.0).is_err());
    }
}
