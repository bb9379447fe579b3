//! Parametric sweeps: a validated plan, its parametric expansion, the GPU and
//! CPU backends that evaluate it, and the outputs.
pub mod assemble;
pub mod backends;
pub mod bartels_stewart;
pub mod checkpoint;
pub mod cpu;
pub mod driver;
pub mod family;
pub mod gpu;
pub mod maps;
pub mod merge;
pub mod metrics;
pub mod modal;
pub mod output;
pub mod parametric;
pub mod plan;
pub mod precision;
pub mod program;
pub mod reduce;
pub mod ride;
pub mod run;
pub mod shard;
pub mod spec;
pub mod summary;
pub mod synthetic;
pub mod throughput;
