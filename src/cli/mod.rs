//! The binary's command modules: argument structs (clap) and human/JSON
//! rendering of the library's results. Exit codes: 2 bad input, 3 numerical
//! failure, 4 GPU/device failure, 1 anything else (I/O).
use std::path::Path;

use ridesweep::analysis::AnalysisError;
use ridesweep::model::vehicle::{Vehicle, VehicleError};

pub mod analyze;
pub mod bench;
pub mod design;
pub mod margins;
pub mod merge;
pub mod report;
pub mod sensitivity;
pub mod sweep;
pub mod worst_case;

pub const EXIT_BAD_INPUT: u8 = 2;
pub const EXIT_NUMERICAL: u8 = 3;
pub const EXIT_DEVICE: u8 = 4;
pub const EXIT_OTHER: u8 = 1;

/// An error with the exit code it maps to.
pub struct CliError {
    pub error: anyhow::Error,
    pub code: u8,
}

pub type CliResult = Result<(), CliError>;

impl CliError {
    pub fn bad_input(e: impl Into<anyhow::Error>) -> CliError {
        CliError {
            error: e.into(),
            code: EXIT_BAD_INPUT,
        }
    }
    pub fn other(e: impl Into<anyhow::Error>) -> CliError {
        CliError {
            error: e.into(),
            code: EXIT_OTHER,
        }
    }
}

impl From<AnalysisError> for CliError {
    fn from(e: AnalysisError) -> CliError {
        CliError {
            error: e.into(),
            code: EXIT_NUMERICAL,
        }
    }
}

/// Every vehicle-file error is bad input, an unreadable or missing file too (as
/// a missing sweep file is).
impl From<VehicleError> for CliError {
    fn from(e: VehicleError) -> CliError {
        CliError::bad_input(e)
    }
}

/// The vehicle named on the command line, or the built-in TRACV.
pub fn load_vehicle(path: Option<&Path>) -> Result<Vehicle, CliError> {
    match path {
        None => Ok(Vehicle::tracv_1977()),
        Some(p) => Ok(Vehicle::from_file(p)?),
    }
}

/// Override the vehicle's input intensity scale k (`guideway.rms_scale`).
pub fn apply_rms_scale(v: &mut Vehicle, k: Option<f64>) -> Result<(), CliError> {
    match k {
        None => Ok(()),
        Some(k) if k.is_finite() && k > 0.0 => {
            v.guideway.rms_scale = k;
            Ok(())
        }
        Some(k) => Err(CliError::bad_input(anyhow::anyhow!(
            "--rms-scale {k}: the input intensity scale must be a positive number (2.81 for the report's vehicle)"
        ))),
    }
}

/// Print a JSON value on stdout.
pub fn print_json(v: &serde_json::Value) {
    println!(
        "{}",
        serde_json::to_string_pretty(v).expect("JSON values serialise")
    );
}

/// A number for a table: fixed or scientific, whichever reads better.
pub fn num(x: f64) -> String {
    if !x.is_finite() {
        return format!("{x}");
    }
    let a = x.abs();
    if a != 0.0 && !(1e-3..1e5).contains(&a) {
        format!("{x:.3e}")
    } else if a >= 100.0 {
        format!("{x:.1}")
    } else {
        format!("{x:.4}")
    }
}
