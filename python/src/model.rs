//! `NativeModel`: a validated model file (`ridesweep::lti::model::Model`)
//! and the analyses the CLI runs on one (`analyze`, `design lqr`,
//! `disk-margins`, `margins`, `sensitivity` with `--model`), each returning
//! the command's JSON text. A model built from matrices (`from_matrices`,
//! python-control's `StateSpace`) or with moved parameters is written as a
//! model file and read back, so it passes the checks a file passes.
use std::collections::HashMap;
use std::path::PathBuf;

use nalgebra::DMatrix;
use pyo3::prelude::*;
use serde_json::json;

use ridesweep::analysis::iso2631::{Boundary1978, Exposure};
use ridesweep::error::Error;
use ridesweep::family::model_parameters;
use ridesweep::lti::analysis::analyze;
use ridesweep::lti::export::{evaluate, export_json, export_npz};
use ridesweep::lti::expr::Expr;
use ridesweep::lti::model::{ControlLaw, ExprMatrix, Model};
use ridesweep::lti::report::{analysis_json, law_name, lqr_design, rows};
use ridesweep::lti::write::model_toml;
use ridesweep::robust::disk::{disk_margins, FeedbackLoop};
use ridesweep::robust::margins::{margins_of_family, MarginOptions};
use ridesweep::robust::report::{disk_json, model_margins_json, sensitivity_json};
use ridesweep::robust::sensitivity::model_sensitivities;
use ridesweep::sweep::store::output::write_atomic;

use crate::{bad_input, compute, json_text, py_err};

/// A model file, validated (see `ridesweep.Model` for the Python API).
#[pyclass(name = "NativeModel", module = "ridesweep._native", frozen)]
pub struct NativeModel {
    model: Model,
}

/// A model's text read back as a model (every check of a file applied).
fn reread(text: &str, origin: &str) -> Result<Model, Error> {
    Ok(Model::from_toml(text, origin)?)
}

/// A numeric matrix of `rows` × `cols` as expressions; refused if ragged.
fn number_matrix(key: &str, m: &[Vec<f64>], rows: usize, cols: usize) -> Result<ExprMatrix, Error> {
    if m.len() != rows || m.iter().any(|r| r.len() != cols) {
        return Err(bad_input(format!(
            "{key} must be {rows} x {cols} (got {} rows of lengths {:?})",
            m.len(),
            m.iter().map(|r| r.len()).collect::<Vec<_>>()
        )));
    }
    Ok(ExprMatrix {
        rows,
        cols,
        entries: m.iter().flatten().map(|&x| Expr::Num(x)).collect(),
    })
}

impl NativeModel {
    /// This model with the parameters named in `values` moved (refused:
    /// an unknown name, a non-finite value, a model not valid there).
    fn moved(&self, values: &HashMap<String, f64>) -> Result<Model, Error> {
        if values.is_empty() {
            return Ok(self.model.clone());
        }
        let mut m = self.model.clone();
        let mut names: Vec<&String> = values.keys().collect();
        names.sort();
        for name in names {
            let v = values[name];
            let Some(i) = m.param_names.iter().position(|p| p == name) else {
                return Err(bad_input(format!(
                    "{}: no parameter `{name}` (the parameters are {})",
                    m.source,
                    m.param_names.join(", ")
                )));
            };
            if !v.is_finite() {
                return Err(bad_input(format!("{name} = {v}: give a finite value")));
            }
            m.nominal[i] = v;
        }
        let mut back = reread(&model_toml(&m), &m.source)?;
        back.source = m.source;
        Ok(back)
    }
}

#[pymethods]
impl NativeModel {
    /// Read and validate a model file.
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<NativeModel> {
        let model = compute(py, || Ok(Model::load(&path)?))?;
        Ok(NativeModel { model })
    }

    /// Parse and validate a model file's text; `origin` names it in errors.
    #[staticmethod]
    fn from_toml(py: Python<'_>, text: String, origin: String) -> PyResult<NativeModel> {
        let model = compute(py, || reread(&text, &origin))?;
        Ok(NativeModel { model })
    }

