//! The GPU kernel (f32 and f64) against the CPU reference on the real TRACV
//! systems, built from sweep files through the same plan → family →
//! parametric path as `ridesweep sweep`.
//!
//! This test exists because `tests/gpu_vs_cpu.rs` compares the backends on
//! synthetic systems only: the vehicle's active (8 states, LQR feedback) and
//! passive (winglet springs and dampers) closed loops are what the shipped
//! sweeps evaluate, and the places where the CPU reference used to give up
//! (nalgebra's Schur without exceptional shifts) were on them. Grids away from
//! and across the stability boundary:
//! * the two critical feedback paths of `sweeps/active-critical-gains.toml`
//!   (path.h_r × path.th_r), each scaled 0–2 (crosses the boundary);
//! * a narrow band of the same plane around the boundary (most points within
//!   a few 1e-2 of spectral_abscissa = 0);
//! * the passive winglet spring K1 × damper B1, log 0.1–10 (all stable);
//! * the heave and pitch stiffness derivatives C_L_h × C_M_θ scaled 0.4–1.6
//!   (crosses the boundary);
//! * the shipped 512² grid's points where nalgebra's Schur stalls (explicit
//!   parameter vectors, found with `--backend cpu` before `numeric::hqr`).
//!
//! Eigen-only metrics (ride metrics are compared in `gpu_vs_cpu.rs`): every
//! point must be `converged = 1` on every backend. With ε the GPU precision's
//! machine epsilon, n the state count and ν the Frobenius norm of the matrix
//! the kernels iterate on — the balanced D⁻¹ A D, or, if larger, D⁻¹ |F| D
//! where |F| is the entrywise sum of the absolute contributions that form A(p)
//! from the parametric terms (forming A in f32 errs by ε times them):
//! * eigenvalues, matched as sets: |λ_gpu − λ_cpu| ≤ 16·ε·n·ν·max(1, ν/gap),
//!   gap = distance from λ_cpu to the nearest other CPU eigenvalue (not its
//!   conjugate: a real perturbation moves a pair together);
//! * spectral_abscissa: the larger tolerance of the eigenvalues attaining it on
//!   either side; `stable` may differ only where |abscissa_cpu| is within it;
//! * min_damping: 2·tol/|λ| of the least-damped oscillatory eigenvalue on
//!   either side (the larger); NaN on one side only where some eigenvalue's
//!   |Im λ| is within its tolerance (real/complex ambiguity).
//!
//! Failures name the grid, the precision, the worst point's index and its
//! parameters. Each test runs as `NAME::cpu` (the CPU convergence check),
//! `NAME::gpu_f32` and `NAME::gpu_f64` (`common::backend_tests!`). Without a
//! GPU adapter the GPU tests print "SKIPPED: no Vulkan adapter" and pass,
//! unless `RIDESWEEP_REQUIRE_GPU=1`, when they fail.
mod common;

use common::{TestBackend, Worst};

use nalgebra::DMatrix;
use ridesweep::eval::gpu::Precision;
use ridesweep::eval::metrics::{grid_point, GridAxis, MetricSpec, PointSet, RecordLayout};
use ridesweep::family::parametric::ParametricSystem;
use ridesweep::sweep::plan::Plan;
use ridesweep::sweep::spec::{grid_axes, metric_spec};

/// A sweep file with a grid over two parameters, eigen-only metrics.
fn grid_toml(suspension: &str, axes: [(&str, [f64; 2], u32, bool); 2]) -> String {
    let mut t = format!("title = \"real vehicle backends\"\nsuspension = \"{suspension}\"\n");
    for (param, [lo, hi], steps, log) in axes {
        t += &format!(
            "\n[[axis]]\nparam = \"{param}\"\nscale = [{lo:?}, {hi:?}]\nsteps = {steps}\n"
        );
        if log {
            t += "spacing = \"log\"\n";
        }
    }
    t + "\n[metrics]\nride = false\neigenvalues = true\n"
}

