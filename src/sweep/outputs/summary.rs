//! What a sweep run concludes: `summary.json` (counts, speed, stable fraction,
//! worst point, Monte Carlo probability with its confidence interval), the
//! nominal design's distance to the stability boundary along each grid axis,
//! and the `--verify` comparison of GPU records with the CPU reference.
//!
//! Everything in the summary is concluded from the stored chunks in index order
//! (`run::Accumulator`), so a single run, a resumed run and a merge of shards
//! write the same summary.json except for [`RUN_SPECIFIC_KEYS`]: `elapsed_s`
//! (seconds spent computing, summed over the sessions of a resumed run and over
//! the shards of a merge), `points_per_s` (evaluated / elapsed_s) and `adapter`
//! (the distinct adapters that computed chunks, joined with "; "). The `files`
//! paths follow `--out` as written on the command line.
use serde_json::{json, Value};

use crate::numeric::probability::{clopper_pearson, samples_for_width, wilson_interval};

use crate::eval::cpu::evaluate_cpu;
use crate::eval::metrics::{MetricSpec, PointSet, RecordLayout, SweepError};
use crate::eval::precision::Precision;
use crate::family::parametric::ParametricSystem;
use crate::sweep::plan::{Plan, Points};
use crate::sweep::store::reduce::{Reduction, RunStats};

/// The keys of summary.json that depend on the machine and the moment, not on
/// the plan: the only ones in which a merge of shards (or a resumed run) may
/// differ from a single run on the same backend.
pub const RUN_SPECIFIC_KEYS: [&str; 3] = ["elapsed_s", "points_per_s", "adapter"];

/// Distance from the nominal design to the stability boundary along one axis.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AxisBoundary {
    pub axis: String,
    pub nominal: f64,
    /// Nearest boundary below the nominal value within the axis range, if any.
    pub below: Option<f64>,
    /// Nearest boundary above.
    pub above: Option<f64>,
    /// below/nominal and above/nominal (the relative margins), for nonzero nominal.
    pub below_ratio: Option<f64>,
    pub above_ratio: Option<f64>,
}

/// Spectral abscissa at a single point (CPU reference; NaN-free: unconverged → +∞).
fn abscissa(sys: &ParametricSystem, spec: &MetricSpec, p: &[f64]) -> Result<f64, SweepError> {
    let layout = RecordLayout::new(sys.n_states, sys.n_outputs, spec);
    let mut rec = vec![0.0; layout.len()];
    evaluate_cpu(sys, spec, &PointSet::Samples { params: p }, &mut rec)?;
    Ok(if rec[RecordLayout::CONVERGED] == 1.0 {
        rec[RecordLayout::SPECTRAL_ABSCISSA]
    } else {
        f64::INFINITY
    })
}

/// Boundary crossings along each grid axis through the nominal point, found on a
/// 1025-point line and refined by 60 bisection steps on the spectral abscissa.
pub fn axis_boundaries(
    plan: &Plan,
    sys: &ParametricSystem,
) -> Result<Vec<AxisBoundary>, SweepError> {
    let Points::Grid(axes) = &plan.points else {
        return Ok(Vec::new());
    };
    let spec = MetricSpec {
        eigenvalues: false,
        ride: None,
        max_qr_iterations: 30 * sys.n_states as u32,
    };
    let nominal = plan.family.nominal();
    let mut out = Vec::new();
    for a in axes {
        let x0 = nominal[a.grid.param];
        let n = 1025;
        let xs: Vec<f64> = (0..n)
            .map(|i| {
                let t = i as f64 / (n - 1) as f64;
                if a.grid.log {
                    a.grid.lo * (a.grid.hi / a.grid.lo).powf(t)
                } else {
                    a.grid.lo + (a.grid.hi - a.grid.lo) * t
                }
            })
            .collect();
        let at = |x: f64| {
            let mut p = nominal.clone();
            p[a.grid.param] = x;
            abscissa(sys, &spec, &p)
        };
        let vals: Vec<f64> = xs.iter().map(|&x| at(x)).collect::<Result<_, _>>()?;
        let mut below = None;
        let mut above = None;
        for i in 0..n - 1 {
            let (s1, s2) = (vals[i] < 0.0, vals[i + 1] < 0.0);
            if s1 == s2 {
                continue;
            }
            let (mut lo, mut hi) = (xs[i], xs[i + 1]);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if (at(mid)? < 0.0) == s1 {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let x = 0.5 * (lo + hi);
            if x <= x0 {
                below = Some(x); // keeps the last (nearest) crossing below
            } else if above.is_none() {
                above = Some(x);
            }
        }
        let ratio = |v: Option<f64>| v.filter(|_| x0 != 0.0).map(|v| v / x0);
        out.push(AxisBoundary {
            axis: a.name.clone(),
            nominal: x0,
            below,
            above,
            below_ratio: ratio(below),
            above_ratio: ratio(above),
        });
    }
    Ok(out)
}

/// How a column's `--verify` tolerance scales with the point (see
/// [`VERIFY_TOLERANCES`]). ρ is the point's spectral radius (max |λ|), α its
/// spectral abscissa, |λ|min the smallest eigenvalue modulus, all from the
/// CPU reference in f64.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ToleranceScale {
    /// `factor · ε · ρ + 8 · ε · ρ · min(ρ/g, 1/√ε)`, g the smallest distance
    /// between two reference eigenvalues: a backward-stable eigenvalue solver
    /// moves each eigenvalue by about ε‖A‖ ≈ ε·ρ for a well-conditioned
    /// (balanced) matrix, and a close pair by about ε·ρ²/g, up to √ε·ρ for a
    /// double pole (a Jordan block splits by √ε; issue 23's Dryden filter:
    /// 1.0·√ε·ρ in f32 and f64 on lavapipe).
    SpectralRadius,
    /// `factor · ε · ρ / |λ|min`: a damping ratio ζ = −Re λ / |λ| moves by
    /// δλ / |λ|, largest for the smallest eigenvalue.
    Damping,
    /// `factor · ε · |reference| · max(1, ρ / |α|, κ_o)`: an rms is a
    /// relative quantity whose condition grows like the resolvent norm, about
    /// 1 / (distance to the stability boundary) = 1 / |α| in units of ρ for a
    /// normal A; κ_o ([`response_conditions`]) is the estimate computed from the
    /// reference's own Lyapunov solution, which also sees non-normality and the
    /// cancellation in the output's quadratic form.
    Response,
    /// `factor · ε · |reference| · max(1, ρ / |α|)` plus
    /// [`QUADRATURE_REL`] · |reference|: band mean
    /// squares, weighted rms and peaks come from the pole-placed quadrature
    /// (src/eval/ride.rs), whose tier and split decisions rounding may flip
    /// between backends, changing the value by up to the rule's accuracy.
    Quadrature,
    /// `factor · √ε · max(|reference|, √(P/|P''|))` plus [`PEAK_KERNEL_REL`] ·
    /// |reference| (the kernels' golden section): the top of a peak fixes
    /// its abscissa only to about √ε of its width, since an error εP in the
    /// PSD moves a maximum of curvature P'' by √(2εP/|P''|); the width is
    /// measured at the reference's peak ([`peak_width_hz`]), at least the
    /// frequency itself (a flat maximum, such as a Dryden gust filter's, is
    /// far wider than its frequency).
    PeakAbscissa,
}

