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
use ridesweep::lti::analysis::{analyze, ModeInfo};
use ridesweep::lti::model::Model;
use ridesweep::numeric::riccati::solve_care;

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

/// The modes, as python-control's `damp` gives each pole's natural frequency
/// (rad/s) and damping ratio: ours list a pair once (Im > 0), so every pole
/// of `damp` with Im ≥ 0 is one of our modes and there are no others.
#[test]
fn modes_are_what_damp_gives() {
    for case in reference()["models"].as_array().unwrap() {
        let file = case["file"].as_str().unwrap();
        let m = load(file);
        assert_eq!(m.time_unit, "s", "{file}: damp's frequencies are rad/s");
        let r = analyze(&m, &m.nominal, Boundary1978::ReducedComfort, Exposure::H1).unwrap();
        let damp: Vec<[f64; 4]> = serde_json::from_value(case["damp"].clone()).unwrap();
        let upper: Vec<&[f64; 4]> = damp.iter().filter(|d| d[1] >= 0.0).collect();
        assert_eq!(
            r.modes.len(),
            upper.len(),
            "{file}: one mode per real pole and pair"
        );
        let scale = damp.iter().map(|d| d[2]).fold(0.0, f64::max);
        for d in upper {
            let mode = r
                .modes
                .iter()
                .min_by(|a, b| {
                    let dist = |x: &&ModeInfo| (x.re - d[0]).hypot(x.im - d[1]);
                    dist(a).total_cmp(&dist(b))
                })
                .unwrap();
            assert!(
                (mode.re - d[0]).hypot(mode.im - d[1]) <= 1e-10 * scale,
                "{file}: no mode at {d:?}"
            );
            assert!(
                (mode.natural_frequency_rad_s - d[2]).abs() <= 1e-10 * scale,
                "{file}: ω_n {} vs {}",
                mode.natural_frequency_rad_s,
                d[2]
            );
            assert!(
                (mode.damping - d[3]).abs() <= 1e-9,
                "{file}: ζ {} vs {}",
                mode.damping,
                d[3]
            );
            let two_pi = 2.0 * std::f64::consts::PI;
            assert!(
                (mode.natural_frequency_hz * two_pi - mode.natural_frequency_rad_s).abs()
                    <= 1e-12 * scale
            );
            assert!((mode.damped_frequency_hz * two_pi - d[1]).abs() <= 1e-10 * scale);
            assert_eq!(mode.period_s.is_some(), d[1] != 0.0);
        }
    }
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
            // python-control writes 90° wherever γ_max = N/D is exactly ∞ in
            // floating point (D = 1 − α(1 + σ)/2 = 0, here a state that K does
            // not feed back: S_ii = 1, α = 2/(1 + σ)) and the angle where the
            // unit circle meets the disk's boundary everywhere else; ours is
            // that angle throughout (acos γ_min at D = 0), issue 23 §5.
            let d = 1.0 - 0.5 * w * (1.0 + skew);
            let pm = match want["phase_margin_deg"].as_f64().unwrap() {
                pm if pm == 90.0 && d.abs() < 1e-12 => {
                    let g_min = (1.0 - 0.5 * w * (1.0 - skew)) / (1.0 + 0.5 * w * (1.0 + skew));
                    g_min.acos().to_degrees()
                }
                pm => pm,
            };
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

/// The rms of output `o` of the model's closed loop at `p` under the fixed
/// gain `k` (no Family, no expansion: the model's own matrices).
fn rms_under_fixed_gain(m: &Model, p: &[f64], k: &DMatrix<f64>, o: usize) -> f64 {
    let a = m.a.eval(p) + m.b.eval(p) * k;
    let c = m.c.eval(p) + m.d.eval(p) * k;
    let e = m.e.eval(p);
    let (sigma, _) =
        ridesweep::numeric::lyapunov::solve_lyapunov(&a, &(&e * e.transpose())).unwrap();
    (c.row(o) * sigma * c.row(o).transpose())[(0, 0)].sqrt()
}

/// `sensitivity --model`: the rms derivative against central differences of
/// the model's own matrices (parameters and gain entries, the LQR gain held
/// fixed), and two closed forms: the rms is proportional to n0 and to
/// 2^road_class (E ∝ n0·√(4^road_class)), so ∂ln r/∂ln n0 = 1 exactly and
/// ∂ln r/∂road_class = ln 2 — the second through the central-difference
/// fallback, since 4^road_class has no polynomial expansion.
#[test]
fn model_sensitivities_match_differences_and_closed_forms() {
    use ridesweep::robust::sensitivity::{model_sensitivities, DerivativeSource};
    let m = load("sweeps/models/quarter-car-lqr.toml");
    let s = model_sensitivities(&m, None).unwrap();
    assert_eq!(
        (s.rms_output.as_str(), s.rms_unit.as_str()),
        ("body_accel", "m/s^2")
    );
    let k0 = m.closed_loop(&m.nominal).unwrap().gain.unwrap();
    let r0 = *s.rms.as_ref().unwrap();
    assert!((rms_under_fixed_gain(&m, &m.nominal, &k0, 0) - r0).abs() < 1e-12 * r0);
    let by = |name: &str| s.params.iter().find(|p| p.param == name).unwrap();
    let log = |name: &str| by(name).rms_normalised().unwrap() / r0;
    assert!((log("n0") - 1.0).abs() < 1e-12, "n0: {}", log("n0"));
    assert_eq!(by("n0").source, DerivativeSource::Parametric);
    assert!(
        (by("road_class").rms.unwrap() / r0 - 2f64.ln()).abs() < 1e-7,
        "road_class: {}",
        by("road_class").rms.unwrap() / r0
    );
    assert_eq!(by("road_class").source, DerivativeSource::CentralDifference);
    // Every parameter and gain entry the model has.
    assert_eq!(
        s.params.len(),
        m.param_names.len() - 4 + k0.len(),
        "the LQR weights do not enter a fixed-gain loop"
    );
    for p in &s.params {
        let at = |x: f64| {
            let mut values = m.nominal.clone();
            let mut k = k0.clone();
            if let Some(rc) = p.param.strip_prefix("K[1,") {
                k[(0, rc.trim_end_matches(']').parse::<usize>().unwrap() - 1)] = x;
            } else {
                values[m.param_names.iter().position(|n| *n == p.param).unwrap()] = x;
            }
            rms_under_fixed_gain(&m, &values, &k, 0)
        };
        let (x0, h) = (p.nominal, 1e-5 * p.nominal.abs());
        let d1 = (at(x0 + h) - at(x0 - h)) / (2.0 * h);
        let d2 = (at(x0 + 2.0 * h) - at(x0 - 2.0 * h)) / (4.0 * h);
        let tol = (d2 - d1).abs() + 1e-12 * r0 / h + 1e-9 * d1.abs();
        let got = p.rms.unwrap();
        assert!(
            (got - d1).abs() <= tol,
            "{}: ∂r/∂p {got} vs difference {d1} (tol {tol:.2e})",
            p.param
        );
    }
}

/// The TRACV active model file linearises to the built-in sensitivities:
/// the same derivative of the spectral abscissa and of the rms c.g.
/// acceleration for every parameter the two share (the stability and
/// control derivatives, and the gain entries as K[i,j]).
#[test]
fn tracv_model_sensitivities_are_the_built_in_ones() {
    use ridesweep::robust::sensitivity::{model_sensitivities, sensitivities};
    use ridesweep::vehicle::file::Vehicle;
    use ridesweep::vehicle::statespace::{Suspension, RIGID_STATES};
    let theirs = sensitivities(&Vehicle::tracv_1977(), Suspension::Active).unwrap();
    let mine =
        model_sensitivities(&load("sweeps/models/tracv-active.toml"), Some("accel_g_cg")).unwrap();
    let (r_t, r_m) = (*theirs.rms.as_ref().unwrap(), *mine.rms.as_ref().unwrap());
    assert!((r_t - r_m).abs() < 1e-11 * r_t, "{r_m} vs {r_t} g");
    // Relative to the largest of each kind: a sensitivity that is zero in
    // exact arithmetic is rounding noise (1e-15) in both.
    let scale = |f: &dyn Fn(&ridesweep::robust::sensitivity::ParamSensitivity) -> f64| {
        theirs.params.iter().map(|p| f(p).abs()).fold(0.0, f64::max)
    };
    let s_abscissa = scale(&|p| p.abscissa_normalised());
    let s_rms = scale(&|p| p.rms_normalised().unwrap());
    let mut compared = 0;
    for t in &theirs.params {
        let name = match t.param.split_once('.') {
            Some(("derivatives" | "control_derivatives", d)) => d.to_string(),
            Some(("gain", g)) => {
                let (u, x) = g.split_once('.').unwrap();
                let r = if u == "dw1" { 1 } else { 2 };
                let c = RIGID_STATES.iter().position(|s| *s == x).unwrap() + 1;
                format!("K[{r},{c}]")
            }
            _ => continue,
        };
        let m = mine
            .params
            .iter()
            .find(|p| p.param == name)
            .unwrap_or_else(|| panic!("{name}"));
        let close = |a: f64, b: f64, scale: f64, what: &str| {
            assert!(
                (a - b).abs() <= 1e-10 * scale,
                "{} ({name}) {what}: model {a} vs built-in {b}",
                t.param
            )
        };
        close(
            m.abscissa_normalised(),
            t.abscissa_normalised(),
            s_abscissa,
            "p ∂α/∂p",
        );
        close(
            m.rms_normalised().unwrap(),
            t.rms_normalised().unwrap(),
            s_rms,
            "p ∂r/∂p",
        );
        compared += 1;
    }
    assert_eq!(compared, 12 + 12, "8 + 4 derivatives and 12 gain entries");
}

#[test]
fn sensitivity_of_a_model_file_runs_and_refuses_an_unknown_output() {
    let dir = std::env::temp_dir();
    let file = format!("{ROOT}/sweeps/models/quarter-car.toml");
    let out = ok(&run_in(&dir, &["sensitivity", "--model", &file, "--json"]))
        .stdout
        .clone();
    let v: Value = serde_json::from_slice(&out).unwrap();
    assert_eq!(v["rms"]["output"], "body_accel");
    assert_eq!(v["eigenvalue_unit"], "1/s");
    assert!(v["suspension"].is_null());
    let e = exits(
        &run_in(&dir, &["sensitivity", "--model", &file, "--output", "seat"]),
        2,
    );
    assert!(
        e.contains("`seat` is not an output") && e.contains("body_accel, travel, tyre_defl"),
        "{e}"
    );
}

/// Issue 23 §5, the smaller items, each against what it must say: an entry of
/// 1e200 is a numerical failure (exit 3) in `margins` as in `analyze`; a
/// non-symmetric `Qy` is bad input (exit 2) naming the entries; an unstable
/// loop in a model counted in milliseconds is reported in 1/s.
#[test]
fn refusals_name_the_right_kind_and_unit() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let write = |name: &str, text: &str| std::fs::write(d.join(name), text).unwrap();
    write(
        "big.toml",
        "[parameters]\np = 1.0\n[system]\nstates = [\"x1\", \"x2\"]\nnoises = [\"w\"]\noutputs = [\"y\"]\nA = [[-1, \"1e200*p\"], [0, -2]]\nE = [[1], [1]]\nC = [[1, 0]]\n",
    );
    for cmd in ["analyze", "margins"] {
        let e = exits(&run_in(d, &[cmd, "--model", "big.toml"]), 3);
        assert!(e.contains("1e200"), "{cmd}: {e}");
    }
    write(
        "qy.toml",
        "[parameters]\np = 1.0\n[system]\nstates = [\"x1\", \"x2\"]\ninputs = [\"u\"]\noutputs = [\"y1\", \"y2\"]\nA = [[0, 1], [-1, \"-0.1*p\"]]\nB = [[0], [1]]\nC = [[1, 0], [0, 1]]\n[lqr]\nQy = [[1, 0.5], [0, 1]]\nR = [[1]]\n",
    );
    let e = exits(&run_in(d, &["analyze", "--model", "qy.toml"]), 2);
    assert!(
        e.contains("`lqr.Qy` is not symmetric") && e.contains("[1][2] = 0.5"),
        "{e}"
    );
    write(
        "unstable-ms.toml",
        "time_unit = \"ms\"\n[parameters]\np = 1.0\n[system]\nstates = [\"x1\"]\ninputs = [\"u\"]\noutputs = [\"y\"]\nA = [[1]]\nB = [[1]]\nC = [[1]]\n[feedback]\nK = [[0.5]]\n",
    );
    let e = exits(
        &run_in(d, &["disk-margins", "--model", "unstable-ms.toml"]),
        3,
    );
    assert!(e.contains("(1/s): 1500.0000"), "{e}");
    assert!(!e.contains("tau_D"), "{e}");
}
