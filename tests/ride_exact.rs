//! The ride columns are the quantities their names say, to the accuracy the
//! docs state (src/eval/metrics.rs, src/eval/ride.rs), on both backends.
//!
//! This test exists because v0.1's ride columns were sums on a 256-point grid,
//! off by up to 75 % near the stability boundary. It checks, on the CPU
//! reference and on every GPU precision of the adapter (lavapipe in CI):
//!
//! * rms against closed forms: a damped oscillator x'' + 2ζω x' + ω² x = η has
//!   displacement variance 1/(4ζω³) exactly, for ζ from 1e-5 to 1 (ζ = 1 is a
//!   defective double root), in a similarity-transformed (non-Hessenberg)
//!   basis; ≤ 1e-9 relative in f64, ≤ 1e-3 in f32 for ζ ≥ 1e-3 (κ ≤ 1e3, below);
//! * peak PSD and its frequency against the closed form
//!   2/(4ζ²ω⁴(1 − ζ²)) at ω√(1 − 2ζ²), ≤ 1e-6 relative (f64);
//! * every one-third-octave band mean square (iso_margin with one judged band
//!   at a time) and the W_k-weighted rms against an independent adaptive
//!   Gauss–Kronrod reference on the full-matrix complex-LU frequency response,
//!   for a four-state system with a resonance of ζ from 1e-5 to 1, placed inside
//!   a band and exactly on a band edge: ≤ 1e-6 relative (f64);
//! * bands summed plus the two tails (reference quadrature) = the Lyapunov
//!   total, ≤ 1e-6 relative;
//! * the real vehicle: rms of active and passive grids away from and up to the
//!   stability boundary (a mode of ζ ≈ 1e-5) against the analysis path's
//!   Lyapunov solve (`numeric::lyapunov`, what `analyze` prints), ≤ 1e-9 (f64),
//!   ≤ 1e-3 (f32) where κ = ρ(A)/|max Re λ| ≤ 1e3 (the responses' condition).
//!
//! Each test runs as `NAME::cpu`, `NAME::gpu_f32` and `NAME::gpu_f64`
//! (`common::backend_tests!`); the analysis path's references are computed
//! once per grid and shared.
// `!(err <= tol)` on purpose: a NaN error must fail, not pass.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

mod common;

use common::TestBackend;

use nalgebra::{DMatrix, DVector};
use ridesweep::analysis::iso2631::Weighting;
use ridesweep::analysis::spectra::FrequencyResponse;
use ridesweep::eval::cpu::frequency_response;
use ridesweep::eval::metrics::{MetricSpec, PointSet, RecordLayout, RideSpec};
use ridesweep::eval::ride::WeightedRmsSpec;
use ridesweep::family::parametric::ParametricSystem;
use ridesweep::numeric::quadrature::{integrate, integrate_to_infinity};
use ridesweep::numeric::search::golden_max;
use ridesweep::sweep::plan::Plan;
use ridesweep::sweep::spec::{grid_axes, try_metric_spec};
use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

const TAU: f64 = std::f64::consts::TAU;

/// Damping ratios of the hard points.
const ZETAS: [f64; 7] = [1e-5, 1e-4, 1e-3, 1e-2, 0.1, 0.5, 1.0];

/// A system with no swept parameters: S = [A; C], noise d.
fn fixed_system(a: &DMatrix<f64>, c: &DMatrix<f64>, d: &[f64]) -> ParametricSystem {
    let n = a.nrows();
    let mut nominal: Vec<f64> = (0..n * n).map(|k| a[(k / n, k % n)]).collect();
    nominal.extend((0..c.nrows() * n).map(|k| c[(k / n, k % n)]));
    ParametricSystem {
        programs: Default::default(),
        n_states: n,
        n_outputs: c.nrows(),
        nominal,
        noise: d.to_vec(),
        vars: vec![],
        terms: vec![],
    }
}

/// A well-conditioned, non-triangular similarity T (so that A is not already in
/// Hessenberg or block form).
fn similarity(n: usize) -> DMatrix<f64> {
    DMatrix::from_fn(n, n, |i, j| {
        if i == j {
            1.5
        } else {
            ((i * 5 + j * 3) % 7) as f64 * 0.1 - 0.3
        }
    })
}

