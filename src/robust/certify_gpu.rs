//! certify's vertex checks on the GPU (the sweeper's device setup, its own
//! pipeline): `shaders/subbox_vertices.wgsl`, one
//! invocation per (sub-box, vertex), f64 only. The CPU twin and the statement of
//! the test are in [`crate::robust::subbox`]; `tests/certify.rs` compares the two
//! on seeded random systems and boxes.
//!
//! Per batch the host uploads the expansion (Ā, coefficients, z̄, variable maps,
//! terms), and per sub-box its lo, hi, P and free axes: the sub-box data the
//! test needs, no per-vertex matrices. The result per sub-box is the smallest
//! failing vertex index (atomicMin), or `u32::MAX` when every vertex passed.
use crate::eval::gpu::dispatch::read_mapped;
use crate::eval::gpu::shader::{kernel_source, Kernel, Specialization};
use crate::eval::gpu::{AdapterSelection, GpuContext, GpuError, Precision};
use crate::robust::certify::VertexBackend;
use crate::robust::subbox::{CertSystem, VertexJob, MAX_FREE_AXES, PIVOT_MAX};
use crate::robust::RobustError;
use crate::sweep::run::RunError;

/// Invocations per workgroup.
const WG: u32 = 64;
/// u32 values per job in the index buffer (first vertex, free count, 20 axes).
const JOB_INDEX: usize = 22;
/// Most invocations per dispatch.
const MAX_DISPATCH: u64 = 1 << 22;

/// The uniform block (must match `struct Params` in the kernel).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct VertexParams {
    n_jobs: u32,
    n_vars: u32,
    n_terms: u32,
    total: u32,
    base: u32,
    row_width: u32,
    d_centre: u32,
    d_consts: u32,
    d_jobs: u32,
    i_terms: u32,
    i_per_entry: u32,
    i_jobs: u32,
}

/// The GPU vertex backend: a device with f64 and the kernel's pipelines (one per
/// state count).
pub struct GpuVertices {
    ctx: GpuContext,
    layout: wgpu::BindGroupLayout,
    pipelines: std::collections::HashMap<usize, wgpu::ComputePipeline>,
}

impl GpuVertices {
    /// Whether the adapter is a software renderer on the CPU.
    pub fn is_software(&self) -> bool {
        self.ctx.is_software()
    }

    /// Open the best adapter (`WGPU_ADAPTER_NAME` and `WGPU_BACKEND` apply);
    /// refused when it has no f64.
    pub fn open() -> Result<GpuVertices, GpuError> {
        let ctx = GpuContext::new(AdapterSelection::Default)?;
        if !ctx.supports_f64() {
            return Err(GpuError::PrecisionUnsupported {
                adapter: ctx.adapter_name(),
            });
        }
        let (device, _) = ctx.device_and_queue();
        let entry = |binding: u32, ty: wgpu::BufferBindingType| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty,
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        use wgpu::BufferBindingType as B;
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("certify vertices"),
            entries: &[
                entry(0, B::Uniform),
                entry(1, B::Storage { read_only: true }),
                entry(2, B::Storage { read_only: true }),
                entry(3, B::Storage { read_only: false }),
            ],
        });
        Ok(GpuVertices {
            ctx,
            layout,
            pipelines: Default::default(),
        })
    }

    /// "name (backend)".
    pub fn adapter_name(&self) -> String {
        self.ctx.adapter_name()
    }

    fn pipeline(&mut self, n: usize) -> Result<(), GpuError> {
        if self.pipelines.contains_key(&n) {
            return Ok(());
        }
        let spec = Specialization {
            precision: Precision::F64,
            n_states: n as u32,
            n_outputs: 1,
            n_accel: 1,
            workgroup_size: WG,
            program_math: false,
        };
        let name = Kernel::SubboxVertices.file_name();
        let shader_error = |message: String| GpuError::Shader {
            adapter: self.ctx.adapter_name(),
            kernel: name.to_string(),
            precision: Precision::F64,
            message,
        };
        let source = kernel_source(Kernel::SubboxVertices, &spec).map_err(shader_error)?;
        let (device, _) = self.ctx.device_and_queue();
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("certify vertices"),
            bind_group_layouts: &[Some(&self.layout)],
            immediate_size: 0,
        });
        let pipeline = self
            .ctx
            .compile_pipeline(name, source, &layout)
            .map_err(shader_error)?;
        self.pipelines.insert(n, pipeline);
        Ok(())
    }

    /// The first failing vertex of every job (module doc).
    pub fn first_failing_vertices(
        &mut self,
        sys: &CertSystem,
        jobs: &[VertexJob],
    ) -> Result<Vec<Option<u64>>, GpuError> {
        if jobs.is_empty() {
            return Ok(Vec::new());
        }
        let n = sys.n;
        let mut batch = pack_batch(sys, jobs).map_err(|message| GpuError::Unsupported {
            adapter: self.ctx.adapter_name(),
            message,
        })?;
        self.pipeline(n)?;
        let pipeline = &self.pipelines[&n];
        let (device, queue) = self.ctx.device_and_queue();
        let max_dim = u64::from(self.ctx.limits().max_compute_workgroups_per_dimension);
        let (out, err) = self.ctx.scoped(|| {
            let buffers = BatchBuffers::upload(device, &self.layout, &batch, jobs.len());
            dispatch(device, queue, pipeline, &buffers, &mut batch, max_dim);
            buffers.read_back(device, queue)
        });
        if let Some(message) = err {
            return Err(self.ctx.device_error(message));
        }
        let out = out.map_err(|m| self.ctx.device_error(m))?;
        Ok(out
            .into_iter()
            .map(|v| (v != u32::MAX).then_some(u64::from(v)))
            .collect())
    }
}

