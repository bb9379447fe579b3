//! What a sweep computes at each point, shared by both backends.
//!
//! This file exists so that the GPU kernels and the CPU reference agree on the
//! *definitions* of every per-point metric, on the point sets they are evaluated at,
//! and on the layout of the f64 record each point produces. Nothing here computes
//! an eigenvalue or a frequency response; it only says what they mean:
//!
//! * [`PointSet`]: a chunk of sweep points, either a slice of a full-factorial
//!   [`GridAxis`] grid (points computed from the global index, see [`grid_point`])
//!   or explicit parameter vectors (samples).
//! * [`RideSpec`]: which ride metrics (judged ISO bands, weighted rms, peak
//!   range) and the quadrature segments and tables every backend uses (see
//!   [`crate::eval::ride`] for the rule and its error bound).
//! * [`MetricSpec`] and [`RecordLayout`]: which metrics, and which column of the
//!   per-point record holds each.
//!
//! # Metric definitions
//!
//! With λ_k the eigenvalues of A(p) (dimensionless time), y = C x, x' = A x + d η,
//! η unit-intensity white noise:
//!
//! ```text
//!   spectral_abscissa = max_k Re λ_k
//!   min_damping       = min_{k oscillatory} (−Re λ_k / |λ_k|),   ρ = max_k |λ_k|,
//!                       oscillatory: |Im λ_k| > max(1e-9·ρ, 8·√ε·|λ_k|)  (ε of the precision)
//!   stable            = 1 if converged and spectral_abscissa < 0, else 0
//!   y_i(jω̃)           = C_i (jω̃ I − A)⁻¹ d,   ω̃ = omega_scale · f
//!   PSD_i(f)          = psd_scale_i · |y_i(jω̃)|²              (one-sided, units²/Hz)
//!   rms_i             = √( ∫_0^∞ PSD_i df ) = √( psd_scale_i·π/omega_scale · C_i X C_iᵀ ),
//!                       A X + X Aᵀ + d dᵀ = 0                  (exact: Lyapunov)
//!   band_b,i          = ∫_{band b} PSD_i df                    (both backends: partial fractions
//!                                                               where guarded, else pole-placed
//!                                                               Gauss–Legendre)
//!   iso_margin_i      = max_{b judged} √band_b,i / limit_b
//!   wk_rms_i          = unit · √( ∫_{0.5}^{80} |W_k(f)|² PSD_i df )   (m/s², ISO 2631-1:1997)
//!   peak_psd_i        = max_{f ∈ [f_min, f_max]} PSD_i(f),  peak_freq_hz_i its arg-max
//! ```
//!
//! Accuracy (f64; tested in `tests/ride_exact.rs`): rms to 1e-9 relative of the
//! Lyapunov value of the f64 system; band mean squares, iso_margin and wk_rms to
//! 1e-6 relative of an adaptive Gauss–Kronrod reference for damping ratios from
//! 1e-5 to 1; peak_psd to 1e-6 relative for an isolated resonance of any width.
//! Within that, both backends take a band or the W_k integral from the
//! closed form of the rational PSD's partial fractions ([`crate::eval::modal`],
//! `shaders/modal_form.wgsl`) wherever its error estimate is below 1e-9
//! relative (every band of the TRACV benches), and from the quadrature of
//! [`crate::eval::ride`] otherwise, whose rule aims at 1e-10 per interval (a
//! band was found 3.6e-9 off, `cpu::tests::partial_fractions_match_the_quadrature`). In f32
//! kernels every value carries the f32 rounding of the system itself (≈ 1e-7 ‖A‖), amplified by the
//! condition κ = ρ(A)/|max Re λ| of the responses: 1e-3 relative is met where
//! κ ≲ 1e3 (a mode of damping ζ alone gives κ ≈ 1/ζ; a slow real mode beside
//! fast ones raises κ too, as on the passive vehicle with soft springs).
//!
//! # NaN means "absent", and nothing else
//!
//! A NaN in a record means the value does not exist: `min_damping` of a point with
//! no oscillatory eigenvalue; every eigenvalue column, `spectral_abscissa` and
//! `min_damping` of a point whose QR iteration did not converge (then
//! `converged = 0`, `stable = 0`); every ride column of a point that is not stable
//! (a PSD of an unstable system is not a ride); `iso_margin` and `wk_rms` of a
//! point whose band quadrature reached its depth or interval limit (see
//! [`crate::eval::ride`]; only for ζ below ~1e-15). The output writer prints NaN as an
//! empty field. A point whose matrices are not finite (for example a reciprocal
//! parameter at p = 0) is reported as not converged rather than as NaN arithmetic.
use crate::error::{ErrorKind, Kinded};
use crate::eval::ride::{QuadratureRule, Segment, WeightedRmsSpec};
use crate::family::parametric::{ParametricSystem, MAX_OUTPUTS, MAX_STATES};
use thiserror::Error;

