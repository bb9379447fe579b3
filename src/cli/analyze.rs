//! `ridesweep analyze`: one suspension's modes, rms responses (Lyapunov), ISO 2631
//! comparison, and on request its spectra, band table and time history.
use clap::Args;
use serde_json::{json, Map, Value};

use ridesweep::analysis::iso2631::{Boundary1978, Exposure};
use ridesweep::analysis::modes::Mode;
use ridesweep::study::{study, study_extras, Extras, Study, StudyOptions};
use ridesweep::vehicle::file::{Station, Vehicle};
use ridesweep::vehicle::statespace::{Gains, Quantity, Springs, Suspension, H_R, TH_R};

use super::{load_vehicle, num, print_json, CliError, CliResult};
use crate::Common;

#[derive(Args, Debug)]
pub struct AnalyzeArgs {
    #[command(flatten)]
    pub common: Common,
    /// Suspension: rigid, passive, active (full state feedback) or blind (position feedback only).
    #[arg(long, short, value_name = "NAME", required_unless_present = "model")]
    pub suspension: Option<Suspension>,
    /// A model file (any linear system; docs/model-files.md) instead of the vehicle.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["suspension", "stations", "rms_scale"])]
    pub model: Option<std::path::PathBuf>,
    /// With --model: evaluate the model at parameter NAME = VALUE instead of its
    /// nominal value (repeatable).
    #[arg(long = "set", value_name = "NAME=VALUE", value_parser = parse_set)]
    pub sets: Vec<(String, f64)>,
    #[command(flatten)]
    pub design: DesignOverrides,
    /// Extra seat station, in chords from the nose (repeatable).
    #[arg(long = "station", value_name = "X", allow_negative_numbers = true)]
    pub stations: Vec<f64>,
    /// ISO 2631:1978 boundary: fdp, exposure-limit or reduced-comfort (default reduced-comfort).
    #[arg(long)]
    pub boundary: Option<Boundary1978>,
    /// ISO 2631:1978 exposure time: 24h, 16h, 8h, 4h, 2.5h, 1h, 25min, 16min, 1min (default 1h).
    #[arg(long)]
    pub exposure: Option<Exposure>,
    /// Input intensity scale k on the rms (default: the vehicle file's `guideway.rms_scale`).
    #[arg(long, value_name = "K", allow_negative_numbers = true)]
    pub rms_scale: Option<f64>,
    /// Also print the acceleration PSD at each seat (g²/Hz, one-sided) on a log grid
    /// (with --model: the PSD of every output, unit²/Hz).
    #[arg(long)]
    pub spectrum: bool,
    /// Also print the one-third-octave band rms at each seat (with --model: each
    /// acceleration output) against the boundary.
    #[arg(long)]
    pub bands: bool,
    /// Also print the free response to θ_r0 = 0.1, h̄_r0' = −1.0 (report Figs. 4, 7, 10);
    /// with --model, every output's response to an impulse in each noise.
    #[arg(long)]
    pub history: bool,
}

impl AnalyzeArgs {
    /// The ISO 2631:1978 boundary asked for, or reduced comfort.
    pub fn boundary(&self) -> Boundary1978 {
        self.boundary.unwrap_or(Boundary1978::ReducedComfort)
    }

    /// The ISO 2631:1978 exposure asked for, or 1 h.
    pub fn exposure(&self) -> Exposure {
        self.exposure.unwrap_or(Exposure::H1)
    }
}

/// `--set NAME=VALUE`: a parameter name and a finite number.
pub fn parse_set(s: &str) -> Result<(String, f64), String> {
    let (name, value) = s
        .split_once('=')
        .ok_or_else(|| format!("`{s}`: write NAME=VALUE, e.g. ks=20000"))?;
    let name = name.trim();
    if name.is_empty() {
        return Err(format!("`{s}`: the parameter name before `=` is empty"));
    }
    match value.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok((name.to_string(), v)),
        _ => Err(format!("`{s}`: {} is not a finite number", value.trim())),
    }
}

