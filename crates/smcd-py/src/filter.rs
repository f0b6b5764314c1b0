//! `smcd.SmcdFilter`: the particle filter over dropout masks.

use numpy::PyArrayDyn;
use pyo3::prelude::*;
use smcd_core::{FilterConfig, PredictMode, SigmaObs, SmcdFilter, StepReport};

use crate::arrays::{self, Accept, exact, output, shape_error, vector_or_batch};
use crate::errors::{CoreResultExt, Kind, err, map_error};
use crate::model::PyMaskedMlp;

/// What one `SmcdFilter.step` did.
#[pyclass(name = "StepReport", module = "smcd._smcd", frozen, get_all)]
#[derive(Debug, Clone, Copy)]
pub struct PyStepReport {
    /// Effective sample size `1 / sum(w**2)` after weighting, before resampling.
    ess: f64,
    /// `log p(z_t | z_1..z_{t-1})` estimated by this step.
    log_evidence_increment: f64,
    /// The largest particle log-likelihood (very negative: every particle fits badly).
    max_log_likelihood: f64,
    /// Whether the particles were resampled.
    resampled: bool,
}

impl From<StepReport> for PyStepReport {
    fn from(r: StepReport) -> Self {
        PyStepReport {
            ess: r.ess,
            log_evidence_increment: r.log_evidence_increment,
            max_log_likelihood: r.max_log_likelihood,
            resampled: r.resampled,
        }
    }
}

#[pymethods]
impl PyStepReport {
    fn __repr__(&self) -> String {
        format!(
            "StepReport(ess={}, log_evidence_increment={}, max_log_likelihood={}, resampled={})",
            self.ess,
            self.log_evidence_increment,
            self.max_log_likelihood,
            if self.resampled { "True" } else { "False" }
        )
    }
}

/// `sigma_obs`: one σ for every output, or one per output.
#[derive(Debug, Clone, FromPyObject)]
pub(crate) enum SigmaArg {
    Scalar(f64),
    PerOutput(Vec<f64>),
}

impl From<SigmaArg> for SigmaObs {
    fn from(s: SigmaArg) -> Self {
        match s {
            SigmaArg::Scalar(v) => SigmaObs::Scalar(v),
            SigmaArg::PerOutput(v) => SigmaObs::PerOutput(v),
        }
    }
}

/// A bootstrap particle filter over the dropout masks of a `MaskedMlp`.
///
/// Each `step(x, z)` flips every mask bit with probability `flip_prob`, weights each
/// particle by the Gaussian likelihood `N(z; f(x; m_i), sigma_obs**2)`, updates the MMSE
/// mask and resamples when the ESS falls below `ess_threshold * n_particles`. A step that
/// raises (wrong shape, NaN) leaves the filter exactly as it was. Every call that computes
/// releases the GIL; the filter is not shared between threads while it does (a second
/// thread calling into the same filter meanwhile gets a RuntimeError).
#[pyclass(name = "SmcdFilter", module = "smcd._smcd")]
#[derive(Debug)]
pub struct PySmcdFilter {
    inner: SmcdFilter,
}

impl PySmcdFilter {
    fn n_in(&self) -> usize {
        self.inner.model().n_in()
    }
    fn n_out(&self) -> usize {
        self.inner.model().n_out()
    }
}

