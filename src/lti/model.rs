//! Model files: any linear time-invariant vehicle or control system, written
//! as named parameters and matrices of expressions of them (the language:
//! `docs/model-files.md`).
//!
//! This file exists to turn such a TOML file into a [`Model`] whose every
//! entry is a parsed [`Expr`], checked once for everything a user can get
//! wrong — unknown names, syntax, matrix shapes, a direct white-noise
//! feedthrough (infinite rms), a non-finite value at the nominal parameters —
//! with the file, line and entry in the message; and to evaluate the model
//! at any parameter values as numeric matrices and its closed loop.
//!
//! `[definitions]` (named expressions of the parameters and of the
//! definitions above them) are inlined at load, so every [`Expr`] of a
//! [`Model`] is an expression of its parameters alone.
//!
//! Conventions (those of MATLAB, python-control and ControlSystems.jl):
//! x' = A x + B u + E w, y = C x + D u; feedback u = K x, so the closed loop
//! is A + B K with outputs C + D K; an `[lqr]` design is that K,
//! K = −R⁻¹(BᵀP + Nᵀ); w is unit-intensity white noise,
//! E[w(t) w(s)ᵀ] = I δ(t − s).
use crate::error::{ErrorKind, Kinded};
use nalgebra::DMatrix;
use serde::Deserialize;
use toml::Spanned;

use crate::lti::expr::Expr;
use crate::numeric::riccati::{solve_care, RiccatiSolution};
use crate::numeric::NumericError;

/// Why a model file was refused: where, and what to fix.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("cannot read model file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{file}{}: {message}", .line.map(|l| format!(", line {l}")).unwrap_or_default())]
    Invalid {
        file: String,
        line: Option<usize>,
        message: String,
    },
}

/// A matrix of expressions, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct ExprMatrix {
    pub rows: usize,
    pub cols: usize,
    pub entries: Vec<Expr>,
}

impl ExprMatrix {
    pub fn zeros(rows: usize, cols: usize) -> ExprMatrix {
        ExprMatrix {
            rows,
            cols,
            entries: vec![Expr::Num(0.0); rows * cols],
        }
    }

    pub fn get(&self, i: usize, j: usize) -> &Expr {
        &self.entries[i * self.cols + j]
    }

    /// The numeric matrix at parameter values `p`.
    pub fn eval(&self, p: &[f64]) -> DMatrix<f64> {
        DMatrix::from_fn(self.rows, self.cols, |i, j| self.get(i, j).eval(p))
    }
}

/// How the inputs are driven.
#[derive(Clone, Debug, PartialEq)]
pub enum ControlLaw {
    /// No feedback: the open loop (inputs held at zero).
    Open,
    /// u = K x, K inputs × states.
    Feedback(ExprMatrix),
    /// The LQR gain of J = ∫ xᵀQx + 2xᵀNu + uᵀRu + yᵀ Q_y y dt.
    Lqr {
        q: ExprMatrix,
        r: ExprMatrix,
        n: ExprMatrix,
        qy: ExprMatrix,
        /// `lqr.feedback_states`: the states the law may feed back (indices);
        /// the designed gain's other columns are set to zero, as TRACV's
        /// partially blind suspension does. `None`: every state.
        feedback_states: Option<Vec<usize>>,
    },
}

/// A validated model file.
#[derive(Clone, Debug)]
pub struct Model {
    pub name: String,
    /// The file as named on the command line.
    pub source: String,
    /// The time unit of the equations, and its length in seconds.
    pub time_unit: String,
    pub seconds_per_unit: f64,
    pub param_names: Vec<String>,
    pub nominal: Vec<f64>,
    /// Each parameter's unit from `[parameters.units]` ("" where none is
    /// stated), for axis labels and `columns.json`.
    pub param_units: Vec<String>,
    pub states: Vec<String>,
    pub inputs: Vec<String>,
    pub noises: Vec<String>,
    pub outputs: Vec<String>,
    /// Each output's unit ("" when the file gives none).
    pub output_units: Vec<String>,
    pub a: ExprMatrix,
    pub b: ExprMatrix,
    pub e: ExprMatrix,
    pub c: ExprMatrix,
    pub d: ExprMatrix,
    pub law: ControlLaw,
}

/// The numeric closed loop of a model at some parameter values.
#[derive(Clone, Debug)]
pub struct ClosedLoop {
    /// A + B K.
    pub a: DMatrix<f64>,
    /// E.
    pub e: DMatrix<f64>,
    /// C + D K.
    pub c: DMatrix<f64>,
    /// K (absent for an open-loop model).
    pub gain: Option<DMatrix<f64>>,
    /// The Riccati solution of an `[lqr]` design.
    pub riccati: Option<RiccatiSolution>,
}

/// Factor from an acceleration unit to m/s², if `unit` is one.
pub fn acceleration_unit_ms2(unit: &str) -> Option<f64> {
    match unit.trim() {
        "m/s^2" | "m/s²" | "m/s/s" => Some(1.0),
        "g" => Some(crate::analysis::iso2631::G_MS2),
        "ft/s^2" | "ft/s²" => Some(0.3048),
        "in/s^2" | "in/s²" => Some(0.0254),
        _ => None,
    }
}

