//! `ridesweep report`: the reproduction of the 1977 study, paper vs ridesweep
//! for every id of paper-values.toml, and the figure set in `--out`.
use std::path::PathBuf;

use clap::Args;
use serde_json::json;

use ridesweep::figures::FigureError;
use ridesweep::study::report::{reproduce, springs_text, write_figures, Row};
use ridesweep::study::StudyOptions;

use super::{load_vehicle, num, print_json, CliError, CliResult};
use crate::Common;

#[derive(Args, Debug)]
pub struct ReportArgs {
    #[command(flatten)]
    pub common: Common,
    /// Directory for the figure set (PNG + CSV beside each).
    #[arg(long, default_value = "figures")]
    pub out: PathBuf,
    /// Input intensity scale k on the rms (default: the vehicle file's `guideway.rms_scale`).
    #[arg(long, value_name = "K", allow_negative_numbers = true)]
    pub rms_scale: Option<f64>,
    /// Do not write figures.
    #[arg(long, conflicts_with = "out")]
    pub no_figures: bool,
    /// The comparison under uncertainty instead: each suspension's nominal
    /// and certified worst-case c.g. rms acceleration over a box of the eight
    /// stability derivatives, and the box's certified stability margin.
    #[arg(long)]
    pub robust: bool,
    /// With --robust: each derivative within ± this fraction of nominal.
    #[arg(long, default_value_t = 0.1, requires = "robust")]
    pub spread: f64,
    /// With --robust: stop each design's margin search after this many
    /// seconds with the interval reached.
    #[arg(
        long,
        value_name = "SECONDS",
        default_value_t = 120.0,
        requires = "robust"
    )]
    pub time_limit: f64,
    /// With --robust: stop each worst-case ride interval after this many
    /// seconds with the interval reached.
    #[arg(
        long,
        value_name = "SECONDS",
        default_value_t = 120.0,
        requires = "robust"
    )]
    pub ride_time_limit: f64,
    /// With --robust: stop the tuning of each robust design (active-robust,
    /// blind-robust) after this many seconds with the best gain so far.
    #[arg(
        long,
        value_name = "SECONDS",
        default_value_t = 120.0,
        requires = "robust"
    )]
    pub tune_time_limit: f64,
    /// With --robust: the designs compared, comma-separated (default all:
    /// rigid, passive, active, active-robust, blind, blind-robust).
    #[arg(long, value_delimiter = ',', value_name = "NAMES", requires = "robust")]
    pub designs: Vec<String>,
    /// With --robust: which derivatives the box spans: the eight stability
    /// derivatives, or those and the four control derivatives.
    #[arg(long, value_enum, default_value = "stability", requires = "robust")]
    pub derivatives: RobustDerivatives,
    /// With --robust: where the vertex checks and the ride's batch run.
    #[arg(long, value_enum, default_value = "auto", requires = "robust")]
    pub backend: super::certify::CertifyBackend,
}

/// The derivatives a `report --robust` box spans.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum RobustDerivatives {
    /// CL_h, CL_theta, CM_h, CM_theta and their rates (8).
    Stability,
    /// The eight and the winglets' CL_dw1, CL_dw2, CM_dw1, CM_dw2 (12).
    All,
}

fn print_rows(rows: &[Row]) {
    let mut group = "";
    for r in rows {
        let g = r.id.split('.').next().unwrap_or("");
        if g != group {
            group = g;
            println!("\n[{g}]");
            println!(
                "  {:<26} {:>12} {:>12} {:>8}  unit",
                "id", "paper", "ridesweep", "ratio"
            );
        }
        let key = &r.id[g.len() + 1..];
        let c = r.computed.map(num).unwrap_or_else(|| "-".into());
        let ratio = r
            .ratio()
            .map(|x| format!("{x:.3}"))
            .unwrap_or_else(|| "-".into());
        println!(
            "  {:<26} {:>12} {:>12} {:>8}  {}",
            key,
            num(r.paper),
            c,
            ratio,
            r.unit
        );
    }
}

pub fn run(args: ReportArgs) -> CliResult {
    if args.robust {
        return super::report_robust::run(&args);
    }
    let mut v = load_vehicle(args.common.vehicle.as_deref())?;
    super::apply_rms_scale(&mut v, args.rms_scale)?;
    let opt = StudyOptions::defaults(&v);
    let rep = reproduce(&v, &opt)?;
    let figures = if args.no_figures {
        Vec::new()
    } else {
        std::fs::create_dir_all(&args.out).map_err(|e| {
            CliError::other(anyhow::anyhow!("cannot create {}: {e}", args.out.display()))
        })?;
        write_figures(&rep, &v, &opt, &args.out).map_err(|e| match e {
            FigureError::Analysis(a) => CliError::from(a),
            e => CliError::other(e),
        })?
    };
    if args.common.json {
        let row =
            |r: &Row| json!({"id": r.id, "paper": r.paper, "computed": r.computed, "unit": r.unit});
        print_json(&json!({
            "rows": rep.rows.iter().map(row).collect::<Vec<_>>(),
            "passive_optimised": {
                "springs": rep.passive_optimum.best,
                "cost": rep.passive_optimum.cost,
                "rows": rep.passive_optimised_rows.iter().map(row).collect::<Vec<_>>(),
            },
            "figures": figures.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        }));
        return Ok(());
    }
    println!(
        "Reproduction of the 1977 TRACV study ({}), input scale k = {}",
        v.name, v.guideway.rms_scale
    );
    println!("(eigenvalues in 1/tau_D; passive rows with the vehicle file's springs and dampers)");
    print_rows(&rep.rows);
    println!(
        "\n[passive, optimised] {}  (cost J = {:.4})",
        springs_text(&rep.passive_optimum.best),
        rep.passive_optimum.cost
    );
    print_rows(&rep.passive_optimised_rows);
    println!(
        "\nISO 2631:1978 {} {}, worst band ratio (rms/boundary, 1-80 Hz), and W_k-weighted rms:",
        opt.boundary, opt.exposure
    );
    for s in &rep.studies {
        for seat in s.iso.iter().filter(|i| i.station.name == "cg") {
            let worst = match (seat.comparison.worst_band, seat.comparison.worst_ratio) {
                (Some(i), Some(r)) => format!("{:.3} at {} Hz", r, seat.bands[i].nominal_hz),
                _ => "-".into(),
            };
            println!(
                "  {:<8} c.g.: worst {:<18} a_w = {:.4} m/s² ({})",
                s.suspension.name(),
                worst,
                seat.weighted_rms_ms2,
                seat.comfort
            );
        }
    }
    if !figures.is_empty() {
        println!("\nfigures written to {}:", args.out.display());
        for f in &figures {
            println!("  {}", f.display());
        }
    }
    Ok(())
}
