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
//! * [`RideSpec`]: the frequency grid, quadrature weights and ISO band weights for
//!   ride metrics. The weights are *inputs* to both backends, so a band integral is
//!   the same sum on the CPU and on the GPU.
//! * [`MetricSpec`] and [`RecordLayout`]: which metrics, and which column of the
//!   per-point record holds each.
//!
//! # Metric definitions
//!
//! With λ_k the eigenvalues of A(p) (dimensionless time), y = C x, x' = A x + d η:
//!
//! ```text
//!   spectral_abscissa = max_k Re λ_k
//!   min_damping       = min_{k : |Im λ_k| > 1e-9·ρ} (−Re λ_k / |λ_k|),   ρ = max_k |λ_k|
//!   stable            = 1 if converged and spectral_abscissa < 0, else 0
//!   y_i(jω̃)           = C_i (jω̃ I − A)⁻¹ d,   ω̃ = omega_scale · f
//!   PSD_i(f)          = psd_scale_i · |y_i(jω̃)|²              (one-sided, units²/Hz)
//!   rms_i             = √( Σ_f w_f PSD_i(f) )
//!   peak_psd_i        = max_f PSD_i(f),   peak_freq_hz_i its (first) arg-max
//!   iso_margin_i      = max_{b judged} √( Σ_f W_bf PSD_i(f) ) / limit_b
//! ```
//!
//! # NaN means "absent", and nothing else
//!
//! A NaN in a record means the value does not exist: `min_damping` of a point with
//! no oscillatory eigenvalue; every eigenvalue column, `spectral_abscissa` and
//! `min_damping` of a point whose QR iteration did not converge (then
//! `converged = 0`, `stable = 0`); every ride column of a point that is not stable
//! (a PSD of an unstable system is not a ride). The output writer prints NaN as an
//! empty field. A point whose matrices are not finite (for example a reciprocal
//! parameter at p = 0) is reported as not converged rather than as NaN arithmetic.
use super::parametric::{ParametricSystem, MAX_OUTPUTS, MAX_STATES};
use thiserror::Error;

/// Most swept parameters a [`ParametricSystem`] may have (the reference
/// [`ParametricSystem::evaluate`] holds δ in a 65-slot stack array).
pub const MAX_VARS: usize = 64;

/// Threshold, relative to the spectral radius, above which |Im λ| makes an
/// eigenvalue oscillatory for `min_damping`.
pub const OSCILLATORY_REL: f64 = 1e-9;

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

/// Frequency grid, PSD scaling and ISO band weights for ride metrics.
///
/// Both backends evaluate exactly these sums (see the module doc):
/// `∫ g df ≈ Σ_f weights[f] g(f)` and `∫_band b g df ≈ Σ_f band_weights[b·n_freq + f] g(f)`.
#[derive(Clone, Debug, PartialEq)]
pub struct RideSpec {
    /// Frequencies, Hz (increasing).
    pub freqs_hz: Vec<f64>,
    /// ω̃ = omega_scale · f (= 2π τ_D for dimensionless time τ = t/τ_D).
    pub omega_scale: f64,
    /// Per output: one-sided PSD_i(f) = psd_scale_i · |y_i(jω̃)|², units²/Hz.
    pub psd_scale: Vec<f64>,
    /// Outputs 0..n_accel are seat accelerations (g): they get peak and ISO metrics.
    pub n_accel: usize,
    /// Quadrature weights over `freqs_hz`.
    pub weights: Vec<f64>,
    /// n_bands × n_freq, row-major.
    pub band_weights: Vec<f64>,
    /// Per band: ISO boundary rms in the accel outputs' units, or 0 = not judged.
    pub band_limits: Vec<f64>,
}

