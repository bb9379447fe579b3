//! `ridesweep export --model`: the evaluated matrices a user takes to numpy
//! or another tool. The JSON must read back to the very bits the library
//! evaluates (parsed here with Rust's correctly rounded `str::parse`, not
//! serde_json's fast float path); the `.npz` must be what `numpy.load`
//! reads as `<f8` C-order arrays bit-equal to the JSON (checked with numpy
//! where a Python with numpy is found, else SKIPPED with the reason); the
//! LQR gain must be python-control's (tests/data/model_reference.json); and
//! every refusal exits 2 without leaving a file behind.
mod common;

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use common::cli::{exits, ok, stderr, BIN};
use nalgebra::DMatrix;
use ridesweep::lti::model::Model;
use serde_json::Value;

/// A shipped model file by name.
fn model_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("sweeps/models")
        .join(name)
}

/// Run `ridesweep export` with `args`.
fn export(args: &[&str]) -> std::process::Output {
    Command::new(BIN)
        .arg("export")
        .args(args)
        .output()
        .expect("the binary runs")
}

/// The rows of matrix `key` in the JSON text, each number parsed by
/// `str::parse::<f64>` (correctly rounded) from the text as printed.
fn matrix_from_text(text: &str, key: &str) -> Vec<Vec<f64>> {
    let start = text
        .find(&format!("\"{key}\":"))
        .unwrap_or_else(|| panic!("no \"{key}\" in the export"));
    let body = &text[start + key.len() + 3..];
    let open = body.find('[').unwrap();
    let (mut depth, mut end) = (0, 0);
    for (i, c) in body[open..].char_indices() {
        depth += match c {
            '[' => 1,
            ']' => -1,
            _ => 0,
        };
        if depth == 0 {
            end = open + i;
            break;
        }
    }
    let inner = body[open + 1..end].trim();
    if inner.is_empty() {
        return vec![];
    }
    inner
        .split(']')
        .filter_map(|r| r.split_once('['))
        .map(|(_, r)| {
            r.split(',')
                .map(str::trim)
                .filter(|t| !t.is_empty())
                .map(|t| t.parse::<f64>().unwrap_or_else(|e| panic!("{t}: {e}")))
                .collect()
        })
        .collect()
}

/// The same rows bit for bit (0.0 and -0.0 are told apart).
fn assert_bits(what: &str, got: &[Vec<f64>], want: &DMatrix<f64>) {
    assert_eq!(got.len(), want.nrows(), "{what}: rows");
    for (i, row) in got.iter().enumerate() {
        assert_eq!(row.len(), want.ncols(), "{what}: row {i} length");
        for (j, v) in row.iter().enumerate() {
            assert_eq!(
                v.to_bits(),
                want[(i, j)].to_bits(),
                "{what}[{i}][{j}]: {v:e} vs {:e}",
                want[(i, j)]
            );
        }
    }
}

/// Every shipped model's JSON export reads back to the library's own
/// evaluation of its expressions, bit for bit, with its names.
#[test]
fn json_reads_back_to_the_librarys_bits() {
    let dir = tempfile::tempdir().unwrap();
    let mut n = 0;
    for entry in fs::read_dir(model_path("")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        let out = dir.path().join("m.json");
        let o = export(&[
            "--model",
            path.to_str().unwrap(),
            "--format",
            "json",
            "--out",
            out.to_str().unwrap(),
        ]);
        ok(&o);
        let text = fs::read_to_string(&out).unwrap();
        let v: Value = serde_json::from_str(&text).unwrap();
        let m = Model::load(&path).unwrap();
        let p = &m.nominal;
        let gain = m.closed_loop(p).unwrap().gain;
        let k = gain.unwrap_or_else(|| DMatrix::zeros(m.inputs.len(), m.states.len()));
        let want = [
            ("A", m.a.eval(p)),
            ("B", m.b.eval(p)),
            ("E", m.e.eval(p)),
            ("C", m.c.eval(p)),
            ("D", m.d.eval(p)),
            ("K", k),
        ];
        let file = path.display();
        for (key, w) in &want {
            let got = matrix_from_text(&text, key);
            // An n × 0 matrix prints as n empty rows, a 0 × n one as [].
            if w.nrows() > 0 && w.ncols() == 0 {
                assert!(got.iter().all(|r| r.is_empty()), "{file} {key}");
                continue;
            }
            assert_bits(&format!("{file} {key}"), &got, w);
        }
        assert_eq!(v["model"], m.name.as_str());
        assert_eq!(v["states"], serde_json::json!(m.states));
        assert_eq!(v["inputs"], serde_json::json!(m.inputs));
        assert_eq!(v["noises"], serde_json::json!(m.noises));
        assert_eq!(v["outputs"], serde_json::json!(m.outputs));
        let params = v["parameters"].as_object().unwrap();
        assert_eq!(params.len(), m.param_names.len(), "{file}");
        for (name, value) in m.param_names.iter().zip(p) {
            assert_eq!(params[name].as_f64(), Some(*value), "{file} {name}");
        }
        n += 1;
    }
    assert!(n >= 7, "only {n} shipped models found");
}

