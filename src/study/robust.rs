//! The report's comparison of suspensions redone under uncertainty
//! (`report --robust`): for each design, the nominal c.g. rms acceleration,
//! its certified worst case over a box of the stability derivatives (each
//! within ±spread of nominal, the gains and springs held at the design), and
//! the certified stability margin of that box.
//!
//! Each design becomes a grid sweep plan of the box (the same text a sweep
//! file would hold, so the parsing and validation are `certify`'s), is
//! certified (`robust::certify`), and, where the box is proven stable, gets
//! the c.g. acceleration's worst case from `robust::ride_plan` (a real point
//! below, a semidefinite-programming proof above). A design whose box is not
//! proven stable has no worst-case ride: its margin says by how much the box
//! must shrink. Nothing here decides a proof; it collects the two commands'
//! answers on one box for every design.
//!
//! The robust designs (`active-robust`, `blind-robust`) get their gain from
//! `design robust --method tuned` over the same box (`robust_gain`: the
//! report's cost, eq. 26–27, its worst case over corners and samples
//! minimised; the blind one keeps only the h_r and θ_r columns), and are
//! then certified exactly like the report's designs: the tuning is a search
//! and proves nothing; the certificate and the interval are the answer.
use std::path::Path;

use nalgebra::DMatrix;

use crate::family::tracv::{CONTROL_DERIVATIVES, DERIVATIVES};
use crate::numeric::lyapunov::covariance;
use crate::robust::certify::{certify_plan, CertifyOptions, PlanCertificate, VertexBackend};
use crate::robust::design_tuned::TuneOptions;
use crate::robust::ride_certify::{RideInterval, RideOptions};
use crate::robust::ride_plan::{certify_ride_batched, ride_targets};
use crate::robust::robust_design::{robust_gain, DesignOptions, Method};
use crate::robust::RobustError;
use crate::sweep::plan::Plan;
use crate::sweep::run::Backend;
use crate::vehicle::statespace::{blind_gains, Gains, Suspension};

/// The output whose worst case is compared: the c.g. seat's acceleration (g).
pub const CG_OUTPUT: &str = "accel_g_cg";

/// One design of the comparison: a suspension and, for the active ones,
/// its gains (None: the vehicle's own, the report's LQR), or, with
/// `robust`, the gain `design robust --method tuned` finds over the box
/// (the blind one keeping the blind structure).
#[derive(Clone, Debug)]
pub struct Design {
    pub name: String,
    pub suspension: Suspension,
    pub gains: Option<Gains>,
    pub robust: bool,
}

impl Design {
    /// The report's four suspensions with their own designs, each active
    /// one followed by its robust design (`active-robust`, `blind-robust`).
    pub fn report_designs() -> Vec<Design> {
        let mut designs = Vec::new();
        for &s in Suspension::ALL.iter() {
            let design = |robust: bool| Design {
                name: match robust {
                    true => format!("{}-robust", s.name()),
                    false => s.name().to_string(),
                },
                suspension: s,
                gains: None,
                robust,
            };
            designs.push(design(false));
            if s.has_gains() {
                designs.push(design(true));
            }
        }
        designs
    }
}

/// `derivatives.X` for the eight stability derivatives, and with
/// `with_control` also `control_derivatives.X` for the four winglet ones.
pub fn derivative_parameters(with_control: bool) -> Vec<String> {
    let stability = DERIVATIVES.iter().map(|d| format!("derivatives.{d}"));
    let control = CONTROL_DERIVATIVES
        .iter()
        .map(|d| format!("control_derivatives.{d}"));
    match with_control {
        true => stability.chain(control).collect(),
        false => stability.collect(),
    }
}

/// The box and the limits of each design's two searches.
#[derive(Clone, Debug)]
pub struct RobustOptions {
    /// Each derivative within ±spread (a fraction) of its nominal.
    pub spread: f64,
    /// The derivatives of the box (`derivatives.CL_h`, ...).
    pub parameters: Vec<String>,
    pub certify: CertifyOptions,
    pub ride: RideOptions,
    /// The robust designs' tuning (`robust::design_tuned`).
    pub tune: TuneOptions,
}

impl RobustOptions {
    /// ±10 % of the eight stability derivatives, the margin bracketed to 1 %
    /// up to twice the box, the ride to a 1 % gap.
    pub fn defaults() -> RobustOptions {
        RobustOptions {
            spread: 0.1,
            parameters: derivative_parameters(false),
            certify: CertifyOptions {
                width: 1e-2,
                ..CertifyOptions::default()
            },
            ride: RideOptions::default(),
            tune: TuneOptions::default(),
        }
    }
}

/// One design's row: nominal and certified worst-case c.g. rms (g), and the
/// certified margin (× the box's half-widths).
#[derive(Clone, Debug, serde::Serialize)]
pub struct DesignRow {
    pub name: String,
    pub suspension: Suspension,
    pub nominal_rms_cg_g: f64,
    /// The worst case over the box; None when the box is not proven stable.
    pub worst_rms_cg_g: Option<RideInterval>,
    pub stable_for_all: Option<bool>,
    pub margin_lower: f64,
    pub margin_upper: Option<f64>,
    /// Why the margin search stopped before its width, if it did.
    pub margin_stopped: Option<String>,
    /// The gains u = K x (inputs × the suspension's states) where the design
    /// has them: the report's LQR, or the tuned one of a robust design.
    pub gains: Option<Vec<Vec<f64>>>,
    /// The gains were tuned over the box (`Design::robust`).
    pub robust: bool,
}

