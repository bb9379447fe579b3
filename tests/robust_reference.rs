//! Disk margins and Riccati solutions against python-control 0.10.2 / slycot
//! 0.7.1 / scipy 1.17.1 (`tests/data/robust_reference.py` writes
//! `robust_reference.json`): the loops of issue 23 §2 and §5 — integrators,
//! an undamped oscillator, python-control's spinning satellite and PVTOL
//! (its `pvtol-lqr.py` third design, with and without a 1e-6 leak), skew 1 —
//! and Riccati equations with no stabilising solution (the indefinite cost of
//! `statefbk_test.py`, an unreachable undamped mode) or a control weight from
//! 1 down to 1e-8 on a 12-state chain.
use nalgebra::DMatrix;
use serde_json::Value;

use ridesweep::numeric::riccati::solve_care;
use ridesweep::robust::disk::{disk_margins, DiskMargin};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn reference() -> Value {
    let p = format!("{ROOT}/tests/data/robust_reference.json");
    serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()
}

fn matrix(v: &Value) -> DMatrix<f64> {
    let rows: Vec<Vec<f64>> = serde_json::from_value(v.clone()).unwrap();
    let cols = rows.first().map_or(0, Vec::len);
    DMatrix::from_fn(rows.len(), cols, |i, j| rows[i][j])
}

/// One margin against python-control's grid minimum: ours (refined between
/// and beyond the grid, ω = 0 included) is never larger than the grid's
/// beyond rounding and within 1e-3 of it; gain and phase margins to 1e-3 of
/// the value. Where python-control's γ_max is
/// exactly ∞ it writes 90° (ours: the continuous angle, `disk_gain_phase_skewed`).
fn check(name: &str, skew: f64, got: &DiskMargin, want: &Value) {
    let w = want["disk_margin"].as_f64().unwrap();
    assert!(
        got.disk_margin <= w * (1.0 + 1e-9) && got.disk_margin >= w * (1.0 - 1e-3),
        "{name}: disk margin {} vs python-control {w}",
        got.disk_margin
    );
    // Where D = 1 − α(1 + σ)/2 is at rounding level (α = 2, balanced: the
    // integrators) the gain margin is ∞ within rounding, and both tools
    // print a few hundred dB of rounding noise (python-control 309.5, ours 319).
    let at_pole = (1.0 - 0.5 * w * (1.0 + skew)).abs() < 1e-9;
    if let (Some(gm), true) = (want["gain_margin_db"].as_f64(), at_pole) {
        assert!(
            gm > 150.0 && got.gain_margin_db > 150.0,
            "{name}: {gm} vs {}",
            got.gain_margin_db
        );
    } else if let Some(gm) = want["gain_margin_db"].as_f64() {
        assert!(
            (got.gain_margin_db - gm).abs() <= 1e-3 * gm.abs().max(1.0),
            "{name}: gain margin {} dB vs {gm}",
            got.gain_margin_db
        );
    }
    let pm = want["phase_margin_deg"].as_f64().unwrap();
    let d = 1.0 - 0.5 * w * (1.0 + skew);
    if !(pm == 90.0 && d.abs() < 1e-12) {
        assert!(
            (got.phase_margin_deg - pm).abs() <= 1e-3 * pm.max(1.0),
            "{name}: phase margin {} vs {pm}",
            got.phase_margin_deg
        );
    }
}

