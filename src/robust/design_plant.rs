//! The open-loop plant of a sweep file's family over its box, the cost a
//! robust design minimises, and the family of a designed gain: what
//! `design robust` (`robust::design_lmi`, `robust::robust_design`) works on.
//!
//! **The open loop from the closed-loop family.** A family is the closed
//! loop S = [A + BK; C + DK] at its design's gain. The same family with
//! every gain entry swept as well (`K[i,j]` of a model, `gain.dwk.state` of
//! the TRACV) has S affine in K, so at any plant point p: A(p), C(p) are S at
//! K = 0, and column i of B(p) (of D(p)) is column 0 of S at K = e_i e_0ᵀ
//! minus column 0 of A (of C). That augmented family's exact form
//! (`family::exact`, decided from the expression tree) is multi-affine in the
//! plant parameters exactly when A, B, C, D and the noise column e are, which
//! the vertex argument of the LMIs needs; it is refused otherwise.
//!
//! **The cost** is z = a(p) x + b(p) u summed as J = Σ_r w_r E(z_r²), each row
//! a(p) = Σ_s g_s [A; C]_s(p) + h_x, b(p) = Σ_s g_s [B; D]_s(p) + h_u (g picks
//! rows of the perturbed plant, h is fixed):
//! - a model's `[lqr]`: the rows √λ_k v_kᵀ of the eigen-decomposition of
//!   [[Q, N], [Nᵀ, R]] (h only) and √μ_k u_kᵀ of Q_y on y = C x + D u (g only),
//!   so J = E[xᵀQx + 2xᵀNu + uᵀRu + yᵀQ_y y];
//! - the TRACV: the six rows of M = [Mₓ Mᵤ] of `design::lqr::cost_outputs`
//!   weighed by Z_i (`Vehicle.weights`), the two accelerations being rows 0
//!   and 1 of the perturbed plant's A and B (g), the gaps and deflections
//!   fixed (h): J = Σ_i Z_i E(y_i²) (report eq. 26–27 as a stationary mean
//!   under the guideway noise, without the ½ of the regulator's integral).
//!
//! With u = Kx a cost row is the [`RideTarget`] row ρ = Σ_s g_s S_s + h_x + h_u K
//! of the closed-loop family, which `robust::ride_certify` bounds.
use nalgebra::{DMatrix, DVector};

use crate::design::lqr::cost_outputs;
use crate::family::model::ModelParam;
use crate::family::{Family, FamilyError, Param, Scope, Source};
use crate::lti::expr::Expr;
use crate::lti::model::{ControlLaw, ExprMatrix};
use crate::robust::ride_certify::{RideTarget, TargetKind, TargetRow};
use crate::robust::RobustError;
use crate::vehicle::statespace::{Gains, Suspension, RIGID_STATES};

/// One cost row (module doc): a = Σ g_s [A; C]_s + h_x, b = Σ g_s [B; D]_s + h_u.
#[derive(Clone, Debug)]
pub struct CostRow {
    /// g: one coefficient per row of [A; C] (n + m).
    pub s_coef: Vec<f64>,
    pub hx: Vec<f64>,
    pub hu: Vec<f64>,
    pub weight: f64,
}

/// The cost a robust design minimises.
#[derive(Clone, Debug)]
pub struct DesignCost {
    pub unit: String,
    pub rows: Vec<CostRow>,
}

impl DesignCost {
    /// The cost of u = Kx as a target of the closed-loop family (ρ = Σ g S + h_x + h_u K).
    pub fn target(&self, k: &DMatrix<f64>) -> RideTarget {
        let rows = self
            .rows
            .iter()
            .map(|r| TargetRow {
                s_coef: r.s_coef.clone(),
                constant: (0..k.ncols())
                    .map(|j| r.hx[j] + (0..k.nrows()).map(|i| r.hu[i] * k[(i, j)]).sum::<f64>())
                    .collect(),
                weight: r.weight,
            })
            .collect();
        RideTarget {
            name: "cost".into(),
            unit: self.unit.clone(),
            kind: TargetKind::Cost,
            rows,
        }
    }

