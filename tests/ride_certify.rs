//! `certify --ride` against exact answers: a scalar system with an interval
//! pole (worst case at a vertex, rms in closed form), a lightly damped
//! rotating oscillator whose worst case is inside the box (closed form), the
//! quarter car over (ks, cs, ms) against a dense grid plus local search and
//! against scipy (tests/data/ride/reference.py), each bound checked against
//! the Lyapunov value at every corner and at random points of random
//! sub-boxes; and the command's JSON, its null ride for an unstable box and
//! its refusal of an unknown output.
use std::path::Path;
use std::process::Command;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use ridesweep::family::parametric::{ParametricSystem, Term, VarMap};
use ridesweep::robust::certify::{
    certify_plan, BoxAxis, CertifyOptions, CpuVertices, PlanCertificate,
};
use ridesweep::robust::ride_certify::{
    bound_sub_box, ride_interval, Assembly, RideOptions, RideProblem, RideSystem, RideTarget,
};
use ridesweep::robust::ride_plan::{certify_ride, ride_targets};
use ridesweep::robust::subbox::SubBox;
use ridesweep::sweep::plan::Plan;

mod common;
use common::cli::BIN;

const QUARTER_BOX: &str = "tests/data/ride/quarter-car-box.toml";

fn path(rel: &str) -> String {
    format!("{}/{rel}", env!("CARGO_MANIFEST_DIR"))
}

/// A random sub-box of `whole` (every free axis a random sub-interval) and a
/// random point in it.
fn random_sub_box(rng: &mut ChaCha8Rng, whole: &SubBox) -> (SubBox, Vec<f64>) {
    let mut bx = whole.clone();
    let mut p = whole.lo.clone();
    for k in whole.free_axes() {
        let (lo, hi) = (whole.lo[k], whole.hi[k]);
        let a = rng.random_range(lo..hi);
        let b = rng.random_range(a..=hi.min(a + 0.3 * (hi - lo)));
        bx.lo[k] = a;
        bx.hi[k] = b.max(a);
        p[k] = if bx.hi[k] > a {
            rng.random_range(a..=bx.hi[k])
        } else {
            a
        };
    }
    (bx, p)
}

/// Soundness at points: the whole box's upper bound above the reference at
/// every corner and 64 random points; each of 16 random sub-boxes' own bound
/// above the reference at a random point inside it.
fn check_bounds_hold(problem: &RideProblem, target: &RideTarget, upper: f64) {
    let whole = problem.whole_box();
    let free = whole.free_axes();
    let nominal_j = problem.reference_value(target, &problem.nominal).unwrap();
    let mut p = whole.lo.clone();
    let mut rng = ChaCha8Rng::seed_from_u64(0x21DE);
    let mut points = Vec::new();
    for idx in 0..1u64 << free.len() {
        whole.vertex(&free, idx, &mut p);
        points.push(p.clone());
    }
    for _ in 0..64 {
        points.push(random_sub_box(&mut rng, &whole).1);
    }
    for p in &points {
        let v = target.reported(problem.reference_value(target, p).unwrap());
        assert!(
            v <= upper,
            "{}: value {v} at {p:?} above the upper bound {upper}",
            target.name
        );
    }
    let mut bounded = 0;
    for _ in 0..16 {
        let (bx, p) = random_sub_box(&mut rng, &whole);
        let Some(b) = bound_sub_box(&problem.sys, target, nominal_j, &bx) else {
            continue;
        };
        bounded += 1;
        let v = problem.reference_value(target, &p).unwrap();
        assert!(
            v <= b.value,
            "{}: J {v} at {p:?} above its sub-box's bound {}",
            target.name,
            b.value
        );
    }
    assert!(
        bounded >= 8,
        "only {bounded} of 16 random sub-boxes were bounded"
    );
}

/// A one-parameter family: nominal S = [A; C] and noise, A's entry 0 moved by
/// `a_coef` δ, the parameter mapped by `map` about `centre`.
fn one_parameter(
    n: usize,
    nominal: Vec<f64>,
    noise: Vec<f64>,
    terms: Vec<Term>,
    centre: f64,
) -> ParametricSystem {
    ParametricSystem {
        n_states: n,
        n_outputs: nominal.len() / n - n,
        nominal,
        noise,
        vars: vec![(VarMap::Identity, centre)],
        terms,
        programs: Default::default(),
    }
}

