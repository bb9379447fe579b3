//! The reproduction of the 1977 study: every figure of `paper-values.toml` (built
//! in, ids stable) beside ridesweep's value, grouped by suspension, and the
//! report's figure set (Figs. 4–14 and a pole map) written as PNG + CSV.
use std::path::{Path, PathBuf};

use crate::analysis::iso2631::{boundary_ms2, Boundary1978};
use crate::analysis::spectra::log_grid;
use crate::design::passive::{default_starts, optimise, PassiveOptimum, SearchBounds};
use crate::figures::{self, Series};
use crate::numeric::NumericError;
use crate::study::{study, Study, StudyOptions};
use crate::vehicle::file::{Station, Vehicle};
use crate::vehicle::statespace::{
    report_initial_state, Gains, Quantity, Springs, Suspension, H_R, RIGID_STATES, TH_R,
};

/// The report's quoted figures, as shipped in `reference/paper-values.toml`.
pub const PAPER_VALUES: &str = include_str!("paper-values.toml");

/// One quoted figure.
#[derive(Clone, Debug, serde::Serialize)]
pub struct PaperValue {
    /// `group.key`, e.g. `active.rms_gap_te_in`.
    pub id: String,
    pub value: f64,
    pub unit: String,
    pub what: String,
}

/// Parse the built-in paper values, grouped rigid, passive, active, blind.
pub fn paper_values() -> Vec<PaperValue> {
    let table: toml::Table = PAPER_VALUES
        .parse()
        .expect("built-in paper-values.toml parses");
    let mut out = Vec::new();
    let mut groups: Vec<(&String, &toml::Value)> = table.iter().collect();
    let rank = |g: &str| {
        Suspension::ALL
            .iter()
            .position(|s| s.name() == g)
            .unwrap_or(usize::MAX)
    };
    groups.sort_by_key(|(g, _)| rank(g));
    for (group, entries) in groups {
        let Some(entries) = entries.as_table() else {
            continue;
        };
        for (key, e) in entries {
            let get = |k: &str| e.get(k).and_then(|x| x.as_str()).unwrap_or("").to_string();
            let value = e
                .get("value")
                .and_then(|x| x.as_float().or_else(|| x.as_integer().map(|i| i as f64)))
                .expect("every paper value has a number");
            out.push(PaperValue {
                id: format!("{group}.{key}"),
                value,
                unit: get("unit"),
                what: get("what"),
            });
        }
    }
    out
}

/// A paper value beside ridesweep's.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Row {
    pub id: String,
    pub paper: f64,
    pub computed: Option<f64>,
    pub unit: String,
    pub what: String,
}

impl Row {
    pub fn ratio(&self) -> Option<f64> {
        self.computed.map(|c| c / self.paper)
    }
}

/// Everything `ridesweep report` prints and draws.
pub struct Reproduction {
    pub rows: Vec<Row>,
    /// Rigid, passive (file's springs), active, blind.
    pub studies: Vec<Study>,
    pub gains: Gains,
    pub passive_optimum: PassiveOptimum,
    /// The passive rows again with the optimiser's springs and dampers.
    pub passive_optimised: Study,
    pub passive_optimised_rows: Vec<Row>,
}

/// Run the whole study.
pub fn reproduce(v: &Vehicle, opt: &StudyOptions) -> Result<Reproduction, NumericError> {
    let gains = match opt.gains {
        Some(g) => g,
        None => crate::design::lqr::vehicle_gains(v)?,
    };
    let mut opt = opt.clone();
    opt.gains = Some(gains);
    let mut studies = Vec::new();
    for s in Suspension::ALL {
        studies.push(study(v, s, &opt)?);
    }
    let passive_optimum = optimise(v, &default_starts(v), SearchBounds::default(), 2000)?;
    let mut opt_passive = opt.clone();
    opt_passive.springs = Some(passive_optimum.best);
    let passive_optimised = study(v, Suspension::Passive, &opt_passive)?;

    let values = paper_values();
    let rows = values
        .iter()
        .map(|pv| {
            let (group, key) = pv.id.split_once('.').expect("ids are group.key");
            let computed = Suspension::ALL
                .iter()
                .position(|s| s.name() == group)
                .and_then(|i| computed(v, &studies[i], key, &gains));
            row(pv, computed)
        })
        .collect();
    let passive_optimised_rows = values
        .iter()
        .filter(|pv| pv.id.starts_with("passive."))
        .map(|pv| {
            row(
                pv,
                computed(v, &passive_optimised, &pv.id["passive.".len()..], &gains),
            )
        })
        .collect();
    Ok(Reproduction {
        rows,
        studies,
        gains,
        passive_optimum,
        passive_optimised,
        passive_optimised_rows,
    })
}