/// Most swept parameters a [`ParametricSystem`] may have (the reference
/// [`ParametricSystem::evaluate`] holds δ in a 65-slot stack array).
pub const MAX_VARS: usize = 64;

/// Threshold, relative to the spectral radius, above which |Im λ| makes an
/// eigenvalue oscillatory for `min_damping`.
pub const OSCILLATORY_REL: f64 = 1e-9;

/// A pair within this many √ε·|λ| of the real axis is real for `min_damping`
/// (ε of the precision that computed it): rounding splits a double real pole
/// by about √ε·|λ|, into two reals or a complex pair at random (issue 23: the
/// f32 kernel gave a gust filter's double pole ζ = 0.99999994 where f64 gave
/// two reals). Such a pair has ζ > √(1 − 64ε) ≈ 1 − 32ε. The CPU (f64) and
/// both kernels (`closed_loop_eigen.wgsl`, with their own ε) apply it alike.
pub const REAL_AXIS_SQRT_EPS: f64 = 8.0;

/// Why a sweep evaluation was refused. Numerical trouble at a point is never an
/// error (it is a record with `converged = 0`); these are malformed inputs.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SweepError {
    /// The parametric system is inconsistent (sizes, term indices, non-finite data).
    #[error("invalid parametric system: {0}")]
    InvalidSystem(String),
    /// The point set does not fit the system (axis parameter, sample width, range).
    #[error("invalid point set: {0}")]
    InvalidPoints(String),
    /// The metric specification is inconsistent (weights, bands, iteration cap).
    #[error("invalid metric specification: {0}")]
    InvalidSpec(String),
    /// The output slice does not hold exactly count × record length values.
    #[error(
        "output buffer holds {got} values, expected {expected} ({count} points × {stride} columns)"
    )]
    OutputSize {
        got: usize,
        expected: usize,
        count: u64,
        stride: usize,
    },
}

/// One axis of a full-factorial grid over parameter `param`.
///
/// Value at step j (0 ≤ j < steps):
/// ```text
///   linear:  lo + (hi − lo) · j/(steps − 1)
///   log:     lo · (hi/lo)^(j/(steps − 1))
/// ```
/// `steps = 1` gives `lo`; the last step gives `hi` exactly.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridAxis {
    pub param: usize,
    pub lo: f64,
    pub hi: f64,
    pub steps: u32,
    pub log: bool,
}

impl GridAxis {
    /// Value at step `j` (clamped to the last step).
    pub fn value(&self, j: u32) -> f64 {
        if self.steps <= 1 || j == 0 {
            return self.lo;
        }
        if j >= self.steps - 1 {
            return self.hi;
        }
        let t = f64::from(j) / f64::from(self.steps - 1);
        if self.log {
            self.lo * (self.hi / self.lo).powf(t)
        } else {
            self.lo + (self.hi - self.lo) * t
        }
    }
}

/// A chunk of sweep points.
#[derive(Clone, Copy, Debug)]
pub enum PointSet<'a> {
    /// Points `first .. first + count` of the full-factorial grid over `axes`
    /// (axis 0 varies fastest: i = j0 + s0·(j1 + s1·(j2 + …))); parameters on
    /// no axis take `nominal[param]`.
    Grid {
        axes: &'a [GridAxis],
        nominal: &'a [f64],
        first: u64,
        count: u64,
    },
    /// Explicit points: count × P values, row-major, P = number of parameters.
    Samples { params: &'a [f64] },
}

