//! `design robust`: a state feedback for a sweep file's box of plant
//! uncertainty, certified: the design (`robust::design_lmi`), then for it and
//! for the baseline (the model's own design: a model's `[lqr]` law, the
//! TRACV's LQR) the certified stability margin over the box
//! (`robust::certify`), the certified worst-case cost and each output's
//! rms over the box (`robust::ride_certify`, each an interval [lower, upper]
//! with lower the value at a real point and upper a proof), and a check of
//! both from scratch: the closed loop assembled directly at the nominal and
//! at every corner of the box (the first 2^12), its covariance by Lyapunov
//! and its cost from the design's own weight matrices
//! ([`DesignPlant::reference_cost`]), which must be stable, agree with the
//! interval's nominal and stay below its upper bound.
use std::time::Instant;

use nalgebra::DMatrix;

use crate::family::{FamilyError, Scope};
use crate::robust::certify::{box_axes, certify_plan, BoxAxis, CertifyOptions, CpuVertices};
use crate::robust::design_lmi::{box_vertices, lmi_design, LmiFailure};
use crate::robust::design_plant::DesignPlant;
use crate::robust::design_tuned::{tune, TuneOptions, TuneResult, TuneStart};
use crate::robust::ride_certify::{
    ride_interval, RideInterval, RideOptions, RideProblem, RideSystem, RideTarget,
};
use crate::robust::ride_plan::batched_candidates;
use crate::robust::subbox::SubBox;
use crate::robust::RobustError;
use crate::sweep::plan::{Plan, Points};
use crate::sweep::run::Backend;

/// How the gain is found.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The convex guaranteed-cost state feedback over the vertices.
    Lmi,
    /// The worst case over the box's corners and samples minimised over the
    /// gain's free entries (`robust::design_tuned`), then certified.
    Tuned,
}

/// The options of a robust design.
#[derive(Clone, Copy, Debug)]
pub struct DesignOptions {
    pub method: Method,
    /// The certified intervals' limits.
    pub ride: RideOptions,
    /// The stability certificate's relative width.
    pub width: f64,
    /// `Tuned`: the tuning's limits.
    pub tune: TuneOptions,
}

impl Default for DesignOptions {
    /// Tuned, the intervals to 1 % or 60 s each (the TRACV's tuned gains
    /// reach no 1 % gap in minutes), the tuning's defaults.
    fn default() -> Self {
        DesignOptions {
            method: Method::Tuned,
            ride: RideOptions {
                gap: 1e-2,
                time_limit: Some(std::time::Duration::from_secs(60)),
                max_boxes: 20_000,
            },
            width: 1e-3,
            tune: TuneOptions::default(),
        }
    }
}

/// A certified design.
#[derive(Clone, Debug)]
pub struct Assessment {
    /// K (inputs × states), u = K x.
    pub gain: DMatrix<f64>,
    /// The stability margin over the box (× the box about the nominal;
    /// None for a box of one point).
    pub margin_lower: Option<f64>,
    pub margin_upper: Option<f64>,
    pub stable_for_all: Option<bool>,
    /// The worst-case cost and each output's rms (None when the box is not
    /// proven stable).
    pub cost: Option<RideInterval>,
    pub rms: Vec<RideInterval>,
    pub check: Check,
}

/// The from-scratch check of a design (module doc).
#[derive(Clone, Debug, serde::Serialize)]
pub struct Check {
    /// Points checked (the nominal and the corners).
    pub points: usize,
    /// Every one stable.
    pub stable: bool,
    /// The cost at the nominal and the largest at a corner (None: unstable somewhere).
    pub nominal_cost: Option<f64>,
    pub max_corner_cost: Option<f64>,
}

