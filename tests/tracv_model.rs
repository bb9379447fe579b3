//! The built-in TRACV as model files (`sweeps/models/tracv-*.toml`): the
//! same equations written in the model-file language must give the built-in
//! assembly's matrices for every suspension (to 1e-14), the same LQR design
//! (to the Riccati solver's accuracy), and the same answers from `analyze`
//! and from a sweep, column for column. This is the check that the
//! model-file path is a general engine and not a second, drifting copy.
mod common;

use nalgebra::DMatrix;
use serde_json::Value;

use common::cli::{ok, run_in};
use common::points_csv;
use ridesweep::design::lqr::vehicle_gains;
use ridesweep::lti::model::Model;
use ridesweep::vehicle::file::Vehicle;
use ridesweep::vehicle::statespace::{self, Gains, Suspension, System};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn model(s: Suspension) -> Model {
    Model::load(&std::path::PathBuf::from(format!(
        "{ROOT}/sweeps/models/tracv-{s}.toml"
    )))
    .unwrap()
}

/// max |a − b| / max |b|: a whole-matrix relative difference.
fn rel(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    assert_eq!(a.shape(), b.shape());
    (a - b).amax() / b.amax()
}

fn built_in(v: &Vehicle, s: Suspension, g: &Gains) -> System {
    match s {
        Suspension::Rigid => statespace::rigid(v),
        Suspension::Passive => statespace::passive(v, &statespace::Springs::of(v)),
        Suspension::Active => statespace::active(v, g),
        Suspension::Blind => statespace::blind(v, g),
    }
}

/// The built-in output rows, scaled to their units, as a matrix (outputs × states).
fn built_in_outputs(v: &Vehicle, sys: &System) -> (Vec<String>, DMatrix<f64>) {
    let outs = statespace::outputs(v, sys, &v.stations);
    let c = DMatrix::from_fn(outs.len(), sys.n(), |i, j| outs[i].row[j] * outs[i].scale);
    (outs.iter().map(|o| o.name.clone()).collect(), c)
}

#[test]
fn every_suspension_assembles_to_the_built_in_matrices() {
    let v = Vehicle::tracv_1977();
    let g = vehicle_gains(&v).unwrap();
    let g_dyn = DMatrix::from_fn(2, 6, |r, c| g[(r, c)]);
    for s in Suspension::ALL {
        let m = model(s);
        let sys = built_in(&v, s, &g);
        let (names, c_builtin) = built_in_outputs(&v, &sys);
        assert_eq!(m.outputs, names, "{s}: outputs");
        assert_eq!(m.states, sys.state_names, "{s}: states");
        assert_eq!(m.seconds_per_unit, v.flight.tau_dynamic_s, "{s}: time unit");
        let p = &m.nominal;
        // The closed loop under the built-in's own gain: the assembly alone,
        // with the LQR design compared separately below.
        let (a, c) = match s {
            Suspension::Active | Suspension::Blind => {
                let k = if s == Suspension::Blind {
                    let b = statespace::blind_gains(&g);
                    DMatrix::from_fn(2, 6, |r, c| b[(r, c)])
                } else {
                    g_dyn.clone()
                };
                (
                    m.a.eval(p) + m.b.eval(p) * &k,
                    m.c.eval(p) + m.d.eval(p) * &k,
                )
            }
            _ => (m.a.eval(p), m.c.eval(p)),
        };
        let e = m.e.eval(p);
        let d_builtin = DMatrix::from_column_slice(sys.n(), 1, sys.d.as_slice());
        for (what, got, want) in [
            ("A", &a, &sys.a),
            ("E", &e, &d_builtin),
            ("C", &c, &c_builtin),
        ] {
            let r = rel(got, want);
            eprintln!("{s}: {what} relative difference {r:e}");
            assert!(r <= 1e-14, "{s}: {what} differs by {r:e} (relative)");
        }
        if matches!(s, Suspension::Active | Suspension::Blind) {
            // The plant itself, and the model file's own LQR design.
            let plant = statespace::plant(&v);
            assert!(rel(&m.a.eval(p), &plant.a) <= 1e-14, "{s}: plant A");
            assert!(rel(&m.b.eval(p), &plant.b) <= 1e-14, "{s}: plant B");
            let k = m.closed_loop(p).unwrap().gain.unwrap();
            let want = DMatrix::from_fn(2, 6, |r, c| sys.gains.unwrap()[(r, c)]);
            let want = if s == Suspension::Blind {
                let b = statespace::blind_gains(&sys.gains.unwrap());
                DMatrix::from_fn(2, 6, |r, c| b[(r, c)])
            } else {
                want
            };
            // The Riccati solve is not an assembly: its cost is written on this
            // file's outputs (C'QyC), the built-in's on the cost outputs
            // (M'ZM), so the two gains agree to the solve's accuracy.
            let r = rel(&k, &want);
            eprintln!("{s}: LQR gain relative difference {r:e}");
            assert!(r <= 1e-12, "{s}: LQR gain differs by {r:e} (relative)");
        }
    }
}