/// Number of points of the full grid over `axes` (None on u64 overflow).
pub fn grid_size(axes: &[GridAxis]) -> Option<u64> {
    axes.iter()
        .try_fold(1u64, |acc, a| acc.checked_mul(u64::from(a.steps)))
}

/// Parameter vector of global grid point `index` (axis 0 fastest), written to
/// `out` (length P): `out = nominal`, then each axis overwrites its parameter
/// with `axes[k].value(j_k)`, where `j_k = (index / Π_{l<k} s_l) mod s_k`.
///
/// Never panics: entries beyond the shorter of `out`/`nominal` are left as they
/// are, and an axis naming a parameter outside `out` is ignored (validation by
/// [`PointSet::validate`] refuses such inputs before a sweep runs).
pub fn grid_point(axes: &[GridAxis], nominal: &[f64], index: u64, out: &mut [f64]) {
    let len = out.len().min(nominal.len());
    out[..len].copy_from_slice(&nominal[..len]);
    let mut rest = index;
    for axis in axes {
        let steps = u64::from(axis.steps.max(1));
        let j = (rest % steps) as u32;
        rest /= steps;
        if let Some(slot) = out.get_mut(axis.param) {
            *slot = axis.value(j);
        }
    }
}

impl PointSet<'_> {
    /// Number of points in the chunk (for samples, given the parameter count).
    pub fn count(&self, n_params: usize) -> u64 {
        match *self {
            PointSet::Grid { count, .. } => count,
            PointSet::Samples { params } => params.len().checked_div(n_params).unwrap_or(0) as u64,
        }
    }

    /// Check the chunk against a system with `n_params` swept parameters.
    pub fn validate(&self, n_params: usize) -> Result<(), SweepError> {
        let bad = |m: String| Err(SweepError::InvalidPoints(m));
        match *self {
            PointSet::Grid {
                axes,
                nominal,
                first,
                count,
            } => {
                if nominal.len() != n_params {
                    return bad(format!(
                        "grid nominal has {} values but the system has {n_params} parameters",
                        nominal.len()
                    ));
                }
                if let Some(k) = nominal.iter().position(|v| !v.is_finite()) {
                    return bad(format!("grid nominal value {k} is not finite"));
                }
                let mut seen = vec![false; n_params];
                for (k, a) in axes.iter().enumerate() {
                    if a.param >= n_params {
                        return bad(format!(
                            "axis {k} names parameter {} but the system has {n_params}",
                            a.param
                        ));
                    }
                    if std::mem::replace(&mut seen[a.param], true) {
                        return bad(format!("axis {k} repeats parameter {}", a.param));
                    }
                    if a.steps == 0 {
                        return bad(format!("axis {k} has 0 steps; write steps >= 1"));
                    }
                    if !a.lo.is_finite() || !a.hi.is_finite() {
                        return bad(format!("axis {k} range [{}, {}] is not finite", a.lo, a.hi));
                    }
                    if a.log && (a.lo <= 0.0 || a.hi <= 0.0) {
                        return bad(format!(
                            "log axis {k} range [{}, {}] must be positive; use a linear axis",
                            a.lo, a.hi
                        ));
                    }
                }
                let total = grid_size(axes)
                    .ok_or_else(|| SweepError::InvalidPoints("grid size overflows u64".into()))?;
                match first.checked_add(count) {
                    Some(end) if end <= total => Ok(()),
                    _ => bad(format!(
                        "chunk {first}..{first}+{count} exceeds the grid of {total} points"
                    )),
                }
            }
            PointSet::Samples { params } => {
                if n_params == 0 {
                    return bad("samples need a system with at least one parameter".into());
                }
                if params.len() % n_params != 0 {
                    return bad(format!(
                        "{} sample values is not a multiple of {n_params} parameters",
                        params.len()
                    ));
                }
                if let Some(k) = params.iter().position(|v| !v.is_finite()) {
                    return bad(format!(
                        "sample {} parameter {} is not finite",
                        k / n_params,
                        k % n_params
                    ));
                }
                Ok(())
            }
        }
    }

    /// Parameter vector of local point `i` of the chunk, written to `out` (P).
    pub fn point(&self, i: u64, out: &mut [f64]) {
        match *self {
            PointSet::Grid {
                axes,
                nominal,
                first,
                ..
            } => grid_point(axes, nominal, first + i, out),
            PointSet::Samples { params } => {
                let p = out.len();
                let start = i as usize * p;
                if let Some(row) = params.get(start..start + p) {
                    out.copy_from_slice(row);
                }
            }
        }
    }
}

