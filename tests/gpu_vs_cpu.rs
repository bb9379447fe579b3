//! The GPU kernels against the CPU reference (nalgebra), record by record.
//!
//! This test exists because every GPU kernel needs an independent twin: the
//! CPU backend computes eigenvalues by nalgebra's Schur decomposition and
//! frequency responses by complex LU, the GPU by its own Francis QR and
//! Hessenberg solves, so an algorithmic bug in either shows up here.
//!
//! Inputs: seeded random parametric systems (`synthetic::synthetic_system`: known
//! nominal eigenvalues, least-damped mode at σ = −0.05 moved across the
//! imaginary axis by a linear term, further linear, reciprocal and pair terms)
//! with 4, 6 and 8 states (and 1 and 2 as edge cases), on grid chunks (not starting at 0, several chunks)
//! and on random samples, in f32 and f64 (when the adapter has SHADER_F64).
//!
//! Tolerances, with ε the kernel precision's machine epsilon, n the state
//! count and ‖A‖ the Frobenius norm of A(p) — or, if larger, of the entrywise
//! sums of the absolute contributions that form A(p) from the terms (forming A
//! in f32 from cancelling terms errs by ε times the terms):
//! * eigenvalues, matched as sets (each CPU eigenvalue to its nearest unused
//!   GPU eigenvalue): |λ_gpu − λ_cpu| ≤ 16·ε·n·‖A‖·max(1, ‖A‖/gap), gap = the
//!   distance from λ_cpu to the nearest other eigenvalue (close eigenvalues are
//!   ill-conditioned in proportion to 1/gap);
//! * spectral abscissa: the tolerance of the eigenvalue attaining it; the
//!   stable flags may differ only where |abscissa| is within it;
//! * min_damping: the eigenvalue tolerance divided by |λ| of the least-damped
//!   oscillatory eigenvalue; NaN on one side only where an eigenvalue has
//!   |Im λ| within tolerance (real/complex ambiguity);
//! * ride metrics (rms, peak PSD, ISO margin): relative
//!   64·ε·(1 + ‖A‖/|abscissa|) (a resonance of damping σ amplifies eigenvalue
//!   errors by 1/σ); peak frequency: equal, or the CPU PSD at the GPU's
//!   frequency within that tolerance of the CPU peak.
//!
//! Each comparison runs as `NAME::gpu_f32` and `NAME::gpu_f64`
//! (`common::gpu_tests!`); the iteration cap and the input checks, which need
//! no twin, on the CPU too (`common::backend_tests!`). Without a GPU adapter
//! the GPU tests print "SKIPPED: no Vulkan adapter" on stderr and return,
//! unless `RIDESWEEP_REQUIRE_GPU=1`, when they fail.
mod common;

use common::{TestBackend, Worst};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use ridesweep::eval::cpu::{evaluate_cpu, frequency_response};
use ridesweep::eval::gpu::{GpuContext, GpuError, Precision};
use ridesweep::eval::metrics::{grid_point, GridAxis, MetricSpec, PointSet, RecordLayout};
use ridesweep::eval::synthetic::{synthetic_axes, synthetic_ride, synthetic_system};
use ridesweep::family::parametric::ParametricSystem;

struct Case<'a> {
    label: String,
    sys: &'a ParametricSystem,
    spec: &'a MetricSpec,
    /// Parameter vector of each point (for the norms and the PSD checks).
    params: Vec<Vec<f64>>,
}

/// The scale of A(p) that rounding errors are relative to: the Frobenius norm
/// of A, or, if larger, of the entrywise sums of |contributions| that form it
/// (|S̄| + Σ |coef|·m_a·m_b with m_k = |z_k| + |z̄_k|, m_0 = 1): a kernel forming
/// A in f32 from terms that cancel makes errors of ε times the terms, not ε
/// times the result.
fn error_scale(sys: &ParametricSystem, p: &[f64]) -> f64 {
    let n = sys.n_states;
    let mut s = vec![0.0; (n + sys.n_outputs) * n];
    sys.evaluate(p, &mut s);
    let norm = s[..n * n].iter().map(|v| v * v).sum::<f64>().sqrt();
    let bound = common::formed_bound(sys, p);
    let formed = bound.iter().map(|v| v * v).sum::<f64>().sqrt();
    norm.max(formed)
}

