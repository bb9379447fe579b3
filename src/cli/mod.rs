//! The binary's command modules: argument structs (clap) and human/JSON
//! rendering of the library's results. Every command returns the library's
//! one error type ([`CliError`] = `ridesweep::error::Error`), and
//! [`exit_code`] maps its kind: 2 bad input, 3 numerical failure, 4 GPU/device
//! failure, 130 interrupted (Ctrl-C, partial outputs written), 1 anything else.
use std::path::Path;

use ridesweep::vehicle::file::Vehicle;

pub mod analyze;
pub mod bench;
pub mod bench_design;
pub mod certify;
pub mod design;
pub mod design_robust;
pub mod disk;
pub mod export;
pub mod margins;
pub mod merge;
pub mod model;
pub mod progress;
pub mod report;
pub mod report_robust;
pub mod sensitivity;
pub mod sweep;
pub mod worst_case;

pub use ridesweep::error::{Error as CliError, ErrorKind};

pub const EXIT_OTHER: u8 = 1;
pub const EXIT_BAD_INPUT: u8 = 2;
pub const EXIT_NUMERICAL: u8 = 3;
pub const EXIT_DEVICE: u8 = 4;
/// 128 + SIGINT, as a shell reports a process ended by Ctrl-C.
pub const EXIT_INTERRUPTED: u8 = 130;

pub type CliResult = Result<(), CliError>;

/// The one mapping from an error's kind to the exit code (docs/guide.md, "Exit codes").
pub fn exit_code(kind: ErrorKind) -> u8 {
    match kind {
        ErrorKind::BadInput => EXIT_BAD_INPUT,
        ErrorKind::Numerical => EXIT_NUMERICAL,
        ErrorKind::Device => EXIT_DEVICE,
        ErrorKind::Interrupted => EXIT_INTERRUPTED,
        ErrorKind::Io | ErrorKind::Other => EXIT_OTHER,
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

/// An option given where it has no effect: exit 2 with `msg`, which names
/// the option and says what applies instead (no option is silently ignored).
pub fn not_applicable(msg: String) -> CliError {
    CliError::bad_input(anyhow::anyhow!(msg))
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
