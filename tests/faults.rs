//! The sweep at scale and under faults, driven as a user drives the binary:
//! reductions-only runs (`[output] points = false`) conclude exactly what a
//! run with rows concludes, and their shards, kills and resumes agree byte for
//! byte; a flipped byte or a truncated chunk or state is found by `merge`
//! (exit 2, named) and recomputed by `--resume`; a second run into a directory
//! in use refuses with the first run's pid; a full disk (RLIMIT_FSIZE) is a
//! clear error that keeps every finished chunk, and `--resume` completes the
//! run; a lost device (a real wgpu device destroyed by the fault-injection
//! hook) fails only the chunks in flight and the run resumes.
mod common;

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::cli::{assert_same_outputs, exits, ok, run_in, stderr, BIN};

/// 16384 ride-metric points: about a second on the CPU backend.
const GRID: &str = r#"
title = "faults"
suspension = "active"
[[axis]]
param = "path.h_r"
scale = [0.0, 2.0]
steps = 128
[[axis]]
param = "path.th_r"
scale = [0.0, 2.0]
steps = 32
[[axis]]
param = "derivatives.CL_h"
scale = [0.95, 1.05]
steps = 4
[metrics]
stations = ["cg"]
"#;
const CHUNK: &str = "1024";

fn reductions_only(text: &str) -> String {
    format!("{text}\n[output]\npoints = false\n")
}

/// A working directory `root/name` holding the sweep file `plan.toml`.
fn workdir(root: &Path, name: &str, text: &str) -> PathBuf {
    let d = root.join(name);
    fs::create_dir_all(&d).unwrap();
    fs::write(d.join("plan.toml"), text).unwrap();
    d
}

fn sweep(dir: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "sweep",
        "plan.toml",
        "--out",
        "out",
        "--backend",
        "cpu",
        "--chunk-points",
        CHUNK,
    ];
    args.extend_from_slice(extra);
    run_in(dir, &args)
}

fn spawn_sweep(dir: &Path, extra: &[&str]) -> Child {
    Command::new(BIN)
        .args(["sweep", "plan.toml", "--out", "out", "--backend", "cpu"])
        .args(["--chunk-points", CHUNK])
        .args(extra)
        .current_dir(dir)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("the binary starts")
}

fn chunks_done(out: &Path) -> u64 {
    fs::read(out.join("checkpoint/progress.json"))
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .and_then(|v| v["chunks_done"].as_u64())
        .unwrap_or(0)
}

/// Wait until `out` reports `n` chunks done, then SIGKILL the run.
fn kill_after(mut child: Child, out: &Path, n: u64) {
    let start = Instant::now();
    while chunks_done(out) < n {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before it could be killed"
        );
        assert!(start.elapsed() < Duration::from_secs(300), "no progress");
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
}

fn flip_byte(path: &Path, at: usize) {
    let mut b = fs::read(path).unwrap();
    let i = at.min(b.len() - 1);
    b[i] ^= 0x10;
    fs::write(path, b).unwrap();
}

fn chunk(out: &Path, c: u64) -> PathBuf {
    out.join(format!("checkpoint/chunk-{c:010}.bin"))
}

fn summary(out: &Path) -> serde_json::Value {
    serde_json::from_slice(&fs::read(out.join("summary.json")).unwrap()).unwrap()
}

#[test]
fn reductions_only_runs_conclude_what_rows_runs_do_in_any_split() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let rows = workdir(root, "rows", GRID);
    ok(&sweep(&rows, &[]));
    let red_text = reductions_only(GRID);
    let single = workdir(root, "single", &red_text);
    let o = sweep(&single, &[]);
    ok(&o);
    assert!(String::from_utf8_lossy(&o.stdout).contains("no per-point rows"));

    // The same maps, and the same summary but for the points file.
    let out = single.join("out");
    assert!(!out.join("points.csv").exists() && !out.join("points.npy").exists());
    for e in fs::read_dir(&out).unwrap() {
        let name = e.unwrap().file_name().into_string().unwrap();
        if name != "summary.json" {
            let a = fs::read(rows.join("out").join(&name)).unwrap();
            assert!(a == fs::read(out.join(&name)).unwrap(), "{name} differs");
        }
    }
    let strip = |mut v: serde_json::Value| {
        let o = v.as_object_mut().unwrap();
        for k in ["elapsed_s", "points_per_s", "adapter", "files"] {
            o.remove(k);
        }
        v
    };
    assert_eq!(strip(summary(&rows.join("out"))), strip(summary(&out)));
    assert_eq!(summary(&out)["evaluated"], 16384);

    // Shards merged, in any order.
    let mut dirs = Vec::new();
    for k in 1..=3 {
        let d = workdir(root, &format!("w{k}"), &red_text);
        ok(&sweep(&d, &["--shard", &format!("{k}/3")]));
        assert!(d.join("out/checkpoint/reduction.bin").exists());
        assert!(!chunk(&d.join("out"), 0).exists(), "no rows are stored");
        dirs.push(d.join("out").display().to_string());
    }
    let merged = root.join("merged");
    let args = ["merge", &dirs[2], &dirs[0], &dirs[1], "--out", "out"];
    ok(&run_in(&merged, &args));
    assert_same_outputs(&out, &merged.join("out"));

    // Killed twice, then resumed.
    let killed = workdir(root, "killed", &red_text);
    kill_after(spawn_sweep(&killed, &[]), &killed.join("out"), 3);
    assert!(killed.join("out/checkpoint/reduction.bin").exists());
    kill_after(
        spawn_sweep(&killed, &["--resume"]),
        &killed.join("out"),
        chunks_done(&killed.join("out")) + 3,
    );
    ok(&sweep(&killed, &["--resume"]));
    assert_same_outputs(&out, &killed.join("out"));
}

