//! A model file as a family source: its closed loop A + BK, C + DK over any of
//! its parameters (by the names of its `[parameters]` table) and any entry of
//! the gain K (`K[i,j]`, 1-based, or by name: `K[u,vs]`).
//!
//! The gain is the one `analyze --model` reports: a `[feedback]` law's
//! entries evaluated at the point (so gains written as expressions of swept
//! parameters follow them), or the `[lqr]` design at the nominal parameters,
//! held fixed over the sweep — a robustness sweep perturbs the plant under a
//! fixed controller. A swept `K[i,j]` replaces that entry. The output rows are
//! ordered with the acceleration outputs (a unit [`acceleration_unit_ms2`]
//! knows) first, because the kernels judge the first outputs against ISO 2631.
use nalgebra::DMatrix;

use crate::family::program::{Leaf, Programs};
use crate::family::{FamilyError, Judged};
use crate::lti::expr::{BinOp, Expr};
use crate::lti::model::{acceleration_unit_ms2, ControlLaw, ExprMatrix, Model};
use crate::numeric::polynomial::Symbolic;

/// What a swept model parameter is.
#[derive(Clone, Debug, PartialEq)]
pub enum ModelParam {
    /// A parameter of the file, by index in `Model::param_names`.
    Parameter(usize),
    /// Gain entry (input row, state column), 0-based.
    Gain(usize, usize),
}

/// A model file, its base gain and the swept parameters.
#[derive(Clone, Debug)]
pub struct ModelFamily {
    pub model: Model,
    pub params: Vec<ModelParam>,
    /// K at the nominal point (`None`: an open loop).
    pub base_gain: Option<DMatrix<f64>>,
    /// Model output index of each output row of S.
    pub order: Vec<usize>,
    /// The first `n_accel` rows of `order` are accelerations.
    pub n_accel: usize,
}

impl ModelFamily {
    pub fn new(model: Model, names: &[String]) -> Result<ModelFamily, FamilyError> {
        let base_gain = model.closed_loop(&model.nominal)?.gain;
        let mut params = Vec::new();
        for name in names {
            params.push(parse_param(&model, base_gain.as_ref(), name)?);
        }
        let is_accel = |i: &usize| acceleration_unit_ms2(&model.output_units[*i]).is_some();
        let mut order: Vec<usize> = (0..model.outputs.len()).filter(is_accel).collect();
        let n_accel = order.len();
        order.extend((0..model.outputs.len()).filter(|i| !is_accel(i)));
        Ok(ModelFamily {
            model,
            params,
            base_gain,
            order,
            n_accel,
        })
    }

    pub fn nominal(&self) -> Vec<f64> {
        self.params
            .iter()
            .map(|p| match *p {
                ModelParam::Parameter(i) => self.model.nominal[i],
                ModelParam::Gain(r, c) => self.base_gain.as_ref().map_or(0.0, |k| k[(r, c)]),
            })
            .collect()
    }

    /// S(p) = [A + BK; (C + DK) in `order`] row-major, and the first noise
    /// column (zeros for a model without noise).
    pub fn assemble(&self, p: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let m = &self.model;
        let mut values = m.nominal.clone();
        for (param, &x) in self.params.iter().zip(p) {
            if let ModelParam::Parameter(i) = *param {
                values[i] = x;
            }
        }
        let mut gain = match &m.law {
            ControlLaw::Open => None,
            ControlLaw::Feedback(k) => Some(k.eval(&values)),
            ControlLaw::Lqr { .. } => self.base_gain.clone(),
        };
        for (param, &x) in self.params.iter().zip(p) {
            if let (ModelParam::Gain(r, c), Some(k)) = (param, gain.as_mut()) {
                k[(*r, *c)] = x;
            }
        }
        let (mut a, mut c) = (m.a.eval(&values), m.c.eval(&values));
        if let Some(k) = &gain {
            a += m.b.eval(&values) * k;
            c += m.d.eval(&values) * k;
        }
        let n = a.nrows();
        let mut s = Vec::with_capacity((n + self.order.len()) * n);
        for r in 0..n {
            s.extend((0..n).map(|j| a[(r, j)]));
        }
        for &o in &self.order {
            s.extend((0..n).map(|j| c[(o, j)]));
        }
        let noise = if m.e.cols > 0 {
            (0..n).map(|i| m.e.get(i, 0).eval(&values)).collect()
        } else {
            vec![0.0; n]
        };
        (s, noise)
    }

