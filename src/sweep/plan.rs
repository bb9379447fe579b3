//! Sweep files (`sweeps/*.toml`): the raw serde image (`deny_unknown_fields`,
//! spans for line numbers) and the validated [`Plan`] a run executes.
//!
//! ```toml
//! suspension = "active"          # rigid | passive | active | blind
//! vehicle = "my-vehicle.toml"    # optional; default the built-in TRACV
//! # or, instead of both: any model file (parameters by their names, gain
//! # entries as K[i,j]); a relative path is taken from the sweep file's folder
//! # model = "models/quarter-car.toml"
//!
//! [[axis]]                       # a full-factorial grid, axis 0 varies fastest
//! param = "path.h_r"
//! scale = [0.0, 2.0]             # relative to nominal; or value = [lo, hi]
//! steps = 512
//! spacing = "linear"             # or "log"
//!
//! [samples]                      # or Monte Carlo instead of axes
//! count = 1000000
//! seed = 1
//! interval_width = 0.01          # optional: samples a 95 % interval this wide needs
//! [[samples.param]]
//! param = "derivatives.CL_h"
//! normal = 0.10                  # relative sigma; or uniform = [lo, hi] (scale)
//!
//! [metrics]                      # all optional
//! ride = true                    # frequency-response metrics
//! eigenvalues = false
//! stations = ["cg", "rear"]      # names in the vehicle file, or positions in chords
//! f_min_hz = 0.05
//! f_max_hz = 80.0
//! boundary = "reduced-comfort"
//! exposure = "1h"
//!
//! [output]
//! format = "csv"                 # csv | npy | both
//! points = true                  # write every point's row (default: up to
//!                                # DEFAULT_ROWS_LIMIT points); false: only the
//!                                # reductions (summary, maps, histograms)
//! ```
use crate::error::{ErrorKind, Kinded};
use std::path::{Path, PathBuf};

use serde::Deserialize;
use toml::Spanned;

use crate::analysis::iso2631::{Boundary1978, Exposure};
use crate::eval::metrics::GridAxis;
use crate::family::parametric::{MAX_OUTPUTS, MAX_STATES};
use crate::family::{Family, FamilyError};
use crate::lti::model::{Model, ModelError};
use crate::vehicle::file::{Station, Vehicle, VehicleError};
use crate::vehicle::statespace::{Gains, Springs, Suspension};

/// Most points a sweep may have.
pub const MAX_POINTS: u64 = 1_000_000_000;
/// Above this many points a sweep writes no per-point rows unless its file
/// says `[output] points = true`: only the reductions (`reduce.rs`), whose
/// size does not depend on the number of points.
pub const DEFAULT_ROWS_LIMIT: u64 = 10_000_000;
/// Most points written as CSV (one text row each); beyond this use npy.
pub const MAX_CSV_POINTS: u64 = 20_000_000;

