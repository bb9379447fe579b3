//! The byte-level contract with the shaders and the device buffers that
//! carry it, after cubecl-wgpu's `compute/storage.rs`.
//!
//! This file exists to keep that contract in one place: [`Params`] mirrors the
//! `Params` uniform of `shaders/parametric_system.wgsl` field for field, and
//! [`SystemUpload`] lays out the `data` (REAL) and `index` (u32) storage
//! arrays whose offsets it records in the parameter block. Everything is per
//! system and per metric spec; per chunk only the point count, the grid's
//! base digits (or the sample vectors) change. The reused device buffers
//! (`Buffers`) are grown on demand and never shrunk, so that a long sweep
//! allocates nothing per chunk.
use crate::eval::gpu::GpuContext;
use crate::eval::metrics::{GridAxis, MetricSpec, PointSet, RecordLayout, RideSpec};
use crate::eval::modal::weighting_partial_fractions;
use crate::eval::ride::peak_iterations;
use crate::family::parametric::{ParametricSystem, VarMap};

/// Values per axis in `data`: lo, hi, then q^(2^b) for b < 32.
pub const AXIS_DATA: usize = 34;
/// u32 per axis in `index`: param, steps, log, base digit.
pub const AXIS_INDEX: usize = 4;
/// Most band accumulators a frequency-response invocation holds
/// (judged bands × accel outputs); `MAX_BAND_ACC` in the shader.
pub const MAX_BAND_ACC: usize = 256;

/// The uniform parameter block (must match `struct Params` in WGSL).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    pub count: u32,
    pub row_width: u32,
    pub mode: u32,
    pub n_vars: u32,
    pub n_terms: u32,
    pub n_axes: u32,
    /// Record length (the layout's columns).
    pub stride: u32,
    pub max_iter: u32,
    pub flags: u32,
    pub eig_off: u32,
    /// Per-point workspace length (REAL) after the dispatch's records (see
    /// [`scratch_len`]).
    pub scratch_len: u32,
    pub n_seg: u32,
    pub n_judged: u32,
    pub rms_off: u32,
    pub peak_off: u32,
    pub peak_freq_off: u32,
    pub iso_off: u32,
    pub wk_off: u32,
    pub n_tiers: u32,
    pub n_wk: u32,
    pub n_extra_poles: u32,
    pub peak_iters: u32,
    /// N(N+1)/2 as a run-time count: loops bounded by it stay loops (Mesa
    /// unrolls constant-count loops, and an unrolled elimination takes
    /// minutes to compile).
    pub n_lyap: u32,
    /// NA as a run-time count, for the same reason (the peak refinement).
    pub n_accel: u32,
    pub d_nominal: u32,
    pub d_noise: u32,
    pub d_centre: u32,
    pub d_coef: u32,
    pub d_axis: u32,
    pub d_grid_nominal: u32,
    /// Per segment: lo, hi (Hz).
    pub d_seg: u32,
    /// Per output: psd_scale·π/omega_scale (mean square per unit c X cᵀ).
    pub d_ms_scale: u32,
    pub d_psd_scale: u32,
    pub d_limit: u32,
    /// Per tier: α_n² (squared semi-major axis threshold; `ride::min_alpha_sq`).
    pub d_tier_alpha_sq: u32,
    /// Weighting biquads, 6 values each (coefficients of (jf)^k).
    pub d_wk: u32,
    /// Extra poles (the weighting's), (|Re|, |Im|) Hz each.
    pub d_extra_poles: u32,
    /// omega_scale, peak range lo, peak range hi, weighted-rms unit factor.
    pub d_consts: u32,
    pub i_varmap: u32,
    pub i_terms: u32,
    pub i_axes: u32,
    /// Per segment: band index (0xFFFF = none) | weighted << 16 | peak << 17.
    pub i_seg: u32,
    /// Per tier: n, data offset of its nodes (its weights follow them).
    pub i_tiers: u32,
    /// Expression programs: count, (target, first op, op count) per program
    /// in `index`, the operations in `index`, their constants in `data`.
    pub n_programs: u32,
    pub i_programs: u32,
    pub i_ops: u32,
    pub d_prog_consts: u32,
    /// The weighting's poles in partial fractions ([`FLAG_WK_POLES`]):
    /// count, and per pole Re λ, Im λ, pair (0/1), Re and Im of its residue
    /// (in s of ω̃ = omega_scale·f).
    pub n_wpoles: u32,
    pub d_wpoles: u32,
    /// Per judged band: lo, hi (Hz).
    pub d_band_edges: u32,
    pub pad4: u32,
}