    /// The expression tree of every entry of S (row-major), then of the noise
    /// column: A + BK and C + DK written out (a swept gain entry is a leaf of
    /// its own, at index np + u·ns + c; an `[lqr]` gain a number), and how
    /// each leaf is bound.
    fn entry_trees(&self) -> (Vec<Expr>, impl Fn(usize) -> Leaf + '_) {
        let m = &self.model;
        let np = m.param_names.len();
        let ns = m.n_states();
        let swept_gain = move |u: usize, c: usize| {
            self.params
                .iter()
                .position(|p| *p == ModelParam::Gain(u, c))
        };
        // Leaves: model parameters, then K[u,c] at np + u·ns + c.
        let leaf = move |i: usize| -> Leaf {
            if i < np {
                match self
                    .params
                    .iter()
                    .position(|p| *p == ModelParam::Parameter(i))
                {
                    Some(k) => Leaf::Swept(k),
                    None => Leaf::Fixed(m.nominal[i]),
                }
            } else {
                let (u, c) = ((i - np) / ns, (i - np) % ns);
                match swept_gain(u, c) {
                    Some(k) => Leaf::Swept(k),
                    None => Leaf::Fixed(self.base_gain.as_ref().map_or(0.0, |g| g[(u, c)])),
                }
            }
        };
        let gain = |u: usize, c: usize| -> Expr {
            if swept_gain(u, c).is_some() {
                return Expr::Param(np + u * ns + c);
            }
            match &m.law {
                ControlLaw::Feedback(k) => k.get(u, c).clone(),
                _ => Expr::Num(self.base_gain.as_ref().map_or(0.0, |g| g[(u, c)])),
            }
        };
        let closed = |plant: &ExprMatrix, input: &ExprMatrix, r: usize, c: usize| -> Expr {
            let mut e = plant.get(r, c).clone();
            if m.law != ControlLaw::Open {
                for u in 0..input.cols {
                    let term = Expr::Bin(
                        BinOp::Mul,
                        Box::new(input.get(r, u).clone()),
                        Box::new(gain(u, c)),
                    );
                    e = Expr::Bin(BinOp::Add, Box::new(e), Box::new(term));
                }
            }
            e
        };
        let mut trees = Vec::new();
        for r in 0..ns {
            trees.extend((0..ns).map(|c| closed(&m.a, &m.b, r, c)));
        }
        for &o in &self.order {
            trees.extend((0..ns).map(|c| closed(&m.c, &m.d, o, c)));
        }
        for i in 0..ns {
            trees.push(if m.e.cols > 0 {
                m.e.get(i, 0).clone()
            } else {
                Expr::Num(0.0)
            });
        }
        (trees, leaf)
    }

    /// Expression programs for every entry of S (then the noise column) that
    /// depends on a swept parameter (`Self::entry_trees`), constant
    /// sub-trees folded.
    pub fn programs(&self) -> Result<Programs, String> {
        let (trees, leaf) = self.entry_trees();
        let ns = self.model.n_states();
        let mut out = Programs::default();
        for (target, tree) in trees.iter().enumerate() {
            out.add(target, tree, &leaf)
                .map_err(|e| format!("{}: {e}", self.entry_label(target)))?;
        }
        debug_assert_eq!(trees.len(), (ns + self.order.len() + 1) * ns);
        Ok(out)
    }

    /// Every entry of S, then of the noise column, evaluated exactly
    /// (`numeric::polynomial`): the swept parameters are the variables.
    pub fn symbolic(&self) -> (Vec<Symbolic>, Vec<Symbolic>) {
        let (trees, leaf) = self.entry_trees();
        let nv = self.params.len();
        let bind = |i: usize| match leaf(i) {
            Leaf::Swept(k) => Symbolic::variable(nv, k),
            Leaf::Fixed(x) => Symbolic::Const(x),
        };
        let mut all: Vec<Symbolic> = trees.iter().map(|t| t.symbolic(&bind)).collect();
        let noise = all.split_off(all.len() - self.model.n_states());
        (all, noise)
    }

