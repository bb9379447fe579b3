//! The targets of `certify --ride` for a sweep file's family, and the run
//! over its certified box: each output's rms (the sweep's `rms_<output>`
//! columns, in their units) and, for a model with an `[lqr]` law, its cost
//! J = E[xᵀQx + 2xᵀNu + uᵀRu + yᵀQ_y y] with u = Kx, K the nominal design.
//!
//! The cost as a target of [`crate::robust::ride_certify`]: with u = Kx and
//! y = (C + DK)x (the family's output rows, so the perturbed plant's own),
//! J = tr(Q̃ X), Q̃ = [I; K]ᵀ [[Q, N], [Nᵀ, R]] [I; K] + (C + DK)ᵀ Q_y (C + DK).
//! Both weights must be positive semidefinite (refused otherwise: the bound
//! needs Q̃ ⪰ 0) and must not depend on a swept parameter (the weights are
//! fixed; what they weigh is each point's own). The rows are the PSD
//! factors: √λ_k v_kᵀ of the constant part's eigen-decomposition (negative
//! rounding-level eigenvalues of a PSD matrix set to 0, which can only raise
//! the target, so the upper bound stays one for tr(Q̃X)), and √μ_k u_kᵀ (C + DK)
//! of Q_y's. A TRACV active or blind family's cost is the report's
//! regulator cost (eq. 26–27), rows in `tracv_cost_target`.
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::design::lqr;
use crate::eval::metrics::{PointSet, RecordLayout};
use crate::family::model::ModelParam;
use crate::family::tracv::{Param as TracvParam, TracvFamily};
use crate::family::{FamilyError, Scope};
use crate::lti::model::ControlLaw;
use crate::robust::certify::PlanCertificate;
use crate::robust::ride_certify::{
    ride_interval_from, RideInterval, RideOptions, RideProblem, RideSystem, RideTarget, TargetKind,
    TargetRow,
};
use crate::robust::subbox::SubBox;
use crate::robust::RobustError;
use crate::sweep::plan::Plan;
use crate::sweep::run::Backend;
use crate::sweep::spec::try_metric_spec;

/// The certified worst-case ride of a box.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RideReport {
    pub gap: f64,
    pub outputs: Vec<RideInterval>,
    pub cost: Option<RideInterval>,
    /// Why there is no cost interval, when there is none.
    pub cost_absent: Option<String>,
    /// The batched evaluation that seeded the lower bounds, if one ran, or
    /// why none did.
    pub batch: Option<BatchSummary>,
    pub batch_absent: Option<String>,
}

/// The outputs to bound (`select`: by name; empty: every output, in the
/// family's order) and the cost target or why there is none.
pub fn ride_targets(
    plan: &Plan,
    select: &[String],
) -> Result<(Vec<RideTarget>, Result<RideTarget, String>), RobustError> {
    let family = &plan.family;
    let names = family.output_names();
    let units = family.output_units();
    let scales = family.output_scales();
    let n = family.n_states();
    let m = names.len();
    let picked: Vec<usize> = if select.is_empty() {
        (0..m).collect()
    } else {
        select
            .iter()
            .map(|s| {
                names.iter().position(|x| x == s).ok_or_else(|| {
                    RobustError::BadInput(format!(
                        "--output {s}: {} has no output of that name; its outputs are {}",
                        family.label(),
                        names.join(", ")
                    ))
                })
            })
            .collect::<Result<_, _>>()?
    };
    let outputs = picked
        .iter()
        .map(|&i| RideTarget::output(&names[i], &units[i], n, m, i, scales[i]))
        .collect();
    Ok((outputs, cost_target(plan)))
}

