//! Interval polynomials in companion form, for the certify tests: the
//! family whose coefficients are its parameters, and its exact margin from
//! Kharitonov's four polynomials (each judged by its companion matrix's
//! eigenvalues, a second implementation beside certify's interval Routh test).
#![allow(dead_code)] // not every binary that includes `common` certifies

use ridesweep::family::parametric::{ParametricSystem, Term, VarMap};
use ridesweep::robust::certify::{
    certify, BoxAxis, Certificate, CertifyOptions, CertifyProblem, CpuVertices,
};
use ridesweep::robust::dominant_eigenvalue;
use ridesweep::robust::subbox::CertSystem;

/// The companion matrix of s^n + a_{n-1} s^(n-1) + … + a_0 with the a_i as
/// parameters (last row −a).
pub fn companion(abar: &[f64]) -> ParametricSystem {
    let n = abar.len();
    let mut nominal = vec![0.0; n * n];
    for i in 0..n - 1 {
        nominal[i * n + i + 1] = 1.0;
    }
    for (i, &a) in abar.iter().enumerate() {
        nominal[(n - 1) * n + i] = -a;
    }
    ParametricSystem {
        programs: Default::default(),
        n_states: n,
        n_outputs: 0,
        nominal,
        noise: vec![0.0; n],
        vars: abar.iter().map(|&a| (VarMap::Identity, a)).collect(),
        terms: (0..n)
            .map(|i| Term::linear(((n - 1) * n + i) as u32, i, -1.0))
            .collect(),
    }
}

/// max Re λ of the monic polynomial with ascending coefficients `c`.
pub fn abscissa(c: &[f64]) -> f64 {
    let n = c.len();
    let mut m = nalgebra::DMatrix::zeros(n, n);
    for i in 0..n - 1 {
        m[(i, i + 1)] = 1.0;
    }
    for i in 0..n {
        m[(n - 1, i)] = -c[i];
    }
    dominant_eigenvalue(&m).unwrap().re
}

/// The largest max Re λ of the four Kharitonov polynomials of the interval
/// polynomial with ascending coefficients in [lo_i, hi_i]: < 0 exactly when
/// every polynomial of it is Hurwitz.
pub fn kharitonov_abscissa(lo: &[f64], hi: &[f64]) -> f64 {
    let patterns = [[0, 0, 1, 1], [1, 1, 0, 0], [0, 1, 1, 0], [1, 0, 0, 1]];
    patterns
        .iter()
        .map(|pat| {
            let c: Vec<f64> = (0..lo.len())
                .map(|i| if pat[i % 4] == 1 { hi[i] } else { lo[i] })
                .collect();
            abscissa(&c)
        })
        .fold(f64::NEG_INFINITY, f64::max)
}

/// The exact margin of ā ± k r (ascending coefficients) by bisection on k.
pub fn kharitonov_margin(abar: &[f64], r: &[f64]) -> f64 {
    let stable_at = |k: f64| {
        let lo: Vec<f64> = abar.iter().zip(r).map(|(a, r)| a - k * r).collect();
        let hi: Vec<f64> = abar.iter().zip(r).map(|(a, r)| a + k * r).collect();
        kharitonov_abscissa(&lo, &hi) < 0.0
    };
    assert!(stable_at(0.0));
    let (mut lo, mut hi) = (0.0, 4.0);
    assert!(!stable_at(hi));
    for _ in 0..80 {
        let mid = 0.5 * (lo + hi);
        if stable_at(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// `certify` (CPU) of the box ā ± r of the companion family.
pub fn certify_companion(abar: &[f64], r: &[f64], opts: &CertifyOptions) -> Certificate {
    let sys = CertSystem::new(&companion(abar), 0.0).unwrap();
    let reference = |p: &[f64]| sys.matrix(p);
    let axes = (0..abar.len())
        .map(|i| BoxAxis {
            name: format!("a{i}"),
            param: i,
            nominal: abar[i],
            below: r[i],
            above: r[i],
        })
        .collect();
    let problem = CertifyProblem {
        sys: sys.clone(),
        nominal: abar.to_vec(),
        axes,
        reference: &reference,
    };
    certify(&problem, opts, &mut CpuVertices, &[], &mut |_| {}).unwrap()
}
