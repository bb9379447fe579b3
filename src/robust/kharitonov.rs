//! The second sub-box test of `certify`, sharp where the common quadratic
//! Lyapunov function of [`crate::robust::subbox`] is weak: at a Hopf crossing
//! of an interval polynomial. It bounds the characteristic polynomial's
//! coefficients over the sub-box and applies Kharitonov's theorem. CPU only:
//! it runs on the sub-boxes the Lyapunov test (GPU or CPU) did not prove.
//!
//! **Where it applies** ([`applies`]). det(sI − A(δ)) is a sum over
//! permutations of products taking one entry from each row and each column.
//! If every entry of A that depends on δ_k lies in one row, or every one in
//! one column, each product holds at most one of them, and that entry is
//! affine in δ_k (A is multi-affine): every coefficient of the
//! characteristic polynomial is then multi-affine in δ, so over a sub-box it
//! takes its least and greatest values at vertices. This is decided from the
//! exact form's terms (which entries hold δ_k), never from values. Where it
//! does not hold for some δ_k, `certify` uses the Lyapunov test alone.
//!
//! **The test** ([`coefficients_proven`]). At every vertex v the exact A(v)
//! lies in the interval matrix Ã ± R of [`CertSystem::a_with_bounds`] (the
//! rounding account of the Lyapunov test: z = 1/p, the coefficients'
//! conversion and balancing, every product and sum). Berkowitz's
//! division-free algorithm in outward-rounded interval arithmetic
//! (`numeric::interval`) gives intervals holding the coefficients of
//! det(sI − A(v)) (a similarity-invariant, so the balanced coordinates do not
//! matter); their hull over the vertices holds every coefficient vector of
//! the sub-box. The polynomial is monic, so every A(δ) of the sub-box has its
//! characteristic polynomial in the interval polynomial with those
//! coefficient intervals, and by Kharitonov's theorem (Barmish, *New Tools
//! for Robustness of Linear Systems*, 1994, ch. 5) that family is Hurwitz
//! when its four Kharitonov polynomials are. Each of those is proven Hurwitz
//! by the Routh array in interval arithmetic: every first-column entry's
//! interval lies above 0.
//!
//! The test is exact for interval polynomials (a companion matrix whose
//! coefficients fill a box: the hull is the box itself, so a sub-box is
//! proven whenever it is stable), and conservative where the coefficients
//! are correlated, less so as the sub-box shrinks.
use crate::numeric::interval::Interval;
use crate::robust::subbox::{CertSystem, SubBox};

/// Most free axes of a sub-box for this test (2^14 vertices, each an O(n⁴)
/// interval Berkowitz): beyond it the cost outgrows what a split buys.
pub const MAX_AXES: usize = 14;

/// Whether the characteristic polynomial of `sys` is multi-affine in its
/// variables (module doc): every variable's entries in one row or one column.
pub fn applies(sys: &CertSystem) -> bool {
    let n = sys.n;
    (0..sys.vars.len()).all(|k| {
        let entries: Vec<usize> = sys
            .terms
            .iter()
            .filter(|t| t.vars >> k & 1 == 1)
            .map(|t| t.entry as usize)
            .collect();
        let one_row = entries.windows(2).all(|w| w[0] / n == w[1] / n);
        let one_column = entries.windows(2).all(|w| w[0] % n == w[1] % n);
        one_row || one_column
    })
}

/// Whether every A(δ) of the sub-box is proven Hurwitz by the coefficient
/// hull and Kharitonov's theorem (module doc). Call only where [`applies`].
pub fn coefficients_proven(sys: &CertSystem, bx: &SubBox) -> bool {
    let free = bx.free_axes();
    if free.len() > MAX_AXES {
        return false;
    }
    let Some(hull) = coefficient_hull(sys, bx, &free) else {
        return false;
    };
    kharitonov_polynomials(&hull)
        .iter()
        .all(|q| routh_proven(q))
}

/// The hull over the sub-box's vertices of the interval coefficients of
/// det(sI − A(v)) (descending powers, the first exactly 1); `None` as soon as
/// a coefficient can be ≤ 0 (no Hurwitz polynomial has one).
fn coefficient_hull(sys: &CertSystem, bx: &SubBox, free: &[usize]) -> Option<Vec<Interval>> {
    let n = sys.n;
    let mut v = bx.lo.clone();
    let mut a = vec![0.0; n * n];
    let mut r = vec![0.0; n * n];
    let mut hull: Option<Vec<Interval>> = None;
    for idx in 0..1u64 << free.len() {
        bx.vertex(free, idx, &mut v);
        sys.a_with_bounds(&v, &mut a, &mut r);
        let m: Vec<Interval> = a
            .iter()
            .zip(&r)
            .map(|(&x, &e)| Interval::around(x, e))
            .collect();
        let p = characteristic_polynomial(&m, n);
        if !p.iter().all(|c| c.is_positive()) {
            return None;
        }
        hull = Some(match hull {
            None => p,
            Some(h) => h.iter().zip(&p).map(|(x, y)| x.hull(*y)).collect(),
        });
    }
    hull
}