/// One row of the `--verify` tolerance table.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct ColumnTolerance {
    /// Column-name prefix (the first matching row applies).
    pub prefix: &'static str,
    pub scale: ToleranceScale,
    /// Multiple of ε (of √ε for [`ToleranceScale::PeakAbscissa`]).
    pub factor: f64,
}

/// The per-column tolerances of `--verify`: the one place they are written.
///
/// A backend value b fails against the CPU f64 reference r when
/// `|b − r| > tolerance`, with the tolerance of the first row whose prefix
/// starts the column's name, computed as [`ToleranceScale`] says with ε the
/// machine epsilon of the backend's precision (f32: 1.19e-7, f64: 2.22e-16;
/// the reference's own f64 rounding is negligible beside an f32 backend's and
/// covered by the factor for an f64 one). Both NaN (absent: an unstable or
/// unconverged point) agree; one NaN fails. Eigenvalue columns (`eig_…`) are
/// compared with the reference eigenvalue nearest to the backend's, so that
/// two modes with nearly equal real parts sorted the other way round agree.
///
/// The factors leave about ten times the worst |b − r| / (ε · scale) measured
/// between lavapipe (f32 and f64) and the CPU with `--verify 300` on 24 × 24
/// versions of the shipped grids and 1000 samples of the Monte Carlo sweep
/// (worst seen: eigenvalues 27, spectral abscissa 22, damping 10, responses
/// 2.8, peak frequency 0 grid steps); change them here. Columns no row matches (parameters, and
/// `stable` / `converged`, which are classifications, not metrics) are not
/// compared as metrics.
///
/// Ride columns are matched by prefix so that new ones (`wk_…`) and changed
/// computations only need a row or a factor here.
pub const VERIFY_TOLERANCES: &[ColumnTolerance] = &[
    ColumnTolerance {
        prefix: "spectral_abscissa",
        scale: ToleranceScale::SpectralRadius,
        factor: 300.0,
    },
    ColumnTolerance {
        prefix: "min_damping",
        scale: ToleranceScale::Damping,
        factor: 100.0,
    },
    ColumnTolerance {
        prefix: "eig_",
        scale: ToleranceScale::SpectralRadius,
        factor: 300.0,
    },
    ColumnTolerance {
        prefix: "rms_",
        scale: ToleranceScale::Response,
        factor: 30.0,
    },
    ColumnTolerance {
        prefix: "wk_",
        scale: ToleranceScale::Quadrature,
        factor: 30.0,
    },
    ColumnTolerance {
        prefix: "peak_psd_",
        scale: ToleranceScale::Quadrature,
        factor: 30.0,
    },
    ColumnTolerance {
        prefix: "iso_margin_",
        scale: ToleranceScale::Quadrature,
        factor: 30.0,
    },
    ColumnTolerance {
        prefix: "peak_freq_hz_",
        scale: ToleranceScale::PeakAbscissa,
        factor: 100.0,
    },
];

/// The peak frequency of the kernels and the CPU reference alike is their
/// golden section's, which stops at 0.618²⁴ ≈ 1e-5 of the bracket between
/// neighbouring peak nodes (about the frequency itself at most): enough for
/// `peak_psd`, whose top is quadratic, but where the two take different
/// refinements (Newton on the partial fractions on one side, golden section
/// on the other: issue 23's Dryden filter, 4.4e-6 apart) they differ by up to
/// that. Allowed relative to the frequency, twice that.
pub const PEAK_KERNEL_REL: f64 = 2e-5;