#[test]
fn disk_margins_match_python_control_where_the_loop_has_imaginary_axis_poles() {
    let cases = reference()["disk_margins"].as_array().unwrap().clone();
    assert_eq!(cases.len(), 10);
    for case in &cases {
        let name = case["name"].as_str().unwrap();
        let [a, b, k] = ["A", "B", "K"].map(|key| matrix(&case[key]));
        let skew = case["skew"].as_f64().unwrap();
        // python-control's u = −K x; ours u = K x.
        let (input, output) = disk_margins(&a, &b, &(-k), skew).unwrap();
        for (side, got, want) in [
            ("input", &input, &case["input"]),
            ("output", &output, &case["output"]),
        ] {
            check(
                &format!("{name} {side} multiloop"),
                skew,
                &got.multiloop,
                &want["multiloop"],
            );
            let loops = want["loops"].as_array().unwrap();
            assert_eq!(got.loops.len(), loops.len(), "{name} {side}");
            for (i, (g, w)) in got.loops.iter().zip(loops).enumerate() {
                check(&format!("{name} {side} loop {i}"), skew, g, w);
            }
        }
        println!(
            "{name}: input multiloop {:.6} (python-control {:.6}), output multiloop {:.6} at {:.4} rad/s ({:.6})",
            input.multiloop.disk_margin,
            case["input"]["multiloop"]["disk_margin"],
            output.multiloop.disk_margin,
            output.multiloop.omega,
            case["output"]["multiloop"]["disk_margin"],
        );
    }
    // The numbers: the scalar integrator's α = 2 and 90°, and the
    // PVTOL with a 1e-6 leak, whose output multiloop margin came out 8.3e-122
    // at 9.5e-8 Hz: 0.1425 at 1.02 Hz.
    let leak = cases.iter().find(|c| c["name"] == "PVTOL leak").unwrap();
    let [a, b, k] = ["A", "B", "K"].map(|key| matrix(&leak[key]));
    let (_, out) = disk_margins(&a, &b, &(-k), 0.0).unwrap();
    let f_hz = out.multiloop.omega / (2.0 * std::f64::consts::PI);
    assert!(
        (out.multiloop.disk_margin - 0.1425).abs() < 5e-4,
        "{:?}",
        out.multiloop
    );
    assert!((f_hz - 1.02).abs() < 0.01, "{f_hz} Hz");
    let int = cases
        .iter()
        .find(|c| c["name"] == "scalar integrator LQR")
        .unwrap();
    let [a, b, k] = ["A", "B", "K"].map(|key| matrix(&int[key]));
    let (inp, out) = disk_margins(&a, &b, &(-k), 0.0).unwrap();
    for m in [&inp.loops[0], &inp.multiloop, &out.loops[0], &out.multiloop] {
        assert!((m.disk_margin - 2.0).abs() < 1e-12, "{m:?}");
        assert!((m.phase_margin_deg - 90.0).abs() < 1e-9, "{m:?}");
    }
}

#[test]
fn riccati_equations_match_scipy_or_say_why_there_is_no_solution() {
    for case in reference()["riccati"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        let [a, b, q, r] = ["A", "B", "Q", "R"].map(|key| matrix(&case[key]));
        let n = if case["N"].is_null() {
            DMatrix::zeros(a.nrows(), b.ncols())
        } else {
            matrix(&case["N"])
        };
        let got = solve_care(&a, &b, &q, &r, &n);
        if !case["stabilizing"].as_bool().unwrap() {
            let e = got.expect_err(name).to_string();
            // scipy: "The associated Hamiltonian pencil has eigenvalues too
            // close to the imaginary axis"; ours names them and the cause.
            assert!(e.contains("imaginary axis"), "{name}: {e}");
            assert!(!e.contains("residual"), "{name}: {e}");
            println!("{name}: {e}");
            continue;
        }
        let s = got.unwrap_or_else(|e| panic!("{name}: {e}"));
        let x = matrix(&case["X"]);
        let rel = (&s.p - &x).norm() / x.norm();
        let scipy = case["residual"].as_f64().unwrap();
        println!(
            "{name}: ‖P − X_scipy‖/‖X‖ = {rel:.1e}, residual {:.1e} (scipy {scipy:.1e}), {} sign steps",
            s.relative_residual, s.sign_iterations
        );
        // Both are solutions to their residuals; P's is at rounding level.
        assert!(
            s.relative_residual < 1e-13,
            "{name}: {}",
            s.relative_residual
        );
        assert!(rel < 1e-8, "{name}: {rel:e}");
        assert!(s.closed_loop.iter().all(|z| z.re < 0.0), "{name}");
    }
}
