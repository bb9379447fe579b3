//! The vehicle: its file format, the guideway input and the state-space
//! assembly of each suspension. Knows nothing of sweeps or GPUs.
pub mod equations;
pub mod file;
pub mod guideway;
pub mod statespace;
