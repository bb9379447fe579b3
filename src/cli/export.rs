//! `ridesweep export --model FILE`: a model's evaluated A, B, E, C, D and
//! gain K with its names, as JSON or NumPy `.npz` (`ridesweep::lti::export`
//! builds the bytes; this file reads the options and writes them, atomically,
//! so a failed or interrupted export never leaves a half-written file).
use std::path::{Path, PathBuf};

use clap::{Args, ValueEnum};

use ridesweep::lti::export::{evaluate, export_json, export_npz};
use ridesweep::lti::model::Model;
use ridesweep::sweep::store::output::write_atomic;

use super::{CliError, CliResult};

/// The file format of an export.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum ExportFormat {
    /// One JSON object; matrices row-major, numbers round-trip exact.
    Json,
    /// A NumPy .npz (a zip of .npy files: each matrix <f8, C order; names <U).
    Npz,
}

#[derive(Args, Debug)]
pub struct ExportArgs {
    /// The model file (docs/model-files.md).
    #[arg(long, value_name = "FILE")]
    pub model: PathBuf,
    /// Evaluate at parameter NAME = VALUE instead of its nominal value (repeatable).
    #[arg(long = "set", value_name = "NAME=VALUE", value_parser = super::analyze::parse_set)]
    pub sets: Vec<(String, f64)>,
    /// json or npz.
    #[arg(long, value_name = "FORMAT")]
    pub format: ExportFormat,
    /// The file to write (default for json: standard output; npz needs one).
    #[arg(long, value_name = "PATH")]
    pub out: Option<PathBuf>,
}

/// Evaluate the model at the nominal or `--set` values and write the export.
pub fn run(args: ExportArgs) -> CliResult {
    if args.format == ExportFormat::Npz && args.out.is_none() {
        return Err(CliError::bad_input(anyhow::anyhow!(
            "--format npz writes a binary file: give --out PATH (e.g. --out model.npz)"
        )));
    }
    let model = Model::load(&args.model)?;
    let p = super::model::parameter_values(&model, &args.sets)?;
    let m = evaluate(&model, &p)?;
    let bytes = match args.format {
        ExportFormat::Json => {
            let v = export_json(&model, &p, &m);
            let mut text = serde_json::to_string_pretty(&v).expect("JSON values serialise");
            text.push('\n');
            text.into_bytes()
        }
        ExportFormat::Npz => export_npz(&model, &p, &m)?,
    };
    match &args.out {
        None => {
            print!("{}", String::from_utf8_lossy(&bytes));
            Ok(())
        }
        Some(path) => write_out(path, &bytes),
    }
}

/// Write `bytes` to `--out` through a temporary sibling and a rename; a
/// path that cannot be written is refused (exit 2), naming it.
fn write_out(path: &Path, bytes: &[u8]) -> CliResult {
    if path.is_dir() {
        return Err(CliError::bad_input(anyhow::anyhow!(
            "--out {}: is a directory; give a file name inside it",
            path.display()
        )));
    }
    write_atomic(path, bytes).map_err(|e| {
        CliError::bad_input(anyhow::anyhow!(
            "--out {}: cannot write it ({e}); give a path in a folder that exists and is writable",
            path.display()
        ))
    })
}