fn json(args: &[&str]) -> Value {
    let dir = std::env::temp_dir();
    serde_json::from_slice(&ok(&run_in(&dir, args)).stdout).unwrap()
}

#[test]
fn analyze_of_the_model_files_prints_the_built_in_numbers() {
    for s in Suspension::ALL {
        let file = format!("{ROOT}/sweeps/models/tracv-{s}.toml");
        let mine = json(&["analyze", "--model", &file, "--json"]);
        let theirs = json(&["analyze", "--suspension", s.name(), "--json"]);
        // rms: `{"accel_g": {"cg": ..}}` built in, `{"accel_g_cg": ..}` here.
        let mut n = 0;
        for (group, per) in theirs["rms"].as_object().unwrap() {
            for (name, want) in per.as_object().unwrap() {
                let want = want.as_f64().unwrap();
                let got = mine["rms"][format!("{group}_{name}")].as_f64().unwrap();
                assert!(
                    ((got - want) / want).abs() < 1e-11,
                    "{s}: rms {group}_{name} {got} vs built-in {want}"
                );
                n += 1;
            }
        }
        assert_eq!(n, mine["rms"].as_object().unwrap().len(), "{s}");
        let ev = |v: &Value| {
            let mut z: Vec<(f64, f64)> = v["eigenvalues"]
                .as_array()
                .unwrap()
                .iter()
                .map(|e| (e["re"].as_f64().unwrap(), e["im"].as_f64().unwrap()))
                .collect();
            z.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
            z
        };
        let (a, b) = (ev(&mine), ev(&theirs));
        assert_eq!(a.len(), b.len(), "{s}");
        let scale = b.iter().map(|z| z.0.hypot(z.1)).fold(0.0, f64::max);
        for (x, y) in a.iter().zip(&b) {
            assert!(
                (x.0 - y.0).hypot(x.1 - y.1) < 1e-10 * scale,
                "{s}: eigenvalue {x:?} vs built-in {y:?} (1/tau_D)"
            );
        }
        assert_eq!(mine["eigenvalue_unit"], "1/tau_D");
        assert_eq!(theirs["eigenvalue_unit"], "1/tau_D");
        same_damp_modes(s, &mine, &theirs);
    }
}