/// What ride metrics a sweep computes and how (shared by every backend).
///
/// The total mean square of each output is exact (Lyapunov). Band mean
/// squares, the weighted rms and the peak PSD use the pole-placed quadrature
/// of [`crate::eval::ride`] over [`RideSpec::segments`].
#[derive(Clone, Debug, PartialEq)]
pub struct RideSpec {
    /// ω̃ = omega_scale · f (= 2π τ_D for dimensionless time τ = t/τ_D).
    pub omega_scale: f64,
    /// Per output: one-sided PSD_i(f) = psd_scale_i · |y_i(jω̃)|², units²/Hz.
    pub psd_scale: Vec<f64>,
    /// Outputs 0..n_accel are seat accelerations (g): they get peak, ISO and
    /// weighted metrics.
    pub n_accel: usize,
    /// Judged bands (lo_hz, hi_hz, ISO boundary rms in the accel outputs' units).
    pub bands: Vec<(f64, f64, f64)>,
    /// Range of the peak-PSD search, Hz.
    pub peak_range_hz: (f64, f64),
    /// The frequency-weighted rms column (ISO 2631-1:1997 W_k), if any.
    pub weighted: Option<WeightedRmsSpec>,
    /// The frequency axis cut at every band, weighting and peak-range edge.
    pub segments: Vec<Segment>,
    /// Gauss–Legendre tiers of the quadrature.
    pub rule: QuadratureRule,
    /// The coarser node placement of the CPU's peak search
    /// ([`QuadratureRule::peak_search`]).
    pub peak_rule: QuadratureRule,
}