/// A vehicle option given with --model, or a design option the chosen
/// suspension does not have: refused, naming what applies instead.
fn refuse_inapplicable(args: &AnalyzeArgs) -> CliResult {
    let d = &args.design;
    let springs = [
        ("--k1", d.k1),
        ("--k2", d.k2),
        ("--b1", d.b1),
        ("--b2", d.b2),
    ]
    .into_iter()
    .find(|(_, x)| x.is_some())
    .map(|(name, _)| name);
    let refuse = |msg: String| Err(super::not_applicable(msg));
    if args.bands && args.common.json {
        return refuse(
            "--bands adds the band table to the printed report; --json always carries every band \
             (`iso[].band_rms_ms2`, with --model `iso2631.<output>.bands`): drop --bands"
                .into(),
        );
    }
    if args.model.is_some() {
        if let Some(name) = springs.or(d.gains.as_ref().map(|_| "--gains")) {
            return refuse(format!(
                "{name} sets the built-in vehicle's suspension and does not apply to --model: \
                 set the model file's parameters with --set NAME=VALUE (its gains are its [feedback] K or its [lqr] design)"
            ));
        }
        return Ok(());
    }
    if !args.sets.is_empty() {
        return refuse(
            "--set sets a model file's parameters and applies only with --model FILE; \
             for the vehicle use --k1, --k2, --b1, --b2 or --gains"
                .into(),
        );
    }
    let suspension = args
        .suspension
        .expect("clap requires --suspension without --model");
    if let (Some(name), false) = (springs, suspension == Suspension::Passive) {
        return refuse(format!(
            "{name} sets the passive suspension's springs and dampers: use it with -s passive \
             (the {suspension} suspension has none; --gains sets the active one's gains)"
        ));
    }
    if d.gains.is_some() && !suspension.has_gains() {
        return refuse(format!(
            "--gains sets the active regulator: use it with -s active or -s blind \
             (the {suspension} suspension has no feedback; --k1, --k2, --b1, --b2 set the passive one)"
        ));
    }
    Ok(())
}

/// Springs, dampers and gains given on the command line.
#[derive(Args, Debug, Clone)]
pub struct DesignOverrides {
    /// Passive spring K1 (ft·lb/rad); default: the vehicle file's.
    #[arg(long, allow_negative_numbers = true)]
    pub k1: Option<f64>,
    /// Passive spring K2 (ft·lb/rad).
    #[arg(long, allow_negative_numbers = true)]
    pub k2: Option<f64>,
    /// Passive damper B1 (ft·lb·s/rad).
    #[arg(long, allow_negative_numbers = true)]
    pub b1: Option<f64>,
    /// Passive damper B2 (ft·lb·s/rad).
    #[arg(long, allow_negative_numbers = true)]
    pub b2: Option<f64>,
    /// Explicit active gains: 12 comma-separated numbers, the δw1 row then the δw2 row,
    /// on the states h̄_v', θ_v', h̄_r, θ_r, θ_ga', θ_ga (nondimensional). Default: the
    /// vehicle file's gains, or the LQR design from its weights.
    #[arg(
        long,
        value_name = "G11,..,G26",
        value_delimiter = ',',
        allow_hyphen_values = true
    )]
    pub gains: Option<Vec<f64>>,
}

impl DesignOverrides {
    /// Apply to the study options, refusing non-physical values.
    pub fn apply(&self, v: &Vehicle, opt: &mut StudyOptions) -> Result<(), CliError> {
        let base = Springs::of(v);
        let pick = |name: &str, x: Option<f64>, d: f64, strict: bool| -> Result<f64, CliError> {
            match x {
                None => Ok(d),
                Some(x) if x.is_finite() && (x > 0.0 || (!strict && x == 0.0)) => Ok(x),
                Some(x) => Err(CliError::bad_input(anyhow::anyhow!(
                    "--{name} {x} is not allowed: springs must be ≥ 0 and dampers > 0"
                ))),
            }
        };
        if self.k1.is_some() || self.k2.is_some() || self.b1.is_some() || self.b2.is_some() {
            opt.springs = Some(Springs {
                k1: pick("k1", self.k1, base.k1, false)?,
                k2: pick("k2", self.k2, base.k2, false)?,
                b1: pick("b1", self.b1, base.b1, true)?,
                b2: pick("b2", self.b2, base.b2, true)?,
            });
        }
        if let Some(g) = &self.gains {
            if g.len() != 12 {
                return Err(CliError::bad_input(anyhow::anyhow!(
                    "--gains needs 12 numbers (the δw1 row, then the δw2 row), got {}",
                    g.len()
                )));
            }
            if let Some(bad) = g.iter().find(|x| !x.is_finite()) {
                return Err(CliError::bad_input(anyhow::anyhow!(
                    "--gains: {bad} is not a finite number"
                )));
            }
            opt.gains = Some(Gains::from_row_slice(g));
        }
        Ok(())
    }
}