/// Parameters (path.h_r, path.th_r) of the 23 points of
/// `sweeps/active-critical-gains.toml` (512², scale 0–2, cap 30·n) where
/// nalgebra's Schur stalls within the cap (they lie on one curve of the plane)
/// and only `numeric::hqr` converges on the CPU. Found by running nalgebra's
/// scaled, balanced Schur as `eval::cpu` does on every point of that grid.
const NALGEBRA_STALLS: &[[f64; 2]] = &[
    [1.0841487279843445, 1.264187866927593],
    [1.091976516634051, 1.2876712328767124],
    [1.095890410958904, 1.2954990215264188],
    [1.095890410958904, 1.299412915851272],
    [1.0998043052837574, 1.3150684931506849],
    [1.2015655577299413, 1.6673189823874754],
    [1.2015655577299413, 1.6712328767123288],
    [1.2054794520547945, 1.6790606653620352],
    [1.2054794520547945, 1.6829745596868884],
    [1.2093933463796478, 1.6947162426614482],
    [1.2093933463796478, 1.6986301369863013],
    [1.213307240704501, 1.7064579256360077],
    [1.213307240704501, 1.710371819960861],
    [1.2172211350293543, 1.7221135029354206],
    [1.2172211350293543, 1.726027397260274],
    [1.2211350293542074, 1.7377690802348336],
    [1.2250489236790607, 1.7495107632093934],
    [1.2250489236790607, 1.7534246575342465],
    [1.2289628180039138, 1.7651663405088063],
    [1.2328767123287672, 1.7769080234833659],
    [1.2328767123287672, 1.7808219178082192],
    [1.2367906066536203, 1.7925636007827788],
    [1.2172211350293543, 1.796477495107632],
];

/// One comparison: the plan's system and metrics, and its points.
struct Grid {
    label: &'static str,
    plan: Plan,
    /// Explicit points (the family's parameter order) instead of the plan's grid.
    samples: Option<Vec<f64>>,
}

fn grids() -> Vec<Grid> {
    let plan =
        |text: String| Plan::from_toml(&text, "real_vehicle_backends", None).expect("valid plan");
    let gains = |lo: f64, hi: f64, steps| {
        grid_toml(
            "active",
            [
                ("path.h_r", [lo, hi], steps, false),
                ("path.th_r", [0.0, 2.0], steps, false),
            ],
        )
    };
    vec![
        Grid {
            label: "active path.h_r x path.th_r, 0-2",
            plan: plan(gains(0.0, 2.0, 33)),
            samples: None,
        },
        Grid {
            label: "active path.h_r x path.th_r, boundary band",
            plan: plan(gains(0.0, 2.0, 65)),
            samples: None,
        },
        Grid {
            label: "passive K1 x B1, log 0.1-10",
            plan: plan(grid_toml(
                "passive",
                [
                    ("passive.K1_ftlb_per_rad", [0.1, 10.0], 33, true),
                    ("passive.B1_ftlbs_per_rad", [0.1, 10.0], 33, true),
                ],
            )),
            samples: None,
        },
        Grid {
            label: "active CL_h x CM_theta, 0.4-1.6",
            plan: plan(grid_toml(
                "active",
                [
                    ("derivatives.CL_h", [0.4, 1.6], 33, false),
                    ("derivatives.CM_theta", [0.4, 1.6], 33, false),
                ],
            )),
            samples: None,
        },
        Grid {
            label: "active critical gains, nalgebra's stalls",
            plan: plan(gains(0.0, 2.0, 512)),
            samples: Some(NALGEBRA_STALLS.iter().flatten().copied().collect()),
        },
    ]
}

/// Parameter vector of every point of `grid` (the family's order).
fn parameters(grid: &Grid) -> Vec<Vec<f64>> {
    let np = grid.plan.family.names.len();
    match &grid.samples {
        Some(s) => s.chunks(np).map(<[f64]>::to_vec).collect(),
        None => {
            let axes = grid_axes(&grid.plan);
            let nominal = grid.plan.family.nominal();
            (0..grid.plan.count())
                .map(|i| {
                    let mut p = vec![0.0; np];
                    grid_point(&axes, &nominal, i, &mut p);
                    p
                })
                .collect()
        }
    }
}

