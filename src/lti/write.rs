//! A [`Model`] written back as a model file (`docs/model-files.md`): the
//! text that [`Model::from_toml`] reads into the same model. It exists for
//! models that were never a file — the Python package's `from_statespace`
//! and `with_parameters` (`python/`) — so that the CLI can analyse and
//! sweep them.
//!
//! Every expression is written fully parenthesised, with negative numbers
//! as `(-x)`, and every number in Rust's shortest round-trip form, so the
//! file parses back to expressions that evaluate to the same f64 values
//! bit for bit. `[definitions]` were inlined at load and are not restored;
//! the parameters keep their order.
use std::fmt::Write;

use crate::lti::expr::Expr;
use crate::lti::model::{ControlLaw, ExprMatrix, Model};

/// A TOML string literal.
fn quoted(s: &str) -> String {
    toml::Value::String(s.to_string()).to_string()
}

/// A list of names as a TOML array.
fn names(v: &[String]) -> String {
    let items: Vec<String> = v.iter().map(|s| quoted(s)).collect();
    format!("[{}]", items.join(", "))
}

/// A number that the expression parser reads back to the same f64.
fn number(x: f64) -> String {
    if x.is_sign_negative() {
        format!("(-{:?})", -x)
    } else {
        format!("{x:?}")
    }
}

/// An expression in the model-file language, fully parenthesised.
fn expression(e: &Expr, params: &[String]) -> String {
    match e {
        Expr::Num(x) => number(*x),
        Expr::Param(i) => params[*i].clone(),
        Expr::Neg(a) => format!("(-{})", expression(a, params)),
        Expr::Bin(op, a, b) => format!(
            "({} {} {})",
            expression(a, params),
            op.symbol(),
            expression(b, params)
        ),
        Expr::Call(f, a) => format!("{}({})", f.name(), expression(a, params)),
    }
}

/// One entry: a TOML number, or an expression as a string.
fn entry(e: &Expr, params: &[String]) -> String {
    match e {
        Expr::Num(x) => toml::Value::Float(*x).to_string(),
        other => quoted(&expression(other, params)),
    }
}

/// A matrix as `KEY = [[...], ...]` on one line per row.
fn matrix(key: &str, m: &ExprMatrix, params: &[String]) -> String {
    let rows: Vec<String> = (0..m.rows)
        .map(|i| {
            let cells: Vec<String> = (0..m.cols).map(|j| entry(m.get(i, j), params)).collect();
            format!("[{}]", cells.join(", "))
        })
        .collect();
    format!("{key} = [\n  {},\n]\n", rows.join(",\n  "))
}

/// The model file of `model`.
pub fn model_toml(model: &Model) -> String {
    let p = &model.param_names;
    let mut t = format!("name = {}\n", quoted(&model.name));
    if ["s", "ms", "min", "h"].contains(&model.time_unit.as_str()) {
        t += &format!("time_unit = {}\n", quoted(&model.time_unit));
    } else {
        t += &format!(
            "time_unit = {{ name = {}, seconds = {} }}\n",
            quoted(&model.time_unit),
            toml::Value::Float(model.seconds_per_unit)
        );
    }
    t += "\n[parameters]\n";
    for (name, v) in p.iter().zip(&model.nominal) {
        let _ = writeln!(t, "{name} = {}", toml::Value::Float(*v));
    }
    if model.param_units.iter().any(|u| !u.is_empty()) {
        t += "\n[parameters.units]\n";
        for (name, unit) in p.iter().zip(&model.param_units) {
            if !unit.is_empty() {
                let _ = writeln!(t, "{name} = {}", quoted(unit));
            }
        }
    }
    t += "\n[system]\n";
    t += &format!("states = {}\n", names(&model.states));
    t += &format!("inputs = {}\n", names(&model.inputs));
    t += &format!("noises = {}\n", names(&model.noises));
    t += &format!("outputs = {}\n", names(&model.outputs));
    t += &matrix("A", &model.a, p);
    if !model.inputs.is_empty() {
        t += &matrix("B", &model.b, p);
    }
    if !model.noises.is_empty() {
        t += &matrix("E", &model.e, p);
    }
    t += &matrix("C", &model.c, p);
    if !model.inputs.is_empty() {
        t += &matrix("D", &model.d, p);
    }
    t += &law_toml(model);
    for (name, unit) in model.outputs.iter().zip(&model.output_units) {
        if !unit.is_empty() {
            t += &format!("\n[outputs.{name}]\nunit = {}\n", quoted(unit));
        }
    }
    t
}