fn axis(name: &str, nominal: f64, lo: f64, hi: f64) -> BoxAxis {
    BoxAxis {
        name: name.into(),
        param: 0,
        nominal,
        below: nominal - lo,
        above: hi - nominal,
    }
}

#[test]
fn a_scalar_interval_pole_has_its_worst_rms_at_the_slow_end() {
    // x' = −a x + w, y = x: rms² = 1/(2a), worst at a_lo.
    let (a_lo, a_nom, a_hi) = (0.5, 1.0, 2.0);
    let sys = one_parameter(
        1,
        vec![-a_nom, 1.0],
        vec![1.0],
        vec![Term::linear(0, 0, -1.0)],
        a_nom,
    );
    let reference = |p: &[f64]| (vec![-p[0], 1.0], vec![1.0]);
    let problem = RideProblem {
        sys: RideSystem::new(&sys).unwrap(),
        nominal: vec![a_nom],
        axes: vec![axis("a", a_nom, a_lo, a_hi)],
        reference: &reference,
    };
    let target = RideTarget::output("y", "1", 1, 1, 0, 1.0);
    let r = ride_interval(&problem, &target, &RideOptions::default()).unwrap();
    let exact = (1.0 / (2.0 * a_lo)).sqrt();
    let upper = r.upper.unwrap();
    assert!(r.lower <= exact * (1.0 + 1e-12) && exact <= upper, "{r:?}");
    assert!((upper - r.lower) / upper <= 1e-2, "{r:?}");
    assert_eq!(r.at, vec![a_lo]);
    assert!((r.nominal - (0.5f64).sqrt()).abs() < 1e-12);
    check_bounds_hold(&problem, &target, upper);
}

#[test]
fn a_worst_case_inside_the_box_is_bracketed() {
    // A = [[−ζ, p], [−p, −ζ]], e = (1, 0), y = x1: rotation at rate p of a
    // damped state, J(p) = ∫ e^{−2ζt} cos²(pt) dt = 1/(4ζ) + ζ/(4(ζ² + p²)):
    // a resonance peak at p = 0, inside the box [−0.6, 1.0], not at its
    // nominal 0.5 nor at a vertex.
    let zeta = 0.1;
    let (lo, nom, hi) = (-0.6, 0.5, 1.0);
    let a = |p: f64| vec![-zeta, p, -p, -zeta, 1.0, 0.0];
    let sys = one_parameter(
        2,
        a(nom),
        vec![1.0, 0.0],
        vec![Term::linear(1, 0, 1.0), Term::linear(2, 0, -1.0)],
        nom,
    );
    let reference = move |p: &[f64]| (a(p[0]), vec![1.0, 0.0]);
    let problem = RideProblem {
        sys: RideSystem::new(&sys).unwrap(),
        nominal: vec![nom],
        axes: vec![axis("p", nom, lo, hi)],
        reference: &reference,
    };
    let target = RideTarget::output("y", "1", 2, 1, 0, 1.0);
    let j = |p: f64| 1.0 / (4.0 * zeta) + zeta / (4.0 * (zeta * zeta + p * p));
    assert!((problem.reference_value(&target, &[0.3]).unwrap() - j(0.3)).abs() < 1e-12);
    let r = ride_interval(&problem, &target, &RideOptions::default()).unwrap();
    let exact = j(0.0).sqrt();
    let upper = r.upper.unwrap();
    assert!(
        r.lower <= exact * (1.0 + 1e-12) && exact <= upper,
        "{r:?} exact {exact}"
    );
    assert!((upper - r.lower) / upper <= 1e-2, "{r:?}");
    assert!(
        r.at[0].abs() < 0.02,
        "worst point {} not near the peak at 0",
        r.at[0]
    );
    assert!(
        j(lo).max(j(hi)).sqrt() < 0.75 * exact,
        "the peak must beat the vertices"
    );
    check_bounds_hold(&problem, &target, upper);
}

/// The quarter-car box's plan and its stability certificate.
fn quarter_car() -> (Plan, PlanCertificate) {
    certified(QUARTER_BOX)
}