pub fn run(args: AnalyzeArgs) -> CliResult {
    if let Some(path) = &args.model {
        if args.common.vehicle.is_some() {
            return Err(CliError::bad_input(anyhow::anyhow!(
                "--model and --vehicle: a model file is the whole system; give one of them"
            )));
        }
        refuse_inapplicable(&args)?;
        return super::model::analyze(path, &model_request(&args));
    }
    refuse_inapplicable(&args)?;
    let suspension = args
        .suspension
        .expect("clap requires --suspension without --model");
    let mut v = load_vehicle(args.common.vehicle.as_deref())?;
    super::apply_rms_scale(&mut v, args.rms_scale)?;
    let mut opt = StudyOptions::defaults(&v);
    opt.boundary = args.boundary();
    opt.exposure = args.exposure();
    for &x in &args.stations {
        if !x.is_finite() {
            return Err(CliError::bad_input(anyhow::anyhow!(
                "--station {x}: give a finite position in chords"
            )));
        }
        opt.stations.push(Station {
            name: format!("x{x}"),
            x,
        });
    }
    args.design.apply(&v, &mut opt)?;
    let s = study(&v, suspension, &opt)?;
    let extra = if args.spectrum || args.history {
        Some(study_extras(&v, &s)?)
    } else {
        None
    };
    if args.common.json {
        print_json(&study_json(&v, &s, &args, extra.as_ref()));
    } else {
        print_tables(&v, &s, &opt, &args, extra.as_ref());
    }
    Ok(())
}

/// What `analyze --model` was asked for.
fn model_request(args: &AnalyzeArgs) -> super::model::AnalyzeRequest {
    super::model::AnalyzeRequest {
        json: args.common.json,
        boundary: args.boundary(),
        exposure: args.exposure(),
        boundary_given: args.boundary.is_some() || args.exposure.is_some(),
        sets: args.sets.clone(),
        spectrum: args.spectrum,
        bands: args.bands,
        history: args.history,
    }
}

/// The JSON object of one study (the shape the issue fixes, plus `iso`).
pub fn study_json(v: &Vehicle, s: &Study, args: &AnalyzeArgs, extra: Option<&Extras>) -> Value {
    let eig: Vec<Value> = s
        .eigenvalues
        .iter()
        .map(|z| json!({"re": z.re, "im": z.im}))
        .collect();
    let tau = v.flight.tau_dynamic_s;
    let modes: Vec<Value> = s
        .modes
        .iter()
        .map(|m| {
            let d = DampColumns::of(m, tau);
            json!({"eigenvalue": {"re": m.re, "im": m.im},
                   "natural_frequency_rad_s": d.natural_rad_s,
                   "natural_frequency_hz": d.natural_hz,
                   "damped_frequency_hz": d.damped_hz,
                   "damping_ratio": m.damping, "period_s": m.period_s,
                   "time_constant_s": m.time_constant_s,
                   "ratio_mag": m.ratio_mag, "ratio_deg": m.ratio_deg})
        })
        .collect();
    let rms = match &s.rms {
        Ok(values) => {
            let mut accel = Map::new();
            let mut gap = Map::new();
            let mut dw = Map::new();
            for (o, &r) in s.outputs.iter().zip(values) {
                match &o.quantity {
                    Quantity::Accel(st) => {
                        accel.insert(st.name.clone(), json!(r));
                    }
                    Quantity::GapLe => {
                        gap.insert("le".into(), json!(r));
                    }
                    Quantity::GapTe => {
                        gap.insert("te".into(), json!(r));
                    }
                    Quantity::Dw1 => {
                        dw.insert("dw1".into(), json!(r));
                    }
                    Quantity::Dw2 => {
                        dw.insert("dw2".into(), json!(r));
                    }
                }
            }
            json!({"accel_g": accel, "gap_in": gap, "dw_rad": dw})
        }
        Err(_) => Value::Null,
    };
    let mut obj = json!({
        "suspension": s.suspension.name(),
        "eigenvalues": eig,
        "eigenvalue_unit": "1/tau_D",
        "modes": modes,
        "rms": rms,
    });
    if let Err(why) = &s.rms {
        obj["rms_unavailable"] = json!(why);
    }
    if let Some(g) = s.system.gains {
        obj["gains"] = json!([
            (0..6).map(|c| g[(0, c)]).collect::<Vec<_>>(),
            (0..6).map(|c| g[(1, c)]).collect::<Vec<_>>()
        ]);
    }
    let iso: Vec<Value> = s
        .iso
        .iter()
        .map(|seat| {
            json!({"station": seat.station.name, "x": seat.station.x,
                "boundary": format!("{} {}", args.boundary(), args.exposure()),
                "worst_band_hz": seat.comparison.worst_band.map(|i| seat.bands[i].nominal_hz),
                "worst_ratio": seat.comparison.worst_ratio,
                "band_centre_hz": seat.bands.iter().map(|b| b.centre_hz).collect::<Vec<_>>(),
                "band_rms_ms2": seat.band_rms_ms2,
                "wk_weighted_rms_ms2": seat.weighted_rms_ms2, "comfort": seat.comfort})
        })
        .collect();
    obj["iso"] = json!(iso);
    if let Some(extra) = extra {
        if args.spectrum {
            let mut spec = Map::new();
            spec.insert("f_hz".into(), json!(extra.f_hz));
            for (name, values) in &extra.psd {
                spec.insert(format!("psd_g2_per_hz_{name}"), json!(values));
            }
            obj["spectrum"] = Value::Object(spec);
        }
        if args.history {
            let h = &extra.history;
            obj["history"] =
                json!({"t_s": h.t_s, "h_r_chords": h.state(H_R), "theta_r_rad": h.state(TH_R)});
        }
    }
    obj
}

