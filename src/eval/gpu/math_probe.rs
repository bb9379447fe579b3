//! The ride kernel's hand-written WGSL math, run on given arguments.
//!
//! This file exists because the kernels write their own ln, log1p and atan2
//! (`shaders/parametric_system.wgsl`, `shaders/modal_form.wgsl`: SPIR-V's
//! GLSL.std.450 `Log` and `Atan2` are 16/32-bit only, so f64 has none) and
//! the closed-form band integrals are only as accurate as these functions and
//! the band increment ΔE built on them. `tests/kernel_math.rs` runs them here,
//! in both precisions, on seeded random and extreme arguments, against their
//! Rust twins (`f64::ln`, `f64::ln_1p`, `f64::atan2`,
//! [`crate::eval::modal::log_increment`]).
//!
//! The probe kernel is the shipped functions' own text, cut out of the
//! embedded shader files by name, behind the same marker lines the kernels
//! are specialised with; one invocation per argument tuple.
use crate::eval::gpu::buffers::to_real_bytes;
use crate::eval::gpu::dispatch::{copy_reals, read_mapped};
use crate::eval::gpu::pipelines::storage_entry;
use crate::eval::gpu::shader::{embedded, specialize, Specialization};
use crate::eval::gpu::GpuContext;
use crate::eval::gpu::{GpuError, Precision};

/// One of the kernels' math functions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MathFn {
    /// `real_ln(a)` → (ln a, 0).
    Ln,
    /// `real_log1p(a)` → (ln(1 + a), 0), a > −1.
    Log1p,
    /// `real_atan2_upper(a, b)` → (atan2(a, b), 0), a > 0.
    Atan2Upper,
    /// `log_increment(a + jb, c, d)` → ΔE (re, im), a > 0, 0 ≤ c < d.
    LogIncrement,
}

impl MathFn {
    fn call(self) -> &'static str {
        match self {
            MathFn::Ln => "out.x = real_ln(a);",
            MathFn::Log1p => "out.x = real_log1p(a);",
            MathFn::Atan2Upper => "out.x = real_atan2_upper(a, b);",
            MathFn::LogIncrement => "out = log_increment(CPLX(a, b), c, d);",
        }
    }
}

/// (file, function) pairs the probe kernel needs, dependencies first.
const FUNCTIONS: &[(&str, &str)] = &[
    ("parametric_system.wgsl", "real_ln"),
    ("modal_form.wgsl", "real_log1p"),
    ("modal_form.wgsl", "real_atan_unit"),
    ("modal_form.wgsl", "real_atan2_upper"),
    ("modal_form.wgsl", "log_increment"),
];

/// Invocations per workgroup of the probe.
const WG: u32 = 64;

/// The text of `fn name(` … the next line holding only `}` in an embedded
/// shader file.
fn function_text(file: &str, name: &str) -> Result<String, String> {
    let src = embedded(file).ok_or_else(|| format!("no embedded shader {file}"))?;
    let start = src
        .find(&format!("\nfn {name}("))
        .ok_or_else(|| format!("{file} has no function {name}"))?
        + 1;
    let end = src[start..]
        .find("\n}\n")
        .ok_or_else(|| format!("{file}: {name} has no closing line"))?;
    Ok(src[start..start + end + 3].to_string())
}

