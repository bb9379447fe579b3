//! Model files against a second implementation: the shipped quarter cars'
//! closed-loop eigenvalues, LQR gains (output weights, so with cross terms)
//! and rms, as python-control computes them from matrices written out by hand
//! (`tests/data/model_reference.py` → `model_reference.json`); the CARE solver
//! on Riccati benchmark problems with exact solutions; and the commands
//! `analyze --model` and `design lqr --model` as a user runs them.
mod common;

use nalgebra::DMatrix;
use serde_json::Value;

use common::cli::{exits, ok, run_in};
use ridesweep::analysis::iso2631::{Boundary1978, Exposure};
use ridesweep::analysis::riccati::solve_care;
use ridesweep::lti::analysis::analyze;
use ridesweep::lti::model::Model;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn reference() -> Value {
    let p = format!("{ROOT}/tests/data/model_reference.json");
    serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()
}

fn matrix(v: &Value) -> DMatrix<f64> {
    let rows: Vec<Vec<f64>> = serde_json::from_value(v.clone()).unwrap();
    DMatrix::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j])
}

fn load(file: &str) -> Model {
    Model::load(std::path::Path::new(&format!("{ROOT}/{file}"))).unwrap()
}

#[test]
fn shipped_models_match_python_control() {
    for case in reference()["models"].as_array().unwrap() {
        let file = case["file"].as_str().unwrap();
        let m = load(file);
        let r = analyze(&m, &m.nominal, Boundary1978::ReducedComfort, Exposure::H1).unwrap();
        let mut ev: Vec<(f64, f64)> = r.eigenvalues.iter().map(|z| (z.re, z.im)).collect();
        ev.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
        let want: Vec<(f64, f64)> = case["eigenvalues"]
            .as_array()
            .unwrap()
            .iter()
            .map(|z| (z[0].as_f64().unwrap(), z[1].as_f64().unwrap()))
            .collect();
        let scale = want.iter().map(|z| z.0.hypot(z.1)).fold(0.0, f64::max);
        assert_eq!(ev.len(), want.len(), "{file}");
        for (g, w) in ev.iter().zip(&want) {
            let err = (g.0 - w.0).hypot(g.1 - w.1);
            assert!(err <= 1e-10 * scale, "{file}: eigenvalue {g:?} vs {w:?}");
        }
        let rms = r.rms.as_ref().unwrap();
        for (name, v) in case["rms"].as_object().unwrap() {
            let i = m.outputs.iter().position(|o| o == name).unwrap();
            let w = v.as_f64().unwrap();
            assert!(
                ((rms[i] - w) / w).abs() < 1e-9,
                "{file}: rms {name} {} vs {w}",
                rms[i]
            );
        }
        if let Some(g) = case.get("gains") {
            let want = matrix(g);
            let got = r.closed.gain.as_ref().unwrap();
            let err = (got - &want).abs().max() / want.abs().max();
            assert!(
                err < 1e-8,
                "{file}: gains {got} vs {want} (relative {err:e})"
            );
            assert!(r.closed.riccati.as_ref().unwrap().relative_residual < 1e-12);
        }
        // The body acceleration is judged by ISO 2631; its bands hold no more
        // than its total mean square (they cover 0.89–89 Hz of it).
        let iso = &r.iso[0];
        assert_eq!(m.outputs[iso.output], "body_accel");
        let bands: f64 = iso.band_rms_ms2.iter().map(|x| x * x).sum();
        assert!(
            bands <= rms[0] * rms[0] && bands > 0.5 * rms[0] * rms[0],
            "{bands} vs {}",
            rms[0]
        );
        assert!(iso.weighted_rms_ms2 > 0.0 && iso.weighted_rms_ms2 < rms[0]);
    }
}

#[test]
fn the_care_solver_meets_exact_benchmark_solutions() {
    for case in reference()["carex"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        let [a, b, q, r, n, x] = ["A", "B", "Q", "R", "N", "X"].map(|k| matrix(&case[k]));
        let sol = solve_care(&a, &b, &q, &r, &n).unwrap_or_else(|e| panic!("{name}: {e}"));
        let err = (&sol.p - &x).norm() / x.norm();
        assert!(
            err < 1e-10,
            "{name}: X = {} vs {x} (relative {err:e})",
            sol.p
        );
        assert!(sol.closed_loop.iter().all(|z| z.re < 0.0), "{name}");
    }
}

