//! Device setup ([`GpuContext::new`]) separated from dispatch
//! ([`GpuContext::evaluate`]), after wgpu's `hello_compute` example.
//!
//! This file exists so that the expensive, fallible parts (finding an adapter,
//! creating a device, compiling kernels) happen once and are reported as
//! [`GpuError`] values, and so that a sweep of 10⁹ points is a loop of cheap
//! chunk dispatches on cached pipelines and reused buffers.
//!
//! Per chunk: the parameter block (point count, dispatch width) and the grid's
//! base digits or the sample vectors are written, `closed_loop_eigen` (and, for
//! ride metrics, `frequency_response`) is dispatched on a 2-D grid of
//! workgroups (each dimension ≤ the adapter's limit), the REAL records are
//! copied to a reused readback buffer, mapped, and converted to f64 records
//! with the absence rules of [`crate::eval::metrics`] (NaN for the eigen
//! columns of non-converged points, for `min_damping` without oscillatory
//! eigenvalues, and for the ride columns of points that are not stable).
//!
//! Every wgpu call runs inside validation / out-of-memory / internal error
//! scopes, and an uncaptured-error handler records anything else: a device or
//! validation error becomes [`GpuError::Device`] naming the adapter, never a
//! panic.
use crate::eval::gpu::shader::{kernel_source, Kernel, Specialization};
use crate::eval::gpu::upload::{to_real_bytes, Params, SystemUpload, AXIS_INDEX, MAX_BAND_ACC};
use crate::eval::gpu::{GpuError, Precision};
use crate::eval::metrics::MetricSpec;
use crate::eval::metrics::{check_inputs, PointSet, RecordLayout};
use crate::family::parametric::ParametricSystem;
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

/// Points per chunk unless buffer limits demand fewer.
pub const DEFAULT_CHUNK_POINTS: u32 = 1 << 16;
/// Invocations per workgroup (measured best on lavapipe; see bench.rs).
pub const DEFAULT_WORKGROUP_SIZE: u32 = 64;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
struct PipelineKey {
    kernel: Kernel,
    spec: Specialization,
}

/// Reused device buffers (grown on demand, never shrunk).
struct Buffers {
    uniform: wgpu::Buffer,
    data: wgpu::Buffer,
    index: wgpu::Buffer,
    samples: wgpu::Buffer,
    records: wgpu::Buffer,
    readback: wgpu::Buffer,
}

