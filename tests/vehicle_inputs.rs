//! The dimensional inputs of the vehicle file determine what they physically fix
//! (issue 7, item 6): the binary on a file with halved speed and the derived
//! values left out, on a file that contradicts itself, and on a missing file.
use std::process::{Command, Output};

use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_ridesweep");
const VEHICLE: &str = include_str!("../src/vehicle/tracv-1977.toml");

/// The keys the dimensional inputs fix, as the built-in file states them.
const DERIVABLE: [&str; 7] = [
    "lift_coefficient = 0.455",
    "relative_density = 4.24",
    "tau_dynamic_s = 1.456",
    "tau_aero_s = 0.5",
    "hinge_moment_scale_ftlb = 3.0121875e6",
    "centre_of_pressure = 0.0111111111",
    "radius_of_gyration = 0.306",
];

fn without_derivable(text: &str) -> String {
    let t: Vec<&str> = text
        .lines()
        .filter(|l| !DERIVABLE.iter().any(|d| l.starts_with(d)))
        .collect();
    t.join("\n") + "\n"
}

fn run(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .output()
        .expect("the binary runs")
}

fn analyze(dir: &std::path::Path, name: &str, text: &str, suspension: &str) -> Value {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    let o = run(&[
        "analyze",
        "-s",
        suspension,
        "--json",
        "--vehicle",
        path.to_str().unwrap(),
    ]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap()
}

fn f(v: &Value, path: &[&str]) -> f64 {
    let mut x = v;
    for p in path {
        x = match p.parse::<usize>() {
            Ok(i) => &x[i],
            Err(_) => &x[*p],
        };
    }
    x.as_f64()
        .unwrap_or_else(|| panic!("{path:?} is not a number in {v}"))
}

#[test]
fn halved_speed_with_derived_values_omitted_scales_the_output() {
    let dir = tempfile::tempdir().unwrap();
    let base = without_derivable(VEHICLE);
    let slow = base.replace("speed_fps = 300.0", "speed_fps = 150.0");
    assert_ne!(slow, base);
    for s in ["rigid", "passive", "active"] {
        let a = analyze(dir.path(), "fast.toml", &base, s);
        let b = analyze(dir.path(), "slow.toml", &slow, s);
        assert_ne!(a, b, "{s}: halving the speed changed nothing");
        // τ_D = (c/U)(2μ)^½ doubles; μ does not change.
        let pa = f(&a, &["modes", "0", "period_s"]);
        let pb = f(&b, &["modes", "0", "period_s"]);
        if s != "passive" {
            // Rigid and active: the nondimensional system does not depend on U
            // (the LQR weights are nondimensional), so periods scale with τ_D.
            assert!((pb / pa - 2.0).abs() < 1e-9, "{s}: period {pa} → {pb}");
        } else {
            // Passive: the winglet hinge moments h_m ∝ U² change the modes too.
            assert!((pb / pa - 2.0).abs() > 1e-6, "{s}: period {pa} → {pb}");
        }
    }
    // Rigid: accelerations in g are h̄''/C_L0 with C_L0 ∝ 1/U², so a quarter;
    // gaps (h̄·c) are unchanged.
    let a = analyze(dir.path(), "fast.toml", &base, "rigid");
    let b = analyze(dir.path(), "slow.toml", &slow, "rigid");
    let (ga, gb) = (
        f(&a, &["rms", "accel_g", "cg"]),
        f(&b, &["rms", "accel_g", "cg"]),
    );
    assert!((gb / ga - 0.25).abs() < 1e-9, "accel {ga} → {gb}");
    let (la, lb) = (
        f(&a, &["rms", "gap_in", "le"]),
        f(&b, &["rms", "gap_in", "le"]),
    );
    assert!((lb / la - 1.0).abs() < 1e-9, "gap {la} → {lb}");
}

#[test]
fn omitted_values_derived_for_the_builtin_vehicle_reproduce_its_output() {
    let dir = tempfile::tempdir().unwrap();
    let stated = analyze(dir.path(), "stated.toml", VEHICLE, "rigid");
    let derived = analyze(
        dir.path(),
        "derived.toml",
        &without_derivable(VEHICLE),
        "rigid",
    );
    for path in [
        &["modes", "0", "period_s"][..],
        &["modes", "1", "period_s"],
        &["rms", "accel_g", "cg"],
        &["rms", "gap_in", "te"],
    ] {
        let (s, d) = (f(&stated, path), f(&derived, path));
        assert!(
            ((d - s) / s).abs() < 0.005,
            "{path:?}: stated {s}, derived {d}"
        );
    }
}

#[test]
fn a_contradiction_is_refused_with_both_numbers() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.toml");
    std::fs::write(
        &path,
        VEHICLE.replace("speed_fps = 300.0", "speed_fps = 150.0"),
    )
    .unwrap();
    let o = run(&[
        "analyze",
        "-s",
        "rigid",
        "--vehicle",
        path.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    for want in [
        "`flight.tau_aero_s` = 0.5",
        "gives 1.000000",
        "`flight.speed_fps`",
        "`geometry.chord_ft`",
    ] {
        assert!(e.contains(want), "{want:?} missing: {e}");
    }
}

#[test]
fn a_missing_vehicle_file_is_bad_input() {
    for cmd in [
        &["analyze", "-s", "rigid"][..],
        &["margins"],
        &["report", "--no-figures"],
    ] {
        let mut args = cmd.to_vec();
        args.extend(["--vehicle", "/nonexistent/dir/v.toml"]);
        let o = run(&args);
        assert_eq!(o.status.code(), Some(2), "{cmd:?}");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains("/nonexistent/dir/v.toml"), "{e}");
    }
}