/// The `[lqr]` cost of a model family, or the report's regulator cost of a
/// TRACV active or blind family, as a target (module doc).
fn cost_target(plan: &Plan) -> Result<RideTarget, String> {
    let family = &plan.family;
    if let Some(tf) = family.tracv() {
        return tracv_cost_target(tf, &family.names);
    }
    let Some(mf) = family.model() else {
        return Err(format!("{} has no cost", family.label()));
    };
    let ControlLaw::Lqr {
        q, r, n: nw, qy, ..
    } = &mf.model.law
    else {
        return Err(format!("the model `{}` has no [lqr] law", mf.model.name));
    };
    let k = mf.base_gain.clone().ok_or("the [lqr] law has no gain")?;
    if let Some(i) = mf
        .params
        .iter()
        .position(|p| matches!(p, ModelParam::Gain(..)))
    {
        return Err(format!(
            "the gain entry {} is swept, so the cost's rows u = Kx vary; bound the outputs instead",
            family.names[i]
        ));
    }
    let values = mf.model.nominal.clone();
    let weights = [q, r, nw, qy];
    for (param, name) in mf.params.iter().zip(&family.names) {
        let ModelParam::Parameter(i) = *param else {
            continue;
        };
        let mut moved = values.clone();
        moved[i] = if moved[i] == 0.0 { 1.0 } else { 1.5 * moved[i] };
        if weights.iter().any(|w| w.eval(&moved) != w.eval(&values)) {
            return Err(format!(
                "the [lqr] weights depend on the swept parameter {name}; the cost over a box needs fixed weights"
            ));
        }
    }
    let ns = family.n_states();
    let (qm, rm, nm, qym) = (
        q.eval(&values),
        r.eval(&values),
        nw.eval(&values),
        qy.eval(&values),
    );
    let ni = k.nrows();
    let mut w0 = DMatrix::zeros(ns + ni, ns + ni);
    w0.view_mut((0, 0), (ns, ns)).copy_from(&qm);
    w0.view_mut((ns, ns), (ni, ni)).copy_from(&rm);
    if nm.nrows() == ns && nm.ncols() == ni {
        w0.view_mut((0, ns), (ns, ni)).copy_from(&nm);
        w0.view_mut((ns, 0), (ni, ns)).copy_from(&nm.transpose());
    }
    check_psd(&w0, "[[Q, N], [N', R]]")?;
    let mut ik = DMatrix::zeros(ns + ni, ns);
    ik.view_mut((0, 0), (ns, ns)).fill_with_identity();
    ik.view_mut((ns, 0), (ni, ns)).copy_from(&k);
    let q0 = ik.transpose() * &w0 * &ik;
    let m = family.output_names().len();
    let mut rows = Vec::new();
    for (lambda, v) in psd_factor(&q0) {
        rows.push(TargetRow {
            s_coef: vec![0.0; ns + m],
            constant: v.iter().map(|x| x * lambda.sqrt()).collect(),
            weight: 1.0,
        });
    }
    if qym.nrows() > 0 {
        rows.extend(output_weight_rows(&qym, &mf.order, ns, m)?);
    }
    Ok(RideTarget {
        name: "lqr_cost".into(),
        unit: "the [lqr] integrand's units".into(),
        kind: TargetKind::Cost,
        rows,
    })
}

/// The report's regulator cost (eq. 26–27) of a TRACV active or blind family:
/// J = Σ_i Z_i E[y_i²], y = M [x; u] with u = U x (`design::lqr::cost_outputs`,
/// `U` the family's fixed feedback, blind's masked). The two acceleration
/// rows of M [I; U] are rows 0 and 1 of the closed-loop A + BU, taken from S
/// so that they are the perturbed vehicle's own; the gap and winglet rows
/// hold only geometry and U, so they are constant. Nondimensional, in the
/// report's time unit τ_D, as `design lqr` minimises it.
fn tracv_cost_target(tf: &TracvFamily, names: &[String]) -> Result<RideTarget, String> {
    if !tf.suspension.has_gains() {
        return Err(format!(
            "the report's regulator cost (eq. 26-27) weighs the winglet commands of the active suspensions; the {} suspension has none (its outputs are bounded)",
            tf.suspension
        ));
    }
    if let Some(i) = tf
        .params
        .iter()
        .position(|p| matches!(p, TracvParam::Gain(..) | TracvParam::Path(_)))
    {
        return Err(format!(
            "the feedback gain {} is swept, so the cost's rows u = Gx vary; bound the outputs instead",
            names[i]
        ));
    }
    let sys = tf.system(&tf.nominal());
    let (n, m) = (sys.n(), tf.output_names().len());
    let cost_rows = lqr::cost_outputs(&tf.vehicle);
    let z = tf.vehicle.weights.as_array();
    let mut rows = Vec::new();
    for (i, &zi) in z.iter().enumerate().filter(|(_, zi)| **zi > 0.0) {
        let mut s_coef = vec![0.0; n + m];
        let mut constant = vec![0.0; n];
        if i < 2 {
            s_coef[i] = 1.0;
        } else {
            for (c, x) in constant.iter_mut().enumerate() {
                let u_part: f64 = (0..2)
                    .map(|k| cost_rows[(i, 6 + k)] * sys.controls[(k, c)])
                    .sum();
                *x = if c < 6 { cost_rows[(i, c)] } else { 0.0 } + u_part;
            }
        }
        rows.push(TargetRow {
            s_coef,
            constant,
            weight: zi,
        });
    }
    Ok(RideTarget {
        name: "lqr_cost".into(),
        unit: "nondimensional (report eq. 26-27, time unit tau_D)".into(),
        kind: TargetKind::Cost,
        rows,
    })
}

