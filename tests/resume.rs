//! Faults: a sweep killed with SIGKILL at any moment leaves only complete
//! chunks, and `--resume` finishes it with the points of an uninterrupted run,
//! byte for byte; Ctrl-C leaves complete, readable files; a changed sweep file
//! is refused; an unwritable output is an error that names the path (exit 1)
//! and damages nothing already written.
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::cli::{assert_same_outputs, ok, stderr, BIN};

/// 65536 ride-metric points: a few seconds on the CPU backend, in 16 chunks.
const BIG: &str = r#"
title = "resume test"
suspension = "active"
[[axis]]
param = "path.h_r"
scale = [0.0, 2.0]
steps = 256
[[axis]]
param = "path.th_r"
scale = [0.0, 2.0]
steps = 256
"#;
const CHUNK: u64 = 4096;
const CHUNKS: usize = 16;

fn sweep_args<'a>(sweep: &'a str, out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut v = vec!["sweep", sweep, "--backend", "cpu", "--out", out];
    v.extend_from_slice(extra);
    v
}

fn run(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .output()
        .expect("the binary runs")
}

fn spawn(args: &[&str]) -> Child {
    Command::new(BIN)
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("the binary starts")
}

fn chunk_files(out: &Path) -> Vec<PathBuf> {
    let Ok(dir) = fs::read_dir(out.join("checkpoint")) else {
        return Vec::new();
    };
    let mut v: Vec<PathBuf> = dir
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let n = p.file_name().unwrap().to_string_lossy();
            n.starts_with("chunk-") && n.ends_with(".bin")
        })
        .collect();
    v.sort();
    v
}

/// Wait until at least `n` chunks are stored, then SIGKILL the run.
fn kill_after_chunks(mut child: Child, out: &Path, n: usize) {
    let start = Instant::now();
    while chunk_files(out).len() < n {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before it could be killed"
        );
        assert!(start.elapsed() < Duration::from_secs(300), "no progress");
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL on unix
    child.wait().unwrap();
}

/// Every file in the checkpoint is the manifest, the progress file, a complete
/// chunk (header, size and checksum agree with the manifest), or a temporary file; no
/// final points file exists yet.
fn assert_only_complete_chunks(out: &Path) -> usize {
    let ck = out.join("checkpoint");
    let manifest: serde_json::Value =
        serde_json::from_slice(&fs::read(ck.join("manifest.json")).unwrap()).unwrap();
    let cols = manifest["columns"].as_array().unwrap().len() as u64;
    let points = manifest["points"].as_u64().unwrap();
    assert_eq!(manifest["chunk_points"].as_u64(), Some(CHUNK));
    let mut complete = 0;
    for e in fs::read_dir(&ck).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        if name == "manifest.json" || name.contains(".tmp") {
            continue;
        }
        if name == "progress.json" {
            let _: serde_json::Value = serde_json::from_slice(&fs::read(&p).unwrap()).unwrap();
            continue;
        }
        let c: u64 = name
            .strip_prefix("chunk-")
            .and_then(|n| n.strip_suffix(".bin"))
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("unexpected file {name}"));
        let bytes = fs::read(&p).unwrap();
        let word = |k: usize| u64::from_le_bytes(bytes[8 * k..8 * k + 8].try_into().unwrap());
        assert_eq!(&bytes[..8], b"RSWCHNK2", "{name}");
        let count = CHUNK.min(points - c * CHUNK);
        assert_eq!(
            (word(1), word(2), word(3)),
            (c * CHUNK, count, cols),
            "{name}"
        );
        assert_eq!(
            bytes.len() as u64,
            40 + count * cols * 8,
            "{name} is incomplete"
        );
        let mut crc = crc32fast::Hasher::new();
        crc.update(&bytes[..32]);
        crc.update(&bytes[40..]);
        assert_eq!(word(4), u64::from(crc.finalize()), "{name}: checksum");
        complete += 1;
    }
    assert!(!out.join("points.csv").exists());
    complete
}

struct Dirs {
    _tmp: tempfile::TempDir,
    root: PathBuf,
    sweep: String,
}

fn dirs() -> Dirs {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().to_path_buf();
    let sweep = root.join("big.toml");
    fs::write(&sweep, BIG).unwrap();
    Dirs {
        sweep: sweep.display().to_string(),
        root,
        _tmp: tmp,
    }
}

