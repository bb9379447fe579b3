//! The real binary on good and bad input: exit codes, messages that name what to
//! fix, and the JSON shapes the issues fix.
use std::path::Path;
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_ridesweep");
const VEHICLE: &str = include_str!("../src/model/tracv-1977.toml");

fn run(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .output()
        .expect("the binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn bad_vehicle(dir: &Path, name: &str, text: &str) -> Output {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    run(&[
        "analyze",
        "--suspension",
        "rigid",
        "--vehicle",
        path.to_str().unwrap(),
    ])
}

fn line_of(text: &str, needle: &str) -> usize {
    text.lines().position(|l| l.contains(needle)).unwrap() + 1
}

#[test]
fn bad_vehicle_files_exit_2_naming_key_and_line() {
    let dir = tempfile::tempdir().unwrap();
    // Unknown key.
    let t = VEHICLE.replace("[flight]\n", "[flight]\nspeed_kts = 1.0\n");
    let o = bad_vehicle(dir.path(), "unknown.toml", &t);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(
        e.contains("speed_kts") && e.contains(&format!("line {}", line_of(&t, "speed_kts"))),
        "{e}"
    );
    // Wrong type.
    let t = VEHICLE.replace("chord_ft = 150.0", "chord_ft = \"long\"");
    let o = bad_vehicle(dir.path(), "type.toml", &t);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(
        e.contains("chord_ft") || e.contains(&format!("line {}", line_of(&t, "chord_ft"))),
        "{e}"
    );
    assert!(
        e.contains(&format!("line {}", line_of(&t, "chord_ft"))),
        "{e}"
    );
    // NaN.
    let t = VEHICLE.replace("CL_theta = 62.9027231", "CL_theta = nan");
    let o = bad_vehicle(dir.path(), "nan.toml", &t);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(
        e.contains("derivatives.CL_theta") && e.contains("finite"),
        "{e}"
    );
    assert!(
        e.contains(&format!("line {}", line_of(&t, "CL_theta = nan"))),
        "{e}"
    );
    // Negative chord.
    let t = VEHICLE.replace("chord_ft = 150.0", "chord_ft = -150.0");
    let o = bad_vehicle(dir.path(), "chord.toml", &t);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(
        e.contains("geometry.chord_ft") && e.contains("greater than 0"),
        "{e}"
    );
    // A missing vehicle file is bad input, as a missing sweep file is.
    let o = run(&["analyze", "-s", "rigid", "--vehicle", "/nonexistent/v.toml"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("/nonexistent/v.toml"), "{}", stderr(&o));
}

#[test]
fn the_reference_vehicle_file_loads_as_it_is() {
    // The shipped copy must equal ../shared/reference/tracv-1977.toml where present.
    let shared = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/reference/tracv-1977.toml");
    match std::fs::read_to_string(&shared) {
        Ok(text) => assert_eq!(
            text,
            VEHICLE,
            "src/model/tracv-1977.toml differs from {}",
            shared.display()
        ),
        Err(_) => eprintln!(
            "note: {} not present; checked the built-in copy only",
            shared.display()
        ),
    }
    let o = run(&[
        "analyze",
        "-s",
        "rigid",
        "--vehicle",
        "src/model/tracv-1977.toml",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn analyze_json_has_the_fixed_shape() {
    let o = run(&["analyze", "--suspension", "active", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["suspension"], "active");
    assert_eq!(v["eigenvalues"].as_array().unwrap().len(), 6);
    assert!(v["eigenvalues"][0]["re"].is_number() && v["eigenvalues"][0]["im"].is_number());
    let m = &v["modes"][0];
    for k in ["period_s", "damping", "ratio_mag", "ratio_deg"] {
        assert!(m[k].is_number(), "modes[0].{k}");
    }
    for k in ["front", "cg", "rear"] {
        assert!(v["rms"]["accel_g"][k].as_f64().unwrap() > 0.0);
    }
    assert!(v["rms"]["gap_in"]["le"].is_number() && v["rms"]["gap_in"]["te"].is_number());
    assert!(v["rms"]["dw_rad"]["dw1"].is_number() && v["rms"]["dw_rad"]["dw2"].is_number());
    let g = v["gains"].as_array().unwrap();
    assert_eq!((g.len(), g[0].as_array().unwrap().len()), (2, 6));
    // h_r -> dw1 of the LQR design.
    assert!((g[0][2].as_f64().unwrap() + 84.97).abs() < 0.01);
}

#[test]
fn an_unstable_system_has_no_rms() {
    // Twice the designed h_r -> dw1 gain leaves negative heave stiffness.
    let gains = "-0.473,0.2232,-170,4.02,0.0567,3.817,0.0267,-0.0195,0.1263,-1.153,0.0397,-0.0848";
    let o = run(&["analyze", "-s", "active", "--gains", gains]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("no rms") && text.contains("unstable"),
        "{text}"
    );
    let o = run(&["analyze", "-s", "active", "--gains", gains, "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["rms"].is_null());
    assert!(v["rms_unavailable"]
        .as_str()
        .unwrap()
        .contains("unstable eigenvalues"));
}

#[test]
fn bad_command_line_values_exit_2() {
    let o = run(&["analyze", "-s", "hover"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("rigid, passive, active, blind"));
    let o = run(&["analyze", "-s", "passive", "--b1", "-3"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--b1"));
    let o = run(&["analyze", "-s", "rigid", "--exposure", "3h"]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn report_json_lists_every_paper_id() {
    let dir = tempfile::tempdir().unwrap();
    let o = run(&["report", "--json", "--out", dir.path().to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = v["rows"].as_array().unwrap();
    let ids: Vec<&str> = rows.iter().map(|r| r["id"].as_str().unwrap()).collect();
    let paper: toml::Table = include_str!("../src/paper-values.toml").parse().unwrap();
    let mut n = 0;
    for (group, t) in &paper {
        for key in t.as_table().unwrap().keys() {
            assert!(
                ids.contains(&format!("{group}.{key}").as_str()),
                "{group}.{key} missing"
            );
            n += 1;
        }
    }
    assert_eq!(rows.len(), n);
    let gap = rows
        .iter()
        .find(|r| r["id"] == "active.rms_gap_te_in")
        .unwrap();
    assert_eq!(gap["paper"].as_f64().unwrap(), 0.327);
    // RECONSTRUCTION.md: 0.318 in with this parameter set.
    assert_eq!((gap["computed"].as_f64().unwrap() * 1000.0).round(), 318.0);
    // The figure set: PNG + CSV for each figure.
    for fig in [
        "fig04_rigid_transient",
        "fig05_rigid_psd",
        "fig06_rigid_iso2631",
        "fig14_blind_iso2631",
        "poles_all_suspensions",
    ] {
        let png = dir.path().join(format!("{fig}.png"));
        let bytes = std::fs::read(&png).unwrap_or_else(|_| panic!("{fig}.png missing"));
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        assert!(dir.path().join(format!("{fig}.csv")).exists());
    }
}
