//! `design robust` against a second implementation and at hard points: the
//! LMI design's optimum on the quarter car over a (ks, cs) box against an
//! independent cvxpy formulation (tests/data/design_robust/lmi_reference.py);
//! a box of one point, where the design is the LQR design and the certified
//! cost the Lyapunov cost; the certified intervals against the direct
//! Lyapunov cost at every corner; the refusals (an infeasible LMI, exit 3
//! with the largest feasible scale; a gain axis, a box without its nominal,
//! a non-multi-affine noise column, exit 2); and `--out`, whose model file
//! `analyze`, `sweep` and `certify` read.
use std::process::Command;

use serde_json::Value;

mod common;
use common::cli::{exits, ok, BIN};

fn path(rel: &str) -> String {
    format!(
        "{}/tests/data/design_robust/{rel}",
        env!("CARGO_MANIFEST_DIR")
    )
}

/// `design robust --sweep FILE --json [extra]`, exit 0, its JSON.
fn design_json(sweep: &str, extra: &[&str]) -> Value {
    let mut args = vec!["design", "robust", "--sweep", sweep, "--json"];
    args.extend_from_slice(extra);
    let o = Command::new(BIN).args(&args).output().unwrap();
    ok(&o);
    serde_json::from_slice(&o.stdout).expect("JSON on stdout")
}