#[test]
fn damaged_chunks_and_states_are_refused_by_merge_and_recomputed_by_resume() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    for (name, text) in [("rows", GRID.to_string()), ("red", reductions_only(GRID))] {
        let single = workdir(root, &format!("{name}-single"), &text);
        ok(&sweep(&single, &[]));
        let mut dirs = Vec::new();
        for k in 1..=2 {
            let d = workdir(root, &format!("{name}-w{k}"), &text);
            ok(&sweep(&d, &["--shard", &format!("{k}/2")]));
            dirs.push(d);
        }
        let s1 = dirs[0].join("out");
        let merge = |to: &str| {
            let d: Vec<String> = dirs
                .iter()
                .map(|d| d.join("out").display().to_string())
                .collect();
            run_in(&root.join(to), &["merge", &d[0], &d[1], "--out", "out"])
        };
        let resume = [
            "sweep",
            "plan.toml",
            "--out",
            "out",
            "--backend",
            "cpu",
            "--shard",
            "1/2",
            "--resume",
        ];
        if name == "rows" {
            // A flipped byte in one chunk's rows, then also a truncated chunk.
            flip_byte(&chunk(&s1, 1), 1000);
            let e = exits(&merge(&format!("{name}-m1")), 2);
            assert!(
                e.contains(&chunk(&s1, 1).display().to_string()) && e.contains("checksum"),
                "{e}"
            );
            let c2 = chunk(&s1, 2);
            let b = fs::read(&c2).unwrap();
            fs::write(&c2, &b[..b.len() - 5]).unwrap();
            let e = exits(&merge(&format!("{name}-m1b")), 2);
            assert!(e.contains(&c2.display().to_string()), "{e}");
            let o = run_in(&dirs[0], &resume);
            ok(&o);
            for c in [1, 2] {
                let file = format!("chunk-{c:010}.bin");
                assert!(
                    stderr(&o).contains(&file) && stderr(&o).contains("recomputing"),
                    "{}",
                    stderr(&o)
                );
            }
        } else {
            let state = s1.join("checkpoint/reduction.bin");
            flip_byte(&state, 200);
            let e = exits(&merge(&format!("{name}-m1")), 2);
            assert!(
                e.contains(&state.display().to_string()) && e.contains("checksum"),
                "{e}"
            );
            let o = run_in(&dirs[0], &resume);
            ok(&o);
            assert!(
                stderr(&o).contains("reduction.bin") && stderr(&o).contains("recomputing"),
                "{}",
                stderr(&o)
            );
        }
        ok(&merge(&format!("{name}-m2")));
        assert_same_outputs(&single.join("out"), &root.join(format!("{name}-m2/out")));
    }
}