/// Intervals holding the coefficients of det(sI − M) for every real matrix in
/// the n × n row-major interval matrix `m` (descending powers, monic), by
/// Berkowitz's algorithm: with M split as [[a, R], [C, M']] the polynomial is
/// the Toeplitz matrix of (1, −a, −RC, −RM'C, …, −RM'^{n−2}C) times that of M'.
pub fn characteristic_polynomial(m: &[Interval], n: usize) -> Vec<Interval> {
    let mut p = vec![Interval::point(1.0)]; // of the empty trailing block
    for i in (0..n).rev() {
        let size = n - i;
        let mut t = vec![Interval::point(1.0), -m[i * n + i]];
        let mut v: Vec<Interval> = (i + 1..n).map(|row| m[row * n + i]).collect();
        for k in 0..size - 1 {
            if k > 0 {
                v = (i + 1..n)
                    .map(|row| dot(&m[row * n + i + 1..row * n + n], &v))
                    .collect();
            }
            t.push(-dot(&m[i * n + i + 1..i * n + n], &v));
        }
        p = (0..=size)
            .map(|j| {
                (0..=j.min(size - 1))
                    .map(|l| t[j - l] * p[l])
                    .fold(Interval::point(0.0), |s, x| s + x)
            })
            .collect();
    }
    p
}

fn dot(x: &[Interval], y: &[Interval]) -> Interval {
    x.iter()
        .zip(y)
        .fold(Interval::point(0.0), |s, (&a, &b)| s + a * b)
}

/// Kharitonov's four polynomials of the interval polynomial `c` (descending
/// powers): by the power i of s mod 4, lower-lower-upper-upper and its three
/// shifts; each coefficient an exact f64 end of its interval.
fn kharitonov_polynomials(c: &[Interval]) -> [Vec<Interval>; 4] {
    let n = c.len() - 1;
    let pattern = |upper: [bool; 4]| -> Vec<Interval> {
        (0..=n)
            .map(|j| {
                let power = n - j;
                let x = c[j];
                Interval::point(if upper[power % 4] { x.hi } else { x.lo })
            })
            .collect()
    };
    [
        pattern([false, false, true, true]),
        pattern([true, true, false, false]),
        pattern([false, true, true, false]),
        pattern([true, false, false, true]),
    ]
}

/// Whether the polynomial with coefficients in `q` (descending powers) is
/// proven Hurwitz by the Routh array: every first-column entry > 0.
fn routh_proven(q: &[Interval]) -> bool {
    let n = q.len() - 1;
    let row =
        |start: usize| -> Vec<Interval> { q.iter().skip(start).step_by(2).copied().collect() };
    let (mut r0, mut r1) = (row(0), row(1));
    if !r0[0].is_positive() {
        return false;
    }
    for _ in 0..n {
        let Some(&lead) = r1.first() else {
            return false;
        };
        if !lead.is_positive() {
            return false;
        }
        let f = r0[0].div_positive(lead);
        let next: Vec<Interval> = (1..r0.len())
            .map(|j| r0[j] - f * r1.get(j).copied().unwrap_or(Interval::point(0.0)))
            .collect();
        r0 = r1;
        r1 = next;
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    fn points(x: &[f64]) -> Vec<Interval> {
        x.iter().map(|&v| Interval::point(v)).collect()
    }

    #[test]
    fn berkowitz_gives_the_characteristic_polynomial() {
        // [[1, 2, 0], [3, 4, 5], [0, 6, 7]]: det(sI − A) = s³ − 12 s² + 3 s + 44
        // (trace 12; principal 2-minors −2 + 7 − 2 = 3; det = −2 − 42 = −44).
        let p = characteristic_polynomial(&points(&[1., 2., 0., 3., 4., 5., 0., 6., 7.]), 3);
        let want = [1.0, -12.0, 3.0, 44.0];
        for (c, w) in p.iter().zip(want) {
            assert!(
                c.lo <= w && w <= c.hi && c.hi - c.lo < 1e-12,
                "{c:?} vs {w}"
            );
        }
    }

    #[test]
    fn routh_tells_hurwitz_from_not() {
        // (s+1)(s+2)(s+3) = s³ + 6s² + 11s + 6; s³ + s² + s + 2 has a
        // right-half-plane pair (1·1 < 2); s³ + s² + s + 1 sits on the axis.
        assert!(routh_proven(&points(&[1.0, 6.0, 11.0, 6.0])));
        assert!(!routh_proven(&points(&[1.0, 1.0, 1.0, 2.0])));
        assert!(!routh_proven(&points(&[1.0, 1.0, 1.0, 1.0])));
        assert!(!routh_proven(&points(&[1.0, 1.0, -1.0])));
    }
}