    /// The rows (a, b, w) at a plant point.
    pub fn rows_at(&self, pt: &PlantPoint) -> Vec<(DVector<f64>, DVector<f64>, f64)> {
        let n = pt.a.nrows();
        self.rows
            .iter()
            .map(|r| {
                let mut a = DVector::from_column_slice(&r.hx);
                let mut b = DVector::from_column_slice(&r.hu);
                for (s, &g) in r.s_coef.iter().enumerate().filter(|(_, g)| **g != 0.0) {
                    let (x, u) = if s < n {
                        (pt.a.row(s), pt.b.row(s))
                    } else {
                        (pt.c.row(s - n), pt.d.row(s - n))
                    };
                    a += g * x.transpose();
                    b += g * u.transpose();
                }
                (a, b, r.weight)
            })
            .collect()
    }
}

/// The open-loop plant at one point: x' = A x + B u + e w, y = C x + D u
/// (C's rows in the family's output order).
#[derive(Clone, Debug)]
pub struct PlantPoint {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub c: DMatrix<f64>,
    pub d: DMatrix<f64>,
    pub e: DVector<f64>,
}

/// A sweep file's family prepared for design: its open loop, the cost, the
/// baseline gain and whether the gain may be full.
#[derive(Clone, Debug)]
pub struct DesignPlant {
    /// The plan's family (the baseline design's closed loop).
    pub family: Family,
    /// The family with every gain entry swept after the plant parameters.
    augmented: Family,
    /// (input, state) of each gain parameter of `augmented`.
    gain_entries: Vec<(usize, usize)>,
    pub n: usize,
    pub inputs: usize,
    pub m: usize,
    /// The model's own design: a model's law, the TRACV's LQR (inputs × n).
    pub baseline: DMatrix<f64>,
    pub cost: DesignCost,
    /// Why the gain is structured, if it is (`lqr.feedback_states`, a
    /// `[feedback]` zero pattern, the blind suspension): the LMI refuses it.
    pub structure: Option<String>,
    /// The (input, state) entries of K that a design may set (every entry
    /// of a full gain; the structure's otherwise). The others are 0.
    pub free: Vec<(usize, usize)>,
    /// Names of the inputs and states (for tables).
    pub input_names: Vec<String>,
    pub state_names: Vec<String>,
}

impl DesignPlant {
    /// Prepare `family` (plant parameters only: a swept gain is refused).
    pub fn new(family: &Family, source: &str) -> Result<DesignPlant, RobustError> {
        refuse_gain_axes(family, source)?;
        let (gain_names, gain_entries, baseline) = gain_parameters(family, source)?;
        let mut names = family.names.clone();
        names.extend(gain_names);
        let augmented = family_with_names(family, &names)?;
        let form = augmented.exact_form(Scope::Whole).map_err(|e| match e {
            FamilyError::NotMultiAffine(why) => RobustError::BadInput(format!(
                "{source}: design robust needs A, B, C, D and the noise column multi-affine in the box's parameters (each entering as p or 1/p), so that the box's vertices bound it; {why}"
            )),
            e => e.into(),
        })?;
        if !form.programs.is_empty() {
            return Err(RobustError::BadInput(format!(
                "{source}: design robust needs the plant multi-affine in the box's parameters; some entries need expression programs"
            )));
        }
        let n = family.n_states();
        let m = family.output_names().len();
        let cost = design_cost(family, n, m)?;
        let (input_names, state_names) = names_of(family);
        let free = free_entries(family, baseline.nrows(), n);
        // The baseline as the closed loop uses it (the blind's masked columns 0).
        let mut baseline = baseline;
        for i in 0..baseline.nrows() {
            for j in 0..n {
                if !free.contains(&(i, j)) {
                    baseline[(i, j)] = 0.0;
                }
            }
        }
        Ok(DesignPlant {
            family: family.clone(),
            augmented,
            gain_entries,
            n,
            inputs: baseline.nrows(),
            m,
            baseline,
            cost,
            structure: structure_of(family),
            free,
            input_names,
            state_names,
        })
    }

