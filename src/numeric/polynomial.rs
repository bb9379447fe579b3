//! Exact multivariate Laurent polynomials with rational coefficients, and the
//! symbolic scalar that lets one piece of code (a model's expression tree, the
//! TRACV equations) be evaluated both in f64 and exactly.
//!
//! This file exists because `certify`'s proof needs to *know* that a family's
//! state matrix is multi-affine in its variables z_k = p_k or 1/p_k, and a
//! sweep's polynomial form must be the whole polynomial, never a truncation.
//! Samples cannot decide either: a 16-factor product or a narrow pole passes
//! any random-point check. So the entries are expanded exactly:
//!
//! - [`Symbolic`] is a value of the computation: a constant (`Const`, an f64
//!   computed exactly as the f64 code computes it: a sub-expression that
//!   involves no swept parameter is *defined* by its f64 value), a polynomial
//!   ([`Laurent`], exact rational arithmetic on those constants), or `Invalid`
//!   with the reason the value is not a Laurent polynomial (a division by a
//!   sum that depends on a variable, `sqrt` of a variable, a non-integer power,
//!   too many terms). `Invalid` propagates like NaN, so generic code needs no
//!   error handling in its arithmetic.
//! - [`Laurent::exponent_range`] then decides the form exactly: the entry is
//!   affine in p_k when every exponent of p_k is 0 or 1, affine in 1/p_k when
//!   every exponent is 0 or −1 (cancelled terms are gone: the arithmetic is
//!   exact).
//! - [`shift`] rewrites such a polynomial in the deviations δ_k = z_k − z̄_k of
//!   the kernels' form (every monomial, any number of factors), still exactly;
//!   the only rounding left is each coefficient's conversion to f64 (≤ u|c|),
//!   which the callers' error bounds carry.
use std::collections::BTreeMap;
use std::ops::{Add, Div, Mul, Neg, Sub};

use num_bigint::BigInt;
use num_rational::BigRational;
use num_traits::{One, Signed, ToPrimitive, Zero};

/// The most terms one polynomial may have (a product of 17 binomials);
/// beyond it the expansion is refused as too large, not truncated.
pub const MAX_TERMS: usize = 1 << 17;

/// Why a value is not a Laurent polynomial in the variables. Variables are
/// indices; the caller names them.
#[derive(Clone, Debug, PartialEq)]
pub enum NotPolynomial {
    /// Division by an expression of these variables that is not a monomial.
    Division(Vec<usize>),
    /// A function (`sqrt`, `exp`, …) of an expression of these variables.
    Function(&'static str, Vec<usize>),
    /// A power with a non-integer or variable exponent, or a negative power of
    /// a sum, of an expression of these variables.
    Power(Vec<usize>),
    /// More than [`MAX_TERMS`] terms.
    TooLarge,
    /// A constant that is not finite (a division by zero, `ln` of 0, …).
    NotFinite,
}

impl NotPolynomial {
    /// The reason in words, with the variables named by `name`.
    pub fn describe(&self, name: &dyn Fn(usize) -> String) -> String {
        let list = |v: &[usize]| {
            v.iter()
                .map(|&k| format!("`{}`", name(k)))
                .collect::<Vec<_>>()
                .join(", ")
        };
        match self {
            NotPolynomial::Division(v) => {
                format!("it divides by an expression of {} that is not a single product of powers", list(v))
            }
            NotPolynomial::Function(f, v) => format!("it takes `{f}` of an expression of {}", list(v)),
            NotPolynomial::Power(v) => format!(
                "it raises an expression of {} to a non-integer or variable power (or a sum to a negative one)",
                list(v)
            ),
            NotPolynomial::TooLarge => {
                format!("its exact expansion has more than {MAX_TERMS} terms")
            }
            NotPolynomial::NotFinite => "a constant in it is not finite".into(),
        }
    }
}

/// A Laurent polynomial Σ c_e Π p_k^{e_k}: exponent vectors (one per variable)
/// to nonzero exact rational coefficients.
#[derive(Clone, Debug, PartialEq)]
pub struct Laurent {
    nvars: usize,
    terms: BTreeMap<Vec<i16>, BigRational>,
}

fn rational(x: f64) -> Option<BigRational> {
    BigRational::from_float(x)
}

impl Laurent {
    /// The constant x (exact), or `None` when x is not finite.
    pub fn constant(nvars: usize, x: f64) -> Option<Laurent> {
        let c = rational(x)?;
        let mut terms = BTreeMap::new();
        if !c.is_zero() {
            terms.insert(vec![0; nvars], c);
        }
        Some(Laurent { nvars, terms })
    }