fn print_tables(
    v: &Vehicle,
    s: &Study,
    opt: &StudyOptions,
    args: &AnalyzeArgs,
    extra: Option<&Extras>,
) {
    println!(
        "{} suspension of {} ({} states)",
        s.suspension,
        v.name,
        s.system.n()
    );
    print_gains(s);
    print_modes(v, s);
    print_rms(v, s, opt);
    if args.bands {
        print_bands(s);
    }
    if let Some(extra) = extra {
        print_extras(args, extra);
    }
}

/// The feedback gains, where the suspension has them.
fn print_gains(s: &Study) {
    if let Some(g) = s.system.gains {
        println!("\nfeedback gains u = G x (nondimensional):");
        println!(
            "  {:>6} {}",
            "",
            s.system
                .state_names
                .iter()
                .map(|n| format!("{n:>11}"))
                .collect::<String>()
        );
        for (r, name) in ["dw1", "dw2"].iter().enumerate() {
            println!(
                "  {name:>6} {}",
                (0..6)
                    .map(|c| format!("{:>11.4}", g[(r, c)]))
                    .collect::<String>()
            );
        }
    }
}

/// A mode's frequencies as `damp` gives them, in real time: ω_n = |λ|/τ_D
/// (rad/s and Hz) and the damped frequency |Im λ|/(2π τ_D) (Hz; 0 for a
/// real pole).
struct DampColumns {
    natural_rad_s: f64,
    natural_hz: f64,
    damped_hz: f64,
}

impl DampColumns {
    fn of(m: &Mode, tau_d_s: f64) -> DampColumns {
        let two_pi = 2.0 * std::f64::consts::PI;
        let natural_rad_s = m.re.hypot(m.im) / tau_d_s;
        DampColumns {
            natural_rad_s,
            natural_hz: natural_rad_s / two_pi,
            damped_hz: m.im.abs() / (two_pi * tau_d_s),
        }
    }
}

/// The modes table in `damp`'s columns (eigenvalue, natural frequency,
/// damping ratio, damped frequency, period), with the time constant of a
/// real pole and the heave/pitch ratio of an oscillatory mode.
fn print_modes(v: &Vehicle, s: &Study) {
    let tau = v.flight.tau_dynamic_s;
    println!("\nmodes (eigenvalues in 1/tau_D, tau_D = {tau} s; frequencies in real time):");
    println!(
        "  {:>22}  {:>9} {:>8} {:>8} {:>9} {:>9} {:>8} {:>11} {:>9}",
        "eigenvalue",
        "wn rad/s",
        "wn Hz",
        "damping",
        "wd Hz",
        "period s",
        "tau s",
        "|h_r/th_r|",
        "phase deg"
    );
    for m in &s.modes {
        let opt_num = |x: Option<f64>| x.map(num).unwrap_or_else(|| "-".into());
        let ev = if m.im != 0.0 {
            format!("{:.4} ± {:.4}i", m.re, m.im)
        } else {
            format!("{:.4}", m.re)
        };
        let d = DampColumns::of(m, tau);
        println!(
            "  {:>22}  {:>9} {:>8} {:>8.4} {:>9} {:>9} {:>8} {:>11} {:>9}",
            ev,
            num(d.natural_rad_s),
            num(d.natural_hz),
            m.damping,
            num(d.damped_hz),
            opt_num(m.period_s),
            opt_num(m.time_constant_s),
            opt_num(m.ratio_mag),
            opt_num(m.ratio_deg)
        );
    }
}