fn row(pv: &PaperValue, computed: Option<f64>) -> Row {
    Row {
        id: pv.id.clone(),
        paper: pv.value,
        computed,
        unit: pv.unit.clone(),
        what: pv.what.clone(),
    }
}

/// ridesweep's value for a paper key within one suspension's study.
fn computed(v: &Vehicle, s: &Study, key: &str, gains: &Gains) -> Option<f64> {
    let osc = s.oscillatory();
    let high = osc.first().copied();
    let low = osc.get(1).copied();
    let mode = |which: &str| if which == "high" { high } else { low };
    if let Some(rest) = key.strip_prefix("gain_") {
        // gain_<state>_<control>, states as in Table IV (hv_dot, thr, ...).
        let (state, control) = rest.rsplit_once('_')?;
        let col = ["hv_dot", "thv_dot", "hr", "thr", "thga_dot", "thga"]
            .iter()
            .position(|x| *x == state)?;
        debug_assert_eq!(RIGID_STATES.len(), 6);
        let row = ["dw1", "dw2"].iter().position(|x| *x == control)?;
        return Some(gains[(row, col)]);
    }
    let value = match key {
        "hinge_moment_trim_ftlb" => {
            v.passive.hinge_moment_scale_ftlb
                * v.passive.centre_of_pressure
                * v.flight.lift_coefficient
        }
        "rms_accel_cg_g" => s.rms_of("accel_g_cg")?,
        "rms_accel_rear_g" => s.rms_of("accel_g_rear")?,
        "rms_gap_le_in" => s.rms_of("gap_in_le")?,
        "rms_gap_te_in" => s.rms_of("gap_in_te")?,
        "rms_dw1_rad" => s.rms_of("dw_rad_dw1")?,
        "rms_dw2_rad" => s.rms_of("dw_rad_dw2")?,
        _ => {
            let (what, which) = key
                .strip_prefix("mode_")
                .and_then(|k| k.split_once('_'))
                .map(|(w, rest)| (rest, w))
                .or_else(|| key.split_once("_high").map(|(w, _)| (w, "high")))
                .or_else(|| key.split_once("_low").map(|(w, _)| (w, "low")))?;
            let m = mode(which)?;
            match what {
                "re" => m.re,
                "im" => m.im,
                "ratio_mag" => m.ratio_mag?,
                "ratio_deg" => m.ratio_deg?,
                "period" => m.period_s?,
                "damping" => m.damping,
                _ => return None,
            }
        }
    };
    Some(value)
}

/// Which report figure shows what, per suspension: (PSD fig, bands fig, history fig).
fn figure_numbers(s: Suspension) -> (u32, u32, Option<u32>) {
    match s {
        Suspension::Rigid => (5, 6, Some(4)),
        Suspension::Passive => (8, 9, Some(7)),
        Suspension::Active => (11, 12, Some(10)),
        Suspension::Blind => (13, 14, None),
    }
}

/// Seconds shown in each time history (several periods of the slowest mode).
fn history_duration_s(s: &Study) -> f64 {
    let slowest = s
        .oscillatory()
        .iter()
        .filter_map(|m| m.period_s)
        .fold(1.0, f64::max);
    (2.0 * slowest).clamp(5.0, 60.0)
}

/// Write the report's figure set (PNG + CSV each) into `dir`; returns the PNGs.
pub fn write_figures(
    rep: &Reproduction,
    v: &Vehicle,
    opt: &StudyOptions,
    dir: &Path,
) -> Result<Vec<PathBuf>, figures::FigureError> {
    let mut written = Vec::new();
    let tau = v.flight.tau_dynamic_s;
    let freqs = log_grid(0.05, 80.0, 400);
    let seats: Vec<Station> = ["cg", "rear"]
        .iter()
        .filter_map(|n| opt.stations.iter().find(|s| s.name == *n).cloned())
        .collect();
    for s in &rep.studies {
        let (psd_fig, band_fig, hist_fig) = figure_numbers(s.suspension);
        if s.rms.is_ok() {
            written.push(psd_figure(s, tau, &seats, &freqs, psd_fig, dir)?);
            written.push(iso_figure(s, opt, &seats, band_fig, dir)?);
        }
        if let Some(fig) = hist_fig {
            written.push(transient_figure(s, tau, fig, dir)?);
        }
    }
    written.push(pole_figure(rep, dir)?);
    Ok(written)
}