/// Relative accuracy allowance of the quadrature columns (the rule aims at
/// 1e-10 per interval; a flipped tier changes a band by less than 1e-9).
pub const QUADRATURE_REL: f64 = 1e-8;

/// Classifications (`stable`, `converged`) must agree except where the
/// reference's |spectral abscissa| is within this many ε·ρ of the boundary
/// (the same band as the `spectral_abscissa` tolerance: inside it, the sign
/// of α is not determined at the backend's precision).
pub const BOUNDARY_FACTOR: f64 = 300.0;

/// The tolerance row of a column, if it is compared as a metric.
pub fn column_tolerance(column: &str) -> Option<&'static ColumnTolerance> {
    VERIFY_TOLERANCES
        .iter()
        .find(|t| column.starts_with(t.prefix))
}

/// Worst difference of one column over the verification points.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ColumnCheck {
    pub column: String,
    pub scale: ToleranceScale,
    pub factor: f64,
    pub worst_abs: f64,
    /// Worst |b − r| / |r| (over points with r ≠ 0).
    pub worst_rel: f64,
    /// Worst |b − r| / tolerance (> 1 fails), and where.
    pub worst_ratio: f64,
    pub worst_index: Option<u64>,
    pub failures: usize,
}

/// One disagreement beyond tolerance.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Disagreement {
    pub index: u64,
    /// A metric column, or `stable` / `converged`.
    pub column: String,
    pub backend: f64,
    pub reference: f64,
    /// The tolerance it exceeded (for a classification: the boundary band,
    /// which the reference's |spectral abscissa| lies outside).
    pub tolerance: f64,
}

/// How many disagreements summary.json and stderr list (the first by index).
pub const MAX_LISTED_DISAGREEMENTS: usize = 10;

/// The `--verify` comparison of backend records with the CPU reference.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Verification {
    pub points: usize,
    pub precision: Precision,
    pub epsilon: f64,
    /// True when nothing disagrees beyond tolerance.
    pub passed: bool,
    /// Per compared column.
    pub columns: Vec<ColumnCheck>,
    /// Points whose stability or convergence classification differs.
    pub classification_differences: usize,
    /// Of those, how many lie within the boundary band (allowed).
    pub within_tolerance: usize,
    /// The band, as a multiple of ε·ρ ([`BOUNDARY_FACTOR`]).
    pub boundary_factor: f64,
    /// The widest band over the points (ε·ρ·factor), for the human summary.
    pub boundary_tolerance: f64,
    /// All disagreements beyond tolerance (classifications and metrics).
    pub failures: usize,
    /// The first [`MAX_LISTED_DISAGREEMENTS`] of them, by point index.
    pub first_failures: Vec<Disagreement>,
    /// The tolerance table in force.
    pub tolerances: &'static [ColumnTolerance],
}

/// Spectral radius, smallest eigenvalue modulus and smallest distance between
/// two eigenvalues of each point (CPU, f64); NaN where the eigenvalue
/// iteration did not converge (the distance is ∞ for one state).
fn spectral_scales(
    sys: &ParametricSystem,
    spec: &MetricSpec,
    params: &[f64],
    count: usize,
) -> Result<Vec<(f64, f64, f64)>, SweepError> {
    let eig_spec = MetricSpec {
        eigenvalues: true,
        ride: None,
        max_qr_iterations: spec.max_qr_iterations,
    };
    let layout = RecordLayout::new(sys.n_states, sys.n_outputs, &eig_spec);
    let stride = layout.len();
    let mut rec = vec![0.0; count * stride];
    if count > 0 {
        evaluate_cpu(sys, &eig_spec, &PointSet::Samples { params }, &mut rec)?;
    }
    let e0 = layout.eigenvalues.expect("asked for eigenvalues");
    Ok(rec
        .chunks_exact(stride)
        .map(|r| {
            if r[RecordLayout::CONVERGED] != 1.0 {
                return (f64::NAN, f64::NAN, f64::NAN);
            }
            let n = sys.n_states;
            let eig = |k: usize| (r[e0 + 2 * k], r[e0 + 2 * k + 1]);
            let (hi, lo) = (0..n)
                .map(|k| eig(k).0.hypot(eig(k).1))
                .fold((0.0f64, f64::INFINITY), |(hi, lo), m| {
                    (hi.max(m), lo.min(m))
                });
            let gap = (0..n)
                .flat_map(|k| (k + 1..n).map(move |l| (k, l)))
                .map(|(k, l)| (eig(k).0 - eig(l).0).hypot(eig(k).1 - eig(l).1))
                .fold(f64::INFINITY, f64::min);
            (hi, lo, gap)
        })
        .collect())
}