/// A device, its queue, cached pipelines and reused buffers.
pub struct GpuContext {
    // Kept alive for the adapter and device.
    _instance: wgpu::Instance,
    adapter: wgpu::Adapter,
    info: wgpu::AdapterInfo,
    device: wgpu::Device,
    queue: wgpu::Queue,
    limits: wgpu::Limits,
    shader_f64: bool,
    bind_group_layout: wgpu::BindGroupLayout,
    pipeline_layout: wgpu::PipelineLayout,
    pipelines: HashMap<PipelineKey, wgpu::ComputePipeline>,
    buffers: Option<Buffers>,
    uncaptured: Arc<Mutex<Vec<String>>>,
    workgroup_size: u32,
    chunk_points: u32,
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

impl GpuContext {
    /// Find an adapter, create a device (with `SHADER_F64` when the adapter has
    /// it, and the adapter's full limits) and the shared bind group layout.
    /// Kernels are compiled on first use and cached.
    pub fn new(selection: AdapterSelection) -> Result<GpuContext, GpuError> {
        let (instance, backends) = make_instance();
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
        let adapter = match index {
            Some(i) if i < candidates.len() => candidates.swap_remove(i),
            Some(_) => return Err(GpuError::NoAdapter { wanted: wanted() }),
            None => {
                let best = candidates
                    .iter()
                    .enumerate()
                    .min_by_key(|(k, a)| (device_rank(a.get_info().device_type), *k))
                    .map(|(k, _)| k)
                    .ok_or_else(|| GpuError::NoAdapter { wanted: wanted() })?;
                candidates.swap_remove(best)
            }
        };
        let info = adapter.get_info();
        let adapter_name = format!("{} ({:?})", info.name, info.backend);
        let shader_f64 = adapter.features().contains(wgpu::Features::SHADER_F64);
        let limits = adapter.limits();
        let features = if shader_f64 {
            wgpu::Features::SHADER_F64
        } else {
            wgpu::Features::empty()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("ridesweep"),
            required_features: features,
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .map_err(|e| GpuError::RequestDevice {
            adapter: adapter_name.clone(),
            message: e.to_string(),
        })?;
        let uncaptured = Arc::new(Mutex::new(Vec::new()));
        {
            let sink = Arc::clone(&uncaptured);
            device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
                if let Ok(mut v) = sink.lock() {
                    v.push(e.to_string());
                }
            }));
        }
        let bind_group_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("ridesweep sweep bindings"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                storage_entry(1, true),
                storage_entry(2, true),
                storage_entry(3, true),
                storage_entry(4, false),
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("ridesweep sweep pipeline layout"),
            bind_group_layouts: &[Some(&bind_group_layout)],
            immediate_size: 0,
        });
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

    /// "name (backend)", as used in error messages.
    /// Destroy the device, as a lost device would be: every later call on
    /// this context fails with a device error. For fault-injection tests
    /// (`run::FAULT_DEVICE_LOST_AFTER`).
    pub fn destroy_device(&self) {
        self.device.destroy();
    }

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

    pub(crate) fn device_error(&self, message: String) -> GpuError {
        GpuError::Device {
            adapter: self.adapter_name(),
            message,
        }
    }

    /// The pipeline of `kernel` for `spec`, compiled on first use.
    fn pipeline(&mut self, kernel: Kernel, spec: Specialization) -> Result<(), GpuError> {
        let key = PipelineKey { kernel, spec };
        if self.pipelines.contains_key(&key) {
            return Ok(());
        }
        let shader_error = |message: String| GpuError::Shader {
            adapter: self.adapter_name(),
            kernel: kernel.file_name().to_string(),
            precision: spec.precision,
            message,
        };
        let source = kernel_source(kernel, &spec).map_err(shader_error)?;
        let pipeline = self
            .compile_pipeline(kernel.file_name(), source, &self.pipeline_layout)
            .map_err(shader_error)?;
        self.pipelines.insert(key, pipeline);
        Ok(())
    }

    /// Compile the WGSL `source` (entry point `main`) into a compute pipeline
    /// with `layout`, inside the error scopes: the sweep kernels and certify's
    /// vertex kernel (`robust::certify_gpu`) are built here.
    pub(crate) fn compile_pipeline(
        &self,
        label: &str,
        source: String,
        layout: &wgpu::PipelineLayout,
    ) -> Result<wgpu::ComputePipeline, String> {
        let (pipeline, err) = self.scoped(|| {
            let desc = wgpu::ShaderModuleDescriptor {
                label: Some(label),
                source: wgpu::ShaderSource::Wgsl(source.into()),
            };
            // Bounds checks stay on; loop bounding is off. With it, naga adds
            // a second exit (a 64-bit iteration counter) to every loop, the
            // driver can no longer compute trip counts, nothing is unrolled
            // and every matrix access becomes a per-lane gather.
            // SAFETY: every loop in shaders/*.wgsl terminates: `for` loops run
            // to constants, to uniform counts (vars, terms, axes, frequencies,
            // bands, free axes capped at 20) or to per-entry ranges of
            // host-built offset tables; the balancing loops are capped (20
            // sweeps, 64 halvings); the QR loop either deflates (the window end
            // `hi` strictly decreases) or increments `iter`, which is capped by
            // `max_iter`; the job search of subbox_vertices.wgsl halves
            // `hi − lo` every step.
            let checks = wgpu::ShaderRuntimeChecks {
                force_loop_bounding: false,
                ..wgpu::ShaderRuntimeChecks::checked()
            };
            let module = unsafe { self.device.create_shader_module_trusted(desc, checks) };
            self.device
                .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(label),
                    layout: Some(layout),
                    module: &module,
                    entry_point: Some("main"),
                    compilation_options: Default::default(),
                    cache: None,
                })
        });
        match err {
            Some(message) => Err(message),
            None => Ok(pipeline),
        }
    }

    /// Make sure every reused buffer holds at least the given sizes (bytes).
    fn ensure_buffers(&mut self, data: u64, index: u64, samples: u64, records: u64) {
        let round = |v: u64| v.max(16).next_multiple_of(256);
        let (data, index, samples, records) =
            (round(data), round(index), round(samples), round(records));
        let fits = self.buffers.as_ref().is_some_and(|b| {
            b.data.size() >= data
                && b.index.size() >= index
                && b.samples.size() >= samples
                && b.records.size() >= records
        });
        if fits {
            return;
        }
        let old = self.buffers.take();
        let size_of = |b: &Option<Buffers>, f: fn(&Buffers) -> u64| b.as_ref().map_or(0, f);
        let data = data.max(size_of(&old, |b| b.data.size()));
        let index = index.max(size_of(&old, |b| b.index.size()));
        let samples = samples.max(size_of(&old, |b| b.samples.size()));
        let records = records.max(size_of(&old, |b| b.records.size()));
        let make = |label: &str, size: u64, usage: wgpu::BufferUsages| {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage,
                mapped_at_creation: false,
            })
        };
        use wgpu::BufferUsages as U;
        self.buffers = Some(Buffers {
            uniform: make(
                "params",
                std::mem::size_of::<Params>() as u64,
                U::UNIFORM | U::COPY_DST,
            ),
            data: make("system data", data, U::STORAGE | U::COPY_DST),
            index: make("system index", index, U::STORAGE | U::COPY_DST),
            samples: make("samples", samples, U::STORAGE | U::COPY_DST),
            records: make("records", records, U::STORAGE | U::COPY_SRC),
            readback: make("readback", records, U::MAP_READ | U::COPY_DST),
        });
    }

    /// Evaluate `spec` at every point of `points` in `precision`, writing
    /// `count × layout.len()` f64 values to `out` in the same [`RecordLayout`]
    /// as [`crate::eval::cpu::evaluate_cpu`].
    pub fn evaluate(
        &mut self,
        sys: &ParametricSystem,
        spec: &MetricSpec,
        points: &PointSet,
        precision: Precision,
        out: &mut [f64],
    ) -> Result<(), GpuError> {
        let (layout, count) = check_inputs(sys, spec, points, out.len())?;
        if precision == Precision::F64 && !self.shader_f64 {
            return Err(GpuError::PrecisionUnsupported {
                adapter: self.adapter_name(),
            });
        }
        if count == 0 {
            return Ok(());
        }
        let upload = SystemUpload::new(sys, spec, &layout, points, precision == Precision::F64);
        let n_accel = layout.n_accel.max(1);
        if layout.iso_margin.is_some() && upload.n_judged * n_accel > MAX_BAND_ACC {
            return Err(GpuError::Unsupported {
                adapter: self.adapter_name(),
                message: format!(
                    "{} judged bands × {n_accel} accel outputs exceed {MAX_BAND_ACC} accumulators",
                    upload.n_judged
                ),
            });
        }
        let ride = spec.ride.is_some() && sys.n_outputs > 0;
        let specialization = Specialization {
            precision,
            n_states: sys.n_states as u32,
            n_outputs: sys.n_outputs.max(1) as u32,
            n_accel: n_accel as u32,
            workgroup_size: self.workgroup_size,
            program_math: sys.programs.uses_math(),
        };
        // The eigen kernel forms A only: it compiles the programs' powers and
        // transcendentals only if A (or a temporary) needs them.
        let eigen_specialization = Specialization {
            program_math: sys.programs.uses_math_below(sys.n_states * sys.n_states),
            ..specialization
        };
        self.pipeline(Kernel::ClosedLoopEigen, eigen_specialization)?;
        if ride {
            self.pipeline(Kernel::FrequencyResponse, specialization)?;
        }

        // Chunk size within the binding and buffer limits.
        let real = precision.size() as u64;
        // The records binding holds a dispatch's records, then (with ride
        // metrics) each point's workspace; only the records are read back.
        let stride = layout.len() as u64;
        let per_point = stride + u64::from(upload.params.scratch_len);
        let n_params = sys.vars.len() as u64;
        let max_binding = self
            .limits
            .max_storage_buffer_binding_size
            .min(self.limits.max_buffer_size);
        let by_records = max_binding / (per_point * real);
        let by_samples = if matches!(points, PointSet::Samples { .. }) {
            max_binding / (n_params.max(1) * real)
        } else {
            u64::MAX
        };
        let wg = u64::from(self.workgroup_size);
        let max_dim = u64::from(self.limits.max_compute_workgroups_per_dimension.max(1));
        let by_dispatch = max_dim * max_dim * wg;
        let chunk = u64::from(self.chunk_points)
            .min(by_records)
            .min(by_samples)
            .min(by_dispatch)
            .min(count);
        if chunk == 0 {
            return Err(GpuError::Unsupported {
                adapter: self.adapter_name(),
                message: format!("a record of {stride} values does not fit a storage binding"),
            });
        }
        let data_bytes = to_real_bytes(&upload.data, precision == Precision::F64);
        let index_bytes: Vec<u8> = bytemuck::cast_slice(&upload.index).to_vec();
        let samples_bytes = if matches!(points, PointSet::Samples { .. }) {
            chunk * n_params * real
        } else {
            16
        };
        self.ensure_buffers(
            data_bytes.len() as u64,
            index_bytes.len() as u64,
            samples_bytes,
            chunk * per_point * real,
        );
        let Some(buffers) = self.buffers.as_ref() else {
            return Err(self.device_error("buffers were not created".into()));
        };
        let (bind_group, err) = self.scoped(|| {
            self.queue.write_buffer(&buffers.data, 0, &data_bytes);
            self.queue.write_buffer(&buffers.index, 0, &index_bytes);
            self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("ridesweep sweep bind group"),
                layout: &self.bind_group_layout,
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: buffers.uniform.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: buffers.data.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 2,
                        resource: buffers.index.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 3,
                        resource: buffers.samples.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 4,
                        resource: buffers.records.as_entire_binding(),
                    },
                ],
            })
        });
        if let Some(message) = err {
            return Err(self.device_error(message));
        }
        let eigen = &self.pipelines[&PipelineKey {
            kernel: Kernel::ClosedLoopEigen,
            spec: eigen_specialization,
        }];
        let freq = self.pipelines.get(&PipelineKey {
            kernel: Kernel::FrequencyResponse,
            spec: specialization,
        });
        let freq = if ride { freq } else { None };

        let stride_us = layout.len();
        let mut done = 0u64;
        while done < count {
            let n = chunk.min(count - done);
            let groups = n.div_ceil(wg);
            let gx = groups.min(max_dim);
            let gy = groups.div_ceil(gx);
            let mut params = upload.params;
            params.count = n as u32;
            params.row_width = (gx * wg) as u32;
            let (result, err) = self.scoped(|| -> Result<(), String> {
                self.queue
                    .write_buffer(&buffers.uniform, 0, bytemuck::bytes_of(&params));
                match *points {
                    PointSet::Grid { axes, first, .. } => {
                        let digits = SystemUpload::base_digits(axes, first + done);
                        let mut region = Vec::with_capacity(axes.len() * AXIS_INDEX);
                        for (a, d) in axes.iter().zip(digits) {
                            region.extend_from_slice(&[
                                a.param as u32,
                                a.steps,
                                u32::from(a.log),
                                d,
                            ]);
                        }
                        if !region.is_empty() {
                            self.queue.write_buffer(
                                &buffers.index,
                                u64::from(params.i_axes) * 4,
                                bytemuck::cast_slice(&region),
                            );
                        }
                    }
                    PointSet::Samples { params: values } => {
                        let p = n_params as usize;
                        let start = done as usize * p;
                        let slice = &values[start..start + n as usize * p];
                        self.queue.write_buffer(
                            &buffers.samples,
                            0,
                            &to_real_bytes(slice, precision == Precision::F64),
                        );
                    }
                }
                let bytes = n * stride * real;
                let mut encoder =
                    self.device
                        .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                            label: Some("ridesweep chunk"),
                        });
                {
                    let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                        label: Some("ridesweep kernels"),
                        timestamp_writes: None,
                    });
                    pass.set_bind_group(0, &bind_group, &[]);
                    pass.set_pipeline(eigen);
                    pass.dispatch_workgroups(gx as u32, gy as u32, 1);
                    if let Some(freq) = freq {
                        pass.set_pipeline(freq);
                        pass.dispatch_workgroups(gx as u32, gy as u32, 1);
                    }
                }
                encoder.copy_buffer_to_buffer(&buffers.records, 0, &buffers.readback, 0, bytes);
                self.queue.submit([encoder.finish()]);
                let dst = &mut out[done as usize * stride_us..(done + n) as usize * stride_us];
                read_mapped(&self.device, &buffers.readback, bytes, |view| {
                    copy_reals(view, precision, dst)
                })
            });
            if let Some(message) = err {
                return Err(self.device_error(message));
            }
            result.map_err(|m| self.device_error(m))?;
            let dst = &mut out[done as usize * stride_us..(done + n) as usize * stride_us];
            for rec in dst.chunks_mut(stride_us) {
                apply_absence_rules(&layout, rec);
            }
            done += n;
        }
        Ok(())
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

