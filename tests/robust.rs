//! The robustness answers checked independently: margins against a fine 1-D
//! scan, eigenvalue and rms sensitivities against central differences of the
//! model, the worst case against the coarse grid and random points of the box,
//! and the three commands through the real binary (JSON shapes, exit code 2 on
//! bad input).
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use nalgebra::Complex;
use rayon::prelude::*;

use ridesweep::family::Family;
use ridesweep::numeric::eig::eigenvalues;
use ridesweep::robust::margins::{abscissa_at, all_margins, Direction, MarginOptions};
use ridesweep::robust::sensitivity::sensitivities_of;
use ridesweep::robust::worst_case::{worst_case, WorstCaseOptions, WorstMetric};
use ridesweep::robust::{applicable_parameters, base_design, cg_station, RobustError};
use ridesweep::sweep::plan::Plan;
use ridesweep::sweep::run::Backend;
use ridesweep::vehicle::file::Vehicle;
use ridesweep::vehicle::statespace::{outputs, Suspension};

const BIN: &str = env!("CARGO_BIN_EXE_ridesweep");

fn sweep_file(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("sweeps")
        .join(name)
}

fn family_of(suspension: Suspension) -> (Vehicle, Family) {
    let v = Vehicle::tracv_1977();
    let (g, sp) = base_design(&v, suspension).unwrap();
    let names = applicable_parameters(&v, suspension, &g, &sp).unwrap();
    let f = Family::new(
        v.clone(),
        suspension,
        &names,
        vec![cg_station(&v)],
        Some(g),
        Some(sp),
    )
    .unwrap();
    (v, f)
}

#[test]
fn margins_agree_with_a_fine_scan() {
    for suspension in [Suspension::Active, Suspension::Blind, Suspension::Passive] {
        scan_check(suspension);
    }
}

fn scan_check(suspension: Suspension) {
    let (v, family) = family_of(suspension);
    let opts = MarginOptions::default();
    let margins = all_margins(&v, suspension, &opts).unwrap();
    assert_eq!(margins.len(), 2 * family.names.len());
    let nominal = family.nominal();
    let finite = margins
        .iter()
        .filter(|m| m.boundary_scale.is_some())
        .count();
    // The active and blind designs have divergence boundaries within a few
    // percent; the passive winglets none within 0..4x of any one parameter.
    match suspension {
        Suspension::Passive => assert_eq!(finite, 0),
        _ => assert!(finite >= 4, "{suspension}: only {finite} finite margins"),
    }
    // Along each direction: 20001 points from 1 to the range end; the first
    // point with max Re λ ≥ 0 and its predecessor must bracket the bisected
    // boundary (to the stated tolerance), or there is no crossing at all.
    margins.par_iter().for_each(|m| {
        let k = family.names.iter().position(|n| *n == m.param).unwrap();
        let end = match m.direction {
            Direction::Up => opts.hi,
            Direction::Down => opts.lo,
        };
        let n = 20_000;
        let s_at = |i: usize| 1.0 + (end - 1.0) * i as f64 / n as f64;
        let mut first_unstable = None;
        let mut scan_stopped = false;
        for i in 1..=n {
            match abscissa_at(&family, &nominal, k, s_at(i)) {
                Some((a, _)) if a >= 0.0 => {
                    first_unstable = Some(i);
                    break;
                }
                Some(_) => {}
                None => {
                    scan_stopped = true;
                    break;
                }
            }
        }
        match (first_unstable, m.boundary_scale) {
            (Some(i), Some(s)) => {
                let (a, b) = (s_at(i - 1), s_at(i));
                let (lo, hi) = (a.min(b) - opts.tol, a.max(b) + opts.tol);
                assert!(
                    lo <= s && s <= hi,
                    "{} {}: bisected {s} outside the scan's bracket [{a}, {b}]",
                    m.param,
                    m.direction.symbol()
                );
                let (bl, bh) = m.bracket.unwrap();
                assert!((bh - bl).abs() <= opts.tol, "{} bracket too wide", m.param);
            }
            (None, None) => {
                // Stable all the way: both reached the range end, or both met
                // a point the model cannot judge.
                assert_eq!(
                    scan_stopped,
                    m.stopped.is_some(),
                    "{} {}",
                    m.param,
                    m.direction.symbol()
                );
                if m.stopped.is_none() {
                    assert_eq!(m.searched_to, end, "{}", m.param);
                }
            }
            (scan, march) => panic!(
                "{} {}: scan crossing at {:?}, march {:?}",
                m.param,
                m.direction.symbol(),
                scan.map(s_at),
                march
            ),
        }
    });
}

