//! `sweep --shard K/N` + `merge` reproduce a single run byte for byte (a small
//! ride-metric grid and a small Monte Carlo plan, CPU backend; and on the GPU,
//! `--adapter all`), and `merge` refuses what cannot be joined.
//!
//! The single run and the merge write to directories of the same relative name
//! (`out`, under different working directories) from the same absolute sweep
//! file path, so even the paths inside summary.json agree; only the timing keys
//! (`elapsed_s`, `points_per_s`, `adapter`) may differ.
mod common;

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::cli::{assert_same_outputs, ok, run_in, stderr, BIN};

const GRID: &str = r#"
title = "shard test grid"
suspension = "active"
[[axis]]
param = "path.h_r"
scale = [0.0, 2.0]
steps = 32
[[axis]]
param = "path.th_r"
scale = [0.0, 2.0]
steps = 24
[metrics]
ride = true
"#;

const MONTE_CARLO: &str = r#"
title = "shard test Monte Carlo"
suspension = "active"
[samples]
count = 3000
seed = 11
[[samples.param]]
param = "derivatives.CL_h"
normal = 0.3
[[samples.param]]
param = "derivatives.CM_theta"
uniform = [0.5, 1.5]
[metrics]
ride = false
eigenvalues = true
[output]
format = "both"
"#;

struct Fixture {
    _tmp: tempfile::TempDir,
    root: PathBuf,
    sweep: String,
}

fn fixture(text: &str) -> Fixture {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().to_path_buf();
    let sweep = root.join("plan.toml");
    fs::write(&sweep, text).unwrap();
    Fixture {
        sweep: sweep.display().to_string(),
        root,
        _tmp: tmp,
    }
}

/// Run shards 1..=n (each in its own working directory `w<k>`, output `s`).
fn run_shards(f: &Fixture, n: u32, extra: &[&str]) -> Vec<PathBuf> {
    (1..=n)
        .map(|k| {
            let wd = f.root.join(format!("w{k}"));
            let shard = format!("{k}/{n}");
            let mut args = vec!["sweep", &f.sweep, "--out", "s", "--shard", &shard];
            args.extend_from_slice(extra);
            ok(&run_in(&wd, &args));
            wd.join("s")
        })
        .collect()
}