/// Per output, the condition estimate κ_o of its rms at parameters `p` (NaN
/// where the point has no rms): the relative rounding error of an rms computed
/// through a backward-stable Lyapunov solve is about ε·κ_o with
///
/// ```text
///   κ_o = ½ · cond_L · cancel_o,   cond_L = 2‖Ã‖_F ‖P̃‖_F / ‖W̃‖_F,
///   cancel_o = (Σ_i |c_i| √P_ii)² / (cᵀ P c),
/// ```
///
/// P the reference's own solution of A P + P Aᵀ + W = 0 (W = d dᵀ) and ~ the
/// same problem in states scaled to unit variance (X̃ = D⁻¹ X D⁻¹, Ã = D⁻¹ A D,
/// D = diag(√P_ii)), so that neither factor depends on the states' units.
/// ‖P̃‖/‖W̃‖ is the usual estimate of ‖L⁻¹‖ for the Lyapunov operator L, so
/// cond_L estimates its condition number ‖L‖‖L⁻¹‖ (about ρ/|α| for a normal
/// A; larger with non-normality, e.g. a Padé delay's states), and cancel_o ≥ 1
/// is the cancellation in the output's quadratic form (a suspension travel
/// zb − zu of two large, nearly equal motions).
pub fn response_conditions(sys: &ParametricSystem, p: &[f64]) -> Vec<f64> {
    let n = sys.n_states;
    let no = sys.n_outputs;
    let mut s = vec![0.0; sys.system_entries() + n];
    sys.evaluate(p, &mut s);
    let a = nalgebra::DMatrix::from_row_slice(n, n, &s[..n * n]);
    let d = nalgebra::DVector::from_row_slice(&s[sys.system_entries()..]);
    let w = &d * d.transpose();
    let nan = vec![f64::NAN; no];
    let Ok((sol, _)) = crate::numeric::lyapunov::solve_lyapunov(&a, &w) else {
        return nan;
    };
    let sd: Vec<f64> = (0..n).map(|i| sol[(i, i)].max(0.0).sqrt()).collect();
    if sd.iter().any(|x| !(x.is_finite() && *x > 0.0)) {
        return nan;
    }
    let scaled = |m: &nalgebra::DMatrix<f64>| {
        nalgebra::DMatrix::from_fn(n, n, |i, j| m[(i, j)] / (sd[i] * sd[j]))
    };
    let a_s = nalgebra::DMatrix::from_fn(n, n, |i, j| a[(i, j)] * sd[j] / sd[i]);
    let cond_l = 2.0 * a_s.norm() * scaled(&sol).norm() / scaled(&w).norm();
    (0..no)
        .map(|o| {
            let c = &s[n * (n + o)..n * (n + o + 1)];
            let cv = nalgebra::DVector::from_row_slice(c);
            let ms = (cv.transpose() * &sol * &cv)[(0, 0)];
            let bound: f64 = c.iter().zip(&sd).map(|(ci, si)| ci.abs() * si).sum();
            0.5 * cond_l * bound * bound / ms
        })
        .collect()
}

/// The reference record with each eigenvalue pair replaced by the reference
/// eigenvalue nearest to the backend's pair in the same place: eigenvalues are
/// sorted by real part, and rounding may order two nearly equal ones either way.
fn nearest_eigenvalues(layout: &RecordLayout, backend: &[f64], reference: &[f64]) -> Vec<f64> {
    let mut out = reference.to_vec();
    if let Some(e0) = layout.eigenvalues {
        let n = layout.n_states;
        let pair = |r: &[f64], k: usize| (r[e0 + 2 * k], r[e0 + 2 * k + 1]);
        for k in 0..n {
            let (br, bi) = pair(backend, k);
            if br.is_nan() || bi.is_nan() {
                continue;
            }
            let nearest = (0..n)
                .map(|j| pair(reference, j))
                .filter(|(r, i)| !r.is_nan() && !i.is_nan())
                .min_by(|a, b| {
                    (a.0 - br)
                        .hypot(a.1 - bi)
                        .total_cmp(&(b.0 - br).hypot(b.1 - bi))
                });
            if let Some((r, i)) = nearest {
                out[e0 + 2 * k] = r;
                out[e0 + 2 * k + 1] = i;
            }
        }
    }
    out
}

/// √(P/|P''|) (Hz) at a maximum `f_hz` of output `o`'s PSD P(f) ∝ |y_o(jω̃)|²
/// (`cpu::frequency_response`), by a central second difference whose step
/// grows from 1e-3·f by 4× until the difference is 1e-6 of P (well above
/// its rounding), up to f itself; `None` where P'' is not negative (not a
/// smooth interior maximum) or P cannot be evaluated.
pub fn peak_width_hz(
    sys: &ParametricSystem,
    omega_scale: f64,
    params: &[f64],
    o: usize,
    f_hz: f64,
) -> Option<f64> {
    let psd = |f: f64| {
        crate::eval::cpu::frequency_response(sys, params, omega_scale * f)
            .and_then(|y| y.get(o).map(|z| z.norm_sqr()))
    };
    if !(f_hz > 0.0 && f_hz.is_finite()) {
        return None;
    }
    let p0 = psd(f_hz)?;
    let mut h = 1e-3 * f_hz;
    loop {
        let second = psd(f_hz + h)? - 2.0 * p0 + psd(f_hz - h)?;
        if -second >= 1e-6 * p0 || h >= 0.5 * f_hz {
            let curvature = -second / (h * h);
            return (curvature > 0.0).then(|| (p0 / curvature).sqrt());
        }
        h *= 4.0;
    }
}