    /// The open loop at plant point `p` (the family's parameters) by direct
    /// assembly of the augmented family (module doc).
    pub fn at(&self, p: &[f64]) -> PlantPoint {
        let (n, m) = (self.n, self.m);
        let mut q = p.to_vec();
        q.extend(std::iter::repeat_n(0.0, self.gain_entries.len()));
        let (s0, e) = self.augmented.assemble(&q);
        let a = DMatrix::from_row_slice(n, n, &s0[..n * n]);
        let c = DMatrix::from_row_slice(m, n, &s0[n * n..(n + m) * n]);
        let mut b = DMatrix::zeros(n, self.inputs);
        let mut d = DMatrix::zeros(m, self.inputs);
        for i in 0..self.inputs {
            // A free entry (i, j): column j of S moves by column i of [B; D]
            // (the blind suspension's closed loop masks the other columns).
            let j = self.free.iter().find(|e| e.0 == i).map_or(0, |e| e.1);
            let k = self
                .gain_entries
                .iter()
                .position(|&x| x == (i, j))
                .expect("every gain entry is a parameter");
            let mut qi = q.clone();
            qi[p.len() + k] = 1.0;
            let (si, _) = self.augmented.assemble(&qi);
            for r in 0..n + m {
                let delta = si[r * n + j] - s0[r * n + j];
                if r < n {
                    b[(r, i)] = delta;
                } else {
                    d[(r - n, i)] = delta;
                }
            }
        }
        PlantPoint {
            a,
            b,
            c,
            d,
            e: DVector::from_vec(e),
        }
    }

    /// The family of gain `k` (inputs × n): the plan's family with its
    /// design replaced.
    pub fn with_gain(&self, k: &DMatrix<f64>) -> Result<Family, RobustError> {
        let names = &self.family.names;
        match &self.family.source {
            Source::Model(mf) => {
                let mut model = mf.model.clone();
                let entries = k.transpose().iter().map(|&x| Expr::Num(x)).collect();
                model.law = ControlLaw::Feedback(ExprMatrix {
                    rows: k.nrows(),
                    cols: k.ncols(),
                    entries,
                });
                Ok(Family::from_model(model, names)?)
            }
            Source::Tracv(t) => Ok(Family::new(
                t.vehicle.clone(),
                t.suspension,
                names,
                t.stations.clone(),
                Some(Gains::from_fn(|r, c| k[(r, c)])),
                Some(t.springs),
            )?),
        }
    }

    /// The cost of gain `k` at plant point `p` from the design's own
    /// matrices (a model's Q, N, R, Q_y; the TRACV's M and Z of the
    /// perturbed vehicle), the closed loop assembled directly and its
    /// covariance by Lyapunov: the check of every reported design, independent
    /// of the cost rows and of the exact form. None if unstable there.
    pub fn reference_cost(&self, k: &DMatrix<f64>, p: &[f64]) -> Option<f64> {
        let (a, e, weight) = match &self.family.source {
            Source::Model(mf) => {
                let model = &mf.model;
                let mut values = model.nominal.clone();
                for (param, &x) in mf.params.iter().zip(p) {
                    if let ModelParam::Parameter(i) = *param {
                        values[i] = x;
                    }
                }
                let ControlLaw::Lqr { q, r, n, qy, .. } = &model.law else {
                    return None;
                };
                let (am, bm, cm, dm) = (
                    model.a.eval(&values),
                    model.b.eval(&values),
                    model.c.eval(&values),
                    model.d.eval(&values),
                );
                let ik = stack_identity(k);
                let ycl = &cm + &dm * k;
                let w0 = weight_matrix(&q.eval(&values), &r.eval(&values), &n.eval(&values));
                let weight = ik.transpose() * w0 * &ik + ycl.transpose() * qy.eval(&values) * &ycl;
                let e = model.e.eval(&values).column(0).into_owned();
                (am + bm * k, e, weight)
            }
            Source::Tracv(t) => {
                let v = t.vehicle_at(p);
                let plant = crate::vehicle::statespace::plant(&v);
                let mcl = cost_outputs(&v) * stack_identity(k);
                let z = DMatrix::from_diagonal(&DVector::from_row_slice(&v.weights.as_array()));
                (plant.a + plant.b * k, plant.d, mcl.transpose() * z * mcl)
            }
        };
        if !(crate::robust::dominant_eigenvalue(&a)?.re < 0.0) {
            return None;
        }
        let (x, _) = crate::numeric::lyapunov::solve_lyapunov(&a, &(&e * e.transpose())).ok()?;
        Some((weight * x).trace())
    }
}

