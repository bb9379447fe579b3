//! `ridesweep._native`: the library's calls for the Python package
//! (`python/ridesweep/__init__.py` wraps them with numpy and docstrings).
//! Results cross the boundary as the commands' JSON text, built by the same
//! library functions the binary prints (`ridesweep::lti::report`,
//! `ridesweep::robust::report`), so the package and the CLI cannot drift.
//!
//! Every call releases the GIL while Rust computes, catches any panic
//! (a bug) as a `RuntimeError`, and turns the library's error kind into the
//! package's exception: bad input → `InputError` (a `ValueError`), numerical
//! failure → `NumericalError` (an `ArithmeticError`), device →
//! `DeviceError` (a `RuntimeError`), Ctrl-C → `KeyboardInterrupt`, with the
//! message the CLI prints after `error:`.
use std::panic::{catch_unwind, AssertUnwindSafe};

use pyo3::create_exception;
use pyo3::exceptions::{
    PyArithmeticError, PyKeyboardInterrupt, PyOSError, PyRuntimeError, PyValueError,
};
use pyo3::prelude::*;

use ridesweep::error::{Error, ErrorKind};

mod commands;
mod model;

create_exception!(
    _native,
    InputError,
    PyValueError,
    "A model file, sweep file or option is refused; the message names the file, line and entry to fix."
);
create_exception!(
    _native,
    NumericalError,
    PyArithmeticError,
    "A numerical failure: no convergence, no stabilising solution, an unstable design where a stable one is needed."
);
create_exception!(
    _native,
    DeviceError,
    PyRuntimeError,
    "The GPU (or its driver) failed or cannot do what was asked."
);

/// The library's error as the package's exception, with the CLI's message.
pub(crate) fn py_err(e: Error) -> PyErr {
    let msg = e.to_string();
    match e.kind() {
        ErrorKind::BadInput => InputError::new_err(msg),
        ErrorKind::Numerical => NumericalError::new_err(msg),
        ErrorKind::Device => DeviceError::new_err(msg),
        ErrorKind::Interrupted => PyKeyboardInterrupt::new_err(msg),
        ErrorKind::Io => PyOSError::new_err(msg),
        ErrorKind::Other => PyRuntimeError::new_err(msg),
    }
}

/// A bad argument found by the binding itself.
pub(crate) fn bad_input(msg: String) -> Error {
    Error::bad_input(anyhow::anyhow!(msg))
}

/// Run `f` without the GIL, a panic caught as an internal error.
pub(crate) fn compute<T: Send>(
    py: Python<'_>,
    f: impl FnOnce() -> Result<T, Error> + Send,
) -> PyResult<T> {
    py.detach(|| catch_unwind(AssertUnwindSafe(f)).unwrap_or_else(|panic| Err(panic_error(panic))))
        .map_err(py_err)
}

/// A caught panic as an error of kind Other (it is a bug: please report it).
pub(crate) fn panic_error(panic: Box<dyn std::any::Any + Send>) -> Error {
    let what = panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into());
    Error::other(anyhow::anyhow!(
        "internal error in ridesweep (a bug, please report it): {what}"
    ))
}

/// A JSON value as text for the Python side.
pub(crate) fn json_text(v: &serde_json::Value) -> String {
    serde_json::to_string(v).expect("JSON values serialise")
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // Before any of ridesweep's threads: Mesa's XDG_RUNTIME_DIR warning.
    ridesweep::eval::gpu::device::provide_runtime_dir();
    let py = m.py();
    m.add("InputError", py.get_type::<InputError>())?;
    m.add("NumericalError", py.get_type::<NumericalError>())?;
    m.add("DeviceError", py.get_type::<DeviceError>())?;
    m.add_class::<model::NativeModel>()?;
    m.add_function(wrap_pyfunction!(commands::sweep, m)?)?;
    m.add_function(wrap_pyfunction!(commands::certify, m)?)?;
    m.add_function(wrap_pyfunction!(commands::worst_case, m)?)?;
    m.add_function(wrap_pyfunction!(commands::design_robust, m)?)?;
    m.add_function(wrap_pyfunction!(commands::sweep_toml, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
