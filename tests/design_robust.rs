//! `design robust` against a second implementation and at hard points: the
//! LMI design's optimum on the quarter car over a (ks, cs) box against an
//! independent cvxpy formulation (tests/data/design_robust/lmi_reference.py);
//! a box of one point, where the design is the LQR design and the certified
//! cost the Lyapunov cost; the certified intervals against the direct
//! Lyapunov cost at every corner; the refusals (an infeasible LMI, exit 3
//! with the largest feasible scale; a gain axis, a box without its nominal,
//! a non-multi-affine noise column, exit 2); and `--out`, whose model file
//! `analyze`, `sweep` and `certify` read. `--method tuned`: its certified
//! worst case against the LMI design's and the baseline's, the LQR gain on a
//! box of one point from starts away from it, a structured gain's zeros, the
//! certified interval against the cost from scratch at random points, the
//! cost's analytic gradient against finite differences, and the nonsmooth
//! BFGS (`numeric::bfgs`) on a quadratic, a max and a region where f = +∞.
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
    let d = design_json(&path("quarter-car-ks-cs.toml"), &["--method", "lmi"]);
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
    let d = design_json(&path("quarter-car-one-point.toml"), &["--method", "lmi"]);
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
            "--method",
            "lmi",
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
    let d = design_json(
        &path("quarter-car-ks-cs.toml"),
        &["--method", "lmi", "--out", out_s],
    );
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

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

fn quarter_car_plant(
    file: &str,
) -> (
    ridesweep::sweep::plan::Plan,
    ridesweep::robust::design_plant::DesignPlant,
) {
    let plan = ridesweep::sweep::plan::Plan::from_file(std::path::Path::new(&path(file))).unwrap();
    let plant =
        ridesweep::robust::design_plant::DesignPlant::new(&plan.family, &plan.source).unwrap();
    (plan, plant)
}

/// A real property that can fail: the tuned design's certified worst-case
/// cost is no worse than the LMI design's and the baseline's certified
/// worst case (each interval to 0.1 %).
#[test]
fn tuned_is_no_worse_than_lmi_and_the_baseline_on_the_quarter_car_box() {
    let gap = ["--gap", "1e-3"];
    let t = design_json(&path("quarter-car-ks-cs.toml"), &gap);
    let l = design_json(
        &path("quarter-car-ks-cs.toml"),
        &["--method", "lmi", "--gap", "1e-3"],
    );
    assert_eq!(t["method"], "tuned");
    assert_eq!(t["stable_for_all"], true);
    let tuned = f(&t["cost"]["upper"]);
    let lmi = f(&l["cost"]["upper"]);
    let base = f(&t["baseline"]["cost"]["upper"]);
    assert!(tuned <= lmi, "tuned {tuned} above the LMI design's {lmi}");
    assert!(tuned <= base, "tuned {tuned} above the baseline's {base}");
    // The sampled worst case is a real point's cost: below the proof.
    let sampled = f(&t["tuning"]["worst_case_sampled"]);
    assert!(sampled <= tuned * (1.0 + 1e-9), "{sampled} vs {tuned}");
    assert!(f(&t["cost"]["lower"]) <= tuned);
    for key in ["starts", "iterations", "evaluations", "worst_case_sampled"] {
        assert!(!t["tuning"][key].is_null(), "tuning.{key}: {}", t["tuning"]);
    }
    assert_eq!(t["tuning"]["starts"][0]["name"], "lmi");
    assert!(t["elapsed_s"].as_f64().unwrap() > 0.0);
}

/// On a box of one point the worst case is the nominal cost, whose minimum
/// is the LQR gain: tuning from starts away from it (the LQR gain × 0.6 and
/// × 1.5) reaches it to 1e-4 of max |K|, and the command's design is it too.
#[test]
fn tuned_on_a_box_of_one_point_reaches_the_lqr_gain() {
    use ridesweep::robust::design_tuned::{tune, TuneOptions, TuneStart};
    use ridesweep::robust::robust_design::design_box;
    let (plan, plant) = quarter_car_plant("quarter-car-one-point.toml");
    let (nominal, axes) = design_box(&plan).unwrap();
    let lqr = plant.baseline.clone();
    let kmax = lqr.amax();
    for factor in [0.6, 1.5] {
        let starts = [TuneStart {
            name: format!("lqr x {factor}"),
            gain: &lqr * factor,
        }];
        let r = tune(
            &plant,
            &nominal,
            &axes,
            &starts,
            &TuneOptions::default(),
            &mut |_| Vec::new(),
            &mut |_| {},
        )
        .unwrap();
        let err = (&r.gain - &lqr).amax();
        assert!(
            err <= 1e-4 * kmax,
            "from x {factor}: tuned {} vs LQR {lqr} ({:?})",
            r.gain,
            r.starts
        );
        let j = plant.reference_cost(&lqr, &nominal).unwrap();
        assert!(
            r.worst_case_sampled >= j * (1.0 - 1e-12),
            "below the LQR cost"
        );
    }
    let d = design_json(&path("quarter-car-one-point.toml"), &[]);
    let k = gains(&d["gains"]);
    for (a, b) in k.iter().zip(lqr.transpose().iter()) {
        assert!((a - b).abs() <= 1e-4 * kmax, "{k:?} vs {lqr}");
    }
}

