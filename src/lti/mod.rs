//! Any linear time-invariant system from a model file: expressions of named
//! parameters (`expr`), the file and its closed loop (`model`), its analyses
//! (`analysis`), their JSON (`report`), its evaluated matrices as JSON or
//! NumPy `.npz` (`export`), and a model written back as a file (`write`). TRACV's own assembly stays in `model/`; this is the general
//! path that `analyze --model` and `design lqr --model` take.
pub mod analysis;
pub mod export;
pub mod expr;
pub mod model;
pub mod report;
pub mod write;