    /// The variable p_k.
    pub fn variable(nvars: usize, k: usize) -> Laurent {
        let mut e = vec![0; nvars];
        e[k] = 1;
        Laurent {
            nvars,
            terms: BTreeMap::from([(e, BigRational::one())]),
        }
    }

    /// Number of terms.
    pub fn len(&self) -> usize {
        self.terms.len()
    }

    pub fn is_empty(&self) -> bool {
        self.terms.is_empty()
    }

    /// The terms: exponent vector and exact coefficient.
    pub fn terms(&self) -> impl Iterator<Item = (&[i16], &BigRational)> {
        self.terms.iter().map(|(e, c)| (e.as_slice(), c))
    }

    /// The variables with a nonzero exponent in some term.
    pub fn variables(&self) -> Vec<usize> {
        (0..self.nvars)
            .filter(|&k| self.terms.keys().any(|e| e[k] != 0))
            .collect()
    }

    /// (min, max) exponent of variable k over the terms ((0, 0) for the
    /// zero polynomial).
    pub fn exponent_range(&self, k: usize) -> (i16, i16) {
        if self.terms.is_empty() {
            return (0, 0);
        }
        self.terms.keys().fold((i16::MAX, i16::MIN), |(lo, hi), e| {
            (lo.min(e[k]), hi.max(e[k]))
        })
    }

    /// The single term (exponents, coefficient), if there is exactly one.
    fn monomial(&self) -> Option<(&Vec<i16>, &BigRational)> {
        if self.terms.len() == 1 {
            self.terms.iter().next()
        } else {
            None
        }
    }

    fn checked(self) -> Result<Laurent, NotPolynomial> {
        if self.terms.len() > MAX_TERMS {
            Err(NotPolynomial::TooLarge)
        } else {
            Ok(self)
        }
    }

    fn add(&self, o: &Laurent, sign: i32) -> Result<Laurent, NotPolynomial> {
        let mut terms = self.terms.clone();
        for (e, c) in &o.terms {
            let c = if sign < 0 { -c.clone() } else { c.clone() };
            let sum = match terms.remove(e) {
                Some(x) => x + c,
                None => c,
            };
            if !sum.is_zero() {
                terms.insert(e.clone(), sum);
            }
        }
        Laurent {
            nvars: self.nvars,
            terms,
        }
        .checked()
    }

    fn mul(&self, o: &Laurent) -> Result<Laurent, NotPolynomial> {
        if self.terms.len().saturating_mul(o.terms.len()) > MAX_TERMS * 64 {
            return Err(NotPolynomial::TooLarge);
        }
        let mut terms: BTreeMap<Vec<i16>, BigRational> = BTreeMap::new();
        for (ea, ca) in &self.terms {
            for (eb, cb) in &o.terms {
                let e: Vec<i16> = ea.iter().zip(eb).map(|(a, b)| a + b).collect();
                let c = ca * cb;
                let sum = match terms.remove(&e) {
                    Some(x) => x + c,
                    None => c,
                };
                if !sum.is_zero() {
                    terms.insert(e, sum);
                }
            }
            if terms.len() > MAX_TERMS {
                return Err(NotPolynomial::TooLarge);
            }
        }
        Laurent {
            nvars: self.nvars,
            terms,
        }
        .checked()
    }

    /// self / o where o is a single monomial c Π p_k^{e_k}.
    fn div(&self, o: &Laurent) -> Result<Laurent, NotPolynomial> {
        let Some((e, c)) = o.monomial() else {
            return Err(if o.is_empty() {
                NotPolynomial::NotFinite
            } else {
                NotPolynomial::Division(o.variables())
            });
        };
        let inv = Laurent {
            nvars: self.nvars,
            terms: BTreeMap::from([(e.iter().map(|x| -x).collect(), c.recip())]),
        };
        self.mul(&inv)
    }

    /// self^n for an integer n (negative only for a monomial).
    fn powi(&self, n: i64) -> Result<Laurent, NotPolynomial> {
        if n < 0 {
            let one = Laurent::constant(self.nvars, 1.0).expect("finite");
            return one.div(&self.powi(-n)?);
        }
        let mut out = Laurent::constant(self.nvars, 1.0).expect("finite");
        for _ in 0..n {
            out = out.mul(self)?;
        }
        Ok(out)
    }