/// The plan of the sweep file `rel` and its certificate, proven stable.
fn certified(rel: &str) -> (Plan, PlanCertificate) {
    let plan = Plan::from_file(Path::new(&path(rel))).unwrap();
    let pc = certify_plan(
        &plan,
        &CertifyOptions::default(),
        &mut CpuVertices,
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(pc.certificate.stable_for_all, Some(true));
    (plan, pc)
}

/// The ride problem of a certified plan, `reference` its direct assembly.
fn problem_of<'a>(
    plan: &Plan,
    pc: &PlanCertificate,
    reference: &'a Assembly<'a>,
) -> RideProblem<'a> {
    RideProblem {
        sys: RideSystem::new(&plan.family.polynomial().unwrap()).unwrap(),
        nominal: pc.nominal.clone(),
        axes: pc.axes.clone(),
        reference,
    }
}

/// max J over a 17³ grid of the box, then a compass search from its best node.
fn dense_grid_max(problem: &RideProblem, target: &RideTarget) -> (f64, Vec<f64>) {
    let whole = problem.whole_box();
    let free = whole.free_axes();
    let steps = 17;
    let mut best = (f64::NEG_INFINITY, whole.lo.clone());
    for idx in 0..steps * steps * steps {
        let mut p = whole.lo.clone();
        let mut rest = idx;
        for &k in &free {
            let t = (rest % steps) as f64 / (steps - 1) as f64;
            rest /= steps;
            p[k] = whole.lo[k] + t * (whole.hi[k] - whole.lo[k]);
        }
        let v = problem.reference_value(target, &p).unwrap();
        if v > best.0 {
            best = (v, p);
        }
    }
    let mut h = 0.5 / (steps - 1) as f64;
    while h > 1e-6 {
        let mut improved = false;
        for &k in &free {
            for s in [-1.0, 1.0] {
                let mut p = best.1.clone();
                p[k] = (p[k] + s * h * (whole.hi[k] - whole.lo[k])).clamp(whole.lo[k], whole.hi[k]);
                let v = problem.reference_value(target, &p).unwrap();
                if v > best.0 {
                    best = (v, p);
                    improved = true;
                }
            }
        }
        if !improved {
            h *= 0.5;
        }
    }
    best
}

#[test]
fn the_quarter_car_box_brackets_the_dense_grid_worst_case() {
    let (plan, pc) = quarter_car();
    let (targets, cost) = ride_targets(&plan, &["body_accel".into()]).unwrap();
    let report = certify_ride(
        &plan,
        &pc,
        &targets,
        &cost,
        &RideOptions::default(),
        &mut |_| {},
    )
    .unwrap()
    .expect("the box is proven stable");
    let r = &report.outputs[0];
    let family = &plan.family;
    let reference = |p: &[f64]| family.assemble(p);
    let problem = problem_of(&plan, &pc, &reference);
    let (j_max, at) = dense_grid_max(&problem, &targets[0]);
    let worst = j_max.sqrt();
    let upper = r.upper.unwrap();
    assert!(
        worst <= upper,
        "grid worst {worst} at {at:?} above the upper bound {upper}"
    );
    assert!(
        r.lower <= upper && (upper - r.lower) / upper <= 1e-2,
        "{r:?}"
    );
    assert!(
        (r.lower - worst).abs() <= 1e-2 * worst,
        "lower {} far from the grid + local search worst {worst} at {at:?}",
        r.lower
    );
    check_bounds_hold(&problem, &targets[0], upper);
}

