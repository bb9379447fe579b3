//! The GPU backend: sweep points evaluated by WGSL compute kernels through wgpu.
//!
//! This module exists to run the per-point work of a sweep (forming S(p),
//! eigenvalues by Francis QR, frequency responses by Hessenberg solves) on any
//! Vulkan/Metal/DX12 adapter, including Mesa's lavapipe on a CPU-only machine,
//! with the same metric definitions and record layout as the CPU reference
//! ([`crate::eval::cpu`]).
//!
//! * [`context`]: [`GpuContext`], the long-lived device, queue, cached pipelines
//!   and reused buffers (setup), and [`GpuContext::evaluate`] (dispatch).
//! * [`shader`]: the embedded `shaders/*.wgsl`, the `//#include` expansion and the
//!   specialisation (precision, sizes) applied when a pipeline is built.
//! * [`upload`]: the flat arrays a kernel reads (system, axes, frequency data) and
//!   the per-dispatch parameter block.
//! * [`math_probe`]: the kernels' hand-written ln, log1p, atan2 and band
//!   increment run on given arguments (for the tests that compare them with
//!   their Rust twins).
//! * [`bench`](mod@bench): a synthetic TRACV-sized system and a throughput benchmark for both
//!   backends.
//!
//! Nothing per point is uploaded except sample parameter vectors: grid points
//! are decoded on the device from the axis descriptors and the global index.
pub mod context;
pub mod math_probe;
pub mod shader;
pub mod upload;

use crate::error::{ErrorKind, Kinded};
pub use crate::eval::precision::Precision;
pub use context::{AdapterSelection, AdapterSummary, GpuContext};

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
