//! `report --robust` (the suspensions compared under uncertainty) checked
//! against paths it does not share: each design's nominal c.g. rms against
//! `analyze --gains ... --json` (the vehicle's own state space and Lyapunov
//! solve, at the design's gains, the robust designs' tuned ones too), and
//! each certified worst case against the Lyapunov rms of the family at
//! random points of the box (none may exceed the proven upper bound, and
//! the nominal may not exceed the real-point lower bound); then the
//! command's JSON, figure and refusals.
use std::process::Command;

use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

use ridesweep::family::Source;
use ridesweep::numeric::lyapunov::covariance;
use ridesweep::robust::certify::{CertifyOptions, CpuVertices};
use ridesweep::robust::design_tuned::TuneOptions;
use ridesweep::robust::ride_certify::RideOptions;
use ridesweep::study::robust::{robust_comparison, Design, RobustOptions, CG_OUTPUT};
use ridesweep::sweep::plan::Plan;
use ridesweep::vehicle::statespace::Gains;

mod common;
use common::cli::{exits, ok, BIN};

/// `analyze -s <suspension> [--gains ...] --json`'s c.g. rms acceleration (g).
fn analyze_cg(suspension: &str, gains: Option<&[Vec<f64>]>) -> f64 {
    let mut cmd = Command::new(BIN);
    cmd.args(["analyze", "-s", suspension, "--json"]);
    if let Some(g) = gains {
        let list: Vec<String> = g.iter().flatten().map(|x| format!("{x:?}")).collect();
        cmd.args(["--gains", &list.join(",")]);
    }
    let o = cmd.output().unwrap();
    let v: Value = serde_json::from_slice(&ok(&o).stdout).unwrap();
    v["rms"]["accel_g"]["cg"].as_f64().unwrap()
}

/// The c.g. rms (g) of the suspension's family at the box point `p`.
fn family_cg(plan: &Plan, p: &[f64]) -> f64 {
    let f = &plan.family;
    let i = f
        .output_names()
        .iter()
        .position(|n| n == CG_OUTPUT)
        .unwrap();
    let n = f.n_states();
    let (s, e) = f.assemble(p);
    let a = DMatrix::from_row_slice(n, n, &s[..n * n]);
    let c = DMatrix::from_row_slice(1, n, &s[(n + i) * n..(n + i + 1) * n]);
    let (x, _) = covariance(&a, &DMatrix::from_column_slice(n, 1, &e)).unwrap();
    f.output_scales()[i] * (&c * x * c.transpose())[(0, 0)].sqrt()
}

/// The box of two derivatives within ±0.5 % (inside the active design's
/// margin of about ±1.1 % on these two), as `report --robust` builds it.
fn small_box() -> RobustOptions {
    RobustOptions {
        spread: 0.005,
        parameters: vec!["derivatives.CL_h".into(), "derivatives.CM_theta".into()],
        certify: CertifyOptions {
            width: 1e-2,
            ..CertifyOptions::default()
        },
        ride: RideOptions {
            time_limit: Some(std::time::Duration::from_secs(30)),
            ..RideOptions::default()
        },
        tune: TuneOptions {
            time_limit: std::time::Duration::from_secs(30),
            ..TuneOptions::default()
        },
    }
}

/// The box's plan for one suspension (the sweep text `report --robust`
/// writes), at the given gains (rows) where there are some.
fn plan_for(suspension: &str, gains: Option<&[Vec<f64>]>, opts: &RobustOptions) -> Plan {
    let mut text = format!("title = \"t\"\nsuspension = \"{suspension}\"\n");
    for p in &opts.parameters {
        text += &format!(
            "[[axis]]\nparam = \"{p}\"\nscale = [{:?}, {:?}]\nsteps = 2\n",
            1.0 - opts.spread,
            1.0 + opts.spread
        );
    }
    let mut plan = Plan::from_toml(&text, "test box", None).unwrap();
    if let (Some(g), Source::Tracv(t)) = (gains, &mut plan.family.source) {
        let flat: Vec<f64> = g.iter().flatten().copied().collect();
        t.gains = Gains::from_row_slice(&flat);
    }
    plan
}

