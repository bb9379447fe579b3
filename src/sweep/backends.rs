//! Opening the backends a run asked for: the GPU (one adapter, a given index,
//! or every GPU of the host), the CPU reference, or the GPU with a fallback to
//! the CPU; and the precision, refused where an adapter cannot give it. The
//! commands (`sweep`, `bench`, `worst-case`) only name what they want.
use crate::error::Error;

use crate::eval::gpu::device::list_adapters;
use crate::eval::gpu::{AdapterSelection, GpuContext, GpuError};
use crate::eval::precision::Precision;
use crate::sweep::run::Backend;

/// Which backend to open.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BackendChoice {
    /// The GPU if an adapter exists, else the CPU (with a note).
    Auto,
    /// wgpu compute shaders; an error if no adapter exists.
    Gpu,
    /// The nalgebra reference path in f64.
    Cpu,
}

/// Which precision the GPU runs in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PrecisionChoice {
    /// f64 where every adapter has SHADER_F64, else f32.
    Auto,
    F32,
    F64,
}

/// Which adapter(s).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AdapterChoice {
    /// The first suitable adapter.
    Default,
    /// The adapter of this index among those `WGPU_ADAPTER_NAME` keeps.
    Index(usize),
    /// Every GPU of this host (chunks are shared among them).
    All,
}

/// What a command asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BackendRequest {
    pub backend: BackendChoice,
    pub precision: PrecisionChoice,
    pub adapter: AdapterChoice,
}

/// The opened backends (one, or one per GPU for [`AdapterChoice::All`], all in
/// one precision), and the notes worth telling the user (a fallback to the
/// CPU, an adapter skipped).
pub struct OpenedBackends {
    pub backends: Vec<Backend>,
    pub notes: Vec<String>,
}

/// The precision a GPU backend runs in, given whether its adapters all have
/// SHADER_F64; `refusal` is the message when f64 was asked for and is not there.
fn gpu_precision(
    choice: PrecisionChoice,
    has_f64: bool,
    refusal: impl FnOnce() -> String,
) -> Result<Precision, Error> {
    match choice {
        PrecisionChoice::F32 => Ok(Precision::F32),
        PrecisionChoice::F64 if !has_f64 => Err(Error::device(anyhow::anyhow!(refusal()))),
        PrecisionChoice::F64 => Ok(Precision::F64),
        PrecisionChoice::Auto if has_f64 => Ok(Precision::F64),
        PrecisionChoice::Auto => Ok(Precision::F32),
    }
}

const CPU_FALLBACK: &str = "falling back to the CPU backend (nalgebra, f64)";

/// The note of `--backend auto` on a host whose only adapter, `adapter`, is a
/// software renderer on the CPU.
pub fn software_adapter_note(adapter: &str) -> String {
    format!(
        "the only GPU adapter, {adapter}, is a software renderer on the CPU: --backend auto runs the CPU backend (nalgebra, f64) instead; --backend gpu uses the adapter"
    )
}

/// Open one backend: the CPU, or the default or given GPU adapter.
pub fn open_backend(
    choice: BackendChoice,
    precision: PrecisionChoice,
    adapter: Option<usize>,
    notes: &mut Vec<String>,
) -> Result<Backend, Error> {
    if choice == BackendChoice::Cpu {
        return Ok(Backend::Cpu);
    }
    let selection = match adapter {
        Some(i) => AdapterSelection::Index(i),
        None => AdapterSelection::Default,
    };
    match GpuContext::new(selection) {
        Ok(ctx) if choice == BackendChoice::Auto && adapter.is_none() && ctx.is_software() => {
            notes.push(software_adapter_note(&ctx.adapter_name()));
            Ok(Backend::Cpu)
        }
        Ok(ctx) => {
            let precision = gpu_precision(precision, ctx.supports_f64(), || {
                format!(
                    "adapter `{}` has no SHADER_F64: use --precision f32 or --backend cpu",
                    ctx.adapter_name()
                )
            })?;
            Ok(Backend::Gpu {
                ctx: Box::new(ctx),
                precision,
            })
        }
        Err(GpuError::NoAdapter { .. }) if adapter.is_some() => {
            Err(Error::bad_input(anyhow::anyhow!(
                "--adapter {}: no such adapter; {}",
                adapter.unwrap_or_default(),
                available_adapters()
            )))
        }
        Err(e @ GpuError::NoAdapter { .. }) if choice == BackendChoice::Auto => {
            notes.push(format!("{e}; {CPU_FALLBACK}"));
            Ok(Backend::Cpu)
        }
        Err(e) => Err(Error::from(e)),
    }
}

