//! Expression programs (a model's entries that are not polynomial in the
//! swept parameters) on the GPU against the CPU: the kernels' own f64 (and
//! f32) exp, ln, sin, cos, pow and powi against Rust's `std` on a one-state
//! model whose eigenvalue is the expression itself, on Monte Carlo samples
//! (uploaded, so both sides see the same parameter bits); and the quarter car
//! swept over speed and road class (E ∝ √V · 2^class) against python-control
//! at the nominal and the CPU everywhere (`--verify`).
mod common;

use std::path::PathBuf;

use common::cli::{ok, run_in};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ridesweep-programs-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// (x, spectral abscissa) of every row of a one-parameter points.csv.
fn pairs(dir: &std::path::Path) -> Vec<(f64, f64)> {
    std::fs::read_to_string(dir.join("points.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            // min_damping is empty for a positive real eigenvalue.
            let mut v = l.split(',').map(|x| x.parse::<f64>().unwrap());
            (v.next().unwrap(), v.next().unwrap())
        })
        .collect()
}

#[test]
fn the_kernels_transcendentals_match_std() {
    if common::context("model_programs").is_none() {
        return;
    }
    // (expression of x; per precision the uniform range of x and the
    // tolerance in units of its ε relative to max(|f|, floor); floor): the
    // eigenvalue of A = [[f(x)]] is f(x). f32 ranges are narrower (f32's own
    // range; the reductions' error grows with |x| in f32).
    type Case = (&'static str, [f64; 2], f64, [f64; 2], f64, f64);
    let cases: [Case; 8] = [
        ("exp(x)", [-300.0, 300.0], 8.0, [-20.0, 20.0], 64.0, 0.0),
        ("ln(x)", [1e-12, 1e12], 8.0, [1e-6, 1e6], 16.0, 1.0),
        ("ln(x)", [0.5, 2.0], 8.0, [0.5, 2.0], 8.0, 1.0),
        ("sin(x)", [-1e4, 1e4], 8.0, [-30.0, 30.0], 32.0, 1.0),
        ("cos(x)", [-30.0, 30.0], 8.0, [-30.0, 30.0], 32.0, 1.0),
        ("x^0.37", [1e-6, 1e6], 8.0, [1e-3, 1e3], 64.0, 0.0),
        ("x^-7 + x^5", [0.5, 2.0], 8.0, [0.5, 2.0], 16.0, 0.0),
        (
            "sqrt(x)*exp(-x/4)",
            [0.0, 40.0],
            8.0,
            [0.0, 40.0],
            64.0,
            0.0,
        ),
    ];
    let dir = scratch("math");
    for (i, &(expr, range64, ulps64, range32, ulps32, floor)) in cases.iter().enumerate() {
        let model = format!(
            "[parameters]\nx = 1.0\n[system]\nstates = [\"s\"]\noutputs = [\"s\"]\nA = [[\"{expr}\"]]\nC = [[1]]\n"
        );
        std::fs::write(dir.join(format!("m{i}.toml")), model).unwrap();
        let f = |x: f64| {
            ridesweep::lti::expr::Expr::parse(expr, &["x".to_string()])
                .unwrap()
                .eval(&[x])
        };
        for (precision, [lo, hi], ulps, eps) in [
            ("f64", range64, ulps64, f64::EPSILON),
            ("f32", range32, ulps32, f32::EPSILON as f64),
        ] {
            let sweep = format!(
                "model = \"m{i}.toml\"\n[samples]\ncount = 3000\nseed = {}\n[[samples.param]]\nparam = \"x\"\nuniform = [{lo:e}, {hi:e}]\n[metrics]\nride = false\n",
                i + 1
            );
            let file = format!("s{i}-{precision}.toml");
            std::fs::write(dir.join(&file), sweep).unwrap();
            let out = dir.join(format!("o{i}-{precision}"));
            ok(&run_in(
                &dir,
                &[
                    "sweep",
                    &file,
                    "--out",
                    out.to_str().unwrap(),
                    "--backend",
                    "gpu",
                    "--precision",
                    precision,
                ],
            ));
            let mut worst = (0.0f64, 0.0f64);
            let rows = pairs(&out);
            assert_eq!(rows.len(), 3000);
            for (x, got) in rows {
                // f32 kernels see x rounded to f32.
                let x = if precision == "f32" {
                    x as f32 as f64
                } else {
                    x
                };
                let want = f(x);
                let err = (got - want).abs() / (want.abs().max(floor) * eps);
                if err.is_nan() || err > worst.0 {
                    worst = (err, x);
                }
            }
            assert!(
                worst.0 <= ulps,
                "{expr} ({precision}): {:.1} ulp at x = {} (tolerance {ulps})",
                worst.0,
                worst.1
            );
            eprintln!("{expr} ({precision}): worst {:.2} ulp", worst.0);
        }
    }
}

#[test]
fn the_quarter_car_over_speed_and_road_class_matches_python_control_and_the_cpu() {
    let reference: serde_json::Value = serde_json::from_slice(
        &std::fs::read(format!("{ROOT}/tests/data/model_reference.json")).unwrap(),
    )
    .unwrap();
    let case = reference["models"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["file"] == "sweeps/models/quarter-car.toml")
        .unwrap();
    let dir = scratch("speed");
    // The shipped sweep on a 5 × 3 grid whose centre is the nominal (V = 20
    // m/s, class B = 1).
    let text = common::shipped_model_sweep("quarter-car-speed-road")
        .replace(
            "value = [5.0, 40.0]\nsteps = 71",
            "value = [10.0, 30.0]\nsteps = 5",
        )
        .replace(
            "value = [0.0, 4.0]        # A (0) to E (4)\nsteps = 41",
            "value = [0.0, 2.0]\nsteps = 3",
        );
    std::fs::write(dir.join("grid.toml"), text).unwrap();
    let mut runs = vec![("cpu", vec!["--backend", "cpu"])];
    if common::context("model_programs").is_some() {
        for p in ["f64", "f32"] {
            runs.push((
                p,
                vec!["--backend", "gpu", "--precision", p, "--verify", "15"],
            ));
        }
    }
    for (name, args) in runs {
        let out = dir.join(name);
        let mut a = vec!["sweep", "grid.toml", "--out", out.to_str().unwrap()];
        a.extend(args);
        let o = ok(&run_in(&dir, &a)).stdout.clone();
        let text = std::fs::read_to_string(out.join("points.csv")).unwrap();
        let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
        let centre: Vec<f64> = text
            .lines()
            .nth(1 + 7)
            .unwrap()
            .split(',')
            .map(|x| x.parse().unwrap())
            .collect();
        assert_eq!((centre[0], centre[1]), (20.0, 1.0));
        let tol = if name == "f32" { 1e-3 } else { 1e-9 };
        for (out_name, want) in case["rms"].as_object().unwrap() {
            let col = header
                .iter()
                .position(|h| *h == format!("rms_{out_name}"))
                .unwrap();
            let want = want.as_f64().unwrap();
            assert!(
                ((centre[col] - want) / want).abs() < tol,
                "{name}: rms_{out_name} {} vs python-control {want}",
                centre[col]
            );
        }
        if name != "cpu" {
            let s = String::from_utf8_lossy(&o);
            assert!(s.contains("all within tolerance"), "{s}");
        }
    }
}
