//! Dispatch: one evaluation as a loop of chunk dispatches on the cached
//! pipelines and reused buffers ([`GpuContext::evaluate`]), after
//! cubecl-wgpu's `compute/server.rs`.
//!
//! This file exists so that a sweep of 10⁹ points is a loop of cheap steps.
//! Per chunk: the parameter block (point count, dispatch width) and the grid's
//! base digits or the sample vectors are written, `closed_loop_eigen` (and, for
//! ride metrics, `frequency_response`) is dispatched on a 2-D grid of
//! workgroups (each dimension ≤ the adapter's limit), the REAL records are
//! copied to a reused readback buffer, mapped, and converted to f64 records
//! with the absence rules of [`crate::eval::metrics`] (NaN for the eigen
//! columns of non-converged points, for `min_damping` without oscillatory
//! eigenvalues, and for the ride columns of points that are not stable).
use crate::eval::gpu::buffers::{to_real_bytes, Buffers, SystemUpload, AXIS_INDEX, MAX_BAND_ACC};
use crate::eval::gpu::shader::{Kernel, Specialization};
use crate::eval::gpu::{GpuContext, GpuError, Precision};
use crate::eval::metrics::MetricSpec;
use crate::eval::metrics::{check_inputs, validate_system, PointSet, RecordLayout};
use crate::family::parametric::ParametricSystem;

/// Points per chunk unless buffer limits demand fewer.
pub const DEFAULT_CHUNK_POINTS: u32 = 1 << 16;

/// One evaluation's inputs, checked and laid out for the kernels.
struct Prepared {
    layout: RecordLayout,
    count: u64,
    upload: SystemUpload,
    precision: Precision,
    /// Whether the frequency-response kernel runs (ride metrics and outputs).
    ride: bool,
    /// The eigen kernel's specialisation.
    eigen_spec: Specialization,
    /// The frequency-response kernel's specialisation.
    freq_spec: Specialization,
}

/// The size of a chunk and the strides it is cut with.
#[derive(Clone, Copy)]
struct Chunking {
    /// Points per chunk.
    chunk: u64,
    /// REALs per point in the records binding (record, then workspace).
    per_point: u64,
    /// Parameters per sample vector.
    n_params: u64,
    /// Invocations per workgroup.
    wg: u64,
    /// Most workgroups per dispatch dimension.
    max_dim: u64,
}

/// What a chunk runs on: the bound buffers and the kernels' pipelines.
struct ChunkTarget<'a> {
    buffers: &'a Buffers,
    bind_group: &'a wgpu::BindGroup,
    eigen: &'a wgpu::ComputePipeline,
    /// The frequency-response pipeline, when ride metrics are asked for.
    freq: Option<&'a wgpu::ComputePipeline>,
}

impl GpuContext {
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
        let Some(prep) = self.prepare(sys, spec, points, precision, out.len())? else {
            return Ok(());
        };
        self.pipeline(Kernel::ClosedLoopEigen, prep.eigen_spec)?;
        if prep.ride {
            self.pipeline(Kernel::FrequencyResponse, prep.freq_spec)?;
        }
        let chunking = self.chunking(sys, &prep, points)?;
        let bind_group = self.upload_system(&prep, points, &chunking)?;
        let Some(buffers) = self.buffers.as_ref() else {
            return Err(self.device_error("buffers were not created".into()));
        };
        let eigen = self
            .cached_pipeline(Kernel::ClosedLoopEigen, prep.eigen_spec)
            .ok_or_else(|| self.device_error("the eigen pipeline was not built".into()))?;
        let freq = self.cached_pipeline(Kernel::FrequencyResponse, prep.freq_spec);
        let target = ChunkTarget {
            buffers,
            bind_group: &bind_group,
            eigen,
            freq: if prep.ride { freq } else { None },
        };

