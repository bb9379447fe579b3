//! `certify`'s second sub-box test (`robust::kharitonov`: the hull of the
//! characteristic polynomial's coefficients and Kharitonov's theorem) against
//! exact answers: Berkowitz's interval coefficients against an exact integer
//! expansion by principal minors, the test's verdicts against sampled points
//! and corners on random sub-boxes, a Hopf crossing in six coefficients that
//! the Lyapunov test alone brackets only to [0.44, 1.17] in 60 s, and where the
//! test must not apply.
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use ridesweep::family::parametric::{ParametricSystem, Term, VarMap};
use ridesweep::numeric::interval::Interval;
use ridesweep::robust::certify::CertifyOptions;
use ridesweep::robust::dominant_eigenvalue;
use ridesweep::robust::kharitonov::{applies, characteristic_polynomial, coefficients_proven};
use ridesweep::robust::subbox::{CertSystem, SubBox};

mod common;
use common::companion::{certify_companion, companion, kharitonov_abscissa, kharitonov_margin};

/// det of an integer matrix by the Leibniz sum over permutations (exact).
fn leibniz(m: &[i128], n: usize) -> i128 {
    fn go(m: &[i128], n: usize, row: usize, used: &mut Vec<bool>, sign: i128) -> i128 {
        if row == n {
            return sign;
        }
        let mut total = 0;
        for col in 0..n {
            if used[col] || m[row * n + col] == 0 {
                continue;
            }
            // The sign flips with the number of used columns after `col`.
            let after = used[col + 1..].iter().filter(|&&u| u).count();
            let s = if after.is_multiple_of(2) { sign } else { -sign };
            used[col] = true;
            total += m[row * n + col] * go(m, n, row + 1, used, s);
            used[col] = false;
        }
        total
    }
    go(m, n, 0, &mut vec![false; n], 1)
}

/// Coefficients of det(sI − A) (descending) from sums of principal minors:
/// the coefficient of s^(n−k) is (−1)^k times the sum of k × k principal minors.
fn minors_polynomial(a: &[i128], n: usize) -> Vec<i128> {
    let mut c = vec![0i128; n + 1];
    for mask in 0u32..1 << n {
        let idx: Vec<usize> = (0..n).filter(|&i| mask >> i & 1 == 1).collect();
        let k = idx.len();
        let sub: Vec<i128> = idx
            .iter()
            .flat_map(|&i| idx.iter().map(move |&j| a[i * n + j]))
            .collect();
        let minor = if k == 0 { 1 } else { leibniz(&sub, k) };
        c[k] += if k.is_multiple_of(2) { minor } else { -minor };
    }
    c
}

#[test]
fn berkowitz_intervals_hold_the_exact_integer_coefficients() {
    let mut rng = ChaCha8Rng::seed_from_u64(0xBE4C);
    for case in 0..200 {
        let n = 1 + case % 7;
        let a: Vec<i128> = (0..n * n).map(|_| rng.random_range(-40..=40)).collect();
        let exact = minors_polynomial(&a, n);
        let m: Vec<Interval> = a.iter().map(|&x| Interval::point(x as f64)).collect();
        let p = characteristic_polynomial(&m, n);
        for (j, (c, &e)) in p.iter().zip(&exact).enumerate() {
            let e = e as f64; // |e| < 2^53 here: exact
            assert!(
                c.lo <= e && e <= c.hi,
                "case {case} (n = {n}): coefficient {j} = {e} outside [{}, {}]",
                c.lo,
                c.hi
            );
            assert!(c.hi - c.lo <= 1e-9 * (1.0 + e.abs()), "case {case}: {c:?}");
        }
    }
}

/// A random stable system whose every variable sits in one row or one column
/// (so the characteristic polynomial is multi-affine), with pair terms.
fn one_line_system(rng: &mut ChaCha8Rng, n: usize, vars: usize) -> ParametricSystem {
    let mut nominal: Vec<f64> = (0..n * n).map(|_| rng.random_range(-1.0..1.0)).collect();
    for i in 0..n {
        nominal[i * n + i] -= 1.2 * n as f64;
    }
    let lines: Vec<(bool, usize)> = (0..vars)
        .map(|_| (rng.random_bool(0.5), rng.random_range(0..n)))
        .collect();
    let entry = |(row, line): (bool, usize), j: usize| -> u32 {
        (if row { line * n + j } else { j * n + line }) as u32
    };
    let mut terms = Vec::new();
    for (k, &l) in lines.iter().enumerate() {
        for j in 0..n {
            if rng.random_bool(0.6) {
                terms.push(Term::linear(entry(l, j), k, rng.random_range(-2.0..2.0)));
            }
            // A product with another variable that shares this line.
            for (m, &other) in lines.iter().enumerate().take(k) {
                if other == l && rng.random_bool(0.3) {
                    terms.push(Term::pair(entry(l, j), k, m, rng.random_range(-1.0..1.0)));
                }
            }
        }
    }
    ParametricSystem {
        programs: Default::default(),
        n_states: n,
        n_outputs: 0,
        nominal,
        noise: vec![0.0; n],
        vars: (0..vars)
            .map(|k| {
                if k % 3 == 2 {
                    (VarMap::Reciprocal, 1.0)
                } else {
                    (VarMap::Identity, 0.0)
                }
            })
            .collect(),
        terms,
    }
}