#[test]
fn path_h_r_has_a_small_finite_margin() {
    let v = Vehicle::tracv_1977();
    let margins = all_margins(&v, Suspension::Active, &MarginOptions::default()).unwrap();
    let m = margins
        .iter()
        .find(|m| m.param == "path.h_r" && m.direction == Direction::Up)
        .unwrap();
    let s = m.boundary_scale.expect("path.h_r + has a boundary");
    let z = m.crossing.unwrap();
    println!(
        "path.h_r +: boundary at {s:.7} x nominal, crossing λ = {:.3e}{:+.5}i (1/tau_D), {:.4} Hz",
        z.re,
        z.im,
        m.frequency_hz.unwrap()
    );
    // RECONSTRUCTION.md: the heave stiffness left after the h_r → δw1 feedback is
    // ≈ 10 of 193, so a few percent more gain diverges.
    assert!(s > 1.0 && s < 1.2, "{s}");
    // The ranked table puts it among the smallest margins.
    let rank = margins.iter().position(|x| std::ptr::eq(x, m)).unwrap();
    assert!(rank < 10, "rank {rank}");
}

/// Nearest eigenvalue of `set` to `z`.
fn nearest(set: &[Complex<f64>], z: Complex<f64>) -> Complex<f64> {
    *set.iter()
        .min_by(|a, b| (*a - z).norm().total_cmp(&(*b - z).norm()))
        .unwrap()
}

#[test]
fn sensitivities_agree_with_central_differences() {
    for suspension in [Suspension::Active, Suspension::Passive] {
        let v = Vehicle::tracv_1977();
        let (g, sp) = base_design(&v, suspension).unwrap();
        let s = sensitivities_of(&v, suspension, &g, &sp).unwrap();
        let cg = cg_station(&v);
        let r0 = *s.rms.as_ref().unwrap();
        let mut worst = 0.0f64;
        for p in &s.params {
            let fam = Family::new(
                v.clone(),
                suspension,
                std::slice::from_ref(&p.param),
                vec![cg.clone()],
                Some(g),
                Some(sp),
            )
            .unwrap();
            let x0 = p.nominal;
            let h = 1e-5 * x0.abs();
            let eig = |x: f64| eigenvalues(&fam.state_matrix(&[x])).unwrap();
            let a_norm = fam.state_matrix(&[x0]).norm();
            let n = s.eigenvalues.len() as f64;
            let (ep, em, ep2, em2) = (
                eig(x0 + h),
                eig(x0 - h),
                eig(x0 + 2.0 * h),
                eig(x0 - 2.0 * h),
            );
            for (i, &l) in s.eigenvalues.iter().enumerate() {
                let d1 = (nearest(&ep, l) - nearest(&em, l)) / (2.0 * h);
                let d2 = (nearest(&ep2, l) - nearest(&em2, l)) / (4.0 * h);
                // Truncation of d1 ≈ |d2 − d1|/3 (error ∝ h²); rounding: each
                // eigenvalue is good to κ·n·ε·‖A‖ (backward-stable Schur), so the
                // quotient to κ·n·ε·‖A‖/h. Allow the sum with a factor 4.
                let tol = (d2 - d1).norm() + 4.0 * s.condition[i] * n * f64::EPSILON * a_norm / h;
                let err = (p.eigen[i] - d1).norm();
                assert!(
                    err <= tol,
                    "{suspension} {}: λ{i} = {l}: ∂λ/∂p {} vs difference {d1} (tol {tol:.2e})",
                    p.param,
                    p.eigen[i]
                );
                worst = worst.max(err * x0.abs());
            }
            // rms of the c.g. acceleration.
            let r_at = |x: f64| {
                let sys = fam.tracv().unwrap().system(&[x]);
                outputs(&v, &sys, std::slice::from_ref(&cg))[0].rms(&sys.covariance().unwrap().0)
            };
            let d1 = (r_at(x0 + h) - r_at(x0 - h)) / (2.0 * h);
            let d2 = (r_at(x0 + 2.0 * h) - r_at(x0 - 2.0 * h)) / (4.0 * h);
            let tol = (d2 - d1).abs() + 1e-12 * r0 / h;
            let got = p.rms.unwrap();
            assert!(
                (got - d1).abs() <= tol,
                "{suspension} {}: ∂r/∂p {got} vs {d1} (tol {tol:.2e})",
                p.param
            );
        }
        println!("{suspension}: worst |p·(∂λ/∂p − difference)| = {worst:.2e} 1/tau_D");
        // Not vacuous: the dominant eigenvalue moves with the top parameter.
        assert!(s.params[0].abscissa_normalised().abs() > 1e-3);
    }
}