    /// `A[r,c]`, `C[output,c]` or `E[i,1]` of entry `target` of S and the
    /// noise column.
    fn entry_label(&self, target: usize) -> String {
        let m = &self.model;
        let ns = m.n_states();
        let (r, c) = (target / ns, target % ns);
        if r < ns {
            format!("A[{},{}]", r + 1, c + 1)
        } else if r < ns + self.order.len() {
            format!("C[{},{}]", m.outputs[self.order[r - ns]], c + 1)
        } else {
            format!("E[{},1]", c + 1)
        }
    }

    /// Output names in the order of S's rows.
    pub fn output_names(&self) -> Vec<String> {
        self.order
            .iter()
            .map(|&i| self.model.outputs[i].clone())
            .collect()
    }

    /// The acceleration outputs, which must share one unit to be judged by
    /// one table of ISO 2631 limits.
    pub fn judged(&self) -> Result<Judged, String> {
        let accel = &self.order[..self.n_accel];
        let units: Vec<&str> = accel
            .iter()
            .map(|&i| self.model.output_units[i].as_str())
            .collect();
        if let Some(u) = units.iter().find(|u| **u != units[0]) {
            return Err(format!(
                "the acceleration outputs are in `{}` and `{u}`: a sweep judges them against one table \
                 of ISO 2631 limits, so give them one unit in the model's [outputs.*] tables",
                units[0]
            ));
        }
        Ok(Judged {
            names: accel
                .iter()
                .map(|&i| self.model.outputs[i].clone())
                .collect(),
            unit_ms2: units
                .first()
                .and_then(|u| acceleration_unit_ms2(u))
                .unwrap_or(1.0),
            peak_psd_prefix: "peak_psd_per_hz_",
        })
    }

    /// The closed-loop entry (r, c) of A + BK as the file writes it.
    pub fn entry_text(&self, r: usize, c: usize) -> String {
        let m = &self.model;
        let names = &m.param_names;
        let mut text = format!("{}", m.a.get(r, c).display(names));
        if m.law != ControlLaw::Open {
            for u in 0..m.b.cols {
                text.push_str(&format!(
                    " + ({})·K[{},{}]",
                    m.b.get(r, u).display(names),
                    u + 1,
                    c + 1
                ));
            }
        }
        text
    }
}

/// A model parameter name, or `K[i,j]` with 1-based indices or the input and
/// state names.
fn parse_param(
    model: &Model,
    gain: Option<&DMatrix<f64>>,
    name: &str,
) -> Result<ModelParam, FamilyError> {
    let unknown = |hint: String| FamilyError::UnknownParameter {
        name: name.to_string(),
        hint,
    };
    if let Some(i) = model.param_names.iter().position(|p| p == name) {
        return Ok(ModelParam::Parameter(i));
    }
    let Some(inner) = name.strip_prefix("K[").and_then(|s| s.strip_suffix(']')) else {
        return Err(unknown(format!(
            "the model `{}` has the parameters {}{}",
            model.name,
            model.param_names.join(", "),
            if gain.is_some() {
                ", and the gain entries K[i,j]"
            } else {
                ""
            }
        )));
    };
    let Some(k) = gain else {
        return Err(unknown(format!(
            "the model `{}` has no [feedback] or [lqr] law, so it has no gain K",
            model.name
        )));
    };
    let index = |text: &str, names: &[String], count: usize, what: &str| {
        let text = text.trim();
        let i = match text.parse::<usize>() {
            Ok(i) if (1..=count).contains(&i) => Some(i - 1),
            Ok(_) => None,
            Err(_) => names.iter().position(|n| n == text),
        };
        i.ok_or_else(|| {
            unknown(format!(
                "`{text}` is not a {what} of K: write 1 to {count} or one of {}",
                names.join(", ")
            ))
        })
    };
    let Some((r, c)) = inner.split_once(',') else {
        return Err(unknown(
            "write a gain entry as K[i,j] (input i, state j; 1-based)".into(),
        ));
    };
    Ok(ModelParam::Gain(
        index(r, &model.inputs, k.nrows(), "row (input)")?,
        index(c, &model.states, k.ncols(), "column (state)")?,
    ))
}