/// Recompute the verification points on the CPU and compare them with the
/// backend's records, column by column with [`VERIFY_TOLERANCES`] and the
/// classifications with [`BOUNDARY_FACTOR`]. `precision` is the backend's.
pub fn verify(
    sys: &ParametricSystem,
    spec: &MetricSpec,
    metric_names: &[String],
    points: &[(u64, Vec<f64>, Vec<f64>)],
    precision: Precision,
) -> Result<Verification, SweepError> {
    let eps = precision.epsilon();
    let layout = RecordLayout::new(sys.n_states, sys.n_outputs, spec);
    let stride = layout.len();
    let (cpu, scales) = reference_records(sys, spec, points, stride)?;
    // Which output each `rms_<i>` column is, for its condition estimate.
    let rms_output = column_outputs(&layout, "rms_");
    // Which output each `peak_freq_hz_<i>` column is, for its width.
    let peak_output = column_outputs(&layout, "peak_freq_hz_");
    let (rows, mut columns) = compared_columns(metric_names);
    let (mut differ, mut near) = (0, 0);
    let mut widest_band = 0.0f64;
    let mut failures: Vec<Disagreement> = Vec::new();
    for (j, (idx, _, rec)) in points.iter().enumerate() {
        let c = &cpu[j * stride..(j + 1) * stride];
        let (rho, min_mod, gap) = scales[j];
        // An unconverged reference has no scale: fall back to the nominal's size.
        let rho = if rho.is_finite() && rho > 0.0 {
            rho
        } else {
            sys.nominal.iter().fold(1.0f64, |a, x| a.max(x.abs()))
        };
        let alpha = c[RecordLayout::SPECTRAL_ABSCISSA];
        let band = BOUNDARY_FACTOR * eps * rho;
        widest_band = widest_band.max(band);
        let (classified_differently, within) =
            compare_classifications(*idx, rec, c, alpha, band, &mut failures);
        near += within;
        if classified_differently {
            differ += 1;
            // The metrics of differently classified points are not comparable
            // (absent on one side); the classification is what is reported.
            continue;
        }
        let c = &nearest_eigenvalues(&layout, rec, c);
        let point = PointScale {
            sys,
            spec,
            params: &points[j].1,
            eps,
            rho,
            min_mod,
            gap,
            alpha,
            kappa: if spec.ride.is_some() && c[RecordLayout::STABLE] == 1.0 {
                response_conditions(sys, &points[j].1)
            } else {
                Vec::new()
            },
        };
        for (check, &(k, t)) in columns.iter_mut().zip(&rows) {
            let (b, r) = (rec[k], c[k]);
            if b.is_nan() && r.is_nan() {
                continue;
            }
            let tol = point.tolerance(t, rms_output[k], peak_output[k], r);
            failures.extend(check.record(*idx, b, r, tol, eps));
        }
    }
    let n_fail = failures.len();
    failures.truncate(MAX_LISTED_DISAGREEMENTS);
    Ok(Verification {
        points: points.len(),
        precision,
        epsilon: eps,
        passed: n_fail == 0,
        columns,
        classification_differences: differ,
        within_tolerance: near,
        boundary_factor: BOUNDARY_FACTOR,
        boundary_tolerance: widest_band,
        failures: n_fail,
        first_failures: failures,
        tolerances: VERIFY_TOLERANCES,
    })
}

/// The CPU reference's records of the verification points and the
/// spectral scales at each.
#[allow(clippy::type_complexity)]
fn reference_records(
    sys: &ParametricSystem,
    spec: &MetricSpec,
    points: &[(u64, Vec<f64>, Vec<f64>)],
    stride: usize,
) -> Result<(Vec<f64>, Vec<(f64, f64, f64)>), SweepError> {
    let params: Vec<f64> = points.iter().flat_map(|p| p.1.iter().copied()).collect();
    let mut cpu = vec![0.0; points.len() * stride];
    if !points.is_empty() {
        evaluate_cpu(sys, spec, &PointSet::Samples { params: &params }, &mut cpu)?;
    }
    let scales = spectral_scales(sys, spec, &params, points.len())?;
    Ok((cpu, scales))
}

/// For each record column, the output `<prefix><i>` names (`None` for the
/// other columns).
fn column_outputs(layout: &RecordLayout, prefix: &str) -> Vec<Option<usize>> {
    layout
        .columns
        .iter()
        .map(|c| c.strip_prefix(prefix).and_then(|i| i.parse().ok()))
        .collect()
}