/// `lqr.feedback_states = ["vs", "vu"]`: the tuned gain is 0 on the other
/// states, certified, and no worse than the structured baseline.
#[test]
fn a_structured_gain_keeps_its_zeros() {
    let d = design_json(&path("quarter-car-velocities-ks-cs.toml"), &[]);
    let k = gains(&d["gains"]);
    let states: Vec<&str> = d["states"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap())
        .collect();
    assert_eq!(k.len(), states.len());
    for (x, s) in k.iter().zip(&states) {
        if ["vs", "vu"].contains(s) {
            assert!(*x != 0.0, "{s}: {k:?}");
        } else {
            assert_eq!(*x, 0.0, "{s}: {k:?}");
        }
    }
    assert_eq!(d["stable_for_all"], true);
    let tuned = f(&d["cost"]["upper"]);
    let base = f(&d["baseline"]["cost"]["upper"]);
    assert!(tuned <= base, "tuned {tuned} above the baseline {base}");
    // The LMI (full state feedback) does not apply: no LMI start.
    assert!(d["tuning"]["starts"]
        .as_array()
        .unwrap()
        .iter()
        .all(|s| s["name"] != "lmi"));
    let o = Command::new(BIN)
        .args([
            "design",
            "robust",
            "--sweep",
            &path("quarter-car-velocities-ks-cs.toml"),
            "--method",
            "lmi",
        ])
        .output()
        .unwrap();
    let err = exits(&o, 2);
    assert!(err.contains("feedback_states"), "{err}");
}

/// The tuned design's certified interval holds the cost recomputed from
/// scratch (direct assembly, Lyapunov, the model's own Q, R, Qy) at 64
/// seeded random points of the box, each at most the upper bound; the
/// nominal agrees, and the interval is within its 1 % gap.
#[test]
fn the_tuned_interval_brackets_the_cost_from_scratch() {
    use rand::{Rng, SeedableRng};
    let d = design_json(&path("quarter-car-ks-cs.toml"), &[]);
    let (plan, plant) = quarter_car_plant("quarter-car-ks-cs.toml");
    let (nominal, axes) = ridesweep::robust::robust_design::design_box(&plan).unwrap();
    let kv = gains(&d["gains"]);
    let k = nalgebra::DMatrix::from_row_slice(plant.inputs, plant.n, &kv);
    let (lower, upper) = (f(&d["cost"]["lower"]), f(&d["cost"]["upper"]));
    let nom = plant.reference_cost(&k, &nominal).unwrap();
    assert!(
        rel(nom, f(&d["cost"]["nominal"])) <= 1e-9,
        "{nom} vs {}",
        d["cost"]
    );
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut largest: f64 = 0.0;
    for _ in 0..64 {
        let mut p = nominal.clone();
        for a in &axes {
            p[a.param] = rng.random_range(a.nominal - a.below..=a.nominal + a.above);
        }
        let j = plant
            .reference_cost(&k, &p)
            .expect("stable in a certified box");
        assert!(j <= upper * (1.0 + 1e-9), "at {p:?}: {j} above {upper}");
        largest = largest.max(j);
    }
    assert!(lower <= upper && largest <= upper);
    assert!((upper - lower) / upper <= 1e-2 + 1e-12, "{}", d["cost"]);
}