    /// A model from numeric matrices: x' = A x + B u + E w, y = C x + D u,
    /// open loop, time in seconds.
    #[staticmethod]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (name, a, b, e, c, d, states, inputs, noises, outputs))]
    fn from_matrices(
        py: Python<'_>,
        name: String,
        a: Vec<Vec<f64>>,
        b: Vec<Vec<f64>>,
        e: Vec<Vec<f64>>,
        c: Vec<Vec<f64>>,
        d: Vec<Vec<f64>>,
        states: Vec<String>,
        inputs: Vec<String>,
        noises: Vec<String>,
        outputs: Vec<String>,
    ) -> PyResult<NativeModel> {
        let model = compute(py, || {
            let (n, m, q, o) = (states.len(), inputs.len(), noises.len(), outputs.len());
            let model = Model {
                name: name.clone(),
                source: name.clone(),
                time_unit: "s".into(),
                seconds_per_unit: 1.0,
                param_names: Vec::new(),
                nominal: Vec::new(),
                param_units: Vec::new(),
                output_units: vec![String::new(); o],
                a: number_matrix("A", &a, n, n)?,
                b: number_matrix("B", &b, n, m)?,
                e: number_matrix("E (the noise columns of B)", &e, n, q)?,
                c: number_matrix("C", &c, o, n)?,
                d: number_matrix("D (its control columns)", &d, o, m)?,
                law: ControlLaw::Open,
                states,
                inputs,
                noises,
                outputs,
            };
            reread(&model_toml(&model), &name)
        })?;
        Ok(NativeModel { model })
    }