#[test]
fn a_second_run_into_a_directory_in_use_refuses_with_the_first_runs_pid() {
    let tmp = tempfile::tempdir().unwrap();
    // 65536 ride points: several seconds, long enough to be caught running.
    let d = workdir(tmp.path(), "w", &GRID.replace("steps = 4", "steps = 16"));
    let first = spawn_sweep(&d, &[]);
    let pid = first.id();
    let lock = d.join("out/.ridesweep.lock");
    let start = Instant::now();
    while !fs::read_to_string(&lock).is_ok_and(|t| t.trim() == pid.to_string()) {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the lock never appeared"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let e = exits(&sweep(&d, &["--resume"]), 2);
    assert!(e.contains(&format!("pid {pid}")), "{e}");
    let mut first = first;
    first.kill().unwrap();
    first.wait().unwrap();
    // The kernel released the killed run's lock: a resume proceeds.
    ok(&sweep(&d, &["--resume"]));
    assert!(!lock.exists(), "the lock file goes with its run");
}

/// Run the sweep with every file limited to `limit` bytes (RLIMIT_FSIZE, with
/// SIGXFSZ ignored so that a write past it fails with EFBIG as on a full disk).
#[cfg(unix)]
fn sweep_with_file_limit(dir: &Path, limit: u64) -> Output {
    use std::os::unix::process::CommandExt;
    let mut cmd = Command::new(BIN);
    cmd.args(["sweep", "plan.toml", "--out", "out", "--backend", "cpu"])
        .args(["--chunk-points", CHUNK])
        .current_dir(dir);
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            let lim = libc::rlimit {
                rlim_cur: limit as libc::rlim_t,
                rlim_max: limit as libc::rlim_t,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    cmd.output().expect("the binary runs")
}

#[test]
#[cfg(unix)]
fn a_full_disk_keeps_every_finished_chunk_and_resume_completes() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    for (name, text, limit) in [
        // Chunks (~130 kB) fit, points.csv (~2 MB) does not.
        ("rows", GRID.to_string(), 400_000),
        // The reduction state does not fit.
        ("red", reductions_only(GRID), 4_000),
    ] {
        let whole = workdir(root, &format!("{name}-whole"), &text);
        ok(&sweep(&whole, &[]));
        let d = workdir(root, &format!("{name}-full"), &text);
        let o = sweep_with_file_limit(&d, limit);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{name}: {e}");
        assert!(
            e.contains("File too large") && e.contains("--resume"),
            "{name}: {e}"
        );
        if name == "rows" {
            // Every chunk was stored and is whole; no final file is half written.
            for c in 0..16 {
                assert!(chunk(&d.join("out"), c).exists(), "chunk {c}");
            }
            assert!(!d.join("out/points.csv").exists());
        }
        ok(&sweep(&d, &["--resume"]));
        assert_same_outputs(&whole.join("out"), &d.join("out"));
    }
}

#[test]
fn a_lost_device_fails_only_the_chunks_in_flight_and_the_run_resumes() {
    if common::context("faults").is_none() {
        return;
    }
    let text = GRID.replace("[metrics]\n", "[metrics]\nride = false\n");
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let gpu = [
        "--backend",
        "gpu",
        "--precision",
        "f32",
        "--chunk-points",
        CHUNK,
    ];
    let whole = workdir(root, "whole", &text);
    let mut args = vec!["sweep", "plan.toml", "--out", "out"];
    args.extend_from_slice(&gpu);
    ok(&run_in(&whole, &args));

    let d = workdir(root, "lost", &text);
    let o = Command::new(BIN)
        .args(&args)
        .env(ridesweep::sweep::run::FAULT_DEVICE_LOST_AFTER, "3")
        .current_dir(&d)
        .output()
        .unwrap();
    let e = exits(&o, 4);
    assert!(
        e.contains("3 of 16 chunks") && e.contains("--resume"),
        "{e}"
    );
    for c in 0..3 {
        assert!(chunk(&d.join("out"), c).exists(), "chunk {c}");
    }
    assert!(!chunk(&d.join("out"), 3).exists());
    let mut resume = args.clone();
    resume.push("--resume");
    ok(&run_in(&d, &resume));
    assert_same_outputs(&whole.join("out"), &d.join("out"));
}

/// `--verify` works without rows: the records of the verification pool are
/// part of the reduction state, of a single run and of merged shards alike.
#[test]
fn a_reductions_only_gpu_run_verifies_against_the_cpu() {
    if common::context("faults").is_none() {
        return;
    }
    let text = reductions_only(&GRID.replace("[metrics]\n", "[metrics]\nride = false\n"));
    let tmp = tempfile::tempdir().unwrap();
    let d = workdir(tmp.path(), "v", &text);
    let args = [
        "sweep",
        "plan.toml",
        "--out",
        "out",
        "--backend",
        "gpu",
        "--precision",
        "f64",
    ];
    let mut with_verify = args.to_vec();
    with_verify.extend(["--chunk-points", CHUNK, "--verify", "20"]);
    ok(&run_in(&d, &with_verify));
    let v = &summary(&d.join("out"))["verify"];
    assert_eq!(v["passed"], true, "{v}");
    assert!(v["points"].as_u64().unwrap() >= 19, "{v}");
}