/// ∂J/∂K of `CostPoint::cost_and_gradient` against central differences,
/// on the quarter car off its nominal and on the TRACV at the nominal.
#[test]
fn the_cost_gradient_matches_finite_differences() {
    use ridesweep::robust::design_plant::DesignPlant;
    use ridesweep::robust::design_tuned::CostPoint;
    let tracv = format!(
        "{}/sweeps/certify-stability-derivatives.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let (_, qc) = quarter_car_plant("quarter-car-ks-cs.toml");
    let tplan = ridesweep::sweep::plan::Plan::from_file(std::path::Path::new(&tracv)).unwrap();
    let tp = DesignPlant::new(&tplan.family, &tplan.source).unwrap();
    for (plant, moved) in [(&qc, 1.2), (&tp, 1.0)] {
        let p: Vec<f64> = plant.family.nominal().iter().map(|x| x * moved).collect();
        let point = CostPoint::new(plant, &p);
        // Away from the optimum, where the gradient is not ~0.
        let k = &plant.baseline * 0.9;
        let (j, g) = point.cost_and_gradient(&k).unwrap();
        assert!(rel(j, point.cost(&k).unwrap()) <= 1e-12);
        let gmax = g.amax();
        for i in 0..k.nrows() {
            for c in 0..k.ncols() {
                let h = 1e-6 * k[(i, c)].abs().max(1e-3 * k.amax());
                let (mut up, mut down) = (k.clone(), k.clone());
                up[(i, c)] += h;
                down[(i, c)] -= h;
                let fd = (point.cost(&up).unwrap() - point.cost(&down).unwrap()) / (2.0 * h);
                assert!(
                    (fd - g[(i, c)]).abs() <= 1e-5 * gmax.max(fd.abs()),
                    "K[{i},{c}]: analytic {} vs finite differences {fd} (J = {j})",
                    g[(i, c)]
                );
            }
        }
    }
}

#[test]
fn bfgs_minimises_a_quadratic_a_max_and_stays_where_f_is_finite() {
    use ridesweep::numeric::bfgs::{minimise, BfgsOptions};
    let opts = BfgsOptions::default();
    let mut quad = |x: &[f64]| {
        let f = (x[0] - 1.0).powi(2) + 10.0 * (x[1] + 2.0).powi(2);
        (f, vec![2.0 * (x[0] - 1.0), 20.0 * (x[1] + 2.0)])
    };
    let r = minimise(&mut quad, &[5.0, 5.0], &opts, &mut |_, _| false);
    assert!(
        (r.x[0] - 1.0).abs() < 1e-8 && (r.x[1] + 2.0).abs() < 1e-8,
        "{r:?}"
    );
    // A max of smooth pieces, minimised at its kink (0, 0).
    let mut kink = |x: &[f64]| {
        let f = x[0].abs() + 2.0 * x[1].abs() + 0.1 * x[0] * x[0];
        (f, vec![x[0].signum() + 0.2 * x[0], 2.0 * x[1].signum()])
    };
    let long = BfgsOptions {
        max_iterations: 500,
        ..opts
    };
    let r = minimise(&mut kink, &[3.0, -1.7], &long, &mut |_, _| false);
    assert!(r.f < 1e-6, "{r:?}");
    // +∞ outside the unit disc: the minimum (x1 = 0, x0 solving
    // 2 x0/(1 − x0²)² = 1) is inside and found.
    let mut disc = |x: &[f64]| {
        let r2 = x[0] * x[0] + x[1] * x[1];
        if r2 >= 1.0 {
            return (f64::INFINITY, vec![0.0, 0.0]);
        }
        let c = 2.0 / (1.0 - r2).powi(2);
        (-x[0] + 1.0 / (1.0 - r2), vec![-1.0 + c * x[0], c * x[1]])
    };
    let r = minimise(&mut disc, &[0.0, 0.5], &opts, &mut |_, _| false);
    let x0 = r.x[0];
    assert!(r.f.is_finite() && r.x[1].abs() < 1e-6, "{r:?}");
    assert!(
        (2.0 * x0 / (1.0 - x0 * x0).powi(2) - 1.0).abs() < 1e-6,
        "{r:?}"
    );
}

/// `--pareto 0.5,1` on the quarter car: the JSON per scale, the CSV's
/// columns (with units), the PNG's size; the baseline's worst case grows
/// with the box (a lower bound at 0.5 below the proof at 1), and the robust
/// design's certified worst case is no worse than the baseline's at each scale.
#[test]
fn pareto_over_two_scales_of_the_quarter_car_box() {
    let dir = tempfile::tempdir().unwrap();
    let figs = dir.path().to_str().unwrap();
    let d = design_json(
        &path("quarter-car-ks-cs.toml"),
        &["--pareto", "0.5,1", "--figures", figs],
    );
    let pts = d["pareto"].as_array().unwrap();
    assert_eq!(pts.len(), 2, "{d}");
    assert_eq!(f(&pts[0]["scale"]), 0.5);
    assert_eq!(f(&pts[1]["scale"]), 1.0);
    for p in pts {
        assert_eq!(p["robust"]["stable_for_all"], true, "{p}");
        assert_eq!(p["baseline"]["stable_for_all"], true, "{p}");
        let (r, b) = (
            f(&p["robust"]["cost"]["upper"]),
            f(&p["baseline"]["cost"]["upper"]),
        );
        assert!(
            r <= b,
            "scale {}: robust {r} above the baseline {b}",
            p["scale"]
        );
    }
    let b = |i: usize, k: &str| f(&pts[i]["baseline"]["cost"][k]);
    assert!(b(0, "lower") <= b(1, "upper"), "{d}");
    assert!(b(0, "lower") <= b(1, "lower"), "{d}");
    assert!(b(0, "upper") >= b(0, "lower"));
    let csv = std::fs::read_to_string(d["csv"].as_str().unwrap()).unwrap();
    let mut lines = csv.lines();
    let header = lines.next().unwrap();
    for col in [
        "scale (x the box about the nominal)",
        "robust nominal cost (lqr units)",
        "robust worst-case cost upper (lqr units)",
        "baseline worst-case cost lower (lqr units)",
        "baseline worst-case cost upper (lqr units)",
    ] {
        assert!(header.contains(col), "{col} not in {header}");
    }
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 2);
    let cells: Vec<&str> = rows[1].split(',').collect();
    assert_eq!(cells[0], "1");
    let upper: f64 = cells[3].parse().unwrap();
    assert_eq!(upper, f(&pts[1]["robust"]["cost"]["upper"]));
    let png = std::fs::read(d["png"].as_str().unwrap()).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let be = |i: usize| u32::from_be_bytes([png[i], png[i + 1], png[i + 2], png[i + 3]]);
    assert_eq!((be(16), be(20)), (900, 600));
    assert!(png.len() < 100_000, "{} bytes", png.len());
}

