//! No option is silently ignored (issue 26): every option given where it has
//! no effect exits 2 naming it, and `analyze --model` takes `--set`,
//! `--spectrum`, `--bands` and `--history`, checked against the library's
//! model analysis (the PSD integrates to the Lyapunov variance, the bands
//! add up to at most the total, `--set` is the analysis of an edited file).
use std::process::{Command, Output};

use ridesweep::analysis::iso2631::{Boundary1978, Exposure};
use ridesweep::lti::analysis::{analyze, psd, HISTORY_STEPS};
use ridesweep::lti::model::Model;
use ridesweep::numeric::quadrature::{integrate_log, integrate_to_infinity};
use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_ridesweep");
const QUARTER_CAR: &str = "sweeps/models/quarter-car.toml";

fn run(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("the binary runs")
}

fn json_of(args: &[&str]) -> Value {
    let o = run(args);
    assert!(
        o.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("--json prints one JSON object")
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("an array")
        .iter()
        .map(|x| x.as_f64().expect("a number"))
        .collect()
}

#[test]
fn options_that_do_not_apply_exit_2_naming_the_option() {
    let q = QUARTER_CAR;
    let lqr = "sweeps/models/quarter-car-lqr.toml";
    let sweep = "sweeps/quarter-car-spring-damper.toml";
    let gains = "1,2,3,4,5,6,7,8,9,10,11,12";
    let cases: &[(&[&str], &str)] = &[
        (&["analyze", "--model", q, "--k1", "5"], "--k1"),
        (&["analyze", "--model", q, "--b2", "5"], "--b2"),
        (&["analyze", "--model", q, "--gains", gains], "--gains"),
        (&["analyze", "-s", "active", "--k2", "5"], "--k2"),
        (&["analyze", "-s", "rigid", "--b1", "5"], "--b1"),
        (&["analyze", "-s", "passive", "--gains", gains], "--gains"),
        (&["analyze", "-s", "rigid", "--gains", gains], "--gains"),
        (&["analyze", "-s", "passive", "--set", "ks=1"], "--set"),
        (&["analyze", "-s", "active", "--bands", "--json"], "--bands"),
        (&["analyze", "--model", q, "--bands", "--json"], "--bands"),
        (&["margins", "--model", q, "-s", "passive"], "--suspension"),
        (
            &["sensitivity", "--model", q, "-s", "active"],
            "--suspension",
        ),
        (&["design", "lqr", "--max-iters", "5"], "--max-iters"),
        (&["design", "lqr", "--box-factor", "3"], "--box-factor"),
        (
            &["design", "lqr", "--model", lqr, "--max-time-constant", "3"],
            "--max-time-constant",
        ),
        (&["report", "--no-figures", "--out", "x"], "--out"),
        (&["bench", "--cpu-only", "--gpu-only"], "--gpu-only"),
        (&["bench", "--cpu-only", "--adapter", "0"], "--adapter"),
        (&["bench", "--certify", "--points", "5"], "--points"),
        (
            &["certify", "--sweep", sweep, "-s", "passive"],
            "--suspension",
        ),
        (
            &["certify", "--sweep", sweep, "--vehicle", "x.toml"],
            "--vehicle",
        ),
        (&["bench", "--certify", "--adapter", "0"], "--adapter"),
        (
            &["sweep", sweep, "--backend", "cpu", "--precision", "f32"],
            "--precision",
        ),
        (
            &["sweep", sweep, "--backend", "cpu", "--adapter", "0"],
            "--adapter",
        ),
        (
            &["sweep", sweep, "--no-maps", "--figures", "x"],
            "--figures",
        ),
        (
            &[
                "merge",
                "a",
                "b",
                "--out",
                "c",
                "--no-maps",
                "--figures",
                "x",
            ],
            "--figures",
        ),
        (
            &[
                "worst-case",
                "--sweep",
                "sweeps/active-critical-gains.toml",
                "--backend",
                "cpu",
                "--precision",
                "f32",
            ],
            "--precision",
        ),
    ];
    for (args, option) in cases {
        let o = run(args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(option), "{args:?} must name {option}: {err}");
        assert!(o.stdout.is_empty(), "{args:?} printed before refusing");
    }
}

#[test]
fn model_options_needing_noises_or_accelerations_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("quiet.toml");
    std::fs::write(
        &path,
        "[parameters]\na = 2.0\n[system]\nstates = [\"x\"]\noutputs = [\"x\"]\nA = [[\"-a\"]]\nC = [[1]]\n",
    )
    .unwrap();
    let p = path.to_str().unwrap();
    for (extra, option) in [
        (&["--spectrum"][..], "--spectrum"),
        (&["--history"][..], "--history"),
        (&["--bands"][..], "--bands"),
        (&["--boundary", "fdp"][..], "--boundary"),
    ] {
        let mut args = vec!["analyze", "--model", p];
        args.extend_from_slice(extra);
        let o = run(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(option), "{args:?}: {err}");
    }
    assert!(run(&["analyze", "--model", p]).status.success());
}

