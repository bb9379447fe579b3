//! Generic numerics below every layer that uses them, grouped by what they
//! compute, not by who calls them. `polynomial`: exact Laurent polynomials and
//! the symbolic scalar behind the exact multi-affine forms of `certify` and
//! the sweep kernels.
pub mod polynomial;
