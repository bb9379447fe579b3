//! The flat arrays the kernels read, built once per evaluation on the host.
//!
//! This file exists to keep the byte-level contract with the shaders in one
//! place: [`Params`] mirrors the `Params` uniform of
//! `shaders/parametric_system.wgsl` field for field, and [`SystemUpload`] lays
//! out the `data` (REAL) and `index` (u32) storage arrays whose offsets it
//! records in the parameter block. Everything is per system and per metric
//! spec; per chunk only the point count, the grid's base digits (or the sample
//! vectors) change.
use super::super::metrics::{GridAxis, MetricSpec, PointSet, RecordLayout};
use super::super::parametric::{ParametricSystem, VarMap};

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
    pub stride: u32,
    pub max_iter: u32,
    pub flags: u32,
    pub eig_off: u32,
    pub n_freq: u32,
    pub n_judged: u32,
    pub rms_off: u32,
    pub peak_off: u32,
    pub peak_freq_off: u32,
    pub iso_off: u32,
    pub d_nominal: u32,
    pub d_noise: u32,
    pub d_centre: u32,
    pub d_coef: u32,
    pub d_axis: u32,
    pub d_grid_nominal: u32,
    pub d_omega: u32,
    pub pad3: u32,
    pub d_weight: u32,
    pub d_psd_scale: u32,
    pub d_band_w: u32,
    pub d_limit: u32,
    pub i_varmap: u32,
    pub i_terms: u32,
    pub i_axes: u32,
    pub i_band_ptr: u32,
    pub i_band_idx: u32,
    pub pad0: u32,
    pub pad1: u32,
    pub pad2: u32,
}

/// Flags bit: write eigenvalue columns.
pub const FLAG_EIGENVALUES: u32 = 1;
/// Flags bit: accel outputs exist (peak columns).
pub const FLAG_ACCEL: u32 = 2;
/// Flags bit: judged bands exist (iso columns).
pub const FLAG_ISO: u32 = 4;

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
    ) -> SystemUpload {
        let mut data: Vec<f64> = Vec::new();
        let mut index: Vec<u32> = Vec::new();
        let mut p = Params {
            n_vars: off(sys.vars.len()),
            n_terms: off(sys.terms.len()),
            stride: off(layout.len()),
            max_iter: spec.max_qr_iterations,
            ..Params::default()
        };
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
            index.extend_from_slice(&[t.entry, t.a, t.b]);
        }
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
            for b in 0..32 {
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

        p.flags = if spec.eigenvalues {
            FLAG_EIGENVALUES
        } else {
            0
        };
        p.eig_off = layout.eigenvalues.map_or(0, off);
        let mut n_judged = 0;
        if let Some(ride) = &spec.ride {
            let nf = ride.n_freq();
            p.n_freq = off(nf);
            p.rms_off = layout.rms.map_or(0, off);
            p.peak_off = layout.peak_psd.map_or(0, off);
            p.peak_freq_off = layout.peak_freq_hz.map_or(0, off);
            p.iso_off = layout.iso_margin.map_or(0, off);
            if layout.n_accel > 0 {
                p.flags |= FLAG_ACCEL;
            }
            if layout.iso_margin.is_some() {
                p.flags |= FLAG_ISO;
            }
            p.d_omega = off(data.len());
            data.extend(ride.freqs_hz.iter().map(|f| ride.omega_scale * f));
            p.d_weight = off(data.len());
            data.extend_from_slice(&ride.weights);
            p.d_psd_scale = off(data.len());
            data.extend_from_slice(&ride.psd_scale);
            // Judged bands, and per frequency the (band, weight) entries with a
            // nonzero weight: a compressed-row list, so each frequency touches
            // only the one or two bands it lies in.
            let judged: Vec<usize> = (0..ride.n_bands())
                .filter(|&b| ride.band_limits[b] > 0.0)
                .collect();
            n_judged = judged.len();
            p.n_judged = off(n_judged);
            let mut ptr = Vec::with_capacity(nf + 1);
            let mut band_idx = Vec::new();
            let mut band_w = Vec::new();
            for f in 0..nf {
                ptr.push(off(band_idx.len()));
                for (jb, &b) in judged.iter().enumerate() {
                    let w = ride.band_weights[b * nf + f];
                    if w != 0.0 {
                        band_idx.push(off(jb));
                        band_w.push(w);
                    }
                }
            }
            ptr.push(off(band_idx.len()));
            p.d_band_w = off(data.len());
            data.extend_from_slice(&band_w);
            p.d_limit = off(data.len());
            data.extend(judged.iter().map(|&b| ride.band_limits[b]));
            p.i_band_ptr = off(index.len());
            index.extend_from_slice(&ptr);
            p.i_band_idx = off(index.len());
            index.extend_from_slice(&band_idx);
        }
        // Storage bindings may not be empty.
        while data.len() < 4 {
            data.push(0.0);
        }
        while index.len() < 4 {
            index.push(0);
        }
        SystemUpload {
            data,
            index,
            params: p,
            n_judged,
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
