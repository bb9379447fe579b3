//! Compute pipelines: the sweep kernels' shared bind group and pipeline
//! layouts, the compilation of a kernel into a pipeline and the cache of
//! compiled pipelines, after cubecl-wgpu's `compute/pipelines.rs`.
//!
//! This file exists because compiling a kernel is the slow step of starting
//! a sweep (seconds on lavapipe): each (kernel, specialisation) pair is
//! compiled once per [`GpuContext`] and reused by every later dispatch.
use crate::eval::gpu::shader::{kernel_source, Kernel, Specialization};
use crate::eval::gpu::{GpuContext, GpuError};

/// A cached pipeline's identity: which kernel, specialised how.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(super) struct PipelineKey {
    pub(super) kernel: Kernel,
    pub(super) spec: Specialization,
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

/// The bind group layout every sweep kernel shares (params uniform; data,
/// index and samples read-only; records read-write) and its pipeline layout.
pub(super) fn create_sweep_layouts(
    device: &wgpu::Device,
) -> (wgpu::BindGroupLayout, wgpu::PipelineLayout) {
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
    (bind_group_layout, pipeline_layout)
}

impl GpuContext {
    /// The pipeline of `kernel` for `spec`, compiled on first use.
    pub(super) fn pipeline(
        &mut self,
        kernel: Kernel,
        spec: Specialization,
    ) -> Result<(), GpuError> {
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

    /// The cached pipeline of `kernel` for `spec`, if [`Self::pipeline`] built it.
    pub(super) fn cached_pipeline(
        &self,
        kernel: Kernel,
        spec: Specialization,
    ) -> Option<&wgpu::ComputePipeline> {
        self.pipelines.get(&PipelineKey { kernel, spec })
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
}