#[test]
fn worst_case_beats_the_grid_and_stays_in_the_box() {
    let plan = Plan::from_file(&sweep_file("active-derivative-uncertainty.toml")).unwrap();
    let opts = WorstCaseOptions::default();
    let w = worst_case(
        &plan,
        WorstMetric::SpectralAbscissa,
        &mut Backend::Cpu,
        &opts,
    )
    .unwrap();
    println!(
        "worst max Re λ = {:.6} 1/tau_D at {:?} = {:?} (coarse best {:.6}, {} unstable of {})",
        w.value, w.names, w.params, w.coarse_best, w.coarse_unstable, w.coarse_points
    );
    assert!(w.value >= w.coarse_best - 1e-9 * w.coarse_best.abs().max(1.0));
    for k in 0..w.names.len() {
        assert!(w.params[k] >= w.lo[k].min(w.hi[k]) && w.params[k] <= w.lo[k].max(w.hi[k]));
    }
    assert_eq!(w.unstable, w.value >= 0.0);
    // No point of the box is worse: a deterministic scatter of 400 points.
    let family = &plan.family;
    let idx: Vec<usize> = w
        .names
        .iter()
        .map(|n| family.names.iter().position(|x| x == n).unwrap())
        .collect();
    let mut p = family.nominal();
    for i in 0..400u32 {
        for (k, &j) in idx.iter().enumerate() {
            // Halton-like low-discrepancy fractions (bases 2, 3).
            let t = radical_inverse(i + 1, [2, 3][k % 2]);
            p[j] = w.lo[k] + (w.hi[k] - w.lo[k]) * t;
        }
        let a = eigenvalues(&family.state_matrix(&p))
            .unwrap()
            .iter()
            .map(|z| z.re)
            .fold(f64::NEG_INFINITY, f64::max);
        assert!(a <= w.value + 1e-9, "point {p:?} has {a} > {}", w.value);
    }
}

fn radical_inverse(mut i: u32, base: u32) -> f64 {
    let (mut f, mut r) = (1.0, 0.0);
    while i > 0 {
        f /= base as f64;
        r += f * (i % base) as f64;
        i /= base;
    }
    r
}

#[test]
fn worst_iso_margin_on_a_stable_box() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("small.toml");
    std::fs::write(
        &path,
        "suspension = \"active\"\n[[axis]]\nparam = \"derivatives.CL_h\"\nscale = [0.95, 1.05]\nsteps = 64\n\
         [[axis]]\nparam = \"derivatives.CM_theta\"\nscale = [0.9, 1.1]\nsteps = 64\n[metrics]\nstations = [\"cg\", \"rear\"]\n",
    )
    .unwrap();
    let plan = Plan::from_file(&path).unwrap();
    let opts = WorstCaseOptions {
        steps: 8,
        seeds: 2,
        max_iters: 60,
        ..Default::default()
    };
    let w = worst_case(&plan, WorstMetric::IsoMargin, &mut Backend::Cpu, &opts).unwrap();
    assert_eq!(w.coarse_points, 64);
    assert!(w.value.is_finite() && w.value > 0.0 && w.value >= w.coarse_best - 1e-12);
    assert!(!w.unstable && w.spectral_abscissa < 0.0);
    assert!(w.station.is_some());
    // A Monte Carlo file has no box.
    let mc = Plan::from_file(&sweep_file("active-monte-carlo.toml")).unwrap();
    assert!(matches!(
        worst_case(&mc, WorstMetric::SpectralAbscissa, &mut Backend::Cpu, &opts),
        Err(RobustError::BadInput(_))
    ));
}

// ---------------------------------------------------------------- the binary

fn run(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .output()
        .expect("the binary runs")
}