/// A batch packed for the kernel: the data (f64) and index (u32) arrays, the
/// uniform block, and the vertex count.
struct PackedBatch {
    data: Vec<f64>,
    index: Vec<u32>,
    params: VertexParams,
    total: u64,
}

/// Pack the expansion and the jobs into the kernel's arrays (module doc); the
/// message says why the batch does not fit.
fn pack_batch(sys: &CertSystem, jobs: &[VertexJob]) -> Result<PackedBatch, String> {
    let nn = sys.n * sys.n;
    let nv = sys.vars.len();
    let mut data: Vec<f64> = sys.nominal.clone();
    data.extend(sys.terms.iter().map(|t| t.coef));
    let d_centre = data.len();
    data.extend(sys.vars.iter().map(|v| v.1));
    let d_consts = data.len();
    data.extend([sys.model_tol, 1e-280, PIVOT_MAX]);
    let d_jobs = data.len();
    let mut index: Vec<u32> = sys
        .vars
        .iter()
        .map(|v| u32::from(v.0 == crate::family::parametric::VarMap::Reciprocal))
        .collect();
    let i_terms = index.len();
    for t in &sys.terms {
        index.extend([t.entry, t.vars as u32, (t.vars >> 32) as u32]);
    }
    let i_per_entry = index.len();
    index.extend(&sys.rounding_count);
    let i_jobs = index.len();
    let mut total = 0u64;
    for job in jobs {
        let free = job.bx.free_axes();
        if free.len() > MAX_FREE_AXES {
            return Err(format!("{} free axes", free.len()));
        }
        data.extend(&job.bx.lo);
        data.extend(&job.bx.hi);
        data.extend(&job.p);
        let mut entry = [0u32; JOB_INDEX];
        entry[0] = u32::try_from(total)
            .map_err(|_| String::from("more than 2^32 vertices in one batch"))?;
        entry[1] = free.len() as u32;
        for (j, &k) in free.iter().enumerate() {
            entry[2 + j] = k as u32;
        }
        index.extend(entry);
        total += 1u64 << free.len();
    }
    if total > u64::from(u32::MAX) {
        return Err("more than 2^32 vertices in one batch".into());
    }
    debug_assert_eq!(data.len(), d_jobs + jobs.len() * (2 * nv + nn));
    let params = VertexParams {
        n_jobs: jobs.len() as u32,
        n_vars: nv as u32,
        n_terms: sys.terms.len() as u32,
        total: total as u32,
        d_centre: d_centre as u32,
        d_consts: d_consts as u32,
        d_jobs: d_jobs as u32,
        i_terms: i_terms as u32,
        i_per_entry: i_per_entry as u32,
        i_jobs: i_jobs as u32,
        ..VertexParams::default()
    };
    Ok(PackedBatch {
        data,
        index,
        params,
        total,
    })
}

/// A batch's device buffers and its bind group.
struct BatchBuffers {
    /// The arrays, held for the bind group's lifetime.
    _data: wgpu::Buffer,
    _index: wgpu::Buffer,
    result: wgpu::Buffer,
    readback: wgpu::Buffer,
    uniform: wgpu::Buffer,
    bind: wgpu::BindGroup,
    /// Bytes of the result (one u32 per job).
    size: u64,
}