fn random_point(rng: &mut ChaCha8Rng, bx: &SubBox) -> Vec<f64> {
    bx.lo
        .iter()
        .zip(&bx.hi)
        .map(|(&a, &b)| if a < b { rng.random_range(a..=b) } else { a })
        .collect()
}

#[test]
fn whenever_the_coefficient_test_proves_a_sub_box_its_points_and_corners_are_stable() {
    let mut rng = ChaCha8Rng::seed_from_u64(0xC0EF);
    let (mut proven, mut refused, mut refused_unstable) = (0, 0, 0);
    for case in 0..60 {
        let n = 2 + case % 5;
        let vars = 2 + case % 4;
        let psys = one_line_system(&mut rng, n, vars);
        let sys = CertSystem::new(&psys, 0.0).unwrap();
        assert!(applies(&sys), "case {case}: built to qualify");
        for _ in 0..6 {
            let size = 10f64.powf(rng.random_range(-1.0..0.8));
            let (mut lo, mut hi) = (Vec::new(), Vec::new());
            for (k, v) in psys.vars.iter().enumerate() {
                let c = if v.0 == VarMap::Reciprocal { 1.0 } else { 0.0 };
                let w = size * rng.random_range(0.2..1.0);
                let (a, b) = (c - w, c + w);
                let (a, b) = if v.0 == VarMap::Reciprocal {
                    (a.max(0.2), b.max(0.3))
                } else {
                    (a, b)
                };
                lo.push(a);
                hi.push(if k == 0 && rng.random_bool(0.2) { a } else { b });
            }
            let bx = SubBox { lo, hi };
            if !coefficients_proven(&sys, &bx) {
                refused += 1;
                let unstable = (0..300).any(|_| {
                    let p = random_point(&mut rng, &bx);
                    dominant_eigenvalue(&sys.matrix(&p)).unwrap().re >= 0.0
                });
                refused_unstable += usize::from(unstable);
                continue;
            }
            proven += 1;
            let free = bx.free_axes();
            let mut v = bx.lo.clone();
            let mut points: Vec<Vec<f64>> = (0..1u64 << free.len())
                .map(|idx| {
                    bx.vertex(&free, idx, &mut v);
                    v.clone()
                })
                .collect();
            points.extend((0..300).map(|_| random_point(&mut rng, &bx)));
            for p in &points {
                let z = dominant_eigenvalue(&sys.matrix(p)).unwrap();
                assert!(
                    z.re < 0.0,
                    "case {case}: proven box {bx:?} has {z} at {p:?}"
                );
            }
        }
    }
    // Both verdicts must be exercised, and boxes with unstable points be
    // among them (a test that proves everything fails here), or the check
    // proves little.
    assert!(
        proven >= 60 && refused >= 60 && refused_unstable >= 20,
        "{proven} proven, {refused} refused ({refused_unstable} with an unstable sample)"
    );
    eprintln!("coefficient test: {proven} sub-boxes proven (every sampled point stable), {refused} refused ({refused_unstable} with an unstable sample)");
}

#[test]
fn a_box_touching_the_boundary_is_never_proven() {
    // A = [[-1, δ1 δ2], [1, -1]]: det(sI − A) = s² + 2s + 1 − δ1 δ2, on the
    // boundary where δ1 δ2 = 1 (a real pole at 0).
    let psys = ParametricSystem {
        programs: Default::default(),
        n_states: 2,
        n_outputs: 0,
        nominal: vec![-1.0, 0.0, 1.0, -1.0],
        noise: vec![0.0; 2],
        vars: vec![(VarMap::Identity, 0.0); 2],
        terms: vec![Term::pair(1, 1, 0, 1.0)],
    };
    let sys = CertSystem::new(&psys, 0.0).unwrap();
    assert!(applies(&sys));
    let bx = |h: f64| SubBox {
        lo: vec![-h, -h],
        hi: vec![h, h],
    };
    assert!(coefficients_proven(&sys, &bx(0.99)));
    assert!(!coefficients_proven(&sys, &bx(1.0)));
    assert!(!coefficients_proven(&sys, &bx(1.0 + 1e-15)));
}