        let stride_us = prep.layout.len();
        let mut done = 0u64;
        while done < prep.count {
            let n = chunking.chunk.min(prep.count - done);
            let dst = &mut out[done as usize * stride_us..(done + n) as usize * stride_us];
            self.run_chunk(&prep, points, &chunking, &target, done, dst)?;
            for rec in dst.chunks_mut(stride_us) {
                apply_absence_rules(&prep.layout, rec);
            }
            done += n;
        }
        Ok(())
    }

    /// Check the inputs (as the CPU backend does), the precision and the band
    /// accumulator limit; lay out the upload and the kernels'
    /// specialisations. `None` when there are no points.
    fn prepare(
        &self,
        sys: &ParametricSystem,
        spec: &MetricSpec,
        points: &PointSet,
        precision: Precision,
        out_len: usize,
    ) -> Result<Option<Prepared>, GpuError> {
        let (layout, count) = check_inputs(sys, spec, points, out_len)?;
        if precision == Precision::F64 && !self.shader_f64 {
            return Err(GpuError::PrecisionUnsupported {
                adapter: self.adapter_name(),
            });
        }
        if count == 0 {
            return Ok(None);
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
        let (ride, eigen_spec, freq_spec) = self.specializations(sys, &layout, spec, precision);
        Ok(Some(Prepared {
            layout,
            count,
            upload,
            precision,
            ride,
            eigen_spec,
            freq_spec,
        }))
    }

    /// Whether the ride kernel runs, and the eigen and frequency-response
    /// kernels' specialisations for `sys` and `spec` in `precision`.
    fn specializations(
        &self,
        sys: &ParametricSystem,
        layout: &RecordLayout,
        spec: &MetricSpec,
        precision: Precision,
    ) -> (bool, Specialization, Specialization) {
        let ride = spec.ride.is_some() && sys.n_outputs > 0;
        let freq_spec = Specialization {
            precision,
            n_states: sys.n_states as u32,
            n_outputs: sys.n_outputs.max(1) as u32,
            n_accel: layout.n_accel.max(1) as u32,
            workgroup_size: self.workgroup_size,
            program_math: sys.programs.uses_math(),
        };
        // The eigen kernel forms A only: it compiles the programs' powers and
        // transcendentals only if A (or a temporary) needs them.
        let eigen_spec = Specialization {
            program_math: sys.programs.uses_math_below(sys.n_states * sys.n_states),
            ..freq_spec
        };
        (ride, eigen_spec, freq_spec)
    }

    /// Compiles (or finds in the cache) the kernels that [`Self::evaluate`]
    /// runs for `sys` and `spec` in `precision`, so that a caller can say
    /// "compiling kernels" while it happens (seconds on a CPU driver) and
    /// nothing compiles inside the first dispatch.
    pub fn compile_kernels(
        &mut self,
        sys: &ParametricSystem,
        spec: &MetricSpec,
        precision: Precision,
    ) -> Result<(), GpuError> {
        if precision == Precision::F64 && !self.shader_f64 {
            return Err(GpuError::PrecisionUnsupported {
                adapter: self.adapter_name(),
            });
        }
        validate_system(sys)?;
        spec.validate(sys)?;
        let layout = RecordLayout::new(sys.n_states, sys.n_outputs, spec);
        let (ride, eigen_spec, freq_spec) = self.specializations(sys, &layout, spec, precision);
        self.pipeline(Kernel::ClosedLoopEigen, eigen_spec)?;
        if ride {
            self.pipeline(Kernel::FrequencyResponse, freq_spec)?;
        }
        Ok(())
    }

    /// The chunk size within the binding, buffer and dispatch limits.
    fn chunking(
        &self,
        sys: &ParametricSystem,
        prep: &Prepared,
        points: &PointSet,
    ) -> Result<Chunking, GpuError> {
        let real = prep.precision.size() as u64;
        // The records binding holds a dispatch's records, then (with ride
        // metrics) each point's workspace; only the records are read back.
        let stride = prep.layout.len() as u64;
        let per_point = stride + u64::from(prep.upload.params.scratch_len);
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
            .min(prep.count);
        if chunk == 0 {
            return Err(GpuError::Unsupported {
                adapter: self.adapter_name(),
                message: format!("a record of {stride} values does not fit a storage binding"),
            });
        }
        Ok(Chunking {
            chunk,
            per_point,
            n_params,
            wg,
            max_dim,
        })
    }

    /// Size the reused buffers for a chunk, write the system's `data` and
    /// `index` arrays and bind every buffer.
    fn upload_system(
        &mut self,
        prep: &Prepared,
        points: &PointSet,
        chunking: &Chunking,
    ) -> Result<wgpu::BindGroup, GpuError> {
        let (upload, precision) = (&prep.upload, prep.precision);
        let real = precision.size() as u64;
        let data_bytes = to_real_bytes(&upload.data, precision == Precision::F64);
        let index_bytes: Vec<u8> = bytemuck::cast_slice(&upload.index).to_vec();
        let samples_bytes = if matches!(points, PointSet::Samples { .. }) {
            chunking.chunk * chunking.n_params * real
        } else {
            16
        };
        self.ensure_buffers(
            data_bytes.len() as u64,
            index_bytes.len() as u64,
            samples_bytes,
            chunking.chunk * chunking.per_point * real,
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
        match err {
            Some(message) => Err(self.device_error(message)),
            None => Ok(bind_group),
        }
    }

    /// Points `done..done + n`: write the chunk's parameters and points,
    /// dispatch the kernels and read the records back into `dst` (as REAL
    /// widened to f64, before the absence rules).
    fn run_chunk(
        &self,
        prep: &Prepared,
        points: &PointSet,
        chunking: &Chunking,
        target: &ChunkTarget,
        done: u64,
        dst: &mut [f64],
    ) -> Result<(), GpuError> {
        let precision = prep.precision;
        let real = precision.size() as u64;
        let n = (dst.len() / prep.layout.len()) as u64;
        let buffers = target.buffers;
        let groups = n.div_ceil(chunking.wg);
        let gx = groups.min(chunking.max_dim);
        let gy = groups.div_ceil(gx);
        let mut params = prep.upload.params;
        params.count = n as u32;
        params.row_width = (gx * chunking.wg) as u32;
        let (result, err) = self.scoped(|| -> Result<(), String> {
            self.queue
                .write_buffer(&buffers.uniform, 0, bytemuck::bytes_of(&params));
            self.write_chunk_points(buffers, points, prep, chunking, done, n);
            let bytes = n * prep.layout.len() as u64 * real;
            self.submit_chunk(target, (gx as u32, gy as u32), bytes);
            read_mapped(&self.device, &buffers.readback, bytes, |view| {
                copy_reals(view, precision, dst)
            })
        });
        if let Some(message) = err {
            return Err(self.device_error(message));
        }
        result.map_err(|m| self.device_error(m))
    }

    /// Write the chunk's points: the grid's base digits of its first point
    /// into the axis descriptors, or its sample vectors.
    fn write_chunk_points(
        &self,
        buffers: &Buffers,
        points: &PointSet,
        prep: &Prepared,
        chunking: &Chunking,
        done: u64,
        n: u64,
    ) {
        let i_axes = prep.upload.params.i_axes;
        match *points {
            PointSet::Grid { axes, first, .. } => {
                let digits = SystemUpload::base_digits(axes, first + done);
                let mut region = Vec::with_capacity(axes.len() * AXIS_INDEX);
                for (a, d) in axes.iter().zip(digits) {
                    region.extend_from_slice(&[a.param as u32, a.steps, u32::from(a.log), d]);
                }
                if !region.is_empty() {
                    self.queue.write_buffer(
                        &buffers.index,
                        u64::from(i_axes) * 4,
                        bytemuck::cast_slice(&region),
                    );
                }
            }
            PointSet::Samples { params: values } => {
                let p = chunking.n_params as usize;
                let start = done as usize * p;
                let slice = &values[start..start + n as usize * p];
                self.queue.write_buffer(
                    &buffers.samples,
                    0,
                    &to_real_bytes(slice, prep.precision == Precision::F64),
                );
            }
        }
    }

    /// Encode the kernels' dispatches on a `groups` grid and the copy of the
    /// first `bytes` of the records to the readback buffer; submit.
    fn submit_chunk(&self, target: &ChunkTarget, (gx, gy): (u32, u32), bytes: u64) {
        let buffers = target.buffers;
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("ridesweep chunk"),
            });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("ridesweep kernels"),
                timestamp_writes: None,
            });
            pass.set_bind_group(0, target.bind_group, &[]);
            pass.set_pipeline(target.eigen);
            pass.dispatch_workgroups(gx, gy, 1);
            if let Some(freq) = target.freq {
                pass.set_pipeline(freq);
                pass.dispatch_workgroups(gx, gy, 1);
            }
        }
        encoder.copy_buffer_to_buffer(&buffers.records, 0, &buffers.readback, 0, bytes);
        self.queue.submit([encoder.finish()]);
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