/// The rows √μ_k u_kᵀ (C + DK) of the output weight Q_y, as combinations of
/// S's output rows (`order`: the model output of each).
fn output_weight_rows(
    qy: &DMatrix<f64>,
    order: &[usize],
    ns: usize,
    m: usize,
) -> Result<Vec<TargetRow>, String> {
    check_psd(qy, "Qy")?;
    let mut rows = Vec::new();
    for (mu, u) in psd_factor(qy) {
        let mut s_coef = vec![0.0; ns + m];
        for (o, &uo) in u.iter().enumerate().filter(|(_, x)| **x != 0.0) {
            let pos = order
                .iter()
                .position(|&x| x == o)
                .ok_or("an output weighed by Qy is not in the family")?;
            s_coef[ns + pos] = uo * mu.sqrt();
        }
        rows.push(TargetRow {
            s_coef,
            constant: vec![0.0; ns],
            weight: 1.0,
        });
    }
    Ok(rows)
}

/// Refuses a weight with an eigenvalue below −1e-12 · its largest |entry|.
fn check_psd(w: &DMatrix<f64>, name: &str) -> Result<(), String> {
    let scale = w.amax();
    let eig = w.clone().symmetric_eigen();
    let min = eig.eigenvalues.min();
    if min < -1e-12 * scale {
        return Err(format!(
            "the [lqr] weight {name} is not positive semidefinite (eigenvalue {min:e}), so the cost is not a sum of squares and has no covariance bound"
        ));
    }
    Ok(())
}

/// The positive eigenpairs of a symmetric PSD matrix (eigenvalues ≤ 0 dropped).
fn psd_factor(w: &DMatrix<f64>) -> Vec<(f64, Vec<f64>)> {
    let sym = 0.5 * (w + w.transpose());
    let eig = sym.symmetric_eigen();
    (0..eig.eigenvalues.len())
        .filter(|&i| eig.eigenvalues[i] > 0.0)
        .map(|i| {
            (
                eig.eigenvalues[i],
                eig.eigenvectors.column(i).iter().copied().collect(),
            )
        })
        .collect()
}

/// The certified worst-case ride of the certificate's box (scale 1), or None
/// when the box is not proven stable (the margin says how far it must shrink).
pub fn certify_ride(
    plan: &Plan,
    pc: &PlanCertificate,
    targets: &[RideTarget],
    cost: &Result<RideTarget, String>,
    opts: &RideOptions,
    progress: &mut dyn FnMut(&str),
) -> Result<Option<RideReport>, RobustError> {
    certify_ride_batched(plan, pc, targets, cost, opts, None, progress)
}

/// [`certify_ride`] with the lower bounds seeded by one batched evaluation of
/// the box on `batch` (GPU or CPU sweep backend; [`batched_candidates`]).
pub fn certify_ride_batched(
    plan: &Plan,
    pc: &PlanCertificate,
    targets: &[RideTarget],
    cost: &Result<RideTarget, String>,
    opts: &RideOptions,
    batch: Option<&mut Backend>,
    progress: &mut dyn FnMut(&str),
) -> Result<Option<RideReport>, RobustError> {
    if pc.certificate.stable_for_all != Some(true) {
        return Ok(None);
    }
    let family = &plan.family;
    let psys = family.exact_form(Scope::Whole).map_err(|e| match e {
        FamilyError::NotMultiAffine(why) => RobustError::BadInput(format!(
            "{}: certify --ride needs the state matrix, the output rows and the noise column multi-affine in the box's parameters (each entering as p or 1/p); {why}",
            plan.source
        )),
        e => e.into(),
    })?;
    let sys = RideSystem::new(&psys)
        .map_err(|e| RobustError::BadInput(format!("{}: certify --ride: {e}", plan.source)))?;
    let reference = |p: &[f64]| family.assemble(p);
    let problem = RideProblem {
        sys,
        nominal: pc.nominal.clone(),
        axes: pc.axes.clone(),
        reference: &reference,
    };
    // A family without the sweep's ride metrics has no batch (the CPU
    // search still runs); a device failure is an error.
    let (candidates, batch_absent) = match batch {
        Some(backend) => {
            progress("batched candidates");
            match batched_candidates(plan, &problem.whole_box(), backend) {
                Ok(c) => (Some(c), None),
                Err(RobustError::BadInput(why)) => (None, Some(why)),
                Err(e) => return Err(e),
            }
        }
        None => (None, Some("no batch backend was given".into())),
    };
    let seeds = |name: &str| -> Vec<Vec<f64>> {
        let Some(c) = &candidates else {
            return Vec::new();
        };
        match c.per_output.iter().position(|(n, _)| n == name) {
            Some(i) => c.per_output[i].1.clone(),
            // The cost is not a batched column: every output's best points.
            None => c.per_output.iter().flat_map(|(_, p)| p.clone()).collect(),
        }
    };
    let mut outputs = Vec::new();
    for t in targets {
        progress(&t.name);
        outputs.push(ride_interval_from(&problem, t, opts, &seeds(&t.name))?);
    }
    let (cost, cost_absent) = match cost {
        Ok(t) => {
            progress(&t.name);
            (
                Some(ride_interval_from(&problem, t, opts, &seeds(&t.name))?),
                None,
            )
        }
        Err(why) => (None, Some(why.clone())),
    };
    Ok(Some(RideReport {
        gap: opts.gap,
        outputs,
        cost,
        cost_absent,
        batch: candidates.map(|c| c.summary),
        batch_absent,
    }))
}