impl RideSpec {
    /// A log-spaced grid `f_k = f_lo (f_hi/f_lo)^(k/(n−1))` with trapezoid-in-f
    /// weights
    /// ```text
    ///   w_0 = (f_1 − f_0)/2,  w_k = (f_{k+1} − f_{k−1})/2,  w_{n−1} = (f_{n−1} − f_{n−2})/2
    /// ```
    /// and, for each band [a, b] (clipped to the grid), the weights of the exact
    /// integral of the piecewise-linear interpolant ĝ of the nodal values: on
    /// interval [f_k, f_{k+1}] (h = f_{k+1} − f_k) overlapping the band on [u, v],
    /// ```text
    ///   W_bk     += ((f_{k+1} − u)² − (f_{k+1} − v)²) / (2h)
    ///   W_b,k+1  += ((v − f_k)² − (u − f_k)²) / (2h)
    /// ```
    /// so bands that tile the grid sum to the trapezoid weights.
    /// `bands` holds (lo_hz, hi_hz, limit), limit 0 meaning "not judged".
    pub fn new(
        f_lo: f64,
        f_hi: f64,
        n_freq: usize,
        omega_scale: f64,
        psd_scale: Vec<f64>,
        n_accel: usize,
        bands: &[(f64, f64, f64)],
    ) -> Result<RideSpec, SweepError> {
        let bad = |m: String| Err(SweepError::InvalidSpec(m));
        if !(f_lo.is_finite() && f_hi.is_finite() && f_lo > 0.0 && f_hi > f_lo) {
            return bad(format!(
                "frequency range [{f_lo}, {f_hi}] Hz must satisfy 0 < f_lo < f_hi"
            ));
        }
        if n_freq < 2 {
            return bad(format!("{n_freq} frequencies; write at least 2"));
        }
        let ratio = f_hi / f_lo;
        let last = (n_freq - 1) as f64;
        let freqs: Vec<f64> = (0..n_freq)
            .map(|k| {
                if k + 1 == n_freq {
                    f_hi
                } else {
                    f_lo * ratio.powf(k as f64 / last)
                }
            })
            .collect();
        let mut weights = vec![0.0; n_freq];
        for k in 0..n_freq - 1 {
            let h = freqs[k + 1] - freqs[k];
            weights[k] += 0.5 * h;
            weights[k + 1] += 0.5 * h;
        }
        let mut band_weights = vec![0.0; bands.len() * n_freq];
        let mut band_limits = Vec::with_capacity(bands.len());
        for (b, &(lo, hi, limit)) in bands.iter().enumerate() {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return bad(format!("band {b} [{lo}, {hi}] Hz must have lo < hi"));
            }
            if !(limit.is_finite() && limit >= 0.0) {
                return bad(format!(
                    "band {b} limit {limit} must be >= 0 (0 = not judged)"
                ));
            }
            band_limits.push(limit);
            let row = &mut band_weights[b * n_freq..(b + 1) * n_freq];
            for k in 0..n_freq - 1 {
                let (fa, fb) = (freqs[k], freqs[k + 1]);
                let u = lo.max(fa);
                let v = hi.min(fb);
                if v <= u {
                    continue;
                }
                let h = fb - fa;
                row[k] += ((fb - u).powi(2) - (fb - v).powi(2)) / (2.0 * h);
                row[k + 1] += ((v - fa).powi(2) - (u - fa).powi(2)) / (2.0 * h);
            }
        }
        let spec = RideSpec {
            freqs_hz: freqs,
            omega_scale,
            psd_scale,
            n_accel,
            weights,
            band_weights,
            band_limits,
        };
        spec.validate(spec.psd_scale.len())?;
        Ok(spec)
    }

    /// Number of frequencies.
    pub fn n_freq(&self) -> usize {
        self.freqs_hz.len()
    }

    /// Number of bands (judged or not).
    pub fn n_bands(&self) -> usize {
        self.band_limits.len()
    }

    /// Whether any band is judged (has a limit > 0), so `iso_margin_i` exists.
    pub fn has_judged_bands(&self) -> bool {
        self.n_accel > 0 && self.band_limits.iter().any(|&l| l > 0.0)
    }

    /// Check internal consistency against a system with `n_outputs` outputs.
    pub fn validate(&self, n_outputs: usize) -> Result<(), SweepError> {
        let bad = |m: String| Err(SweepError::InvalidSpec(m));
        let nf = self.freqs_hz.len();
        if nf == 0 {
            return bad("ride metrics need at least one frequency".into());
        }
        if self.weights.len() != nf {
            return bad(format!(
                "{} weights for {nf} frequencies",
                self.weights.len()
            ));
        }
        if self.band_weights.len() != self.band_limits.len() * nf {
            return bad(format!(
                "{} band weights for {} bands × {nf} frequencies",
                self.band_weights.len(),
                self.band_limits.len()
            ));
        }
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
        if !self.omega_scale.is_finite() {
            return bad("omega_scale is not finite".into());
        }
        let all_finite = self
            .freqs_hz
            .iter()
            .chain(&self.weights)
            .chain(&self.band_weights)
            .chain(&self.psd_scale)
            .all(|v| v.is_finite());
        if !all_finite {
            return bad("frequencies, weights and PSD scales must be finite".into());
        }
        if self
            .band_limits
            .iter()
            .any(|l| !(l.is_finite() && *l >= 0.0))
        {
            return bad("band limits must be finite and >= 0".into());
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
    for (k, t) in sys.terms.iter().enumerate() {
        if t.entry as usize >= entries {
            return bad(format!("term {k} entry {} outside {entries}", t.entry));
        }
        if t.a as usize > p || t.b as usize > p {
            return bad(format!(
                "term {k} uses variable {}/{} but there are {p}",
                t.a, t.b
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
/// and `iso_margin_0 …` if any band is judged.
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

    /// Offset of the column called `name`.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.columns.iter().position(|c| c == name)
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
    let min_damping = eigs
        .iter()
        .filter(|e| e.1.abs() * inv_s > threshold)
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
    fn band_weights_tile_the_trapezoid() {
        let spec = RideSpec::new(
            0.1,
            100.0,
            64,
            1.0,
            vec![1.0],
            1,
            &[(0.1, 1.0, 1.0), (1.0, 13.3, 0.0), (13.3, 100.0, 2.0)],
        )
        .unwrap();
        for f in 0..64 {
            let s: f64 = (0..3).map(|b| spec.band_weights[b * 64 + f]).sum();
            assert!((s - spec.weights[f]).abs() <= 1e-12 * spec.weights[f].max(1.0));
        }
        // Exact for a piecewise-linear integrand, g(f) = f: ∫_1^13.3 f df.
        let band: f64 = (0..64)
            .map(|f| spec.band_weights[64 + f] * spec.freqs_hz[f])
            .sum();
        let exact = 0.5 * (13.3f64.powi(2) - 1.0);
        assert!((band - exact).abs() < 1e-9 * exact, "{band} vs {exact}");
        assert!(spec.has_judged_bands());
    }

    #[test]
    fn bad_inputs_are_errors() {
        assert!(RideSpec::new(0.0, 1.0, 10, 1.0, vec![1.0], 1, &[]).is_err());
        assert!(RideSpec::new(1.0, 2.0, 1, 1.0, vec![1.0], 1, &[]).is_err());
        assert!(RideSpec::new(1.0, 2.0, 4, 1.0, vec![1.0], 2, &[]).is_err());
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