/// The modes in `damp`'s columns: the model file's (`lti::analysis::modes`,
/// checked against python-control's `damp` in python/tests) and the built-in
/// vehicle's (`analysis::modes` with its heave/pitch ratio) hold the same
/// modes, matched by natural frequency.
fn same_damp_modes(s: Suspension, mine: &Value, theirs: &Value) {
    let keys = [
        "natural_frequency_rad_s",
        "natural_frequency_hz",
        "damped_frequency_hz",
        "damping_ratio",
    ];
    let rows = |v: &Value| {
        let mut r: Vec<Vec<f64>> = v["modes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| keys.iter().map(|k| m[*k].as_f64().unwrap()).collect())
            .collect();
        r.sort_by(|a, b| a[0].total_cmp(&b[0]));
        r
    };
    let (a, b) = (rows(mine), rows(theirs));
    assert_eq!(a.len(), b.len(), "{s}: modes");
    for (x, y) in a.iter().zip(&b) {
        for (k, (p, q)) in keys.iter().zip(x.iter().zip(y)) {
            assert!(
                (p - q).abs() <= 1e-10 * q.abs().max(1e-3),
                "{s}: {k} {p} vs built-in {q}"
            );
        }
    }
}

/// A passive spring × damper grid swept once on the built-in vehicle and once
/// on its model file: every column the two `points.csv` share by meaning is
/// the same number.
#[test]
fn a_sweep_of_the_model_file_is_the_built_in_sweep() {
    let dir = std::env::temp_dir().join(format!("ridesweep-tracv-model-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let axes = |k: &str, b: &str| {
        format!("[[axis]]\nparam = \"{k}\"\nscale = [0.2, 5.0]\nsteps = 5\nspacing = \"log\"\n[[axis]]\nparam = \"{b}\"\nscale = [0.2, 5.0]\nsteps = 4\nspacing = \"log\"\n[metrics]\nride = true\n")
    };
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("built-in.toml"),
        format!(
            "suspension = \"passive\"\n{}stations = [\"front\", \"cg\", \"rear\"]\n",
            axes("passive.K1_ftlb_per_rad", "passive.B1_ftlbs_per_rad")
        ),
    )
    .unwrap();
    std::fs::write(
        dir.join("model.toml"),
        format!(
            "model = \"{ROOT}/sweeps/models/tracv-passive.toml\"\n{}",
            axes("K1", "B1")
        ),
    )
    .unwrap();
    for f in ["built-in", "model"] {
        ok(&run_in(
            &dir,
            &[
                "sweep",
                &format!("{f}.toml"),
                "--out",
                f,
                "--backend",
                "cpu",
            ],
        ));
    }
    let theirs = points_csv(&dir.join("built-in"));
    let mine = points_csv(&dir.join("model"));
    assert_eq!(mine.len(), 20);
    assert_eq!(theirs.len(), 20);
    let pairs = [
        ("passive.K1_ftlb_per_rad", "K1"),
        ("passive.B1_ftlbs_per_rad", "B1"),
        ("spectral_abscissa", "spectral_abscissa"),
        ("min_damping", "min_damping"),
        ("stable", "stable"),
        ("converged", "converged"),
        ("rms_accel_g_front", "rms_accel_g_front"),
        ("rms_accel_g_cg", "rms_accel_g_cg"),
        ("rms_accel_g_rear", "rms_accel_g_rear"),
        ("rms_gap_in_le", "rms_gap_in_le"),
        ("rms_gap_in_te", "rms_gap_in_te"),
        ("iso_margin_cg", "iso_margin_accel_g_cg"),
        ("wk_rms_ms2_cg", "wk_rms_ms2_accel_g_cg"),
    ];
    for (t, m) in theirs.iter().zip(&mine) {
        for (tk, mk) in pairs {
            let (want, got) = (
                t.get(tk)
                    .unwrap_or_else(|| panic!("built-in column {tk}; have {:?}", t.keys())),
                m.get(mk)
                    .unwrap_or_else(|| panic!("model column {mk}; have {:?}", m.keys())),
            );
            let tol = 1e-10 * want.abs().max(1e-300);
            assert!(
                (got - want).abs() <= tol,
                "{tk}: model {got} vs built-in {want}"
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn design_lqr_of_the_blind_file_says_which_columns_it_kept() {
    let file = format!("{ROOT}/sweeps/models/tracv-blind.toml");
    let v = json(&["design", "lqr", "--model", &file, "--json"]);
    assert_eq!(v["feedback_states"], serde_json::json!(["h_r", "th_r"]));
    for row in v["gains"].as_array().unwrap() {
        let row: Vec<f64> = serde_json::from_value(row.clone()).unwrap();
        for (j, g) in row.iter().enumerate() {
            assert_eq!(*g != 0.0, j == 2 || j == 3, "column {j}: {g}");
        }
    }
    // The closed loop of the kept columns is the built-in blind suspension's.
    let poles = v["closed_loop_eigenvalues"].as_array().unwrap();
    let max_re = poles
        .iter()
        .map(|z| z["re"].as_f64().unwrap())
        .fold(f64::NEG_INFINITY, f64::max);
    let theirs = json(&["analyze", "--suspension", "blind", "--json"]);
    let want = theirs["eigenvalues"]
        .as_array()
        .unwrap()
        .iter()
        .map(|z| z["re"].as_f64().unwrap())
        .fold(f64::NEG_INFINITY, f64::max);
    assert!((max_re - want).abs() < 1e-10, "{max_re} vs {want}");
}

/// μ enters the active file through `sqrt(2*mu)` and `(2*mu)^0.75`, so a
/// sweep over it runs as expression programs: A's with the native `sqrt`
/// only (the eigen kernel is compiled without the software exp/ln), the
/// noise column's with a power (the ride kernel has them). Both kernels, in
/// f64 and f32, agree with the CPU reference within `--verify`'s tolerances.
#[test]
fn a_sweep_over_mu_runs_as_programs_on_the_gpu_and_agrees_with_the_cpu() {
    let dir = std::env::temp_dir().join(format!("ridesweep-tracv-mu-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let text = format!(
        "model = \"{ROOT}/sweeps/models/tracv-active.toml\"\n[[axis]]\nparam = \"mu\"\nscale = [0.998, 1.002]\nsteps = 4\n[[axis]]\nparam = \"CL_h\"\nscale = [0.998, 1.002]\nsteps = 3\n[metrics]\nride = true\n"
    );
    std::fs::write(dir.join("mu.toml"), &text).unwrap();
    let plan = ridesweep::sweep::plan::Plan::from_toml(&text, "mu.toml", Some(&dir)).unwrap();
    let sys = plan.family.parametric().unwrap();
    assert!(!sys.programs.is_empty(), "μ needs programs");
    assert!(sys.programs.uses_math(), "(2 mu)^0.75 in E");
    assert!(
        !sys.programs.uses_math_below(sys.n_states * sys.n_states),
        "A needs only sqrt"
    );
    if common::context("tracv_model").is_none() {
        return;
    }
    for p in ["f64", "f32"] {
        let o = ok(&run_in(
            &dir,
            &[
                "sweep",
                "mu.toml",
                "--out",
                p,
                "--backend",
                "gpu",
                "--precision",
                p,
                "--verify",
                "12",
            ],
        ))
        .stdout
        .clone();
        let s = String::from_utf8_lossy(&o);
        assert!(s.contains("all within tolerance"), "{p}: {s}");
        let rows = points_csv(&dir.join(p));
        assert_eq!(rows.len(), 12);
        assert!(rows
            .iter()
            .all(|r| r["converged"] == 1.0 && r["stable"] == 1.0));
    }
    let _ = std::fs::remove_dir_all(&dir);
}
