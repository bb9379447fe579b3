//! The real binary on good and bad input: exit codes, messages that name what to
//! fix, and the JSON shapes the issues fix. Every exit code of the README's
//! table is produced here: 0, 1 (I/O), 2 (bad input), 3 (numerical), 4
//! (device), 130 (Ctrl-C).
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::cli::SMALL_SWEEP as SMALL;

const BIN: &str = env!("CARGO_BIN_EXE_ridesweep");
const VEHICLE: &str = include_str!("../src/vehicle/tracv-1977.toml");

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
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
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
            "src/vehicle/tracv-1977.toml differs from {}",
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
        "src/vehicle/tracv-1977.toml",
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
    for k in [
        "natural_frequency_rad_s",
        "natural_frequency_hz",
        "damped_frequency_hz",
        "damping_ratio",
        "period_s",
        "ratio_mag",
        "ratio_deg",
    ] {
        assert!(m[k].is_number(), "modes[0].{k}");
    }
    assert!(m["eigenvalue"]["re"].is_number() && m["eigenvalue"]["im"].is_number());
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
    let paper: toml::Table = include_str!("../src/study/paper-values.toml")
        .parse()
        .unwrap();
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

/// Write a sweep file into `dir` and return its path.
/// `ridesweep sweep FILE --out DIR/o ARGS…`: the run and its output directory.
fn sweep_in(dir: &Path, file: &str, args: &[&str]) -> (Output, std::path::PathBuf) {
    let out = dir.join("o");
    let mut all = vec!["sweep", file];
    all.extend_from_slice(args);
    all.extend(["--out", out.to_str().unwrap()]);
    (run(&all), out)
}

