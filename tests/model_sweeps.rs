//! Sweeps of model files (`model = "FILE"` in a sweep file), run as a user
//! runs them: the grid point at the nominal against python-control's rms and
//! eigenvalues (`tests/data/model_reference.json`) on every backend; the GPU
//! against the CPU over whole grids (`--verify`); margins and certify against
//! a closed-form boundary; and the refusals a user meets, each naming what to
//! fix. The per-backend tests run as `NAME::cpu`, `NAME::gpu_f32`,
//! `NAME::gpu_f64` (`common::backend_tests!`; the `--verify` ones, GPU against
//! CPU, on the GPU two only).
mod common;

use std::path::PathBuf;

use serde_json::Value;

use common::cli::{exits, ok, run_in};
use common::points_csv as rows;
use common::TestBackend;
use ridesweep::sweep::plan::Plan;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn reference() -> Value {
    let p = format!("{ROOT}/tests/data/model_reference.json");
    serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "ridesweep-model-sweeps-{}-{name}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A 3 × 3 grid of ±50 % over two parameters: point 4 is the nominal.
fn centred_grid(model: &str, a: &str, b: &str) -> String {
    format!(
        "model = {model:?}\n[[axis]]\nparam = {a:?}\nscale = [0.5, 1.5]\nsteps = 3\n[[axis]]\nparam = {b:?}\nscale = [0.5, 1.5]\nsteps = 3\n"
    )
}

fn the_nominal_grid_point_matches_python_control_on_every_backend(backend: TestBackend) {
    let b = backend.cli_args();
    for case in reference()["models"].as_array().unwrap() {
        let file = case["file"].as_str().unwrap();
        let dir = scratch(&format!("{}-{}", file.replace('/', "_"), backend.name()));
        let half = file.contains("half-car");
        // The 11-state half car's f32 kernels would add a minute of shader
        // compilation on lavapipe; f32 is checked on the quarter cars.
        if half && backend.is_f32() {
            continue;
        }
        let axes = if file.contains("lqr") {
            ("K[1,3]", "ms")
        } else if half {
            ("ksf", "V")
        } else {
            ("cs", "ms")
        };
        std::fs::write(
            dir.join("grid.toml"),
            centred_grid(&format!("{ROOT}/{file}"), axes.0, axes.1),
        )
        .unwrap();
        let eig_max = case["eigenvalues"]
            .as_array()
            .unwrap()
            .iter()
            .map(|z| z[0].as_f64().unwrap())
            .fold(f64::NEG_INFINITY, f64::max);
        let eig_scale = case["eigenvalues"]
            .as_array()
            .unwrap()
            .iter()
            .map(|z| z[0].as_f64().unwrap().hypot(z[1].as_f64().unwrap()))
            .fold(0.0, f64::max);
        let out = dir.join(backend.name());
        let mut args = vec!["sweep", "grid.toml", "--out", out.to_str().unwrap()];
        args.extend(b.iter().copied());
        ok(&run_in(&dir, &args));
        let r = &rows(&out)[4];
        let (rms_tol, eig_tol) = if backend.is_f32() {
            (1e-3, 1e-4)
        } else {
            (1e-9, 1e-10)
        };
        for (name, want) in case["rms"].as_object().unwrap() {
            let want = want.as_f64().unwrap();
            let got = r[&format!("rms_{name}")];
            assert!(
                ((got - want) / want).abs() < rms_tol,
                "{file} {b:?}: rms_{name} {got} vs python-control {want}"
            );
        }
        let got = r["spectral_abscissa"];
        assert!(
            (got - eig_max).abs() <= eig_tol * eig_scale,
            "{file} {b:?}: spectral abscissa {got} vs {eig_max}"
        );
        assert_eq!(r["stable"], 1.0);
        assert_eq!(r["converged"], 1.0);
        // The body acceleration (m/s²) is judged; the travels are not.
        assert!(r.contains_key("iso_margin_body_accel") && r.contains_key("wk_rms_ms2_body_accel"));
        assert!(!r.contains_key("iso_margin_travel") && !r.contains_key("iso_margin_pitch_accel"));
    }
}
common::backend_tests!(the_nominal_grid_point_matches_python_control_on_every_backend);

/// `sweep grid.toml` in `dir` on the GPU `backend` with `--verify N`
/// (which exits 3 on a disagreement beyond the documented tolerances), and
/// its summary.json.
fn verified_gpu_sweep(
    dir: &std::path::Path,
    out: &std::path::Path,
    backend: TestBackend,
    verify: &str,
    extra: &[&str],
) -> Value {
    assert!(backend != TestBackend::Cpu, "--verify checks a GPU sweep");
    let mut args = vec!["sweep", "grid.toml", "--out", out.to_str().unwrap()];
    args.extend(backend.cli_args());
    args.extend(["--verify", verify]);
    args.extend_from_slice(extra);
    ok(&run_in(dir, &args));
    serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap()
}

fn gpu_and_cpu_agree_over_the_shipped_model_sweep(backend: TestBackend) {
    let dir = scratch(&format!("verify-{}", backend.name()));
    let text = common::shipped_model_sweep("quarter-car-spring-damper")
        .replace("steps = 96", "steps = 24");
    std::fs::write(dir.join("grid.toml"), text).unwrap();
    let out = dir.join("out");
    // --verify recomputes that many points on the CPU and exits 3 on a
    // disagreement beyond the documented tolerances: all 576 here.
    let summary = verified_gpu_sweep(&dir, &out, backend, "576", &[]);
    assert_eq!(summary["model"], "quarter-car");
    assert_eq!(summary["unconverged"], 0);
    assert_eq!(summary["eigenvalue_unit"], "1/s");
}
common::gpu_tests!(gpu_and_cpu_agree_over_the_shipped_model_sweep);

/// The half car's Padé-delay and road-filter states make its Lyapunov
/// operator non-normal and its travel outputs cancel: the GPU, the CPU sweep
/// and the analysis path scatter by up to 4e-12 relative on `rms_travel_r`,
/// which the normal-matrix tolerance 30ε·max(1, ρ/|α|) (about 5e-13 there)
/// flagged on 11 of 63 points. The tolerance now also takes the condition
/// estimate from the reference's own Lyapunov solution
/// (`summary::response_conditions`): the shipped grid verifies, with its
/// worst rms column still within a few percent of its tolerance.
fn the_half_car_verifies_with_the_lyapunov_condition_estimate(backend: TestBackend) {
    let dir = scratch("half-car-verify");
    std::fs::write(
        dir.join("grid.toml"),
        common::shipped_model_sweep("half-car-springs"),
    )
    .unwrap();
    let out = dir.join("f64");
    let summary = verified_gpu_sweep(&dir, &out, backend, "300", &["--no-maps"]);
    let columns = summary["verify"]["columns"].as_array().unwrap();
    let worst = |name: &str| {
        columns
            .iter()
            .find(|c| c["column"] == name)
            .unwrap_or_else(|| panic!("{name} in {columns:?}"))["worst_ratio"]
            .as_f64()
            .unwrap()
    };
    // Passing, and not by a tolerance so loose that it could not fail: the
    // travel columns' worst points use a few percent of it.
    let travel = worst("rms_travel_f").max(worst("rms_travel_r"));
    assert!(travel < 1.0 && travel > 1e-4, "worst travel ratio {travel}");
}
// f64 only: the half car's f32 kernels would add a minute of compilation.
common::backend_tests!(on [gpu_f64]: the_half_car_verifies_with_the_lyapunov_condition_estimate);

/// x'' + (c − g) x' + k x = 0: unstable exactly when g > c.
const OSCILLATOR: &str = r#"
name = "oscillator"
[parameters]
k = 4.0
c = 0.5
g = 0.25
[system]
states = ["x", "v"]
noises = ["w"]
outputs = ["accel"]
A = [[0, 1], ["-k", "g - c"]]
E = [[0], [1]]
C = [["-k", "g - c"]]
[outputs.accel]
unit = "m/s^2"
"#;

#[test]
fn margins_and_certify_find_the_closed_form_boundary_of_a_model() {
    let dir = scratch("oscillator");
    std::fs::write(dir.join("osc.toml"), OSCILLATOR).unwrap();
    let o = ok(&run_in(&dir, &["margins", "--model", "osc.toml", "--json"]))
        .stdout
        .clone();
    let v: Value = serde_json::from_slice(&o).unwrap();
    assert_eq!(v["eigenvalue_unit"], "1/s");
    let margin = |p: &str, d: &str| {
        v["margins"]
            .as_array()
            .unwrap()
            .iter()
            .find(|m| m["param"] == p && m["direction"] == d)
            .unwrap_or_else(|| panic!("{p} {d}: {v}"))["boundary_scale"]
            .as_f64()
    };
    // g = 0.25 → 0.5 (scale 2), c = 0.5 → 0.25 (scale 0.5); k changes no sign.
    assert!((margin("g", "+").unwrap() - 2.0).abs() < 1e-5);
    assert!((margin("c", "-").unwrap() - 0.5).abs() < 1e-5);
    assert_eq!(margin("k", "+"), None);
    // The box g ∈ [0, 0.5], c ∈ [0.25, 0.75] about (0.25, 0.5), half-widths
    // 0.25: scaled by ν its corner g = 0.25 + 0.25ν, c = 0.5 − 0.25ν reaches
    // g = c at ν = 0.5, the exact margin.
    std::fs::write(
        dir.join("box.toml"),
        "model = \"osc.toml\"\n[[axis]]\nparam = \"g\"\nvalue = [0.0, 0.5]\nsteps = 2\n[[axis]]\nparam = \"c\"\nvalue = [0.25, 0.75]\nsteps = 2\n[metrics]\nride = false\n",
    )
    .unwrap();
    let o = ok(&run_in(
        &dir,
        &[
            "certify",
            "--sweep",
            "box.toml",
            "--backend",
            "cpu",
            "--json",
        ],
    ))
    .stdout
    .clone();
    let c: Value = serde_json::from_slice(&o).unwrap();
    assert_eq!(c["stable_for_all"], false);
    assert_eq!(c["model"], "oscillator");
    let (lo, hi) = (
        c["margin"]["lower"].as_f64().unwrap(),
        c["margin"]["upper"].as_f64().unwrap(),
    );
    assert!(
        lo <= 0.5 && hi >= 0.5 && hi - lo <= 1e-3 * hi * 1.0001,
        "[{lo}, {hi}]"
    );
}

#[test]
fn certify_refuses_a_box_whose_state_matrix_is_an_expression_program() {
    // A proof by the vertex test needs A multi-affine in the box's variables;
    // sqrt(k·c) is not, so certify must refuse rather than prove anything.
    let dir = scratch("certify-sqrt");
    let sqrt = OSCILLATOR.replace("\"-k\", \"g - c\"]]\nE", "\"-sqrt(k*c)\", \"g - c\"]]\nE");
    std::fs::write(dir.join("m.toml"), sqrt).unwrap();
    std::fs::write(
        dir.join("box.toml"),
        "model = \"m.toml\"\n[[axis]]\nparam = \"k\"\nvalue = [3.0, 5.0]\nsteps = 2\n[metrics]\nride = false\n",
    )
    .unwrap();
    let e = exits(
        &run_in(
            &dir,
            &["certify", "--sweep", "box.toml", "--backend", "cpu"],
        ),
        2,
    );
    assert!(
        e.contains("multi-affine") && e.contains("`sqrt`") && e.contains("`k`"),
        "{e}"
    );
}

fn refusal(model: &str, sweep: &str) -> String {
    let dir = scratch("refusal");
    std::fs::write(dir.join("m.toml"), model).unwrap();
    let text = format!("model = \"m.toml\"\n{sweep}");
    match Plan::from_toml(&text, "s.toml", Some(&dir)) {
        Ok(_) => panic!("accepted:\n{sweep}"),
        Err(e) => e.to_string(),
    }
}

fn axis(p: &str) -> String {
    format!("[[axis]]\nparam = {p:?}\nscale = [0.5, 1.5]\nsteps = 3\n")
}

/// The kernels' form of a sweep over `axes` of the model `model` (TOML text).
fn kernel_form(
    name: &str,
    model: &str,
    axes: &str,
) -> ridesweep::family::parametric::ParametricSystem {
    let dir = scratch(name);
    std::fs::write(dir.join("m.toml"), model).unwrap();
    let text = format!("model = \"m.toml\"\n{axes}");
    Plan::from_toml(&text, "s.toml", Some(&dir))
        .unwrap()
        .family
        .parametric()
        .unwrap()
}

#[test]
fn model_sweeps_refuse_what_the_kernels_cannot_do_and_say_what_to_write() {
    // A parameter under a square root is not multi-affine in p or 1/p: the
    // kernels get expression programs instead, chosen automatically.
    let sqrt = OSCILLATOR.replace("\"-k\", \"g - c\"]]\nE", "\"-sqrt(k*c)\", \"g - c\"]]\nE");
    let sys = kernel_form("sqrt", &sqrt, &axis("k"));
    assert!(sys.terms.is_empty() && !sys.programs.is_empty());
    // k/m is polynomial: m enters as 1/m (and k/m as the product k·(1/m)).
    let ratio = OSCILLATOR
        .replace("k = 4.0", "k = 4.0\nm = 2.0")
        .replace("[\"-k\", \"g - c\"]]\nE", "[\"-k/m\", \"g - c\"]]\nE");
    let sys = kernel_form("ratio", &ratio, &(axis("k") + &axis("m")));
    assert!(sys.programs.is_empty() && !sys.terms.is_empty());
    // A noise input that depends on a swept parameter is part of the
    // expansion (terms on the entries after S).
    let noisy = OSCILLATOR.replace("E = [[0], [1]]", "E = [[0], [\"k\"]]");
    let sys = kernel_form("noisy", &noisy, &axis("k"));
    assert!(sys
        .terms
        .iter()
        .any(|t| t.entry as usize >= sys.system_entries()));
    // An expression deeper than the kernels' program stack is refused, named.
    let deep = (0..20).fold("k".to_string(), |e, _| format!("sqrt(k)+({e})"));
    let e = refusal(
        &OSCILLATOR.replace(
            "\"-k\", \"g - c\"]]\nE",
            &format!("\"-({deep})\", \"g - c\"]]\nE"),
        ),
        &axis("k"),
    );
    assert!(e.contains("A[2,1]") && e.contains("stack"), "{e}");

    // TRACV keys beside a model.
    let e = refusal(
        OSCILLATOR,
        &format!("suspension = \"active\"\n{}", axis("k")),
    );
    assert!(e.contains("`suspension`") && e.contains("delete it"), "{e}");
    // A gain entry of a model without a law, and one out of range.
    let e = refusal(OSCILLATOR, &axis("K[1,1]"));
    assert!(e.contains("no [feedback] or [lqr] law"), "{e}");
    let dir = scratch("lqr");
    let lqr = format!("{ROOT}/sweeps/models/quarter-car-lqr.toml");
    let text = format!("model = {lqr:?}\n{}", axis("K[1,9]"));
    let e = Plan::from_toml(&text, "s.toml", Some(&dir))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("`9` is not a column (state) of K: write 1 to 5 or one of travel"),
        "{e}"
    );
    let text = format!("model = {lqr:?}\n{}", axis("K[u,vs]"));
    Plan::from_toml(&text, "s.toml", Some(&dir)).unwrap();
    // Unknown parameter.
    let e = refusal(OSCILLATOR, &axis("kk"));
    assert!(
        e.contains("unknown parameter `kk`") && e.contains("k, c, g"),
        "{e}"
    );
    // Too many states for the kernels (13 decoupled lags).
    let n = 13;
    let rows: Vec<String> = (0..n)
        .map(|i| {
            let row: Vec<&str> = (0..n)
                .map(|j| if i == j { "\"-k\"" } else { "0" })
                .collect();
            format!("[{}]", row.join(", "))
        })
        .collect();
    let states: Vec<String> = (0..n).map(|i| format!("\"x{i}\"")).collect();
    let big = format!(
        "[parameters]\nk = 1.0\n[system]\nstates = [{}]\noutputs = [\"y\"]\nA = [{}]\nC = [[{}]]\n",
        states.join(", "),
        rows.join(", "),
        vec!["1"; n].join(", ")
    );
    let e = refusal(&big, &format!("{}[metrics]\nride = false\n", axis("k")));
    assert!(
        e.contains("13 states") && e.contains("at most 12 states"),
        "{e}"
    );
    // Accelerations in two units cannot share one table of ISO limits.
    let two = OSCILLATOR
        .replace(
            "outputs = [\"accel\"]",
            "outputs = [\"accel\", \"accel_g\"]",
        )
        .replace(
            "C = [[\"-k\", \"g - c\"]]",
            "C = [[\"-k\", \"g - c\"], [\"-k/9.80665\", \"(g - c)/9.80665\"]]",
        )
        + "[outputs.accel_g]\nunit = \"g\"\n";
    let e = refusal(&two, &axis("k"));
    assert!(
        e.contains("`m/s^2` and `g`") && e.contains("one unit"),
        "{e}"
    );
}