/// Per-point workspace of the ride kernels (see [`Params::scratch_len`]):
/// 2N eigenvalues, the Lyapunov matrix (NL²) and right-hand side (NL), then
/// the balanced A (N²), d (N) and C (M·N) the Lyapunov equation is built from.
pub fn scratch_len(n_states: usize, n_outputs: usize) -> usize {
    let nl = n_states * (n_states + 1) / 2;
    2 * n_states + nl * nl + nl + n_states * n_states + n_states + n_outputs.max(1) * n_states
}

/// Flags bit: write eigenvalue columns.
pub const FLAG_EIGENVALUES: u32 = 1;
/// Flags bit: accel outputs exist (peak columns).
pub const FLAG_ACCEL: u32 = 2;
/// Flags bit: judged bands exist (iso columns).
pub const FLAG_ISO: u32 = 4;
/// Flags bit: the eigen kernel writes the scratch eigenvalues (ride on).
pub const FLAG_SCRATCH: u32 = 8;
/// Flags bit: weighted-rms columns exist.
pub const FLAG_WK: u32 = 16;
/// Flags bit: the weighting's partial fractions are uploaded (the kernel
/// may take W_k in closed form).
pub const FLAG_WK_POLES: u32 = 32;
/// Segment code: no band.
pub const SEG_NO_BAND: u32 = 0xFFFF;
/// Segment code bits.
pub const SEG_WEIGHTED: u32 = 1 << 16;
pub const SEG_PEAK: u32 = 1 << 17;

/// The storage arrays of one evaluation, in f64 (converted to the kernel
/// precision on upload), and the parameter block without per-chunk fields.
#[derive(Clone, Debug)]
pub struct SystemUpload {
    pub data: Vec<f64>,
    pub index: Vec<u32>,
    pub params: Params,
    /// Number of judged bands (limit > 0).
    pub n_judged: usize,
}

fn off(v: usize) -> u32 {
    v as u32
}

impl SystemUpload {
    /// Lay out `sys`, the grid axes (if any) and the ride data of `spec`.
    /// Inputs must already have passed `metrics::check_inputs`.
    pub fn new(
        sys: &ParametricSystem,
        spec: &MetricSpec,
        layout: &RecordLayout,
        points: &PointSet,
        precision_f64: bool,
    ) -> SystemUpload {
        let mut u = SystemUpload {
            data: Vec::new(),
            index: Vec::new(),
            params: Params {
                n_vars: off(sys.vars.len()),
                n_terms: off(sys.terms.len()),
                max_iter: spec.max_qr_iterations,
                ..Params::default()
            },
            n_judged: 0,
        };
        u.push_expansion(sys);
        u.push_programs(sys);
        u.push_axes(points);
        u.set_record_offsets(spec, layout);
        if let Some(ride) = &spec.ride {
            u.set_ride_offsets(sys, layout, precision_f64);
            u.push_segments(ride);
            u.push_output_scales_and_bands(ride);
            u.push_quadrature(ride);
            u.push_weighting_and_consts(ride);
        }
        u.pad_bindings();
        u
    }

    /// The expansion of S(p): nominal values, noise, variable centres and
    /// maps, term coefficients and terms.
    fn push_expansion(&mut self, sys: &ParametricSystem) {
        let (data, index, p) = (&mut self.data, &mut self.index, &mut self.params);
        p.d_nominal = off(data.len());
        data.extend_from_slice(&sys.nominal);
        p.d_noise = off(data.len());
        data.extend_from_slice(&sys.noise);
        p.d_centre = off(data.len());
        data.extend(sys.vars.iter().map(|v| v.1));
        p.d_coef = off(data.len());
        data.extend(sys.terms.iter().map(|t| t.coef));
        p.i_varmap = off(index.len());
        index.extend(sys.vars.iter().map(|v| match v.0 {
            VarMap::Identity => 0,
            VarMap::Reciprocal => 1,
        }));
        p.i_terms = off(index.len());
        for t in &sys.terms {
            // The variable set as two words: bits 0–31, then 32–63.
            index.extend_from_slice(&[t.entry, t.vars as u32, (t.vars >> 32) as u32]);
        }
    }

    /// The expression programs: entries and operations in `index`, constants
    /// in `data`.
    fn push_programs(&mut self, sys: &ParametricSystem) {
        let (data, index, p) = (&mut self.data, &mut self.index, &mut self.params);
        let progs = &sys.programs;
        p.n_programs = off(progs.entries.len());
        p.i_programs = off(index.len());
        for e in &progs.entries {
            index.extend_from_slice(&[e.target, e.start, e.len]);
        }
        p.i_ops = off(index.len());
        index.extend_from_slice(&progs.ops);
        p.d_prog_consts = off(data.len());
        data.extend_from_slice(&progs.consts);
    }