#[pymethods]
impl PySmcdFilter {
    #[new]
    #[pyo3(signature = (
        model, *, n_particles = 100, flip_prob = 0.01, sigma_obs = SigmaArg::Scalar(0.05),
        seed = 0, resampling = "systematic", ess_threshold = 1.0, init = "prior",
        precision = "f32"
    ))]
    #[pyo3(
        text_signature = "(model, *, n_particles=100, flip_prob=0.01, sigma_obs=0.05, seed=0, resampling='systematic', ess_threshold=1.0, init='prior', precision='f32')"
    )]
    #[allow(clippy::too_many_arguments)]
    fn new(
        model: &PyMaskedMlp,
        n_particles: usize,
        flip_prob: f64,
        sigma_obs: SigmaArg,
        seed: u64,
        resampling: &str,
        ess_threshold: f64,
        init: &str,
        precision: &str,
    ) -> PyResult<Self> {
        let config = FilterConfig {
            n_particles,
            flip_prob,
            sigma_obs: sigma_obs.into(),
            resampling: resampling.parse().py()?,
            ess_threshold,
            seed,
            init: init.parse().py()?,
            precision: precision.parse().py()?,
        };
        let inner = SmcdFilter::new(std::sync::Arc::clone(&model.inner), config).py()?;
        Ok(PySmcdFilter { inner })
    }

    /// One filter step on input `x` `(n_in,)` and observation `z` `(n_out,)`.
    fn step(
        &mut self,
        py: Python<'_>,
        x: &Bound<'_, PyAny>,
        z: &Bound<'_, PyAny>,
    ) -> PyResult<PyStepReport> {
        let x = arrays::input(x, "x", Accept::Numbers)?;
        let z = arrays::input(z, "z", Accept::Numbers)?;
        exact(&x, "x", &[self.n_in()])?;
        exact(&z, "z", &[self.n_out()])?;
        let filter = &mut self.inner;
        let report = py.detach(|| filter.step(&x.data, &z.data)).py()?;
        Ok(report.into())
    }

    /// `step` under the name the adapters share (`EvalAdapter`, `GdAdapter`).
    fn observe(
        &mut self,
        py: Python<'_>,
        x: &Bound<'_, PyAny>,
        z: &Bound<'_, PyAny>,
    ) -> PyResult<PyStepReport> {
        self.step(py, x, z)
    }

    /// Step over a sequence: `xs` `(T, n_in)`, `zs` `(T, n_out)`, in one call. Returns
    /// the ESS of every step `(T,)`. A run is atomic (the core's `SmcdFilter::run`): bad
    /// input is found before the first step, and if a step fails on its likelihoods the
    /// filter is put back as it was before the run.
    fn run<'py>(
        &mut self,
        py: Python<'py>,
        xs: &Bound<'py, PyAny>,
        zs: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let (n_in, n_out) = (self.n_in(), self.n_out());
        let xs = arrays::input(xs, "xs", Accept::Numbers)?;
        let zs = arrays::input(zs, "zs", Accept::Numbers)?;
        let t = match xs.shape[..] {
            [t, n] if n == n_in => t,
            _ => return Err(shape_error("xs", &format!("(T, {n_in})"), &xs.shape)),
        };
        exact(&zs, "zs", &[t, n_out])?;
        let filter = &mut self.inner;
        let (ess, failure) = py.detach(|| {
            let mut ess = Vec::with_capacity(t);
            let result = filter.run(&xs.data, &zs.data, |_, r| ess.push(r.ess));
            (ess, result.err())
        });
        if let Some(e) = failure {
            let reached = ess.len();
            let py_err = map_error(e, crate::errors::Origin::Call);
            if reached == 0 {
                return Err(py_err);
            }
            let message = format!(
                "run undone: step {reached} of {t} failed, so none of its steps was applied: {}",
                py_err.value(py)
            );
            return Err(PyErr::from_type(py_err.get_type(py), message));
        }
        Ok(output(py, ess, &[t]))
    }

    /// Predict at `x` `(n_in,)` → `(n_out,)`, or `(B, n_in)` → `(B, n_out)`, under the
    /// MMSE mask (`"mmse"`), the MMSE mask rounded to {0, 1} (`"binarized"`) or as the
    /// weighted mean of the particles' predictions (`"mixture"`).
    #[pyo3(signature = (x, mode = "mmse"))]
    fn predict<'py>(
        &mut self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        mode: &str,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let mode: PredictMode = mode.parse().py()?;
        let (n_in, n_out) = (self.n_in(), self.n_out());
        let x = arrays::input(x, "x", Accept::Numbers)?;
        let (batch, batched) = vector_or_batch(&x, "x", n_in)?;
        let filter = &mut self.inner;
        let y = py
            .detach(|| -> smcd_core::Result<Vec<f32>> {
                let mut y = vec![0.0; batch * n_out];
                for (xb, yb) in x.data.chunks_exact(n_in).zip(y.chunks_exact_mut(n_out)) {
                    filter.predict_into(xb, mode, yb)?;
                }
                Ok(y)
            })
            .py()?;
        let shape = if batched {
            vec![batch, n_out]
        } else {
            vec![n_out]
        };
        Ok(output(py, y, &shape))
    }

    /// Every particle's prediction at `x` `(n_in,)`: `(n_particles, n_out)`.
    fn predict_particles<'py>(
        &mut self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let (n, n_out) = (self.inner.n_particles(), self.n_out());
        let x = arrays::input(x, "x", Accept::Numbers)?;
        exact(&x, "x", &[self.n_in()])?;
        let filter = &mut self.inner;
        let y = py
            .detach(|| -> smcd_core::Result<Vec<f32>> {
                let mut y = vec![0.0; n * n_out];
                filter.predict_particles_into(&x.data, &mut y)?;
                Ok(y)
            })
            .py()?;
        Ok(output(py, y, &[n, n_out]))
    }

    /// The input Jacobian under the MMSE mask: `(n_in,)` → `(n_out, n_in)`,
    /// `(B, n_in)` → `(B, n_out, n_in)`.
    fn jacobian<'py>(
        &mut self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let (n_in, n_out) = (self.n_in(), self.n_out());
        let x = arrays::input(x, "x", Accept::Numbers)?;
        let filter = &mut self.inner;
        arrays::map_rows(py, &x, n_in, &[n_out, n_in], |_, xb, jb| {
            filter.jacobian_into(xb, jb)
        })
    }

    /// The MMSE mask `sum_i w_i m_i` of the last step's weighting, `(mask_dim,)` float32.
    fn mmse_mask<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<f32>> {
        let m = self.inner.mmse_mask();
        output(py, m.to_vec(), &[m.len()])
    }

    /// Every particle's mask, `(n_particles, mask_dim)` bool (a copy).
    #[getter]
    fn masks<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<bool>>> {
        let (n, d) = (self.inner.n_particles(), self.inner.mask_dim());
        let mut bytes = vec![0u8; n * d];
        self.inner.masks_to_bytes(&mut bytes).py()?;
        Ok(output(
            py,
            bytes.into_iter().map(|b| b != 0).collect(),
            &[n, d],
        ))
    }

    /// Replace every particle's mask with `masks` `(n_particles, mask_dim)` of 0/1 (bool,
    /// integer or float); the weights become uniform.
    fn set_masks(&mut self, masks: &Bound<'_, PyAny>) -> PyResult<()> {
        let (n, d) = (self.inner.n_particles(), self.inner.mask_dim());
        let m = arrays::input(masks, "masks", Accept::NumbersAndBools)?;
        exact(&m, "masks", &[n, d])?;
        if let Some(i) = m.data.iter().position(|&v| v != 0.0 && v != 1.0) {
            return Err(err(
                Kind::InvalidParameter,
                format!(
                    "masks: entries must be 0 or 1, got {} at [{}, {}]",
                    m.data[i],
                    i / d,
                    i % d
                ),
            ));
        }
        let bytes: Vec<u8> = m.data.iter().map(|&v| u8::from(v == 1.0)).collect();
        self.inner.set_masks(&bytes).py()
    }

    /// Normalised particle weights, `(n_particles,)` float64.
    #[getter]
    fn weights<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<f64>> {
        let w = self.inner.weights();
        output(py, w.to_vec(), &[w.len()])
    }
    /// Normalised log-weights (`logsumexp == 0`), `(n_particles,)` float64.
    #[getter]
    fn log_weights<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<f64>> {
        let w = self.inner.log_weights();
        output(py, w.to_vec(), &[w.len()])
    }
    /// Effective sample size of the last weighting (`n_particles` before the first step).
    #[getter]
    fn ess(&self) -> f64 {
        self.inner.ess()
    }
    /// Accumulated log evidence `log p(z_1..z_t)`.
    #[getter]
    fn log_evidence(&self) -> f64 {
        self.inner.log_evidence()
    }
    /// Number of particles.
    #[getter]
    fn n_particles(&self) -> usize {
        self.inner.n_particles()
    }
    /// Mask dimension `D`.
    #[getter]
    fn mask_dim(&self) -> usize {
        self.inner.mask_dim()
    }
    /// Steps taken so far.
    #[getter]
    fn steps(&self) -> u64 {
        self.inner.steps()
    }
    /// The model the filter adapts.
    #[getter]
    fn model(&self) -> PyMaskedMlp {
        PyMaskedMlp {
            inner: std::sync::Arc::clone(self.inner.model()),
        }
    }
    /// Bit-flip probability per step (settable).
    #[getter]
    fn flip_prob(&self) -> f64 {
        self.inner.config().flip_prob
    }
    #[setter]
    fn set_flip_prob(&mut self, value: f64) -> PyResult<()> {
        self.inner.set_flip_prob(value).py()
    }
    /// Observation noise: a float, or a list with one σ per output (settable).
    #[getter]
    fn sigma_obs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        match &self.inner.config().sigma_obs {
            SigmaObs::Scalar(s) => Ok(s.into_pyobject(py)?.into_any()),
            SigmaObs::PerOutput(v) => Ok(v.into_pyobject(py)?.into_any()),
        }
    }
    #[setter]
    fn set_sigma_obs(&mut self, value: SigmaArg) -> PyResult<()> {
        self.inner.set_sigma_obs(value.into()).py()
    }
    /// The resampling scheme.
    #[getter]
    fn resampling(&self) -> &'static str {
        self.inner.config().resampling.name()
    }
    /// Resample when ESS < `ess_threshold * n_particles`.
    #[getter]
    fn ess_threshold(&self) -> f64 {
        self.inner.config().ess_threshold
    }
    /// The seed of every random stream.
    #[getter]
    fn seed(&self) -> u64 {
        self.inner.config().seed
    }

    fn __repr__(&self) -> String {
        let c = self.inner.config();
        let sigma = match &c.sigma_obs {
            SigmaObs::Scalar(s) => format!("{s}"),
            SigmaObs::PerOutput(v) => format!("{v:?}"),
        };
        format!(
            "SmcdFilter(n_particles={}, mask_dim={}, flip_prob={}, sigma_obs={sigma}, resampling={:?}, ess_threshold={}, steps={})",
            c.n_particles,
            self.inner.mask_dim(),
            c.flip_prob,
            c.resampling.name(),
            c.ess_threshold,
            self.inner.steps()
        )
    }
}