/// Why a sweep file was refused.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error("cannot read sweep file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{origin}: {message}")]
    Syntax { origin: String, message: String },
    #[error("{origin}, line {line}: `{key}`: {message}")]
    Value {
        origin: String,
        line: usize,
        key: String,
        message: String,
    },
    #[error("{origin}: vehicle: {source}")]
    Vehicle {
        origin: String,
        source: Box<VehicleError>,
    },
    #[error("{origin}: model: {source}")]
    Model {
        origin: String,
        source: Box<ModelError>,
    },
    #[error("{origin}: {source}")]
    Family {
        origin: String,
        source: Box<FamilyError>,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPlan {
    title: Option<String>,
    vehicle: Option<Spanned<String>>,
    model: Option<Spanned<String>>,
    suspension: Option<Spanned<String>>,
    #[serde(default)]
    axis: Vec<RawAxis>,
    samples: Option<RawSamples>,
    #[serde(default)]
    design: RawDesign,
    #[serde(default)]
    metrics: RawMetrics,
    #[serde(default)]
    output: RawOutput,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAxis {
    param: Spanned<String>,
    scale: Option<Spanned<[f64; 2]>>,
    value: Option<Spanned<[f64; 2]>>,
    steps: Spanned<i64>,
    spacing: Option<Spanned<String>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSamples {
    count: Spanned<i64>,
    seed: Option<u64>,
    interval_width: Option<Spanned<f64>>,
    param: Vec<RawSampleParam>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSampleParam {
    param: Spanned<String>,
    normal: Option<Spanned<f64>>,
    uniform: Option<Spanned<[f64; 2]>>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
#[allow(non_snake_case)]
struct RawDesign {
    gains: Option<Spanned<[[f64; 6]; 2]>>,
    K1_ftlb_per_rad: Option<f64>,
    K2_ftlb_per_rad: Option<f64>,
    B1_ftlbs_per_rad: Option<f64>,
    B2_ftlbs_per_rad: Option<f64>,
}

impl RawDesign {
    fn is_empty(&self) -> bool {
        self.gains.is_none()
            && self.K1_ftlb_per_rad.is_none()
            && self.K2_ftlb_per_rad.is_none()
            && self.B1_ftlbs_per_rad.is_none()
            && self.B2_ftlbs_per_rad.is_none()
    }
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawMetrics {
    ride: Option<bool>,
    eigenvalues: Option<bool>,
    stations: Option<Spanned<Vec<toml::Value>>>,
    f_min_hz: Option<Spanned<f64>>,
    f_max_hz: Option<Spanned<f64>>,
    frequencies: Option<Spanned<i64>>,
    boundary: Option<Spanned<String>>,
    exposure: Option<Spanned<String>>,
    max_qr_iterations: Option<Spanned<i64>>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawOutput {
    format: Option<Spanned<String>>,
    points: Option<Spanned<bool>>,
}

/// One validated grid axis: its name as the sweep file writes it, and the
/// axis in the kernels' form (parameter index, lo, hi, steps, log; values are
/// actual parameter values, or the factor for a `path.*` scale).
#[derive(Clone, Debug)]
pub struct Axis {
    pub name: String,
    pub grid: GridAxis,
}

/// A sampling distribution, in actual parameter values.
#[derive(Clone, Debug)]
pub enum Distribution {
    /// Normal with mean `mean` and standard deviation `sigma`.
    Normal { mean: f64, sigma: f64 },
    /// Uniform on [lo, hi].
    Uniform { lo: f64, hi: f64 },
}

/// Monte Carlo sampling.
#[derive(Clone, Debug)]
pub struct Samples {
    pub count: u64,
    pub seed: u64,
    /// Full width of the 95 % interval on P(unstable) the user wants: the summary
    /// says how many samples that would need at the estimated probability.
    pub interval_width: Option<f64>,
    /// One per parameter (the family's order).
    pub distributions: Vec<Distribution>,
}

/// Either a grid or random samples.
#[derive(Clone, Debug)]
pub enum Points {
    Grid(Vec<Axis>),
    Samples(Samples),
}

/// Which metrics to compute.
#[derive(Clone, Debug)]
pub struct MetricChoice {
    pub ride: bool,
    pub eigenvalues: bool,
    pub f_min_hz: f64,
    pub f_max_hz: f64,
    pub boundary: Boundary1978,
    pub exposure: Exposure,
    pub max_qr_iterations: u32,
}

/// Output formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Formats {
    pub csv: bool,
    pub npy: bool,
    /// Write per-point rows (points files, rows-mode checkpoint); false:
    /// reductions only.
    pub rows: bool,
}

/// A validated sweep.
#[derive(Clone, Debug)]
pub struct Plan {
    pub title: String,
    pub source: String,
    pub family: Family,
    pub points: Points,
    pub metrics: MetricChoice,
    pub formats: Formats,
}

impl Plan {
    /// Number of points.
    pub fn count(&self) -> u64 {
        match &self.points {
            Points::Grid(axes) => axes.iter().map(|a| a.grid.steps as u64).product(),
            Points::Samples(s) => s.count,
        }
    }

    pub fn from_file(path: &Path) -> Result<Plan, PlanError> {
        let text = std::fs::read_to_string(path).map_err(|source| PlanError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Plan::from_toml(&text, &path.display().to_string(), path.parent())
    }

    /// Parse and validate; a relative `vehicle` path is taken from `base_dir`.
    pub fn from_toml(text: &str, origin: &str, base_dir: Option<&Path>) -> Result<Plan, PlanError> {
        let raw = parse_raw(text, origin)?;
        let src = PlanSource {
            text,
            origin,
            base_dir,
        };
        let model = load_model(&raw, &src)?;
        let suspension = parse_suspension(&raw, model.is_some(), &src)?;
        let vehicle = load_vehicle(&raw, &src)?;
        let stations = parse_stations(&raw.metrics, &vehicle, &src)?;
        let metrics = parse_metrics(&raw.metrics, &src)?;
        let (gains, springs) = parse_design(&raw.design, &vehicle, &src)?;
        let (names, spans) = point_parameters(&raw, &src)?;
        let built = match model {
            Some(model) => Family::from_model(model, &names),
            None => Family::new(vehicle, suspension, &names, stations, gains, springs),
        };
        let family = built.map_err(|e| src.family_error(e, &names, &spans))?;
        let nominal = family.nominal();
        let points = match &raw.samples {
            Some(s) => parse_samples(s, &family, &nominal, &src)?,
            None => parse_grid(&raw.axis, &family, &nominal, &src)?,
        };
        let formats = parse_formats(&raw.output, &points, &src)?;
        check_kernels(&family, metrics.ride, &src)?;
        let plan = Plan {
            title: raw.title.unwrap_or_else(|| origin.to_string()),
            source: origin.to_string(),
            family,
            points,
            metrics,
            formats,
        };
        if plan.formats.rows && plan.formats.csv && plan.count() > MAX_CSV_POINTS {
            return Err(src.err(0..0, "output.format", format!(
                "{} points would make a CSV of about {} GB; write [output] format = \"npy\" (numpy reads it with np.load), or points = false for the reductions only",
                plan.count(),
                plan.count() * 200 / 1_000_000_000
            )));
        }
        Ok(plan)
    }
}

/// Where a sweep file came from: its text (for line numbers in errors), its
/// name, and the folder relative paths in it are taken from.
struct PlanSource<'a> {
    text: &'a str,
    origin: &'a str,
    base_dir: Option<&'a Path>,
}

impl PlanSource<'_> {
    /// The error for a bad value at `span`, naming its key and line.
    fn err(&self, span: std::ops::Range<usize>, key: &str, message: String) -> PlanError {
        PlanError::Value {
            origin: self.origin.into(),
            line: self.text[..span.start.min(self.text.len())]
                .matches('\n')
                .count()
                + 1,
            key: key.into(),
            message,
        }
    }

    /// A path named in the file: a relative one that does not exist from the
    /// working directory is taken from the sweep file's folder.
    fn resolve(&self, p: &str) -> PathBuf {
        let path = PathBuf::from(p);
        match self.base_dir {
            Some(b) if path.is_relative() && !path.exists() => b.join(path),
            _ => path,
        }
    }

    /// A family refused: a parameter's fault points at its `param` line, any
    /// other at the file.
    fn family_error(
        &self,
        e: FamilyError,
        names: &[String],
        spans: &[std::ops::Range<usize>],
    ) -> PlanError {
        match &e {
            FamilyError::UnknownParameter { name, .. }
            | FamilyError::NotApplicable { name, .. }
            | FamilyError::Duplicate(name) => {
                let i = names.iter().position(|n| n == name).unwrap_or(0);
                self.err(spans[i].clone(), "param", e.to_string())
            }
            _ => PlanError::Family {
                origin: self.origin.into(),
                source: Box::new(e),
            },
        }
    }
}

/// Parse the TOML into its raw serde image (unknown keys refused).
fn parse_raw(text: &str, origin: &str) -> Result<RawPlan, PlanError> {
    toml::from_str(text).map_err(|e| PlanError::Syntax {
        origin: origin.into(),
        message: e.to_string().trim_end().into(),
    })
}

/// Load the `model` file, if any, refusing the keys that only a built-in
/// vehicle sweep takes and a model too large for the kernels.
fn load_model(raw: &RawPlan, src: &PlanSource) -> Result<Option<Model>, PlanError> {
    let Some(file) = &raw.model else {
        return Ok(None);
    };
    for (given, key) in [
        (raw.suspension.as_ref().map(|s| s.span()), "suspension"),
        (raw.vehicle.as_ref().map(|s| s.span()), "vehicle"),
        (
            raw.metrics.stations.as_ref().map(|s| s.span()),
            "metrics.stations",
        ),
    ] {
        if let Some(span) = given {
            return Err(src.err(span, key, format!("a sweep of a model file has no `{key}` (the model names its own outputs): delete it, or delete `model`")));
        }
    }
    if !raw.design.is_empty() {
        return Err(src.err(file.span(), "design", "a sweep of a model file takes its gains from the model's [feedback] or [lqr] table: delete [design], or sweep K[i,j] entries".into()));
    }
    let model = Model::load(&src.resolve(file.get_ref())).map_err(|source| PlanError::Model {
        origin: src.origin.into(),
        source: Box::new(source),
    })?;
    if model.n_states() > MAX_STATES || model.outputs.len() > MAX_OUTPUTS {
        return Err(src.err(file.span(), "model", format!(
            "the model `{}` has {} states and {} outputs; the sweep kernels hold at most {MAX_STATES} states and {MAX_OUTPUTS} outputs (`analyze --model` has no limit)",
            model.name, model.n_states(), model.outputs.len()
        )));
    }
    Ok(Some(model))
}

/// The built-in vehicle's suspension; a model sweep needs none.
fn parse_suspension(
    raw: &RawPlan,
    has_model: bool,
    src: &PlanSource,
) -> Result<Suspension, PlanError> {
    match (&raw.suspension, has_model) {
        (Some(s), _) => s
            .get_ref()
            .parse()
            .map_err(|m: String| src.err(s.span(), "suspension", m)),
        (None, true) => Ok(Suspension::Rigid), // unused for a model
        (None, false) => Err(src.err(
            0..0,
            "suspension",
            "write suspension = \"rigid\", \"passive\", \"active\" or \"blind\" (the built-in vehicle), or model = \"FILE\" (a model file)".into(),
        )),
    }
}

/// The `vehicle` file, or the built-in TRACV when none is named.
fn load_vehicle(raw: &RawPlan, src: &PlanSource) -> Result<Vehicle, PlanError> {
    match &raw.vehicle {
        None => Ok(Vehicle::tracv_1977()),
        Some(p) if p.get_ref() == "builtin" || p.get_ref() == "tracv-1977" => {
            Ok(Vehicle::tracv_1977())
        }
        Some(p) => {
            Vehicle::from_file(&src.resolve(p.get_ref())).map_err(|source| PlanError::Vehicle {
                origin: src.origin.into(),
                source: Box::new(source),
            })
        }
    }
}

/// The stations whose accelerations are output rows: names in the vehicle
/// file or positions in chords, at most `MAX_OUTPUTS - 2` of them.
fn parse_stations(
    m: &RawMetrics,
    vehicle: &Vehicle,
    src: &PlanSource,
) -> Result<Vec<Station>, PlanError> {
    let Some(list) = &m.stations else {
        return Ok(["cg", "rear"]
            .iter()
            .filter_map(|n| vehicle.station(n))
            .collect::<Vec<_>>());
    };
    let mut out = Vec::new();
    for item in list.get_ref() {
        let st = match item {
            toml::Value::String(n) => vehicle.station(n).ok_or_else(|| {
                let known: Vec<_> = vehicle.stations.iter().map(|s| s.name.as_str()).collect();
                src.err(list.span(), "metrics.stations", format!("no station `{n}` in the vehicle file (it has {}); or give a position in chords", known.join(", ")))
            })?,
            toml::Value::Float(x) if x.is_finite() => Station { name: format!("x{x}"), x: *x },
            toml::Value::Integer(x) => Station { name: format!("x{x}"), x: *x as f64 },
            other => return Err(src.err(list.span(), "metrics.stations", format!("`{other}` is neither a station name nor a position"))),
        };
        out.push(st);
    }
    // Each station is one output row (its acceleration) beside the
    // two gaps; the backends hold at most MAX_OUTPUTS rows.
    let rows = out.len() + 2;
    if rows > MAX_OUTPUTS {
        return Err(src.err(
            list.span(),
            "metrics.stations",
            format!(
                "{} stations give {rows} output rows ({} accelerations and the 2 gaps); the backends hold at most {}: name at most {} stations (split the rest into another sweep file)",
                out.len(),
                out.len(),
                MAX_OUTPUTS,
                MAX_OUTPUTS - 2
            ),
        ));
    }
    Ok(out)
}

/// The `[metrics]` choices: which metrics, the frequency band, the comfort
/// boundary and exposure, the eigenvalue iteration cap.
fn parse_metrics(m: &RawMetrics, src: &PlanSource) -> Result<MetricChoice, PlanError> {
    let f_min = m
        .f_min_hz
        .as_ref()
        .map(|s| (*s.get_ref(), s.span()))
        .unwrap_or((0.05, 0..0));
    let f_max = m
        .f_max_hz
        .as_ref()
        .map(|s| (*s.get_ref(), s.span()))
        .unwrap_or((80.0, 0..0));
    if !(f_min.0 >= 1e-6 && f_min.0 <= 1e6) {
        return Err(src.err(
            f_min.1,
            "metrics.f_min_hz",
            format!(
                "{} Hz: write a frequency between 1e-6 and 1e6 Hz, such as 0.05",
                f_min.0
            ),
        ));
    }
    if !(f_max.0 > f_min.0 && f_max.0 <= 1e6) {
        return Err(src.err(
            f_max.1,
            "metrics.f_max_hz",
            format!(
                "{} Hz must exceed f_min_hz = {} Hz and be at most 1e6 Hz",
                f_max.0, f_min.0
            ),
        ));
    }
    if let Some(n) = &m.frequencies {
        return Err(src.err(
            n.span(),
            "metrics.frequencies",
            "ride metrics no longer use a frequency grid (totals are exact Lyapunov values, \
             bands and peaks use nodes placed from each point's poles): delete this key"
                .to_string(),
        ));
    }
    let boundary = match &m.boundary {
        None => Boundary1978::ReducedComfort,
        Some(b) => b
            .get_ref()
            .parse()
            .map_err(|e| src.err(b.span(), "metrics.boundary", format!("{e}")))?,
    };
    let exposure = match &m.exposure {
        None => Exposure::H1,
        Some(x) => x
            .get_ref()
            .parse()
            .map_err(|e| src.err(x.span(), "metrics.exposure", format!("{e}")))?,
    };
    let max_qr_iterations = match &m.max_qr_iterations {
        None => 0,
        Some(n) if (1..=100_000).contains(n.get_ref()) => *n.get_ref() as u32,
        Some(n) => {
            return Err(src.err(
                n.span(),
                "metrics.max_qr_iterations",
                "write 1 to 100000 (or leave it out for 30 per eigenvalue)".into(),
            ))
        }
    };
    Ok(MetricChoice {
        ride: m.ride.unwrap_or(true),
        eigenvalues: m.eigenvalues.unwrap_or(false),
        f_min_hz: f_min.0,
        f_max_hz: f_max.0,
        boundary,
        exposure,
        max_qr_iterations,
    })
}

/// The `[design]` overrides of the built-in vehicle: gains, and springs and
/// dampers (each unnamed one the vehicle's own).
fn parse_design(
    d: &RawDesign,
    vehicle: &Vehicle,
    src: &PlanSource,
) -> Result<(Option<Gains>, Option<Springs>), PlanError> {
    let gains = match &d.gains {
        None => None,
        Some(g) => {
            if g.get_ref().iter().flatten().any(|x| !x.is_finite()) {
                return Err(src.err(
                    g.span(),
                    "design.gains",
                    "every gain must be a finite number".into(),
                ));
            }
            Some(Gains::from_fn(|r, c| g.get_ref()[r][c]))
        }
    };
    let springs = if d.K1_ftlb_per_rad.is_some()
        || d.K2_ftlb_per_rad.is_some()
        || d.B1_ftlbs_per_rad.is_some()
        || d.B2_ftlbs_per_rad.is_some()
    {
        let s = Springs::of(vehicle);
        let s = Springs {
            k1: d.K1_ftlb_per_rad.unwrap_or(s.k1),
            k2: d.K2_ftlb_per_rad.unwrap_or(s.k2),
            b1: d.B1_ftlbs_per_rad.unwrap_or(s.b1),
            b2: d.B2_ftlbs_per_rad.unwrap_or(s.b2),
        };
        if ![s.k1, s.k2].iter().all(|x| x.is_finite() && *x >= 0.0)
            || ![s.b1, s.b2].iter().all(|x| x.is_finite() && *x > 0.0)
        {
            return Err(src.err(0..0, "design", "springs must be ≥ 0 and dampers > 0".into()));
        }
        Some(s)
    } else {
        None
    };
    Ok((gains, springs))
}

/// The swept parameters' names and spans: the grid's axes or the samples'
/// parameters, exactly one of the two.
fn point_parameters(
    raw: &RawPlan,
    src: &PlanSource,
) -> Result<(Vec<String>, Vec<std::ops::Range<usize>>), PlanError> {
    match (&raw.axis.is_empty(), &raw.samples) {
        (false, Some(_)) => Err(src.err(
            0..0,
            "samples",
            "a sweep has either [[axis]] entries or [samples], not both".into(),
        )),
        (true, None) => Err(src.err(
            0..0,
            "axis",
            "no points: add [[axis]] entries (a grid) or a [samples] table (Monte Carlo)".into(),
        )),
        (false, None) => Ok(raw
            .axis
            .iter()
            .map(|a| (a.param.get_ref().clone(), a.param.span()))
            .unzip()),
        (true, Some(s)) => {
            if s.param.is_empty() {
                return Err(src.err(
                    s.count.span(),
                    "samples.param",
                    "add at least one [[samples.param]] with a distribution".into(),
                ));
            }
            Ok(s.param
                .iter()
                .map(|p| (p.param.get_ref().clone(), p.param.span()))
                .unzip())
        }
    }
}

/// Monte Carlo points: the count, one distribution per parameter, the
/// interval width wanted.
fn parse_samples(
    s: &RawSamples,
    family: &Family,
    nominal: &[f64],
    src: &PlanSource,
) -> Result<Points, PlanError> {
    let count = *s.count.get_ref();
    if !(1..=MAX_POINTS as i64).contains(&count) {
        return Err(src.err(
            s.count.span(),
            "samples.count",
            format!("{count} samples: write 1 to {MAX_POINTS}"),
        ));
    }
    let mut distributions = Vec::new();
    for (k, p) in s.param.iter().enumerate() {
        distributions.push(parse_distribution(k, p, nominal[k], family, src)?);
    }
    let interval_width = match &s.interval_width {
        None => None,
        Some(w) if *w.get_ref() > 0.0 && *w.get_ref() < 1.0 => Some(*w.get_ref()),
        Some(w) => {
            return Err(src.err(
                w.span(),
                "samples.interval_width",
                format!(
                    "{}: write the full width of the 95 % interval, between 0 and 1 (e.g. 0.01)",
                    w.get_ref()
                ),
            ))
        }
    };
    Ok(Points::Samples(Samples {
        count: count as u64,
        seed: s.seed.unwrap_or(1),
        interval_width,
        distributions,
    }))
}

/// One sampled parameter's distribution, in actual values: a normal with a
/// sigma relative to `mean`, or a uniform in scale factors.
fn parse_distribution(
    k: usize,
    p: &RawSampleParam,
    mean: f64,
    family: &Family,
    src: &PlanSource,
) -> Result<Distribution, PlanError> {
    let key = format!("samples.param `{}`", p.param.get_ref());
    let dist = match (&p.normal, &p.uniform) {
        (Some(sd), None) => {
            let sd_rel = *sd.get_ref();
            if !(sd_rel > 0.0 && (sd_rel * mean.abs()).is_finite()) {
                return Err(src.err(
                    sd.span(),
                    &key,
                    format!(
                        "normal = {sd_rel}: write a positive relative sigma, e.g. 0.1 for 10 %"
                    ),
                ));
            }
            if mean == 0.0 {
                return Err(src.err(sd.span(), &key, "its nominal value is 0, so a relative sigma means nothing; use uniform = [lo, hi] in absolute terms".into()));
            }
            Distribution::Normal {
                mean,
                sigma: sd_rel * mean.abs(),
            }
        }
        (None, Some(u)) => {
            let [a, b] = *u.get_ref();
            if !(a.is_finite() && b.is_finite() && a < b) {
                return Err(src.err(
                    u.span(),
                    &key,
                    format!("uniform = [{a}, {b}]: write [lo, hi] scale factors with lo < hi"),
                ));
            }
            let (lo, hi) = if family.is_scale(k) || mean == 0.0 {
                (a, b)
            } else {
                let (x, y) = (a * mean, b * mean);
                if !(x.is_finite() && y.is_finite()) {
                    return Err(src.err(u.span(), &key, format!("uniform = [{a}, {b}] times the nominal {mean} overflows: write smaller factors")));
                }
                (x.min(y), x.max(y))
            };
            Distribution::Uniform { lo, hi }
        }
        _ => {
            return Err(src.err(
                p.param.span(),
                &key,
                "give exactly one of normal = sigma_rel or uniform = [lo, hi]".into(),
            ))
        }
    };
    Ok(dist)
}

/// Grid points: every axis validated, at most `MAX_POINTS` in all.
fn parse_grid(
    raw_axes: &[RawAxis],
    family: &Family,
    nominal: &[f64],
    src: &PlanSource,
) -> Result<Points, PlanError> {
    let mut axes = Vec::new();
    let mut total: u64 = 1;
    for (k, a) in raw_axes.iter().enumerate() {
        let axis = parse_axis(k, a, family.is_scale(k), nominal[k], src)?;
        total = total.saturating_mul(axis.grid.steps as u64);
        axes.push(axis);
    }
    if total > MAX_POINTS {
        return Err(src.err(
            0..0,
            "axis",
            format!(
                "the grid has {total} points; at most {MAX_POINTS} are allowed: use fewer steps"
            ),
        ));
    }
    Ok(Points::Grid(axes))
}

/// One grid axis: steps, spacing, and the range in actual values (a scale
/// range times the nominal, unless the parameter is itself a scale).
fn parse_axis(
    k: usize,
    a: &RawAxis,
    is_scale: bool,
    nominal: f64,
    src: &PlanSource,
) -> Result<Axis, PlanError> {
    let name = a.param.get_ref().clone();
    let key = format!("axis `{name}`");
    let steps = *a.steps.get_ref();
    if !(1..=1_000_000_000).contains(&steps) {
        return Err(src.err(
            a.steps.span(),
            &format!("{key} steps"),
            format!("{steps} steps: write a whole number ≥ 2 (1 pins the parameter at lo)"),
        ));
    }
    let log = match a.spacing.as_ref().map(|s| s.get_ref().as_str()) {
        None | Some("linear") => false,
        Some("log") => true,
        Some(other) => {
            return Err(src.err(
                a.spacing.as_ref().unwrap().span(),
                &format!("{key} spacing"),
                format!("`{other}`: write \"linear\" or \"log\""),
            ))
        }
    };
    let (lo, hi, span) =
        match (&a.scale, &a.value) {
            (Some(s), None) => {
                let [x, y] = *s.get_ref();
                if is_scale {
                    (x, y, s.span())
                } else if nominal == 0.0 {
                    return Err(src.err(
                        s.span(),
                        &format!("{key} scale"),
                        "its nominal value is 0, so a scale range is empty; write value = [lo, hi]"
                            .into(),
                    ));
                } else {
                    (x * nominal, y * nominal, s.span())
                }
            }
            (None, Some(v)) => {
                let [x, y] = *v.get_ref();
                (x, y, v.span())
            }
            _ => return Err(src.err(
                a.param.span(),
                &key,
                "give exactly one of scale = [lo, hi] (relative to nominal) or value = [lo, hi]"
                    .into(),
            )),
        };
    if !(lo.is_finite() && hi.is_finite() && (hi - lo).is_finite()) {
        return Err(src.err(span, &key, "the range must be finite numbers".into()));
    }
    if lo == hi && steps > 1 {
        return Err(src.err(
            span,
            &key,
            format!("the range [{lo}, {hi}] is empty: make lo and hi differ, or use steps = 1"),
        ));
    }
    if log && !(lo * hi > 0.0) {
        return Err(src.err(
            span,
            &key,
            format!("log spacing needs lo and hi of one sign and non-zero, got [{lo}, {hi}]"),
        ));
    }
    Ok(Axis {
        name,
        grid: GridAxis {
            param: k,
            lo,
            hi,
            steps: steps as u32,
            log,
        },
    })
}

/// The `[output]` formats, and whether to write per-point rows (by default
/// only up to `DEFAULT_ROWS_LIMIT` points).
fn parse_formats(
    output: &RawOutput,
    points: &Points,
    src: &PlanSource,
) -> Result<Formats, PlanError> {
    let formats = match output
        .format
        .as_ref()
        .map(|f| (f.get_ref().as_str(), f.span()))
    {
        None | Some(("csv", _)) => Formats {
            csv: true,
            npy: false,
            rows: true,
        },
        Some(("npy", _)) => Formats {
            csv: false,
            npy: true,
            rows: true,
        },
        Some(("both", _)) => Formats {
            csv: true,
            npy: true,
            rows: true,
        },
        Some((other, span)) => {
            return Err(src.err(
                span,
                "output.format",
                format!("`{other}`: write \"csv\", \"npy\" or \"both\""),
            ))
        }
    };
    let count = match points {
        Points::Grid(axes) => axes.iter().map(|a| a.grid.steps as u64).product(),
        Points::Samples(s) => s.count,
    };
    let rows_asked = output.points.as_ref().map(|p| *p.get_ref());
    Ok(Formats {
        rows: rows_asked.unwrap_or(count <= DEFAULT_ROWS_LIMIT),
        ..formats
    })
}

/// Refuse a family the kernels cannot run: one with no polynomial form, or a
/// model whose ride metrics they cannot compute.
fn check_kernels(family: &Family, ride: bool, src: &PlanSource) -> Result<(), PlanError> {
    // The kernels need the polynomial form: refuse here, with the file's
    // name, a family that has none.
    if let Err(e) = family.parametric() {
        return Err(PlanError::Family {
            origin: src.origin.into(),
            source: Box::new(e),
        });
    }
    if ride && family.model().is_some() {
        let why = match family.model().map(|f| f.model.noises.len()) {
            Some(1) => family.judged().err(),
            Some(0) => {
                Some("the model has no noise input, so there is nothing to take an rms of".into())
            }
            Some(n) => Some(format!(
                "the model has {n} noise inputs; the sweep kernels take one"
            )),
            None => None,
        };
        if let Some(why) = why {
            return Err(src.err(0..0, "metrics.ride", format!("{why}: write [metrics] ride = false for a stability-only sweep (`analyze --model` computes the rms at one point)")));
        }
    }
    Ok(())
}

impl Kinded for PlanError {
    /// Every sweep file error is bad input, a missing file included.
    fn kind(&self) -> ErrorKind {
        ErrorKind::BadInput
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GRID: &str = r#"
suspension = "active"
[[axis]]
param = "path.h_r"
scale = [0.0, 2.0]
steps = 64
[[axis]]
param = "derivatives.CL_h"
scale = [0.7, 1.3]
steps = 8
"#;

    #[test]
    fn grid_plan_validates() {
        let p = Plan::from_toml(GRID, "g.toml", None).unwrap();
        assert_eq!(p.count(), 512);
        let Points::Grid(axes) = &p.points else {
            panic!()
        };
        assert_eq!((axes[0].grid.lo, axes[0].grid.hi), (0.0, 2.0));
        assert!(
            (axes[1].grid.lo / p.family.tracv().unwrap().vehicle.derivatives.CL_h - 0.7).abs()
                < 1e-12
        );
    }

    #[test]
    fn errors_name_key_and_line() {
        let bad = GRID.replace("steps = 64", "steps = 0");
        let e = Plan::from_toml(&bad, "g.toml", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 6") && e.contains("steps"), "{e}");
        let bad = GRID.replace("path.h_r", "path.h_q");
        let e = Plan::from_toml(&bad, "g.toml", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 4") && e.contains("path.h_r"), "{e}");
        let bad = GRID.replace("scale = [0.0, 2.0]", "scale = [1.0, 1.0]");
        let e = Plan::from_toml(&bad, "g.toml", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("empty"), "{e}");
        let bad = GRID.replace("suspension", "suspensoin");
        let e = Plan::from_toml(&bad, "g.toml", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("suspensoin"), "{e}");
        let bad = GRID.replace("steps = 8", "steps = 800000000");
        let e = Plan::from_toml(&bad, "g.toml", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("at most"), "{e}");
    }

    #[test]
    fn the_removed_frequencies_key_is_refused_with_a_reason() {
        let f = format!("{GRID}\n[metrics]\nfrequencies = 256\n");
        let e = Plan::from_toml(&f, "g.toml", None).unwrap_err().to_string();
        assert!(
            e.contains("metrics.frequencies") && e.contains("delete this key"),
            "{e}"
        );
    }

    #[test]
    fn overflowing_ranges_are_refused() {
        // Inputs the parser fuzz test found: each would overflow a later computation.
        let f = format!("{GRID}\n[metrics]\nf_min_hz = 1e-300\nf_max_hz = 1e308\n");
        assert!(Plan::from_toml(&f, "g", None)
            .unwrap_err()
            .to_string()
            .contains("f_min_hz"));
        let v = GRID.replace("scale = [0.0, 2.0]", "value = [1e308, -1e308]");
        assert!(Plan::from_toml(&v, "g", None)
            .unwrap_err()
            .to_string()
            .contains("finite"));
        let mc = "suspension = \"passive\"\n[samples]\ncount = 10\n[[samples.param]]\nparam = \"passive.K1_ftlb_per_rad\"\n";
        let n = format!("{mc}normal = 1e308\n");
        assert!(Plan::from_toml(&n, "g", None)
            .unwrap_err()
            .to_string()
            .contains("sigma"));
        let w = mc.replace("count = 10\n", "count = 10\ninterval_width = 2.0\n");
        let e = Plan::from_toml(&format!("{w}normal = 0.1\n"), "g", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("samples.interval_width"), "{e}");
        let u = format!("{mc}uniform = [-1e308, 1e308]\n");
        assert!(Plan::from_toml(&u, "g", None)
            .unwrap_err()
            .to_string()
            .contains("overflows"));
    }

    #[test]
    fn huge_runs_need_npy_or_write_reductions_only() {
        let big = GRID.replace("steps = 8", "steps = 400000");
        let rows = format!("{big}\n[output]\npoints = true\n");
        let e = Plan::from_toml(&rows, "g.toml", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("npy") && e.contains("points = false"), "{e}");
        let ok = format!("{big}\n[output]\nformat = \"npy\"\npoints = true\n");
        assert!(Plan::from_toml(&ok, "g.toml", None).unwrap().formats.rows);
        // Above the default limit, no rows unless asked for.
        let plan = Plan::from_toml(&big, "g.toml", None).unwrap();
        assert!(plan.count() > DEFAULT_ROWS_LIMIT && !plan.formats.rows);
        let small = Plan::from_toml(GRID, "g.toml", None).unwrap();
        assert!(small.formats.rows);
        let off = format!("{GRID}\n[output]\npoints = false\n");
        assert!(!Plan::from_toml(&off, "g.toml", None).unwrap().formats.rows);
    }
}