/// Compare GPU records with CPU records; returns the failure messages.
fn compare(case: &Case, precision: Precision, gpu: &[f64], cpu: &[f64]) -> Vec<String> {
    let layout = RecordLayout::new(case.sys.n_states, case.sys.n_outputs, case.spec);
    let stride = layout.len();
    let n = case.sys.n_states;
    let eps = precision.epsilon();
    let mut w_eig = Worst::default();
    let mut w_abs = Worst::default();
    let mut w_zeta = Worst::default();
    let mut w_ride = Worst::default();
    let mut hard = Vec::new();
    let mut stable_points = 0;
    for (i, (g, c)) in gpu.chunks(stride).zip(cpu.chunks(stride)).enumerate() {
        let p = &case.params[i];
        let norm = error_scale(case.sys, p).max(1e-300);
        if g[RecordLayout::CONVERGED] != c[RecordLayout::CONVERGED] {
            hard.push(format!(
                "point {i} (p = {p:?}): converged gpu {} cpu {}",
                g[RecordLayout::CONVERGED],
                c[RecordLayout::CONVERGED]
            ));
            continue;
        }
        if c[RecordLayout::CONVERGED] == 0.0 {
            continue;
        }
        // Eigenvalues as sets.
        let off = layout.eigenvalues.expect("tests request eigenvalues");
        let ce: Vec<(f64, f64)> = (0..n)
            .map(|k| (c[off + 2 * k], c[off + 2 * k + 1]))
            .collect();
        let ge: Vec<(f64, f64)> = (0..n)
            .map(|k| (g[off + 2 * k], g[off + 2 * k + 1]))
            .collect();
        let dist = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).hypot(a.1 - b.1);
        let tol_of = |k: usize| {
            let gap = (0..n)
                .filter(|&l| l != k)
                .map(|l| dist(ce[k], ce[l]))
                .fold(f64::INFINITY, f64::min);
            16.0 * eps * n as f64 * norm * (norm / gap).max(1.0)
        };
        let mut used = vec![false; n];
        let mut abscissa_tol = 0.0;
        for (k, &e) in ce.iter().enumerate() {
            let (j, d) = ge
                .iter()
                .enumerate()
                .filter(|(j, _)| !used[*j])
                .map(|(j, &x)| (j, dist(e, x)))
                .fold(
                    (usize::MAX, f64::INFINITY),
                    |a, b| if b.1 < a.1 { b } else { a },
                );
            if j == usize::MAX {
                break;
            }
            used[j] = true;
            let tol = tol_of(k);
            if e.0 == c[RecordLayout::SPECTRAL_ABSCISSA] {
                abscissa_tol = tol;
            }
            w_eig.note(d, tol, || {
                format!(
                    "point {i} eigenvalue {k}: cpu {e:?} gpu {:?} (‖A‖ {norm:.3})",
                    ge[j]
                )
            });
        }
        let (ga, ca) = (
            g[RecordLayout::SPECTRAL_ABSCISSA],
            c[RecordLayout::SPECTRAL_ABSCISSA],
        );
        w_abs.note((ga - ca).abs(), abscissa_tol, || {
            format!("point {i}: abscissa cpu {ca} gpu {ga}")
        });
        if g[RecordLayout::STABLE] != c[RecordLayout::STABLE] && ca.abs() > abscissa_tol {
            hard.push(format!(
                "point {i}: stable gpu {} cpu {} with abscissa cpu {ca} gpu {ga} (tol {abscissa_tol:.3e})",
                g[RecordLayout::STABLE],
                c[RecordLayout::STABLE]
            ));
        }
        // Minimum damping.
        let (gz, cz) = (g[RecordLayout::MIN_DAMPING], c[RecordLayout::MIN_DAMPING]);
        let max_tol = (0..n).map(tol_of).fold(0.0, f64::max);
        if gz.is_nan() != cz.is_nan() {
            let ambiguous = ce.iter().any(|e| e.1 != 0.0 && e.1.abs() <= max_tol)
                || ge.iter().any(|e| e.1 != 0.0 && e.1.abs() <= max_tol);
            if !ambiguous {
                hard.push(format!("point {i}: min_damping cpu {cz} gpu {gz}"));
            }
        } else if !cz.is_nan() {
            let rho = ce
                .iter()
                .filter(|e| e.1.abs() > 1e-9)
                .map(|e| e.0.hypot(e.1))
                .fold(f64::INFINITY, f64::min);
            w_zeta.note((gz - cz).abs(), 2.0 * max_tol / rho, || {
                format!("point {i}: min_damping cpu {cz} gpu {gz}")
            });
        }
        // Ride metrics.
        let Some(ride) = &case.spec.ride else {
            continue;
        };
        let start = layout.ride_start().unwrap_or(stride);
        if g[RecordLayout::STABLE] != c[RecordLayout::STABLE] {
            continue;
        }
        if c[RecordLayout::STABLE] == 0.0 {
            for k in start..stride {
                if !g[k].is_nan() || !c[k].is_nan() {
                    hard.push(format!(
                        "point {i}: unstable but column {} = gpu {} cpu {} (must be NaN)",
                        layout.columns[k], g[k], c[k]
                    ));
                }
            }
            continue;
        }
        stable_points += 1;
        let rel = 64.0 * eps * (1.0 + norm / ca.abs());
        let peak_freq = layout.peak_freq_hz.unwrap_or(usize::MAX);
        for k in start..stride {
            let name = &layout.columns[k];
            if (peak_freq..peak_freq + layout.n_accel).contains(&k) {
                if g[k] != c[k] && (g[k] - c[k]).abs() > 1e-6 * c[k] {
                    // A different grid frequency: fine if the CPU PSD there is
                    // as high as the CPU peak within tolerance.
                    let out = k - peak_freq;
                    let y = frequency_response(case.sys, p, ride.omega_scale * g[k]);
                    let psd = y.map(|y| ride.psd_scale[out] * y[out].norm_sqr());
                    let peak = c[layout.peak_psd.unwrap() + out];
                    match psd {
                        Some(v) => w_ride.note((peak - v).abs() / peak, rel, || {
                            format!(
                                "point {i}: {name} cpu {} gpu {} (cpu PSD there {v}, peak {peak})",
                                c[k], g[k]
                            )
                        }),
                        None => hard.push(format!("point {i}: no frequency response at {}", g[k])),
                    }
                }
                continue;
            }
            // Quadrature columns may differ by the rule's own accuracy where
            // rounding flips a tier or split decision between the backends.
            let quadrature = ["peak_psd_", "iso_margin_", "wk_rms_"]
                .iter()
                .any(|p| name.starts_with(p));
            let tol = if quadrature { rel.max(1e-8) } else { rel };
            let err = (g[k] - c[k]).abs() / c[k].abs().max(1e-300);
            w_ride.note(err, tol, || {
                format!("point {i}: {name} cpu {} gpu {}", c[k], g[k])
            });
        }
    }
    let mut failures = hard;
    for (kind, w) in [
        ("eigenvalue", &w_eig),
        ("abscissa", &w_abs),
        ("min_damping", &w_zeta),
        ("ride", &w_ride),
    ] {
        if w.ratio > 1.0 {
            failures.push(format!(
                "worst {kind}: {:.2}× tolerance at {}",
                w.ratio, w.what
            ));
        }
    }
    eprintln!(
        "{} [{precision}]: {} points ({stable_points} stable with ride), worst/tol eig {:.3} abscissa {:.3} zeta {:.3} ride {:.3}",
        case.label,
        case.params.len(),
        w_eig.ratio,
        w_abs.ratio,
        w_zeta.ratio,
        w_ride.ratio
    );
    failures
        .into_iter()
        .map(|f| format!("{} [{precision}]: {f}", case.label))
        .collect()
}