    /// The value at p (f64; for tests and checks).
    pub fn eval(&self, p: &[f64]) -> f64 {
        self.terms
            .iter()
            .map(|(e, c)| {
                let mut x = c.to_f64().unwrap_or(f64::NAN);
                for (k, &ek) in e.iter().enumerate() {
                    if ek != 0 {
                        x *= p[k].powi(ek as i32);
                    }
                }
                x
            })
            .sum()
    }
}

/// A value of a computation evaluated symbolically (module doc).
#[derive(Clone, Debug, PartialEq)]
pub enum Symbolic {
    /// Depends on no variable: its f64 value, computed as the f64 code does.
    Const(f64),
    /// Depends on variables: exact.
    Poly(Laurent),
    /// Not a Laurent polynomial, and why.
    Invalid(NotPolynomial),
}

impl From<f64> for Symbolic {
    fn from(x: f64) -> Symbolic {
        Symbolic::Const(x)
    }
}

impl Symbolic {
    /// The variable p_k of `nvars`.
    pub fn variable(nvars: usize, k: usize) -> Symbolic {
        Symbolic::Poly(Laurent::variable(nvars, k))
    }

    /// The exact polynomial of this value over `nvars` variables.
    pub fn laurent(&self, nvars: usize) -> Result<Laurent, NotPolynomial> {
        match self {
            Symbolic::Const(x) => Laurent::constant(nvars, *x).ok_or(NotPolynomial::NotFinite),
            Symbolic::Poly(p) => Ok(p.clone()),
            Symbolic::Invalid(e) => Err(e.clone()),
        }
    }

    fn nvars(&self) -> Option<usize> {
        match self {
            Symbolic::Poly(p) => Some(p.nvars),
            _ => None,
        }
    }

    /// The variables this value depends on (empty for a constant).
    pub fn variables(&self) -> Vec<usize> {
        match self {
            Symbolic::Poly(p) => p.variables(),
            _ => Vec::new(),
        }
    }

    /// A binary operation: `num` on two constants, `poly` otherwise.
    fn binary(
        self,
        o: Symbolic,
        num: impl Fn(f64, f64) -> f64,
        poly: impl Fn(&Laurent, &Laurent) -> Result<Laurent, NotPolynomial>,
    ) -> Symbolic {
        match (self, o) {
            (Symbolic::Invalid(e), _) | (_, Symbolic::Invalid(e)) => Symbolic::Invalid(e),
            (Symbolic::Const(x), Symbolic::Const(y)) => Symbolic::Const(num(x, y)),
            (a, b) => {
                let nv = a
                    .nvars()
                    .or(b.nvars())
                    .expect("one operand is a polynomial");
                match (a.laurent(nv), b.laurent(nv)) {
                    (Ok(x), Ok(y)) => match poly(&x, &y) {
                        Ok(p) if p.variables().is_empty() => {
                            // Everything cancelled but a constant: exact, so
                            // its f64 value is the nearest double.
                            Symbolic::Const(p.eval(&vec![1.0; nv]))
                        }
                        Ok(p) => Symbolic::Poly(p),
                        Err(e) => Symbolic::Invalid(e),
                    },
                    (Err(e), _) | (_, Err(e)) => Symbolic::Invalid(e),
                }
            }
        }
    }

    /// A function of the value: of a constant, `f` applied; of a
    /// polynomial, `Invalid` (not a polynomial).
    pub fn apply(self, name: &'static str, f: impl Fn(f64) -> f64) -> Symbolic {
        match self {
            Symbolic::Const(x) => Symbolic::Const(f(x)),
            Symbolic::Poly(p) => Symbolic::Invalid(NotPolynomial::Function(name, p.variables())),
            inv => inv,
        }
    }