/// The adapters `--adapter INDEX` counts, for a message: "the adapters are
/// 0: NAME (BACKEND, TYPE), ..." or "there is no adapter".
pub fn available_adapters() -> String {
    // `--adapter` counts among the adapters WGPU_ADAPTER_NAME keeps.
    let filter = std::env::var("WGPU_ADAPTER_NAME")
        .ok()
        .map(|f| f.to_lowercase())
        .filter(|f| !f.is_empty());
    let names: Vec<String> = list_adapters()
        .into_iter()
        .filter(|a| {
            filter
                .as_ref()
                .is_none_or(|f| a.name.to_lowercase().contains(f))
        })
        .enumerate()
        .map(|(i, a)| format!("{i}: {} ({}, {})", a.name, a.backend, a.device_type))
        .collect();
    let scope = match &filter {
        Some(f) => format!(" (those whose name contains `{f}`, WGPU_ADAPTER_NAME)"),
        None => String::new(),
    };
    if names.is_empty() {
        format!("there is no adapter{scope}: use --backend cpu")
    } else {
        format!(
            "the adapters{scope} are {}; or use --backend cpu",
            names.join(", ")
        )
    }
}

/// Every GPU of this host for `--adapter all`: the adapters of the first
/// hardware adapter's API (a GPU seen through Vulkan and DX12 counts once), CPU
/// adapters such as lavapipe only when there is nothing else and the backend
/// is `gpu` (`auto` runs the CPU path then). One precision
/// for all of them.
fn open_all(
    choice: BackendChoice,
    precision: PrecisionChoice,
    notes: &mut Vec<String>,
) -> Result<Vec<Backend>, Error> {
    let mut ctxs: Vec<GpuContext> = Vec::new();
    for i in 0..64 {
        match GpuContext::new(AdapterSelection::Index(i)) {
            Ok(ctx) => ctxs.push(ctx),
            Err(GpuError::NoAdapter { .. }) => break,
            Err(e) => notes.push(format!("adapter {i} skipped: {e}")),
        }
    }
    if ctxs.iter().any(|c| !c.is_software()) {
        ctxs.retain(|c| !c.is_software());
    } else if choice == BackendChoice::Auto {
        if let Some(c) = ctxs.first() {
            notes.push(software_adapter_note(&c.adapter_name()));
            return Ok(vec![Backend::Cpu]);
        }
    }
    if let Some(api) = ctxs.first().map(|c| c.adapter_info().backend) {
        ctxs.retain(|c| c.adapter_info().backend == api);
    }
    if ctxs.is_empty() {
        if choice == BackendChoice::Auto {
            notes.push(format!("no GPU adapter found; {CPU_FALLBACK}"));
            return Ok(vec![Backend::Cpu]);
        }
        return Err(Error::device(anyhow::anyhow!(
            "no GPU adapter found for --adapter all"
        )));
    }
    let all_f64 = ctxs.iter().all(|c| c.supports_f64());
    let precision = gpu_precision(precision, all_f64, || {
        "not every adapter has SHADER_F64: use --precision f32, one --adapter INDEX, or --backend cpu".into()
    })?;
    Ok(ctxs
        .into_iter()
        .map(|ctx| Backend::Gpu {
            ctx: Box::new(ctx),
            precision,
        })
        .collect())
}

/// The backends `request` asks for: one, or every GPU for `--adapter all`.
pub fn open_backends(request: BackendRequest) -> Result<OpenedBackends, Error> {
    let mut notes = Vec::new();
    let (choice, precision) = (request.backend, request.precision);
    let backends = match request.adapter {
        AdapterChoice::All if choice != BackendChoice::Cpu => {
            open_all(choice, precision, &mut notes)?
        }
        AdapterChoice::Index(i) => vec![open_backend(choice, precision, Some(i), &mut notes)?],
        _ => vec![open_backend(choice, precision, None, &mut notes)?],
    };
    Ok(OpenedBackends { backends, notes })
}
