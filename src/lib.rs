//! ridesweep: ride quality and robustness of actively and passively suspended
//! vehicles. The library holds everything; `main.rs` only parses the command line.
//!
//! Data flows one way (see ARCHITECTURE.md):
//! vehicle file → [`model`] → state space → [`analysis`] / [`design`] (CPU, f64);
//! sweep file → [`sweep`] plan → parametric expansion → backend (gpu | cpu) →
//! metrics → outputs and [`figures`].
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