/// [I; K] (n + inputs) × n.
fn stack_identity(k: &DMatrix<f64>) -> DMatrix<f64> {
    let n = k.ncols();
    let mut ik = DMatrix::zeros(n + k.nrows(), n);
    ik.view_mut((0, 0), (n, n)).fill_with_identity();
    ik.view_mut((n, 0), (k.nrows(), n)).copy_from(k);
    ik
}

/// [[Q, N], [Nᵀ, R]] (an absent N is zero).
fn weight_matrix(q: &DMatrix<f64>, r: &DMatrix<f64>, nw: &DMatrix<f64>) -> DMatrix<f64> {
    let (ns, ni) = (q.nrows(), r.nrows());
    let mut w = DMatrix::zeros(ns + ni, ns + ni);
    w.view_mut((0, 0), (ns, ns)).copy_from(q);
    w.view_mut((ns, ns), (ni, ni)).copy_from(r);
    if nw.nrows() == ns && nw.ncols() == ni {
        w.view_mut((0, ns), (ns, ni)).copy_from(nw);
        w.view_mut((ns, 0), (ni, ns)).copy_from(&nw.transpose());
    }
    w
}

/// A swept gain entry or path is a design variable, not uncertainty: refused.
fn refuse_gain_axes(family: &Family, source: &str) -> Result<(), RobustError> {
    let swept_gain = match &family.source {
        Source::Model(mf) => mf
            .params
            .iter()
            .position(|p| matches!(p, ModelParam::Gain(..))),
        Source::Tracv(t) => t
            .params
            .iter()
            .position(|p| matches!(p, Param::Gain(..) | Param::Path(_))),
    };
    match swept_gain {
        Some(i) => Err(RobustError::BadInput(format!(
            "{source}: axis {} is a gain, but design robust designs the gain: the box is the plant's uncertainty only; remove that axis",
            family.names[i]
        ))),
        None => Ok(()),
    }
}

/// The gain parameters' names, their (input, state) entries and the baseline gain.
type GainParameters = (Vec<String>, Vec<(usize, usize)>, DMatrix<f64>);

/// Every gain entry as a parameter name, and the baseline gain.
fn gain_parameters(family: &Family, source: &str) -> Result<GainParameters, RobustError> {
    let entries = |rows: usize, cols: usize| -> Vec<(usize, usize)> {
        (0..rows)
            .flat_map(|r| (0..cols).map(move |c| (r, c)))
            .collect()
    };
    match &family.source {
        Source::Model(mf) => {
            let k = mf.base_gain.clone().ok_or_else(|| {
                RobustError::BadInput(format!(
                    "{source}: the model `{}` has no [lqr] or [feedback] law, so it has no gain to design; add an [lqr] table with the weights of the cost",
                    mf.model.name
                ))
            })?;
            let e = entries(k.nrows(), k.ncols());
            let names = e
                .iter()
                .map(|(r, c)| format!("K[{},{}]", r + 1, c + 1))
                .collect();
            Ok((names, e, k))
        }
        Source::Tracv(t) => {
            if !t.suspension.has_gains() {
                return Err(RobustError::BadInput(format!(
                    "{source}: the {} suspension has no gains; design robust designs the active (or blind) suspension's feedback",
                    t.suspension
                )));
            }
            let e = entries(2, 6);
            let names = e
                .iter()
                .map(|&(r, c)| format!("gain.{}.{}", ["dw1", "dw2"][r], RIGID_STATES[c]))
                .collect();
            let k = DMatrix::from_fn(2, 6, |r, c| t.gains[(r, c)]);
            Ok((names, e, k))
        }
    }
}