#[test]
fn every_design_is_bracketed_by_its_nominal_and_its_proof() {
    let opts = small_box();
    let designs = Design::report_designs();
    let rows = robust_comparison(
        &designs,
        None,
        &opts,
        &mut CpuVertices,
        None,
        &mut |_, _| {},
    )
    .unwrap();
    let names: Vec<&str> = rows.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "rigid",
            "passive",
            "active",
            "active-robust",
            "blind",
            "blind-robust"
        ]
    );
    let mut rng = ChaCha8Rng::seed_from_u64(26);
    for r in &rows {
        let name = r.name.as_str();
        let gains = r.gains.as_deref();
        assert_eq!(gains.is_some(), r.suspension.has_gains(), "{name}");
        if let Some(g) = gains {
            // The blind designs feed back h_r and th_r only (columns 2, 3).
            let blind = r.suspension.name() == "blind";
            for (i, x) in g.iter().flatten().enumerate() {
                assert!(
                    !blind || matches!(i % 6, 2 | 3) || *x == 0.0,
                    "{name}: {g:?}"
                );
            }
        }
        let analyzed = analyze_cg(r.suspension.name(), gains);
        assert!(
            (r.nominal_rms_cg_g - analyzed).abs() <= 1e-9 * analyzed,
            "{name}: nominal {} vs analyze {analyzed}",
            r.nominal_rms_cg_g
        );
        assert_eq!(
            r.stable_for_all,
            Some(true),
            "{name}: ±0.5 % is inside every margin"
        );
        assert!(r.margin_lower >= 1.0, "{name}: margin {}", r.margin_lower);
        let w = r
            .worst_rms_cg_g
            .as_ref()
            .expect("a proven-stable box has a ride");
        let upper = w
            .upper
            .unwrap_or_else(|| panic!("{name}: no upper bound: {w:?}"));
        assert!(r.nominal_rms_cg_g <= w.lower * (1.0 + 1e-12), "{name}");
        assert!(w.lower <= upper, "{name}: [{}, {upper}]", w.lower);
        if w.stopped.is_none() {
            assert!((upper - w.lower) / upper <= 1e-2, "{name}: gap");
        }
        // The lower end is the value at its point, recomputed here.
        let plan = plan_for(r.suspension.name(), gains, &opts);
        let at = family_cg(&plan, &w.at);
        assert!(
            (at - w.lower).abs() <= 1e-9 * at,
            "{name}: at {at} vs {}",
            w.lower
        );
        // No point of the box beats the proof.
        let nominal = plan.family.nominal();
        for _ in 0..16 {
            let p: Vec<f64> = nominal
                .iter()
                .map(|x| x * (1.0 + opts.spread * rng.random_range(-1.0..=1.0)))
                .collect();
            let v = family_cg(&plan, &p);
            assert!(
                v <= upper * (1.0 + 1e-9),
                "{name}: {v} at {p:?} above {upper}"
            );
        }
    }
}

#[test]
fn the_command_writes_its_json_and_figure() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("figs");
    let o = Command::new(BIN)
        .args(["report", "--robust", "--spread", "0.002", "--json"])
        .args([
            "--time-limit",
            "60",
            "--ride-time-limit",
            "20",
            "--tune-time-limit",
            "30",
            "--designs",
            "rigid,active,blind-robust",
            "--backend",
            "cpu",
        ])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let v: Value = serde_json::from_slice(&ok(&o).stdout).unwrap();
    assert_eq!(v["box"]["spread"], 0.002);
    assert_eq!(v["box"]["parameters"].as_array().unwrap().len(), 8);
    let s = v["suspensions"].as_array().unwrap();
    let names: Vec<&str> = s.iter().map(|r| r["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["rigid", "active", "blind-robust"]);
    for r in s {
        let cg = &r["rms_cg_g"];
        let nominal = cg["nominal"].as_f64().unwrap();
        let gains: Option<Vec<Vec<f64>>> = serde_json::from_value(r["gains"].clone()).unwrap();
        assert_eq!(r["robust_design"], r["name"] == "blind-robust", "{r}");
        let analyzed = analyze_cg(r["suspension"].as_str().unwrap(), gains.as_deref());
        assert!((nominal - analyzed).abs() <= 1e-9 * analyzed, "{r}");
        assert!(cg["lower"].as_f64().unwrap() >= nominal, "{r}");
        assert_eq!(cg["at"].as_object().unwrap().len(), 8, "{r}");
        assert!(r["margin"]["lower"].as_f64().unwrap() >= 1.0, "{r}");
    }
    let figure = out.join("robust_comparison.png");
    assert_eq!(v["figure"], figure.display().to_string());
    assert_eq!(&std::fs::read(&figure).unwrap()[1..4], b"PNG");
}

#[test]
fn bad_options_are_refused_and_name_the_fix() {
    let o = Command::new(BIN)
        .args(["report", "--robust", "--spread", "1.5", "--no-figures"])
        .output()
        .unwrap();
    assert!(exits(&o, 2).contains("--spread 1.5"));
    let o = Command::new(BIN)
        .args(["report", "--robust", "--time-limit", "0", "--no-figures"])
        .output()
        .unwrap();
    assert!(exits(&o, 2).contains("--time-limit 0"));
    let o = Command::new(BIN)
        .args(["report", "--robust", "--designs", "active,robustest"])
        .arg("--no-figures")
        .output()
        .unwrap();
    let err = exits(&o, 2);
    assert!(
        err.contains("robustest") && err.contains("blind-robust"),
        "{err}"
    );
    let o = Command::new(BIN)
        .args(["report", "--spread", "0.1"])
        .output()
        .unwrap();
    assert!(exits(&o, 2).contains("--robust"));
}