fn sweep_file(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

#[test]
fn missing_input_files_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let (o, out) = sweep_in(dir.path(), "/nonexistent/s.toml", &["--backend", "cpu"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    // A sweep file naming a missing vehicle file.
    let s = sweep_file(
        dir.path(),
        "v.toml",
        &SMALL.replace(
            "suspension = \"active\"",
            "suspension = \"active\"\nvehicle = \"/nonexistent/v.toml\"",
        ),
    );
    let o = run(&[
        "sweep",
        &s,
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(!out.exists(), "nothing is written for bad input");
}

#[test]
fn too_many_stations_are_refused_at_plan_time() {
    // Seven stations + two gaps = nine output rows, more than MAX_OUTPUTS = 8.
    let dir = tempfile::tempdir().unwrap();
    let s = sweep_file(
        dir.path(),
        "seven.toml",
        &SMALL.replace(
            "ride = false",
            "ride = true\nstations = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6]",
        ),
    );
    let out = dir.path().join("o");
    for backend in ["cpu", "auto"] {
        let o = run(&[
            "sweep",
            &s,
            "--backend",
            backend,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(2), "{backend}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(
            e.contains("metrics.stations") && e.contains("at most 6 stations"),
            "{e}"
        );
        assert!(!out.exists(), "no output directory and no checkpoint");
    }
    // Six stations run.
    let s6 = sweep_file(
        dir.path(),
        "six.toml",
        &SMALL.replace(
            "ride = false",
            "ride = true\nstations = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]",
        ),
    );
    let o = run(&[
        "sweep",
        &s6,
        "--backend",
        "cpu",
        "--no-maps",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn an_adapter_index_that_does_not_exist_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let s = sweep_file(dir.path(), "s.toml", SMALL);
    let (o, out) = sweep_in(dir.path(), &s, &["--adapter", "7"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("--adapter 7") && e.contains("adapter"), "{e}");
    assert!(
        e.contains("the adapters") || e.contains("there is no adapter"),
        "names what there is: {e}"
    );
    assert!(!out.join("checkpoint").exists());
}

#[test]
fn bench_refuses_zero_points() {
    let o = run(&["bench", "--points", "0", "--cpu-only"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(!String::from_utf8_lossy(&o.stdout).contains("NaN"));
}

#[test]
fn verify_on_the_cpu_backend_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let s = sweep_file(dir.path(), "s.toml", SMALL);
    let (o, out) = sweep_in(dir.path(), &s, &["--backend", "cpu", "--verify", "5"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("no independent path"), "{}", stderr(&o));
    assert!(!out.exists());
}

#[test]
fn unwritable_output_exits_1() {
    let dir = tempfile::tempdir().unwrap();
    let s = sweep_file(dir.path(), "s.toml", SMALL);
    let file = dir.path().join("a-file");
    std::fs::write(&file, "").unwrap();
    let out = file.join("o");
    let o = run(&[
        "sweep",
        &s,
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
}

#[test]
fn an_unstable_nominal_design_exits_3() {
    // Margins need a stable nominal design; the rigid vehicle with negative
    // heave stiffness (C_L_h > 0) is not one.
    let dir = tempfile::tempdir().unwrap();
    let o = run(&[
        "margins",
        "-s",
        "rigid",
        "--vehicle",
        &unstable_vehicle(dir.path()),
    ]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    assert!(stderr(&o).contains("unstable"), "{}", stderr(&o));
}

const UNSTABLE_FROM: &str = "CL_h = -192.81733053";
const UNSTABLE_TO: &str = "CL_h = 192.81733053";

/// The TRACV with negative heave stiffness: its rigid suspension is unstable.
fn unstable_vehicle(dir: &Path) -> String {
    let p = dir.join("unstable-vehicle.toml");
    std::fs::write(&p, VEHICLE.replace(UNSTABLE_FROM, UNSTABLE_TO)).unwrap();
    p.display().to_string()
}

#[test]
fn no_gpu_when_the_gpu_is_required_exits_4() {
    let dir = tempfile::tempdir().unwrap();
    let s = sweep_file(dir.path(), "s.toml", SMALL);
    let out = dir.path().join("o");
    let o = Command::new(BIN)
        .args([
            "sweep",
            &s,
            "--backend",
            "gpu",
            "--out",
            out.to_str().unwrap(),
        ])
        .env("WGPU_ADAPTER_NAME", "no-such-adapter-anywhere")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    assert!(stderr(&o).contains("no GPU adapter"), "{}", stderr(&o));
}

#[test]
fn ctrl_c_exits_130_after_writing_partial_outputs() {
    let dir = tempfile::tempdir().unwrap();
    // 65536 ride points in chunks of 1024: long enough to interrupt.
    let s = sweep_file(
        dir.path(),
        "big.toml",
        r#"
title = "interrupt"
suspension = "active"
[[axis]]
param = "path.h_r"
scale = [0.0, 2.0]
steps = 256
[[axis]]
param = "path.th_r"
scale = [0.0, 2.0]
steps = 256
"#,
    );
    let out = dir.path().join("o");
    let mut child = Command::new(BIN)
        .args([
            "sweep",
            &s,
            "--backend",
            "cpu",
            "--chunk-points",
            "1024",
            "--out",
            out.to_str().unwrap(),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The banner is printed after the Ctrl-C handler is installed; then wait
    // for a stored chunk.
    let mut err = BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    err.read_line(&mut line).unwrap();
    assert!(line.contains("65536 points"), "{line}");
    let stored = || {
        std::fs::read_dir(out.join("checkpoint")).map_or(0, |d| {
            d.filter(|e| {
                let n = e.as_ref().unwrap().file_name();
                let n = n.to_string_lossy();
                n.starts_with("chunk-") && n.ends_with(".bin")
            })
            .count()
        })
    };
    let start = Instant::now();
    while stored() < 2 {
        assert!(start.elapsed() < Duration::from_secs(300), "no progress");
        std::thread::sleep(Duration::from_millis(5));
    }
    // SAFETY: sending SIGINT to the child this test started.
    assert_eq!(
        unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) },
        0
    );
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut err, &mut rest).unwrap();
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "{rest}");
    assert!(rest.contains("interrupted"), "{rest}");
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["interrupted"], true);
    let evaluated = summary["evaluated"].as_u64().unwrap();
    assert!(evaluated > 0 && evaluated < 65536, "{evaluated}");
    let csv = std::fs::read_to_string(out.join("points.csv")).unwrap();
    assert_eq!(csv.lines().count() as u64, evaluated + 1);
    assert!(out.join("checkpoint").join("manifest.json").exists());
}

/// Parse a CSV file into its header and rows of fields.
fn csv_file(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_string)
        .collect();
    let rows = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    (header, rows)
}

fn value(field: &str) -> f64 {
    if field.is_empty() {
        f64::NAN
    } else {
        field.parse().unwrap()
    }
}

#[test]
fn three_axis_maps_hold_the_worst_value_of_each_cell() {
    let dir = tempfile::tempdir().unwrap();
    let s = sweep_file(
        dir.path(),
        "three.toml",
        r#"
title = "three axes"
suspension = "active"
[[axis]]
param = "path.h_r"
scale = [0.0, 2.0]
steps = 5
[[axis]]
param = "path.th_r"
scale = [0.0, 2.0]
steps = 4
[[axis]]
param = "derivatives.CL_h"
scale = [0.6, 1.4]
steps = 3
[metrics]
ride = true
stations = ["cg"]
"#,
    );
    let (o, out) = sweep_in(dir.path(), &s, &["--backend", "cpu"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (header, points) = csv_file(&out.join("points.csv"));
    assert_eq!(points.len(), 60);
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let cells = 5 * 4;
    let max = |a: f64, b: f64| a.max(b);
    let min = |a: f64, b: f64| a.min(b);
    // (metric, the worse of two present values, the CSV's words)
    type Worse<'a> = &'a dyn Fn(f64, f64) -> f64;
    let cases: [(&str, Worse, &str); 4] = [
        ("spectral_abscissa", &max, "worst (max)"),
        ("min_damping", &min, "worst (min)"),
        ("rms_accel_g_cg", &max, "worst (max)"),
        ("iso_margin_cg", &max, "worst (max)"),
    ];
    for (metric, worse, words) in cases {
        let k = col(metric);
        let mut expected = vec![f64::NAN; cells];
        for (i, row) in points.iter().enumerate() {
            let v = value(&row[k]);
            let c = i % cells;
            if !v.is_nan() {
                expected[c] = if expected[c].is_nan() {
                    v
                } else {
                    worse(expected[c], v)
                };
            }
        }
        // The map's CSV uses the points file's column names and holds the
        // quantity itself (not the log10 it is drawn in), and says how the
        // cells were reduced.
        let (mh, map) = csv_file(&out.join(format!("{metric}.csv")));
        assert_eq!(
            mh,
            ["path.h_r", "path.th_r", metric, "reduced_over"],
            "{metric}"
        );
        assert_eq!(map.len(), cells);
        for (c, row) in map.iter().enumerate() {
            // Cell c is point c's (h_r, th_r) on the first two axes.
            assert_eq!(row[0], points[c][0], "{metric} cell {c} x");
            assert_eq!(row[1], points[c][1], "{metric} cell {c} y");
            assert!(
                row[3].contains(&format!("{words} over steps of axes 3..3")),
                "{metric}: {}",
                row[3]
            );
            let want = expected[c];
            let got = value(&row[2]);
            let same = (got.is_nan() && want.is_nan())
                || (got - want).abs() <= 1e-12 * want.abs().max(1e-300);
            assert!(same, "{metric} cell {c}: map {got}, points.csv {want}");
        }
    }
    // The stable fraction per cell.
    let st = col("stable");
    let (fh, map) = csv_file(&out.join("stable_fraction.csv"));
    assert_eq!(fh[2], "stable_fraction", "{fh:?}");
    assert!(
        map[0][3].contains("fraction stable over steps"),
        "{:?}",
        map[0]
    );
    let mut some_partial = false;
    for (c, row) in map.iter().enumerate() {
        let stable = (0..3)
            .filter(|j| value(&points[c + j * cells][st]) == 1.0)
            .count();
        let f = value(&row[2]);
        assert!(
            (f - stable as f64 / 3.0).abs() < 1e-12,
            "cell {c}: {f} vs {stable}/3"
        );
        some_partial |= stable == 1 || stable == 2;
    }
    assert!(
        some_partial,
        "the grid is chosen so that some cell is partly stable"
    );
    // min_damping's worst is the minimum: somewhere it differs from the maximum.
    let k = col("min_damping");
    let (_, map) = csv_file(&out.join("min_damping.csv"));
    let differs = (0..cells).any(|c| {
        let best = (0..3)
            .map(|j| value(&points[c + j * cells][k]))
            .filter(|v| !v.is_nan())
            .fold(f64::NEG_INFINITY, f64::max);
        value(&map[c][2]) < best
    });
    assert!(differs, "the grid is chosen so that min and max differ");
}

#[test]
fn the_worst_point_ignores_absent_values() {
    // One QR iteration: no point converges, so no point has a spectral abscissa.
    let dir = tempfile::tempdir().unwrap();
    let s = sweep_file(
        dir.path(),
        "unconverged.toml",
        &SMALL.replace("ride = false", "ride = false\nmax_qr_iterations = 1"),
    );
    let (o, out) = sweep_in(dir.path(), &s, &["--backend", "cpu", "--no-maps"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    let evaluated = v["evaluated"].as_u64().unwrap();
    if v["unconverged"].as_u64().unwrap() == evaluated {
        assert!(v["worst_point"].is_null(), "{v}");
        assert!(
            v["worst_point_absent"]
                .as_str()
                .unwrap()
                .contains("unconverged"),
            "{v}"
        );
        assert!(String::from_utf8_lossy(&o.stdout).contains("worst point: none"));
    } else {
        let a = v["worst_point"]["spectral_abscissa"].as_f64();
        assert!(a.is_some_and(f64::is_finite), "{v}");
    }
}

#[test]
fn verify_on_the_gpu_passes_and_writes_its_section() {
    // Exit 0 with every point within the tolerances of src/sweep/outputs/summary.rs;
    // needs a Vulkan adapter (skipped without one unless RIDESWEEP_REQUIRE_GPU=1).
    let dir = tempfile::tempdir().unwrap();
    let s = sweep_file(
        dir.path(),
        "v.toml",
        &SMALL.replace("ride = false", "ride = true\nstations = [\"cg\"]"),
    );
    let (o, out) = sweep_in(
        dir.path(),
        &s,
        &[
            "--backend",
            "gpu",
            "--precision",
            "f32",
            "--verify",
            "12",
            "--no-maps",
        ],
    );
    if o.status.code() == Some(4) && stderr(&o).contains("no GPU adapter") {
        assert_ne!(
            std::env::var("RIDESWEEP_REQUIRE_GPU").as_deref(),
            Ok("1"),
            "RIDESWEEP_REQUIRE_GPU=1 but no adapter: {}",
            stderr(&o)
        );
        use std::io::Write;
        let _ = writeln!(std::io::stderr(), "SKIPPED: no Vulkan adapter");
        return;
    }
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    let ver = &v["verify"];
    assert_eq!(ver["passed"], true, "{ver}");
    assert_eq!(ver["failures"], 0);
    assert_eq!(ver["precision"], "f32");
    assert!(ver["first_failures"].as_array().unwrap().is_empty());
    let cols: Vec<&str> = ver["columns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["column"].as_str().unwrap())
        .collect();
    for c in [
        "spectral_abscissa",
        "min_damping",
        "rms_accel_g_cg",
        "peak_freq_hz_cg",
    ] {
        assert!(cols.contains(&c), "{c} is compared: {cols:?}");
    }
    assert!(ver["tolerances"].as_array().unwrap().len() >= 5);
}

/// `--backend auto` never runs on a software renderer when the CPU path is
/// there: on a host whose best adapter is llvmpipe (CI) it runs the CPU path
/// and says why in one note; with a hardware adapter it takes the GPU. Mesa's
/// XDG_RUNTIME_DIR warning never reaches the user, even with the variable unset.
#[test]
fn auto_prefers_the_cpu_path_to_a_software_adapter() {
    use ridesweep::eval::gpu::device::{AdapterSelection, GpuContext};
    let software = match GpuContext::new(AdapterSelection::Default) {
        Ok(ctx) => ctx.is_software(),
        Err(e) => {
            if std::env::var("RIDESWEEP_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("RIDESWEEP_REQUIRE_GPU=1 but no adapter: {e}");
            }
            eprintln!("SKIPPED: no adapter ({e})");
            return;
        }
    };
    let dir = tempfile::tempdir().unwrap();
    let sweep = sweep_file(dir.path(), "auto.toml", SMALL);
    for backend in [None, Some("gpu")] {
        let mut args = vec!["sweep", sweep.as_str(), "--out", "out", "--no-maps"];
        if let Some(b) = backend {
            args.extend(["--backend", b]);
        }
        let o = Command::new(BIN)
            .args(&args)
            .current_dir(dir.path())
            .env_remove("XDG_RUNTIME_DIR")
            .output()
            .unwrap();
        let err = stderr(&o);
        assert!(o.status.success(), "{err}");
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(!err.contains("XDG_RUNTIME_DIR"), "{err}");
        let on_cpu = out.contains("on cpu [");
        match backend {
            None if software => {
                assert!(on_cpu, "{out}");
                assert_eq!(err.matches("software renderer").count(), 1, "{err}");
            }
            _ => assert!(!on_cpu && out.contains("on gpu ["), "{backend:?}: {out}"),
        }
    }
}

/// Units travel with the data: `columns.json` (and summary.json's `columns`)
/// name every column of points.csv in order with its unit, and summary.json's
/// `files` lists every file of the output directory but itself, relative to it.
#[test]
fn columns_json_and_the_file_list_describe_the_output_directory() {
    let dir = tempfile::tempdir().unwrap();
    let qc = format!(
        "{}/sweeps/quarter-car-spring-damper.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let (o, out) = sweep_in(dir.path(), &qc, &["--backend", "cpu"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let read = |f: &str| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(out.join(f)).unwrap()).unwrap()
    };
    let columns = read("columns.json")["columns"].clone();
    let summary = read("summary.json");
    assert_eq!(summary["columns"], columns);
    let header = std::fs::read_to_string(out.join("points.csv")).unwrap();
    let header: Vec<&str> = header.lines().next().unwrap().split(',').collect();
    let names: Vec<&str> = columns
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, header);
    let unit = |n: &str| {
        columns
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["name"] == n)
            .unwrap()["unit"]
            .clone()
    };
    assert_eq!(unit("rms_body_accel"), "m/s^2");
    assert_eq!(unit("rms_travel"), "m");
    assert_eq!(unit("spectral_abscissa"), "1/s");
    assert_eq!(unit("peak_freq_hz_body_accel"), "Hz");
    let mut listed: Vec<String> = summary["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_str().unwrap().to_string())
        .collect();
    let mut present: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap())
        .filter(|e| e.file_type().unwrap().is_file())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n != "summary.json")
        .collect();
    listed.sort();
    present.sort();
    assert_eq!(listed, present);
}