/// The exported LQR gain is python-control's `lqr` (with the cross term of
/// the output weights), and A + BK has python-control's eigenvalues.
#[test]
fn exported_gain_is_python_controls() {
    let reference: Value = serde_json::from_str(
        &fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/model_reference.json"),
        )
        .unwrap(),
    )
    .unwrap();
    let case = reference["models"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["file"] == "sweeps/models/quarter-car-lqr.toml")
        .unwrap();
    let o = export(&[
        "--model",
        model_path("quarter-car-lqr.toml").to_str().unwrap(),
        "--format",
        "json",
    ]);
    let text = String::from_utf8(ok(&o).stdout.clone()).unwrap();
    let to_matrix =
        |r: Vec<Vec<f64>>| DMatrix::from_row_iterator(r.len(), r[0].len(), r.into_iter().flatten());
    let k = to_matrix(matrix_from_text(&text, "K"));
    let want: Vec<Vec<f64>> = serde_json::from_value(case["gains"].clone()).unwrap();
    let want = to_matrix(want);
    let err = (&k - &want).abs().max() / want.abs().max();
    assert!(
        err < 1e-8,
        "K {k} vs python-control {want} (relative {err:e})"
    );
    let a = to_matrix(matrix_from_text(&text, "A"));
    let b = to_matrix(matrix_from_text(&text, "B"));
    let mut ev: Vec<(f64, f64)> = (a + b * k)
        .complex_eigenvalues()
        .iter()
        .map(|z| (z.re, z.im))
        .collect();
    ev.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.total_cmp(&y.1)));
    let want: Vec<(f64, f64)> = serde_json::from_value(case["eigenvalues"].clone()).unwrap();
    let scale = want.iter().map(|z| z.0.hypot(z.1)).fold(0.0, f64::max);
    for (g, w) in ev.iter().zip(&want) {
        assert!(
            (g.0 - w.0).hypot(g.1 - w.1) <= 1e-9 * scale,
            "eigenvalue {g:?} vs python-control {w:?}"
        );
    }
}

/// `--set` moves the matrices (A[3][1] = −ks/ms exactly) and the gain is
/// the one `analyze --model --set --json` designs at the same values.
#[test]
fn set_moves_the_matrices_and_the_gain_is_analyzes() {
    let file = model_path("quarter-car-lqr.toml");
    let file = file.to_str().unwrap();
    let o = export(&["--model", file, "--set", "ks=20000", "--format", "json"]);
    let text = String::from_utf8(ok(&o).stdout.clone()).unwrap();
    let a = matrix_from_text(&text, "A");
    assert_eq!(a[2][0], -80.0, "-ks/ms at ks = 20000 N/m, ms = 250 kg");
    let v: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["parameters"]["ks"], 20000.0);
    let o = Command::new(BIN)
        .args(["analyze", "--model", file, "--set", "ks=20000", "--json"])
        .output()
        .unwrap();
    let report: Value = serde_json::from_slice(&ok(&o).stdout).unwrap();
    let gains: Vec<Vec<f64>> = serde_json::from_value(report["gains"].clone()).unwrap();
    let k = matrix_from_text(&text, "K");
    assert_eq!(k, gains, "export's K vs analyze's gains at ks = 20000");
    let nominal = export(&["--model", file, "--format", "json"]);
    let k0 = matrix_from_text(&String::from_utf8_lossy(&nominal.stdout), "K");
    assert_ne!(k0, k, "the gain is designed at the values set");
}

/// The npz is a real NumPy archive: numpy reads `<f8` C-order arrays equal,
/// bit for bit, to the JSON export, and the names as `<U` arrays.
#[test]
fn npz_reads_back_in_numpy() {
    let Some(python) = python_with_numpy() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    for (name, sets) in [
        ("quarter-car-lqr.toml", vec!["--set", "cs=1234.5"]),
        ("half-car.toml", vec![]),
        ("quarter-car.toml", vec![]),
    ] {
        let file = model_path(name);
        let (npz, json) = (dir.path().join("m.npz"), dir.path().join("m.json"));
        for (fmt, out) in [("npz", &npz), ("json", &json)] {
            let mut args = vec!["--model", file.to_str().unwrap(), "--format", fmt];
            args.extend(&sets);
            args.extend(["--out", out.to_str().unwrap()]);
            ok(&export(&args));
        }
        let o = Command::new(&python)
            .args([
                "-c",
                NUMPY_CHECK,
                npz.to_str().unwrap(),
                json.to_str().unwrap(),
            ])
            .output()
            .unwrap();
        assert!(
            o.status.success() && String::from_utf8_lossy(&o.stdout).contains("npz ok"),
            "{name}: numpy check failed\n{}\n{}",
            String::from_utf8_lossy(&o.stdout),
            stderr(&o)
        );
    }
}

