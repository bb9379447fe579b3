//! ridesweep: ride quality and robustness of actively and passively suspended
//! vehicles. The library holds everything; `main.rs` only parses the command line.
//!
//! The layers, from the ground up (each uses only those before it; see
//! ARCHITECTURE.md): [`error`], [`numeric`], [`analysis`], [`vehicle`], [`lti`],
//! [`design`], [`figures`], [`family`], [`eval`], [`sweep`], [`robust`],
//! [`study`]. Data flows one way:
//! vehicle or model file → [`vehicle`] / [`lti`] → state space → [`analysis`] /
//! [`design`] (CPU, f64) → [`study`]; sweep file → [`sweep`] plan → [`family`]
//! S(p) → [`eval`] (gpu | cpu) → [`sweep`] storage and outputs, [`figures`];
//! [`robust`] answers over boxes on the same families and evaluators.
// `!(x > 0.0)` is written on purpose throughout: it is true for NaN, so a
// non-finite value fails the check instead of slipping through.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod analysis;
pub mod design;
pub mod error;
pub mod eval;
pub mod family;
pub mod figures;
pub mod lti;
pub mod numeric;
pub mod robust;
pub mod study;
pub mod sweep;
pub mod vehicle;
