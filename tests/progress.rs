//! The progress bars tell the truth: `sweep` and `certify` say "compiling
//! kernels" while the GPU kernels compile (and never on the CPU path, where
//! nothing compiles), and nothing else is printed onto a bar's line.
//!
//! `RIDESWEEP_PROGRESS=always` draws the bars on a stderr that is not a
//! terminal, as plain text: each frame starts with `\r` and is padded to the
//! 100 columns of that plain terminal. So a frame with a note glued onto it
//! is a `\r`/`\n`-separated segment longer than 100 characters, and a note
//! printed over a frame shares its segment.
mod common;

use std::path::Path;
use std::process::Command;

use common::cli::{ok, stderr, BIN, SMALL_SWEEP as SMALL};

/// The width `PlainStderr` (src/cli/progress.rs) pads frames to.
const FRAME_WIDTH: usize = 100;

/// Whether a stderr segment is a frame of one of the bars.
fn is_frame(segment: &str) -> bool {
    segment.contains("compiling kernels")
        || (segment.contains(" points ") && segment.contains("eta"))
        || segment.contains("sub-boxes tested")
}

/// Run the binary with the bar forced, in `dir`; its stderr.
fn run_with_bar(dir: &Path, args: &[&str]) -> String {
    let o = Command::new(BIN)
        .args(args)
        .current_dir(dir)
        .env("RIDESWEEP_PROGRESS", "always")
        .output()
        .expect("the binary runs");
    ok(&o);
    stderr(&o)
}

/// stderr cut at every `\r` and `\n`, empty pieces dropped.
fn segments(err: &str) -> Vec<&str> {
    err.split(['\r', '\n']).filter(|s| !s.is_empty()).collect()
}

/// Every frame is a whole segment of exactly the frame width: no note,
/// first line or message is glued onto it; returns the segments.
fn assert_nothing_on_the_bar(err: &str) -> Vec<&str> {
    let segs = segments(err);
    for s in &segs {
        if is_frame(s) {
            assert_eq!(
                s.chars().count(),
                FRAME_WIDTH,
                "a frame with something printed onto it: {s:?}\nstderr:\n{err:?}"
            );
        }
    }
    segs
}

/// Index of the first segment holding `what`.
fn first(segs: &[&str], what: &str) -> Option<usize> {
    segs.iter().position(|s| s.contains(what))
}

/// Whether a GPU adapter is here (else SKIPPED, or a failure under
/// `RIDESWEEP_REQUIRE_GPU=1`).
fn gpu_here() -> bool {
    common::context("progress").is_some()
}

/// On the CPU path nothing compiles and the bar never says so; the note of
/// `--backend auto` (where it falls back) and the first line are lines of
/// their own, never on a frame.
#[test]
fn the_cpu_path_never_says_compiling() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("s.toml"), SMALL).unwrap();
    let err = run_with_bar(
        dir.path(),
        &[
            "sweep",
            "s.toml",
            "--out",
            "out",
            "--no-maps",
            "--backend",
            "cpu",
        ],
    );
    let segs = assert_nothing_on_the_bar(&err);
    assert!(first(&segs, "compiling kernels").is_none(), "{err:?}");
    let title = first(&segs, "small: 32 points").expect("the first line");
    assert!(!is_frame(segs[title]), "{err:?}");
    let cert = run_with_bar(
        dir.path(),
        &[
            "certify",
            "--box",
            "derivatives.CM_theta=0.99,1.01",
            "--backend",
            "cpu",
        ],
    );
    let segs = assert_nothing_on_the_bar(&cert);
    assert!(first(&segs, "compiling kernels").is_none(), "{cert:?}");
}

/// `sweep --backend gpu`: "compiling kernels" from the first frame until the
/// kernels are built, then points; the first line before any frame.
#[test]
fn a_gpu_sweep_says_compiling_kernels_first() {
    if !gpu_here() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("s.toml"), SMALL).unwrap();
    for backend in ["gpu", "auto"] {
        let err = run_with_bar(
            dir.path(),
            &[
                "sweep",
                "s.toml",
                "--out",
                backend,
                "--no-maps",
                "--backend",
                backend,
            ],
        );
        let segs = assert_nothing_on_the_bar(&err);
        let title = first(&segs, "small: 32 points").expect("the first line");
        let on_gpu = segs[title].contains("backend gpu");
        let compiling = first(&segs, "compiling kernels");
        if !on_gpu {
            // auto on a software adapter: the CPU path, and its note.
            assert!(compiling.is_none(), "{err:?}");
            assert!(err.contains("note: "), "{err:?}");
            continue;
        }
        let compiling = compiling.unwrap_or_else(|| panic!("no compiling frame: {err:?}"));
        assert!(title < compiling, "first line after a frame: {err:?}");
        if let Some(points) = segs
            .iter()
            .position(|s| s.contains(" points ") && is_frame(s))
        {
            assert!(compiling < points, "points before the kernels: {err:?}");
            let last_compiling = segs.iter().rposition(|s| s.contains("compiling")).unwrap();
            assert!(last_compiling < points, "compiling after points: {err:?}");
        }
    }
}

/// `certify --backend gpu`: "compiling kernels" before any sub-box is tested.
#[test]
fn a_gpu_certify_says_compiling_kernels_first() {
    if !gpu_here() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let sweep = Path::new(env!("CARGO_MANIFEST_DIR")).join("sweeps/certify-companion-sextic.toml");
    let err = run_with_bar(
        dir.path(),
        &[
            "certify",
            "--sweep",
            sweep.to_str().unwrap(),
            "--backend",
            "gpu",
        ],
    );
    let segs = assert_nothing_on_the_bar(&err);
    let compiling =
        first(&segs, "compiling kernels").unwrap_or_else(|| panic!("no compiling frame: {err:?}"));
    if let Some(tested) = first(&segs, "sub-boxes tested") {
        assert!(compiling < tested, "{err:?}");
        let last = segs.iter().rposition(|s| s.contains("compiling")).unwrap();
        assert!(last < tested, "compiling after the search began: {err:?}");
    }
}