/// Figure `fig`: the vertical acceleration PSD at the seats.
fn psd_figure(
    s: &Study,
    tau: f64,
    seats: &[Station],
    freqs: &[f64],
    fig: u32,
    dir: &Path,
) -> Result<PathBuf, figures::FigureError> {
    let name = s.suspension.name();
    let fr = s.system.frequency_response(tau);
    let accel: Vec<_> = s
        .outputs
        .iter()
        .filter(|o| matches!(&o.quantity, Quantity::Accel(st) if seats.contains(st)))
        .collect();
    let series: Vec<Series> = accel
        .iter()
        .map(|o| Series {
            label: format!(
                "{} ({:.2}c)",
                o.name.trim_start_matches("accel_g_"),
                station_x(o)
            ),
            points: freqs.iter().map(|&f| (f, o.psd(&fr, f))).collect(),
        })
        .collect();
    let path = dir.join(format!("fig{fig:02}_{name}_psd.png"));
    figures::spectrum::psd_plot(
        &path,
        &format!("Fig. {fig}: {name} suspension, vertical acceleration PSD"),
        "frequency (Hz)",
        "PSD (g²/Hz, one-sided)",
        &series,
    )?;
    Ok(path)
}

/// Figure `fig`: the seats' one-third-octave rms against the ISO 2631
/// boundaries.
fn iso_figure(
    s: &Study,
    opt: &StudyOptions,
    seats: &[Station],
    fig: u32,
    dir: &Path,
) -> Result<PathBuf, figures::FigureError> {
    let name = s.suspension.name();
    let mut band_series = Vec::new();
    let mut centres = Vec::new();
    for seat in s.iso.iter().filter(|i| seats.contains(&i.station)) {
        centres = seat.bands.iter().map(|b| b.centre_hz).collect();
        band_series.push(Series {
            label: format!("{} rms", seat.station.name),
            points: seat
                .bands
                .iter()
                .zip(&seat.band_rms_ms2)
                .map(|(b, r)| (b.centre_hz, *r))
                .collect(),
        });
    }
    let boundaries: Vec<Series> = [
        Boundary1978::ReducedComfort,
        Boundary1978::FatigueDecreasedProficiency,
        Boundary1978::ExposureLimit,
    ]
    .iter()
    .map(|&b| Series {
        label: format!("ISO 2631 {} {}", b, opt.exposure),
        points: centres
            .iter()
            .filter_map(|&f| boundary_ms2(b, opt.exposure, f).map(|a| (f, a)))
            .collect(),
    })
    .collect();
    let path = dir.join(format!("fig{fig:02}_{name}_iso2631.png"));
    figures::bands::band_plot(
        &path,
        &format!("Fig. {fig}: {name} suspension, one-third-octave rms vs ISO 2631"),
        "rms acceleration (m/s²)",
        &centres,
        &band_series,
        &boundaries,
    )?;
    Ok(path)
}

/// Figure `fig`: the free response to the report's initial state.
fn transient_figure(
    s: &Study,
    tau: f64,
    fig: u32,
    dir: &Path,
) -> Result<PathBuf, figures::FigureError> {
    let name = s.suspension.name();
    let x0 = report_initial_state(s.system.n(), 0.1, -1.0);
    let dur = history_duration_s(s);
    let h = s.system.free_response(&x0, tau, dur, 600)?;
    let series = vec![
        Series {
            label: "h_r (chords)".into(),
            points: h.t_s.iter().copied().zip(h.state(H_R)).collect(),
        },
        Series {
            label: "theta_r (rad)".into(),
            points: h.t_s.iter().copied().zip(h.state(TH_R)).collect(),
        },
    ];
    let path = dir.join(format!("fig{fig:02}_{name}_transient.png"));
    figures::history::time_history(
        &path,
        &format!("Fig. {fig}: {name} suspension, response to theta_r0 = 0.1, h_r0' = -1.0"),
        "time (s)",
        &series,
    )?;
    Ok(path)
}

/// The eigenvalues of every suspension on one pole map.
fn pole_figure(rep: &Reproduction, dir: &Path) -> Result<PathBuf, figures::FigureError> {
    let sets: Vec<Series> = rep
        .studies
        .iter()
        .map(|s| Series {
            label: s.suspension.name().to_string(),
            points: s.eigenvalues.iter().map(|z| (z.re, z.im)).collect(),
        })
        .collect();
    let path = dir.join("poles_all_suspensions.png");
    figures::poles::pole_map(
        &path,
        "Eigenvalues of the four suspensions (1/tau_D)",
        &sets,
    )?;
    Ok(path)
}

fn station_x(o: &crate::vehicle::statespace::Output) -> f64 {
    match &o.quantity {
        Quantity::Accel(s) => s.x,
        _ => f64::NAN,
    }
}

/// Springs as a short text.
pub fn springs_text(s: &Springs) -> String {
    format!(
        "K1 = {:.0} ft·lb/rad, K2 = {:.0} ft·lb/rad, B1 = {:.0} ft·lb·s/rad, B2 = {:.0} ft·lb·s/rad",
        s.k1, s.k2, s.b1, s.b2
    )
}