impl RideSpec {
    /// Ride metrics over the peak range [f_lo, f_hi] Hz, with `bands` =
    /// (lo_hz, hi_hz, limit) where limit 0 means "not judged" (such bands are
    /// dropped: only judged bands enter a metric), and an optional weighted
    /// rms. Bands must not overlap.
    pub fn new(
        peak_range_hz: (f64, f64),
        omega_scale: f64,
        psd_scale: Vec<f64>,
        n_accel: usize,
        bands: &[(f64, f64, f64)],
        weighted: Option<WeightedRmsSpec>,
    ) -> Result<RideSpec, SweepError> {
        let bad = |m: String| Err(SweepError::InvalidSpec(m));
        let (f_lo, f_hi) = peak_range_hz;
        if !(f_lo.is_finite() && f_hi.is_finite() && f_lo > 0.0 && f_hi > f_lo) {
            return bad(format!(
                "frequency range [{f_lo}, {f_hi}] Hz must satisfy 0 < f_lo < f_hi"
            ));
        }
        let mut judged = Vec::new();
        for (b, &(lo, hi, limit)) in bands.iter().enumerate() {
            if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo < hi) {
                return bad(format!("band {b} [{lo}, {hi}] Hz must have 0 < lo < hi"));
            }
            if !(limit.is_finite() && limit >= 0.0) {
                return bad(format!(
                    "band {b} limit {limit} must be >= 0 (0 = not judged)"
                ));
            }
            if limit > 0.0 {
                judged.push((lo, hi, limit));
            }
        }
        judged.sort_by(|a, b| a.0.total_cmp(&b.0));
        if let Some(w) = judged.windows(2).find(|w| w[1].0 < w[0].1 * (1.0 - 1e-12)) {
            return bad(format!(
                "bands [{}, {}] and [{}, {}] Hz overlap",
                w[0].0, w[0].1, w[1].0, w[1].1
            ));
        }
        if let Some(w) = &weighted {
            if !(w.lo_hz.is_finite() && w.hi_hz.is_finite() && w.lo_hz > 0.0 && w.hi_hz > w.lo_hz) {
                return bad(format!(
                    "weighted rms range [{}, {}] Hz must satisfy 0 < lo < hi",
                    w.lo_hz, w.hi_hz
                ));
            }
        }
        let segments = crate::eval::ride::segments(
            &judged,
            weighted.as_ref().map(|w| (w.lo_hz, w.hi_hz)),
            peak_range_hz,
        );
        let spec = RideSpec {
            omega_scale,
            psd_scale,
            n_accel,
            bands: judged,
            peak_range_hz,
            weighted,
            segments,
            rule: QuadratureRule::new(),
            peak_rule: QuadratureRule::peak_search(),
        };
        spec.validate(spec.psd_scale.len())?;
        Ok(spec)
    }

    /// Number of judged bands.
    pub fn n_bands(&self) -> usize {
        self.bands.len()
    }

    /// Whether any band is judged, so `iso_margin_i` exists.
    pub fn has_judged_bands(&self) -> bool {
        self.n_accel > 0 && !self.bands.is_empty()
    }

    /// Mean square of output i per unit of c_i X c_iᵀ, X the dimensionless
    /// state covariance: ∫_0^∞ PSD_i df = psd_scale_i · π/omega_scale · c X cᵀ
    /// (as (1/2π)∫|H(jω̃)|² dω̃ = c X cᵀ and df = dω̃/omega_scale).
    pub fn mean_square_scale(&self, i: usize) -> f64 {
        self.psd_scale[i] * std::f64::consts::PI / self.omega_scale
    }

    /// Check internal consistency against a system with `n_outputs` outputs.
    pub fn validate(&self, n_outputs: usize) -> Result<(), SweepError> {
        let bad = |m: String| Err(SweepError::InvalidSpec(m));
        if self.psd_scale.len() != n_outputs {
            return bad(format!(
                "{} PSD scales for a system with {n_outputs} outputs",
                self.psd_scale.len()
            ));
        }
        if self.n_accel > n_outputs {
            return bad(format!(
                "{} acceleration outputs but only {n_outputs} outputs",
                self.n_accel
            ));
        }
        if !(self.omega_scale.is_finite() && self.omega_scale > 0.0) {
            return bad(format!(
                "omega_scale {} must be finite and > 0",
                self.omega_scale
            ));
        }
        if !self.psd_scale.iter().all(|v| v.is_finite() && *v >= 0.0) {
            return bad("PSD scales must be finite and >= 0".into());
        }
        if self
            .bands
            .iter()
            .any(|b| !(b.2.is_finite() && b.2 > 0.0 && b.0 > 0.0 && b.1 > b.0))
        {
            return bad("judged bands need 0 < lo < hi and a finite limit > 0".into());
        }
        if self.segments.is_empty() {
            return bad("ride metrics need a frequency range".into());
        }
        Ok(())
    }
}

/// Which metrics a sweep computes.
#[derive(Clone, Debug, PartialEq)]
pub struct MetricSpec {
    /// Also write the sorted eigenvalues (eig_re_k, eig_im_k).
    pub eigenvalues: bool,
    /// Ride metrics from frequency responses.
    pub ride: Option<RideSpec>,
    /// Cap on the total number of QR iterations per point (≥ 1); exceeding it
    /// gives `converged = 0`.
    pub max_qr_iterations: u32,
}

impl MetricSpec {
    /// Stability only, with a cap of 30 iterations per state.
    pub fn stability(n_states: usize) -> MetricSpec {
        MetricSpec {
            eigenvalues: false,
            ride: None,
            max_qr_iterations: 30 * n_states.max(1) as u32,
        }
    }

    /// Check against a system.
    pub fn validate(&self, sys: &ParametricSystem) -> Result<(), SweepError> {
        if self.max_qr_iterations == 0 {
            return Err(SweepError::InvalidSpec(
                "max_qr_iterations is 0; write e.g. 30 per state".into(),
            ));
        }
        if let Some(ride) = &self.ride {
            ride.validate(sys.n_outputs)?;
        }
        Ok(())
    }
}

