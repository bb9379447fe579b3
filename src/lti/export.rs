//! A model's numbers out (`ridesweep export --model`, the Python package's
//! `Model.matrices` and `Model.export`): the evaluated A, B, E, C, D and the
//! gain K that `analyze` uses, with the names of the states, inputs, noises
//! and outputs and the parameter values they were evaluated at.
//!
//! This file exists so that the binary and the package evaluate a model's
//! matrices by one function ([`evaluate`]) and encode them by one writer per
//! format: JSON ([`export_json`], numbers printed shortest round-trip exact)
//! and NumPy's `.npz` ([`export_npz`]: a zip of `.npy` files, stored
//! uncompressed, each matrix `<f8` in C order, each list of names a `<U`
//! array, so `numpy.load` reads it without pickles). It builds bytes; the
//! caller writes them atomically.
use std::io::{Cursor, Write};

use nalgebra::DMatrix;
use serde_json::{json, Map, Value};

use crate::error::Error;
use crate::lti::model::Model;
use crate::lti::report::rows;

/// The evaluated matrices of a model at one set of parameter values.
#[derive(Clone, Debug)]
pub struct ModelMatrices {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub e: DMatrix<f64>,
    pub c: DMatrix<f64>,
    pub d: DMatrix<f64>,
    /// The gain `analyze` closes the loop with (u = K x): the `[feedback]`
    /// K, the `[lqr]` design at these values, or zeros for an open loop.
    pub k: DMatrix<f64>,
}

