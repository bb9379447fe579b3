//! The end of every whole run and of `merge`: from stored chunks (or a folded
//! reduction state) to the final files — the points files, the maps,
//! `summary.json` — and the typed conclusions a command prints ([`Assembled`]):
//! the run's statistics, the stability boundaries along each axis, and the
//! `--verify` comparison with the CPU reference, whose failure
//! ([`Assembled::verdict`]) is reported only after everything is written.
use std::ops::Range;
use std::path::{Path, PathBuf};

use crate::error::Error;

use crate::eval::metrics::{MetricSpec, RecordLayout};
use crate::eval::precision::Precision;
use crate::family::parametric::ParametricSystem;
use crate::sweep::outputs::maps;
use crate::sweep::outputs::summary::{self, AxisBoundary, Verification};
use crate::sweep::plan::Plan;
use crate::sweep::run::replay;
use crate::sweep::spec::{column_names, column_units};
use crate::sweep::store::checkpoint::Checkpoint;
use crate::sweep::store::output::{create_dir, write_atomic, PointFiles};
use crate::sweep::store::reduce::{Accumulator, RunStats};

/// Everything needed to assemble a run's final files from stored chunks.
pub struct Assembly<'a> {
    pub plan: &'a Plan,
    pub sys: &'a ParametricSystem,
    pub spec: &'a MetricSpec,
    pub out: &'a Path,
    /// Directory for the maps (default: `out`).
    pub figures: Option<&'a Path>,
    /// File name stem for maps written to `figures`.
    pub stem: &'a str,
    pub no_maps: bool,
    /// Points of the seeded pool to recompute on the CPU reference (0: none).
    pub verify: usize,
    /// "gpu" or "cpu".
    pub backend: &'a str,
    pub adapter: &'a str,
    pub precision: Precision,
    pub elapsed_s: f64,
    /// The run stopped early: the files hold what was completed.
    pub interrupted: bool,
}

/// Where a run's conclusions come from.
pub enum Source<'a> {
    /// Rows mode: these chunks, in order, from whichever checkpoint holds
    /// each (all of them, or the completed prefix); the points files are
    /// written from them.
    Chunks {
        ckpts: &'a [Checkpoint],
        chunks: Range<u64>,
    },
    /// Reductions mode: the folded state (no points files).
    State(Box<Accumulator>),
}

/// What an assembled run concluded, and where it is written.
pub struct Assembled {
    pub stats: RunStats,
    /// The contents of `summary.json`.
    pub summary: serde_json::Value,
    pub summary_path: PathBuf,
    /// The stability boundary along each grid axis through the nominal (none
    /// for an interrupted run).
    pub boundaries: Vec<AxisBoundary>,
    pub verification: Option<Verification>,
    /// The points files and maps written (not `summary.json`).
    pub written: Vec<String>,
    /// "gpu" or "cpu", the adapters, and the precision of the run.
    pub backend: String,
    pub adapter: String,
    pub precision: Precision,
}

impl Assembled {
    /// A failed `--verify` as an error (exit 3): how many disagreements,
    /// and the first ones, point by point.
    pub fn verdict(&self) -> Result<(), Error> {
        let v = match &self.verification {
            Some(v) if !v.passed => v,
            _ => return Ok(()),
        };
        let first: Vec<String> = v
            .first_failures
            .iter()
            .map(|d| {
                format!(
                    "verify: point {} {}: {} {} vs CPU reference {} (tolerance {:.3e})",
                    d.index, d.column, self.backend, d.backend, d.reference, d.tolerance
                )
            })
            .collect();
        Err(Error::numerical(anyhow::anyhow!(
            "{}\n--verify: {} disagreement(s) beyond tolerance between the {} backend ({}) and the CPU reference over {} points (first: point {}, {}); see `verify` in {}",
            first.join("\n"),
            v.failures,
            self.backend,
            self.precision,
            v.points,
            v.first_failures.first().map_or(0, |d| d.index),
            v.first_failures.first().map_or("", |d| d.column.as_str()),
            self.summary_path.display()
        )))
    }
}