/// The answer of `design robust`.
#[derive(Clone, Debug)]
pub struct DesignReport {
    pub method: Method,
    pub robust: Assessment,
    pub baseline: Assessment,
    /// The LMI's bound on the worst-case cost (`--method lmi`; with
    /// `tuned`, the bound of its LMI start, where it had one).
    pub lmi_bound: Option<f64>,
    /// How the tuned gain was found (`--method tuned`).
    pub tuning: Option<TuneResult>,
    /// Seconds spent finding the gain (the SDPs), of `elapsed_s`.
    pub design_s: f64,
    pub vertices: usize,
    pub axes: Vec<BoxAxis>,
    pub nominal: Vec<f64>,
    pub plant: DesignPlant,
    pub elapsed_s: f64,
}

/// The box of `plan` (axes and every parameter's nominal), refusing one that
/// does not contain its nominal.
pub fn design_box(plan: &Plan) -> Result<(Vec<f64>, Vec<BoxAxis>), RobustError> {
    let Points::Grid(grid) = &plan.points else {
        return Err(RobustError::BadInput(format!(
            "{}: design robust needs a grid sweep file ([[axis]] entries define the box); this one draws [samples]",
            plan.source
        )));
    };
    let mut nominal = plan.family.nominal();
    let axes = box_axes(plan, grid, &mut nominal)?;
    Ok((nominal, axes))
}

/// Design and certify (module doc). `progress` names each stage.
pub fn design_robust(
    plan: &Plan,
    opts: &DesignOptions,
    progress: &mut dyn FnMut(&str),
) -> Result<DesignReport, RobustError> {
    design_robust_batched(plan, opts, None, progress)
}

/// [`design_robust`] with the tuning's candidate worst points also drawn
/// from one batched evaluation of the box per round on `batch` (the sweep's
/// GPU or CPU backend; `ride_plan::batched_candidates`).
pub fn design_robust_batched(
    plan: &Plan,
    opts: &DesignOptions,
    batch: Option<&mut Backend>,
    progress: &mut dyn FnMut(&str),
) -> Result<DesignReport, RobustError> {
    let start = Instant::now();
    let RobustGain {
        plant,
        nominal,
        axes,
        gain,
        lmi_bound,
        tuning,
    } = robust_gain(plan, opts, batch, progress)?;
    let vertices = 1usize << axes.len().min(usize::BITS as usize - 1);
    let design_s = start.elapsed().as_secs_f64();
    progress("certifying the robust design");
    let robust = assess(plan, &plant, &gain, &nominal, &axes, opts, progress)?;
    progress("certifying the baseline design");
    let baseline = assess(
        plan,
        &plant,
        &plant.baseline,
        &nominal,
        &axes,
        opts,
        progress,
    )?;
    Ok(DesignReport {
        method: opts.method,
        robust,
        baseline,
        lmi_bound,
        tuning,
        design_s,
        vertices,
        axes,
        nominal,
        plant,
        elapsed_s: start.elapsed().as_secs_f64(),
    })
}

/// The gain of a robust design before its certification: the plant and its
/// box, K, the LMI's bound (where it ran) and how the tuning went (`tuned`).
#[derive(Clone, Debug)]
pub struct RobustGain {
    pub plant: DesignPlant,
    pub nominal: Vec<f64>,
    pub axes: Vec<BoxAxis>,
    pub gain: DMatrix<f64>,
    pub lmi_bound: Option<f64>,
    pub tuning: Option<TuneResult>,
}

