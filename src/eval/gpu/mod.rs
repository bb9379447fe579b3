//! The GPU backend: sweep points evaluated by WGSL compute kernels through wgpu.
//!
//! This module exists to run the per-point work of a sweep (forming S(p),
//! eigenvalues by Francis QR, frequency responses by Hessenberg solves) on any
//! Vulkan/Metal/DX12 adapter, including Mesa's lavapipe on a CPU-only machine,
//! with the same metric definitions and record layout as the CPU reference
//! ([`crate::eval::cpu`]).
//!
//! * [`device`]: [`GpuContext`] (the long-lived device, queue, cached pipelines
//!   and reused buffers), adapter enumeration and selection, device creation
//!   ([`GpuContext::new`]) and the error scopes every wgpu call runs in.
//! * [`pipelines`]: the shared bind group and pipeline layouts, kernel
//!   compilation and the cache of compiled pipelines.
//! * [`buffers`]: the byte-level contract with the shaders: the flat arrays a
//!   kernel reads (system, axes, frequency data), the per-dispatch parameter
//!   block, and the reused device buffers.
//! * [`dispatch`]: [`GpuContext::evaluate`]: chunking, dispatch, readback and
//!   the absence rules.
//! * [`shader`]: the embedded `shaders/*.wgsl`, the `//#include` expansion and the
//!   specialisation (precision, sizes) applied when a pipeline is built.
//! * [`math_probe`]: the kernels' hand-written ln, log1p, atan2 and band
//!   increment run on given arguments (for the tests that compare them with
//!   their Rust twins).
//!
//! The synthetic TRACV-sized systems the comparisons run on are in
//! [`crate::eval::synthetic`]; the throughput benchmark of both backends is
//! `ridesweep bench` (`src/cli/bench.rs`).
//!
//! Nothing per point is uploaded except sample parameter vectors: grid points
//! are decoded on the device from the axis descriptors and the global index.
pub mod buffers;
pub mod device;
pub mod dispatch;
pub mod math_probe;
pub mod pipelines;
pub mod shader;

use crate::error::{ErrorKind, Kinded};
pub use crate::eval::precision::Precision;
pub use device::{list_adapters, AdapterSelection, AdapterSummary, GpuContext};

use thiserror::Error;

/// Why the GPU backend could not run. [`GpuError::NoAdapter`] is the one a caller
/// answers by falling back to the CPU backend.
#[derive(Debug, Error)]
pub enum GpuError {
    /// No adapter matched the backends / name / index asked for.
    #[error("no GPU adapter found ({wanted})")]
    NoAdapter { wanted: String },
    /// The adapter refused to create a device.
    #[error("adapter {adapter}: could not create a device: {message}")]
    RequestDevice { adapter: String, message: String },
    /// f64 kernels were asked for on an adapter without `SHADER_F64`.
    #[error("adapter {adapter} has no 64-bit float shader support; use precision f32")]
    PrecisionUnsupported { adapter: String },
    /// A kernel failed to compile or a pipeline could not be built.
    #[error("adapter {adapter}: shader {kernel} ({precision}): {message}")]
    Shader {
        adapter: String,
        kernel: String,
        precision: Precision,
        message: String,
    },
    /// A validation, out-of-memory, device-lost or mapping error while running.
    #[error("adapter {adapter}: {message}")]
    Device { adapter: String, message: String },
    /// The inputs are beyond what the kernels support (band count, buffer limits).
    #[error("adapter {adapter}: unsupported input: {message}")]
    Unsupported { adapter: String, message: String },
    /// Malformed inputs (the same checks as the CPU backend).
    #[error(transparent)]
    Input(#[from] crate::eval::metrics::SweepError),
}

impl Kinded for GpuError {
    fn kind(&self) -> ErrorKind {
        match self {
            GpuError::Input(e) => e.kind(),
            _ => ErrorKind::Device,
        }
    }
}