/// Check a [`ParametricSystem`] before any backend touches it.
pub fn validate_system(sys: &ParametricSystem) -> Result<(), SweepError> {
    let bad = |m: String| Err(SweepError::InvalidSystem(m));
    let (n, m) = (sys.n_states, sys.n_outputs);
    if n == 0 || n > MAX_STATES {
        return bad(format!("{n} states; 1..={MAX_STATES} supported"));
    }
    if m > MAX_OUTPUTS {
        return bad(format!("{m} outputs; at most {MAX_OUTPUTS} supported"));
    }
    let entries = (n + m) * n;
    if sys.nominal.len() != entries {
        return bad(format!(
            "nominal has {} entries, expected (n + m)·n = {entries}",
            sys.nominal.len()
        ));
    }
    if sys.noise.len() != n {
        return bad(format!(
            "noise has {} entries, expected {n}",
            sys.noise.len()
        ));
    }
    let p = sys.vars.len();
    if p > MAX_VARS {
        return bad(format!("{p} parameters; at most {MAX_VARS} supported"));
    }
    if !sys.nominal.iter().chain(&sys.noise).all(|v| v.is_finite()) {
        return bad("nominal matrices and noise vector must be finite".into());
    }
    if let Some(k) = sys.vars.iter().position(|(_, c)| !c.is_finite()) {
        return bad(format!("centre of variable {k} is not finite"));
    }
    // Terms and programs may also change the noise column, after S.
    let with_noise = entries + n;
    sys.programs
        .check(p, with_noise)
        .map_err(SweepError::InvalidSystem)?;
    for (k, t) in sys.terms.iter().enumerate() {
        if t.entry as usize >= with_noise {
            return bad(format!("term {k} entry {} outside {with_noise}", t.entry));
        }
        if p < 64 && t.vars >> p != 0 {
            return bad(format!(
                "term {k} uses variable {} but there are {p}",
                63 - t.vars.leading_zeros()
            ));
        }
        if !t.coef.is_finite() {
            return bad(format!("term {k} coefficient is not finite"));
        }
    }
    Ok(())
}

/// Column names and offsets of the per-point f64 record.
///
/// Order: `spectral_abscissa, min_damping, stable, converged`, then (if
/// eigenvalues) `eig_re_0, eig_im_0, …, eig_re_{n−1}, eig_im_{n−1}` sorted by
/// descending real part, then descending imaginary part; then (if ride)
/// `rms_0 … rms_{m−1}`, `peak_psd_0 …`, `peak_freq_hz_0 …` for the accel outputs,
/// `iso_margin_0 …` if any band is judged, and `wk_rms_0 …` if the spec has a
/// weighted rms.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RecordLayout {
    /// Column names, generic (`rms_0`, …); the caller renames.
    pub columns: Vec<String>,
    pub n_states: usize,
    pub n_outputs: usize,
    pub n_accel: usize,
    /// Offset of `eig_re_0` (eig_re_k at +2k, eig_im_k at +2k+1).
    pub eigenvalues: Option<usize>,
    /// Offset of `rms_0`.
    pub rms: Option<usize>,
    /// Offset of `peak_psd_0`.
    pub peak_psd: Option<usize>,
    /// Offset of `peak_freq_hz_0`.
    pub peak_freq_hz: Option<usize>,
    /// Offset of `iso_margin_0`.
    pub iso_margin: Option<usize>,
    /// Offset of `wk_rms_0` (the weighted rms of each accel output).
    pub wk_rms: Option<usize>,
}

impl RecordLayout {
    pub const SPECTRAL_ABSCISSA: usize = 0;
    pub const MIN_DAMPING: usize = 1;
    pub const STABLE: usize = 2;
    pub const CONVERGED: usize = 3;