fn json_of(o: &Output) -> serde_json::Value {
    assert!(
        o.status.success(),
        "exit {:?}: {}",
        o.status.code(),
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("stdout is one JSON object")
}

#[test]
fn margins_json_shape() {
    let v = json_of(&run(&["margins", "--json", "--steps", "200"]));
    let list = v["margins"].as_array().unwrap();
    assert_eq!(list.len(), 60);
    for m in list {
        assert!(m["param"].is_string());
        assert!(m["direction"] == "+" || m["direction"] == "-");
        assert!(m["boundary_scale"].is_null() || m["boundary_scale"].is_f64());
        if m["boundary_scale"].is_f64() {
            assert!(m["crossing"]["re"].is_f64() && m["crossing"]["im"].is_f64());
            assert!(m["frequency_hz"].is_f64());
        } else {
            assert!(m["crossing"].is_null() && m["frequency_hz"].is_null());
        }
    }
    let h = list
        .iter()
        .find(|m| m["param"] == "path.h_r" && m["direction"] == "+")
        .unwrap();
    assert!(h["boundary_scale"].as_f64().unwrap() > 1.0);
    // Human output ranks and names units.
    let o = run(&["margins", "--suspension", "rigid", "--steps", "200"]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("derivatives.CL_h") && text.contains("1/tau_D"),
        "{text}"
    );
}

#[test]
fn sensitivity_json_and_figures() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sens");
    let v = json_of(&run(&[
        "sensitivity",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]));
    let params = v["parameters"].as_array().unwrap();
    assert_eq!(params.len(), 30);
    let n = v["eigenvalues"].as_array().unwrap().len();
    assert_eq!(n, 6);
    for p in params {
        assert!(p["abscissa"]["normalised"].is_f64());
        assert!(p["rms"]["logarithmic"].is_f64());
        assert_eq!(p["eigenvalues"].as_array().unwrap().len(), n);
    }
    // Ranked by |p·∂α/∂p|.
    let mags: Vec<f64> = params
        .iter()
        .map(|p| p["abscissa"]["normalised"].as_f64().unwrap().abs())
        .collect();
    assert!(mags.windows(2).all(|w| w[0] >= w[1]));
    for name in ["sensitivity_abscissa", "sensitivity_rms"] {
        let png = std::fs::read(out.join(format!("{name}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        let w = u32::from_be_bytes([png[16], png[17], png[18], png[19]]);
        assert_eq!(w, 900);
        let csv = std::fs::read_to_string(out.join(format!("{name}.csv"))).unwrap();
        assert_eq!(csv.lines().count(), 31, "{name}.csv");
    }
    assert_eq!(v["files"].as_array().unwrap().len(), 4);
}

#[test]
fn worst_case_json_shape() {
    let file = sweep_file("active-derivative-uncertainty.toml");
    let v = json_of(&run(&[
        "worst-case",
        "--sweep",
        file.to_str().unwrap(),
        "--backend",
        "cpu",
        "--steps",
        "12",
        "--json",
    ]));
    assert_eq!(v["metric"], "spectral_abscissa");
    assert_eq!(v["coarse_points"], 144);
    assert!(v["value"].as_f64().unwrap() >= v["coarse_best"].as_f64().unwrap() - 1e-9);
    assert!(v["unstable"].is_boolean());
    assert!(v["worst_point"]["derivatives.CL_h"].is_f64());
    assert_eq!(v["backend"], "cpu");
}

#[test]
fn bad_arguments_exit_2() {
    let mc = sweep_file("active-monte-carlo.toml");
    let cases: [&[&str]; 8] = [
        &["margins", "--range", "2.0,3.0"],
        &["margins", "--range", "0.5"],
        &["margins", "--tol", "-1"],
        &["margins", "--suspension", "hover"],
        &["sensitivity", "--suspension", "hover"],
        &[
            "worst-case",
            "--sweep",
            mc.to_str().unwrap(),
            "--backend",
            "cpu",
        ],
        &[
            "worst-case",
            "--sweep",
            "/nonexistent/sweep.toml",
            "--backend",
            "cpu",
        ],
        &[
            "worst-case",
            "--sweep",
            mc.to_str().unwrap(),
            "--metric",
            "rms",
        ],
    ];
    for args in cases {
        let o = run(args);
        assert_eq!(
            o.status.code(),
            Some(2),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(!o.stderr.is_empty(), "{args:?} says nothing");
    }
}
