//! The exact multi-affine form of a family: decided from its expression tree
//! (a model file's entries, the TRACV's [`equations`](crate::vehicle::equations)),
//! never from samples.
//!
//! Each entry of S = [A; C] and of the noise column is evaluated
//! symbolically ([`Symbolic`]): constants as the f64 code computes them,
//! everything that involves a swept parameter in exact rational arithmetic,
//! so that cancellations are exact and nothing is dropped. The entry is
//! multi-affine in z_k = p_k when every exponent of p_k in its expansion is 0
//! or 1, in z_k = 1/p_k when every exponent is 0 or −1; a variable's map must
//! be the same in every entry considered. The expansion is then rewritten
//! exactly in δ_k = z_k − z̄_k (every monomial, any number of factors) and
//! only the coefficients are rounded to f64.
//!
//! What this proves: the [`ParametricSystem`] evaluated in exact arithmetic
//! at a point *is* the family's direct assembly evaluated in exact
//! arithmetic (with its constant sub-expressions at their f64 values), and
//! it is affine in each δ_k — the property `certify`'s vertex argument needs.
//! Anything else is refused here with the entry and the parameter named.
use num_traits::Zero;

use crate::family::parametric::{ParametricSystem, Term, VarMap};
use crate::family::{Family, FamilyError, Source};
use crate::numeric::polynomial::{self, Laurent, Shift, Symbolic};

/// Which entries a form must cover.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scope {
    /// S = [A; C] and the noise column (a sweep).
    Whole,
    /// A only (`certify`: stability does not involve C or the noise).
    StateMatrix,
}

impl Family {
    /// Every entry of S (row-major), then of the noise column, symbolically.
    pub fn symbolic(&self) -> Vec<Symbolic> {
        let (mut s, d) = match &self.source {
            Source::Tracv(t) => t.symbolic(),
            Source::Model(m) => m.symbolic(),
        };
        s.extend(d);
        s
    }

    /// The exact multi-affine form over `scope` (module doc). With
    /// [`Scope::StateMatrix`] the result has no output rows and a zero noise
    /// column.
    pub fn exact_form(&self, scope: Scope) -> Result<ParametricSystem, FamilyError> {
        let n = self.n_states();
        let nv = self.names.len();
        let mut entries = self.symbolic();
        let s_len = entries.len() - n;
        if scope == Scope::StateMatrix {
            entries.truncate(n * n);
        }
        let mut polys = Vec::with_capacity(entries.len());
        for (e, x) in entries.iter().enumerate() {
            polys.push(x.laurent(nv).map_err(|why| {
                FamilyError::NotMultiAffine(format!(
                    "{} of {} is not a polynomial in the swept parameters: {}",
                    self.entry_name(e),
                    self.label(),
                    why.describe(&|k| self.names[k].clone())
                ))
            })?);
        }
        let maps = self.variable_maps(&polys)?;
        let nominal = self.nominal();
        let mut shifts = Vec::with_capacity(nv);
        for (k, &map) in maps.iter().enumerate() {
            let centre = match map {
                VarMap::Identity => nominal[k],
                VarMap::Reciprocal => 1.0 / nominal[k],
            };
            if !centre.is_finite() {
                return Err(FamilyError::NotMultiAffine(format!(
                    "`{}` enters {} as 1/{}, and its nominal value {} has no finite reciprocal",
                    self.names[k],
                    self.label(),
                    self.names[k],
                    nominal[k]
                )));
            }
            shifts.push(Shift {
                reciprocal: map == VarMap::Reciprocal,
                centre,
            });
        }
        let mut constant = vec![0.0; polys.len()];
        let mut terms = Vec::new();
        for (e, p) in polys.iter().enumerate() {
            for (vars, c) in polynomial::shift(p, &shifts) {
                let coef = polynomial::nearest_f64(&c);
                if !coef.is_finite() {
                    return Err(FamilyError::NotMultiAffine(format!(
                        "a coefficient of {} of {} is beyond the range of f64",
                        self.entry_name(e),
                        self.label()
                    )));
                }
                if vars == 0 {
                    constant[e] = coef;
                } else if !c.is_zero() {
                    terms.push(Term {
                        entry: e as u32,
                        vars,
                        coef,
                    });
                }
            }
        }
        let (nominal_s, noise, n_outputs) = match scope {
            Scope::Whole => (
                constant[..s_len].to_vec(),
                constant[s_len..].to_vec(),
                s_len / n - n,
            ),
            Scope::StateMatrix => (constant, vec![0.0; n], 0),
        };
        let sys = ParametricSystem {
            n_states: n,
            n_outputs,
            nominal: nominal_s,
            noise,
            vars: maps
                .iter()
                .zip(&shifts)
                .map(|(&m, s)| (m, s.centre))
                .collect(),
            terms,
            programs: Default::default(),
        };
        self.check_against_assembly(&sys, scope)?;
        Ok(sys)
    }