impl Model {
    /// Read and validate a model file.
    pub fn load(path: &std::path::Path) -> Result<Model, ModelError> {
        let text = std::fs::read_to_string(path).map_err(|source| ModelError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Model::from_toml(&text, &path.display().to_string())
    }

    /// Parse and validate the text of a model file; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Model, ModelError> {
        let raw: RawModel = toml::from_str(text).map_err(|e| ModelError::Invalid {
            file: origin.to_string(),
            line: e.span().map(|s| line_of(text, s.start)),
            message: e.message().to_string(),
        })?;
        Builder { text, origin }.build(raw)
    }

    pub fn n_states(&self) -> usize {
        self.states.len()
    }

    /// The numeric closed loop at parameter values `p` (an `[lqr]` law is
    /// designed at `p`).
    pub fn closed_loop(&self, p: &[f64]) -> Result<ClosedLoop, NumericError> {
        let (a, b, e, c, d) = (
            self.a.eval(p),
            self.b.eval(p),
            self.e.eval(p),
            self.c.eval(p),
            self.d.eval(p),
        );
        let (gain, riccati) = match &self.law {
            ControlLaw::Open => (None, None),
            ControlLaw::Feedback(k) => (Some(k.eval(p)), None),
            ControlLaw::Lqr {
                q,
                r,
                n,
                qy,
                feedback_states,
            } => {
                let qy = qy.eval(p);
                let q = q.eval(p) + c.transpose() * &qy * &c;
                let r = r.eval(p) + d.transpose() * &qy * &d;
                let n = n.eval(p) + c.transpose() * &qy * &d;
                let sol = solve_care(&a, &b, &q, &r, &n)?;
                let mut k = sol.gain.clone();
                if let Some(keep) = feedback_states {
                    for j in (0..k.ncols()).filter(|j| !keep.contains(j)) {
                        k.column_mut(j).fill(0.0);
                    }
                }
                (Some(k), Some(sol))
            }
        };
        let (a_cl, c_cl) = match &gain {
            Some(k) => (&a + &b * k, &c + &d * k),
            None => (a, c),
        };
        Ok(ClosedLoop {
            a: a_cl,
            e,
            c: c_cl,
            gain,
            riccati,
        })
    }
}

/// 1-based line of byte offset `at`.
/// Where entry (i, j) of a raw matrix starts in the file, if it was written.
fn entry_start(raw: Option<&RawMatrix>, i: usize, j: usize) -> Option<usize> {
    raw.and_then(|r| r.get_ref().get(i))
        .and_then(|row| row.get_ref().get(j))
        .map(|e| e.span().start)
}

fn line_of(text: &str, at: usize) -> usize {
    text[..at.min(text.len())].matches('\n').count() + 1
}

/// A matrix entry as written: a number or an expression.
#[derive(Deserialize, Clone, Debug)]
#[serde(untagged)]
enum Entry {
    Num(f64),
    Text(String),
}

type RawMatrix = Spanned<Vec<Spanned<Vec<Spanned<Entry>>>>>;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawModel {
    name: Option<String>,
    #[allow(dead_code)] // for the file's readers
    description: Option<String>,
    time_unit: Option<Spanned<RawTimeUnit>>,
    /// Each parameter's nominal value, and optionally `[parameters.units]`.
    #[serde(default)]
    parameters: Option<Spanned<std::collections::BTreeMap<String, Spanned<RawParameter>>>>,
    /// Named expressions of the parameters (and of earlier definitions),
    /// usable in every matrix; inlined at load.
    #[serde(default)]
    definitions: Option<Spanned<std::collections::BTreeMap<String, Spanned<Entry>>>>,
    system: RawSystem,
    feedback: Option<Spanned<RawFeedback>>,
    lqr: Option<Spanned<RawLqr>>,
    #[serde(default)]
    outputs: std::collections::BTreeMap<String, Spanned<RawOutputMeta>>,
}

/// An entry of `[parameters]`: a nominal value, or the `units` table
/// (`[parameters.units]`, parameter name → unit text).
#[derive(Deserialize)]
#[serde(untagged)]
enum RawParameter {
    Value(f64),
    Units(std::collections::BTreeMap<String, String>),
}

/// `time_unit = "s"`, or a unit of its own: `{ name = "tau_D", seconds = 1.456 }`.
#[derive(Deserialize)]
#[serde(untagged)]
enum RawTimeUnit {
    Named(String),
    Custom { name: String, seconds: f64 },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(non_snake_case)]
struct RawSystem {
    states: Vec<String>,
    #[serde(default)]
    inputs: Vec<String>,
    #[serde(default)]
    noises: Vec<String>,
    outputs: Vec<String>,
    A: RawMatrix,
    B: Option<RawMatrix>,
    E: Option<RawMatrix>,
    C: RawMatrix,
    D: Option<RawMatrix>,
    /// Direct noise feedthrough: allowed only as zeros (a non-zero entry
    /// makes that output's rms infinite).
    F: Option<RawMatrix>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(non_snake_case)]