/// The metric columns compared (their index and tolerance row), and an empty
/// check of each.
#[allow(clippy::type_complexity)]
fn compared_columns(
    metric_names: &[String],
) -> (Vec<(usize, &'static ColumnTolerance)>, Vec<ColumnCheck>) {
    let rows: Vec<(usize, &'static ColumnTolerance)> = metric_names
        .iter()
        .enumerate()
        .filter_map(|(k, m)| column_tolerance(m).map(|t| (k, t)))
        .collect();
    let columns: Vec<ColumnCheck> = rows
        .iter()
        .map(|&(k, t)| ColumnCheck {
            column: metric_names[k].clone(),
            scale: t.scale,
            factor: t.factor,
            worst_abs: 0.0,
            worst_rel: 0.0,
            worst_ratio: 0.0,
            worst_index: None,
            failures: 0,
        })
        .collect();
    (rows, columns)
}

/// Compare one point's classifications (`stable`, `converged`): returns
/// whether they differ and how many differences lie within the boundary
/// band; the others are pushed to `failures`.
fn compare_classifications(
    index: u64,
    rec: &[f64],
    c: &[f64],
    alpha: f64,
    band: f64,
    failures: &mut Vec<Disagreement>,
) -> (bool, usize) {
    let mut near = 0;
    let mut classified_differently = false;
    for (k, name) in [
        (RecordLayout::STABLE, "stable"),
        (RecordLayout::CONVERGED, "converged"),
    ] {
        if rec[k] == c[k] || (rec[k].is_nan() && c[k].is_nan()) {
            continue;
        }
        classified_differently = true;
        // Stability may flip inside the boundary band; convergence never
        // silently differs (an unconverged iteration is a failure to report).
        let allowed = k == RecordLayout::STABLE && alpha.abs() <= band;
        if allowed {
            near += 1;
        } else {
            failures.push(Disagreement {
                index,
                column: name.to_string(),
                backend: rec[k],
                reference: c[k],
                tolerance: band,
            });
        }
    }
    (classified_differently, near)
}

/// One verification point's reference scales, which its metrics'
/// tolerances are relative to.
struct PointScale<'a> {
    sys: &'a ParametricSystem,
    spec: &'a MetricSpec,
    params: &'a [f64],
    /// The backend's machine epsilon.
    eps: f64,
    /// Spectral radius, smallest eigenvalue modulus, smallest eigenvalue gap.
    rho: f64,
    min_mod: f64,
    gap: f64,
    /// The reference's spectral abscissa.
    alpha: f64,
    /// Condition estimates of the outputs' responses (empty unless a stable
    /// point with ride metrics).
    kappa: Vec<f64>,
}

impl PointScale<'_> {
    /// The tolerance of a column with tolerance row `t` at reference value
    /// `r` (`rms_output`, `peak_output`: the output the column is of).
    fn tolerance(
        &self,
        t: &ColumnTolerance,
        rms_output: Option<usize>,
        peak_output: Option<usize>,
        r: f64,
    ) -> f64 {
        let (eps, rho, alpha) = (self.eps, self.rho, self.alpha);
        match t.scale {
            ToleranceScale::SpectralRadius => {
                let close = (rho / self.gap).min(1.0 / eps.sqrt());
                t.factor * eps * rho + 8.0 * eps * rho * if close.is_finite() { close } else { 0.0 }
            }
            ToleranceScale::Damping => t.factor * eps * rho / self.min_mod.max(rho * f64::EPSILON),
            ToleranceScale::Response => {
                let k_o = rms_output
                    .and_then(|o| self.kappa.get(o).copied())
                    .filter(|x| x.is_finite())
                    .unwrap_or(0.0);
                t.factor * eps * r.abs() * (rho / alpha.abs()).max(k_o).max(1.0)
            }
            ToleranceScale::Quadrature => {
                t.factor * eps * r.abs() * (rho / alpha.abs()).max(1.0) + QUADRATURE_REL * r.abs()
            }
            ToleranceScale::PeakAbscissa => {
                let width = match (peak_output, &self.spec.ride) {
                    (Some(o), Some(ride)) => {
                        peak_width_hz(self.sys, ride.omega_scale, self.params, o, r)
                    }
                    _ => None,
                };
                t.factor * eps.sqrt() * r.abs().max(width.unwrap_or(0.0))
                    + PEAK_KERNEL_REL * r.abs()
            }
        }
    }
}

impl ColumnCheck {
    /// Fold in one point's backend value `b` against the reference `r`; the
    /// disagreement, where beyond `tol`.
    fn record(&mut self, index: u64, b: f64, r: f64, tol: f64, eps: f64) -> Option<Disagreement> {
        let abs = if b.is_nan() != r.is_nan() {
            // min_damping: a pair the other side counts as real
            // (metrics::REAL_AXIS_SQRT_EPS, ζ > 1 − 32ε) is absent on
            // one side and ≈ 1 on the other; the band is twice that.
            let value = if b.is_nan() { r } else { b };
            if self.scale == ToleranceScale::Damping && value >= 1.0 - 64.0 * eps {
                0.0
            } else {
                f64::INFINITY
            }
        } else {
            (b - r).abs()
        };
        if abs > self.worst_abs {
            self.worst_abs = abs;
        }
        if r != 0.0 && r.is_finite() {
            self.worst_rel = self.worst_rel.max(abs / r.abs());
        }
        let ratio = if abs == 0.0 {
            0.0
        } else if tol > 0.0 {
            abs / tol
        } else {
            f64::INFINITY
        };
        if self.worst_index.is_none() || ratio > self.worst_ratio {
            self.worst_ratio = ratio;
            self.worst_index = Some(index);
        }
        if !(abs <= tol) {
            self.failures += 1;
            return Some(Disagreement {
                index,
                column: self.column.clone(),
                backend: b,
                reference: r,
                tolerance: tol,
            });
        }
        None
    }
}