    /// z_k = p_k or 1/p_k from the exponents of p_k in every entry, or the
    /// entry and the parameter that make the form not multi-affine.
    fn variable_maps(&self, polys: &[Laurent]) -> Result<Vec<VarMap>, FamilyError> {
        let name = |k: usize| &self.names[k];
        (0..self.names.len())
            .map(|k| {
                let mut as_p = None;
                let mut as_inverse = None;
                for (e, p) in polys.iter().enumerate() {
                    let (lo, hi) = p.exponent_range(k);
                    if hi >= 2 || lo <= -2 {
                        let power = if hi >= 2 { hi } else { lo };
                        return Err(FamilyError::NotMultiAffine(format!(
                            "`{}` enters {} of {} to the power {power}: the form is not affine in {} nor in 1/{}",
                            name(k),
                            self.entry_name(e),
                            self.label(),
                            name(k),
                            name(k)
                        )));
                    }
                    if hi == 1 && as_p.is_none() {
                        as_p = Some(e);
                    }
                    if lo == -1 && as_inverse.is_none() {
                        as_inverse = Some(e);
                    }
                }
                match (as_p, as_inverse) {
                    (Some(a), Some(b)) => Err(FamilyError::NotMultiAffine(format!(
                        "`{}` enters {} of {} as {} and {} as 1/{}: the form is not affine in {} nor in 1/{}",
                        name(k),
                        self.entry_name(a),
                        self.label(),
                        name(k),
                        self.entry_name(b),
                        name(k),
                        name(k),
                        name(k)
                    ))),
                    (None, Some(_)) => Ok(VarMap::Reciprocal),
                    _ => Ok(VarMap::Identity),
                }
            })
            .collect()
    }

    /// A check of the implementation, not the decision: the form against
    /// direct assembly at seeded points within ±90 % of nominal (a zero
    /// nominal: −1…1). A disagreement beyond rounding is a bug.
    pub(super) fn check_against_assembly(
        &self,
        sys: &ParametricSystem,
        scope: Scope,
    ) -> Result<(), FamilyError> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x7AC7);
        let nominal = self.nominal();
        let len = match scope {
            Scope::Whole => sys.nominal.len() + sys.n_states,
            Scope::StateMatrix => sys.n_states * sys.n_states,
        };
        let mut got = vec![0.0; len];
        for _ in 0..24 {
            let p: Vec<f64> = nominal
                .iter()
                .map(|&x| {
                    if x != 0.0 {
                        x * rng.random_range(0.1..1.9)
                    } else {
                        rng.random_range(-1.0..1.0)
                    }
                })
                .collect();
            let (mut want, d) = self.assemble(&p);
            want.extend(d);
            want.truncate(len);
            if want.iter().any(|x| !x.is_finite()) {
                continue;
            }
            sys.evaluate(&p, &mut got);
            // Rounding in either evaluation is at most a few u of the larger
            // of the entries and of an entry's terms (before they cancel).
            let mut size: Vec<f64> = sys
                .nominal
                .iter()
                .chain(&sys.noise)
                .map(|x| x.abs())
                .collect();
            size.truncate(len);
            let mut delta = vec![1.0; 1 + p.len()];
            for (k, (&x, &(map, centre))) in p.iter().zip(&sys.vars).enumerate() {
                let z = if map == VarMap::Reciprocal {
                    1.0 / x
                } else {
                    x
                };
                delta[k + 1] = z - centre;
            }
            for t in &sys.terms {
                if let Some(s) = size.get_mut(t.entry as usize) {
                    *s += t.value(&delta).abs();
                }
            }
            let scale = want
                .iter()
                .chain(&size)
                .fold(0.0f64, |a, x| a.max(x.abs()))
                .max(1e-300);
            if let Some(e) = (0..len).find(|&e| !((want[e] - got[e]).abs() <= 1e-9 * scale)) {
                return Err(FamilyError::Inconsistent(format!(
                    "the exact form of {} gives {} = {:e} at {:?} where direct assembly gives {:e}",
                    self.label(),
                    self.entry_name(e),
                    got[e],
                    p,
                    want[e]
                )));
            }
        }
        Ok(())
    }
}
