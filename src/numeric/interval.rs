//! Interval arithmetic with outward rounding, for proofs that must hold for
//! the exact real numbers behind f64 computations (`robust::kharitonov`).
//!
//! Every operation computes its f64 result with round-to-nearest and then
//! widens it by one ulp on each side (`f64::next_down` / `next_up`): the
//! correctly rounded result is within half an ulp of the exact one (IEEE 754
//! +, −, ×, ÷ are correctly rounded on the CPU), so the widened interval
//! holds the exact result of the operation on any reals in the operands.
//! This costs a factor of about two in width against directed rounding, and
//! needs no change of the FPU's rounding mode. A result that is not finite
//! makes the interval [−∞, +∞] (`Interval::ENTIRE`), which proves nothing.

use std::ops::{Add, Mul, Neg, Sub};

/// A closed interval [lo, hi] of reals (lo ≤ hi), or `ENTIRE`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Interval {
    pub lo: f64,
    pub hi: f64,
}

impl Interval {
    /// (−∞, ∞): what an overflow or a NaN leaves.
    pub const ENTIRE: Interval = Interval {
        lo: f64::NEG_INFINITY,
        hi: f64::INFINITY,
    };

    /// The single real x (exactly representable).
    pub fn point(x: f64) -> Interval {
        Interval::new(x, x)
    }

    /// [lo, hi]; `ENTIRE` when the ends are not an ordered pair of numbers.
    pub fn new(lo: f64, hi: f64) -> Interval {
        if lo <= hi && !lo.is_nan() && !hi.is_nan() {
            Interval { lo, hi }
        } else {
            Interval::ENTIRE
        }
    }

    /// x ± r (r ≥ 0), rounded outward.
    pub fn around(x: f64, r: f64) -> Interval {
        Interval::new((x - r).next_down(), (x + r).next_up())
    }

    /// Every element is > 0.
    pub fn is_positive(self) -> bool {
        self.lo > 0.0
    }

    /// The smallest interval holding both.
    pub fn hull(self, o: Interval) -> Interval {
        Interval::new(self.lo.min(o.lo), self.hi.max(o.hi))
    }

    /// Widened by one ulp each way, `ENTIRE` if not finite.
    fn outward(lo: f64, hi: f64) -> Interval {
        if lo.is_finite() && hi.is_finite() {
            Interval::new(lo.next_down(), hi.next_up())
        } else {
            Interval::ENTIRE
        }
    }

    /// self / d for a d > 0 throughout; `ENTIRE` otherwise.
    pub fn div_positive(self, d: Interval) -> Interval {
        if !d.is_positive() {
            return Interval::ENTIRE;
        }
        let q = [
            self.lo / d.lo,
            self.lo / d.hi,
            self.hi / d.lo,
            self.hi / d.hi,
        ];
        Interval::outward(
            q.iter().copied().fold(f64::INFINITY, f64::min),
            q.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        )
    }
}

impl Add for Interval {
    type Output = Interval;
    fn add(self, o: Interval) -> Interval {
        Interval::outward(self.lo + o.lo, self.hi + o.hi)
    }
}

impl Sub for Interval {
    type Output = Interval;
    fn sub(self, o: Interval) -> Interval {
        Interval::outward(self.lo - o.hi, self.hi - o.lo)
    }
}

impl Neg for Interval {
    type Output = Interval;
    fn neg(self) -> Interval {
        // Exact: negation does not round.
        Interval::new(-self.hi, -self.lo)
    }
}

impl Mul for Interval {
    type Output = Interval;
    fn mul(self, o: Interval) -> Interval {
        let p = [
            self.lo * o.lo,
            self.lo * o.hi,
            self.hi * o.lo,
            self.hi * o.hi,
        ];
        if p.iter().any(|x| x.is_nan()) {
            return Interval::ENTIRE;
        }
        Interval::outward(
            p.iter().copied().fold(f64::INFINITY, f64::min),
            p.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_hold_the_exact_value() {
        // 0.1 + 0.2 is not 0.3 in f64, but the interval holds 0.3's f64
        // neighbours on both sides of the exact sum.
        let s = Interval::point(0.1) + Interval::point(0.2);
        assert!(s.lo < 0.30000000000000004 && s.hi >= 0.30000000000000004);
        assert!(s.lo <= 0.3 && 0.3 <= s.hi);
        // (1/3)·3 holds 1.
        let third = Interval::point(1.0).div_positive(Interval::point(3.0));
        let one = third * Interval::point(3.0);
        assert!(one.lo <= 1.0 && 1.0 <= one.hi && one.hi - one.lo < 1e-15);
    }

    #[test]
    fn signs_and_overflow() {
        let a = Interval::new(-2.0, 3.0);
        let b = Interval::new(-5.0, 1.0);
        let p = a * b;
        assert!(p.lo <= -15.0 && p.hi >= 10.0);
        assert_eq!(-a, Interval::new(-3.0, 2.0));
        assert!(!(a - a).is_positive() && (a - a).lo <= 0.0);
        let big = Interval::point(1e300) * Interval::point(1e300);
        assert_eq!(big, Interval::ENTIRE);
        assert_eq!(
            Interval::point(1.0).div_positive(Interval::new(-1.0, 1.0)),
            Interval::ENTIRE
        );
        assert_eq!(Interval::new(f64::NAN, 1.0), Interval::ENTIRE);
        assert_eq!(Interval::ENTIRE * Interval::point(0.0), Interval::ENTIRE);
    }
}
