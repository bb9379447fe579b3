//! Device setup: which adapter, and the device and queue created on it
//! ([`GpuContext::new`]), after cubecl-wgpu's `device.rs`.
//!
//! This file exists so that the expensive, fallible parts of starting the GPU
//! backend (finding an adapter, creating a device) happen once and are
//! reported as [`GpuError`] values. It also holds [`GpuContext`] itself, the
//! long-lived device, queue, cached pipelines ([`super::pipelines`]) and
//! reused buffers ([`super::buffers`]) that every dispatch
//! ([`super::dispatch`]) runs on, and the error scopes every wgpu call runs
//! in: a device or validation error becomes [`GpuError::Device`] naming the
//! adapter, never a panic.
use crate::eval::gpu::buffers::Buffers;
use crate::eval::gpu::dispatch::DEFAULT_CHUNK_POINTS;
use crate::eval::gpu::pipelines::{create_sweep_layouts, PipelineKey};
use crate::eval::gpu::GpuError;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// Which adapter to use. `WGPU_BACKEND` (e.g. `vulkan`) always restricts the
/// backends searched, and `WGPU_ADAPTER_NAME` keeps only adapters whose name
/// contains it (case-insensitive; [`AdapterSelection::Name`] overrides it).
/// Among the remaining adapters, `Index(i)` takes the i-th in enumeration order
/// (as [`list_adapters`] numbers them when no name filter applies); otherwise
/// the first discrete, integrated, virtual, other, then CPU adapter is taken.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum AdapterSelection {
    /// The best adapter (hardware before CPU).
    #[default]
    Default,
    /// The i-th matching adapter.
    Index(usize),
    /// The first adapter whose name contains this text (case-insensitive).
    Name(String),
}

/// One adapter, as [`list_adapters`] reports it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AdapterSummary {
    pub index: usize,
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
    pub shader_f64: bool,
}

/// Invocations per workgroup (measured best on lavapipe).
pub const DEFAULT_WORKGROUP_SIZE: u32 = 64;

/// Give Mesa's Vulkan drivers the `XDG_RUNTIME_DIR` they complain about
/// ("XDG_RUNTIME_DIR is invalid or not set", on every adapter enumeration)
/// when the environment has none: a private directory
/// `<temp>/ridesweep-runtime-<uid>` (mode 0700), created if needed. Nothing
/// is written there by ridesweep. Call it before any other thread starts
/// (it sets an environment variable): the binary's `main` and the Python
/// module's initialisation do.
pub fn provide_runtime_dir() {
    let usable = std::env::var_os("XDG_RUNTIME_DIR")
        .map(std::path::PathBuf::from)
        .is_some_and(|d| d.is_dir());
    if usable {
        return;
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::{DirBuilderExt, PermissionsExt};
        // SAFETY: getuid has no preconditions and cannot fail.
        let uid = unsafe { libc::getuid() };
        let dir = std::env::temp_dir().join(format!("ridesweep-runtime-{uid}"));
        let _ = std::fs::DirBuilder::new().mode(0o700).create(&dir);
        let private = std::fs::metadata(&dir)
            .is_ok_and(|m| m.is_dir() && m.permissions().mode() & 0o077 == 0);
        if private {
            std::env::set_var("XDG_RUNTIME_DIR", &dir);
        }
    }
}

/// A device, its queue, cached pipelines and reused buffers.
pub struct GpuContext {
    // Kept alive for the adapter and device.
    pub(super) _instance: wgpu::Instance,
    pub(super) adapter: wgpu::Adapter,
    pub(super) info: wgpu::AdapterInfo,
    pub(super) device: wgpu::Device,
    pub(super) queue: wgpu::Queue,
    pub(super) limits: wgpu::Limits,
    pub(super) shader_f64: bool,
    pub(super) bind_group_layout: wgpu::BindGroupLayout,
    pub(super) pipeline_layout: wgpu::PipelineLayout,
    pub(super) pipelines: HashMap<PipelineKey, wgpu::ComputePipeline>,
    pub(super) buffers: Option<Buffers>,
    pub(super) uncaptured: Arc<Mutex<Vec<String>>>,
    pub(super) workgroup_size: u32,
    pub(super) chunk_points: u32,
}

fn device_type_name(t: wgpu::DeviceType) -> &'static str {
    match t {
        wgpu::DeviceType::DiscreteGpu => "discrete GPU",
        wgpu::DeviceType::IntegratedGpu => "integrated GPU",
        wgpu::DeviceType::VirtualGpu => "virtual GPU",
        wgpu::DeviceType::Cpu => "CPU",
        wgpu::DeviceType::Other => "other",
    }
}