/// A compute-stage storage-buffer entry of a bind group layout.
pub(crate) fn storage_entry(binding: u32, read_only: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

/// Maps the first `bytes` of `buffer` (a MAP_READ buffer the submitted work
/// has copied into), waits for the device and hands the mapped bytes to
/// `read`. The buffer is unmapped on every path (a pending or failed map is
/// cancelled), so that the next readback can map it again.
pub(crate) fn read_mapped<T>(
    device: &wgpu::Device,
    buffer: &wgpu::Buffer,
    bytes: u64,
    read: impl FnOnce(&[u8]) -> Result<T, String>,
) -> Result<T, String> {
    let slice = buffer.slice(0..bytes);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    let result = (|| {
        device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| format!("waiting for the device: {e}"))?;
        rx.try_recv()
            .map_err(|_| "the readback buffer was not mapped after the wait".to_string())?
            .map_err(|e| format!("mapping the readback buffer: {e}"))?;
        let view = slice
            .get_mapped_range()
            .map_err(|e| format!("reading the readback buffer: {e:?}"))?;
        read(&view)
    })();
    buffer.unmap();
    result
}

/// Kernel reals (`precision`) from read-back bytes into `dst`, widened to f64.
pub(crate) fn copy_reals(
    bytes: &[u8],
    precision: Precision,
    dst: &mut [f64],
) -> Result<(), String> {
    let bad = |e| format!("readback has an unexpected size or alignment: {e:?}");
    match precision {
        Precision::F32 => {
            let src: &[f32] = bytemuck::try_cast_slice(bytes).map_err(bad)?;
            for (d, s) in dst.iter_mut().zip(src) {
                *d = f64::from(*s);
            }
        }
        Precision::F64 => {
            let src: &[f64] = bytemuck::try_cast_slice(bytes).map_err(bad)?;
            dst.copy_from_slice(src);
        }
    }
    Ok(())
}