/// Points the batch evaluated and where.
#[derive(Clone, Debug, serde::Serialize)]
pub struct BatchSummary {
    pub backend: String,
    pub adapter: String,
    pub points: u64,
    pub elapsed_s: f64,
}

/// Each output's best batched points (name, points).
pub struct Candidates {
    pub summary: BatchSummary,
    pub per_output: Vec<(String, Vec<Vec<f64>>)>,
}

/// Seeded samples of a batch beyond the corners.
pub const BATCH_SAMPLES: usize = 1 << 14;
/// Best points kept per output.
pub const BATCH_KEEP: usize = 8;

/// One batched evaluation of the box (the sweep's kernels, every output's
/// rms): its corners (the first 2^12) and [`BATCH_SAMPLES`] uniform samples
/// (ChaCha8, seed 25), and per output the [`BATCH_KEEP`] points of largest
/// batched rms. They are candidates only: the lower bound is each one's CPU
/// reference value.
pub fn batched_candidates(
    plan: &Plan,
    whole: &SubBox,
    backend: &mut Backend,
) -> Result<Candidates, RobustError> {
    let start = std::time::Instant::now();
    let mut ride_plan = plan.clone();
    ride_plan.metrics.ride = true;
    let spec = try_metric_spec(&ride_plan).map_err(|e| {
        RobustError::BadInput(format!(
            "{}: the batched ride search needs the sweep's ride metrics: {e}",
            plan.source
        ))
    })?;
    let sys = plan.family.parametric()?;
    let points = box_points(whole);
    let layout = RecordLayout::new(sys.n_states, sys.n_outputs, &spec);
    let stride = layout.len();
    let mut rec = vec![0.0; points.len() * stride];
    let flat: Vec<f64> = points.iter().flatten().copied().collect();
    backend.evaluate(&sys, &spec, &PointSet::Samples { params: &flat }, &mut rec)?;
    let rms = layout
        .rms
        .ok_or_else(|| RobustError::BadInput("the batched ride search: no rms columns".into()))?;
    let per_output = plan
        .family
        .output_names()
        .into_iter()
        .enumerate()
        .map(|(i, name)| {
            let mut order: Vec<usize> = (0..points.len())
                .filter(|&j| {
                    let r = &rec[j * stride..(j + 1) * stride];
                    r[RecordLayout::CONVERGED] == 1.0 && r[rms + i].is_finite()
                })
                .collect();
            order.sort_by(|&a, &b| rec[b * stride + rms + i].total_cmp(&rec[a * stride + rms + i]));
            let best = order.iter().take(BATCH_KEEP).map(|&j| points[j].clone());
            (name, best.collect())
        })
        .collect();
    Ok(Candidates {
        summary: BatchSummary {
            backend: backend.name().into(),
            adapter: backend.adapter(),
            points: points.len() as u64,
            elapsed_s: start.elapsed().as_secs_f64(),
        },
        per_output,
    })
}

/// The box's corners (the first 2^12) and [`BATCH_SAMPLES`] seeded uniform points.
fn box_points(whole: &SubBox) -> Vec<Vec<f64>> {
    let free = whole.free_axes();
    let mut points = Vec::new();
    let mut p = whole.lo.clone();
    for idx in 0..1u64 << free.len().min(12) {
        whole.vertex(&free, idx, &mut p);
        points.push(p.clone());
    }
    let mut rng = ChaCha8Rng::seed_from_u64(25);
    for _ in 0..BATCH_SAMPLES {
        let mut q = whole.lo.clone();
        for &k in &free {
            q[k] = rng.random_range(whole.lo[k]..=whole.hi[k]);
        }
        points.push(q);
    }
    points
}