impl BatchBuffers {
    /// Upload the arrays, the result initialised to `u32::MAX` per job, and bind them.
    fn upload(
        device: &wgpu::Device,
        layout: &wgpu::BindGroupLayout,
        batch: &PackedBatch,
        n_jobs: usize,
    ) -> BatchBuffers {
        use wgpu::util::DeviceExt;
        use wgpu::BufferUsages as U;
        let make = |label: &str, bytes: &[u8], usage: wgpu::BufferUsages| {
            device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytes,
                usage,
            })
        };
        let data_buf = make(
            "certify data",
            bytemuck::cast_slice(&batch.data),
            U::STORAGE,
        );
        let index_buf = make(
            "certify index",
            bytemuck::cast_slice(&batch.index),
            U::STORAGE,
        );
        let init = vec![u32::MAX; n_jobs];
        let result = make(
            "certify result",
            bytemuck::cast_slice(&init),
            U::STORAGE | U::COPY_SRC,
        );
        let size = (n_jobs * 4) as u64;
        let readback = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("certify readback"),
            size,
            usage: U::MAP_READ | U::COPY_DST,
            mapped_at_creation: false,
        });
        let uniform = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("certify params"),
            size: std::mem::size_of::<VertexParams>() as u64,
            usage: U::UNIFORM | U::COPY_DST,
            mapped_at_creation: false,
        });
        let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("certify vertices"),
            layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: uniform.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: data_buf.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: index_buf.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 3,
                    resource: result.as_entire_binding(),
                },
            ],
        });
        BatchBuffers {
            _data: data_buf,
            _index: index_buf,
            result,
            readback,
            uniform,
            bind,
            size,
        }
    }

    /// Copy the result to the readback buffer and read it.
    fn read_back(&self, device: &wgpu::Device, queue: &wgpu::Queue) -> Result<Vec<u32>, String> {
        let mut encoder = device.create_command_encoder(&Default::default());
        encoder.copy_buffer_to_buffer(&self.result, 0, &self.readback, 0, self.size);
        queue.submit([encoder.finish()]);
        read_mapped(device, &self.readback, self.size, |view| {
            bytemuck::try_cast_slice::<u8, u32>(view)
                .map(<[u32]>::to_vec)
                .map_err(|e| format!("readback has an unexpected size or alignment: {e:?}"))
        })
    }
}

/// Run the kernel over every (sub-box, vertex) of the batch, at most
/// `MAX_DISPATCH` invocations a dispatch.
fn dispatch(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    pipeline: &wgpu::ComputePipeline,
    buffers: &BatchBuffers,
    batch: &mut PackedBatch,
    max_dim: u64,
) {
    let total = batch.total;
    let mut base = 0u64;
    while base < total {
        let count = MAX_DISPATCH.min(total - base);
        let groups = count.div_ceil(u64::from(WG));
        let gx = groups.min(max_dim);
        let gy = groups.div_ceil(gx);
        batch.params.base = base as u32;
        batch.params.row_width = (gx * u64::from(WG)) as u32;
        queue.write_buffer(&buffers.uniform, 0, bytemuck::bytes_of(&batch.params));
        let mut encoder = device.create_command_encoder(&Default::default());
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, &buffers.bind, &[]);
            pass.dispatch_workgroups(gx as u32, gy as u32, 1);
        }
        queue.submit([encoder.finish()]);
        base += count;
    }
}

impl VertexBackend for GpuVertices {
    fn check(
        &mut self,
        sys: &CertSystem,
        jobs: &[VertexJob],
    ) -> Result<Vec<Option<u64>>, RobustError> {
        // Jobs whose vertices would exceed one batch's u32 count go in pieces.
        let mut out = Vec::with_capacity(jobs.len());
        let mut start = 0;
        while start < jobs.len() {
            let mut end = start;
            let mut total = 0u64;
            while end < jobs.len() {
                let v = 1u64 << jobs[end].bx.free_axes().len();
                if end > start && total + v > 1 << 30 {
                    break;
                }
                total += v;
                end += 1;
            }
            out.extend(
                self.first_failing_vertices(sys, &jobs[start..end])
                    .map_err(|e| RobustError::Run(RunError::Gpu(e)))?,
            );
            start = end;
        }
        Ok(out)
    }
    fn name(&self) -> String {
        format!("gpu f64 ({})", self.adapter_name())
    }
    fn prepare(
        &mut self,
        sys: &CertSystem,
        compiling: &mut dyn FnMut(),
    ) -> Result<(), RobustError> {
        if self.pipelines.contains_key(&sys.n) {
            return Ok(());
        }
        compiling();
        self.pipeline(sys.n)
            .map_err(|e| RobustError::Run(RunError::Gpu(e)))
    }
}

/// The vertex backend of `certify --backend auto|gpu|cpu`, for the binary and
/// the Python package alike: `auto` takes the GPU kernel on an f64 hardware
/// adapter and the CPU twin otherwise (a software adapter or none; `notes`
/// says why), `gpu` takes whatever f64 adapter there is or fails.
pub fn open_vertex_backend(
    choice: crate::sweep::backends::BackendChoice,
    notes: &mut Vec<String>,
) -> Result<Box<dyn VertexBackend>, RobustError> {
    use crate::robust::certify::CpuVertices;
    use crate::sweep::backends::{software_adapter_note, BackendChoice};
    match (choice, GpuVertices::open()) {
        (BackendChoice::Cpu, _) => Ok(Box::new(CpuVertices)),
        (BackendChoice::Auto, Ok(g)) if g.is_software() => {
            notes.push(software_adapter_note(&g.adapter_name()));
            Ok(Box::new(CpuVertices))
        }
        (_, Ok(g)) => Ok(Box::new(g)),
        (BackendChoice::Auto, Err(e)) => {
            notes.push(format!("no f64 GPU adapter ({e}); using the CPU twin"));
            Ok(Box::new(CpuVertices))
        }
        (BackendChoice::Gpu, Err(e)) => Err(RobustError::Run(RunError::Gpu(e))),
    }
}