/// Find the gain of `opts.method` over the box of `plan` (module doc of
/// `robust::design_tuned` for `tuned`); nothing is certified here.
pub fn robust_gain(
    plan: &Plan,
    opts: &DesignOptions,
    mut batch: Option<&mut Backend>,
    progress: &mut dyn FnMut(&str),
) -> Result<RobustGain, RobustError> {
    let plant = DesignPlant::new(&plan.family, &plan.source)?;
    let (nominal, axes) = design_box(plan)?;
    let (gain, lmi_bound, tuning) = match opts.method {
        Method::Lmi => {
            let (g, b) = lmi_gain(&plant, &nominal, &axes, progress)?;
            (g, Some(b), None)
        }
        Method::Tuned => {
            let mut starts = Vec::new();
            let mut lmi_bound = None;
            if plant.structure.is_none() && !axes.is_empty() {
                // The LMI start where it exists; an infeasible LMI leaves
                // the other starts.
                if let Ok((g, b)) = lmi_gain(&plant, &nominal, &axes, progress) {
                    starts.push(TuneStart {
                        name: "lmi".into(),
                        gain: g,
                    });
                    lmi_bound = Some(b);
                }
            }
            starts.extend(other_starts(&plant, starts.first().map(|s| &s.gain)));
            let whole = whole_box(&nominal, &axes);
            let mut batched = |k: &DMatrix<f64>| -> Vec<Vec<f64>> {
                let (Some(backend), Some(whole)) = (batch.as_deref_mut(), whole.as_ref()) else {
                    return Vec::new();
                };
                let Ok(family) = plant.with_gain(k) else {
                    return Vec::new();
                };
                let plan_k = Plan {
                    family,
                    ..plan.clone()
                };
                batched_candidates(&plan_k, whole, backend)
                    .map(|c| c.per_output.into_iter().flat_map(|(_, p)| p).collect())
                    .unwrap_or_default()
            };
            let t = tune(
                &plant,
                &nominal,
                &axes,
                &starts,
                &opts.tune,
                &mut batched,
                progress,
            )?;
            (t.gain.clone(), lmi_bound, Some(t))
        }
    };
    Ok(RobustGain {
        plant,
        nominal,
        axes,
        gain,
        lmi_bound,
        tuning,
    })
}

/// The LMI design's gain and bound, or the refusal of an infeasible box.
fn lmi_gain(
    plant: &DesignPlant,
    nominal: &[f64],
    axes: &[BoxAxis],
    progress: &mut dyn FnMut(&str),
) -> Result<(DMatrix<f64>, f64), RobustError> {
    progress("solving the guaranteed-cost LMIs");
    match lmi_design(plant, nominal, axes)? {
        Ok(d) => Ok((d.gain, d.bound)),
        Err(LmiFailure::Infeasible { largest_feasible }) => Err(RobustError::NoCommonLyapunov(format!(
            "no common quadratic Lyapunov function for this box; the largest scale found feasible is {}",
            largest_feasible.map_or(
                "none (not even the nominal plant alone: it has no stabilising state feedback)".into(),
                |s| format!("{s:.6} (x the box about the nominal); shrink the box below that scale")
            )
        ))),
    }
}

/// The tuning's starts beside the LMI design: the baseline, and the
/// midpoint of the two (or, without an LMI start, the baseline × 0.8 and
/// × 1.25).
fn other_starts(plant: &DesignPlant, lmi: Option<&DMatrix<f64>>) -> Vec<TuneStart> {
    let b = &plant.baseline;
    let start = |name: &str, gain: DMatrix<f64>| TuneStart {
        name: name.into(),
        gain,
    };
    let mut v = vec![start("baseline", b.clone())];
    match lmi {
        Some(l) => v.push(start("midpoint of lmi and baseline", 0.5 * (l + b))),
        None => {
            v.push(start("baseline x 0.8", 0.8 * b));
            v.push(start("baseline x 1.25", 1.25 * b));
        }
    }
    v
}

/// The box at scale 1 as a sub-box of every parameter (None for one point).
fn whole_box(nominal: &[f64], axes: &[BoxAxis]) -> Option<SubBox> {
    if axes.is_empty() {
        return None;
    }
    let (mut lo, mut hi) = (nominal.to_vec(), nominal.to_vec());
    for a in axes {
        lo[a.param] = a.nominal - a.below;
        hi[a.param] = a.nominal + a.above;
    }
    Some(SubBox { lo, hi })
}

