//! Parametric sweeps: a validated plan, its parametric expansion, the GPU and
//! CPU backends that evaluate it, and the outputs.
pub mod backends;
pub mod driver;
pub mod merge;
pub mod outputs;
pub mod plan;
pub mod run;
pub mod shard;
pub mod spec;
pub mod store;
pub mod throughput;
