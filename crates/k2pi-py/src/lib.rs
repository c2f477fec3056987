//! `k2pi._core`: the PyO3 bindings of `k2pi-core`. One file per core module; no
//! algorithm lives here: convert arguments, release the interpreter around the core
//! call, map the error (`errors.rs`).
// The Python-facing signatures return tuples of numpy arrays: spelled out, they say what
// Python receives.
#![allow(clippy::type_complexity)]

use pyo3::prelude::*;

mod config;
mod errors;
mod sim;
mod imaging;
mod slam;
mod range;
mod image_stage;
mod mosaic;

/// The SIMD level the core's dispatched kernels run at on this thread: "baseline", "v3"
/// (AVX2+FMA) or "v4" (AVX-512); the detected level capped by `K2PI_SIMD`. Results are the
/// same bits on every level.
#[pyfunction]
fn simd_level() -> &'static str {
    k2pi_core::simd::current_level().name()
}

/// The best SIMD level this CPU supports.
#[pyfunction]
fn simd_detected() -> &'static str {
    k2pi_core::simd::SimdLevel::detected().name()
}

/// Why `K2PI_SIMD` was ignored (a value that is not baseline, v3 or v4), or None.
#[pyfunction]
fn simd_env_error() -> Option<&'static str> {
    k2pi_core::simd::process_cap_error()
}

#[pymodule(name = "_core")]
fn k2pi_core_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(simd_level, m)?)?;
    m.add_function(wrap_pyfunction!(simd_detected, m)?)?;
    m.add_function(wrap_pyfunction!(simd_env_error, m)?)?;
    config::register(m)?;
    sim::register(m)?;
    imaging::register(m)?;
    slam::register(m)?;
    range::register(m)?;
    image_stage::register(m)?;
    mosaic::register(m)?;
    Ok(())
}
