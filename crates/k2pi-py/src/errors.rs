//! The one place where core errors become Python exceptions (an exhaustive match).
//!
//! Caller mistakes (`Shape`, `OutOfRange`, `UnknownKey`, `Parse`, `NonFinite`, `Empty`,
//! `Time`, `Invalid`) become `k2pi.InvalidInputError`, which is both a `k2pi.K2piError`
//! and a `ValueError`; numerical failures become `k2pi.NumericalError`. The classes are
//! defined in Python (`python/k2pi/errors.py`) so that they can have two bases.

use k2pi_core::K2piError;
use pyo3::PyErr;

pyo3::import_exception!(k2pi.errors, InvalidInputError);
pyo3::import_exception!(k2pi.errors, NumericalError);

/// Converts a core error into the matching Python exception.
pub fn to_py_err(err: K2piError) -> PyErr {
    let message = err.to_string();
    match err {
        K2piError::Shape { .. }
        | K2piError::OutOfRange { .. }
        | K2piError::UnknownKey { .. }
        | K2piError::Parse { .. }
        | K2piError::NonFinite { .. }
        | K2piError::Empty { .. }
        | K2piError::Time { .. }
        | K2piError::Invalid { .. } => InvalidInputError::new_err(message),
        K2piError::Numerical { .. } => NumericalError::new_err(message),
    }
}

/// `.map_err(to_py_err)` in one word.
pub trait IntoPyResult<T> {
    fn py(self) -> pyo3::PyResult<T>;
}

impl<T> IntoPyResult<T> for Result<T, K2piError> {
    fn py(self) -> pyo3::PyResult<T> {
        self.map_err(to_py_err)
    }
}