/// The same source over other parameter names.
fn family_with_names(family: &Family, names: &[String]) -> Result<Family, FamilyError> {
    match &family.source {
        Source::Model(mf) => {
            let mut f = Family::from_model(mf.model.clone(), names)?;
            // The gain parameters' nominal is the family's own gain.
            if let Source::Model(g) = &mut f.source {
                g.base_gain.clone_from(&mf.base_gain);
            }
            Ok(f)
        }
        Source::Tracv(t) => Family::new(
            t.vehicle.clone(),
            t.suspension,
            names,
            t.stations.clone(),
            Some(t.gains),
            Some(t.springs),
        ),
    }
}

/// Why the family's gain is structured, if it is.
fn structure_of(family: &Family) -> Option<String> {
    match &family.source {
        Source::Model(mf) => match &mf.model.law {
            ControlLaw::Lqr {
                feedback_states: Some(keep),
                ..
            } => Some(format!(
                "lqr.feedback_states keeps {} of the {} states",
                keep.len(),
                mf.model.n_states()
            )),
            ControlLaw::Feedback(k) if k.entries.contains(&Expr::Num(0.0)) => {
                Some("the [feedback] gain has a zero pattern (entries written as 0)".into())
            }
            _ => None,
        },
        Source::Tracv(t) if t.suspension == Suspension::Blind => {
            Some("the blind suspension feeds back only h_r and th_r".into())
        }
        Source::Tracv(_) => None,
    }
}

/// The entries a design may set (module doc of `robust::design_tuned`):
/// `lqr.feedback_states`' columns, a `[feedback]` gain's entries not written
/// as 0, the blind suspension's h_r and th_r columns; else every entry.
fn free_entries(family: &Family, rows: usize, cols: usize) -> Vec<(usize, usize)> {
    let all = (0..rows).flat_map(|i| (0..cols).map(move |j| (i, j)));
    match &family.source {
        Source::Model(mf) => match &mf.model.law {
            ControlLaw::Lqr {
                feedback_states: Some(keep),
                ..
            } => all.filter(|e| keep.contains(&e.1)).collect(),
            ControlLaw::Feedback(k) => all
                .filter(|&(i, j)| k.entries[i * k.cols + j] != Expr::Num(0.0))
                .collect(),
            _ => all.collect(),
        },
        Source::Tracv(t) if t.suspension == Suspension::Blind => all
            .filter(|e| {
                e.1 == crate::vehicle::statespace::H_R || e.1 == crate::vehicle::statespace::TH_R
            })
            .collect(),
        Source::Tracv(_) => all.collect(),
    }
}

/// The inputs' and states' names.
fn names_of(family: &Family) -> (Vec<String>, Vec<String>) {
    match &family.source {
        Source::Model(mf) => (mf.model.inputs.clone(), mf.model.states.clone()),
        Source::Tracv(_) => (
            vec!["dw1".into(), "dw2".into()],
            RIGID_STATES.iter().map(|s| s.to_string()).collect(),
        ),
    }
}

