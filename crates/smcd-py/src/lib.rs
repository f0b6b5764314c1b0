//! # smcd-py
//!
//! The Python extension module `smcd._smcd` behind `import smcd`: [`MaskedMlp`] and
//! [`SmcdFilter`] of `smcd-core` (and the VRNN of the latent-variable baseline) with numpy
//! in and out. The binding is thin: it converts
//! arguments (copying numpy input once into owned `f32` buffers), releases the GIL around
//! every computation (`Python::detach`), and maps `smcd_core::Error` to one exception tree
//! (module `errors`). Everything else lives in `smcd-core`.
//!
//! Build it with maturin from the repository root (`pip install .`, or
//! `maturin develop --release`); `pyproject.toml` names the module and the Python sources in
//! `python/smcd/`. The crate is not a default workspace member, so a plain `cargo build`
//! does not need Python; `cargo test --workspace` links libpython as usual.
//!
//! [`MaskedMlp`]: smcd_core::MaskedMlp
//! [`SmcdFilter`]: smcd_core::SmcdFilter
#![forbid(unsafe_code)]

mod adapters;
mod ant;
mod arrays;
mod drone;
mod errors;
mod filter;
mod model;
mod sweep;
mod training;
mod two_link;
mod vrnn;

use pyo3::prelude::*;

/// Sequential Monte Carlo Dropout: the compiled core of the `smcd` package.
#[pymodule(name = "_smcd")]
fn smcd_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<model::PyMaskedMlp>()?;
    m.add_class::<filter::PySmcdFilter>()?;
    m.add_class::<filter::PyStepReport>()?;
    m.add_class::<adapters::PyEvalAdapter>()?;
    m.add_class::<adapters::PyGdAdapter>()?;
    m.add_class::<training::PyTrainReport>()?;
    m.add_function(wrap_pyfunction!(training::init_mlp, m)?)?;
    m.add_function(wrap_pyfunction!(training::train_multitask, m)?)?;
    m.add_function(wrap_pyfunction!(training::train_reptile, m)?)?;
    m.add_function(wrap_pyfunction!(training::evaluate_mse, m)?)?;
    m.add_class::<vrnn::PyVrnn>()?;
    m.add_class::<vrnn::PyVrnnTrainReport>()?;
    m.add_class::<vrnn::PyVrnnAdapter>()?;
    m.add_function(wrap_pyfunction!(vrnn::train_vrnn_py, m)?)?;
    m.add_function(wrap_pyfunction!(vrnn::evaluate_vrnn_py, m)?)?;
    two_link::register(m)?;
    ant::register(m)?;
    drone::register(m)?;
    sweep::register(m)?;
    errors::register(m)?;
    Ok(())
}