#[test]
fn a_variable_in_two_rows_and_two_columns_does_not_qualify() {
    // δ at (0,1) and (1,0): det picks both in one product, δ² appears.
    let psys = ParametricSystem {
        programs: Default::default(),
        n_states: 2,
        n_outputs: 0,
        nominal: vec![-1.0, 0.0, 0.0, -1.0],
        noise: vec![0.0; 2],
        vars: vec![(VarMap::Identity, 0.0)],
        terms: vec![Term::linear(1, 0, 1.0), Term::linear(2, 0, -1.0)],
    };
    assert!(!applies(&CertSystem::new(&psys, 0.0).unwrap()));
}

#[test]
fn a_hopf_crossing_in_six_coefficients_gets_its_exact_margin_at_once() {
    // (s² + s + 1)³ = s⁶ + 3s⁵ + 6s⁴ + 7s³ + 6s² + 3s + 1, every coefficient
    // ± 5 %: the boundary is a complex pair crossing (Kharitonov).
    let abar = [1.0, 3.0, 6.0, 7.0, 6.0, 3.0];
    let r: Vec<f64> = abar.iter().map(|a| 0.05 * a).collect();
    let exact = kharitonov_margin(&abar, &r);
    let opts = CertifyOptions {
        width: 1e-4,
        max_boxes: 2000,
        ..CertifyOptions::default()
    };
    let c = certify_companion(&abar, &r, &opts);
    let upper = c.upper.expect("a counterexample: the margin is below 2");
    assert!(c.stopped.is_none(), "{:?}", c.stopped);
    assert!(
        c.lower <= exact && exact <= upper,
        "[{}, {upper}] does not hold the exact margin {exact}",
        c.lower
    );
    assert!(upper - c.lower <= 1e-4 * upper * (1.0 + 1e-9));
    assert!(c.boxes.proven_by_coefficients >= 1);
    assert_eq!(c.stable_for_all, Some(true));
    eprintln!(
        "sextic ± 5 %: exact {exact:.6}, certified [{:.6}, {upper:.6}], {} sub-boxes ({} by the coefficient test)",
        c.lower, c.tested, c.boxes.proven_by_coefficients
    );
}

#[test]
fn on_interval_polynomials_the_test_is_kharitonovs_verdict() {
    // Random stable sextics and smaller, as companion matrices with each
    // coefficient a parameter; random sub-boxes of coefficients. The test must
    // prove exactly the boxes whose four Kharitonov polynomials are stable
    // (up to a rounding band around the boundary).
    let mut rng = ChaCha8Rng::seed_from_u64(0x4B48);
    let (mut proven, mut refused) = (0, 0);
    for case in 0..400 {
        let n = 2 + case % 6;
        // Roots: real in [-3, -0.2] or pairs with damping 0.05..0.9.
        let mut poly = vec![1.0]; // ascending
        let mut deg = 0;
        while deg < n {
            let factor: Vec<f64> = if n - deg >= 2 && rng.random_bool(0.7) {
                let w: f64 = rng.random_range(0.3..3.0);
                let z: f64 = rng.random_range(0.05..0.9);
                vec![w * w, 2.0 * z * w, 1.0]
            } else {
                vec![rng.random_range(0.2..3.0), 1.0]
            };
            let mut next = vec![0.0; poly.len() + factor.len() - 1];
            for (i, a) in poly.iter().enumerate() {
                for (j, b) in factor.iter().enumerate() {
                    next[i + j] += a * b;
                }
            }
            deg += factor.len() - 1;
            poly = next;
        }
        let abar = &poly[..n];
        let psys = companion(abar);
        let sys = CertSystem::new(&psys, 0.0).unwrap();
        assert!(applies(&sys));
        let rel = 10f64.powf(rng.random_range(-2.0..0.0));
        let lo: Vec<f64> = abar
            .iter()
            .map(|a| a * (1.0 - rel * rng.random_range(0.0..1.0)))
            .collect();
        let hi: Vec<f64> = abar
            .iter()
            .map(|a| a * (1.0 + rel * rng.random_range(0.0..1.0)))
            .collect();
        let got = coefficients_proven(
            &sys,
            &SubBox {
                lo: lo.clone(),
                hi: hi.clone(),
            },
        );
        let worst = kharitonov_abscissa(&lo, &hi);
        if got {
            proven += 1;
            assert!(
                worst < 0.0,
                "case {case}: proven, but a Kharitonov polynomial has Re λ = {worst}"
            );
        } else {
            refused += 1;
            assert!(worst > -1e-6, "case {case}: every Kharitonov polynomial stable (max Re λ = {worst}) but not proven");
        }
    }
    assert!(
        proven >= 80 && refused >= 80,
        "{proven} proven, {refused} refused"
    );
    eprintln!("interval polynomials: {proven} proven, {refused} refused, each as Kharitonov says");
}