#[test]
fn the_quarter_car_values_match_scipy() {
    // tests/data/ride/reference.py: scipy's Lyapunov solution of the quarter
    // car written out by hand, at the nominal and at the box's corners.
    let text = std::fs::read_to_string(path("tests/data/ride/reference.json")).unwrap();
    let data: serde_json::Value = serde_json::from_str(&text).unwrap();
    let (plan, pc) = quarter_car();
    let (targets, _) = ride_targets(&plan, &[]).unwrap();
    let family = &plan.family;
    let reference = |p: &[f64]| family.assemble(p);
    let problem = problem_of(&plan, &pc, &reference);
    let names = &family.names;
    let points = data["points"].as_array().unwrap();
    assert!(points.len() >= 9);
    for pt in points {
        let mut p = pc.nominal.clone();
        for (k, name) in names.iter().enumerate() {
            p[k] = pt["params"][name].as_f64().unwrap();
        }
        for t in &targets {
            let ours = t.reported(problem.reference_value(t, &p).unwrap());
            let theirs = pt["rms"][&t.name].as_f64().unwrap();
            assert!(
                (ours - theirs).abs() <= 1e-9 * theirs,
                "{} at {p:?}: {ours} vs scipy {theirs}",
                t.name
            );
        }
    }
    // The whole box has no common P (cvxpy: infeasible): no bound, never a
    // number.
    assert_eq!(data["whole_box_status"], "infeasible");
    let whole = problem.whole_box();
    let nominal_j = problem.reference_value(&targets[0], &pc.nominal).unwrap();
    assert!(bound_sub_box(&problem.sys, &targets[0], nominal_j, &whole).is_none());
    // cvxpy's bound on one sub-box (the SDP over its eight vertices, an
    // independent formulation; the whole box has no common P): ours, with
    // its margin η and rounding, is at or above it and within 1e-3.
    let mut bx = problem.whole_box();
    for (k, name) in names.iter().enumerate() {
        bx.lo[k] = data["sub_box"][name][0].as_f64().unwrap();
        bx.hi[k] = data["sub_box"][name][1].as_f64().unwrap();
    }
    for t in &targets {
        let nominal_j = problem.reference_value(t, &pc.nominal).unwrap();
        let ours = bound_sub_box(&problem.sys, t, nominal_j, &bx)
            .unwrap()
            .value
            .sqrt();
        let theirs = data["sub_box_bound"][&t.name].as_f64().unwrap();
        assert!(
            ours >= theirs * (1.0 - 1e-6) && ours <= theirs * (1.0 + 1e-3),
            "{}: ours {ours}, cvxpy {theirs}",
            t.name
        );
    }
}

fn certify_json(args: &[&str]) -> (Option<i32>, serde_json::Value, String) {
    let out = Command::new(BIN)
        .args(["certify", "--backend", "cpu"])
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let v = serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null);
    (out.status.code(), v, stderr)
}

#[test]
fn the_command_writes_the_ride_json() {
    let (code, v, err) = certify_json(&[
        "--sweep",
        QUARTER_BOX,
        "--ride",
        "--output",
        "tyre_defl",
        "--output",
        "body_accel",
        "--json",
    ]);
    assert_eq!(code, Some(0), "{err}");
    let ride = &v["ride"];
    assert_eq!(ride["gap"].as_f64(), Some(1e-2));
    let outputs = ride["outputs"].as_object().unwrap();
    assert_eq!(outputs.len(), 2);
    let o = &outputs["body_accel"];
    assert_eq!(o["unit"], "m/s^2");
    let (nom, lo, hi) = (
        o["nominal"].as_f64().unwrap(),
        o["lower"].as_f64().unwrap(),
        o["upper"].as_f64().unwrap(),
    );
    assert!(nom < lo && lo <= hi && (hi - lo) / hi <= 1e-2, "{o}");
    let at = o["at"].as_object().unwrap();
    assert_eq!(at.keys().collect::<Vec<_>>(), ["cs", "ks", "ms"]);
    assert!(ride["cost"].is_null());
    assert!(ride["cost_absent"]
        .as_str()
        .unwrap()
        .contains("no [lqr] law"));
}

#[test]
fn an_unstable_box_has_no_ride() {
    // A negative damper (cs down to −0.2 × nominal) makes the box unstable.
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("unstable.toml");
    let model = path("sweeps/models/quarter-car.toml");
    std::fs::write(
        &file,
        format!("title = \"unstable\"\nmodel = {model:?}\n\n[[axis]]\nparam = \"cs\"\nscale = [-0.2, 1.5]\nsteps = 2\n"),
    )
    .unwrap();
    let (code, v, err) = certify_json(&["--sweep", file.to_str().unwrap(), "--ride", "--json"]);
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(v["stable_for_all"], false);
    assert!(v["ride"].is_null(), "{}", v["ride"]);
    assert!(v["margin"]["upper"].as_f64().unwrap() < 1.0);
}