    /// The point mode, the grid axes' descriptors and powers, and the grid's
    /// nominal parameter vector (none for samples).
    fn push_axes(&mut self, points: &PointSet) {
        let (data, index, p) = (&mut self.data, &mut self.index, &mut self.params);
        let (axes, grid_nominal): (&[GridAxis], &[f64]) = match *points {
            PointSet::Grid { axes, nominal, .. } => (axes, nominal),
            PointSet::Samples { .. } => (&[], &[]),
        };
        p.mode = if matches!(points, PointSet::Grid { .. }) {
            0
        } else {
            1
        };
        p.n_axes = off(axes.len());
        p.d_axis = off(data.len());
        for a in axes {
            data.push(a.lo);
            data.push(a.hi);
            // q^(2^b), q = (hi/lo)^(1/(s−1)), each power directly (no repeated
            // squaring, which doubles the relative error per step).
            let span = f64::from(a.steps.max(2) - 1);
            for b in 0..(AXIS_DATA - 2) as i32 {
                let v = if a.log {
                    (a.hi / a.lo).powf(2f64.powi(b) / span)
                } else {
                    1.0
                };
                data.push(if v.is_finite() { v } else { f64::MAX });
            }
        }
        p.i_axes = off(index.len());
        for a in axes {
            index.extend_from_slice(&[a.param as u32, a.steps, u32::from(a.log), 0]);
        }
        p.d_grid_nominal = off(data.len());
        data.extend_from_slice(grid_nominal);
    }

    /// The eigenvalue flag and the record's stride and eigenvalue offset.
    fn set_record_offsets(&mut self, spec: &MetricSpec, layout: &RecordLayout) {
        let p = &mut self.params;
        p.flags = if spec.eigenvalues {
            FLAG_EIGENVALUES
        } else {
            0
        };
        p.eig_off = layout.eigenvalues.map_or(0, off);
        p.stride = off(layout.len());
    }

    /// The ride kernel's sizes, flags and record offsets.
    fn set_ride_offsets(
        &mut self,
        sys: &ParametricSystem,
        layout: &RecordLayout,
        f64_kernels: bool,
    ) {
        let p = &mut self.params;
        p.scratch_len = off(scratch_len(sys.n_states, sys.n_outputs));
        p.n_lyap = off(sys.n_states * (sys.n_states + 1) / 2);
        p.n_accel = off(layout.n_accel);
        p.flags |= FLAG_SCRATCH;
        p.rms_off = layout.rms.map_or(0, off);
        p.peak_off = layout.peak_psd.map_or(0, off);
        p.peak_freq_off = layout.peak_freq_hz.map_or(0, off);
        p.iso_off = layout.iso_margin.map_or(0, off);
        p.wk_off = layout.wk_rms.map_or(0, off);
        if layout.n_accel > 0 {
            p.flags |= FLAG_ACCEL;
        }
        if layout.iso_margin.is_some() {
            p.flags |= FLAG_ISO;
        }
        if layout.wk_rms.is_some() {
            p.flags |= FLAG_WK;
        }
        p.peak_iters = peak_iterations(f64_kernels);
    }

    /// The frequency segments: edges in `data`, band and role codes in `index`.
    fn push_segments(&mut self, ride: &RideSpec) {
        let (data, index, p) = (&mut self.data, &mut self.index, &mut self.params);
        p.n_seg = off(ride.segments.len());
        p.d_seg = off(data.len());
        for sgm in &ride.segments {
            data.push(sgm.lo_hz);
            data.push(sgm.hi_hz);
        }
        p.i_seg = off(index.len());
        for sgm in &ride.segments {
            let band = sgm.band.map_or(SEG_NO_BAND, off);
            let w = if sgm.weighted { SEG_WEIGHTED } else { 0 };
            let pk = if sgm.peak { SEG_PEAK } else { 0 };
            index.push(band | w | pk);
        }
    }

    /// Per output: mean-square and PSD scales; per judged band: limit and edges.
    fn push_output_scales_and_bands(&mut self, ride: &RideSpec) {
        let (data, p) = (&mut self.data, &mut self.params);
        p.d_ms_scale = off(data.len());
        data.extend((0..ride.psd_scale.len()).map(|i| ride.mean_square_scale(i)));
        p.d_psd_scale = off(data.len());
        data.extend_from_slice(&ride.psd_scale);
        self.n_judged = ride.n_bands();
        p.n_judged = off(self.n_judged);
        p.d_limit = off(data.len());
        data.extend(ride.bands.iter().map(|b| b.2));
        p.d_band_edges = off(data.len());
        for b in &ride.bands {
            data.push(b.0);
            data.push(b.1);
        }
    }

