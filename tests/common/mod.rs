//! Shared by the test binaries: one GPU context per binary, and the rule
//! for a machine without an adapter (a visible SKIPPED line, or a failure when
//! `RIDESWEEP_REQUIRE_GPU=1`, as CI sets); `cli` runs the binary and compares
//! output directories.
//!
//! `backend` is the one backend test suite: a property written once,
//!
//! ```ignore
//! /// What the property is.
//! fn name(backend: TestBackend) {
//!     backend.evaluate(&sys, &spec, &points, &mut out).unwrap();
//!     assert!(err <= 16.0 * backend.epsilon() * scale);
//! }
//! common::backend_tests!(name);
//! ```
//!
//! runs as the tests `name::cpu`, `name::gpu_f32` and `name::gpu_f64`
//! (`cargo test name` runs all three, `cargo test gpu_f64` one backend of
//! every property). `common::gpu_tests!` stamps out only the GPU two, for the
//! CPU twin checks (a GPU backend against the CPU reference, which could not
//! fail on the CPU). `TestBackend` opens the backend (a GPU test without an
//! adapter is SKIPPED, or fails under `RIDESWEEP_REQUIRE_GPU=1`; f64 on an
//! adapter without SHADER_F64 is SKIPPED), evaluates on it, and knows its
//! tolerance scale (`epsilon`, `tiny`) and command-line flags (`cli_args`).
use std::sync::{Mutex, OnceLock};

pub mod backend;
pub mod cli;
pub mod companion;

#[allow(unused_imports)] // not every binary stamps out backend tests
pub(crate) use backend::{backend_tests, gpu_tests, TestBackend};

use ridesweep::eval::gpu::{AdapterSelection, GpuContext, GpuError};

/// One context for the whole test binary (pipelines are cached in it);
/// `who` names the binary in the adapter line.
#[allow(dead_code)] // not every binary uses the GPU
pub fn context(who: &str) -> Option<&'static Mutex<GpuContext>> {
    static CTX: OnceLock<Option<Mutex<GpuContext>>> = OnceLock::new();
    CTX.get_or_init(|| match GpuContext::new(AdapterSelection::Default) {
        Ok(ctx) => {
            eprintln!(
                "{who}: adapter {} (f64: {})",
                ctx.adapter_name(),
                ctx.supports_f64()
            );
            Some(Mutex::new(ctx))
        }
        Err(GpuError::NoAdapter { wanted }) => {
            if std::env::var("RIDESWEEP_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("RIDESWEEP_REQUIRE_GPU=1 but no GPU adapter was found ({wanted})");
            }
            // Straight to the process's stderr: the test harness captures
            // `eprintln!` of passing tests, and this must be visible.
            use std::io::Write;
            let _ = writeln!(std::io::stderr(), "SKIPPED: no Vulkan adapter ({wanted})");
            None
        }
        Err(e) => panic!("GPU context creation failed: {e}"),
    })
    .as_ref()
}

/// The text of a shipped sweep file of a model (`sweeps/NAME.toml`) with its
/// `models/...` path made absolute, so that it runs from any directory.
#[allow(dead_code)] // only the model-sweep binaries use it
pub fn shipped_model_sweep(name: &str) -> String {
    let root = env!("CARGO_MANIFEST_DIR");
    std::fs::read_to_string(format!("{root}/sweeps/{name}.toml"))
        .unwrap()
        .replace("\"models/", &format!("\"{root}/sweeps/models/"))
}

/// The worst disagreement of one kind, relative to its tolerance (the
/// backend comparison tests keep one per kind of value).
#[allow(dead_code)] // not every test binary that includes this module compares backends
#[derive(Debug, Default)]
pub struct Worst {
    pub ratio: f64,
    pub what: String,
}

#[allow(dead_code)]
impl Worst {
    /// Keep `what()` if err/tol is the worst so far (a NaN error is infinitely bad).
    pub fn note(&mut self, err: f64, tol: f64, what: impl FnOnce() -> String) {
        let ratio = if err.is_nan() {
            f64::INFINITY
        } else {
            err / tol
        };
        if ratio > self.ratio {
            self.ratio = ratio;
            self.what = what();
        }
    }
}

/// |F|: the entrywise sums of the absolute contributions that form A(p) from
/// the terms of `sys` (|S̄| + Σ |coef|·m_a·m_b with m_k = |z_k| + |z̄_k|,
/// m_0 = 1), row-major n × n. A kernel forming A in f32 from terms that cancel
/// errs by ε times these, not ε times A: the backend comparisons scale their
/// tolerances by them.
#[allow(dead_code)] // only the backend comparisons use it
pub fn formed_bound(sys: &ridesweep::family::parametric::ParametricSystem, p: &[f64]) -> Vec<f64> {
    use ridesweep::family::parametric::VarMap;
    let n = sys.n_states;
    let mut m = vec![1.0];
    for (&pk, &(map, centre)) in p.iter().zip(&sys.vars) {
        let z = match map {
            VarMap::Identity => pk,
            VarMap::Reciprocal => 1.0 / pk,
        };
        m.push(z.abs() + centre.abs());
    }
    let mut bound: Vec<f64> = sys.nominal[..n * n].iter().map(|v| v.abs()).collect();
    for t in &sys.terms {
        if (t.entry as usize) < n * n {
            bound[t.entry as usize] += t.variables().fold(t.coef.abs(), |x, k| x * m[k + 1]);
        }
    }
    bound
}

/// The rows of a points.csv as name → value maps.
#[allow(dead_code)] // not every test binary reads a points.csv
pub fn points_csv(dir: &std::path::Path) -> Vec<std::collections::BTreeMap<String, f64>> {
    let text = std::fs::read_to_string(dir.join("points.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .unwrap()
        .split(',')
        .map(|h| h.trim_matches('"').to_string())
        .collect();
    // Column names with a comma (K[1,2]) are quoted: rejoin them.
    let mut names = Vec::new();
    let mut i = 0;
    while i < header.len() {
        if header[i].starts_with("K[") && !header[i].ends_with(']') {
            names.push(format!("{},{}", header[i], header[i + 1]));
            i += 2;
        } else {
            names.push(header[i].clone());
            i += 1;
        }
    }
    lines
        .map(|l| {
            names
                .iter()
                .cloned()
                .zip(l.split(',').map(|x| x.parse::<f64>().unwrap()))
                .collect()
        })
        .collect()
}