fn device_rank(t: wgpu::DeviceType) -> u32 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    }
}

/// Backends from `WGPU_BACKEND` (comma list, parsed by wgpu), else all.
///
/// The variables are read with `std::env` rather than wgpu's `from_env`
/// helpers: the crate builds wgpu without its `std` feature, which turns those
/// helpers into no-ops, and `wgpu::util::initialize_adapter_from_env` panics
/// when no adapter matches the name.
fn env_backends() -> wgpu::Backends {
    std::env::var("WGPU_BACKEND")
        .ok()
        .map(|s| wgpu::Backends::from_comma_list(&s))
        .filter(|b| !b.is_empty())
        .unwrap_or(wgpu::Backends::all())
}

fn make_instance() -> (wgpu::Instance, wgpu::Backends) {
    let backends = env_backends();
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = backends;
    (wgpu::Instance::new(desc), backends)
}

fn name_filter(selection: &AdapterSelection) -> Option<String> {
    match selection {
        AdapterSelection::Name(n) => Some(n.clone()),
        _ => std::env::var("WGPU_ADAPTER_NAME").ok(),
    }
    .map(|s| s.to_lowercase())
    .filter(|s| !s.is_empty())
}

/// Adapters visible under `WGPU_BACKEND` (all backends if unset), in
/// enumeration order (the order `AdapterSelection::Index` counts in when no
/// name filter applies).
pub fn list_adapters() -> Vec<AdapterSummary> {
    let (instance, backends) = make_instance();
    pollster::block_on(instance.enumerate_adapters(backends))
        .iter()
        .enumerate()
        .map(|(index, a)| {
            let info = a.get_info();
            AdapterSummary {
                index,
                name: info.name.clone(),
                backend: format!("{:?}", info.backend),
                device_type: device_type_name(info.device_type).to_string(),
                driver: format!("{} {}", info.driver, info.driver_info),
                shader_f64: a.features().contains(wgpu::Features::SHADER_F64),
            }
        })
        .collect()
}

/// Enumerate the adapters of `instance` and take the one `selection` names
/// (name filter, then index or best device type).
fn select_adapter(
    instance: &wgpu::Instance,
    backends: wgpu::Backends,
    selection: AdapterSelection,
) -> Result<wgpu::Adapter, GpuError> {
    let adapters = pollster::block_on(instance.enumerate_adapters(backends));
    let filter = name_filter(&selection);
    let index = match selection {
        AdapterSelection::Index(i) => Some(i),
        _ => None,
    };
    let mut candidates: Vec<wgpu::Adapter> = adapters
        .into_iter()
        .filter(|a| {
            filter
                .as_ref()
                .is_none_or(|f| a.get_info().name.to_lowercase().contains(f))
        })
        .collect();
    let wanted = || {
        format!(
            "backends {backends:?}{}{}",
            filter
                .as_ref()
                .map(|f| format!(", name containing '{f}'"))
                .unwrap_or_default(),
            index.map(|i| format!(", index {i}")).unwrap_or_default()
        )
    };
    match index {
        Some(i) if i < candidates.len() => Ok(candidates.swap_remove(i)),
        Some(_) => Err(GpuError::NoAdapter { wanted: wanted() }),
        None => {
            let best = candidates
                .iter()
                .enumerate()
                .min_by_key(|(k, a)| (device_rank(a.get_info().device_type), *k))
                .map(|(k, _)| k)
                .ok_or_else(|| GpuError::NoAdapter { wanted: wanted() })?;
            Ok(candidates.swap_remove(best))
        }
    }
}

/// Create the device and queue on `adapter`, with `SHADER_F64` when the
/// adapter has it and the adapter's full limits.
fn create_device(
    adapter: &wgpu::Adapter,
    adapter_name: &str,
    limits: &wgpu::Limits,
    shader_f64: bool,
) -> Result<(wgpu::Device, wgpu::Queue), GpuError> {
    let features = if shader_f64 {
        wgpu::Features::SHADER_F64
    } else {
        wgpu::Features::empty()
    };
    pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("ridesweep"),
        required_features: features,
        required_limits: limits.clone(),
        ..Default::default()
    }))
    .map_err(|e| GpuError::RequestDevice {
        adapter: adapter_name.to_string(),
        message: e.to_string(),
    })
}

