//! The sweep-file commands for Python: `sweep` (the library's
//! `run_sweep` in a worker thread, Ctrl-C polled from the calling thread),
//! `certify`, `worst_case` and `design_robust` (the library calls those
//! commands make, with their JSON), and `sweep_toml` (a sweep given as a
//! dict, as TOML text).
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::Duration;

use pyo3::prelude::*;
use serde_json::json;

use ridesweep::error::Error;
use ridesweep::robust::certify::{certify_plan, CertifyOptions};
use ridesweep::robust::certify_gpu::open_vertex_backend;
use ridesweep::robust::design_tuned::TuneOptions;
use ridesweep::robust::report::{
    certificate_json, design_json, ride_json, worst_case_json, worst_case_unit,
};
use ridesweep::robust::ride_certify::RideOptions;
use ridesweep::robust::ride_plan::{certify_ride_batched, ride_targets};
use ridesweep::robust::robust_design::{design_robust_batched, DesignOptions, Method};
use ridesweep::robust::worst_case::{
    worst_case as search_worst_case, WorstCaseOptions, WorstMetric,
};
use ridesweep::sweep::backends::{
    open_backend, AdapterChoice, BackendChoice, BackendRequest, PrecisionChoice,
};
use ridesweep::sweep::driver::{run_sweep, RunObserver, RunStart, SweepOutcome, SweepRequest};
use ridesweep::sweep::plan::Plan;

use crate::{bad_input, compute, json_text, panic_error, py_err};

/// `backend=`: "auto", "gpu" or "cpu".
fn backend_choice(s: &str) -> Result<BackendChoice, Error> {
    match s {
        "auto" => Ok(BackendChoice::Auto),
        "gpu" => Ok(BackendChoice::Gpu),
        "cpu" => Ok(BackendChoice::Cpu),
        _ => Err(bad_input(format!(
            "backend=\"{s}\": write \"auto\", \"gpu\" or \"cpu\""
        ))),
    }
}

/// `precision=`: "auto", "f32" or "f64".
fn precision_choice(s: &str) -> Result<PrecisionChoice, Error> {
    match s {
        "auto" => Ok(PrecisionChoice::Auto),
        "f32" => Ok(PrecisionChoice::F32),
        "f64" => Ok(PrecisionChoice::F64),
        _ => Err(bad_input(format!(
            "precision=\"{s}\": write \"auto\", \"f32\" or \"f64\""
        ))),
    }
}

/// A sweep given as JSON (the dict of a sweep file's keys) as TOML text.
#[pyfunction]
pub fn sweep_toml(json_text: String) -> PyResult<String> {
    let convert = || -> Result<String, String> {
        let v: serde_json::Value = serde_json::from_str(&json_text).map_err(|e| e.to_string())?;
        let t = toml::Value::try_from(v).map_err(|e| e.to_string())?;
        toml::to_string(&t).map_err(|e| e.to_string())
    };
    convert().map_err(|e| {
        py_err(bad_input(format!(
            "the sweep dict cannot be written as a sweep file ({e}): give it the keys, tables and lists of a sweep file (no None values)"
        )))
    })
}

/// The plan of a sweep file, or of its text (`origin` names it; relative
/// paths in it are taken from the current directory).
fn read_plan(path: Option<&Path>, text: Option<&str>) -> Result<Plan, Error> {
    match (path, text) {
        (Some(p), _) => Plan::from_file(p).map_err(Error::bad_input),
        (None, Some(t)) => {
            let here = std::env::current_dir()?;
            Plan::from_toml(t, "<dict>", Some(&here)).map_err(Error::bad_input)
        }
        (None, None) => Err(bad_input("give a sweep file or a dict".into())),
    }
}

/// The sweep's notes and progress: notes on stderr and kept, a bar when asked.
struct Observer {
    notes: Arc<std::sync::Mutex<Vec<String>>>,
    bar: Option<indicatif::ProgressBar>,
}