#[test]
fn a_model_sweep_via_the_binary_refuses_with_exit_2() {
    let dir = scratch("exit2");
    std::fs::write(
        dir.join("s.toml"),
        format!("model = \"missing.toml\"\n{}", axis("k")),
    )
    .unwrap();
    let e = exits(
        &run_in(&dir, &["sweep", "s.toml", "--out", "o", "--backend", "cpu"]),
        2,
    );
    assert!(e.contains("missing.toml"), "{e}");
}

/// A Dryden vertical gust filter seen as an acceleration,
/// H(s) = σ √(L/(πV)) (1 + √3 T s)/(1 + T s)², T = L/V: a double real pole
/// and a flat PSD maximum at ω = 1/(√3 T) (issue 23 §5). v0.2's `--verify`
/// failed in f64 on `peak_freq_hz` (CPU and kernel, each within 1e-5 of its
/// golden-section bracket, took different refinements: 4.4e-6 apart) and on
/// `spectral_abscissa` (the double pole splits by √ε·ρ, beyond 300ε·ρ), and
/// in f32 on `min_damping` (ζ = 1 − 6e-8 against two reals). Now all 144
/// points verify in both precisions; the CPU's peak is within the golden
/// section's 1e-5 of the closed form (polishing it further, on the resolvent,
/// was tried and left out: the kernels share the golden section, and the
/// polished CPU then disagreed with them beyond the other tests' bounds).
const DRYDEN: &str = r#"
name = "dryden"
time_unit = "s"
[parameters]
L = 5.0
V = 50.0
sigma = 1.0
[system]
states = ["x1", "x2"]
noises = ["w"]
outputs = ["accel"]
A = [[0, 1], ["-(V/L)^2", "-2*V/L"]]
E = [[0], ["(V/L)^2"]]
C = [["sigma*sqrt(L/(pi*V))", "sigma*sqrt(L/(pi*V))*sqrt(3)*L/V"]]
[outputs.accel]
unit = "m/s^2"
"#;

