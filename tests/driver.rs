//! The sweep driver as a library call, without the binary: `run_sweep` and
//! `merge_shards` return typed outcomes, report through a `RunObserver`,
//! honour the stop flag, and write the same files the command writes.
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use ridesweep::error::ErrorKind;
use ridesweep::sweep::backends::{AdapterChoice, BackendChoice, BackendRequest, PrecisionChoice};
use ridesweep::sweep::driver::{run_sweep, RunObserver, RunStart, SweepOutcome, SweepRequest};
use ridesweep::sweep::merge::{merge_shards, MergeRequest};
use ridesweep::sweep::shard::Shard;

const SWEEP: &str = r#"
title = "driver test"
suspension = "active"
[[axis]]
param = "path.h_r"
scale = [0.0, 2.0]
steps = 40
[[axis]]
param = "path.th_r"
scale = [0.0, 2.0]
steps = 30
"#;
const CHUNK: u64 = 256;

#[derive(Default)]
struct Recorder {
    notes: Vec<String>,
    starts: Vec<(u64, u64, u64)>,
    progressed: u64,
    computed: usize,
}

impl RunObserver for Recorder {
    fn note(&mut self, message: &str) {
        self.notes.push(message.to_string());
    }
    fn start(&mut self, r: &RunStart) {
        self.starts.push((r.plan_points, r.points, r.points_done));
    }
    fn progress(&mut self, points: u64) {
        self.progressed += points;
    }
    fn computed(&mut self) {
        self.computed += 1;
    }
}

fn request(file: &Path, out: &Path) -> SweepRequest {
    SweepRequest {
        file: file.to_path_buf(),
        out: Some(out.to_path_buf()),
        figures: None,
        backends: BackendRequest {
            backend: BackendChoice::Cpu,
            precision: PrecisionChoice::Auto,
            adapter: AdapterChoice::Default,
        },
        verify: 0,
        no_maps: true,
        shard: None,
        resume: false,
        chunk_points: Some(CHUNK),
    }
}

/// A scratch directory holding the test's sweep file, and that file.
fn sweep_file() -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("s.toml");
    std::fs::write(&file, SWEEP).unwrap();
    (tmp, file)
}

fn summary_without_timing(v: &serde_json::Value) -> serde_json::Value {
    let mut v = v.clone();
    for k in ["elapsed_s", "points_per_s", "adapter", "files"] {
        v.as_object_mut().unwrap().remove(k);
    }
    v
}

#[test]
fn a_whole_run_returns_its_conclusions_and_reports_its_progress() {
    let (tmp, file) = sweep_file();
    let out = tmp.path().join("out");
    let mut rec = Recorder::default();
    let outcome = run_sweep(&request(&file, &out), &AtomicBool::new(false), &mut rec).unwrap();
    outcome.status().unwrap();
    let SweepOutcome::Whole {
        plan,
        assembled,
        interrupted,
        ..
    } = outcome
    else {
        panic!("a whole run")
    };
    assert_eq!(plan.count(), 1200);
    assert!(interrupted.is_none());
    assert_eq!(assembled.stats.evaluated, 1200);
    assert_eq!(rec.starts, vec![(1200, 1200, 0)]);
    assert_eq!(rec.progressed, 1200);
    assert_eq!(rec.computed, 1);
    assert!(rec.notes.is_empty(), "{:?}", rec.notes);
    // The written summary is the one returned, and the rows are on disk.
    assert_eq!(
        std::fs::read_to_string(&assembled.summary_path).unwrap(),
        serde_json::to_string_pretty(&assembled.summary).unwrap()
    );
    let rows = std::fs::read_to_string(out.join("points.csv")).unwrap();
    assert_eq!(rows.lines().count(), 1201);
    assert!(!out.join("checkpoint").exists());
    // The boundaries are along both axes through the nominal.
    assert_eq!(assembled.boundaries.len(), 2);
}

#[test]
fn a_stopped_run_is_an_interrupted_outcome_that_resumes() {
    let (tmp, file) = sweep_file();
    let out = tmp.path().join("out");
    let mut rec = Recorder::default();
    // Stopped before the first chunk: nothing computed, the outcome says so.
    let outcome = run_sweep(&request(&file, &out), &AtomicBool::new(true), &mut rec).unwrap();
    assert_eq!(rec.progressed, 0);
    let e = outcome.status().unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Interrupted);
    assert!(e.to_string().contains("--resume"), "{e}");
    let SweepOutcome::Whole { interrupted, .. } = &outcome else {
        panic!("a whole run")
    };
    assert!(
        interrupted.as_deref().unwrap().contains("0 of 5"),
        "{interrupted:?}"
    );
    assert!(out.join("checkpoint").exists());
    // Without resume the checkpoint is refused as bad input; with it, done.
    let e = run_sweep(&request(&file, &out), &AtomicBool::new(false), &mut rec)
        .err()
        .expect("refused");
    assert_eq!(e.kind(), ErrorKind::BadInput);
    let mut req = request(&file, &out);
    req.resume = true;
    let outcome = run_sweep(&req, &AtomicBool::new(false), &mut rec).unwrap();
    outcome.status().unwrap();
    assert_eq!(rec.progressed, 1200);
}

#[test]
fn shards_merged_in_the_library_equal_the_whole_run() {
    let (tmp, file) = sweep_file();
    let mut rec = Recorder::default();
    let whole = run_sweep(
        &request(&file, &tmp.path().join("whole")),
        &AtomicBool::new(false),
        &mut rec,
    )
    .unwrap();
    let SweepOutcome::Whole { assembled, .. } = whole else {
        panic!("a whole run")
    };
    let mut dirs = Vec::new();
    let mut points = 0;
    for k in 1..=2 {
        let dir = tmp.path().join(format!("shard{k}"));
        let mut req = request(&file, &dir);
        req.shard = Some(Shard { k, n: 2 });
        let outcome = run_sweep(&req, &AtomicBool::new(false), &mut rec).unwrap();
        let SweepOutcome::Shard(r) = &outcome else {
            panic!("a shard run")
        };
        assert!(r.complete());
        points += r.points;
        outcome.status().unwrap();
        dirs.push(dir);
    }
    assert_eq!(points, 1200);
    let (plan, merged) = merge_shards(&MergeRequest {
        dirs,
        out: tmp.path().join("merged"),
        figures: None,
        verify: 0,
        no_maps: true,
    })
    .unwrap();
    assert_eq!(plan.count(), 1200);
    assert_eq!(
        summary_without_timing(&merged.summary),
        summary_without_timing(&assembled.summary)
    );
    assert_eq!(
        std::fs::read(tmp.path().join("merged/points.csv")).unwrap(),
        std::fs::read(tmp.path().join("whole/points.csv")).unwrap()
    );
}
