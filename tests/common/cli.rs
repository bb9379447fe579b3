//! Running the binary and comparing output directories, for the test
//! binaries that drive `ridesweep` as a user does (shards, resume, faults).
#![allow(dead_code)] // not every binary uses every helper
use std::fs;
use std::path::Path;
use std::process::{Command, Output};

pub const BIN: &str = env!("CARGO_BIN_EXE_ridesweep");

/// A quick sweep: a 4 × 8 grid of the TRACV active design's h_r and θ_r
/// path gains, eigen metrics only.
pub const SMALL_SWEEP: &str = r#"
title = "small"
suspension = "active"
[[axis]]
param = "path.h_r"
scale = [0.0, 2.0]
steps = 8
[[axis]]
param = "path.th_r"
scale = [0.0, 2.0]
steps = 4
[metrics]
ride = false
"#;

/// The keys of summary.json that depend on the run, not on the results.
pub const TIMING_KEYS: [&str; 3] = ["elapsed_s", "points_per_s", "adapter"];

/// Run the binary with `args` in `dir` (created if missing).
pub fn run_in(dir: &Path, args: &[&str]) -> Output {
    fs::create_dir_all(dir).unwrap();
    Command::new(BIN)
        .args(args)
        .current_dir(dir)
        .output()
        .expect("the binary runs")
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// `o` exited 0 (else fail with its exit code and stderr).
pub fn ok(o: &Output) -> &Output {
    assert!(
        o.status.success(),
        "exit {:?}\n{}",
        o.status.code(),
        stderr(o)
    );
    o
}

/// `o` exited with `code`; returns its stderr.
pub fn exits(o: &Output, code: i32) -> String {
    assert_eq!(o.status.code(), Some(code), "{}", stderr(o));
    stderr(o)
}

fn names(d: &Path) -> Vec<String> {
    let mut v: Vec<String> = fs::read_dir(d)
        .unwrap_or_else(|e| panic!("{}: {e}", d.display()))
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    v.sort();
    v
}

/// `a` and `b` hold the same files with the same bytes, except that
/// summary.json may differ in [`TIMING_KEYS`] and in the directory part of
/// the paths it lists; neither holds a checkpoint.
pub fn assert_same_outputs(a: &Path, b: &Path) {
    assert_eq!(names(a), names(b), "{} vs {}", a.display(), b.display());
    assert!(!names(b).contains(&"checkpoint".to_string()));
    for name in names(a) {
        let (x, y) = (
            fs::read(a.join(&name)).unwrap(),
            fs::read(b.join(&name)).unwrap(),
        );
        if name == "summary.json" {
            let strip = |t: &[u8]| {
                let mut v: serde_json::Value = serde_json::from_slice(t).unwrap();
                let o = v.as_object_mut().unwrap();
                for k in TIMING_KEYS {
                    o.remove(k);
                }
                if let Some(serde_json::Value::Array(files)) = o.get_mut("files") {
                    for f in files.iter_mut() {
                        let base = Path::new(f.as_str().unwrap())
                            .file_name()
                            .unwrap()
                            .to_string_lossy()
                            .into_owned();
                        *f = base.into();
                    }
                }
                v
            };
            assert_eq!(strip(&x), strip(&y), "summary.json differs beyond timing");
        } else {
            assert!(
                x == y,
                "{name} differs between {} and {}",
                a.display(),
                b.display()
            );
        }
    }
}
