//! `k2pi._core`: the PyO3 bindings of `k2pi-core`. One file per core module; no
//! algorithm lives here: convert arguments, release the interpreter around the core
//! call, map the error (`errors.rs`).

use pyo3::prelude::*;

mod config;
mod errors;
mod sim;
mod imaging;
mod slam;
mod range;
mod image_stage;
mod mosaic;

#[pymodule(name = "_core")]
fn k2pi_core_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    config::register(m)?;
    sim::register(m)?;
    imaging::register(m)?;
    slam::register(m)?;
    range::register(m)?;
    image_stage::register(m)?;
    mosaic::register(m)?;
    Ok(())
}