/// The cost (module doc) of a model's `[lqr]` or the TRACV's weights.
fn design_cost(family: &Family, n: usize, m: usize) -> Result<DesignCost, RobustError> {
    match &family.source {
        Source::Model(mf) => model_cost(family, mf, n, m),
        Source::Tracv(t) => {
            let mm = cost_outputs(&t.vehicle);
            let z = t.vehicle.weights.as_array();
            let rows = (0..6)
                .map(|r| {
                    let mut s_coef = vec![0.0; n + m];
                    let (mut hx, mut hu) = (vec![0.0; n], vec![0.0; 2]);
                    if r < 2 {
                        s_coef[r] = 1.0;
                    } else {
                        hx = (0..6).map(|c| mm[(r, c)]).collect();
                        hu = vec![mm[(r, 6)], mm[(r, 7)]];
                    }
                    CostRow {
                        s_coef,
                        hx,
                        hu,
                        weight: z[r],
                    }
                })
                .collect();
            Ok(DesignCost {
                unit: "nondimensional (report eq. 26-27, time unit tau_D)".into(),
                rows,
            })
        }
    }
}

/// A model's `[lqr]` cost rows; fixed weights (no swept parameter in them),
/// both positive semidefinite.
fn model_cost(
    family: &Family,
    mf: &crate::family::ModelFamily,
    n: usize,
    m: usize,
) -> Result<DesignCost, RobustError> {
    let ControlLaw::Lqr {
        q, r, n: nw, qy, ..
    } = &mf.model.law
    else {
        return Err(RobustError::BadInput(format!(
            "the model `{}` has no [lqr] table: design robust minimises the [lqr] cost, so give its weights Q, R (N, Qy)",
            mf.model.name
        )));
    };
    let values = mf.model.nominal.clone();
    for (param, name) in mf.params.iter().zip(&family.names) {
        let ModelParam::Parameter(i) = *param else {
            continue;
        };
        let mut moved = values.clone();
        moved[i] = if moved[i] == 0.0 { 1.0 } else { 1.5 * moved[i] };
        if [q, r, nw, qy]
            .iter()
            .any(|w| w.eval(&moved) != w.eval(&values))
        {
            return Err(RobustError::BadInput(format!(
                "the [lqr] weights depend on the swept parameter {name}; a robust design needs fixed weights"
            )));
        }
    }
    let w0 = weight_matrix(&q.eval(&values), &r.eval(&values), &nw.eval(&values));
    let ni = w0.nrows() - n;
    let mut rows = Vec::new();
    for (lambda, v) in psd_factor(&w0, "[[Q, N], [N', R]]")? {
        rows.push(CostRow {
            s_coef: vec![0.0; n + m],
            hx: v[..n].iter().map(|x| x * lambda.sqrt()).collect(),
            hu: v[n..].iter().map(|x| x * lambda.sqrt()).collect(),
            weight: 1.0,
        });
    }
    let qym = qy.eval(&values);
    if qym.nrows() > 0 {
        for (mu, u) in psd_factor(&qym, "Qy")? {
            let mut s_coef = vec![0.0; n + m];
            for (o, &uo) in u.iter().enumerate() {
                let pos = mf.order.iter().position(|&x| x == o).expect("every output");
                s_coef[n + pos] = uo * mu.sqrt();
            }
            rows.push(CostRow {
                s_coef,
                hx: vec![0.0; n],
                hu: vec![0.0; ni],
                weight: 1.0,
            });
        }
    }
    Ok(DesignCost {
        unit: "the [lqr] integrand's units".into(),
        rows,
    })
}

/// The positive eigenpairs of a symmetric weight; refused when an eigenvalue
/// is below −1e-12 · its largest |entry| (not a sum of squares).
fn psd_factor(w: &DMatrix<f64>, name: &str) -> Result<Vec<(f64, Vec<f64>)>, RobustError> {
    let eig = (0.5 * (w + w.transpose())).symmetric_eigen();
    if eig.eigenvalues.min() < -1e-12 * w.amax() {
        return Err(RobustError::BadInput(format!(
            "the [lqr] weight {name} is not positive semidefinite (eigenvalue {:e}), so the cost has no covariance bound",
            eig.eigenvalues.min()
        )));
    }
    Ok((0..eig.eigenvalues.len())
        .filter(|&i| eig.eigenvalues[i] > 0.0)
        .map(|i| {
            (
                eig.eigenvalues[i],
                eig.eigenvectors.column(i).iter().copied().collect(),
            )
        })
        .collect())
}