/// The kernels write sentinels, not NaN: turn them into the record of
/// [`crate::eval::metrics`]. Non-converged → eigen columns NaN; min_damping
/// sentinel 2.0 → NaN; not stable, or rms_0 < 0 (output rows not finite, or
/// the Lyapunov solve failed) → ride columns NaN (never written by the GPU);
/// iso_margin or wk_rms < 0 (the quadrature reached its limits) → NaN.
fn apply_absence_rules(layout: &RecordLayout, rec: &mut [f64]) {
    let converged = rec[RecordLayout::CONVERGED] != 0.0;
    let stable = rec[RecordLayout::STABLE] != 0.0;
    rec[RecordLayout::CONVERGED] = if converged { 1.0 } else { 0.0 };
    rec[RecordLayout::STABLE] = if stable && converged { 1.0 } else { 0.0 };
    if !converged {
        rec[RecordLayout::SPECTRAL_ABSCISSA] = f64::NAN;
        rec[RecordLayout::MIN_DAMPING] = f64::NAN;
        if let Some(off) = layout.eigenvalues {
            rec[off..off + 2 * layout.n_states].fill(f64::NAN);
        }
    } else if rec[RecordLayout::MIN_DAMPING] > 1.5 {
        rec[RecordLayout::MIN_DAMPING] = f64::NAN;
    }
    let ride_ok = layout.rms.is_none_or(|off| rec[off] >= 0.0);
    if !(stable && converged && ride_ok) {
        if let Some(start) = layout.ride_start() {
            rec[start..].fill(f64::NAN);
        }
        return;
    }
    for off in [layout.iso_margin, layout.wk_rms].into_iter().flatten() {
        for v in &mut rec[off..off + layout.n_accel] {
            if *v < 0.0 {
                *v = f64::NAN;
            }
        }
    }
}