/// Certify gain `k` over the box: stability margin, worst-case cost and rms,
/// and the from-scratch check.
pub fn assess(
    plan: &Plan,
    plant: &DesignPlant,
    k: &DMatrix<f64>,
    nominal: &[f64],
    axes: &[BoxAxis],
    opts: &DesignOptions,
    progress: &mut dyn FnMut(&str),
) -> Result<Assessment, RobustError> {
    let family = plant.with_gain(k)?;
    let check = check_design(plant, k, nominal, axes);
    let mut a = Assessment {
        gain: k.clone(),
        margin_lower: None,
        margin_upper: None,
        stable_for_all: Some(check.stable),
        cost: None,
        rms: Vec::new(),
        check,
    };
    if !axes.is_empty() {
        // A box of one point has no margin to certify; its stability is
        // proven below by the ride bound's P (or refuted by the check).
        let plan_k = Plan {
            family: family.clone(),
            ..plan.clone()
        };
        let copts = CertifyOptions {
            width: opts.width,
            ..CertifyOptions::default()
        };
        let c = certify_plan(&plan_k, &copts, &mut CpuVertices, &mut |_| {})?.certificate;
        (a.margin_lower, a.margin_upper) = (Some(c.lower), c.upper);
        a.stable_for_all = c.stable_for_all;
    }
    if a.stable_for_all != Some(true) {
        return Ok(a);
    }
    let psys = family.exact_form(Scope::Whole).map_err(|e| match e {
        FamilyError::NotMultiAffine(why) => RobustError::BadInput(why),
        e => e.into(),
    })?;
    let sys = RideSystem::new(&psys)
        .map_err(|e| RobustError::BadInput(format!("{}: {e}", plan.source)))?;
    let reference = |p: &[f64]| family.assemble(p);
    let problem = RideProblem {
        sys,
        nominal: nominal.to_vec(),
        axes: axes.to_vec(),
        reference: &reference,
    };
    progress("bounding the worst-case cost");
    let cost = ride_interval(&problem, &plant.cost.target(k), &opts.ride)?;
    let (names, units, scales) = (
        family.output_names(),
        family.output_units(),
        family.output_scales(),
    );
    for (i, name) in names.iter().enumerate() {
        progress(&format!("bounding the worst-case rms of {name}"));
        let t = RideTarget::output(name, &units[i], plant.n, plant.m, i, scales[i]);
        a.rms.push(ride_interval(&problem, &t, &opts.ride)?);
    }
    confirm(&a.check, &cost)?;
    if axes.is_empty() {
        // Proven stable only where the bound's P ≻ 0 solved the strict LMI.
        a.stable_for_all = Some(cost.upper.is_some());
    }
    a.cost = Some(cost);
    Ok(a)
}

/// The from-scratch check at the nominal and the box's corners.
fn check_design(plant: &DesignPlant, k: &DMatrix<f64>, nominal: &[f64], axes: &[BoxAxis]) -> Check {
    let free = &axes[..axes.len().min(12)];
    let nominal_cost = plant.reference_cost(k, nominal);
    let corners: Vec<Option<f64>> = box_vertices(nominal, free, 1.0)
        .iter()
        .map(|p| plant.reference_cost(k, p))
        .collect();
    let stable = nominal_cost.is_some() && corners.iter().all(Option::is_some);
    Check {
        points: corners.len() + 1,
        stable,
        nominal_cost,
        max_corner_cost: stable.then(|| corners.iter().flatten().fold(f64::MIN, |a, &b| a.max(b))),
    }
}

/// A certified interval must agree with the direct check: the same nominal
/// (to 1e-7 relative) and every corner below the upper bound (to 1e-9).
fn confirm(check: &Check, cost: &RideInterval) -> Result<(), RobustError> {
    let inconsistent = |what: String| {
        Err(RobustError::Family(FamilyError::Inconsistent(format!(
            "design robust: {what}"
        ))))
    };
    let (Some(nom), Some(corner)) = (check.nominal_cost, check.max_corner_cost) else {
        return inconsistent(
            "the box is certified stable but the direct check found an unstable corner".into(),
        );
    };
    if (nom - cost.nominal).abs() > 1e-7 * nom.abs() {
        return inconsistent(format!(
            "the cost at the nominal is {nom} by direct assembly and {} from the family's rows",
            cost.nominal
        ));
    }
    if let Some(u) = cost.upper {
        if corner > u * (1.0 + 1e-9) {
            return inconsistent(format!(
                "a corner's cost {corner} is above the certified upper bound {u}"
            ));
        }
    }
    Ok(())
}