/// The `[feedback]` or `[lqr]` table (nothing for an open loop).
fn law_toml(model: &Model) -> String {
    let p = &model.param_names;
    match &model.law {
        ControlLaw::Open => String::new(),
        ControlLaw::Feedback(k) => format!("\n[feedback]\n{}", matrix("K", k, p)),
        ControlLaw::Lqr {
            q,
            r,
            n,
            qy,
            feedback_states,
        } => {
            let mut t = format!(
                "\n[lqr]\n{}{}{}{}",
                matrix("Q", q, p),
                matrix("R", r, p),
                matrix("N", n, p),
                matrix("Qy", qy, p)
            );
            if let Some(keep) = feedback_states {
                let kept: Vec<String> = keep.iter().map(|&j| model.states[j].clone()).collect();
                t += &format!("feedback_states = {}\n", names(&kept));
            }
            t
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every shipped model, written and read back, has the same names, law
    /// and matrices, bit for bit at the nominal and at moved parameters.
    #[test]
    fn shipped_models_round_trip_through_their_text() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("sweeps/models");
        let mut n = 0;
        for f in std::fs::read_dir(&dir).unwrap() {
            let path = f.unwrap().path();
            let m = Model::load(&path).unwrap();
            let text = model_toml(&m);
            let back = Model::from_toml(&text, "written.toml")
                .unwrap_or_else(|e| panic!("{}: {e}\n{text}", path.display()));
            assert_eq!(
                (&back.name, &back.param_names, &back.nominal, &back.states),
                (&m.name, &m.param_names, &m.nominal, &m.states)
            );
            assert_eq!(back.param_units, m.param_units, "{}", path.display());
            assert_eq!((&back.inputs, &back.noises), (&m.inputs, &m.noises));
            assert_eq!(
                (&back.outputs, &back.output_units),
                (&m.outputs, &m.output_units)
            );
            assert_eq!(
                (&back.time_unit, back.seconds_per_unit),
                (&m.time_unit, m.seconds_per_unit)
            );
            let moved: Vec<f64> = m.nominal.iter().map(|v| v * 1.37 + 0.01).collect();
            for p in [&m.nominal, &moved] {
                let (x, y) = (m.closed_loop(p), back.closed_loop(p));
                let (Ok(x), Ok(y)) = (x, y) else { continue };
                assert_eq!(
                    (x.a, x.c, x.e, x.gain),
                    (y.a, y.c, y.e, y.gain),
                    "{}",
                    path.display()
                );
                assert_eq!(m.b.eval(p), back.b.eval(p));
                assert_eq!(m.d.eval(p), back.d.eval(p));
            }
            n += 1;
        }
        assert!(n >= 7, "found {n} shipped models");
    }

    #[test]
    fn negative_numbers_and_powers_keep_their_meaning() {
        let params = vec!["x".to_string()];
        for text in [
            "-2^2",
            "(-2)^2",
            "2^-1",
            "-x^2",
            "(-x)^2",
            "x - -3e-7",
            "exp(-x)/-4",
        ] {
            let e = Expr::parse(text, &params).unwrap();
            let back = Expr::parse(&expression(&e, &params), &params).unwrap();
            for x in [0.3, -1.7, 2.0] {
                assert_eq!(e.eval(&[x]).to_bits(), back.eval(&[x]).to_bits(), "{text}");
            }
        }
    }
}