/// numpy's view of the npz against Python's (correctly rounded) JSON reader.
const NUMPY_CHECK: &str = r#"
import json, sys
import numpy as np
z = np.load(sys.argv[1])           # allow_pickle=False: no object arrays
j = json.load(open(sys.argv[2]))
n = len(j["states"])
for k in "ABECDK":
    a = z[k]
    assert a.dtype == np.dtype("<f8") and a.flags["C_CONTIGUOUS"], (k, a.dtype)
    rows = len(j["states"] if k in "ABE" else j["outputs"] if k in "CD" else j["inputs"])
    cols = len(j["states"] if k in "ACK" else j["inputs"] if k in "BD" else j["noises"])
    assert a.shape == (rows, cols), (k, a.shape, rows, cols)
    want = np.array(j[k], dtype="<f8").reshape(rows, cols)
    assert a.tobytes() == want.tobytes(), (k, a, want)
for k in ["states", "inputs", "noises", "outputs", "output_units"]:
    assert z[k].dtype.kind == "U" and list(z[k]) == j[k], (k, z[k], j[k])
assert str(z["model"]) == j["model"] and z["model"].shape == ()
names = list(z["parameter_names"])
assert sorted(names) == sorted(j["parameters"]), names
vals = z["parameter_values"]
assert vals.dtype == np.dtype("<f8")
assert all(vals[i] == j["parameters"][n] for i, n in enumerate(names))
print("npz ok")
"#;

/// A Python that imports numpy (`RIDESWEEP_PYTHON`, the venv at
/// /tmp/pyv, or `python3`), or None with a SKIPPED line saying why.
fn python_with_numpy() -> Option<String> {
    let mut tried = vec![];
    let candidates = std::env::var("RIDESWEEP_PYTHON")
        .into_iter()
        .chain(["/tmp/pyv/bin/python".into(), "python3".into()]);
    for py in candidates {
        let o = Command::new(&py).args(["-c", "import numpy"]).output();
        match o {
            Ok(o) if o.status.success() => return Some(py),
            Ok(_) => tried.push(format!("{py}: no numpy")),
            Err(e) => tried.push(format!("{py}: {e}")),
        }
    }
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr(),
        "SKIPPED npz_reads_back_in_numpy: no Python with numpy ({}); set RIDESWEEP_PYTHON",
        tried.join("; ")
    );
    None
}

/// Bad input exits 2, names what to fix, and leaves no file, temporary or
/// final, where it was asked to write (an existing file is kept as it was).
#[test]
fn refusals_exit_2_and_leave_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("kept.json");
    fs::write(&out, "before").unwrap();
    let file = model_path("quarter-car.toml");
    let file = file.to_str().unwrap();
    let out_s = out.to_str().unwrap();
    let cases: [(&[&str], &str); 5] = [
        (
            &["--set", "kz=1", "--format", "json", "--out", out_s],
            "ms, mu, ks",
        ),
        (
            &["--set", "ks=abc", "--format", "json", "--out", out_s],
            "not a finite number",
        ),
        (
            &["--set", "V=-1", "--format", "npz", "--out", out_s],
            "`E[2][1]` is NaN",
        ),
        (
            &["--set", "ms=0", "--format", "json", "--out", out_s],
            "`A[3][1]` is -inf",
        ),
        (&["--format", "npz"], "give --out PATH"),
    ];
    for (args, says) in cases {
        let mut all = vec!["--model", file];
        all.extend(args);
        let err = exits(&export(&all), 2);
        assert!(err.contains(says), "{args:?}: {err}");
    }
    assert_eq!(fs::read_to_string(&out).unwrap(), "before");
    let missing = dir.path().join("no/such/folder/m.npz");
    let err = exits(
        &export(&[
            "--model",
            file,
            "--format",
            "npz",
            "--out",
            missing.to_str().unwrap(),
        ]),
        2,
    );
    assert!(err.contains("--out") && err.contains("writable"), "{err}");
    let err = exits(
        &export(&[
            "--model",
            file,
            "--format",
            "json",
            "--out",
            dir.path().to_str().unwrap(),
        ]),
        2,
    );
    assert!(err.contains("is a directory"), "{err}");
    ok(&export(&[
        "--model", file, "--format", "json", "--out", out_s,
    ]));
    assert!(fs::read_to_string(&out).unwrap().contains("\"A\""));
    let names: Vec<String> = fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        vec!["kept.json".to_string()],
        "only the export is left"
    );
}