/// Install an uncaptured-error handler on `device` that records the messages
/// (read by [`GpuContext::scoped`]).
fn record_uncaptured_errors(device: &wgpu::Device) -> Arc<Mutex<Vec<String>>> {
    let uncaptured = Arc::new(Mutex::new(Vec::new()));
    let sink = Arc::clone(&uncaptured);
    device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
        if let Ok(mut v) = sink.lock() {
            v.push(e.to_string());
        }
    }));
    uncaptured
}

impl GpuContext {
    /// Find an adapter, create a device (with `SHADER_F64` when the adapter has
    /// it, and the adapter's full limits) and the shared bind group layout.
    /// Kernels are compiled on first use and cached.
    pub fn new(selection: AdapterSelection) -> Result<GpuContext, GpuError> {
        let (instance, backends) = make_instance();
        let adapter = select_adapter(&instance, backends, selection)?;
        let info = adapter.get_info();
        let adapter_name = format!("{} ({:?})", info.name, info.backend);
        let shader_f64 = adapter.features().contains(wgpu::Features::SHADER_F64);
        let limits = adapter.limits();
        let (device, queue) = create_device(&adapter, &adapter_name, &limits, shader_f64)?;
        let uncaptured = record_uncaptured_errors(&device);
        let (bind_group_layout, pipeline_layout) = create_sweep_layouts(&device);
        Ok(GpuContext {
            _instance: instance,
            adapter,
            info,
            device,
            queue,
            limits,
            shader_f64,
            bind_group_layout,
            pipeline_layout,
            pipelines: HashMap::new(),
            buffers: None,
            uncaptured,
            workgroup_size: DEFAULT_WORKGROUP_SIZE,
            chunk_points: DEFAULT_CHUNK_POINTS,
        })
    }

    /// Destroy the device, as a lost device would be: every later call on
    /// this context fails with a device error. For fault-injection tests
    /// (`run::FAULT_DEVICE_LOST_AFTER`).
    pub fn destroy_device(&self) {
        self.device.destroy();
    }

    /// "name (backend)", as used in error messages.
    pub fn adapter_name(&self) -> String {
        format!("{} ({:?})", self.info.name, self.info.backend)
    }

    /// Full adapter information.
    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.info
    }

    /// The adapter's limits (the device was created with all of them).
    pub fn limits(&self) -> &wgpu::Limits {
        &self.limits
    }

    /// Whether f64 kernels can run.
    pub fn supports_f64(&self) -> bool {
        self.shader_f64
    }

    /// Whether the adapter is a software renderer on the CPU (llvmpipe,
    /// SwiftShader, WARP): `--backend auto` prefers the nalgebra path there.
    pub fn is_software(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }

    /// Invocations per workgroup (1..=the adapter's limit); pipelines are rebuilt.
    pub fn set_workgroup_size(&mut self, size: u32) {
        let max = self
            .limits
            .max_compute_invocations_per_workgroup
            .min(self.limits.max_compute_workgroup_size_x)
            .max(1);
        self.workgroup_size = size.clamp(1, max);
    }

    /// Points per chunk (an upper bound; buffer limits may impose fewer).
    pub fn set_chunk_points(&mut self, points: u32) {
        self.chunk_points = points.max(1);
    }

    /// Run `f` inside out-of-memory, validation and internal error scopes and
    /// return the first error any of them (or the uncaptured handler) caught.
    pub(crate) fn scoped<T>(&self, f: impl FnOnce() -> T) -> (T, Option<String>) {
        let internal = self.device.push_error_scope(wgpu::ErrorFilter::Internal);
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let value = f();
        let e_val = pollster::block_on(validation.pop());
        let e_oom = pollster::block_on(oom.pop());
        let e_int = pollster::block_on(internal.pop());
        let mut message = e_val.or(e_oom).or(e_int).map(|e| e.to_string());
        if message.is_none() {
            if let Ok(mut v) = self.uncaptured.lock() {
                if !v.is_empty() {
                    message = Some(v.join("; "));
                    v.clear();
                }
            }
        }
        (value, message)
    }

    /// A [`GpuError::Device`] naming this adapter.
    pub(crate) fn device_error(&self, message: String) -> GpuError {
        GpuError::Device {
            adapter: self.adapter_name(),
            message,
        }
    }

    /// The device and queue, for kernels with their own pipeline (`vertices`).
    pub(crate) fn device_and_queue(&self) -> (&wgpu::Device, &wgpu::Queue) {
        (&self.device, &self.queue)
    }

    /// The adapter (for callers that want to inspect features).
    pub fn adapter(&self) -> &wgpu::Adapter {
        &self.adapter
    }
}