/// Transform x = T z: A ← T⁻¹ A T, d ← T⁻¹ d, C ← C T.
fn transformed(a: &DMatrix<f64>, c: &DMatrix<f64>, d: &[f64]) -> ParametricSystem {
    let t = similarity(a.nrows());
    let ti = t.clone().try_inverse().unwrap();
    let a2 = &ti * a * &t;
    let dv = &ti * DVector::from_column_slice(d);
    let c2 = c * &t;
    fixed_system(&a2, &c2, dv.as_slice())
}

/// One record of a parameter-free system on `backend`.
fn run(
    sys: &ParametricSystem,
    spec: &MetricSpec,
    backend: TestBackend,
) -> (RecordLayout, Vec<f64>) {
    let layout = RecordLayout::new(sys.n_states, sys.n_outputs, spec);
    let pts = PointSet::Grid {
        axes: &[],
        nominal: &[],
        first: 0,
        count: 1,
    };
    let mut out = vec![f64::NAN; layout.len()];
    backend
        .evaluate(sys, spec, &pts, &mut out)
        .unwrap_or_else(|e| panic!("{}: {e}", backend.name()));
    (layout, out)
}

/// The oscillator x'' + 2ζω x' + ω² x = η, output x, in a transformed basis.
fn oscillator(zeta: f64, omega: f64) -> ParametricSystem {
    let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -omega * omega, -2.0 * zeta * omega]);
    let c = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
    transformed(&a, &c, &[0.0, 1.0])
}

fn spec_with(ride: RideSpec) -> MetricSpec {
    MetricSpec {
        eigenvalues: false,
        ride: Some(ride),
        max_qr_iterations: 200,
    }
}