/// ν: the Frobenius norm of D⁻¹ max(|A|, |F|) D, D from the CPU's balancing of
/// A(p) (see the file comment).
fn error_scale(sys: &ParametricSystem, p: &[f64]) -> f64 {
    let n = sys.n_states;
    let mut s = vec![0.0; (n + sys.n_outputs) * n];
    sys.evaluate(p, &mut s);
    let bound = common::formed_bound(sys, p);
    let mut a = DMatrix::from_fn(n, n, |i, j| s[i * n + j]);
    let d = nalgebra::linalg::balancing::balance_parlett_reinsch(&mut a);
    let formed: f64 = (0..n * n)
        .map(|k| {
            let (i, j) = (k / n, k % n);
            (bound[k] * d[j] / d[i]).powi(2)
        })
        .sum();
    a.norm().max(formed.sqrt())
}

fn eigs(rec: &[f64], off: usize, n: usize) -> Vec<(f64, f64)> {
    (0..n)
        .map(|k| (rec[off + 2 * k], rec[off + 2 * k + 1]))
        .collect()
}

/// GPU records against CPU records; returns failure messages.
#[allow(clippy::too_many_arguments)]
fn compare(
    label: &str,
    names: &[String],
    sys: &ParametricSystem,
    layout: &RecordLayout,
    params: &[Vec<f64>],
    precision: Precision,
    gpu: &[f64],
    cpu: &[f64],
) -> Vec<String> {
    let n = sys.n_states;
    let stride = layout.len();
    let off = layout.eigenvalues.expect("eigenvalues requested");
    let eps = precision.epsilon();
    let at = |i: usize| {
        let p: Vec<String> = names
            .iter()
            .zip(&params[i])
            .map(|(k, v)| format!("{k} = {v}"))
            .collect();
        format!("point {i} ({})", p.join(", "))
    };
    let (mut w_eig, mut w_abs, mut w_zeta) = (Worst::default(), Worst::default(), Worst::default());
    let mut hard = Vec::new();
    let (mut stable, mut near) = (0usize, 0usize);
    for (i, (g, c)) in gpu.chunks(stride).zip(cpu.chunks(stride)).enumerate() {
        if g[RecordLayout::CONVERGED] != 1.0 {
            hard.push(format!("{}: not converged on the GPU", at(i)));
            continue;
        }
        if c[RecordLayout::CONVERGED] != 1.0 {
            continue; // reported by the CPU check
        }
        let nu = error_scale(sys, &params[i]);
        let (ce, ge) = (eigs(c, off, n), eigs(g, off, n));
        let dist = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).hypot(a.1 - b.1);
        let tol: Vec<f64> = (0..n)
            .map(|k| {
                // The conjugate of a complex eigenvalue is no neighbour: a
                // real perturbation moves both together.
                let conj = |l: usize| ce[k].1 != 0.0 && ce[l] == (ce[k].0, -ce[k].1);
                let gap = (0..n)
                    .filter(|&l| l != k && !conj(l))
                    .map(|l| dist(ce[k], ce[l]))
                    .fold(f64::INFINITY, f64::min);
                16.0 * eps * n as f64 * nu * (nu / gap).max(1.0)
            })
            .collect();
        // Match each CPU eigenvalue to its nearest unused GPU eigenvalue.
        let mut gpu_of = vec![usize::MAX; n];
        let mut used = vec![false; n];
        for k in 0..n {
            let (j, d) = (0..n)
                .filter(|&j| !used[j])
                .map(|j| (j, dist(ce[k], ge[j])))
                .fold(
                    (usize::MAX, f64::INFINITY),
                    |a, b| if b.1 < a.1 { b } else { a },
                );
            used[j] = true;
            gpu_of[k] = j;
            w_eig.note(d, tol[k], || {
                format!(
                    "{}: eigenvalue cpu {:?} gpu {:?} (ν {nu:.3e})",
                    at(i),
                    ce[k],
                    ge[j]
                )
            });
        }
        let (ca, ga) = (
            c[RecordLayout::SPECTRAL_ABSCISSA],
            g[RecordLayout::SPECTRAL_ABSCISSA],
        );
        // |max Re λ_gpu − max Re λ_cpu| ≤ the larger error of the two
        // eigenvalues attaining the maxima.
        let k_cpu = (0..n).max_by(|&a, &b| ce[a].0.total_cmp(&ce[b].0)).unwrap();
        let k_gpu = (0..n)
            .max_by(|&a, &b| ge[gpu_of[a]].0.total_cmp(&ge[gpu_of[b]].0))
            .unwrap();
        let abs_tol = tol[k_cpu].max(tol[k_gpu]);
        w_abs.note((ga - ca).abs(), abs_tol, || {
            format!("{}: abscissa cpu {ca} gpu {ga} (tol {abs_tol:.3e})", at(i))
        });
        if ca.abs() <= abs_tol {
            near += 1;
        }
        if g[RecordLayout::STABLE] != c[RecordLayout::STABLE] && ca.abs() > abs_tol {
            hard.push(format!(
                "{}: stable gpu {} cpu {} with abscissa cpu {ca} gpu {ga} (tol {abs_tol:.3e})",
                at(i),
                g[RecordLayout::STABLE],
                c[RecordLayout::STABLE]
            ));
        }
        stable += usize::from(c[RecordLayout::STABLE] == 1.0);
        let (cz, gz) = (c[RecordLayout::MIN_DAMPING], g[RecordLayout::MIN_DAMPING]);
        if cz.is_nan() != gz.is_nan() {
            let ambiguous = (0..n).any(|k| {
                let e = ge[gpu_of[k]];
                (ce[k].1 != 0.0 || e.1 != 0.0) && ce[k].1.abs().min(e.1.abs()) <= tol[k]
            });
            if !ambiguous {
                hard.push(format!("{}: min_damping cpu {cz} gpu {gz}", at(i)));
            }
        } else if !cz.is_nan() {
            // ζ = −Re λ/|λ| moves by at most 2·tol/|λ|; the minimum by at most
            // the larger of that for the eigenvalues attaining it on either side.
            let zeta = |e: (f64, f64)| -e.0 / e.0.hypot(e.1);
            let osc = |e: (f64, f64)| e.1 != 0.0;
            let k_c = (0..n)
                .filter(|&k| osc(ce[k]))
                .min_by(|&a, &b| zeta(ce[a]).total_cmp(&zeta(ce[b])));
            let k_g = (0..n)
                .filter(|&k| osc(ge[gpu_of[k]]))
                .min_by(|&a, &b| zeta(ge[gpu_of[a]]).total_cmp(&zeta(ge[gpu_of[b]])));
            let z_tol = [k_c, k_g]
                .into_iter()
                .flatten()
                .map(|k| 2.0 * tol[k] / ce[k].0.hypot(ce[k].1))
                .fold(0.0, f64::max);
            w_zeta.note((gz - cz).abs(), z_tol, || {
                format!("{}: min_damping cpu {cz} gpu {gz} (tol {z_tol:.3e})", at(i))
            });
        }
    }
    eprintln!(
        "{label} [{precision}]: {} points, {stable} stable, {near} within tolerance of α = 0; \
         worst/tol eigenvalue {:.3} abscissa {:.3} min_damping {:.3}",
        params.len(),
        w_eig.ratio,
        w_abs.ratio,
        w_zeta.ratio
    );
    let mut failures = hard;
    for (kind, w) in [
        ("eigenvalue", &w_eig),
        ("spectral_abscissa", &w_abs),
        ("min_damping", &w_zeta),
    ] {
        if w.ratio > 1.0 {
            failures.push(format!(
                "worst {kind}: {:.2}× tolerance at {}",
                w.ratio, w.what
            ));
        }
    }
    failures
        .into_iter()
        .map(|f| format!("{label} [{precision}]: {f}"))
        .collect()
}