fn reference() -> Value {
    let text = std::fs::read_to_string(path("lmi_reference.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn gains(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .flat_map(|r| r.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()))
        .collect()
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

#[test]
fn lmi_optimum_matches_cvxpy_on_the_quarter_car_box() {
    let r = reference();
    let d = design_json(&path("quarter-car-ks-cs.toml"), &[]);
    let ours = d["lmi_bound"].as_f64().unwrap();
    let theirs = r["lmi"]["lmi_bound"].as_f64().unwrap();
    assert!(
        rel(ours, theirs) <= 1e-4,
        "lmi_bound {ours} vs cvxpy {theirs}"
    );
    assert_eq!(d["method"], "lmi");
    assert_eq!(d["vertices"], 4);
    // The certified interval holds the direct cost at every corner, and the
    // LMI's guarantee is above the certified worst case (the LMI's Y is one
    // feasible P of the certificate's SDP on the whole box).
    let cost = &d["cost"];
    let (lower, upper) = (
        cost["lower"].as_f64().unwrap(),
        cost["upper"].as_f64().unwrap(),
    );
    let corner = d["check"]["max_corner_cost"].as_f64().unwrap();
    assert!(
        corner <= upper * (1.0 + 1e-9) && lower <= upper,
        "{cost} vs corner {corner}"
    );
    assert!(
        lower >= corner * (1.0 - 1e-12),
        "lower {lower} below a corner {corner}"
    );
    assert!(
        upper <= ours * (1.0 + 1e-6),
        "certified {upper} above the LMI bound {ours}"
    );
    assert!((upper - lower) / upper <= 1e-2 + 1e-12, "{cost}");
    // cvxpy's design, costed by scipy at the corners, has the same worst
    // corner cost as ours only if the designs agree: they need not (the
    // LMI's optimal K is not unique), but both are below both bounds.
    for c in r["lmi"]["corner_costs"].as_array().unwrap() {
        assert!(c.as_f64().unwrap() <= theirs);
    }
    assert_eq!(d["stable_for_all"], true);
    assert_eq!(d["baseline"]["stable_for_all"], true);
    for key in ["body_accel", "travel", "tyre_defl"] {
        let o = &d["rms"][key];
        assert!(
            o["lower"].as_f64().unwrap() <= o["upper"].as_f64().unwrap(),
            "{key}: {o}"
        );
    }
}

#[test]
fn a_box_of_one_point_gives_the_lqr_design_and_its_lyapunov_cost() {
    let r = reference();
    let d = design_json(&path("quarter-car-one-point.toml"), &[]);
    let k = gains(&d["gains"]);
    let lqr = gains(&d["baseline"]["gains"]);
    let scipy = gains(&r["one_point"]["lqr_gain"]);
    let kmax = lqr.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    for ((a, b), c) in k.iter().zip(&lqr).zip(&scipy) {
        // K = W Y⁻¹ is determined to about the square root of the SDP's
        // objective error (the cost is quadratic about its optimum): 1e-5
        // of max |K| at Clarabel's 1e-10 gap (measured 9e-6).
        assert!((a - b).abs() <= 1e-5 * kmax, "LMI {k:?} vs LQR {lqr:?}");
        assert!(
            (b - c).abs() <= 1e-8 * kmax,
            "LQR {lqr:?} vs scipy {scipy:?}"
        );
    }
    let lyapunov = r["one_point"]["lqr_cost"].as_f64().unwrap();
    let bound = d["lmi_bound"].as_f64().unwrap();
    assert!(
        rel(bound, lyapunov) <= 1e-8,
        "LMI bound {bound} vs {lyapunov}"
    );
    let base = &d["baseline"]["cost"];
    for key in ["nominal", "lower"] {
        assert!(
            rel(base[key].as_f64().unwrap(), lyapunov) <= 1e-10,
            "{base}"
        );
    }
    assert!(
        rel(base["upper"].as_f64().unwrap(), lyapunov) <= 1e-2,
        "{base}"
    );
    assert_eq!(d["stable_for_all"], true);
    assert_eq!(d["margin"]["lower"], Value::Null);
}

#[test]
fn an_infeasible_box_exits_3_with_the_largest_feasible_scale() {
    let o = Command::new(BIN)
        .args([
            "design",
            "robust",
            "--sweep",
            &path("scalar-input-sign-box.toml"),
        ])
        .output()
        .unwrap();
    let err = exits(&o, 3);
    let want =
        "no common quadratic Lyapunov function for this box; the largest scale found feasible is ";
    let at = err.find(want).unwrap_or_else(|| panic!("{err}")) + want.len();
    let scale: f64 = err[at..]
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap();
    // At scale s the box is kb in [1 - 2s, 1 + s/2]: from s = 0.5 on it holds
    // kb = 0, where x' = x + w is unstable under any feedback.
    assert!((0.45..0.5).contains(&scale), "{err}");
}

#[test]
fn refusals_exit_2_and_name_what_to_fix() {
    for (file, says) in [
        ("quarter-car-gain-axis.toml", "axis K[1,1] is a gain"),
        (
            "quarter-car-off-nominal.toml",
            "does not contain its nominal",
        ),
        (
            "quarter-car-speed.toml",
            "it takes `sqrt` of an expression of `V`",
        ),
    ] {
        let o = Command::new(BIN)
            .args(["design", "robust", "--sweep", &path(file)])
            .output()
            .unwrap();
        let err = exits(&o, 2);
        assert!(err.contains(says), "{file}: {err}");
    }
}

#[test]
fn the_written_design_is_read_by_analyze_sweep_and_certify() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("robust.toml");
    let out_s = out.to_str().unwrap();
    let d = design_json(&path("quarter-car-ks-cs.toml"), &["--out", out_s]);
    let o = Command::new(BIN)
        .args(["analyze", "--model", out_s, "--json"])
        .output()
        .unwrap();
    ok(&o);
    let a: Value = serde_json::from_slice(&o.stdout).unwrap();
    let text = a.to_string();
    assert!(text.contains("body_accel"), "{text}");
    // The file's gain is the design's.
    let k = gains(&d["gains"]);
    let model = std::fs::read_to_string(&out).unwrap();
    assert!(model.contains("[feedback]"), "{model}");
    for x in &k {
        assert!(model.contains(&format!("{x:?}")), "{x} not in {model}");
    }
    let sweep = dir.path().join("box.toml");
    std::fs::write(
        &sweep,
        format!(
            "title = \"written design\"\nmodel = {out_s:?}\n\n[[axis]]\nparam = \"ks\"\nscale = [0.7, 1.3]\nsteps = 3\n\n[[axis]]\nparam = \"cs\"\nscale = [0.7, 1.3]\nsteps = 3\n"
        ),
    )
    .unwrap();
    let sweep_s = sweep.to_str().unwrap();
    let o = Command::new(BIN)
        .args([
            "sweep",
            sweep_s,
            "--out",
            dir.path().join("run").to_str().unwrap(),
            "--backend",
            "cpu",
        ])
        .output()
        .unwrap();
    ok(&o);
    let o = Command::new(BIN)
        .args(["certify", "--sweep", sweep_s, "--backend", "cpu", "--json"])
        .output()
        .unwrap();
    ok(&o);
    let c: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(c["stable_for_all"], d["stable_for_all"], "{c}");
}

/// The design's cost rows weigh each perturbed plant's own accelerations:
/// at points off the nominal, the TRACV cost from the rows (closed-loop
/// family, Lyapunov by `RideProblem::reference_value`) equals the cost from
/// the perturbed vehicle's own M = [Mₓ Mᵤ] and Z (`reference_cost`), and the
/// open loop's A + BK equals the closed-loop family's state matrix.
#[test]
fn tracv_cost_rows_are_the_perturbed_vehicles_own() {
    use rand::{Rng, SeedableRng};
    use ridesweep::robust::design_plant::DesignPlant;
    use ridesweep::robust::ride_certify::{RideProblem, RideSystem};
    use ridesweep::sweep::plan::Plan;
    let sweep = format!(
        "{}/sweeps/certify-stability-derivatives.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let plan = Plan::from_file(std::path::Path::new(&sweep)).unwrap();
    let plant = DesignPlant::new(&plan.family, &plan.source).unwrap();
    let k = plant.baseline.clone();
    let family = plant.with_gain(&k).unwrap();
    let psys = family.exact_form(ridesweep::family::Scope::Whole).unwrap();
    let reference = |p: &[f64]| family.assemble(p);
    let problem = RideProblem {
        sys: RideSystem::new(&psys).unwrap(),
        nominal: family.nominal(),
        axes: Vec::new(),
        reference: &reference,
    };
    let target = plant.cost.target(&k);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(25);
    let mut checked = 0;
    for _ in 0..16 {
        // Within ±0.5 %: the baseline's certified margin is 0.09 of ±10 %.
        let p: Vec<f64> = family
            .nominal()
            .iter()
            .map(|x| x * (1.0 + rng.random_range(-0.005..0.005)))
            .collect();
        let pt = plant.at(&p);
        let acl = &pt.a + &pt.b * &k;
        let n = plant.n;
        let (s, _) = family.assemble(&p);
        for i in 0..n {
            for j in 0..n {
                let want = s[i * n + j];
                assert!((acl[(i, j)] - want).abs() <= 1e-12 * (1.0 + want.abs()));
            }
        }
        let (Some(rows), Some(direct)) = (
            problem.reference_value(&target, &p),
            plant.reference_cost(&k, &p),
        ) else {
            continue;
        };
        assert!(
            rel(rows, direct) <= 1e-9,
            "at {p:?}: rows {rows} vs direct {direct}"
        );
        checked += 1;
    }
    assert!(checked >= 12, "only {checked} stable points");
}