#[test]
fn analyze_and_design_run_on_a_model_file() {
    let tmp = tempfile::tempdir().unwrap();
    let lqr = format!("{ROOT}/sweeps/models/quarter-car-lqr.toml");
    let o = run_in(tmp.path(), &["analyze", "--model", &lqr, "--json"]);
    let v: Value = serde_json::from_slice(&ok(&o).stdout).unwrap();
    assert_eq!(v["eigenvalues"].as_array().unwrap().len(), 5);
    assert!(v["rms"]["body_accel"].as_f64().unwrap() > 0.0);
    assert_eq!(v["gains"].as_array().unwrap().len(), 1);
    assert!(v["iso2631"]["body_accel"]["wk_weighted_rms_ms2"]
        .as_f64()
        .is_some());
    let want = matrix(&reference()["models"][1]["gains"]);
    let o = run_in(tmp.path(), &["design", "lqr", "--model", &lqr, "--json"]);
    let d: Value = serde_json::from_slice(&ok(&o).stdout).unwrap();
    let got = matrix(&d["gains"]);
    assert!((got - &want).abs().max() < 1e-8 * want.abs().max());
    let o = run_in(tmp.path(), &["analyze", "--model", &lqr]);
    let text = String::from_utf8_lossy(&ok(&o).stdout).into_owned();
    assert!(
        text.contains("body_accel") && text.contains("W_k"),
        "{text}"
    );

    // A wrong entry: exit 2 with the file, line and entry.
    let bad = std::fs::read_to_string(&lqr).unwrap().replace(
        "\"-ks/ms\", 0, \"-cs/ms\", \"cs/ms\", 0],\n     [\"ks/mu\"",
        "\"-ks/ms\", 0, \"-cs/ms\", \"cs/ms\", 0],\n     [\"ks/mu2\"",
    );
    std::fs::write(tmp.path().join("bad.toml"), bad).unwrap();
    let e = exits(&run_in(tmp.path(), &["analyze", "--model", "bad.toml"]), 2);
    assert!(
        e.contains("bad.toml, line") && e.contains("system.A[4][1]") && e.contains("mu2"),
        "{e}"
    );
    // An unstable open loop: the report, then exit 3.
    let text = "[system]\nstates = [\"x\"]\nnoises = [\"w\"]\noutputs = [\"x\"]\nA = [[0.5]]\nE = [[1]]\nC = [[1]]\n";
    std::fs::write(tmp.path().join("unstable.toml"), text).unwrap();
    let e = exits(
        &run_in(tmp.path(), &["analyze", "--model", "unstable.toml"]),
        3,
    );
    assert!(e.contains("unstable") && e.contains("0.5000"), "{e}");
    let e = exits(
        &run_in(tmp.path(), &["analyze", "--model", "missing.toml"]),
        2,
    );
    assert!(e.contains("missing.toml"), "{e}");

    // Disk margins of the file's LQR loop, as the JSON names them.
    let o = run_in(tmp.path(), &["disk-margins", "--model", &lqr, "--json"]);
    let v: Value = serde_json::from_slice(&ok(&o).stdout).unwrap();
    for side in ["input", "output"] {
        let l = &v[side]["loops"][0];
        for key in [
            "loop",
            "disk_margin",
            "gain_margin_db",
            "phase_margin_deg",
            "frequency_hz",
        ] {
            assert!(!l[key].is_null(), "{side} {key}: {v}");
        }
        assert!(v[side]["multiloop"]["disk_margin"].as_f64().unwrap() > 0.0);
    }
    assert_eq!(v["output"]["loops"].as_array().unwrap().len(), 5);
    let e = exits(
        &run_in(tmp.path(), &["disk-margins", "--model", "unstable.toml"]),
        2,
    );
    assert!(e.contains("feedback law"), "{e}");
}

/// Disk margins against python-control's `disk_margins` (slycot's μ bound for
/// the multiloop ones) on a grid of 20001 frequencies: the built-in active
/// TRACV design (two controls, six states) balanced and with skew ±0.5, and
/// the LQR quarter car balanced and with skew 1 (the sensitivity S).
#[test]
fn disk_margins_match_python_control() {
    use ridesweep::robust::disk::{disk_margins, DiskMargin};
    for case in reference()["disk_margins"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        let [a, b, k] = ["A", "B", "K"].map(|key| matrix(&case[key]));
        let skew = case["skew"].as_f64().unwrap_or(0.0);
        let (input, output) = disk_margins(&a, &b, &k, skew).unwrap();
        let check = |what: &str, got: &DiskMargin, want: &Value| {
            let w = want["disk_margin"].as_f64().unwrap();
            // A grid can only miss the peak: ours (refined) is never larger
            // than the grid's beyond rounding, and within 1e-3 of it.
            assert!(
                got.disk_margin <= w * (1.0 + 1e-9) && got.disk_margin >= w * (1.0 - 1e-3),
                "{name} {what}: {} vs python-control {w}",
                got.disk_margin
            );
            if let Some(gm) = want["gain_margin_db"].as_f64() {
                assert!(
                    (got.gain_margin_db - gm).abs() <= 1e-3 * gm.max(1.0),
                    "{name} {what}: gain {} dB vs {gm}",
                    got.gain_margin_db
                );
            }
            let pm = want["phase_margin_deg"].as_f64().unwrap();
            assert!(
                (got.phase_margin_deg - pm).abs() <= 1e-3 * pm.max(1.0),
                "{name} {what}: phase {} vs {pm}",
                got.phase_margin_deg
            );
        };
        for (side, got, want) in [
            ("input", &input, &case["input"]),
            ("output", &output, &case["output"]),
        ] {
            check(
                &format!("{side} multiloop"),
                &got.multiloop,
                &want["multiloop"],
            );
            for (i, (g, w)) in got
                .loops
                .iter()
                .zip(want["loops"].as_array().unwrap())
                .enumerate()
            {
                check(&format!("{side} loop {i}"), g, w);
            }
        }
    }
}
