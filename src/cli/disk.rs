//! `ridesweep disk-margins`: loop-at-a-time and multiloop disk margins at the
//! plant input and output of the active TRACV design, or of a model file's
//! feedback law (`robust::disk`).
use std::path::PathBuf;

use clap::Args;
use ridesweep::lti::model::Model;
use ridesweep::robust::disk::{disk_margins, DiskMargin, DiskMargins, FeedbackLoop};
use ridesweep::robust::report::disk_json;

use super::{load_vehicle, print_json, CliError, CliResult};
use crate::Common;

#[derive(Args, Debug)]
pub struct DiskArgs {
    #[command(flatten)]
    pub common: Common,
    /// A model file with a [feedback] or [lqr] law, instead of the vehicle's active design.
    #[arg(long, value_name = "FILE")]
    pub model: Option<PathBuf>,
    /// Skew σ of the disk: 0 balanced (S − T)/2, 1 the sensitivity S, −1 the
    /// complementary sensitivity T (MATLAB diskmargin, python-control disk_margins).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub skew: f64,
}

fn print_side(title: &str, d: &DiskMargins, names: &[String], seconds: f64) {
    println!("{title}: disk margin α, disk-based gain margin (±dB) and phase margin (±deg), worst frequency");
    let row = |n: &str, m: &DiskMargin| {
        println!(
            "  {n:>14}  α = {:>9.5}  gain {:>9}  phase {:>8.3}°  at {:.4} Hz",
            m.disk_margin,
            if m.gain_margin_db.is_finite() {
                format!("{:.4} dB", m.gain_margin_db)
            } else {
                "inf".into()
            },
            m.phase_margin_deg,
            m.omega / (2.0 * std::f64::consts::PI * seconds)
        )
    };
    for (m, n) in d.loops.iter().zip(names) {
        row(n, m);
    }
    row("all at once", &d.multiloop);
}

pub fn run(args: DiskArgs) -> CliResult {
    let l = match &args.model {
        Some(p) => {
            if args.common.vehicle.is_some() {
                return Err(CliError::bad_input(anyhow::anyhow!(
                    "--model and --vehicle: give one of them"
                )));
            }
            FeedbackLoop::of_model(&Model::load(p)?)?
        }
        None => FeedbackLoop::tracv_active(&load_vehicle(args.common.vehicle.as_deref())?)?,
    };
    let (inputs, states, seconds) = (&l.inputs, &l.states, l.seconds_per_unit);
    if !args.skew.is_finite() {
        return Err(CliError::bad_input(anyhow::anyhow!(
            "--skew {}: write a finite skew (0 balanced, 1 the sensitivity S, -1 the complementary T)",
            args.skew
        )));
    }
    let (input, output) =
        disk_margins(&l.a, &l.b, &l.k, args.skew).map_err(|e| e.in_seconds(seconds))?;
    if args.common.json {
        print_json(&disk_json(args.skew, &input, &output, &l));
    } else {
        print_side("plant input (controls)", &input, inputs, seconds);
        print_side("plant output (states)", &output, states, seconds);
    }
    Ok(())
}