/// The rms responses and the ISO 2631 verdict of each seat, or why there
/// are none.
fn print_rms(v: &Vehicle, s: &Study, opt: &StudyOptions) {
    match &s.rms {
        Err(why) => println!("\nno rms: {why}"),
        Ok(values) => {
            println!(
                "\nrms responses (Lyapunov equation, input scale k = {}):",
                v.guideway.rms_scale
            );
            for (o, r) in s.outputs.iter().zip(values) {
                let what = match &o.quantity {
                    Quantity::Accel(st) => {
                        format!("vertical acceleration at {} ({:.2}c)", st.name, st.x)
                    }
                    Quantity::GapLe => "gap variation, leading edge".into(),
                    Quantity::GapTe => "gap variation, trailing edge".into(),
                    Quantity::Dw1 => "winglet deflection dw1".into(),
                    Quantity::Dw2 => "winglet deflection dw2".into(),
                };
                println!("  {:<42} {:>12} {}", what, num(*r), o.unit);
            }
            if let Some(res) = s.lyapunov_residual {
                println!("  (Lyapunov relative residual {res:.1e})");
            }
            println!(
                "\nISO 2631:1978 {} {} (band rms / boundary, 1-80 Hz) and ISO 2631-1:1997 W_k:",
                opt.boundary, opt.exposure
            );
            for seat in &s.iso {
                let worst = match (seat.comparison.worst_band, seat.comparison.worst_ratio) {
                    (Some(i), Some(r)) => {
                        format!("worst {:.3} at {} Hz", r, seat.bands[i].nominal_hz)
                    }
                    _ => "no band judged".into(),
                };
                println!(
                    "  {:<8} {:<28} a_w = {:.4} m/s² ({})",
                    seat.station.name, worst, seat.weighted_rms_ms2, seat.comfort
                );
            }
        }
    }
}

/// `--bands`: each seat's one-third-octave band rms and boundary ratio.
fn print_bands(s: &Study) {
    for seat in &s.iso {
        println!("\none-third-octave bands at {} (m/s²):", seat.station.name);
        println!("  {:>8} {:>12} {:>10}", "band Hz", "rms m/s²", "ratio");
        for (i, b) in seat.bands.iter().enumerate() {
            let ratio = seat.comparison.ratios[i]
                .map(|r| format!("{r:.4}"))
                .unwrap_or_else(|| "-".into());
            println!(
                "  {:>8} {:>12} {:>10}",
                b.nominal_hz,
                num(seat.band_rms_ms2[i]),
                ratio
            );
        }
    }
}

/// `--spectrum` and `--history`: the acceleration PSD and the free response.
fn print_extras(args: &AnalyzeArgs, extra: &Extras) {
    if args.spectrum {
        println!("\nacceleration PSD (g²/Hz, one-sided):");
        let names: String = extra.psd.iter().map(|(n, _)| format!("{n:>16}")).collect();
        println!("  {:>10}{names}", "f Hz");
        for (i, f) in extra.f_hz.iter().enumerate() {
            let row: String = extra
                .psd
                .iter()
                .map(|(_, p)| format!("{:>16}", num(p[i])))
                .collect();
            println!("  {f:>10.4}{row}");
        }
    }
    if args.history {
        let h = &extra.history;
        println!("\nfree response (theta_r0 = 0.1 rad, h_r0' = -1.0):");
        println!("  {:>8} {:>14} {:>14}", "t s", "h_r chords", "theta_r rad");
        let (hr, th) = (h.state(H_R), h.state(TH_R));
        for i in (0..h.t_s.len()).step_by(5) {
            println!("  {:>8.2} {:>14} {:>14}", h.t_s[i], num(hr[i]), num(th[i]));
        }
    }
}
