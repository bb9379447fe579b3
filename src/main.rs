//! The `ridesweep` command line: clap definitions and dispatch only. Output
//! formatting lives in `cli/`; everything else is the library.
// `!(x > 0.0)` is written on purpose: it is true for NaN, so a non-finite value
// fails the check instead of slipping through.
#![allow(clippy::neg_cmp_op_on_partial_ord, clippy::nonminimal_bool)]

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

mod cli;

/// Ride quality and robustness of actively and passively suspended vehicles.
///
/// The built-in vehicle is the Tracked Ram Air Cushion Vehicle (TRACV) of the 1977
/// Princeton study "A Comparative Study of the Ride Quality of TRACV Suspension
/// Alternatives". Start with `ridesweep report`.
#[derive(Parser)]
#[command(name = "ridesweep", version, about, long_about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Modes, rms responses and ISO 2631 comparison of one suspension.
    Analyze(cli::analyze::AnalyzeArgs),
    /// Design the active regulator (LQR) or optimise the passive springs and dampers.
    Design(cli::design::DesignArgs),
    /// Reproduce the 1977 study: paper vs ridesweep for every quoted figure, and the figure set.
    Report(cli::report::ReportArgs),
    /// Sweep stability and ride metrics over a grid or random samples (GPU or CPU).
    Sweep(cli::sweep::SweepArgs),
    /// Join the shard directories of `sweep --shard K/N` into the outputs of one run.
    Merge(cli::merge::MergeArgs),
    /// Throughput of each backend (points/s), eigen-only and with ride metrics.
    Bench(cli::bench::BenchArgs),
    /// Distance to the stability boundary along every parameter, both signs, ranked (gain margins).
    Margins(cli::margins::MarginsArgs),
    /// Derivatives of every eigenvalue and the rms c.g. acceleration with respect to every parameter.
    Sensitivity(cli::sensitivity::SensitivityArgs),
    /// Worst spectral abscissa (or ISO margin) over a grid sweep file's box: coarse grid + Nelder-Mead.
    WorstCase(cli::worst_case::WorstCaseArgs),
    /// Disk margins (balanced) at the plant input and output: loop at a time and all loops at once.
    DiskMargins(cli::disk::DiskArgs),
    /// Certified robust stability over a grid sweep file's box: a proof or a counterexample, and the margin.
    Certify(cli::certify::CertifyArgs),
    /// A model file's evaluated matrices A, B, E, C, D, K with their names, as JSON or NumPy .npz.
    Export(cli::export::ExportArgs),
}

/// Options every analysis command shares.
#[derive(Args, Clone, Debug)]
pub struct Common {
    /// Vehicle file (TOML); default: the built-in TRACV of the 1977 study.
    #[arg(long, value_name = "FILE", global = true)]
    vehicle: Option<PathBuf>,
    /// Print one JSON object instead of tables.
    #[arg(long, global = true)]
    json: bool,
}

fn main() -> ExitCode {
    // Let `ridesweep ... | head` end quietly instead of panicking on a closed pipe.
    #[cfg(unix)]
    // SAFETY: restoring the default SIGPIPE action before any thread is started.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    ridesweep::eval::gpu::device::provide_runtime_dir();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Analyze(a) => cli::analyze::run(a),
        Command::Design(a) => cli::design::run(a),
        Command::Report(a) => cli::report::run(a),
        Command::Sweep(a) => cli::sweep::run(a),
        Command::Merge(a) => cli::merge::run(a),
        Command::Bench(a) => cli::bench::run(a),
        Command::Margins(a) => cli::margins::run(a),
        Command::Sensitivity(a) => cli::sensitivity::run(a),
        Command::WorstCase(a) => cli::worst_case::run(a),
        Command::DiskMargins(a) => cli::disk::run(a),
        Command::Certify(a) => cli::certify::run(a),
        Command::Export(a) => cli::export::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(cli::exit_code(e.kind()))
        }
    }
}

#[cfg(test)]
mod tests {
    /// clap's own consistency checks of every command and argument (names,
    /// conflicts, requirements), which otherwise run only in debug builds.
    #[test]
    fn the_command_line_is_consistent() {
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
    }
}