fn merge(f: &Fixture, dirs: &[PathBuf]) -> Output {
    let mut args = vec!["merge".to_string()];
    args.extend(dirs.iter().map(|d| d.display().to_string()));
    args.extend(["--out".into(), "out".into()]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    run_in(&f.root.join("merged"), &args)
}

fn check_shards_equal_single_run(text: &str, chunk: &str, extra: &[&str]) {
    let f = fixture(text);
    let mut single = vec!["sweep", f.sweep.as_str(), "--out", "out"];
    single.extend_from_slice(extra);
    ok(&run_in(&f.root.join("single"), &single));

    let mut shard_args = vec!["--chunk-points", chunk];
    shard_args.extend_from_slice(extra);
    let shards = run_shards(&f, 4, &shard_args);
    // Every shard holds chunks (the test would prove little otherwise).
    for s in &shards {
        let p: serde_json::Value =
            serde_json::from_slice(&fs::read(s.join("checkpoint/progress.json")).unwrap()).unwrap();
        let n = p["chunks_done"].as_u64().unwrap();
        assert!(n >= 2, "{} holds {n} chunks", s.display());
    }
    // In any order.
    let mut order = shards.clone();
    order.reverse();
    ok(&merge(&f, &order));
    assert_same_outputs(&f.root.join("single/out"), &f.root.join("merged/out"));
    let s: serde_json::Value =
        serde_json::from_slice(&fs::read(f.root.join("merged/out/summary.json")).unwrap()).unwrap();
    assert_eq!(s["interrupted"], false);
    // The shards are left as they were.
    for s in &shards {
        assert!(s.join("checkpoint/manifest.json").exists());
    }
}

/// Reductions only: the shards' states merge to the single run's state.
#[test]
fn four_reductions_only_monte_carlo_shards_merge_to_the_single_run() {
    let text = MONTE_CARLO.replace("format = \"both\"", "points = false");
    assert!(text.contains("points = false"));
    check_shards_equal_single_run(&text, "300", &["--backend", "cpu"]);
}

#[test]
fn four_grid_shards_merge_to_the_single_run() {
    check_shards_equal_single_run(GRID, "96", &["--backend", "cpu"]);
}

#[test]
fn four_monte_carlo_shards_merge_to_the_single_run() {
    // Chunks of 300 do not align with the sample blocks: the samples still agree.
    check_shards_equal_single_run(MONTE_CARLO, "300", &["--backend", "cpu"]);
}

#[test]
fn adapter_all_and_gpu_shards_equal_a_single_gpu_run() {
    // Needs a Vulkan adapter (lavapipe will do): skipped visibly without one,
    // a failure when RIDESWEEP_REQUIRE_GPU=1 (CI).
    if common::context("shards").is_none() {
        return;
    }
    let f = fixture(&GRID.replace("steps = 24", "steps = 8"));
    let gpu = |wd: &str, args: &[&str]| {
        let mut all = vec!["sweep", f.sweep.as_str(), "--backend", "gpu"];
        all.extend_from_slice(args);
        let o = Command::new(BIN)
            .args(&all)
            .env("WGPU_BACKEND", "vulkan")
            .current_dir({
                let d = f.root.join(wd);
                fs::create_dir_all(&d).unwrap();
                d
            })
            .output()
            .unwrap();
        ok(&o);
    };
    gpu("single", &["--out", "out"]);
    gpu(
        "all",
        &["--out", "out", "--adapter", "all", "--chunk-points", "50"],
    );
    assert_same_outputs(&f.root.join("single/out"), &f.root.join("all/out"));
    let all: serde_json::Value =
        serde_json::from_slice(&fs::read(f.root.join("all/out/summary.json")).unwrap()).unwrap();
    assert_eq!(all["backend"], "gpu");

    for k in 1..=2 {
        gpu(
            &format!("w{k}"),
            &[
                "--out",
                "s",
                "--shard",
                &format!("{k}/2"),
                "--chunk-points",
                "64",
            ],
        );
    }
    ok(&merge(&f, &[f.root.join("w1/s"), f.root.join("w2/s")]));
    assert_same_outputs(&f.root.join("single/out"), &f.root.join("merged/out"));
}

#[test]
fn merge_refuses_what_cannot_be_joined() {
    let f = fixture(GRID);
    let shards = run_shards(&f, 4, &["--backend", "cpu", "--chunk-points", "200"]);
    let refused = |dirs: &[PathBuf], needle: &str| {
        let o = merge(&f, dirs);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(
            stderr(&o).contains(needle),
            "wanted `{needle}` in: {}",
            stderr(&o)
        );
        assert!(!f.root.join("merged/out/points.csv").exists());
    };
    refused(&shards[..3], "missing");
    refused(&shards[..3], "4/4");
    let dup = [&shards[..], &shards[1..2]].concat();
    refused(&dup, "given twice");
    refused(std::slice::from_ref(&f.root), "holds no shard");

    // One CPU shard `shard` of `sweep` with `chunk` points per chunk, computed in
    // `root/wd`, put in place of shard 2/4 of the good set.
    let replace_second = |root: &Path, sweep: &str, wd: &str, shard: &str, chunk: &str| {
        ok(&run_in(
            &root.join(wd),
            &[
                "sweep",
                sweep,
                "--out",
                "s",
                "--shard",
                shard,
                "--backend",
                "cpu",
                "--chunk-points",
                chunk,
            ],
        ));
        let mut mixed = shards.clone();
        mixed[1] = root.join(wd).join("s");
        mixed
    };
    // A shard of another plan.
    let other = fixture(&GRID.replace("steps = 32", "steps = 31"));
    let mixed = replace_second(&other.root, &other.sweep, "w", "2/4", "200");
    refused(&mixed, "different sweep file");
    // Another chunk size.
    let mixed = replace_second(&f.root, &f.sweep, "w9", "2/4", "100");
    refused(&mixed, "chunks of 100 points, not 200");
    // Another backend would be refused the same way; another N:
    let mixed = replace_second(&f.root, &f.sweep, "w8", "2/3", "200");
    refused(&mixed, "different numbers of shards");

    // An incomplete shard (a chunk lost).
    let ck = shards[2].join("checkpoint");
    let chunk = fs::read_dir(&ck)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("chunk-")
        })
        .unwrap();
    let bytes = fs::read(&chunk).unwrap();
    fs::remove_file(&chunk).unwrap();
    refused(&shards, "incomplete");
    // A damaged chunk (truncated) is named.
    fs::write(&chunk, &bytes[..bytes.len() / 2]).unwrap();
    refused(&shards, chunk.file_name().unwrap().to_str().unwrap());
    // Restored, the merge works.
    fs::write(&chunk, &bytes).unwrap();
    ok(&merge(&f, &shards));
}

#[test]
fn bad_shard_arguments_exit_2() {
    let f = fixture(GRID);
    for bad in ["0/4", "5/4", "1/0", "x/4", "4", "-1/4", ""] {
        let arg = format!("--shard={bad}");
        let o = run_in(
            &f.root,
            &["sweep", &f.sweep, "--backend", "cpu", "--out", "o", &arg],
        );
        assert_eq!(o.status.code(), Some(2), "--shard {bad}: {}", stderr(&o));
        assert!(stderr(&o).contains("K/N"), "{}", stderr(&o));
        assert!(!f.root.join("o").exists(), "nothing is written");
    }
    let o = run_in(
        &f.root,
        &[
            "sweep",
            &f.sweep,
            "--backend",
            "cpu",
            "--out",
            "o",
            "--shard",
            "1/2",
            "--verify",
            "5",
        ],
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("merge"), "{}", stderr(&o));
    let o = run_in(
        &f.root,
        &[
            "sweep",
            &f.sweep,
            "--backend",
            "cpu",
            "--out",
            "o",
            "--adapter",
            "some",
        ],
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let o = run_in(
        &f.root,
        &[
            "sweep",
            &f.sweep,
            "--backend",
            "cpu",
            "--out",
            "o",
            "--chunk-points",
            "0",
        ],
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}

#[test]
fn more_shards_than_chunks_still_merge() {
    let f = fixture(GRID);
    // 768 points in chunks of 300: 3 chunks over 5 shards, two of them empty.
    let shards = run_shards(&f, 5, &["--backend", "cpu", "--chunk-points", "300"]);
    ok(&merge(&f, &shards));
    ok(&run_in(
        &f.root.join("single"),
        &["sweep", &f.sweep, "--backend", "cpu", "--out", "out"],
    ));
    assert_same_outputs(&f.root.join("single/out"), &f.root.join("merged/out"));
}