/// The band grid of [`grids`] is the 0–2 plane; keep only its points within
/// 0.05 of the boundary (by the CPU abscissa) so that the comparison there is
/// dense near α = 0 without a large grid.
fn band(params: Vec<Vec<f64>>, cpu: &[f64], stride: usize) -> (Vec<Vec<f64>>, Vec<f64>) {
    let keep: Vec<usize> = (0..params.len())
        .filter(|&i| cpu[i * stride + RecordLayout::SPECTRAL_ABSCISSA].abs() < 0.05)
        .collect();
    let p = keep.iter().map(|&i| params[i].clone()).collect();
    let r = keep
        .iter()
        .flat_map(|&i| cpu[i * stride..(i + 1) * stride].iter().copied())
        .collect();
    (p, r)
}

/// Every grid on `backend`: on the CPU every point converges; on a GPU
/// precision every point converges and the records match the CPU's.
fn the_real_vehicle_converges_and_the_gpu_matches_the_cpu(backend: TestBackend) {
    let mut failures = Vec::new();
    for grid in grids() {
        let sys = grid.plan.family.parametric().expect("parametric system");
        let spec: MetricSpec = metric_spec(&grid.plan);
        assert!(spec.eigenvalues && spec.ride.is_none());
        let layout = RecordLayout::new(sys.n_states, sys.n_outputs, &spec);
        let stride = layout.len();
        let mut params = parameters(&grid);
        if params.is_empty() {
            continue;
        }
        let flat: Vec<f64> = params.iter().flatten().copied().collect();
        let mut cpu = vec![0.0; params.len() * stride];
        TestBackend::Cpu
            .evaluate(&sys, &spec, &PointSet::Samples { params: &flat }, &mut cpu)
            .expect("cpu evaluation");
        if grid.label.contains("boundary band") {
            (params, cpu) = band(params, &cpu, stride);
            assert!(
                params.len() > 20,
                "{}: only {} points",
                grid.label,
                params.len()
            );
        }
        let Some(precision) = backend.precision() else {
            for (i, c) in cpu.chunks(stride).enumerate() {
                if c[RecordLayout::CONVERGED] != 1.0 {
                    failures.push(format!(
                        "{} [cpu]: point {i} ({:?}) not converged",
                        grid.label, params[i]
                    ));
                }
            }
            continue;
        };
        let flat: Vec<f64> = params.iter().flatten().copied().collect();
        let mut gpu = vec![0.0; params.len() * stride];
        backend
            .evaluate(&sys, &spec, &PointSet::Samples { params: &flat }, &mut gpu)
            .expect("gpu evaluation");
        failures.extend(compare(
            grid.label,
            &grid.plan.family.names,
            &sys,
            &layout,
            &params,
            precision,
            &gpu,
            &cpu,
        ));
    }
    assert!(
        failures.is_empty(),
        "{} failures:\n{}",
        failures.len(),
        failures.join("\n")
    );
}
common::backend_tests!(the_real_vehicle_converges_and_the_gpu_matches_the_cpu);