#[test]
fn bad_set_values_exit_2_and_an_unknown_name_lists_the_parameters() {
    let o = run(&["analyze", "--model", QUARTER_CAR, "--set", "kz=1"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    for name in ["kz", "ms", "mu", "ks", "cs", "kt", "road_class"] {
        assert!(err.contains(name), "{name} missing: {err}");
    }
    for bad in ["ks=abc", "ks", "=3", "ks=inf", "ks=NaN"] {
        let o = run(&["analyze", "--model", QUARTER_CAR, "--set", bad]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{bad}: {err}");
        assert!(err.contains("--set"), "{bad}: {err}");
    }
}

#[test]
fn set_is_the_analysis_of_the_model_file_with_that_value() {
    let text = std::fs::read_to_string(QUARTER_CAR).unwrap();
    let edited = text.replace("ks = 16000.0 ", "ks = 20000.0 ");
    assert_ne!(edited, text, "the quarter car's ks line moved");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("stiffer.toml");
    std::fs::write(&path, edited).unwrap();
    let strip = |mut v: Value| {
        let o = v.as_object_mut().unwrap();
        o.remove("model_file");
        o.remove("set");
        v
    };
    let set = json_of(&[
        "analyze",
        "--model",
        QUARTER_CAR,
        "--set",
        "ks=20000",
        "--json",
    ]);
    assert_eq!(set["set"]["ks"], 20000.0);
    let file = json_of(&["analyze", "--model", path.to_str().unwrap(), "--json"]);
    let nominal = json_of(&["analyze", "--model", QUARTER_CAR, "--json"]);
    assert_eq!(strip(set.clone()), strip(file));
    assert_ne!(
        strip(set)["rms"],
        strip(nominal)["rms"],
        "--set changed nothing"
    );
}

#[test]
fn spectrum_bands_and_history_of_the_quarter_car() {
    let args = [
        "analyze",
        "--model",
        QUARTER_CAR,
        "--spectrum",
        "--history",
        "--json",
    ];
    let out = json_of(&args);
    let model = Model::load(std::path::Path::new(
        &[env!("CARGO_MANIFEST_DIR"), QUARTER_CAR].join("/"),
    ))
    .unwrap();
    let r = analyze(
        &model,
        &model.nominal,
        Boundary1978::ReducedComfort,
        Exposure::H1,
    )
    .unwrap();
    let rms = r.rms.as_ref().unwrap();
    let spu = model.seconds_per_unit;
    // The printed PSD is the library's, and the library's integrates to rms².
    let f_hz = numbers(&out["spectrum"]["f_hz"]);
    assert_eq!(f_hz.len(), 61);
    for (i, name) in model.outputs.iter().enumerate() {
        let printed = numbers(&out["spectrum"][format!("psd_per_hz_{name}")]);
        for (f, g) in f_hz.iter().zip(&printed) {
            let want = psd(&r.closed, spu, *f)[i];
            assert!(
                (g - want).abs() <= 1e-12 * want,
                "{name} at {f} Hz: {g} vs {want}"
            );
        }
        let g = |f: f64| psd(&r.closed, spu, f)[i];
        let total = integrate_log(g, 1e-12, 1.0, 1e-10).unwrap()
            + integrate_to_infinity(g, 1.0, 1e-10).unwrap();
        let var = rms[i] * rms[i];
        assert!(
            (total / var - 1.0).abs() < 1e-6,
            "{name}: ∫G = {total}, rms² = {var}"
        );
    }
    // The bands of the acceleration output add up to at most its mean square.
    let bands = out["iso2631"]["body_accel"]["bands"].as_array().unwrap();
    assert_eq!(bands.len(), 20);
    let sum: f64 = bands
        .iter()
        .map(|b| b["rms_ms2"].as_f64().unwrap().powi(2))
        .sum();
    assert!(
        sum > 0.0 && sum <= rms[0] * rms[0],
        "bands {sum} vs total {}",
        rms[0] * rms[0]
    );
    // The history: 201 finite samples, starting at y(0) = C E.
    let h = &out["history"];
    let t = numbers(&h["t_s"]);
    assert_eq!(t.len(), HISTORY_STEPS + 1);
    assert_eq!(t[0], 0.0);
    assert!(t.windows(2).all(|w| w[1] > w[0]));
    let y0 = &r.closed.c * r.closed.e.column(0);
    for (i, name) in model.outputs.iter().enumerate() {
        let y = numbers(&h["impulse"]["w"][name]);
        assert_eq!(y.len(), t.len(), "{name}");
        assert!(y.iter().all(|v| v.is_finite()), "{name}");
        assert!(
            (y[0] - y0[i]).abs() <= 1e-12 * y0[i].abs().max(1e-300),
            "{name}: {} vs {}",
            y[0],
            y0[i]
        );
    }
    // The printed report carries the same three sections.
    let o = run(&[
        "analyze",
        "--model",
        QUARTER_CAR,
        "--spectrum",
        "--bands",
        "--history",
    ]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success());
    for heading in [
        "one-third-octave bands of body_accel",
        "one-sided PSD of each output",
        "impulse response to noise w",
    ] {
        assert!(text.contains(heading), "{heading} missing:\n{text}");
    }
}