impl ModelMatrices {
    /// The six matrices with their names, in export order.
    pub fn named(&self) -> [(&'static str, &DMatrix<f64>); 6] {
        [
            ("A", &self.a),
            ("B", &self.b),
            ("E", &self.e),
            ("C", &self.c),
            ("D", &self.d),
            ("K", &self.k),
        ]
    }
}

/// Evaluates `model`'s A, B, E, C, D and gain K at parameter values `p`.
///
/// A non-finite entry of A..D is refused as bad input (the values given
/// make it so: the message names the entry); a non-finite K, or an `[lqr]`
/// design that fails, is a numerical failure.
pub fn evaluate(model: &Model, p: &[f64]) -> Result<ModelMatrices, Error> {
    let mut m = ModelMatrices {
        a: model.a.eval(p),
        b: model.b.eval(p),
        e: model.e.eval(p),
        c: model.c.eval(p),
        d: model.d.eval(p),
        k: DMatrix::zeros(model.inputs.len(), model.states.len()),
    };
    if let Some(msg) = non_finite_entry(model, p, &m) {
        return Err(Error::bad_input(anyhow::anyhow!(
            "{msg}: give parameter values where every entry is finite"
        )));
    }
    if let Some(k) = model.closed_loop(p)?.gain {
        m.k = k;
    }
    match non_finite_entry(model, p, &m) {
        Some(msg) => Err(Error::numerical(anyhow::anyhow!(
            "{msg}: the gain is not finite"
        ))),
        None => Ok(m),
    }
}

/// "FILE: `A[2][1]` is inf at ks = …" for the first non-finite entry.
fn non_finite_entry(model: &Model, p: &[f64], m: &ModelMatrices) -> Option<String> {
    m.named().iter().find_map(|(name, x)| {
        first_non_finite(x).map(|(i, j)| {
            format!(
                "{}: `{name}[{}][{}]` is {} at {}",
                model.source,
                i + 1,
                j + 1,
                x[(i, j)],
                parameter_list(model, p)
            )
        })
    })
}

/// The (row, column) of the first non-finite entry, row-major.
fn first_non_finite(x: &DMatrix<f64>) -> Option<(usize, usize)> {
    (0..x.nrows())
        .flat_map(|i| (0..x.ncols()).map(move |j| (i, j)))
        .find(|&(i, j)| !x[(i, j)].is_finite())
}

/// "ks = 20000, cs = 1500", or "no parameters".
fn parameter_list(model: &Model, p: &[f64]) -> String {
    if p.is_empty() {
        return "no parameters".into();
    }
    let list: Vec<String> = model
        .param_names
        .iter()
        .zip(p)
        .map(|(n, v)| format!("{n} = {v}"))
        .collect();
    list.join(", ")
}

/// The export as one JSON object: model, parameters, names, and the six
/// matrices row-major (`[[...], ...]`, one array per row).
pub fn export_json(model: &Model, p: &[f64], m: &ModelMatrices) -> Value {
    let params: Map<String, Value> = model
        .param_names
        .iter()
        .zip(p)
        .map(|(n, v)| (n.clone(), json!(v)))
        .collect();
    let mut obj = json!({
        "model": model.name,
        "time_unit": model.time_unit,
        "parameters": params,
        "states": model.states,
        "inputs": model.inputs,
        "noises": model.noises,
        "outputs": model.outputs,
        "output_units": model.output_units,
    });
    for (name, x) in m.named() {
        obj[name] = json!(rows(x));
    }
    obj
}

/// The export as a NumPy `.npz`: `A.npy` … `K.npy` (`<f8`, C order),
/// `states.npy`, `inputs.npy`, `noises.npy`, `outputs.npy`,
/// `output_units.npy`, `parameter_names.npy` (`<U`), `parameter_values.npy`
/// (`<f8`) and `model.npy`, `time_unit.npy` (0-d `<U`).
pub fn export_npz(model: &Model, p: &[f64], m: &ModelMatrices) -> Result<Vec<u8>, Error> {
    let mut files: Vec<(String, Vec<u8>)> = m
        .named()
        .iter()
        .map(|(name, x)| (name.to_string(), npy_matrix(x)))
        .collect();
    let lists = [
        ("states", &model.states),
        ("inputs", &model.inputs),
        ("noises", &model.noises),
        ("outputs", &model.outputs),
        ("output_units", &model.output_units),
        ("parameter_names", &model.param_names),
    ];
    for (name, list) in lists {
        files.push((name.into(), npy_strings(list, &[list.len()])));
    }
    files.push(("parameter_values".into(), npy_f64(p, &[p.len()])));
    files.push((
        "model".into(),
        npy_strings(std::slice::from_ref(&model.name), &[]),
    ));
    files.push((
        "time_unit".into(),
        npy_strings(std::slice::from_ref(&model.time_unit), &[]),
    ));
    zip_stored(&files).map_err(|e| Error::other(anyhow::anyhow!("building the .npz: {e}")))
}

/// The members as an uncompressed zip, each named `NAME.npy`.
fn zip_stored(files: &[(String, Vec<u8>)]) -> zip::result::ZipResult<Vec<u8>> {
    let options =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    let mut w = zip::ZipWriter::new(Cursor::new(Vec::new()));
    for (name, bytes) in files {
        w.start_file(format!("{name}.npy"), options)?;
        w.write_all(bytes)?;
    }
    Ok(w.finish()?.into_inner())
}

/// A matrix as a `.npy` file: `<f8`, C (row-major) order.
fn npy_matrix(x: &DMatrix<f64>) -> Vec<u8> {
    let data: Vec<f64> = rows(x).into_iter().flatten().collect();
    npy_f64(&data, &[x.nrows(), x.ncols()])
}

/// Row-major f64 `data` of `shape` as a `.npy` file (`<f8`).
fn npy_f64(data: &[f64], shape: &[usize]) -> Vec<u8> {
    let mut out = npy_header("<f8", shape);
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// Strings of `shape` as a `.npy` file of `<U{n}` (UTF-32 little-endian,
/// each padded with NULs to the longest, n ≥ 1 as NumPy writes it).
fn npy_strings(items: &[String], shape: &[usize]) -> Vec<u8> {
    let width = items
        .iter()
        .map(|s| s.chars().count())
        .max()
        .unwrap_or(0)
        .max(1);
    let mut out = npy_header(&format!("<U{width}"), shape);
    for s in items {
        let n = s.chars().count();
        for c in s.chars().chain(std::iter::repeat_n('\0', width - n)) {
            out.extend_from_slice(&(c as u32).to_le_bytes());
        }
    }
    out
}

/// The `.npy` version 1.0 preamble: magic, version, header length, and the
/// header dict padded with spaces as NumPy 2 pads it (room for the first
/// axis to grow to 21 digits, then to a multiple of 64 bytes), ending in a
/// newline.
fn npy_header(descr: &str, shape: &[usize]) -> Vec<u8> {
    let dims = match shape {
        [] => String::new(),
        [n] => format!("{n},"),
        _ => shape
            .iter()
            .map(|n| n.to_string())
            .collect::<Vec<_>>()
            .join(", "),
    };
    let mut dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({dims}), }}");
    // NumPy leaves room for the first axis to grow to 21 digits.
    if let Some(first) = shape.first() {
        dict.push_str(&" ".repeat(21 - first.to_string().len()));
    }
    let unpadded = 10 + dict.len() + 1;
    dict.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    dict.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The preamble NumPy writes for `np.save(f, np.zeros((2, 3)))`.
    #[test]
    fn the_npy_header_is_numpys() {
        // NumPy 2.4's `np.save` of these writes a 128-byte preamble.
        let h = npy_header("<f8", &[2, 3]);
        assert_eq!(h.len(), 128);
        assert_eq!(npy_header("<U2", &[2]).len(), 128);
        assert_eq!(npy_header("<U1", &[]).len(), 128);
        let text = std::str::from_utf8(&h[10..]).unwrap();
        assert_eq!(
            text.trim_end(),
            "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }"
        );
        assert!(text.ends_with('\n'));
        assert_eq!(u16::from_le_bytes([h[8], h[9]]) as usize, h.len() - 10);
        let one = npy_header("<U5", &[4]);
        assert!(std::str::from_utf8(&one[10..])
            .unwrap()
            .contains("'shape': (4,)"));
        let scalar = npy_header("<U5", &[]);
        assert!(std::str::from_utf8(&scalar[10..])
            .unwrap()
            .contains("'shape': ()"));
    }

    /// Strings are UTF-32 little-endian, padded with NULs to the longest.
    #[test]
    fn strings_are_padded_utf32() {
        let b = npy_strings(&["ab".into(), "c".into()], &[2]);
        let data = &b[b.len() - 16..];
        let cps: Vec<u32> = data
            .chunks(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        assert_eq!(cps, vec!['a' as u32, 'b' as u32, 'c' as u32, 0]);
    }
}