#[test]
fn killed_twice_then_resumed_equals_an_uninterrupted_run() {
    let d = dirs();
    let whole = d.root.join("whole").display().to_string();
    let chunk = CHUNK.to_string();
    ok(&run(&sweep_args(
        &d.sweep,
        &whole,
        &["--chunk-points", &chunk],
    )));
    assert!(!Path::new(&whole).join("checkpoint").exists());

    let out = d.root.join("killed");
    let outs = out.display().to_string();
    kill_after_chunks(
        spawn(&sweep_args(&d.sweep, &outs, &["--chunk-points", &chunk])),
        &out,
        3,
    );
    let n = assert_only_complete_chunks(&out);
    assert!((3..CHUNKS).contains(&n), "{n} chunks after the first kill");

    // Without --resume the checkpoint is not overwritten.
    let o = run(&sweep_args(&d.sweep, &outs, &[]));
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--resume"), "{}", stderr(&o));
    assert_eq!(assert_only_complete_chunks(&out), n);

    // Killed again while resuming (the chunk size comes from the checkpoint).
    kill_after_chunks(
        spawn(&sweep_args(&d.sweep, &outs, &["--resume"])),
        &out,
        n + 3,
    );
    let m = assert_only_complete_chunks(&out);
    assert!(m > n && m < CHUNKS, "{m} chunks after the second kill");

    ok(&run(&sweep_args(&d.sweep, &outs, &["--resume"])));
    assert_same_outputs(Path::new(&whole), &out);
    let s: serde_json::Value =
        serde_json::from_slice(&fs::read(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["evaluated"], 65536);
}

#[test]
#[cfg(unix)]
fn ctrl_c_leaves_complete_readable_files_and_resume_finishes() {
    let d = dirs();
    let out = d.root.join("int");
    let outs = out.display().to_string();
    let chunk = CHUNK.to_string();
    let child = spawn(&sweep_args(&d.sweep, &outs, &["--chunk-points", &chunk]));
    let start = Instant::now();
    while chunk_files(&out).len() < 2 {
        assert!(start.elapsed() < Duration::from_secs(300), "no progress");
        std::thread::sleep(Duration::from_millis(5));
    }
    // SAFETY: sending SIGINT to the child we started.
    let r = unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
    assert_eq!(r, 0);
    let o = child.wait_with_output().unwrap();
    assert_eq!(
        o.status.code(),
        Some(130),
        "Ctrl-C ends the run with 130 after writing the partial outputs: {:?}",
        o.status
    );

    let s: serde_json::Value =
        serde_json::from_slice(&fs::read(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["interrupted"], true);
    let evaluated = s["evaluated"].as_u64().unwrap();
    assert!(
        evaluated > 0 && evaluated < 65536 && evaluated.is_multiple_of(CHUNK),
        "{evaluated}"
    );
    let csv = fs::read_to_string(out.join("points.csv")).unwrap();
    let mut lines = csv.lines();
    let cols = lines.next().unwrap().split(',').count();
    let mut rows = 0;
    for l in lines {
        assert_eq!(l.split(',').count(), cols, "a complete row");
        rows += 1;
    }
    assert_eq!(rows, evaluated);
    assert!(csv.ends_with('\n'));
    assert!(out.join("checkpoint/manifest.json").exists());

    ok(&run(&sweep_args(&d.sweep, &outs, &["--resume"])));
    let whole = d.root.join("whole");
    ok(&run(&sweep_args(
        &d.sweep,
        &whole.display().to_string(),
        &[],
    )));
    assert_same_outputs(&whole, &out);
}

#[test]
fn resuming_a_changed_sweep_is_refused() {
    let d = dirs();
    let out = d.root.join("s").display().to_string();
    // A shard leaves its checkpoint behind: resume it with another plan.
    ok(&run(&sweep_args(
        &d.sweep,
        &out,
        &["--shard", "16/16", "--chunk-points", "4096"],
    )));
    fs::write(
        &d.sweep,
        BIG.replace("steps = 256\n[[axis]]", "steps = 255\n[[axis]]"),
    )
    .unwrap();
    let o = run(&sweep_args(
        &d.sweep,
        &out,
        &["--shard", "16/16", "--resume"],
    ));
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("different sweep file"),
        "{}",
        stderr(&o)
    );
    fs::write(&d.sweep, BIG).unwrap();
    // The wrong shard, or another precision/backend, is refused too.
    let o = run(&sweep_args(
        &d.sweep,
        &out,
        &["--shard", "15/16", "--resume"],
    ));
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--shard 16/16"), "{}", stderr(&o));
    // The same plan resumes (nothing left to do).
    ok(&run(&sweep_args(
        &d.sweep,
        &out,
        &["--shard", "16/16", "--resume"],
    )));
}

#[test]
fn unwritable_outputs_name_the_path_and_damage_nothing() {
    let d = dirs();
    let small = d.root.join("small.toml");
    fs::write(&small, BIG.replace("steps = 256", "steps = 16")).unwrap();
    let small = small.display().to_string();
    // A directory under a regular file cannot be created, even by root.
    let file = d.root.join("a-file");
    fs::write(&file, b"x").unwrap();
    let mut unwritable = vec![file.join("out")];
    if cfg!(target_os = "linux") {
        unwritable.push(PathBuf::from("/proc/ridesweep-test/out"));
    }
    for out in unwritable {
        let outs = out.display().to_string();
        let o = run(&sweep_args(&small, &outs, &[]));
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        assert!(stderr(&o).contains(&outs), "{}", stderr(&o));
    }
    let figs = file.join("figs").display().to_string();
    let out = d.root.join("out");
    let outs = out.display().to_string();
    let o = run(&sweep_args(&small, &outs, &["--figures", &figs]));
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains(&figs), "{}", stderr(&o));

    // A finished run, then a rerun that fails while writing its points file:
    // the earlier files are intact, no partial file is left, and --resume
    // finishes once the obstacle is gone.
    fs::remove_dir_all(&out).unwrap();
    ok(&run(&sweep_args(&small, &outs, &[])));
    let before = fs::read(out.join("points.csv")).unwrap();
    let summary = fs::read(out.join("summary.json")).unwrap();
    fs::create_dir(out.join("points.csv.partial")).unwrap();
    let o = run(&sweep_args(&small, &outs, &[]));
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("points.csv.partial"), "{}", stderr(&o));
    assert_eq!(fs::read(out.join("points.csv")).unwrap(), before);
    assert_eq!(fs::read(out.join("summary.json")).unwrap(), summary);
    assert!(out.join("checkpoint/manifest.json").exists());
    fs::remove_dir(out.join("points.csv.partial")).unwrap();
    ok(&run(&sweep_args(&small, &outs, &["--resume"])));
    assert_eq!(fs::read(out.join("points.csv")).unwrap(), before);
    assert!(!out.join("checkpoint").exists());
}