impl RunObserver for Observer {
    fn note(&mut self, message: &str) {
        eprintln!("note: {message}");
        if let Ok(mut n) = self.notes.lock() {
            n.push(message.to_string());
        }
    }
    fn start(&mut self, r: &RunStart) {
        if let Some(bar) = &self.bar {
            bar.set_length(r.points);
            bar.set_position(r.points_done);
        }
    }
    fn progress(&mut self, points: u64) {
        if let Some(bar) = &self.bar {
            bar.inc(points);
        }
    }
    fn computed(&mut self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}

/// What a finished sweep gives back to Python.
fn outcome_json(outcome: &SweepOutcome, notes: Vec<String>) -> serde_json::Value {
    match outcome {
        SweepOutcome::Shard(r) => json!({"shard": r.shard.to_string(), "notes": notes}),
        SweepOutcome::Whole {
            assembled,
            out,
            interrupted,
            ..
        } => json!({
            "summary": assembled.summary,
            "out": out.display().to_string(),
            "written": assembled.written,
            "interrupted": interrupted,
            "notes": notes,
        }),
    }
}

/// Run the sweep of `file` into `out`; returns `{summary, out, written,
/// notes}` as JSON. Ctrl-C ends it after the chunks in flight (stored,
/// outputs assembled) and raises `KeyboardInterrupt`.
#[pyfunction]
#[pyo3(signature = (file, out, backend, precision, progress))]
pub fn sweep(
    py: Python<'_>,
    file: PathBuf,
    out: Option<PathBuf>,
    backend: &str,
    precision: &str,
    progress: bool,
) -> PyResult<String> {
    let request = SweepRequest {
        file,
        out,
        figures: None,
        backends: BackendRequest {
            backend: backend_choice(backend).map_err(py_err)?,
            precision: precision_choice(precision).map_err(py_err)?,
            adapter: AdapterChoice::Default,
        },
        verify: 0,
        no_maps: true,
        shard: None,
        resume: false,
        chunk_points: None,
    };
    let stop = Arc::new(AtomicBool::new(false));
    let notes = Arc::new(std::sync::Mutex::new(Vec::new()));
    let (tx, rx) = mpsc::channel();
    let worker = {
        let (stop, notes) = (stop.clone(), notes.clone());
        std::thread::spawn(move || {
            let bar = progress.then(|| {
                let bar = indicatif::ProgressBar::new(0);
                if let Ok(style) = indicatif::ProgressStyle::with_template(
                    "{bar:40} {pos}/{len} points  {per_sec}  eta {eta}",
                ) {
                    bar.set_style(style);
                }
                bar
            });
            let mut observer = Observer {
                notes: notes.clone(),
                bar,
            };
            let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                let outcome = run_sweep(&request, &stop, &mut observer)?;
                let kept = notes.lock().map(|n| n.clone()).unwrap_or_default();
                let v = outcome_json(&outcome, kept);
                outcome.status().map(|()| v)
            }))
            .unwrap_or_else(|panic| Err(panic_error(panic)));
            let _ = tx.send(run);
        })
    };
    let result = wait_for(py, &std::sync::Mutex::new(rx), &stop);
    let _ = worker.join();
    result.map(|v| json_text(&v))
}

/// Wait for the sweep's result, checking for Ctrl-C every 50 ms; on one,
/// set `stop`, wait for the run to store its chunks, and raise it.
fn wait_for(
    py: Python<'_>,
    rx: &std::sync::Mutex<mpsc::Receiver<Result<serde_json::Value, Error>>>,
    stop: &AtomicBool,
) -> PyResult<serde_json::Value> {
    // Only this thread takes the lock; a poisoned one still holds the receiver.
    let recv = |timeout: Option<Duration>| {
        let rx = rx.lock().unwrap_or_else(|p| p.into_inner());
        match timeout {
            Some(t) => rx.recv_timeout(t),
            None => rx.recv().map_err(|_| mpsc::RecvTimeoutError::Disconnected),
        }
    };
    loop {
        match py.detach(|| recv(Some(Duration::from_millis(50)))) {
            Ok(r) => return r.map_err(py_err),
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                return Err(py_err(Error::other(anyhow::anyhow!(
                    "the sweep's worker thread ended without a result"
                ))))
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
        }
        if let Err(signal) = py.check_signals() {
            stop.store(true, Ordering::SeqCst);
            let _ = py.detach(|| recv(None));
            return Err(signal);
        }
    }
}

/// The certify command's vertex backend: the GPU kernel in f64, the CPU twin,
/// `certify --sweep FILE --json` (or the sweep's text).
#[pyfunction]
#[pyo3(signature = (file, text, width, max_scale, time_limit, max_boxes, backend, ride))]
#[allow(clippy::too_many_arguments)]
pub fn certify(
    py: Python<'_>,
    file: Option<PathBuf>,
    text: Option<String>,
    width: f64,
    max_scale: f64,
    time_limit: Option<f64>,
    max_boxes: u64,
    backend: String,
    ride: Option<RideRequest>,
) -> PyResult<String> {
    compute(py, || {
        let plan = read_plan(file.as_deref(), text.as_deref())?;
        let opts = CertifyOptions {
            width,
            max_scale,
            time_limit: seconds("time_limit", time_limit)?,
            max_boxes,
            ..CertifyOptions::default()
        };
        let choice = backend_choice(&backend)?;
        let mut notes = Vec::new();
        let mut vertices = open_vertex_backend(choice, &mut notes)?;
        for n in &notes {
            eprintln!("certify: {n}");
        }
        let pc = certify_plan(&plan, &opts, vertices.as_mut(), &mut |_| {})?;
        let mut v = certificate_json(&plan, &pc, &opts);
        if let Some(r) = ride {
            let (outputs, cost) = ride_targets(&plan, &r.outputs)?;
            let ride_opts = RideOptions {
                gap: r.gap,
                time_limit: seconds("ride_time_limit", r.time_limit)?,
                max_boxes: r.max_boxes,
            };
            let mut batch = open_backend(choice, PrecisionChoice::Auto, None, &mut Vec::new())?;
            let report = certify_ride_batched(
                &plan,
                &pc,
                &outputs,
                &cost,
                &ride_opts,
                Some(&mut batch),
                &mut |_| {},
            )?;
            v["ride"] = report.map_or(serde_json::Value::Null, |r| ride_json(&pc, &r));
        }
        Ok(json_text(&v))
    })
}