#[test]
fn an_unknown_output_is_refused_naming_the_known_ones() {
    let (code, _, err) =
        certify_json(&["--sweep", QUARTER_BOX, "--ride", "--output", "seat_accel"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("seat_accel") && err.contains("body_accel, travel, tyre_defl"),
        "{err}"
    );
}

#[test]
fn the_lqr_cost_matches_scipy_and_is_bracketed() {
    // tests/data/ride/reference.py: the LQR quarter car's gain from scipy's
    // Riccati solver, held over the box, and its cost tr([I; K]'W[I; K] X).
    let text = std::fs::read_to_string(path("tests/data/ride/reference.json")).unwrap();
    let data: serde_json::Value = serde_json::from_str(&text).unwrap();
    let (plan, pc) = certified("tests/data/ride/quarter-car-lqr-box.toml");
    let (_, cost) = ride_targets(&plan, &[]).unwrap();
    let cost = cost.unwrap();
    let family = &plan.family;
    let reference = |p: &[f64]| family.assemble(p);
    let problem = problem_of(&plan, &pc, &reference);
    let mut scipy_max = 0.0f64;
    for pt in data["lqr_cost"].as_array().unwrap() {
        let mut p = pc.nominal.clone();
        for (k, name) in family.names.iter().enumerate() {
            p[k] = pt["params"][name].as_f64().unwrap();
        }
        let ours = problem.reference_value(&cost, &p).unwrap();
        let theirs = pt["cost"].as_f64().unwrap();
        scipy_max = scipy_max.max(theirs);
        assert!(
            (ours - theirs).abs() <= 1e-7 * theirs,
            "cost at {p:?}: {ours} vs scipy {theirs}"
        );
    }
    let r = ride_interval(&problem, &cost, &RideOptions::default()).unwrap();
    let upper = r.upper.unwrap();
    assert!(
        scipy_max <= upper && r.lower <= upper && (upper - r.lower) / upper <= 1e-2,
        "{r:?}"
    );
    check_bounds_hold(&problem, &cost, upper);
}

/// J = Σ Z_i E[y_i²] with y = M(v)[I; G] x, M the cost rows of the vehicle
/// `v` itself (`design::lqr::cost_outputs`, assembled from its plant) and X
/// its closed loop's covariance: the cost computed without the target's rows.
fn tracv_cost_direct(v: &ridesweep::vehicle::file::Vehicle, g: &nalgebra::DMatrix<f64>) -> f64 {
    use ridesweep::vehicle::statespace::{active, Gains};
    let gains = Gains::from_fn(|r, c| g[(r, c)]);
    let (x, _) = active(v, &gains).covariance().unwrap();
    let mut ig = nalgebra::DMatrix::zeros(8, 6);
    ig.view_mut((0, 0), (6, 6)).fill_with_identity();
    ig.view_mut((6, 0), (2, 6)).copy_from(g);
    let y = ridesweep::design::lqr::cost_outputs(v) * ig;
    let z = v.weights.as_array();
    (0..6)
        .map(|i| z[i] * (y.row(i) * &x * y.row(i).transpose())[(0, 0)])
        .sum()
}

#[test]
fn the_tracv_regulator_cost_is_the_riccati_cost_and_is_bracketed() {
    // At the nominal the LQR design's cost is dᵀPd (P the Riccati solution:
    // a second algorithm, the sign iteration, not a Lyapunov solve); at
    // random points of the box it is the cost of the perturbed vehicle's own
    // cost rows (tracv_cost_direct).
    use ridesweep::vehicle::file::Vehicle;
    let (plan, pc) = certified("tests/data/ride/tracv-cost-box.toml");
    let (_, cost) = ride_targets(&plan, &[]).unwrap();
    let cost = cost.unwrap();
    let family = &plan.family;
    let reference = |p: &[f64]| family.assemble(p);
    let problem = problem_of(&plan, &pc, &reference);
    let v = Vehicle::tracv_1977();
    let lqr = ridesweep::design::lqr::design(&v, &v.weights).unwrap();
    let d = ridesweep::vehicle::statespace::plant(&v).d;
    let riccati = (d.transpose() * &lqr.riccati.p * &d)[(0, 0)];
    let ours = problem.reference_value(&cost, &pc.nominal).unwrap();
    assert!(
        (ours - riccati).abs() <= 1e-9 * riccati,
        "nominal cost {ours} vs the Riccati cost {riccati}"
    );
    let mut rng = ChaCha8Rng::seed_from_u64(26);
    let whole = problem.whole_box();
    for _ in 0..8 {
        let p: Vec<f64> = (0..3)
            .map(|k| rng.random_range(whole.lo[k]..=whole.hi[k]))
            .collect();
        let mut pv = v.clone();
        pv.derivatives.CL_h = p[0];
        pv.derivatives.CM_theta = p[1];
        pv.control.CL_dw1 = p[2];
        let direct = tracv_cost_direct(&pv, &lqr.riccati.gain);
        let ours = problem.reference_value(&cost, &p).unwrap();
        assert!(
            (ours - direct).abs() <= 1e-9 * direct,
            "cost at {p:?}: {ours} vs the perturbed vehicle's own {direct}"
        );
    }
    let r = ride_interval(&problem, &cost, &RideOptions::default()).unwrap();
    let upper = r.upper.unwrap();
    assert!(
        r.lower >= ours && r.lower <= upper && (upper - r.lower) / upper <= 1e-2,
        "{r:?}"
    );
    check_bounds_hold(&problem, &cost, upper);
}

#[test]
fn the_batched_candidates_agree_across_backends_and_bound_the_lower_end() {
    // The lower bound's batched search: the GPU kernels' top point per output
    // is the CPU reference's (the CPU twin of the batch), and the interval's
    // lower end is at least the CPU reference value of every candidate.
    use ridesweep::robust::ride_plan::{batched_candidates, certify_ride_batched};
    use ridesweep::sweep::backends::{open_backend, BackendChoice, PrecisionChoice};
    use ridesweep::sweep::run::Backend;
    let (plan, pc) = quarter_car();
    let family = &plan.family;
    let reference = |p: &[f64]| family.assemble(p);
    let problem = problem_of(&plan, &pc, &reference);
    let whole = problem.whole_box();
    let cpu = batched_candidates(&plan, &whole, &mut Backend::Cpu).unwrap();
    assert_eq!(cpu.summary.points, 8 + (1 << 14));
    ridesweep::eval::gpu::device::provide_runtime_dir();
    match open_backend(
        BackendChoice::Gpu,
        PrecisionChoice::F64,
        None,
        &mut Vec::new(),
    ) {
        Ok(mut gpu) => {
            let g = batched_candidates(&plan, &whole, &mut gpu).unwrap();
            for ((name, c), (_, gp)) in cpu.per_output.iter().zip(&g.per_output) {
                assert_eq!(
                    c[0], gp[0],
                    "{name}: the GPU's worst batched point is not the CPU's"
                );
            }
        }
        Err(e) if std::env::var("RIDESWEEP_REQUIRE_GPU").as_deref() == Ok("1") => {
            panic!("RIDESWEEP_REQUIRE_GPU=1 but no f64 GPU backend: {e}")
        }
        Err(e) => eprintln!("SKIPPED: ride_certify GPU batch ({e})"),
    }
    let (targets, cost) = ride_targets(&plan, &["travel".into()]).unwrap();
    let report = certify_ride_batched(
        &plan,
        &pc,
        &targets,
        &cost,
        &RideOptions::default(),
        Some(&mut Backend::Cpu),
        &mut |_| {},
    )
    .unwrap()
    .unwrap();
    let travel = &cpu
        .per_output
        .iter()
        .find(|(n, _)| n == "travel")
        .unwrap()
        .1;
    let best = travel
        .iter()
        .map(|p| problem.reference_value(&targets[0], p).unwrap().sqrt())
        .fold(0.0, f64::max);
    let r = &report.outputs[0];
    assert!(
        r.lower >= best && r.lower <= r.upper.unwrap(),
        "{r:?} vs best candidate {best}"
    );
    assert_eq!(report.batch.as_ref().unwrap().points, cpu.summary.points);
}