    /// self^y: of constants, `num`; of a polynomial, an integer constant
    /// power (negative only of a monomial).
    pub fn pow(self, y: Symbolic, num: impl Fn(f64, f64) -> f64) -> Symbolic {
        match (self, y) {
            (Symbolic::Invalid(e), _) | (_, Symbolic::Invalid(e)) => Symbolic::Invalid(e),
            (Symbolic::Const(x), Symbolic::Const(y)) => Symbolic::Const(num(x, y)),
            (Symbolic::Poly(p), Symbolic::Const(y)) if y.fract() == 0.0 && y.abs() <= 64.0 => {
                match p.powi(y as i64) {
                    Ok(q) => Symbolic::Poly(q),
                    Err(NotPolynomial::Division(_)) => {
                        Symbolic::Invalid(NotPolynomial::Power(p.variables()))
                    }
                    Err(e) => Symbolic::Invalid(e),
                }
            }
            (x, y) => {
                let mut v = x.variables();
                v.extend(y.variables());
                v.sort_unstable();
                v.dedup();
                Symbolic::Invalid(NotPolynomial::Power(v))
            }
        }
    }
}

impl Add for Symbolic {
    type Output = Symbolic;
    fn add(self, o: Symbolic) -> Symbolic {
        self.binary(o, |x, y| x + y, |a, b| a.add(b, 1))
    }
}

impl Sub for Symbolic {
    type Output = Symbolic;
    fn sub(self, o: Symbolic) -> Symbolic {
        self.binary(o, |x, y| x - y, |a, b| a.add(b, -1))
    }
}

impl Mul for Symbolic {
    type Output = Symbolic;
    fn mul(self, o: Symbolic) -> Symbolic {
        self.binary(o, |x, y| x * y, |a, b| a.mul(b))
    }
}

impl Div for Symbolic {
    type Output = Symbolic;
    fn div(self, o: Symbolic) -> Symbolic {
        self.binary(o, |x, y| x / y, |a, b| a.div(b))
    }
}

impl Neg for Symbolic {
    type Output = Symbolic;
    fn neg(self) -> Symbolic {
        match self {
            Symbolic::Const(x) => Symbolic::Const(-x),
            Symbolic::Poly(p) => Symbolic::Poly(Laurent {
                nvars: p.nvars,
                terms: p.terms.into_iter().map(|(e, c)| (e, -c)).collect(),
            }),
            inv => inv,
        }
    }
}

/// What one piece of generic code needs of its scalar: f64 for the numbers,
/// [`Symbolic`] for the exact form.
pub trait Ring:
    Clone
    + From<f64>
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
}

impl<T> Ring for T where
    T: Clone
        + From<f64>
        + Add<Output = T>
        + Sub<Output = T>
        + Mul<Output = T>
        + Div<Output = T>
        + Neg<Output = T>
{
}

/// How each variable enters a multi-affine form: z_k = p_k (`false`) or
/// z_k = 1/p_k (`true`), with the centre z̄_k (an f64, taken as exact).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Shift {
    pub reciprocal: bool,
    pub centre: f64,
}

/// One monomial of a multi-affine polynomial in δ: the set of variables
/// (bit k: δ_k) and the exact coefficient.
pub type MultiAffineTerms = BTreeMap<u64, BigRational>;

/// Rewrite `p` (every exponent of p_k in {0, 1}, or in {0, −1} where
/// `shifts[k].reciprocal`; the caller has checked) exactly in δ_k = z_k − z̄_k:
/// each z_k = z̄_k + δ_k substituted one variable at a time. At most 64
/// variables.
pub fn shift(p: &Laurent, shifts: &[Shift]) -> MultiAffineTerms {
    assert!(shifts.len() <= 64 && shifts.len() == p.nvars);
    let mut out: MultiAffineTerms = BTreeMap::new();
    for (e, c) in &p.terms {
        let mut mask = 0u64;
        for (k, &ek) in e.iter().enumerate() {
            let want = if shifts[k].reciprocal { -1 } else { 1 };
            assert!(ek == 0 || ek == want, "exponent {ek} of variable {k}");
            if ek != 0 {
                mask |= 1 << k;
            }
        }
        out.insert(mask, c.clone());
    }
    for (k, s) in shifts.iter().enumerate() {
        let bit = 1u64 << k;
        let centre = rational(s.centre).expect("a finite centre");
        let mut next: MultiAffineTerms = BTreeMap::new();
        let mut put = |m: u64, c: BigRational| {
            let sum = match next.remove(&m) {
                Some(x) => x + c,
                None => c,
            };
            if !sum.is_zero() {
                next.insert(m, sum);
            }
        };
        for (m, c) in out {
            if m & bit != 0 && !centre.is_zero() {
                put(m & !bit, &c * &centre);
            }
            put(m, c);
        }
        out = next;
    }
    out
}

/// An f64 near an exact rational: callers bound the conversion by 2u|x|
/// (two units of roundoff: num's conversion is not documented as correctly
/// rounded) plus the smallest subnormal.
pub fn nearest_f64(c: &BigRational) -> f64 {
    let x = c.to_f64().unwrap_or(f64::NAN);
    if x.is_finite() || c.is_zero() {
        return x;
    }
    // Beyond f64's range: signed infinity (callers refuse it).
    if c.is_negative() {
        f64::NEG_INFINITY
    } else {
        f64::INFINITY
    }
}