/// A grid evaluated as a grid (`PointSet::Grid`, as `ridesweep sweep` runs it)
/// gives the same records as its points passed explicitly, so the
/// comparisons above, made on explicit points, cover what a sweep runs (on
/// every backend: the GPU derives a grid's points on the device).
fn grid_and_explicit_points_agree(backend: TestBackend) {
    let grid = &grids()[0];
    let sys = grid.plan.family.parametric().unwrap();
    let spec = metric_spec(&grid.plan);
    let layout = RecordLayout::new(sys.n_states, sys.n_outputs, &spec);
    let axes: Vec<GridAxis> = grid_axes(&grid.plan);
    let nominal = grid.plan.family.nominal();
    let count = grid.plan.count();
    let flat: Vec<f64> = parameters(grid).into_iter().flatten().collect();
    let as_grid = PointSet::Grid {
        axes: &axes,
        nominal: &nominal,
        first: 0,
        count,
    };
    let as_samples = PointSet::Samples { params: &flat };
    let len = count as usize * layout.len();
    let (mut a, mut b) = (vec![0.0; len], vec![0.0; len]);
    backend.evaluate(&sys, &spec, &as_grid, &mut a).unwrap();
    backend.evaluate(&sys, &spec, &as_samples, &mut b).unwrap();
    let same = |x: &[f64], y: &[f64]| {
        x.iter()
            .zip(y)
            .position(|(p, q)| !(p == q || (p.is_nan() && q.is_nan())))
    };
    assert_eq!(
        same(&a, &b),
        None,
        "{}: grid and explicit points differ",
        backend.name()
    );
}
common::backend_tests!(grid_and_explicit_points_agree);