/// Assemble the points files, maps and summary.json from `source`, then call
/// `written` (which may delete the checkpoint: everything is on disk by
/// then). A single run and `merge` both end here.
pub fn assemble(
    a: &Assembly,
    source: Source,
    written_hook: impl FnOnce() -> Result<(), Error>,
) -> Result<Assembled, Error> {
    let (plan, sys, spec, out) = (a.plan, a.sys, a.spec, a.out);
    let layout = RecordLayout::new(sys.n_states, sys.n_outputs, spec);
    let (param_names, metric_names) = column_names(plan, &layout);
    let header: Vec<String> = param_names.iter().chain(&metric_names).cloned().collect();
    let io = |e: std::io::Error| Error::io(anyhow::anyhow!("cannot write outputs: {e}"));
    let (stats, mut written) = match source {
        Source::Chunks { ckpts, chunks } => {
            let mut files =
                PointFiles::create(out, &header, plan.formats.csv, plan.formats.npy).map_err(io)?;
            let mut acc = Accumulator::new(plan, sys, spec);
            replay(ckpts, chunks, &mut acc, &mut files)?;
            let written: Vec<String> = files
                .finish()
                .map_err(io)?
                .iter()
                .map(|p| p.display().to_string())
                .collect();
            (acc.finish(a.elapsed_s, a.interrupted, a.verify), written)
        }
        Source::State(acc) => (acc.finish(a.elapsed_s, a.interrupted, a.verify), Vec::new()),
    };

    let boundaries = if stats.interrupted {
        Vec::new()
    } else {
        summary::axis_boundaries(plan, sys).map_err(Error::other)?
    };
    let verification = if a.verify > 0 {
        Some(summary::verify(
            sys,
            spec,
            &metric_names,
            &stats.verify,
            a.precision,
        )?)
    } else {
        None
    };
    if !a.no_maps && !stats.interrupted {
        let dir = a.figures.unwrap_or(out);
        create_dir(dir).map_err(io)?;
        let prefix = if a.figures.is_some() {
            format!("{}_", a.stem)
        } else {
            String::new()
        };
        for p in maps::draw(plan, &stats, dir, &prefix).map_err(Error::other)? {
            written.push(p.display().to_string());
            // The CSVs the figure writer puts beside each picture.
            let stem = p.with_extension("");
            for csv in [
                stem.with_extension("csv"),
                stem.with_file_name(format!(
                    "{}_contour.csv",
                    stem.file_name().unwrap_or_default().to_string_lossy()
                )),
            ] {
                if csv.is_file() {
                    written.push(csv.display().to_string());
                }
            }
        }
    }
    let columns = columns_json(&header, &column_units(plan, &layout));
    let columns_path = out.join("columns.json");
    write_atomic(
        &columns_path,
        serde_json::to_string_pretty(&serde_json::json!({ "columns": columns }))
            .expect("serialises")
            .as_bytes(),
    )
    .map_err(io)?;
    written.push(columns_path.display().to_string());
    let relative: Vec<String> = written.iter().map(|f| relative_to(out, f)).collect();
    let mut summary = summary::summary_json(
        plan,
        &stats,
        a.backend,
        a.adapter,
        a.precision,
        &boundaries,
        verification.as_ref(),
        &relative,
    );
    summary["columns"] = columns;
    let summary_path = out.join("summary.json");
    write_atomic(
        &summary_path,
        serde_json::to_string_pretty(&summary)
            .expect("serialises")
            .as_bytes(),
    )
    .map_err(io)?;
    written_hook()?;
    Ok(Assembled {
        stats,
        summary,
        summary_path,
        boundaries,
        verification,
        written,
        backend: a.backend.to_string(),
        adapter: a.adapter.to_string(),
        precision: a.precision,
    })
}

/// `[{"name", "unit"}]` of the points files' columns.
fn columns_json(names: &[String], units: &[String]) -> serde_json::Value {
    names
        .iter()
        .zip(units)
        .map(|(n, u)| serde_json::json!({ "name": n, "unit": u }))
        .collect()
}

/// `file` relative to the output directory `out` where it lies inside it
/// (summary.json's `files`), else as written (e.g. under `--figures DIR`).
fn relative_to(out: &Path, file: &str) -> String {
    Path::new(file)
        .strip_prefix(out)
        .map_or(file.to_string(), |p| p.display().to_string())
}