    /// The layout for `n_states` states, `n_outputs` outputs and `spec`.
    pub fn new(n_states: usize, n_outputs: usize, spec: &MetricSpec) -> RecordLayout {
        let mut columns: Vec<String> = ["spectral_abscissa", "min_damping", "stable", "converged"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let mut eigenvalues = None;
        if spec.eigenvalues {
            eigenvalues = Some(columns.len());
            for k in 0..n_states {
                columns.push(format!("eig_re_{k}"));
                columns.push(format!("eig_im_{k}"));
            }
        }
        let (mut rms, mut peak_psd, mut peak_freq_hz, mut iso_margin) = (None, None, None, None);
        let mut wk_rms = None;
        let mut n_accel = 0;
        if let Some(ride) = &spec.ride {
            n_accel = ride.n_accel.min(n_outputs);
            rms = Some(columns.len());
            columns.extend((0..n_outputs).map(|i| format!("rms_{i}")));
            peak_psd = Some(columns.len());
            columns.extend((0..n_accel).map(|i| format!("peak_psd_{i}")));
            peak_freq_hz = Some(columns.len());
            columns.extend((0..n_accel).map(|i| format!("peak_freq_hz_{i}")));
            if ride.has_judged_bands() {
                iso_margin = Some(columns.len());
                columns.extend((0..n_accel).map(|i| format!("iso_margin_{i}")));
            }
            if ride.weighted.is_some() && n_accel > 0 {
                wk_rms = Some(columns.len());
                columns.extend((0..n_accel).map(|i| format!("wk_rms_{i}")));
            }
        }
        RecordLayout {
            columns,
            n_states,
            n_outputs,
            n_accel,
            eigenvalues,
            rms,
            peak_psd,
            peak_freq_hz,
            iso_margin,
            wk_rms,
        }
    }

    /// Record length (number of f64 per point).
    pub fn len(&self) -> usize {
        self.columns.len()
    }

    /// Always false (a record holds at least the four stability columns).
    pub fn is_empty(&self) -> bool {
        self.columns.is_empty()
    }

    /// First ride column (all ride columns follow it), if any.
    pub fn ride_start(&self) -> Option<usize> {
        self.rms
    }
}

/// Everything a backend checks before it runs: system, spec, points and output
/// size. Returns the layout and the number of points.
pub fn check_inputs(
    sys: &ParametricSystem,
    spec: &MetricSpec,
    points: &PointSet,
    out_len: usize,
) -> Result<(RecordLayout, u64), SweepError> {
    validate_system(sys)?;
    spec.validate(sys)?;
    points.validate(sys.vars.len())?;
    let layout = RecordLayout::new(sys.n_states, sys.n_outputs, spec);
    let count = points.count(sys.vars.len());
    let expected = usize::try_from(count)
        .ok()
        .and_then(|c| c.checked_mul(layout.len()));
    if expected != Some(out_len) {
        return Err(SweepError::OutputSize {
            got: out_len,
            expected: expected.unwrap_or(usize::MAX),
            count,
            stride: layout.len(),
        });
    }
    Ok((layout, count))
}

/// Sort eigenvalues by descending real part, then descending imaginary part
/// (total order; NaN last).
pub fn sort_eigenvalues(eigs: &mut [(f64, f64)]) {
    eigs.sort_by(|a, b| b.0.total_cmp(&a.0).then(b.1.total_cmp(&a.1)));
}

/// The stability columns and (optionally) the eigenvalue columns of a record from
/// the eigenvalues of A (sorted here), or from `None` when QR did not converge.
/// Returns whether the point is stable.
pub fn write_eigen_metrics(
    layout: &RecordLayout,
    eigs: Option<&mut [(f64, f64)]>,
    rec: &mut [f64],
) -> bool {
    let Some(eigs) = eigs else {
        rec[RecordLayout::SPECTRAL_ABSCISSA] = f64::NAN;
        rec[RecordLayout::MIN_DAMPING] = f64::NAN;
        rec[RecordLayout::STABLE] = 0.0;
        rec[RecordLayout::CONVERGED] = 0.0;
        if let Some(off) = layout.eigenvalues {
            rec[off..off + 2 * layout.n_states].fill(f64::NAN);
        }
        return false;
    };
    sort_eigenvalues(eigs);
    // Damping and the oscillation threshold are scale invariant: work on λ/s,
    // s = max_k max(|Re λ_k|, |Im λ_k|), so that |λ/s| = √(re² + im²) neither
    // overflows nor underflows (a 1e-170 pair would otherwise have |λ| = 0 and
    // damping ∞) and stays several times cheaper than `hypot`.
    let s = eigs
        .iter()
        .fold(0.0f64, |m, e| m.max(e.0.abs()).max(e.1.abs()));
    let inv_s = if s > 0.0 && s.is_finite() {
        1.0 / s
    } else {
        1.0
    };
    let modulus = |e: &(f64, f64)| {
        let (re, im) = (e.0 * inv_s, e.1 * inv_s);
        (re * re + im * im).sqrt()
    };
    let abscissa = eigs.iter().map(|e| e.0).fold(f64::NEG_INFINITY, f64::max);
    let radius = eigs.iter().map(modulus).fold(0.0, f64::max);
    let threshold = OSCILLATORY_REL * radius;
    let near_real = REAL_AXIS_SQRT_EPS * f64::EPSILON.sqrt();
    let min_damping = eigs
        .iter()
        .filter(|e| e.1.abs() * inv_s > threshold.max(near_real * modulus(e)))
        .map(|e| -e.0 * inv_s / modulus(e))
        .fold(f64::NAN, f64::min);
    let stable = abscissa < 0.0;
    rec[RecordLayout::SPECTRAL_ABSCISSA] = abscissa;
    rec[RecordLayout::MIN_DAMPING] = min_damping;
    rec[RecordLayout::STABLE] = if stable { 1.0 } else { 0.0 };
    rec[RecordLayout::CONVERGED] = 1.0;
    if let Some(off) = layout.eigenvalues {
        for (k, e) in eigs.iter().enumerate().take(layout.n_states) {
            rec[off + 2 * k] = e.0;
            rec[off + 2 * k + 1] = e.1;
        }
    }
    stable
}

/// Fill every ride column with NaN (point not stable: ride metrics absent).
pub fn clear_ride_metrics(layout: &RecordLayout, rec: &mut [f64]) {
    if let Some(start) = layout.ride_start() {
        rec[start..].fill(f64::NAN);
    }
}

impl Kinded for SweepError {
    /// A backend refusing its inputs is bad input; a wrong output buffer is ours.
    fn kind(&self) -> ErrorKind {
        match self {
            SweepError::OutputSize { .. } => ErrorKind::Other,
            _ => ErrorKind::BadInput,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_point_axis_zero_fastest() {
        let axes = [
            GridAxis {
                param: 1,
                lo: 0.0,
                hi: 1.0,
                steps: 3,
                log: false,
            },
            GridAxis {
                param: 0,
                lo: 1.0,
                hi: 100.0,
                steps: 3,
                log: true,
            },
        ];
        let nominal = [7.0, 7.0, 5.0];
        let mut p = [0.0; 3];
        grid_point(&axes, &nominal, 4, &mut p); // j0 = 1, j1 = 1
        assert_eq!(p[1], 0.5);
        assert!((p[0] - 10.0).abs() < 1e-12);
        assert_eq!(p[2], 5.0);
        grid_point(&axes, &nominal, 8, &mut p);
        assert_eq!((p[0], p[1]), (100.0, 1.0));
    }

    #[test]
    fn ride_spec_drops_unjudged_bands_and_refuses_overlaps() {
        let spec = RideSpec::new(
            (0.1, 100.0),
            1.0,
            vec![1.0],
            1,
            &[(0.1, 1.0, 1.0), (1.0, 13.3, 0.0), (13.3, 100.0, 2.0)],
            None,
        )
        .unwrap();
        assert_eq!(spec.n_bands(), 2);
        assert!(spec.has_judged_bands());
        // Segments tile the peak range, cut at the band edges.
        let tiles: f64 = spec.segments.iter().map(|s| s.hi_hz - s.lo_hz).sum();
        assert!((tiles - 99.9).abs() < 1e-12);
        assert!(RideSpec::new(
            (0.1, 100.0),
            1.0,
            vec![1.0],
            1,
            &[(1.0, 3.0, 1.0), (2.0, 4.0, 1.0)],
            None
        )
        .is_err());
    }

    #[test]
    fn bad_inputs_are_errors() {
        assert!(RideSpec::new((0.0, 1.0), 1.0, vec![1.0], 1, &[], None).is_err());
        assert!(RideSpec::new((1.0, 2.0), 0.0, vec![1.0], 1, &[], None).is_err());
        assert!(RideSpec::new((1.0, 2.0), 1.0, vec![1.0], 2, &[], None).is_err());
        let axes = [GridAxis {
            param: 3,
            lo: 0.0,
            hi: 1.0,
            steps: 2,
            log: false,
        }];
        let pts = PointSet::Grid {
            axes: &axes,
            nominal: &[0.0],
            first: 0,
            count: 1,
        };
        assert!(pts.validate(1).is_err());
        let pts = PointSet::Samples {
            params: &[1.0, 2.0, 3.0],
        };
        assert!(pts.validate(2).is_err());
    }
}