/// The probe kernel's source for `f` in `precision`.
pub fn probe_source(f: MathFn, precision: Precision) -> Result<String, String> {
    let mut src = String::from(
        "alias REAL = f32;\n\
         const N: u32 = 8u;\n\
         const M: u32 = 8u;\n\
         const NA: u32 = 8u;\n\
         const EPS: REAL = REAL(1.1920928955078125e-7);\n\
         const WG: u32 = 64u;\n\
         const HUGE: REAL = REAL(3.0e38);\n\
         alias CPLX = vec2<REAL>;\n\
         @group(0) @binding(0) var<storage, read> args: array<REAL>;\n\
         @group(0) @binding(1) var<storage, read_write> results: array<REAL>;\n",
    );
    for (file, name) in FUNCTIONS {
        src.push_str(&function_text(file, name)?);
        src.push('\n');
    }
    src.push_str(&format!(
        "@compute @workgroup_size(WG)\n\
         fn main(@builtin(global_invocation_id) gid: vec3<u32>) {{\n\
         \x20   let i = gid.x;\n\
         \x20   if (i >= arrayLength(&results) / 2u) {{\n\
         \x20       return;\n\
         \x20   }}\n\
         \x20   let a = args[4u * i];\n\
         \x20   let b = args[4u * i + 1u];\n\
         \x20   let c = args[4u * i + 2u];\n\
         \x20   let d = args[4u * i + 3u];\n\
         \x20   var out = CPLX(REAL(0.0), REAL(0.0));\n\
         \x20   {}\n\
         \x20   results[2u * i] = out.x;\n\
         \x20   results[2u * i + 1u] = out.y;\n\
         }}\n",
        f.call()
    ));
    let spec = Specialization {
        precision,
        n_states: 1,
        n_outputs: 1,
        n_accel: 1,
        workgroup_size: WG,
        program_math: false,
    };
    specialize(&src, &spec)
}

/// `f` of every argument tuple on the context's device, in `precision`
/// (arguments rounded to it; results widened back to f64).
pub fn run_math(
    ctx: &GpuContext,
    precision: Precision,
    f: MathFn,
    args: &[[f64; 4]],
) -> Result<Vec<[f64; 2]>, GpuError> {
    let f64_kernels = precision == Precision::F64;
    let shader_error = |message: String| GpuError::Shader {
        adapter: ctx.adapter_name(),
        kernel: "math probe".to_string(),
        precision,
        message,
    };
    if args.is_empty() {
        return Ok(Vec::new());
    }
    let groups = u32::try_from(args.len().div_ceil(WG as usize))
        .ok()
        .filter(|&g| g <= ctx.limits().max_compute_workgroups_per_dimension)
        .ok_or_else(|| shader_error(format!("{} argument tuples: too many", args.len())))?;
    let source = probe_source(f, precision).map_err(shader_error)?;
    let (device, queue) = ctx.device_and_queue();
    let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("math probe"),
        entries: &[storage_entry(0, true), storage_entry(1, false)],
    });
    let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("math probe"),
        bind_group_layouts: &[Some(&layout)],
        immediate_size: 0,
    });
    let pipeline = ctx
        .compile_pipeline("math probe", source, &pipeline_layout)
        .map_err(shader_error)?;
    let flat: Vec<f64> = args.iter().flatten().copied().collect();
    let (out, err) = ctx.scoped(|| -> Result<Vec<f64>, String> {
        use wgpu::util::DeviceExt;
        use wgpu::BufferUsages as U;
        let arg_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("math probe args"),
            contents: &to_real_bytes(&flat, f64_kernels),
            usage: U::STORAGE,
        });
        let size = (2 * args.len() * if f64_kernels { 8 } else { 4 }) as u64;
        let result_buf = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("math probe results"),
            size,
            usage: U::STORAGE | U::COPY_SRC,
            mapped_at_creation: false,
        });
        let readback = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("math probe readback"),
            size,
            usage: U::MAP_READ | U::COPY_DST,
            mapped_at_creation: false,
        });
        let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("math probe"),
            layout: &layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: arg_buf.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: result_buf.as_entire_binding(),
                },
            ],
        });
        let mut encoder = device.create_command_encoder(&Default::default());
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(groups, 1, 1);
        }
        encoder.copy_buffer_to_buffer(&result_buf, 0, &readback, 0, size);
        queue.submit([encoder.finish()]);
        let mut out = vec![0.0; 2 * args.len()];
        read_mapped(device, &readback, size, |view| {
            copy_reals(view, precision, &mut out)
        })?;
        Ok(out)
    });
    if let Some(message) = err {
        return Err(ctx.device_error(message));
    }
    let out = out.map_err(|m| ctx.device_error(m))?;
    Ok(out.chunks_exact(2).map(|c| [c[0], c[1]]).collect())
}