    /// Quadrature tiers: thresholds, then each tier's nodes and weights; the
    /// peak-search rule's one tier after them (index n_tiers, not counted in it).
    fn push_quadrature(&mut self, ride: &RideSpec) {
        let (data, index, p) = (&mut self.data, &mut self.index, &mut self.params);
        let rule = &ride.rule;
        let peak = &ride.peak_rule;
        let (peak_n, peak_alpha, peak_start) = peak.tiers[0];
        p.n_tiers = off(rule.tiers.len());
        p.d_tier_alpha_sq = off(data.len());
        data.extend(rule.tiers.iter().map(|t| t.1 * t.1));
        data.push(peak_alpha * peak_alpha);
        p.i_tiers = off(index.len());
        let tables = rule
            .tiers
            .iter()
            .map(|&(n, _, start)| (rule, n, start))
            .chain(std::iter::once((peak, peak_n, peak_start)));
        for (r, n, start) in tables {
            index.push(off(n));
            index.push(off(data.len()));
            data.extend_from_slice(&r.nodes[start..start + n]);
            data.extend_from_slice(&r.weights[start..start + n]);
        }
    }

    /// The weighting (biquads, extra poles, partial fractions when they
    /// exist), then the constants block (omega scale, peak range, unit
    /// factor, weighting range).
    fn push_weighting_and_consts(&mut self, ride: &RideSpec) {
        let (data, p) = (&mut self.data, &mut self.params);
        p.d_wk = off(data.len());
        p.d_extra_poles = off(data.len());
        let mut unit = 0.0;
        let mut w_range = (0.0, 0.0);
        if let Some(w) = &ride.weighted {
            p.n_wk = off(w.biquads.len());
            for q in &w.biquads {
                data.extend_from_slice(q);
            }
            p.d_extra_poles = off(data.len());
            p.n_extra_poles = off(w.poles_hz.len());
            for &(re, im) in &w.poles_hz {
                data.push(re);
                data.push(im);
            }
            unit = w.unit_factor;
            w_range = (w.lo_hz, w.hi_hz);
            if let Some(poles) = weighting_partial_fractions(w, ride.omega_scale) {
                p.flags |= FLAG_WK_POLES;
                p.n_wpoles = off(poles.len());
                p.d_wpoles = off(data.len());
                for (pole, res) in poles {
                    data.extend_from_slice(&[
                        pole.lambda.re,
                        pole.lambda.im,
                        f64::from(u8::from(pole.pair)),
                        res.re,
                        res.im,
                    ]);
                }
            }
        }
        p.d_consts = off(data.len());
        data.extend_from_slice(&[
            ride.omega_scale,
            ride.peak_range_hz.0,
            ride.peak_range_hz.1,
            unit,
            w_range.0,
            w_range.1,
        ]);
    }

    /// Pad `data` and `index` to 4 entries: storage bindings may not be empty.
    fn pad_bindings(&mut self) {
        while self.data.len() < 4 {
            self.data.push(0.0);
        }
        while self.index.len() < 4 {
            self.index.push(0);
        }
    }

    /// Mixed-radix digits (axis 0 fastest) of global grid index `first`.
    pub fn base_digits(axes: &[GridAxis], first: u64) -> Vec<u32> {
        let mut rest = first;
        axes.iter()
            .map(|a| {
                let s = u64::from(a.steps.max(1));
                let d = (rest % s) as u32;
                rest /= s;
                d
            })
            .collect()
    }
}

/// Convert f64 values to the kernel's REAL type, as bytes.
pub fn to_real_bytes(values: &[f64], f64_kernels: bool) -> Vec<u8> {
    if f64_kernels {
        bytemuck::cast_slice(values).to_vec()
    } else {
        let v: Vec<f32> = values.iter().map(|&x| x as f32).collect();
        bytemuck::cast_slice(&v).to_vec()
    }
}

/// Reused device buffers (grown on demand, never shrunk).
pub(super) struct Buffers {
    pub(super) uniform: wgpu::Buffer,
    pub(super) data: wgpu::Buffer,
    pub(super) index: wgpu::Buffer,
    pub(super) samples: wgpu::Buffer,
    pub(super) records: wgpu::Buffer,
    pub(super) readback: wgpu::Buffer,
}

impl GpuContext {
    /// Make sure every reused buffer holds at least the given sizes (bytes).
    pub(super) fn ensure_buffers(&mut self, data: u64, index: u64, samples: u64, records: u64) {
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
}
