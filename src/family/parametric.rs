//! The compact parametric description of a family of closed-loop systems that a
//! kernel (GPU shader or CPU twin) can evaluate at any point of a sweep without
//! per-point matrices being uploaded.
//!
//! GPU twin: `shaders/parametric_system.wgsl`.
//!
//! A point is a vector of parameter values `p` (one per swept parameter). Each
//! parameter is mapped to a variable `z_k = p_k` or `z_k = 1/p_k` (a damper enters
//! the passive equations as `1/B`), and the stacked system
//!
//! ```text
//!     S(z) = [A(z); C(z)]        (n + m) × n, row-major; A the state matrix, C the output rows
//! ```
//!
//! is an exact multi-affine polynomial in the deviations `δ_k = z_k − z̄_k`
//! (affine in each δ_k, with products of any number of them: every entry of
//! the TRACV matrices is multi-affine in the derivatives, gains, springs and
//! inverse dampers):
//!
//! ```text
//!     S(z) = S̄ + Σ_{∅ ≠ V ⊆ vars} c_V Π_{k ∈ V} δ_k
//! ```
//!
//! stored sparsely as a list of [`Term`]s, every monomial the exact expansion
//! has (`family::exact`: decided and expanded from the expression tree,
//! never fitted). The noise input column `d` (n) follows
//! S's entries: a term with entry (n + m)·n + i adds to d_i, so d may depend on
//! the swept parameters too.
//!
//! A model whose entries are not of that form (`sqrt(ks*ms)`, `4^class`)
//! carries [`Programs`] instead: per entry a stack program that assigns it from
//! the swept values (its variables are then z = p with centre 0).
use serde::Serialize;

pub use crate::family::program::Programs;

/// How a parameter value becomes a polynomial variable.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum VarMap {
    /// z = p
    Identity,
    /// z = 1/p (dampers)
    Reciprocal,
}

/// One sparse term: `S[entry] += coef · Π_{k ∈ vars} δ_k`, with bit k of
/// `vars` for variable k (0-based; at most 64 variables).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Term {
    pub entry: u32,
    pub vars: u64,
    pub coef: f64,
}

impl Term {
    /// `coef · δ_k`.
    pub fn linear(entry: u32, k: usize, coef: f64) -> Term {
        Term {
            entry,
            vars: 1 << k,
            coef,
        }
    }

    /// `coef · δ_k · δ_l` (k ≠ l).
    pub fn pair(entry: u32, k: usize, l: usize, coef: f64) -> Term {
        debug_assert_ne!(k, l);
        Term {
            entry,
            vars: (1 << k) | (1 << l),
            coef,
        }
    }

    /// Number of factors δ_k.
    pub fn degree(&self) -> usize {
        self.vars.count_ones() as usize
    }

    /// The variables, from the highest index down: the order in which every
    /// backend multiplies them (so a pair is `coef · δ_hi · δ_lo`).
    pub fn variables(&self) -> impl Iterator<Item = usize> {
        let mut m = self.vars;
        std::iter::from_fn(move || {
            (m != 0).then(|| {
                let k = 63 - m.leading_zeros() as usize;
                m &= !(1 << k);
                k
            })
        })
    }

    /// `coef · Π δ_k` with `delta[k + 1] = δ_k` (`delta[0]` is the constant 1),
    /// multiplied in [`Term::variables`] order.
    pub fn value(&self, delta: &[f64]) -> f64 {
        self.variables().fold(self.coef, |x, k| x * delta[k + 1])
    }
}

/// The whole family of systems, ready to be uploaded once.
#[derive(Clone, Debug, Serialize)]
pub struct ParametricSystem {
    /// Number of states n (≤ [`MAX_STATES`]).
    pub n_states: usize,
    /// Number of output rows m (≤ [`MAX_OUTPUTS`]).
    pub n_outputs: usize,
    /// S̄ = [A; C] at the nominal point, (n + m) × n row-major.
    pub nominal: Vec<f64>,
    /// Noise input column d (n).
    pub noise: Vec<f64>,
    /// One entry per swept parameter: how p maps to z, and the nominal z̄.
    pub vars: Vec<(VarMap, f64)>,
    /// Sparse polynomial terms in δ.
    pub terms: Vec<Term>,
    /// Expression programs assigning entries (after the terms), if any.
    #[serde(skip_serializing_if = "Programs::is_empty")]
    pub programs: Programs,
}

pub const MAX_STATES: usize = 12;
pub const MAX_OUTPUTS: usize = 8;

impl ParametricSystem {
    /// Number of entries of S = [A; C] ((n + m)·n); the noise column's follow.
    pub fn system_entries(&self) -> usize {
        self.nominal.len()
    }

    /// Evaluate S(p) in f64 (the reference evaluation every backend must
    /// match) into `out`: S's first `out.len()` entries, and when `out` is
    /// longer than S, the noise column d(p) after them.
    pub fn evaluate(&self, params: &[f64], out: &mut [f64]) {
        debug_assert_eq!(params.len(), self.vars.len());
        let s_len = self.nominal.len().min(out.len());
        out[..s_len].copy_from_slice(&self.nominal[..s_len]);
        if out.len() > self.nominal.len() {
            let rest = out.len() - self.nominal.len();
            out[self.nominal.len()..].copy_from_slice(&self.noise[..rest]);
        }
        let mut delta = [0.0f64; 1 + 64];
        delta[0] = 1.0;
        for (k, (&p, &(map, centre))) in params.iter().zip(&self.vars).enumerate() {
            let z = match map {
                VarMap::Identity => p,
                VarMap::Reciprocal => 1.0 / p,
            };
            delta[k + 1] = z - centre;
        }
        for t in &self.terms {
            if let Some(x) = out.get_mut(t.entry as usize) {
                *x += t.value(&delta);
            }
        }
        self.programs.run(params, out);
    }
}