/// An integer as an exact rational (for tests).
pub fn integer(n: i64) -> BigRational {
    BigRational::from_integer(BigInt::from(n))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn var(k: usize) -> Symbolic {
        Symbolic::variable(3, k)
    }

    #[test]
    fn cancellation_is_exact() {
        // p0·p0 − p0·p0 + p1 is affine: the square cancels exactly.
        let x = var(0) * var(0) - var(0) * var(0) + var(1);
        let Symbolic::Poly(p) = x else {
            panic!("{x:?}")
        };
        assert_eq!(p.len(), 1);
        assert_eq!(p.exponent_range(0), (0, 0));
        // (1e16 + 1)·p0² − 1e16·p0²: the constants are f64 (1e16 + 1 rounds
        // to 1e16 as the f64 code computes it), so this is 0 exactly.
        let c = Symbolic::Const(1e16) + Symbolic::Const(1.0);
        let y = c * var(0) * var(0) - Symbolic::Const(1e16) * var(0) * var(0);
        assert_eq!(y, Symbolic::Const(0.0));
        // But 1e16·p0² + p0² − 1e16·p0² keeps its square.
        let z = Symbolic::Const(1e16) * var(0) * var(0) + var(0) * var(0)
            - Symbolic::Const(1e16) * var(0) * var(0);
        let Symbolic::Poly(p) = z else { panic!() };
        assert_eq!(p.exponent_range(0), (2, 2));
    }

    #[test]
    fn divisions_by_monomials_are_laurent_and_by_sums_are_refused() {
        let x = Symbolic::Const(3.0) / var(1) * var(0);
        let Symbolic::Poly(p) = &x else { panic!() };
        assert_eq!(p.exponent_range(1), (-1, -1));
        assert!((p.eval(&[2.0, 4.0, 1.0]) - 1.5).abs() < 1e-15);
        let bad = Symbolic::Const(1e-12) / (var(2) - Symbolic::Const(1.370576));
        assert_eq!(bad, Symbolic::Invalid(NotPolynomial::Division(vec![2])));
        let f = var(0).apply("sqrt", f64::sqrt);
        assert_eq!(
            f,
            Symbolic::Invalid(NotPolynomial::Function("sqrt", vec![0]))
        );
        let neg = (var(0) + var(1)).pow(Symbolic::Const(-1.0), f64::powf);
        assert!(matches!(neg, Symbolic::Invalid(NotPolynomial::Power(_))));
        let sq = (var(0) + var(1)).pow(Symbolic::Const(2.0), f64::powf);
        let Symbolic::Poly(p) = sq else { panic!() };
        assert_eq!(p.len(), 3);
    }

    #[test]
    fn a_sixteen_factor_product_shifts_to_one_monomial() {
        // −1 + c Π (p_k − 1) about p̄ = 1: one term of degree 16 in δ.
        let n = 16;
        let mut x = Symbolic::Const(5e-5);
        for k in 0..n {
            x = x * (Symbolic::variable(n, k) - Symbolic::Const(1.0));
        }
        let x = Symbolic::Const(-1.0) + x;
        let p = x.laurent(n).unwrap();
        assert_eq!(p.len(), 1 << n);
        let s = shift(
            &p,
            &vec![
                Shift {
                    reciprocal: false,
                    centre: 1.0
                };
                n
            ],
        );
        assert_eq!(s.len(), 2);
        assert_eq!(nearest_f64(&s[&0]), -1.0);
        assert_eq!(nearest_f64(&s[&((1 << n) - 1)]), 5e-5);
    }

    #[test]
    fn reciprocal_variables_shift_in_one_over_p() {
        // ms/ks with ks as 1/ks: about ks = 4 (z̄ = 0.25), ms = 2.
        let x = var(0) / var(1);
        let p = x.laurent(3).unwrap();
        let s = shift(
            &p,
            &[
                Shift {
                    reciprocal: false,
                    centre: 2.0,
                },
                Shift {
                    reciprocal: true,
                    centre: 0.25,
                },
                Shift {
                    reciprocal: false,
                    centre: 0.0,
                },
            ],
        );
        // (2 + δ0)(0.25 + δ1) = 0.5 + 0.25 δ0 + 2 δ1 + δ0 δ1.
        let want = [(0u64, 0.5), (1, 0.25), (2, 2.0), (3, 1.0)];
        assert_eq!(s.len(), 4);
        for (m, c) in want {
            assert_eq!(nearest_f64(&s[&m]), c);
        }
    }

    #[test]
    fn oversized_expansions_are_refused_not_truncated() {
        let n = 20;
        let mut x = Symbolic::Const(1.0);
        for k in 0..n {
            x = x * (Symbolic::variable(n, k) + Symbolic::Const(1.0));
        }
        assert_eq!(x, Symbolic::Invalid(NotPolynomial::TooLarge));
    }
}
