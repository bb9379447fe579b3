//! The compact parametric description of a family of closed-loop systems that a
//! kernel (GPU shader or CPU twin) can evaluate at any point of a sweep without
//! per-point matrices being uploaded.
//!
//! A point is a vector of parameter values `p` (one per swept parameter). Each
//! parameter is mapped to a variable `z_k = p_k` or `z_k = 1/p_k` (a damper enters
//! the passive equations as `1/B`), and the stacked system
//!
//! ```text
//!     S(z) = [A(z); C(z)]        (n + m) × n, row-major; A the state matrix, C the output rows
//! ```
//!
//! is an exact polynomial of degree ≤ 2 in the deviations `δ_k = z_k − z̄_k` with no
//! squared terms (every entry of the TRACV matrices is multi-affine in the
//! derivatives, gains, springs and inverse dampers):
//!
//! ```text
//!     S(z) = S̄ + Σ_k δ_k L_k + Σ_{k<l} δ_k δ_l Q_kl
//! ```
//!
//! stored sparsely as a list of [`Term`]s. The noise input column `d` (n) follows
//! S's entries: a term with entry (n + m)·n + i adds to d_i, so d may depend on
//! the swept parameters too.
//!
//! A model whose entries are not of that form (`sqrt(ks*ms)`, `4^class`)
//! carries [`Programs`] instead: per entry a stack program that assigns it from
//! the swept values (its variables are then z = p with centre 0).
use serde::Serialize;

pub use super::program::Programs;

/// How a parameter value becomes a polynomial variable.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum VarMap {
    /// z = p
    Identity,
    /// z = 1/p (dampers)
    Reciprocal,
}

/// One sparse term: `S[entry] += coef · δ_a · δ_b`, where variable index 0 means
/// the constant 1 (so `a ≥ 1, b = 0` is a linear term and `a > b ≥ 1` a pair term).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Term {
    pub entry: u32,
    pub a: u32,
    pub b: u32,
    pub coef: f64,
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
                *x += t.coef * delta[t.a as usize] * delta[t.b as usize];
            }
        }
        self.programs.run(params, out);
    }
}