fn oscillator_rms_and_peak_are_the_closed_forms(backend: TestBackend) {
    let omega = 2.0; // dimensionless; f = ω/2π with omega_scale 2π
    let mut failures = Vec::new();
    let (rms_tol, peak_tol) = if backend.is_f32() {
        (1e-3, 1e-3)
    } else {
        (1e-9, 1e-6)
    };
    for &zeta in &ZETAS {
        if backend.is_f32() && zeta < 1e-3 {
            continue; // f32 rounding of A alone moves such a mode by more (see metrics docs)
        }
        let sys = oscillator(zeta, omega);
        let ride = RideSpec::new((0.01, 10.0), TAU, vec![2.0], 1, &[], None).unwrap();
        let (layout, rec) = run(&sys, &spec_with(ride), backend);
        let rms = rec[layout.rms.unwrap()];
        let exact = (1.0 / (4.0 * zeta * omega.powi(3))).sqrt();
        let err = (rms - exact).abs() / exact;
        if !(err <= rms_tol) {
            failures.push(format!(
                "{} ζ {zeta:e}: rms {rms} vs exact {exact} (rel {err:e})",
                backend.name()
            ));
        }
        if zeta < 0.5 {
            let peak = rec[layout.peak_psd.unwrap()];
            let f_peak = rec[layout.peak_freq_hz.unwrap()];
            let exact_peak = 2.0 / (4.0 * zeta * zeta * omega.powi(4) * (1.0 - zeta * zeta));
            let exact_f = omega * (1.0 - 2.0 * zeta * zeta).sqrt() / TAU;
            let ep = (peak - exact_peak).abs() / exact_peak;
            // Near the top of a peak of half-width ζf the value is
            // insensitive to the abscissa: judge f by the PSD it gives.
            let ef = (f_peak - exact_f).abs() / (zeta * exact_f).max(1e-300);
            if !(ep <= peak_tol) || !(ef <= 1e-2) {
                failures.push(format!(
                        "{} ζ {zeta:e}: peak {peak:e} at {f_peak} Hz vs {exact_peak:e} at {exact_f} Hz (rel {ep:e}, {ef:e} half-widths)",
                        backend.name()
                    ));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
common::backend_tests!(oscillator_rms_and_peak_are_the_closed_forms);

/// Four states: an oscillator of damping ζ at f0 Hz driven through a
/// first-order filter, plus a well-damped second mode; output: the
/// oscillator's acceleration-like row (strictly proper).
fn four_state(zeta: f64, f0: f64) -> ParametricSystem {
    let w = TAU * f0; // dimensionless with omega_scale 2π
    let w2 = TAU * 3.7;
    let a = DMatrix::from_row_slice(
        4,
        4,
        &[
            0.0,
            1.0,
            0.0,
            0.0, //
            -w * w,
            -2.0 * zeta * w,
            0.3 * w * w,
            0.0, //
            0.0,
            0.0,
            0.0,
            1.0, //
            0.2 * w2 * w2,
            0.0,
            -w2 * w2,
            -2.0 * 0.4 * w2,
        ],
    );
    let c = DMatrix::from_row_slice(1, 4, &[-w * w, -2.0 * zeta * w, 0.3 * w * w, 0.0]);
    transformed(&a, &c, &[0.0, 1.0, 0.0, 0.5])
}

/// Reference ∫ PSD over [lo, hi] by adaptive Gauss–Kronrod, split at the
/// resonances inside (an adaptive rule can miss a peak it never samples).
fn reference_band(psd: &dyn Fn(f64) -> f64, lo: f64, hi: f64, resonances: &[f64]) -> f64 {
    let mut cuts = vec![lo];
    cuts.extend(resonances.iter().copied().filter(|&r| r > lo && r < hi));
    cuts.push(hi);
    cuts.windows(2)
        .map(|w| integrate(psd, w[0], w[1], 1e-12).expect("reference quadrature"))
        .sum()
}

fn third_octaves(first: i32, last: i32) -> Vec<(f64, f64)> {
    (first..=last)
        .map(|n| {
            let n = f64::from(n);
            (
                10f64.powf((2.0 * n - 1.0) / 20.0),
                10f64.powf((2.0 * n + 1.0) / 20.0),
            )
        })
        .collect()
}

fn bands_and_weighted_rms_match_an_adaptive_reference(backend: TestBackend) {
    let bands = third_octaves(-3, 15); // 0.5 … 31.6 Hz
    let edge = bands[5].1; // resonance exactly on a band edge
    let mut failures = Vec::new();
    let mut worst = (0.0f64, String::new());
    let tol = if backend.is_f32() { 1e-3 } else { 1e-6 };
    for &zeta in &ZETAS {
        if backend.is_f32() && zeta < 1e-3 {
            continue;
        }
        for &f0 in &[2.1, edge] {
            let sys = four_state(zeta, f0);
            let psd = |f: f64| {
                let y = frequency_response(&sys, &[], TAU * f).expect("response");
                2.0 * y[0].norm_sqr()
            };
            let res = [f0, 3.7];
            let mut check = |what: String, got: f64, want: f64| {
                let err = (got - want).abs() / want.abs().max(1e-300);
                if err > worst.0 {
                    worst = (err, what.clone());
                }
                if !(err <= tol) {
                    failures.push(format!(
                        "{what}: {got:e} vs reference {want:e} (rel {err:e})"
                    ));
                }
            };
            // Each band alone as the only judged band (limit 1): iso_margin
            // is then √(band mean square).
            for (b, &(lo, hi)) in bands.iter().enumerate() {
                let ride =
                    RideSpec::new((lo, hi), TAU, vec![2.0], 1, &[(lo, hi, 1.0)], None).unwrap();
                let (layout, rec) = run(&sys, &spec_with(ride), backend);
                let got = rec[layout.iso_margin.unwrap()].powi(2);
                let want = reference_band(&psd, lo, hi, &res);
                check(
                    format!(
                        "{} ζ {zeta:e} f0 {f0:.4} band {b} [{lo:.3}, {hi:.3}]",
                        backend.name()
                    ),
                    got,
                    want,
                );
            }
            // W_k over 0.5–80 Hz (unit factor 1: output already in m/s²).
            let wk = WeightedRmsSpec::new(Weighting::Wk, 0.5, 80.0, 1.0);
            let wsq = |f: f64| wk.magnitude_squared(f) * psd(f);
            let want = reference_band(&wsq, 0.5, 80.0, &res).sqrt();
            let ride = RideSpec::new((0.1, 80.0), TAU, vec![2.0], 1, &[], Some(wk)).unwrap();
            let (layout, rec) = run(&sys, &spec_with(ride), backend);
            check(
                format!("{} ζ {zeta:e} f0 {f0:.4} wk_rms", backend.name()),
                rec[layout.wk_rms.unwrap()],
                want,
            );
            // Bands tiling 0.5–31.6 Hz, plus the tails, give the total
            // (the reference's own consistency: on the CPU).
            if backend == TestBackend::Cpu {
                let mut sum = 0.0;
                for &(lo, hi) in &bands {
                    let ride =
                        RideSpec::new((lo, hi), TAU, vec![2.0], 1, &[(lo, hi, 1.0)], None).unwrap();
                    let (layout, rec) = run(&sys, &spec_with(ride), backend);
                    sum += rec[layout.iso_margin.unwrap()].powi(2);
                }
                let head = reference_band(&psd, 1e-12, bands[0].0, &res);
                let tail = integrate_to_infinity(psd, bands[bands.len() - 1].1, 1e-12)
                    .expect("tail quadrature");
                let (layout, rec) = run(
                    &sys,
                    &spec_with(RideSpec::new((0.5, 1.0), TAU, vec![2.0], 1, &[], None).unwrap()),
                    backend,
                );
                let total = rec[layout.rms.unwrap()].powi(2);
                check(
                    format!("cpu ζ {zeta:e} f0 {f0:.4}: Σ bands + tails vs Lyapunov total"),
                    head + sum + tail,
                    total,
                );
            }
        }
    }
    eprintln!(
        "{}: worst relative error vs the reference: {:e} at {}",
        backend.name(),
        worst.0,
        worst.1
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
common::backend_tests!(bands_and_weighted_rms_match_an_adaptive_reference);

/// An independent peak search for the peak columns: the largest PSD over
/// `range` of psd_scale·|c (j·ws·f I − A)⁻¹ d|², from the analysis path's
/// `FrequencyResponse` (nalgebra's LU, not the sweep's Schur or Hessenberg
/// solves) on 4000 log-spaced nodes, plus nodes graded around every pole
/// (f_k ± γ_k·2^j, j = −3 … 12), then golden section in the brackets of
/// every local maximum of at least half the largest.
fn dense_peak(
    a: &DMatrix<f64>,
    row: &[f64],
    d: &[f64],
    ws: f64,
    scale: f64,
    range: (f64, f64),
) -> f64 {
    // FrequencyResponse's PSD is 2τ·k²|H(j 2π f τ)|²: τ = ws/2π and
    // k = √(scale/2τ) give the sweep's psd_scale·|H(j ws f)|².
    let tau = ws / TAU;
    let k = (scale / (2.0 * tau)).sqrt();
    let fr = FrequencyResponse::new(a, &DVector::from_column_slice(d), tau);
    let row = DVector::from_column_slice(row);
    let psd = |f: f64| fr.psd(&row, k, f);
    let (lo, hi) = range;
    let mut nodes: Vec<f64> = (0..4000)
        .map(|k| lo * (hi / lo).powf(k as f64 / 3999.0))
        .collect();
    for e in a.complex_eigenvalues().iter().filter(|e| e.im >= 0.0) {
        let (fk, gk) = (e.im / ws, e.re.abs() / ws);
        nodes.push(fk);
        for j in -3..=12 {
            nodes.push(fk + gk * 2f64.powi(j));
            nodes.push(fk - gk * 2f64.powi(j));
        }
    }
    nodes.retain(|f| *f >= lo && *f <= hi);
    nodes.sort_by(f64::total_cmp);
    nodes.dedup();
    let vals: Vec<f64> = nodes.iter().map(|&f| psd(f)).collect();
    let best = vals.iter().cloned().fold(0.0, f64::max);
    let mut peak = best;
    for j in 1..nodes.len() - 1 {
        if vals[j] >= vals[j - 1] && vals[j] >= vals[j + 1] && vals[j] >= 0.5 * best {
            peak = peak.max(golden_max(nodes[j - 1], nodes[j + 1], 80, psd).1);
        }
    }
    peak
}

/// What the analysis path says about each point of a grid: the rms of each
/// output (None where it finds the point unstable), the largest PSD of each
/// accel output by `dense_peak`, and κ = ρ(A)/|α(A)|, the condition of the
/// responses (f32 is held to 1e-3 only where κ ≤ 1e3).
struct AnalysisReference {
    rms: Vec<Option<Vec<f64>>>,
    peak: Vec<Vec<f64>>,
    kappa: Vec<f64>,
}

/// The [`AnalysisReference`] of the grid of `toml`, computed once per grid
/// (`label`) and shared by the backends' tests.
fn analysis_reference(toml: &str, label: &str) -> Arc<AnalysisReference> {
    static CACHE: OnceLock<Mutex<HashMap<String, Arc<AnalysisReference>>>> = OnceLock::new();
    let mut cache = CACHE
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    let entry = cache.entry(label.to_string()).or_insert_with(|| {
        let plan = Plan::from_toml(toml, label, None).expect("plan");
        let sys = plan.family.parametric().expect("parametric");
        let spec = try_metric_spec(&plan).expect("spec");
        let axes = grid_axes(&plan);
        let nominal = plan.family.nominal();
        let pts = PointSet::Grid {
            axes: &axes,
            nominal: &nominal,
            first: 0,
            count: plan.count(),
        };
        let scales = plan.family.output_scales();
        let n = sys.n_states;
        let mut reference = AnalysisReference {
            rms: Vec::new(),
            peak: Vec::new(),
            kappa: Vec::new(),
        };
        let mut p = vec![0.0; nominal.len()];
        for i in 0..plan.count() {
            pts.point(i, &mut p);
            let system = plan.family.tracv().unwrap().system(&p);
            let eig = system.a.complex_eigenvalues();
            let rho = eig.iter().map(|e| e.norm()).fold(0.0, f64::max);
            let alpha = eig.iter().map(|e| e.re).fold(f64::NEG_INFINITY, f64::max);
            reference.kappa.push(rho / alpha.abs());
            let Ok((cov, _)) = system.covariance() else {
                reference.rms.push(None);
                reference.peak.push(Vec::new());
                continue;
            };
            let (s, noise) = plan.family.assemble(&p);
            let rms: Vec<f64> = (0..sys.n_outputs)
                .map(|r| {
                    let row = DVector::from_column_slice(&s[(n + r) * n..(n + r + 1) * n]);
                    scales[r] * (row.transpose() * &cov * &row)[(0, 0)].sqrt()
                })
                .collect();
            reference.rms.push(Some(rms));
            let ride = spec.ride.as_ref().expect("ride");
            let a = DMatrix::from_row_slice(n, n, &s[..n * n]);
            reference.peak.push(
                (0..ride.n_accel)
                    .map(|r| {
                        let row = &s[(n + r) * n..(n + r + 1) * n];
                        dense_peak(
                            &a,
                            row,
                            &noise,
                            ride.omega_scale,
                            ride.psd_scale[r],
                            ride.peak_range_hz,
                        )
                    })
                    .collect(),
            );
        }
        Arc::new(reference)
    });
    Arc::clone(entry)
}

/// The real vehicle on grids from a sweep file's text, on `backend`: rms
/// against the analysis path's Lyapunov solve of the same system, and the
/// peak columns against `dense_peak`; `light_mode`: the grid must reach a
/// mode of ζ < 1e-4 (judged on the CPU reference).
fn vehicle_grid_against_analysis(
    toml: &str,
    label: &str,
    light_mode: bool,
    backend: TestBackend,
) -> Vec<String> {
    let reference = analysis_reference(toml, label);
    let plan = Plan::from_toml(toml, label, None).expect("plan");
    let sys = plan.family.parametric().expect("parametric");
    let spec = try_metric_spec(&plan).expect("spec");
    let axes = grid_axes(&plan);
    let nominal = plan.family.nominal();
    let count = plan.count();
    let pts = PointSet::Grid {
        axes: &axes,
        nominal: &nominal,
        first: 0,
        count,
    };
    let layout = RecordLayout::new(sys.n_states, sys.n_outputs, &spec);
    let mut failures = Vec::new();
    let mut min_zeta = f64::INFINITY;
    let mut out = vec![f64::NAN; count as usize * layout.len()];
    backend
        .evaluate(&sys, &spec, &pts, &mut out)
        .unwrap_or_else(|e| panic!("{}: {e}", backend.name()));
    let mut worst = (0.0f64, 0u64);
    let mut stable = 0;
    let mut worst_peak = 0.0f64;
    for (i, rec) in out.chunks(layout.len()).enumerate() {
        let zeta = rec[RecordLayout::MIN_DAMPING];
        let Some(want) = &reference.rms[i] else {
            if rec[RecordLayout::STABLE] == 1.0 && rec[RecordLayout::SPECTRAL_ABSCISSA] < -1e-9 {
                failures.push(format!(
                    "{label} {} point {i}: stable here, unstable for the analysis path",
                    backend.name()
                ));
            }
            continue;
        };
        if rec[RecordLayout::STABLE] != 1.0 {
            continue; // classification at the boundary is the eigen tests' business
        }
        stable += 1;
        if backend == TestBackend::Cpu {
            min_zeta = min_zeta.min(zeta);
        }
        let tol = if backend.is_f32() {
            if !(reference.kappa[i] <= 1e3) {
                continue;
            }
            1e-3
        } else {
            1e-9
        };
        for (r, w) in reference.peak[i].iter().enumerate() {
            let got = rec[layout.peak_psd.unwrap() + r];
            let err = (got - w).abs() / w;
            worst_peak = worst_peak.max(err);
            if !(err <= f64::max(tol, 1e-6)) {
                failures.push(format!(
                    "{label} {} point {i} (ζ {zeta:e}) {}: peak {got} at {} Hz vs dense search {w} (rel {err:e})",
                    backend.name(),
                    layout.columns[layout.peak_psd.unwrap() + r],
                    rec[layout.peak_freq_hz.unwrap() + r]
                ));
            }
        }
        for (r, w) in want.iter().enumerate() {
            let got = rec[layout.rms.unwrap() + r];
            let err = (got - w).abs() / w;
            if err > worst.0 {
                worst = (err, i as u64);
            }
            if !(err <= tol) {
                failures.push(format!(
                    "{label} {} point {i} (ζ {zeta:e}) {}: rms {got} vs analysis {w} (rel {err:e})",
                    backend.name(),
                    layout.columns[layout.rms.unwrap() + r]
                ));
            }
        }
    }
    eprintln!(
        "{label} {}: {stable} stable points, worst rms error {:e} at point {}, worst peak error {worst_peak:e}",
        backend.name(),
        worst.0,
        worst.1
    );
    if light_mode && backend == TestBackend::Cpu && !(min_zeta < 1e-4) {
        failures.push(format!(
            "{label}: least damping {min_zeta:e}: the grid does not reach a light mode"
        ));
    }
    failures
}

/// A sweep file of the report's critical paths (`path.h_r` × `path.th_r`,
/// both scaled over [lo, hi] in `steps` steps) with the c.g. and rear ride.
fn critical_paths(lo: f64, hi: f64, steps: u32) -> String {
    format!(
        r#"
suspension = "active"
[[axis]]
param = "path.h_r"
scale = [{lo:?}, {hi:?}]
steps = {steps}
[[axis]]
param = "path.th_r"
scale = [{lo:?}, {hi:?}]
steps = {steps}
[metrics]
ride = true
stations = ["cg", "rear"]
"#
    )
}

fn real_vehicle_rms_equals_the_lyapunov_of_analyze(backend: TestBackend) {
    let mut failures = Vec::new();
    // Toward the oscillatory boundary of C_L_Dh (crossing at 0.43428 × nominal).
    failures.extend(vehicle_grid_against_analysis(
        r#"
suspension = "active"
[[axis]]
param = "derivatives.CL_Dh"
scale = [0.43429, 0.7]
steps = 24
[metrics]
ride = true
stations = ["cg", "rear"]
"#,
        "active CL_Dh",
        true,
        backend,
    ));
    // The report's critical paths, across the boundary.
    failures.extend(vehicle_grid_against_analysis(
        &critical_paths(0.0, 2.0, 9),
        "active paths",
        false,
        backend,
    ));
    // Near the design: at (0.804, 0.804) the c.g. PSD's largest value is a
    // broad maximum that a two-node peak tier missed (its peak came out
    // 1.6 % low); the peak columns are checked against `dense_peak`.
    failures.extend(vehicle_grid_against_analysis(
        &critical_paths(0.5, 1.5, 24),
        "active paths near the design",
        false,
        backend,
    ));
    failures.extend(vehicle_grid_against_analysis(
        r#"
suspension = "passive"
[[axis]]
param = "passive.K1_ftlb_per_rad"
scale = [0.1, 10.0]
steps = 6
spacing = "log"
[[axis]]
param = "passive.B1_ftlbs_per_rad"
scale = [0.001, 10.0]
steps = 6
spacing = "log"
[metrics]
ride = true
stations = ["cg", "rear"]
"#,
        "passive K1 x B1",
        false,
        backend,
    ));
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
common::backend_tests!(real_vehicle_rms_equals_the_lyapunov_of_analyze);