/// The TRACV's active and blind suspensions over CM_theta ±5 % (the library
/// API `report --robust` calls is the command's): the tuned design is proven
/// stable over the box, the blind one feeds back only h_r and th_r, and at
/// the box's corners (direct assembly and Lyapunov) neither is worse than
/// its baseline, the report's LQR (masked for the blind), where that is
/// stable at all of them.
#[test]
fn tracv_active_and_blind_tuned_designs() {
    for (file, blind) in [
        ("tracv-cm-theta.toml", false),
        ("tracv-blind-cm-theta.toml", true),
    ] {
        let d = design_json(
            &path(file),
            &["--ride-time-limit", "5", "--tune-time-limit", "30"],
        );
        assert_eq!(d["method"], "tuned");
        assert_eq!(d["stable_for_all"], true, "{file}: {}", d["margin"]);
        let k = gains(&d["gains"]);
        assert_eq!(k.len(), 12);
        for (i, x) in k.iter().enumerate() {
            // States h_v_dot th_v_dot h_r th_r th_ga_dot th_ga; blind keeps 2, 3.
            let kept = !blind || matches!(i % 6, 2 | 3);
            assert_eq!(*x != 0.0, kept, "{file}: entry {i} of {k:?}");
        }
        let tuned = f(&d["check"]["max_corner_cost"]);
        // The baseline is unstable at a corner of ±5 % (its CM_theta margin
        // is smaller); where it is stable the tuned design may not be worse.
        match d["baseline"]["check"]["max_corner_cost"].as_f64() {
            Some(base) => assert!(
                tuned <= base,
                "{file}: tuned corner cost {tuned} above the baseline's {base}"
            ),
            None => assert_eq!(d["baseline"]["check"]["stable"], false, "{file}"),
        }
        let c = &d["cost"];
        assert!(f(&c["lower"]) <= f(&c["upper"]), "{file}: {c}");
        assert!(
            f(&c["lower"]) >= tuned * (1.0 - 1e-9),
            "{file}: {c} vs corners {tuned}"
        );
        // The tuning's pole region, checked on `analyze`'s own state space:
        // at the nominal no pole is faster than 10 × the fastest of the
        // baseline's closed loop and of the open loop (K = 0: the rigid
        // vehicle, winglets fixed).
        let suspension = if blind { "blind" } else { "active" };
        let list: Vec<String> = k.iter().map(|x| format!("{x:?}")).collect();
        let tuned_fastest = fastest_pole(&["-s", suspension, "--gains", &list.join(",")]);
        let limit = 10.0 * fastest_pole(&["-s", suspension]).max(fastest_pole(&["-s", "rigid"]));
        assert!(
            tuned_fastest < limit,
            "{file}: a pole of modulus {tuned_fastest} beyond the region's {limit} (1/tau_D)"
        );
    }
}

/// The largest |λ| (1/τ_D) of `analyze <args> --json`.
fn fastest_pole(args: &[&str]) -> f64 {
    let o = Command::new(BIN)
        .arg("analyze")
        .args(args)
        .arg("--json")
        .output()
        .unwrap();
    let v: Value = serde_json::from_slice(&ok(&o).stdout).unwrap();
    v["eigenvalues"]
        .as_array()
        .unwrap()
        .iter()
        .map(|z| f(&z["re"]).hypot(f(&z["im"])))
        .fold(0.0, f64::max)
}
