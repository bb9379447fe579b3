//! Per-point metrics of a parametric family: one definition ([`metrics`],
//! [`ride`]) and two backends, the CPU reference in f64 ([`cpu`], with the
//! exact band integrals of [`modal`]) and the WGSL kernels ([`gpu`]).
pub mod cpu;
pub mod gpu;
pub mod metrics;
pub mod modal;
pub mod precision;
pub mod ride;
pub mod synthetic;