/// `case` on the GPU in `precision` against the CPU; the failure messages.
fn run_case(
    ctx: &mut GpuContext,
    precision: Precision,
    case: &Case,
    points: &PointSet,
) -> Vec<String> {
    let layout = RecordLayout::new(case.sys.n_states, case.sys.n_outputs, case.spec);
    let count = case.params.len();
    let mut cpu = vec![0.0; count * layout.len()];
    evaluate_cpu(case.sys, case.spec, points, &mut cpu).expect("cpu evaluation");
    let mut gpu = vec![f64::NAN; count * layout.len()];
    if let Err(e) = ctx.evaluate(case.sys, case.spec, points, precision, &mut gpu) {
        return vec![format!(
            "{} [{precision}]: GPU evaluation failed: {e}",
            case.label
        )];
    }
    compare(case, precision, &gpu, &cpu)
}

fn spec_for(sys: &ParametricSystem) -> MetricSpec {
    MetricSpec {
        eigenvalues: true,
        ride: Some(synthetic_ride(sys.n_outputs, sys.n_outputs.min(2))),
        max_qr_iterations: 40 * sys.n_states as u32,
    }
}

fn grid_chunks_match_the_cpu(backend: TestBackend) {
    // Held for the whole test: the chunk size is the context's.
    let mut ctx = backend.gpu();
    let mut failures = Vec::new();
    for (n, m, n_params, seed, steps) in [
        (4usize, 2usize, 2usize, 11u64, vec![23u32, 19]),
        (6, 4, 3, 12, vec![11, 9, 7]),
        (8, 3, 4, 13, vec![7, 5, 5, 4]),
    ] {
        let sys = synthetic_system(n, m, n_params, seed);
        let spec = spec_for(&sys);
        let (axes, nominal): (Vec<GridAxis>, Vec<f64>) = synthetic_axes(n_params, &steps);
        let total: u64 = steps.iter().map(|&s| u64::from(s)).product();
        // A chunk that does not start at 0, evaluated in several GPU chunks so
        // that the device-side carry from the base digits is exercised.
        let first = total / 7;
        let count = total - first - total / 11;
        ctx.set_chunk_points(97);
        let points = PointSet::Grid {
            axes: &axes,
            nominal: &nominal,
            first,
            count,
        };
        let params: Vec<Vec<f64>> = (0..count)
            .map(|i| {
                let mut p = vec![0.0; n_params];
                grid_point(&axes, &nominal, first + i, &mut p);
                p
            })
            .collect();
        let case = Case {
            label: format!("grid n={n} m={m} P={n_params}"),
            sys: &sys,
            spec: &spec,
            params,
        };
        failures.extend(run_case(&mut ctx, backend.gpu_precision(), &case, &points));
    }
    ctx.set_chunk_points(1 << 16);
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

fn random_samples_match_the_cpu(backend: TestBackend) {
    let mut ctx = backend.gpu();
    let mut failures = Vec::new();
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    for (n, m, n_params, seed, count) in [
        (1usize, 1usize, 1usize, 19u64, 100usize),
        (2, 2, 2, 20, 200),
        (4, 1, 1, 21, 300),
        (6, 4, 3, 22, 700),
        (8, 8, 5, 23, 400),
    ] {
        let sys = synthetic_system(n, m, n_params, seed);
        let spec = spec_for(&sys);
        let params: Vec<Vec<f64>> = (0..count)
            .map(|_| {
                (0..n_params)
                    .map(|k| {
                        if k % 2 == 0 {
                            rng.random_range(0.5..1.5)
                        } else {
                            rng.random_range(1.0..4.0)
                        }
                    })
                    .collect()
            })
            .collect();
        let flat: Vec<f64> = params.iter().flatten().copied().collect();
        let points = PointSet::Samples { params: &flat };
        let case = Case {
            label: format!("samples n={n} m={m} P={n_params}"),
            sys: &sys,
            spec: &spec,
            params,
        };
        failures.extend(run_case(&mut ctx, backend.gpu_precision(), &case, &points));
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

fn eigen_only_records_and_two_dimensional_dispatch(backend: TestBackend) {
    // Held for the whole test: the workgroup and chunk sizes are the context's.
    let mut ctx = backend.gpu();
    // Workgroups of one invocation: more points than the per-dimension
    // workgroup limit (65 535 on lavapipe) need a 2-D dispatch.
    let sys = synthetic_system(6, 2, 2, 31);
    let spec = MetricSpec {
        eigenvalues: false,
        ride: None,
        max_qr_iterations: 240,
    };
    let max_dim = u64::from(ctx.limits().max_compute_workgroups_per_dimension);
    let count = max_dim.min(1 << 20) + 4465;
    if max_dim > 1 << 20 {
        eprintln!(
            "note: {max_dim} workgroups per dimension; the 2-D dispatch path is not exercised"
        );
    }
    let (axes, nominal) = synthetic_axes(2, &[400, 400]);
    let points = PointSet::Grid {
        axes: &axes,
        nominal: &nominal,
        first: 0,
        count,
    };
    let layout = RecordLayout::new(6, 2, &spec);
    let mut cpu = vec![0.0; count as usize * layout.len()];
    evaluate_cpu(&sys, &spec, &points, &mut cpu).unwrap();
    ctx.set_workgroup_size(1);
    ctx.set_chunk_points(1 << 20);
    let mut gpu = vec![f64::NAN; cpu.len()];
    let result = ctx.evaluate(&sys, &spec, &points, backend.gpu_precision(), &mut gpu);
    ctx.set_workgroup_size(64);
    ctx.set_chunk_points(1 << 16);
    result.unwrap();
    let mut worst = (0.0, 0usize);
    let mut disagree = 0;
    for (i, (g, c)) in gpu.chunks(4).zip(cpu.chunks(4)).enumerate() {
        let d = (g[0] - c[0]).abs();
        if d > worst.0 {
            worst = (d, i);
        }
        if g[2] != c[2] && c[0].abs() > 1e-3 {
            disagree += 1;
        }
        assert_eq!(g[3], 1.0, "point {i} did not converge on the GPU");
    }
    assert_eq!(
        disagree, 0,
        "stability classification differs away from the boundary"
    );
    assert!(
        worst.0 < 1e-3,
        "worst abscissa difference {} at point {}",
        worst.0,
        worst.1
    );
}

common::gpu_tests!(
    grid_chunks_match_the_cpu,
    random_samples_match_the_cpu,
    eigen_only_records_and_two_dimensional_dispatch
);

fn tiny_iteration_cap_and_bad_input(backend: TestBackend) {
    let sys = synthetic_system(6, 2, 2, 41);
    let spec = MetricSpec {
        eigenvalues: true,
        ride: Some(synthetic_ride(2, 2)),
        max_qr_iterations: 1,
    };
    let layout = RecordLayout::new(6, 2, &spec);
    let params = [1.0, 2.0, 0.9, 3.0];
    let points = PointSet::Samples { params: &params };
    let mut out = vec![0.0; 2 * layout.len()];
    backend.evaluate(&sys, &spec, &points, &mut out).unwrap();
    for rec in out.chunks(layout.len()) {
        assert_eq!(rec[RecordLayout::CONVERGED], 0.0);
        assert_eq!(rec[RecordLayout::STABLE], 0.0);
        assert!(rec[RecordLayout::SPECTRAL_ABSCISSA].is_nan());
        assert!(rec[layout.rms.unwrap()..].iter().all(|v| v.is_nan()));
    }
    // Wrong output size and bad axes are errors, not panics.
    let mut short = vec![0.0; 3];
    assert!(matches!(
        backend.evaluate(&sys, &spec, &points, &mut short),
        Err(GpuError::Input(_))
    ));
    let axes = [GridAxis {
        param: 5,
        lo: 0.0,
        hi: 1.0,
        steps: 3,
        log: false,
    }];
    let bad = PointSet::Grid {
        axes: &axes,
        nominal: &[1.0, 2.0],
        first: 0,
        count: 1,
    };
    let mut out = vec![0.0; layout.len()];
    assert!(backend.evaluate(&sys, &spec, &bad, &mut out).is_err());
}
common::backend_tests!(tiny_iteration_cap_and_bad_input);