/// `certify(ride=True, ...)`'s options: the outputs (empty: all), the gap,
/// the time limit per interval (s) and the sub-box limit.
#[derive(FromPyObject)]
#[pyo3(from_item_all)]
pub struct RideRequest {
    outputs: Vec<String>,
    gap: f64,
    time_limit: Option<f64>,
    max_boxes: u64,
}

/// Seconds → a limit; a bad value is named with its argument.
fn seconds(name: &str, t: Option<f64>) -> Result<Option<Duration>, Error> {
    match t {
        None => Ok(None),
        Some(t) if t.is_finite() && t > 0.0 => Ok(Some(Duration::from_secs_f64(t))),
        Some(t) => Err(bad_input(format!(
            "{name}={t}: write a positive number of seconds, e.g. 60"
        ))),
    }
}

/// `worst-case --sweep FILE --json` (or the sweep's text).
#[pyfunction]
#[pyo3(signature = (file, text, metric, backend, precision, steps, seeds, max_iters))]
#[allow(clippy::too_many_arguments)]
pub fn worst_case(
    py: Python<'_>,
    file: Option<PathBuf>,
    text: Option<String>,
    metric: String,
    backend: String,
    precision: String,
    steps: u32,
    seeds: usize,
    max_iters: u64,
) -> PyResult<String> {
    compute(py, || {
        let plan = read_plan(file.as_deref(), text.as_deref())?;
        let metric = match metric.as_str() {
            "spectral_abscissa" => WorstMetric::SpectralAbscissa,
            "iso_margin" => WorstMetric::IsoMargin,
            m => {
                return Err(bad_input(format!(
                    "metric=\"{m}\": write \"spectral_abscissa\" or \"iso_margin\""
                )))
            }
        };
        if steps < 2 || seeds == 0 || max_iters == 0 {
            return Err(bad_input(format!(
                "steps must be ≥ 2, seeds ≥ 1 and max_iters ≥ 1 (got {steps}, {seeds}, {max_iters})"
            )));
        }
        let opts = WorstCaseOptions {
            steps,
            seeds,
            max_iters,
            ..WorstCaseOptions::default()
        };
        let mut notes = Vec::new();
        let mut b = open_backend(
            backend_choice(&backend)?,
            precision_choice(&precision)?,
            None,
            &mut notes,
        )?;
        for n in &notes {
            eprintln!("note: {n}");
        }
        let w = search_worst_case(&plan, metric, &mut b, &opts)?;
        let unit = worst_case_unit(&plan, metric);
        Ok(json_text(&worst_case_json(&plan, &w, &unit, &b)))
    })
}

/// `design robust --sweep FILE --json` (or the sweep's text): the robust
/// state feedback over the box (`method` "tuned" or "lmi") and the
/// baseline, each certified.
#[pyfunction]
#[pyo3(signature = (file, text, method, gap, ride_time_limit, ride_max_boxes, tune_time_limit, backend))]
#[allow(clippy::too_many_arguments)]
pub fn design_robust(
    py: Python<'_>,
    file: Option<PathBuf>,
    text: Option<String>,
    method: String,
    gap: f64,
    ride_time_limit: Option<f64>,
    ride_max_boxes: u64,
    tune_time_limit: f64,
    backend: String,
) -> PyResult<String> {
    compute(py, || {
        let plan = read_plan(file.as_deref(), text.as_deref())?;
        let method = match method.as_str() {
            "tuned" => Method::Tuned,
            "lmi" => Method::Lmi,
            m => {
                return Err(bad_input(format!(
                    "method=\"{m}\": write \"tuned\" or \"lmi\""
                )))
            }
        };
        if !(gap > 0.0 && gap < 1.0) {
            return Err(bad_input(format!(
                "gap={gap}: write a relative gap in (0, 1), e.g. 1e-2"
            )));
        }
        let tune_limit = seconds("tune_time_limit", Some(tune_time_limit))?.expect("given");
        let opts = DesignOptions {
            method,
            ride: RideOptions {
                gap,
                time_limit: seconds("ride_time_limit", ride_time_limit)?,
                max_boxes: ride_max_boxes,
            },
            tune: TuneOptions {
                time_limit: tune_limit,
                ..TuneOptions::default()
            },
            ..DesignOptions::default()
        };
        let mut notes = Vec::new();
        let mut batch = match method {
            Method::Tuned => Some(open_backend(
                backend_choice(&backend)?,
                PrecisionChoice::Auto,
                None,
                &mut notes,
            )?),
            Method::Lmi => None,
        };
        for n in &notes {
            eprintln!("design robust: {n}");
        }
        let report = design_robust_batched(&plan, &opts, batch.as_mut(), &mut |_| {})?;
        Ok(json_text(&design_json(&report)))
    })
}