/// The summary object.
#[allow(clippy::too_many_arguments)]
pub fn summary_json(
    plan: &Plan,
    stats: &RunStats,
    backend: &str,
    adapter: &str,
    precision: Precision,
    boundaries: &[AxisBoundary],
    verification: Option<&Verification>,
    files: &[String],
) -> Value {
    let n = stats.evaluated;
    let unstable = n - stats.stable;
    let mut s = json!({
        "title": plan.title,
        "sweep_file": plan.source,
        "suspension": plan.family.suspension().map(|s| s.name()),
        "model": plan.family.model().map(|m| m.model.name.clone()),
        "parameters": plan.family.names,
        "points": plan.count(),
        "evaluated": n,
        "interrupted": stats.interrupted,
        "backend": backend,
        "adapter": adapter,
        "precision": precision,
        "elapsed_s": stats.elapsed_s,
        "points_per_s": if stats.elapsed_s > 0.0 { n as f64 / stats.elapsed_s } else { 0.0 },
        "stable_fraction": if n > 0 { stats.stable as f64 / n as f64 } else { 0.0 },
        "unconverged": stats.unconverged,
        "eigenvalue_unit": format!("1/{}", plan.family.time_unit_name()),
        "worst_point": stats.worst.as_ref().map(|(i, p, a)| json!({
            "index": i,
            "params": plan.family.names.iter().zip(p).map(|(k, v)| (k.clone(), json!(v))).collect::<serde_json::Map<_, _>>(),
            "spectral_abscissa": a,
        })),
        "worst_points": stats.worst_by_metric.iter().map(|(m, w)| (m.clone(), w.as_ref().map(|(i, p, v)| json!({
            "index": i,
            "params": plan.family.names.iter().zip(p).map(|(k, v)| (k.clone(), json!(v))).collect::<serde_json::Map<_, _>>(),
            "value": v,
            "worst_is": Reduction::of(m).words(),
        })).unwrap_or(Value::Null))).collect::<serde_json::Map<_, _>>(),
        "nominal": plan.family.names.iter().zip(plan.family.nominal()).map(|(k, v)| (k.clone(), json!(v))).collect::<serde_json::Map<_, _>>(),
        "files": files,
    });
    if stats.worst.is_none() {
        // Absent (NaN) abscissas are ignored; say why there is no worst point.
        s["worst_point_absent"] = json!(if n == 0 {
            "no point was evaluated".to_string()
        } else {
            format!("no point has a spectral abscissa: all {n} evaluated points are unconverged (absent values are ignored)")
        });
    }
    if matches!(plan.points, Points::Samples(_)) {
        let (lo, hi) = wilson_interval(unstable, n, 1.959964);
        s["probability_unstable"] = json!({
            "estimate": if n > 0 { unstable as f64 / n as f64 } else { 0.0 },
            "unstable": unstable,
            "samples": n,
            "wilson_95": [lo, hi],
        });
        if let Ok((cl, ch)) = clopper_pearson(unstable, n, 0.95) {
            s["probability_unstable"]["clopper_pearson_95"] = json!([cl, ch]);
        }
        // Samples a 95 % interval of a given full width would need at this estimate.
        let p = if n > 0 {
            unstable as f64 / n as f64
        } else {
            0.5
        };
        let needed: serde_json::Map<String, Value> = [0.01, 0.001, 0.0001]
            .iter()
            .filter_map(|&w| {
                samples_for_width(p, w, 1.959964)
                    .ok()
                    .map(|k| (format!("{w}"), json!(k)))
            })
            .collect();
        s["probability_unstable"]["samples_for_width_95"] = json!(needed);
        if let Points::Samples(samples) = &plan.points {
            if let Some(w) = samples.interval_width {
                let (lo, hi) = wilson_interval(unstable, n, 1.959964);
                s["probability_unstable"]["requested_width"] = json!({
                    "width": w,
                    "samples_needed": samples_for_width(p, w, 1.959964).ok(),
                    "met": hi - lo <= w,
                });
            }
        }
    }
    if !boundaries.is_empty() {
        s["nominal_distance_to_boundary"] = json!(boundaries);
    }
    if let Some(v) = verification {
        s["verify"] = json!(v);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::metrics::grid_point;
    use crate::sweep::spec::{column_names, grid_axes, metric_spec};

    const PLAN: &str = r#"
title = "verify"
suspension = "active"
[[axis]]
param = "path.h_r"
scale = [0.2, 1.0]
steps = 4
[metrics]
ride = true
stations = ["cg"]
"#;

    type Points = Vec<(u64, Vec<f64>, Vec<f64>)>;

    /// The plan's system, spec, metric names and the CPU records of its 4 points.
    fn setup() -> (ParametricSystem, MetricSpec, Vec<String>, Points) {
        let plan = Plan::from_toml(PLAN, "verify", None).unwrap();
        let sys = plan.family.parametric().unwrap();
        let spec = metric_spec(&plan);
        let layout = RecordLayout::new(sys.n_states, sys.n_outputs, &spec);
        let (_, names) = column_names(&plan, &layout);
        let (axes, nominal) = (grid_axes(&plan), plan.family.nominal());
        let mut points = Vec::new();
        for i in 0..4 {
            let mut p = vec![0.0; sys.vars.len()];
            grid_point(&axes, &nominal, i, &mut p);
            let mut rec = vec![0.0; layout.len()];
            evaluate_cpu(&sys, &spec, &PointSet::Samples { params: &p }, &mut rec).unwrap();
            points.push((i, p, rec));
        }
        (sys, spec, names, points)
    }

    /// A fixed system (no swept variables): S = [A; C] and the noise d.
    fn fixed(a: &[f64], c: &[f64], d: &[f64]) -> ParametricSystem {
        let n = d.len();
        let mut nominal = a.to_vec();
        nominal.extend_from_slice(c);
        ParametricSystem {
            n_states: n,
            n_outputs: c.len() / n,
            nominal,
            noise: d.to_vec(),
            vars: Vec::new(),
            terms: Vec::new(),
            programs: Default::default(),
        }
    }

    #[test]
    fn response_conditions_see_scale_non_normality_and_cancellation() {
        // One state: x' = −a x + w, P = 1/(2a): cond_L = 1, no cancellation,
        // κ = ½, whatever a and the output's scale.
        for (a, c) in [(1.0, 1.0), (1e4, 3e-5)] {
            let k = response_conditions(&fixed(&[-a], &[c], &[1.0]), &[]);
            assert!((k[0] - 0.5).abs() < 1e-12, "{k:?}");
        }
        // Non-normal: A = R [[−1, M], [0, −1]] Rᵀ (R a rotation by 30°, so
        // that no diagonal scaling of the states undoes it) has ρ/|α| = 1 for
        // every M, but its Lyapunov operator's condition grows with M.
        let jordan = |m: f64| {
            let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
            let r = nalgebra::Matrix2::new(c, -s, s, c);
            let a = r * nalgebra::Matrix2::new(-1.0, m, 0.0, -1.0) * r.transpose();
            let d = r * nalgebra::Vector2::new(0.0, 1.0);
            let a = [a[(0, 0)], a[(0, 1)], a[(1, 0)], a[(1, 1)]];
            response_conditions(&fixed(&a, &[1.0, 0.0], &[d[0], d[1]]), &[])[0]
        };
        assert!(
            jordan(1e3) > 100.0 * jordan(1.0),
            "{} vs {}",
            jordan(1e3),
            jordan(1.0)
        );
        // Cancellation: two nearly equal motions (one noise drives both) and
        // their difference as the output; κ grows like 1/δ².
        let diff = |delta: f64| {
            response_conditions(
                &fixed(
                    &[-1.0, 0.0, 0.0, -1.0 - delta],
                    &[1.0, -1.0, 1.0, 0.0],
                    &[1.0, 1.0],
                ),
                &[],
            )
        };
        let (k1, k2) = (diff(1e-2), diff(1e-4));
        assert!(k2[0] > 1e3 * k1[0], "{k1:?} {k2:?}");
        // The second output (x1 alone) has no cancellation: κ as for the
        // well-conditioned operator.
        assert!(k2[1] < 10.0, "{k2:?}");
        // No rms (unstable): NaN, so the tolerance falls back to ρ/|α|.
        assert!(response_conditions(&fixed(&[1.0], &[1.0], &[1.0]), &[])[0].is_nan());
    }

    #[test]
    fn identical_records_pass() {
        let (sys, spec, names, points) = setup();
        let v = verify(&sys, &spec, &names, &points, Precision::F32).unwrap();
        assert!(v.passed && v.failures == 0, "{v:?}");
        assert!(v.columns.iter().any(|c| c.column == "rms_accel_g_cg"));
        assert!(v.columns.iter().all(|c| c.column != "stable"));
    }

    #[test]
    fn a_metric_beyond_its_tolerance_fails_naming_the_point() {
        let (sys, spec, names, mut points) = setup();
        let k = names.iter().position(|n| n == "rms_accel_g_cg").unwrap();
        let r = points[2].2[k];
        assert!(r > 0.0, "point 2 is stable and has an rms");
        // Far inside the f32 tolerance: passes.
        points[2].2[k] = r * (1.0 + 1e-6);
        assert!(
            verify(&sys, &spec, &names, &points, Precision::F32)
                .unwrap()
                .passed
        );
        // The same difference is far outside the f64 tolerance.
        let v = verify(&sys, &spec, &names, &points, Precision::F64).unwrap();
        assert!(!v.passed);
        let d = &v.first_failures[0];
        assert_eq!((d.index, d.column.as_str()), (2, "rms_accel_g_cg"));
        assert_eq!((d.backend, d.reference), (r * (1.0 + 1e-6), r));
        // 1 % is outside either.
        points[2].2[k] = r * 1.01;
        let v = verify(&sys, &spec, &names, &points, Precision::F32).unwrap();
        assert_eq!(v.failures, 1);
        let c = v
            .columns
            .iter()
            .find(|c| c.column == "rms_accel_g_cg")
            .unwrap();
        assert!(c.worst_ratio > 1.0 && c.worst_index == Some(2));
    }

    #[test]
    fn a_classification_difference_away_from_the_boundary_fails() {
        let (sys, spec, names, mut points) = setup();
        let a = points[1].2[RecordLayout::SPECTRAL_ABSCISSA];
        assert!(a < -1e-3, "point 1 is clearly stable: {a}");
        points[1].2[RecordLayout::STABLE] = 0.0;
        let v = verify(&sys, &spec, &names, &points, Precision::F32).unwrap();
        assert!(!v.passed);
        assert_eq!(v.classification_differences, 1);
        assert_eq!(v.within_tolerance, 0);
        let d = &v.first_failures[0];
        assert_eq!((d.index, d.column.as_str()), (1, "stable"));
        assert_eq!((d.backend, d.reference), (0.0, 1.0));
    }

    #[test]
    fn every_ride_column_has_a_tolerance() {
        let (_, _, names, _) = setup();
        for n in &names {
            let compared = column_tolerance(n).is_some();
            let classification = n == "stable" || n == "converged";
            assert!(compared != classification, "{n}");
        }
        assert!(column_tolerance("wk_rms_cg").is_some());
    }
}