struct RawFeedback {
    K: RawMatrix,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(non_snake_case)]
struct RawLqr {
    Q: Option<RawMatrix>,
    R: RawMatrix,
    N: Option<RawMatrix>,
    /// Weights on the outputs: adds CᵀQ_yC to Q, DᵀQ_yD to R, CᵀQ_yD to N.
    Qy: Option<RawMatrix>,
    /// The states the law may feed back (the others' gain columns are zeroed).
    feedback_states: Option<Spanned<Vec<String>>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawOutputMeta {
    unit: Option<String>,
    #[allow(dead_code)] // for the file's readers
    description: Option<String>,
}

struct Builder<'a> {
    text: &'a str,
    origin: &'a str,
}

impl Builder<'_> {
    fn err(&self, at: Option<usize>, message: String) -> ModelError {
        ModelError::Invalid {
            file: self.origin.to_string(),
            line: at.map(|a| line_of(self.text, a)),
            message,
        }
    }

    fn names(&self, what: &str, v: &[String], required: bool) -> Result<(), ModelError> {
        if required && v.is_empty() {
            return Err(self.err(None, format!("`system.{what}` is empty: name at least one")));
        }
        for (i, n) in v.iter().enumerate() {
            if !is_name(n) {
                return Err(self.err(
                    None,
                    format!("`system.{what}`: `{n}` is not a name (letters, digits and _, not starting with a digit)"),
                ));
            }
            if v[..i].contains(n) {
                return Err(self.err(None, format!("`system.{what}`: `{n}` is given twice")));
            }
        }
        Ok(())
    }

    /// Parse matrix `key` (`rows` × `cols`, named `row_what` × `col_what`).
    #[allow(clippy::too_many_arguments)]
    fn matrix(
        &self,
        key: &str,
        m: &RawMatrix,
        rows: usize,
        cols: usize,
        row_what: &str,
        col_what: &str,
        params: &[String],
    ) -> Result<ExprMatrix, ModelError> {
        let at = Some(m.span().start);
        let got = m.get_ref();
        if got.len() != rows {
            return Err(self.err(
                at,
                format!(
                    "`{key}` has {} rows; it must have {rows} (one per {row_what})",
                    got.len()
                ),
            ));
        }
        let mut entries = Vec::with_capacity(rows * cols);
        for (i, row) in got.iter().enumerate() {
            if row.get_ref().len() != cols {
                return Err(self.err(
                    Some(row.span().start),
                    format!(
                        "`{key}` row {} has {} entries; it must have {cols} (one per {col_what})",
                        i + 1,
                        row.get_ref().len()
                    ),
                ));
            }
            for (j, e) in row.get_ref().iter().enumerate() {
                let x = match e.get_ref() {
                    Entry::Num(x) => Expr::Num(*x),
                    Entry::Text(t) => Expr::parse(t, params).map_err(|pe| {
                        self.err(
                            Some(e.span().start),
                            format!("`{key}[{}][{}]` = \"{t}\": {}", i + 1, j + 1, pe),
                        )
                    })?,
                };
                entries.push(x);
            }
        }
        Ok(ExprMatrix {
            rows,
            cols,
            entries,
        })
    }

    /// Every entry of `m` finite at the nominal parameters.
    fn finite_at(
        &self,
        key: &str,
        raw: Option<&RawMatrix>,
        m: &ExprMatrix,
        p: &[f64],
    ) -> Result<(), ModelError> {
        for i in 0..m.rows {
            for j in 0..m.cols {
                let v = m.get(i, j).eval(p);
                if !v.is_finite() {
                    let at = entry_start(raw, i, j);
                    return Err(self.err(
                        at,
                        format!("`{key}[{}][{}]` is {v} at the nominal parameters: give it a finite value", i + 1, j + 1),
                    ));
                }
            }
        }
        Ok(())
    }

    /// A weight matrix must be symmetric at the nominal parameters (to within
    /// 1e-12 of its largest entry): LQR weighs xᵀQx, which sees only the
    /// symmetric part, so a non-symmetric one is a mistake in the file.
    fn symmetric_at(
        &self,
        key: &str,
        raw: Option<&RawMatrix>,
        m: &ExprMatrix,
        p: &[f64],
    ) -> Result<(), ModelError> {
        let v = |i: usize, j: usize| m.get(i, j).eval(p);
        let scale = (0..m.rows)
            .flat_map(|i| (0..m.cols).map(move |j| (i, j)))
            .fold(0.0f64, |acc, (i, j)| acc.max(v(i, j).abs()));
        for i in 0..m.rows {
            for j in i + 1..m.cols {
                let (a, b) = (v(i, j), v(j, i));
                if (a - b).abs() > 1e-12 * scale {
                    let at = entry_start(raw, i, j);
                    return Err(self.err(
                        at,
                        format!(
                            "`{key}` is not symmetric: [{}][{}] = {a} but [{}][{}] = {b} at the nominal parameters; a weight matrix must be symmetric",
                            i + 1,
                            j + 1,
                            j + 1,
                            i + 1
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Validate the raw file into a model: time unit, parameters,
    /// definitions, system matrices, control law, output units.
    fn build(&self, raw: RawModel) -> Result<Model, ModelError> {
        let (time_unit, seconds_per_unit) = self.time_unit(&raw)?;
        let (params, nominal) = self.parameters(&raw)?;
        let param_units = self.parameter_units(&raw, &params)?;
        let (names, defs) = self.definitions(&raw, &params, &nominal)?;
        let reader = MatrixReader {
            builder: self,
            names: &names,
            n_params: params.len(),
            defs: &defs,
        };
        let s = &raw.system;
        let (a, b, e, c, d) = self.system(s, &reader, &nominal)?;
        let law = self.control_law(&raw, &reader, &nominal)?;
        let output_units = self.output_units(&raw)?;
        Ok(Model {
            name: raw.name.clone().unwrap_or_else(|| self.origin.to_string()),
            source: self.origin.to_string(),
            time_unit,
            seconds_per_unit,
            param_names: params,
            nominal,
            param_units,
            states: s.states.clone(),
            inputs: s.inputs.clone(),
            noises: s.noises.clone(),
            outputs: s.outputs.clone(),
            output_units,
            a,
            b,
            e,
            c,
            d,
            law,
        })
    }

    /// The time unit and its length in seconds: a named one, or the model's own.
    fn time_unit(&self, raw: &RawModel) -> Result<(String, f64), ModelError> {
        let Some(t) = raw.time_unit.as_ref() else {
            return Ok(("s".to_string(), 1.0));
        };
        let at = Some(t.span().start);
        match t.get_ref() {
            RawTimeUnit::Named(name) => {
                let s = match name.as_str() {
                    "s" => 1.0,
                    "ms" => 1e-3,
                    "min" => 60.0,
                    "h" => 3600.0,
                    other => return Err(self.err(
                        at,
                        format!("`time_unit` = \"{other}\": write \"s\", \"ms\", \"min\" or \"h\", or a unit of the model's own as {{ name = \"{other}\", seconds = ... }}"),
                    )),
                };
                Ok((name.clone(), s))
            }
            RawTimeUnit::Custom { name, seconds } => {
                if !is_name(name) {
                    return Err(self.err(
                        at,
                        format!(
                            "`time_unit.name` = \"{name}\": write a name (letters, digits and _)"
                        ),
                    ));
                }
                if !(seconds.is_finite() && *seconds > 0.0) {
                    return Err(self.err(at, format!("`time_unit.seconds` = {seconds}: the unit's length in seconds must be finite and positive")));
                }
                Ok((name.clone(), *seconds))
            }
        }
    }

    /// The parameters' names and nominal values, in the order the file
    /// writes them (the table itself is sorted), each a usable name, once,
    /// with a finite value.
    fn parameters(&self, raw: &RawModel) -> Result<(Vec<String>, Vec<f64>), ModelError> {
        let mut written: Vec<(usize, String, f64)> = raw
            .parameters
            .as_ref()
            .map(|p| {
                p.get_ref()
                    .iter()
                    .filter_map(|(k, v)| match v.get_ref() {
                        RawParameter::Value(x) => Some((v.span().start, k.clone(), *x)),
                        RawParameter::Units(_) => None,
                    })
                    .collect()
            })
            .unwrap_or_default();
        written.sort_by_key(|w| w.0);
        let (params, nominal): (Vec<String>, Vec<f64>) =
            written.into_iter().map(|(_, k, v)| (k, v)).unzip();
        let p_at = raw.parameters.as_ref().map(|p| p.span().start);
        for (i, (n, v)) in params.iter().zip(&nominal).enumerate() {
            if !is_name(n) || n == "pi" || crate::lti::expr::Func::ALL.iter().any(|f| f.0 == n) {
                return Err(self.err(p_at, format!("parameter `{n}`: not a usable name (letters, digits and _, not pi or a function name)")));
            }
            if params[..i].contains(n) {
                return Err(self.err(p_at, format!("parameter `{n}` is given twice")));
            }
            if !v.is_finite() {
                return Err(self.err(
                    p_at,
                    format!("parameter `{n}` = {v}: give a finite nominal value"),
                ));
            }
        }
        Ok((params, nominal))
    }

    /// `[parameters.units]`: one unit per parameter ("" where none is
    /// given); a name that is not a parameter is refused, listing them.
    fn parameter_units(
        &self,
        raw: &RawModel,
        params: &[String],
    ) -> Result<Vec<String>, ModelError> {
        let mut units = vec![String::new(); params.len()];
        let Some(p) = raw.parameters.as_ref() else {
            return Ok(units);
        };
        for (key, v) in p.get_ref() {
            let RawParameter::Units(table) = v.get_ref() else {
                continue;
            };
            if key != "units" {
                return Err(self.err(
                    Some(v.span().start),
                    format!("`parameters.{key}` is a table; a parameter is a number (`{key} = 1.5`), and units go in `[parameters.units]`"),
                ));
            }
            for (name, unit) in table {
                let Some(i) = params.iter().position(|n| n == name) else {
                    return Err(self.err(
                        Some(v.span().start),
                        format!(
                            "`parameters.units.{name}`: no parameter `{name}` (the parameters are {})",
                            params.join(", ")
                        ),
                    ));
                };
                units[i] = unit.clone();
            }
        }
        Ok(units)
    }

    /// The `[system]`: its names, and the matrices A, B, E, C, D, each finite
    /// at the nominal, with F (checked, not kept) all zeros.
    #[allow(clippy::type_complexity)]
    fn system(
        &self,
        s: &RawSystem,
        reader: &MatrixReader,
        nominal: &[f64],
    ) -> Result<(ExprMatrix, ExprMatrix, ExprMatrix, ExprMatrix, ExprMatrix), ModelError> {
        self.names("states", &s.states, true)?;
        self.names("inputs", &s.inputs, false)?;
        self.names("noises", &s.noises, false)?;
        self.names("outputs", &s.outputs, true)?;
        let (n, m, q, o) = (
            s.states.len(),
            s.inputs.len(),
            s.noises.len(),
            s.outputs.len(),
        );
        let a = reader.required("system.A", &s.A, n, n, "state", "state")?;
        let b = reader.optional("system.B", &s.B, n, m, "state", "input", true)?;
        let e = reader.optional("system.E", &s.E, n, q, "state", "noise", true)?;
        let c = reader.required("system.C", &s.C, o, n, "output", "state")?;
        let d = reader.optional("system.D", &s.D, o, m, "output", "input", false)?;
        let f = reader.optional("system.F", &s.F, o, q, "output", "noise", false)?;
        for (key, raw, mx) in [
            ("system.A", Some(&s.A), &a),
            ("system.B", s.B.as_ref(), &b),
            ("system.E", s.E.as_ref(), &e),
            ("system.C", Some(&s.C), &c),
            ("system.D", s.D.as_ref(), &d),
            ("system.F", s.F.as_ref(), &f),
        ] {
            self.finite_at(key, raw, mx, nominal)?;
        }
        let fv = f.eval(nominal);
        for i in 0..o {
            if let Some(j) = (0..q).find(|&j| fv[(i, j)] != 0.0) {
                return Err(self.err(
                    s.F.as_ref().map(|r| r.span().start),
                    format!(
                        "output `{}` has direct white-noise feedthrough (`system.F[{}][{}]` = {}): its rms is infinite; filter the noise through a state instead",
                        s.outputs[i],
                        i + 1,
                        j + 1,
                        fv[(i, j)]
                    ),
                ));
            }
        }
        Ok((a, b, e, c, d))
    }

    /// The control law: `[feedback]` gains, an `[lqr]` design, or none.
    fn control_law(
        &self,
        raw: &RawModel,
        reader: &MatrixReader,
        nominal: &[f64],
    ) -> Result<ControlLaw, ModelError> {
        let s = &raw.system;
        let (n, m) = (s.states.len(), s.inputs.len());
        match (&raw.feedback, &raw.lqr) {
            (Some(fb), Some(_)) => Err(self.err(
                Some(fb.span().start),
                "both [feedback] and [lqr]: keep one".into(),
            )),
            (Some(fb), None) => {
                if m == 0 {
                    return Err(self.err(
                        Some(fb.span().start),
                        "[feedback] needs `system.inputs`".into(),
                    ));
                }
                let k = reader.required("feedback.K", &fb.get_ref().K, m, n, "input", "state")?;
                self.finite_at("feedback.K", Some(&fb.get_ref().K), &k, nominal)?;
                Ok(ControlLaw::Feedback(k))
            }
            (None, Some(l)) => {
                if m == 0 {
                    return Err(
                        self.err(Some(l.span().start), "[lqr] needs `system.inputs`".into())
                    );
                }
                self.lqr(l.get_ref(), s, reader, nominal)
            }
            (None, None) => Ok(ControlLaw::Open),
        }
    }

    /// An `[lqr]` design: its weights (Q or Qy required), each finite and Q,
    /// R, Qy symmetric at the nominal, and the states it may feed back.
    fn lqr(
        &self,
        l: &RawLqr,
        s: &RawSystem,
        reader: &MatrixReader,
        nominal: &[f64],
    ) -> Result<ControlLaw, ModelError> {
        let (n, m, o) = (s.states.len(), s.inputs.len(), s.outputs.len());
        let q_m = reader.optional("lqr.Q", &l.Q, n, n, "state", "state", false)?;
        let r_m = reader.required("lqr.R", &l.R, m, m, "input", "input")?;
        let n_m = reader.optional("lqr.N", &l.N, n, m, "state", "input", false)?;
        let qy = reader.optional("lqr.Qy", &l.Qy, o, o, "output", "output", false)?;
        if l.Q.is_none() && l.Qy.is_none() {
            return Err(self.err(
                None,
                "[lqr] needs state weights `Q` or output weights `Qy`".into(),
            ));
        }
        let feedback_states = match &l.feedback_states {
            None => None,
            Some(fs) => {
                let mut keep = Vec::new();
                for name in fs.get_ref() {
                    let Some(j) = s.states.iter().position(|x| x == name) else {
                        return Err(self.err(
                            Some(fs.span().start),
                            format!("`lqr.feedback_states`: `{name}` is not a state (the states are {})", s.states.join(", ")),
                        ));
                    };
                    keep.push(j);
                }
                Some(keep)
            }
        };
        for (key, raw, mx) in [
            ("lqr.Q", l.Q.as_ref(), &q_m),
            ("lqr.R", Some(&l.R), &r_m),
            ("lqr.N", l.N.as_ref(), &n_m),
            ("lqr.Qy", l.Qy.as_ref(), &qy),
        ] {
            self.finite_at(key, raw, mx, nominal)?;
        }
        for (key, raw, mx) in [
            ("lqr.Q", l.Q.as_ref(), &q_m),
            ("lqr.R", Some(&l.R), &r_m),
            ("lqr.Qy", l.Qy.as_ref(), &qy),
        ] {
            self.symmetric_at(key, raw, mx, nominal)?;
        }
        Ok(ControlLaw::Lqr {
            q: q_m,
            r: r_m,
            n: n_m,
            qy,
            feedback_states,
        })
    }

    /// Each output's unit from `[outputs.NAME]` (empty where none is given).
    fn output_units(&self, raw: &RawModel) -> Result<Vec<String>, ModelError> {
        let s = &raw.system;
        let mut output_units = vec![String::new(); s.outputs.len()];
        for (name, meta) in &raw.outputs {
            let Some(i) = s.outputs.iter().position(|x| x == name) else {
                return Err(self.err(
                    Some(meta.span().start),
                    format!(
                        "[outputs.{name}]: `{name}` is not an output (the outputs are {})",
                        s.outputs.join(", ")
                    ),
                ));
            };
            output_units[i] = meta.get_ref().unit.clone().unwrap_or_default();
        }
        Ok(output_units)
    }
}

/// Reads a model's matrices: each parsed against the parameters and
/// definitions (`names`), with the definitions inlined.
struct MatrixReader<'a> {
    builder: &'a Builder<'a>,
    names: &'a [String],
    n_params: usize,
    defs: &'a [Expr],
}

impl MatrixReader<'_> {
    /// A matrix the file must give.
    fn required(
        &self,
        key: &str,
        raw: &RawMatrix,
        r: usize,
        c: usize,
        rw: &str,
        cw: &str,
    ) -> Result<ExprMatrix, ModelError> {
        let mut m = self.builder.matrix(key, raw, r, c, rw, cw, self.names)?;
        for e in &mut m.entries {
            *e = e.inline(self.n_params, self.defs);
        }
        Ok(m)
    }

    /// A matrix the file may leave out (zeros), unless `needed` and the
    /// `cw`s it multiplies are named.
    #[allow(clippy::too_many_arguments)]
    fn optional(
        &self,
        key: &str,
        raw: &Option<RawMatrix>,
        r: usize,
        c: usize,
        rw: &str,
        cw: &str,
        needed: bool,
    ) -> Result<ExprMatrix, ModelError> {
        match raw {
            Some(x) => self.required(key, x, r, c, rw, cw),
            None if needed && r * c > 0 => Err(self.builder.err(
                None,
                format!("`{key}` is missing: it is required when `system.{cw}s` names any"),
            )),
            None => Ok(ExprMatrix::zeros(r, c)),
        }
    }
}

impl Builder<'_> {
    /// `[definitions]` in the order written: each parsed against the
    /// parameters and the definitions before it, inlined, and finite at the
    /// nominal. Returns every name a matrix may use (parameters, then
    /// definitions) and the definitions' inlined expressions.
    fn definitions(
        &self,
        raw: &RawModel,
        params: &[String],
        nominal: &[f64],
    ) -> Result<(Vec<String>, Vec<Expr>), ModelError> {
        let mut names = params.to_vec();
        let mut defs = Vec::new();
        let Some(table) = &raw.definitions else {
            return Ok((names, defs));
        };
        let mut written: Vec<_> = table.get_ref().iter().collect();
        written.sort_by_key(|(_, v)| v.span().start);
        for (name, entry) in written {
            let at = Some(entry.span().start);
            if !is_name(name)
                || name == "pi"
                || crate::lti::expr::Func::ALL.iter().any(|f| f.0 == name)
            {
                return Err(self.err(at, format!("definition `{name}`: not a usable name (letters, digits and _, not pi or a function name)")));
            }
            if names.contains(name) {
                return Err(self.err(at, format!("definition `{name}`: the name is already a parameter or an earlier definition")));
            }
            let e = match entry.get_ref() {
                Entry::Num(x) => Expr::Num(*x),
                Entry::Text(t) => Expr::parse(t, &names)
                    .map_err(|pe| {
                        self.err(at, format!("definition `{name}` = \"{t}\": {pe} (a definition may use the parameters and the definitions above it)"))
                    })?
                    .inline(params.len(), &defs),
            };
            let v = e.eval(nominal);
            if !v.is_finite() {
                return Err(self.err(at, format!("definition `{name}` is {v} at the nominal parameters: give it a finite value")));
            }
            names.push(name.clone());
            defs.push(e);
        }
        Ok((names, defs))
    }
}

fn is_name(s: &str) -> bool {
    let mut c = s.chars();
    c.next()
        .is_some_and(|f| f.is_ascii_alphabetic() || f == '_')
        && c.all(|x| x.is_ascii_alphanumeric() || x == '_')
}

impl Kinded for ModelError {
    /// A model file that cannot be read or is wrong is the user's to fix.
    fn kind(&self) -> ErrorKind {
        ErrorKind::BadInput
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub const QUARTER_CAR: &str = r#"
name = "quarter-car"
[parameters]
ms = 250.0
mu = 35.0
ks = 16000.0
cs = 1000.0
kt = 160000.0
V = 20.0
Gd0 = 64e-6
n0 = 0.1
[system]
states  = ["travel", "tyre_defl", "vs", "vu"]
inputs  = ["u"]
noises  = ["w"]
outputs = ["body_accel", "travel", "tyre_defl"]
A = [[0, 0, 1, -1], [0, 0, 0, 1],
     ["-ks/ms", 0, "-cs/ms", "cs/ms"],
     ["ks/mu", "-kt/mu", "cs/mu", "-cs/mu"]]
B = [[0], [0], ["1/ms"], ["-1/mu"]]
E = [[0], ["-pi*n0*sqrt(2*Gd0*V)"], [0], [0]]
C = [["-ks/ms", 0, "-cs/ms", "cs/ms"], [1, 0, 0, 0], [0, 1, 0, 0]]
D = [["1/ms"], [0], [0]]
[outputs.body_accel]
unit = "m/s^2"
"#;

    #[test]
    fn the_quarter_car_of_the_issue_is_accepted_as_written() {
        let m = Model::from_toml(QUARTER_CAR, "qc.toml").unwrap();
        assert_eq!(m.param_names[..3], ["ms", "mu", "ks"]);
        assert_eq!(m.output_units[0], "m/s^2");
        let cl = m.closed_loop(&m.nominal).unwrap();
        assert_eq!(cl.a[(2, 0)], -64.0);
        assert_eq!(cl.a[(3, 1)], -160000.0 / 35.0);
        assert!(cl.gain.is_none());
    }

    /// `[parameters.units]` gives parameters their units (the others
    /// have none); a unit for a name that is not a parameter is refused.
    #[test]
    fn parameter_units_come_from_their_table() {
        let text = QUARTER_CAR.replace(
            "[system]",
            "[parameters.units]\nms = \"kg\"\nks = \"N/m\"\n[system]",
        );
        let m = Model::from_toml(&text, "qc.toml").unwrap();
        assert_eq!(m.param_names[..3], ["ms", "mu", "ks"]);
        assert_eq!(m.param_units[..4], ["kg", "", "N/m", ""]);
        assert_eq!(m.nominal.len(), m.param_units.len());
        let plain = Model::from_toml(QUARTER_CAR, "qc.toml").unwrap();
        assert!(plain.param_units.iter().all(|u| u.is_empty()));
        refused(
            &QUARTER_CAR.replace("[system]", "[parameters.units]\nmz = \"kg\"\n[system]"),
            &["`parameters.units.mz`", "no parameter `mz`", "ms, mu, ks"],
        );
        refused(
            &QUARTER_CAR.replace("[system]", "[parameters.unit]\nms = \"kg\"\n[system]"),
            &["`parameters.unit` is a table", "[parameters.units]"],
        );
    }

    fn refused(text: &str, want: &[&str]) {
        let e = Model::from_toml(text, "qc.toml").unwrap_err().to_string();
        for w in want {
            assert!(e.contains(w), "want `{w}` in: {e}");
        }
    }

    #[test]
    fn what_a_user_gets_wrong_is_named_with_its_line() {
        refused(
            &QUARTER_CAR.replace("\"-ks/ms\", 0, \"-cs/ms\"", "\"-ks/mss\", 0, \"-cs/ms\""),
            &["qc.toml, line 18", "system.A[3][1]", "unknown name `mss`"],
        );
        refused(
            &QUARTER_CAR.replace("[\"1/ms\"], [\"-1/mu\"]", "[\"1/ms\"], [\"-1/mu\", 0]"),
            &["line 20", "`system.B` row 4 has 2 entries"],
        );
        refused(
            &QUARTER_CAR.replace("sqrt(2*Gd0*V)", "sqrt(2*Gd0*V"),
            &["line 21", "system.E[2][1]", "`)` expected"],
        );
        refused(
            &QUARTER_CAR.replace("ms = 250.0", "ms = 0.0"),
            &["system.A[3][1]", "at the nominal parameters"],
        );
        refused(
            &format!("{QUARTER_CAR}\n[feedback]\nK = [[1, 2, 3]]\n"),
            &["feedback.K", "3 entries", "4"],
        );
        refused(
            &QUARTER_CAR.replace(
                "D = [[\"1/ms\"], [0], [0]]",
                "D = [[\"1/ms\"], [0], [0]]\nF = [[0], [0.5], [0]]",
            ),
            &["output `travel`", "white-noise feedthrough"],
        );
        refused(
            &QUARTER_CAR.replace("[outputs.body_accel]", "[outputs.body]"),
            &["`body` is not an output"],
        );
        refused(
            &QUARTER_CAR.replace(
                "name = \"quarter-car\"",
                "name = \"quarter-car\"\nsurprise = 1",
            ),
            &["line 3", "surprise"],
        );
        refused(
            &QUARTER_CAR.replace("E = [[0], [\"-pi*n0*sqrt(2*Gd0*V)\"], [0], [0]]\n", ""),
            &["`system.E` is missing"],
        );
    }

    #[test]
    fn definitions_are_inlined_in_the_order_written() {
        let text = QUARTER_CAR
            .replace(
                "[system]",
                "[definitions]\nwn2 = \"ks/ms\"\nz = \"-wn2\"\n\n[system]",
            )
            .replace("[\"-ks/ms\", 0, \"-cs/ms\"", "[\"z\", 0, \"-cs/ms\"")
            .replace(
                "name = \"quarter-car\"",
                "name = \"quarter-car\"\ntime_unit = { name = \"tau\", seconds = 0.5 }",
            );
        let m = Model::from_toml(&text, "qc.toml").unwrap();
        // Downstream sees expressions of parameters only.
        assert_eq!(
            m.a.get(2, 0).params().into_iter().collect::<Vec<_>>(),
            [0, 2]
        );
        assert_eq!(m.a.eval(&m.nominal)[(2, 0)], -64.0);
        assert_eq!((m.time_unit.as_str(), m.seconds_per_unit), ("tau", 0.5));
        let with_defs = |defs: &str| {
            QUARTER_CAR.replace("[system]", &format!("[definitions]\n{defs}\n[system]"))
        };
        refused(
            &with_defs("a = \"b\"\nb = \"ks\""),
            &["definition `a`", "unknown name `b`", "above it"],
        );
        refused(
            &with_defs("ks = \"2*ms\""),
            &["definition `ks`", "already a parameter"],
        );
        refused(
            &with_defs("bad = \"ln(ms - 250)\""),
            &["definition `bad` is -inf"],
        );
        refused(
            &QUARTER_CAR.replace(
                "name = \"quarter-car\"",
                "name = \"quarter-car\"\ntime_unit = { name = \"tau\", seconds = -1 }",
            ),
            &["time_unit.seconds", "positive"],
        );
        refused(
            &QUARTER_CAR.replace(
                "name = \"quarter-car\"",
                "name = \"quarter-car\"\ntime_unit = \"fortnight\"",
            ),
            &["\"fortnight\"", "seconds = ..."],
        );
    }

    #[test]
    fn feedback_states_zero_the_other_gain_columns() {
        let lqr = format!("{QUARTER_CAR}\n[lqr]\nQ = [[1e4, 0, 0, 0], [0, 1e5, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\nR = [[1e-4]]\nfeedback_states = [\"vs\", \"vu\"]\n");
        let m = Model::from_toml(&lqr, "qc.toml").unwrap();
        let k = m.closed_loop(&m.nominal).unwrap().gain.unwrap();
        assert_eq!((k[(0, 0)], k[(0, 1)]), (0.0, 0.0));
        assert!(k[(0, 2)] != 0.0 && k[(0, 3)] != 0.0);
        refused(
            &lqr.replace("[\"vs\", \"vu\"]", "[\"vs\", \"wheel\"]"),
            &["feedback_states", "`wheel` is not a state"],
        );
    }

    #[test]
    fn lqr_and_feedback_laws_close_the_loop_as_u_equals_k_x() {
        let fb = format!("{QUARTER_CAR}\n[feedback]\nK = [[0, 0, \"-cs\", \"cs\"]]\n");
        let m = Model::from_toml(&fb, "qc.toml").unwrap();
        let cl = m.closed_loop(&m.nominal).unwrap();
        // The extra damping doubles cs in the body row, and C + D K follows.
        assert_eq!(cl.a[(2, 2)], -2000.0 / 250.0);
        assert_eq!(cl.c[(0, 2)], -2000.0 / 250.0);
        let lqr = format!("{QUARTER_CAR}\n[lqr]\nQ = [[1e4, 0, 0, 0], [0, 1e5, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\nR = [[1e-4]]\n");
        let m = Model::from_toml(&lqr, "qc.toml").unwrap();
        let cl = m.closed_loop(&m.nominal).unwrap();
        let r = cl.riccati.unwrap();
        assert!(r.relative_residual < 1e-10 && r.closed_loop.iter().all(|z| z.re < 0.0));
    }
}