/// A scratch directory with the Dryden model and a 12 × 12 grid over L × V.
fn dryden_grid(name: &str) -> PathBuf {
    let dir = scratch(name);
    std::fs::write(dir.join("dryden.toml"), DRYDEN).unwrap();
    std::fs::write(
        dir.join("grid.toml"),
        "model = \"dryden.toml\"\n[[axis]]\nparam = \"L\"\nscale = [0.5, 2.0]\nsteps = 12\n[[axis]]\nparam = \"V\"\nscale = [0.5, 2.0]\nsteps = 12\n[metrics]\nride = true\n",
    )
    .unwrap();
    dir
}

/// The peak frequency against the closed form.
fn a_dryden_gust_filter_peaks_at_the_closed_form(backend: TestBackend) {
    let dir = dryden_grid(&format!("dryden-{}", backend.name()));
    let out = dir.join("out");
    let mut args = vec!["sweep", "grid.toml", "--out", out.to_str().unwrap()];
    args.extend(backend.cli_args());
    args.push("--no-maps");
    ok(&run_in(&dir, &args));
    let csv = std::fs::read_to_string(out.join("points.csv")).unwrap();
    let mut lines = csv.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| head.iter().position(|h| *h == name).unwrap();
    let (l, v, f) = (col("L"), col("V"), col("peak_freq_hz_accel"));
    let mut worst = 0.0f64;
    for line in lines {
        let x: Vec<f64> = line
            .split(',')
            .map(|s| s.parse().unwrap_or(f64::NAN))
            .collect();
        let exact = x[v] / (x[l] * 3f64.sqrt() * 2.0 * std::f64::consts::PI);
        worst = worst.max((x[f] - exact).abs() / exact);
    }
    assert!(
        worst < 1e-5,
        "{} peak frequency off the closed form by {worst:e} relative",
        backend.name()
    );
    println!(
        "{} peak frequency within {worst:.1e} of the closed form",
        backend.name()
    );
}
// Not on f32: the f32 kernel places this flat maximum 9e-4 from the closed
// form (about √ε of f32, as the flat top allows), beyond the golden section's
// 1e-5; its sweep is held to the CPU's by `--verify` below instead.
common::backend_tests!(on [cpu, gpu_f64]: a_dryden_gust_filter_peaks_at_the_closed_form);

/// All 144 points verify against the CPU (`--verify`).
fn a_dryden_gust_filter_verifies_in_both_precisions(backend: TestBackend) {
    let dir = dryden_grid(&format!("dryden-verify-{}", backend.name()));
    let summary = verified_gpu_sweep(&dir, &dir.join("out"), backend, "144", &["--no-maps"]);
    assert_eq!(summary["verify"]["points"], 144);
    assert_eq!(summary["verify"]["passed"], true);
}
common::gpu_tests!(a_dryden_gust_filter_verifies_in_both_precisions);