    #[getter]
    fn name(&self) -> String {
        self.model.name.clone()
    }
    #[getter]
    fn source(&self) -> String {
        self.model.source.clone()
    }
    #[getter]
    fn time_unit(&self) -> String {
        self.model.time_unit.clone()
    }
    #[getter]
    fn seconds_per_unit(&self) -> f64 {
        self.model.seconds_per_unit
    }
    /// The parameters and their nominal values, in the file's order.
    #[getter]
    fn parameters(&self) -> Vec<(String, f64)> {
        let m = &self.model;
        m.param_names
            .iter()
            .cloned()
            .zip(m.nominal.iter().copied())
            .collect()
    }
    #[getter]
    fn states(&self) -> Vec<String> {
        self.model.states.clone()
    }
    #[getter]
    fn inputs(&self) -> Vec<String> {
        self.model.inputs.clone()
    }
    #[getter]
    fn noises(&self) -> Vec<String> {
        self.model.noises.clone()
    }
    #[getter]
    fn outputs(&self) -> Vec<String> {
        self.model.outputs.clone()
    }
    #[getter]
    fn output_units(&self) -> Vec<String> {
        self.model.output_units.clone()
    }
    /// "open loop", "feedback u = K x" or "LQR u = K x".
    #[getter]
    fn control(&self) -> &'static str {
        law_name(&self.model)
    }

    /// This model with new nominal values.
    fn with_parameters(
        &self,
        py: Python<'_>,
        values: HashMap<String, f64>,
    ) -> PyResult<NativeModel> {
        let model = compute(py, || self.moved(&values))?;
        Ok(NativeModel { model })
    }

    /// The model file's text.
    fn to_toml(&self) -> String {
        model_toml(&self.model)
    }

    /// JSON {A, B, E, C, D, K} at the nominal moved by `values` (K: the
    /// gain `analyze` uses, zeros for an open loop), evaluated by the
    /// library's `lti::export::evaluate`, as `ridesweep export` is.
    fn matrices(&self, py: Python<'_>, values: HashMap<String, f64>) -> PyResult<String> {
        compute(py, || {
            let m = self.moved(&values)?;
            let ev = evaluate(&m, &m.nominal)?;
            let shaped =
                |x: &DMatrix<f64>| json!({"rows": x.nrows(), "cols": x.ncols(), "data": rows(x)});
            let obj: serde_json::Map<String, serde_json::Value> = ev
                .named()
                .iter()
                .map(|(name, x)| (name.to_string(), shaped(x)))
                .collect();
            Ok(json_text(&serde_json::Value::Object(obj)))
        })
    }

    /// `ridesweep export --model FILE --format FORMAT --out PATH` at the
    /// nominal moved by `values`: the file written atomically.
    fn export(
        &self,
        py: Python<'_>,
        values: HashMap<String, f64>,
        path: PathBuf,
        format: String,
    ) -> PyResult<()> {
        compute(py, || {
            let m = self.moved(&values)?;
            let ev = evaluate(&m, &m.nominal)?;
            let bytes = match format.as_str() {
                "json" => (json_text(&export_json(&m, &m.nominal, &ev)) + "\n").into_bytes(),
                "npz" => export_npz(&m, &m.nominal, &ev)?,
                other => {
                    return Err(bad_input(format!(
                        "format `{other}`: write \"json\" or \"npz\""
                    )))
                }
            };
            write_atomic(&path, &bytes)
                .map_err(|e| bad_input(format!("{}: cannot write it ({e})", path.display())))
        })
    }

    /// `analyze --model --json` at the nominal moved by `values`.
    fn analyze(
        &self,
        py: Python<'_>,
        values: HashMap<String, f64>,
        boundary: String,
        exposure: String,
    ) -> PyResult<String> {
        let b: Boundary1978 = boundary
            .parse()
            .map_err(|e| py_err(bad_input(format!("boundary: {e}"))))?;
        let x: Exposure = exposure
            .parse()
            .map_err(|e| py_err(bad_input(format!("exposure: {e}"))))?;
        compute(py, || {
            let m = self.moved(&values)?;
            let r = analyze(&m, &m.nominal, b, x)?;
            Ok(json_text(&analysis_json(&m, &r, b, x)))
        })
    }

    /// `design lqr --model --json` at the nominal moved by `values`.
    fn lqr(&self, py: Python<'_>, values: HashMap<String, f64>) -> PyResult<String> {
        compute(py, || {
            let m = self.moved(&values)?;
            Ok(json_text(&lqr_design(&m, &m.nominal)?.json(&m)))
        })
    }

    /// `disk-margins --model --skew SKEW --json`.
    fn disk_margins(&self, py: Python<'_>, skew: f64) -> PyResult<String> {
        compute(py, || {
            if !skew.is_finite() {
                return Err(bad_input(format!(
                    "skew {skew}: write a finite skew (0 balanced, 1 the sensitivity S, -1 the complementary T)"
                )));
            }
            let l = FeedbackLoop::of_model(&self.model)?;
            let (input, output) = disk_margins(&l.a, &l.b, &l.k, skew)
                .map_err(|e| e.in_seconds(l.seconds_per_unit))?;
            Ok(json_text(&disk_json(skew, &input, &output, &l)))
        })
    }

    /// `sensitivity --model [--output NAME] --json` (without `files`).
    #[pyo3(signature = (output=None))]
    fn sensitivity(&self, py: Python<'_>, output: Option<String>) -> PyResult<String> {
        compute(py, || {
            let s = model_sensitivities(&self.model, output.as_deref())?;
            Ok(json_text(&sensitivity_json(&s)))
        })
    }

    /// `margins --model --range LO,HI --tol TOL --steps STEPS --json`.
    fn margins(
        &self,
        py: Python<'_>,
        lo: f64,
        hi: f64,
        tol: f64,
        steps: usize,
    ) -> PyResult<String> {
        compute(py, || {
            let opts = MarginOptions { lo, hi, tol, steps };
            opts.validate()?;
            let family =
                model_parameters(&self.model).map_err(ridesweep::robust::RobustError::from)?;
            let margins = margins_of_family(&family, &opts)?;
            Ok(json_text(&model_margins_json(&self.model, &opts, &margins)))
        })
    }

    fn __repr__(&self) -> String {
        let m = &self.model;
        format!(
            "<ridesweep.Model {:?}: {} states, {} inputs, {} noises, {} outputs; {}>",
            m.name,
            m.states.len(),
            m.inputs.len(),
            m.noises.len(),
            m.outputs.len(),
            law_name(m)
        )
    }
}