/// The grid sweep text of the box for one suspension (two steps an axis).
fn box_text(suspension: Suspension, vehicle: Option<&Path>, opts: &RobustOptions) -> String {
    let quote = |s: &str| toml::Value::String(s.to_string()).to_string();
    let mut text = format!(
        "title = {}\nsuspension = {}\n",
        quote(&format!(
            "{suspension} suspension, stability derivatives within ±{} %",
            100.0 * opts.spread
        )),
        quote(suspension.name())
    );
    if let Some(v) = vehicle {
        text += &format!("vehicle = {}\n", quote(&v.display().to_string()));
    }
    for p in &opts.parameters {
        text += &format!(
            "\n[[axis]]\nparam = {}\nscale = [{:?}, {:?}]\nsteps = 2\n",
            quote(p),
            1.0 - opts.spread,
            1.0 + opts.spread
        );
    }
    text
}

/// The plan of a design's box, its gains set where the design has its own.
fn design_plan(
    design: &Design,
    vehicle: Option<&Path>,
    opts: &RobustOptions,
) -> Result<Plan, RobustError> {
    let text = box_text(design.suspension, vehicle, opts);
    let mut plan = Plan::from_toml(&text, &format!("the {} box", design.name), None)
        .map_err(|e| RobustError::BadInput(e.to_string()))?;
    if let (Some(g), crate::family::Source::Tracv(t)) = (design.gains, &mut plan.family.source) {
        t.gains = g;
    }
    Ok(plan)
}

/// Certify each design's box and bound its c.g. acceleration (module doc);
/// `progress` gets the design's name and the stage.
pub fn robust_comparison(
    designs: &[Design],
    vehicle: Option<&Path>,
    opts: &RobustOptions,
    vertices: &mut dyn VertexBackend,
    mut batch: Option<&mut Backend>,
    progress: &mut dyn FnMut(&str, &str),
) -> Result<Vec<DesignRow>, RobustError> {
    if !(opts.spread > 0.0 && opts.spread < 1.0) {
        return Err(RobustError::BadInput(format!(
            "--spread {}: write a fraction in (0, 1), e.g. 0.1 for ±10 %",
            opts.spread
        )));
    }
    let mut rows = Vec::new();
    for d in designs {
        let mut plan = design_plan(d, vehicle, opts)?;
        if d.robust {
            progress(&d.name, "tuning the gain over the box");
            let design = DesignOptions {
                method: Method::Tuned,
                tune: opts.tune,
                ..DesignOptions::default()
            };
            let found = robust_gain(&plan, &design, batch.as_deref_mut(), &mut |_| {})?;
            plan.family = found.plant.with_gain(&found.gain)?;
        }
        progress(&d.name, "certifying stability over the box");
        let pc = certify_plan(&plan, &opts.certify, vertices, &mut |_| {})?;
        let (targets, _) = ride_targets(&plan, &[CG_OUTPUT.to_string()])?;
        progress(&d.name, "bounding the worst-case c.g. acceleration");
        let no_cost = Err(String::from(
            "the comparison bounds the c.g. acceleration only",
        ));
        let ride = certify_ride_batched(
            &plan,
            &pc,
            &targets,
            &no_cost,
            &opts.ride,
            batch.as_deref_mut(),
            &mut |_| {},
        )?;
        rows.push(design_row(
            d,
            &plan,
            &pc,
            ride.map(|r| r.outputs[0].clone()),
        )?);
    }
    Ok(rows)
}

/// A row from a design's certificate and its ride interval.
fn design_row(
    d: &Design,
    plan: &Plan,
    pc: &PlanCertificate,
    worst: Option<RideInterval>,
) -> Result<DesignRow, RobustError> {
    let c = &pc.certificate;
    let names = plan.family.output_names();
    let i = names
        .iter()
        .position(|n| n == CG_OUTPUT)
        .expect("ride_targets found the output");
    let nominal = nominal_rms(plan, &pc.nominal, i)?;
    Ok(DesignRow {
        name: d.name.clone(),
        suspension: d.suspension,
        nominal_rms_cg_g: nominal,
        worst_rms_cg_g: worst,
        stable_for_all: c.stable_for_all,
        margin_lower: c.lower,
        margin_upper: c.upper,
        margin_stopped: c.stopped.clone(),
        gains: design_gains(plan),
        robust: d.robust,
    })
}

/// The gains the TRACV family feeds back, as rows (None for the rigid and
/// passive; the blind suspension's only on h_r and θ_r, the others 0).
fn design_gains(plan: &Plan) -> Option<Vec<Vec<f64>>> {
    let crate::family::Source::Tracv(t) = &plan.family.source else {
        return None;
    };
    let g = match t.suspension {
        Suspension::Blind => blind_gains(&t.gains),
        _ => t.gains,
    };
    t.suspension
        .has_gains()
        .then(|| g.row_iter().map(|r| r.iter().copied().collect()).collect())
}

/// Output `i`'s rms at the point `p` (its unit): √(c X cᵀ) × scale, X the
/// stationary covariance (Lyapunov).
fn nominal_rms(plan: &Plan, p: &[f64], i: usize) -> Result<f64, RobustError> {
    let (s, e) = plan.family.assemble(p);
    let n = plan.family.n_states();
    let a = DMatrix::from_row_slice(n, n, &s[..n * n]);
    let c = DMatrix::from_row_slice(1, n, &s[(n + i) * n..(n + i + 1) * n]);
    let (x, _) = covariance(&a, &DMatrix::from_column_slice(n, 1, &e))?;
    Ok(plan.family.output_scales()[i] * (&c * x * c.transpose())[(0, 0)].sqrt())
}
