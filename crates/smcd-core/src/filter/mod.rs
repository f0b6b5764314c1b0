//! The SMCD particle filter over dropout masks.
//!
//! A step is five stages, each in its own module of `src/filter/`: `transition.rs` flips
//! mask bits, the engine (`src/engine/`) evaluates every particle's network at the
//! input, `weighting.rs` scores each prediction against the observation and normalises
//! the weights, `estimates.rs` takes the weighted means, and the particles are resampled
//! (`particles.rs`, [`crate::resample`]). The first three run chunk by chunk, one team
//! item per chunk, so a chunk's masks stay in cache from its flips to its scores. The
//! design is described in `docs/architecture.md`.

mod config;
mod estimates;
mod particles;
mod transition;
mod weighting;

use std::sync::Arc;

pub use crate::engine::CHUNK;
pub use config::{FilterConfig, MaskInit, PredictMode, SigmaObs, StepPhases, StepReport};

use crate::engine::{Engine, Evaluation, Families, PhaseClock, Population};
use crate::error::{Error, Result, check_finite_f32, check_len, shape};
use crate::mlp::{Mask, MaskedMlp, Workspace};
use crate::plan::Precision;
use crate::rng::{Domain, Rng};
use crate::team::{Team, Threads, chunks_mut, for_each_chunk_mut, run_team};
use config::check_flip_prob;
use estimates::{
    Estimates, family_mask_mean, mixture_in_items, weighted_mask_mean, weighted_prediction,
};
use particles::{CurrentChunk, MaskSet, Particles, bit};
use transition::{ChunkFlips, ChunkLog, FlipLog, FlipProb, StepChunk};
use weighting::{Largest, ObsNoise, Weighting};

/// A bootstrap particle filter over the dropout masks of a [`MaskedMlp`].
///
/// Each step flips every mask bit with probability `q`, weights each particle by the
/// Gaussian likelihood of the observation under its masked network, updates the
/// estimates (MMSE mask, mixture prediction, ESS, log evidence) and resamples when the
/// ESS falls below `τN`. Steps are deterministic functions of `(seed, step index)`,
/// bit-identical for any number of threads, and allocate nothing once the filter exists.
///
/// With a model that carries a [`Standardization`](crate::Standardization), inputs,
/// observations and predictions are in raw units, and the likelihood is computed in
/// standardised target units: `sigma_obs` is then a standard deviation of the
/// standardised targets (see [`crate::standardize`]).
#[derive(Debug)]
pub struct SmcdFilter {
    model: Arc<MaskedMlp>,
    config: FilterConfig,
    noise: ObsNoise,
    particles: Particles,
    estimates: Estimates,
    step: StepBuffers,
    engine: Engine,
    predict: PredictBuffers,
    /// The state before the current [`SmcdFilter::run`], to restore on an error
    /// (allocated by the first run of more than one step).
    run_start: Option<Box<RunStart>>,
    /// The input and observation in the network's units, for a model with a
    /// standardisation.
    network_io: NetworkIo,
    /// Whether steps record their [`StepPhases`].
    phase_timing: bool,
    /// The last step's phases, when recorded.
    phases: Option<StepPhases>,
}

/// An input and an observation standardised as the model's network expects.
#[derive(Debug, Default)]
struct NetworkIo {
    x: Vec<f32>,
    z: Vec<f32>,
}

/// Scratch of one step, overwritten by the next.
#[derive(Debug)]
struct StepBuffers {
    /// The particles after the transition (the ones the step weights); after the step,
    /// the masks it replaced.
    weighted: MaskSet,
    new_log_weights: Vec<f64>,
    /// Every particle's prediction, `N × n_out`, of the last prediction or step in
    /// progress (a step's own are then swapped into the estimates).
    predictions: Vec<f32>,
    ancestors: Vec<usize>,
    flips: FlipLog,
    /// Per chunk, its largest log-likelihood and new log-weight.
    largest: Vec<Largest>,
    /// The four accumulators of [`family_mask_mean`].
    mean_acc: Vec<f64>,
}

/// Buffers of the predictions and Jacobians under the MMSE mask.
#[derive(Debug, Default)]
struct PredictBuffers {
    ws: Workspace,
    binarized: Vec<f32>,
}

/// What a run restores on an error.
#[derive(Debug)]
struct RunStart {
    particles: Particles,
    estimates: Estimates,
}

/// Why `model`'s particles cannot run in bf16 on this CPU, if they cannot.
fn check_bf16(model: &MaskedMlp) -> Result<()> {
    Precision::check_bf16_available()?;
    if model.activation() != crate::Activation::Relu {
        return Err(Error::InvalidArgument {
            name: "precision",
            reason: format!("bf16 runs ReLU networks, not {:?}", model.activation()),
        });
    }
    Ok(())
}

impl SmcdFilter {
    /// A filter for `model` with `config`; particles start as `config.init` says.
    pub fn new(model: impl Into<Arc<MaskedMlp>>, config: FilterConfig) -> Result<Self> {
        let model = model.into();
        config.validate(model.n_out())?;
        if config.precision == Precision::Bf16 {
            check_bf16(&model)?;
        }
        let d = model.mask_dim();
        if d == 0 {
            return Err(Error::EmptyMaskLayout);
        }
        let (n, n_out) = (config.n_particles, model.n_out());
        let keep = 1.0 - f64::from(model.dropout());
        let particles = Particles::new(n, d, config.init, keep, config.seed);
        let words_per = particles.masks.words_per();
        let chunks = n.div_ceil(CHUNK);
        let mut f = SmcdFilter {
            noise: ObsNoise::new(&config.sigma_obs, n_out),
            particles,
            estimates: Estimates::new(n, d, n_out),
            step: StepBuffers {
                weighted: MaskSet::new(n, words_per),
                new_log_weights: vec![0.0; n],
                predictions: vec![0.0; n * n_out],
                ancestors: vec![0; n],
                flips: FlipLog::new(chunks, d, config.flip_prob),
                largest: vec![Largest::NONE; chunks],
                mean_acc: vec![0.0; 4 * words_per * 64],
            },
            engine: Engine::new(&model, n, config.precision),
            predict: PredictBuffers {
                ws: Workspace::default(),
                binarized: vec![0.0; d],
            },
            run_start: None,
            network_io: NetworkIo {
                x: vec![0.0; model.n_in()],
                z: vec![0.0; n_out],
            },
            phase_timing: false,
            phases: None,
            model,
            config,
        };
        f.reset_to_uniform();
        Ok(f)
    }

    /// Uniform weights over the current masks, and their mean as the MMSE mask.
    fn reset_to_uniform(&mut self) {
        let n = self.config.n_particles;
        self.particles.reset_weights();
        self.estimates.step_weights.fill(1.0 / n as f64);
        self.estimates.ess = n as f64;
        let (p, d) = (&self.particles, self.model.mask_dim());
        weighted_mask_mean(
            Threads::Pool,
            &p.masks,
            &p.weights,
            d,
            &mut self.estimates.mmse,
            || {},
        );
    }

    /// The model the filter adapts.
    pub fn model(&self) -> &Arc<MaskedMlp> {
        &self.model
    }
    /// The configuration.
    pub fn config(&self) -> &FilterConfig {
        &self.config
    }
    /// Number of particles `N`.
    pub fn n_particles(&self) -> usize {
        self.config.n_particles
    }
    /// Mask dimension `D`.
    pub fn mask_dim(&self) -> usize {
        self.model.mask_dim()
    }
    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.particles.steps
    }
    /// Normalised weights of the current particles.
    pub fn weights(&self) -> &[f64] {
        &self.particles.weights
    }
    /// Normalised log-weights of the current particles (`log Σ exp = 0`).
    pub fn log_weights(&self) -> &[f64] {
        &self.particles.log_weights
    }
    /// Effective sample size of the last weighting (`N` before the first step).
    pub fn ess(&self) -> f64 {
        self.estimates.ess
    }
    /// Accumulated log evidence `log p(z_{1:t})`.
    pub fn log_evidence(&self) -> f64 {
        self.estimates.log_evidence
    }
    /// The MMSE mask: the weighted mean of the particle masks at the last step's
    /// weighting (before resampling); the particles' mean before the first step.
    pub fn mmse_mask(&self) -> &[f32] {
        &self.estimates.mmse
    }
    /// The weighted mean of the particles' predictions at the last step's input.
    pub fn mixture_prediction(&self) -> &[f32] {
        &self.estimates.mixture
    }
    /// Whether bit `i` of particle `n`'s mask is set.
    pub fn mask_bit(&self, n: usize, i: usize) -> bool {
        assert!(
            n < self.config.n_particles && i < self.mask_dim(),
            "mask_bit index out of range"
        );
        bit(self.particles.masks.particle(n), i)
    }
    /// Particle `n`'s packed mask words (bit `i` of the mask is bit `i % 64` of word
    /// `i / 64`).
    pub fn mask_words(&self, n: usize) -> &[u64] {
        self.particles.masks.particle(n)
    }
    /// Every particle's mask as `N × D` row-major 0/1 bytes.
    pub fn masks_to_bytes(&self, out: &mut [u8]) -> Result<()> {
        let d = self.mask_dim();
        check_len(
            "masks buffer length (n_particles * mask_dim)",
            self.config.n_particles * d,
            out.len(),
        )?;
        for (n, row) in out.chunks_exact_mut(d).enumerate() {
            let words = self.particles.masks.particle(n);
            for (i, v) in row.iter_mut().enumerate() {
                *v = u8::from(bit(words, i));
            }
        }
        Ok(())
    }

    /// The particles as the last step weighted them (after the transition, before
    /// resampling): particle `n`'s packed mask words.
    pub fn step_mask_words(&self, n: usize) -> &[u64] {
        // The step wrote its particles into the rows of what are now the current masks,
        // whether or not it resampled (a resampling only records the ancestors).
        self.particles.masks.row(n)
    }
    /// The last step's normalised weights (before resampling).
    pub fn step_weights(&self) -> &[f64] {
        &self.estimates.step_weights
    }
    /// The last step's per-particle predictions at its input, `N × n_out` row-major, in
    /// the network's units (standardised targets, for a model with a standardisation).
    pub fn step_predictions(&self) -> &[f32] {
        &self.estimates.step_predictions
    }
    /// When the last evaluation (a step's, or a mixture prediction's) started the
    /// particles from their families' bases, how many of those bases it evaluated in
    /// full: the others were corrected from a related family's at the bits where their
    /// masks differ. `None` when each particle was evaluated from its own mask.
    pub fn evaluated_family_bases(&self) -> Option<usize> {
        self.engine.evaluated_bases()
    }
    /// How many distinct ancestors the current particles have (`N` when none share one).
    pub fn n_families(&self) -> usize {
        self.particles.families.count()
    }

    /// Replace every particle's mask (warm start): `masks` is `N × D` row-major, nonzero
    /// meaning "unit kept". Weights become uniform and the MMSE mask their mean.
    pub fn set_masks(&mut self, masks: &[u8]) -> Result<()> {
        let d = self.mask_dim();
        check_len(
            "masks length (n_particles * mask_dim)",
            self.config.n_particles * d,
            masks.len(),
        )?;
        self.particles.masks.set_each(|n, words| {
            for (i, &v) in masks[n * d..(n + 1) * d].iter().enumerate() {
                if v != 0 {
                    words[i >> 6] |= 1 << (i & 63);
                }
            }
        });
        self.reset_to_uniform();
        Ok(())
    }

    /// Change the observation noise (validated; unchanged on error).
    pub fn set_sigma_obs(&mut self, sigma_obs: SigmaObs) -> Result<()> {
        let mut c = self.config.clone();
        c.sigma_obs = sigma_obs;
        c.validate(self.model.n_out())?;
        self.config = c;
        self.noise = ObsNoise::new(&self.config.sigma_obs, self.model.n_out());
        Ok(())
    }

    /// Change the flip probability (validated; unchanged on error).
    pub fn set_flip_prob(&mut self, flip_prob: f64) -> Result<()> {
        check_flip_prob(flip_prob)?;
        self.config.flip_prob = flip_prob;
        self.step.flips.ensure(self.model.mask_dim(), flip_prob);
        Ok(())
    }

    /// One filter step on input `x` (length `n_in`) and observation `z` (length `n_out`).
    ///
    /// On error (bad lengths, non-finite values, every likelihood non-finite) the filter
    /// is left exactly as it was.
    ///
    /// Called from outside a rayon pool (a plain thread, Python), the calling thread
    /// computes the step with one worker of the global pool helping; that worker keeps
    /// waiting for the next step for 2 ms, spinning, so a loop of steps hands over without
    /// sleeping on either side.
    ///
    /// # Examples
    ///
    /// ```
    /// use smcd_core::{Activation, FilterConfig, Layer, MaskSpec, MaskedMlp, SmcdFilter};
    ///
    /// # fn main() -> smcd_core::Result<()> {
    /// // 1 → 4 → 1, the mask on the hidden layer.
    /// let hidden = Layer::new(vec![1.0, -1.0, 0.5, 2.0], vec![0.0, 0.5, 0.1, -0.2], 4, 1)?;
    /// let out = Layer::new(vec![1.0, 1.0, -1.0, 0.5], vec![0.0], 1, 4)?;
    /// let model = MaskedMlp::new(vec![hidden, out], Activation::Relu, 0.5, MaskSpec::Last)?;
    /// let mut filter = SmcdFilter::new(model, FilterConfig { n_particles: 64, ..Default::default() })?;
    /// let report = filter.step(&[0.3], &[0.8])?;
    /// assert!(report.ess >= 1.0 && report.ess <= 64.0);
    /// assert_eq!(filter.steps(), 1);
    /// // A non-finite observation is an error and changes nothing.
    /// assert!(filter.step(&[0.3], &[f32::NAN]).is_err());
    /// assert_eq!(filter.steps(), 1);
    /// # Ok(()) }
    /// ```
    pub fn step(&mut self, x: &[f32], z: &[f32]) -> Result<StepReport> {
        check_len("input length (n_in)", self.model.n_in(), x.len())?;
        check_len("observation length (n_out)", self.model.n_out(), z.len())?;
        check_finite_f32("input", x)?;
        check_finite_f32("observation", z)?;
        run_team(|team| self.step_on(team, x, z))
    }

    /// Record each step's [`StepPhases`] from now on (`true`) or stop (`false`, the
    /// default: the step then reads no clock). Changes no result.
    pub fn set_phase_timing(&mut self, on: bool) {
        self.phase_timing = on;
        if !on {
            self.phases = None;
        }
    }

    /// The phases of the last step taken while [`SmcdFilter::set_phase_timing`] was on
    /// (`None` before one, or while it is off).
    pub fn last_step_phases(&self) -> Option<StepPhases> {
        self.phases
    }

    /// Step through the rows of `xs` (`T × n_in`) and `zs` (`T × n_out`), passing each
    /// step's index and report to `on_step` as it is taken. The whole run is one team of
    /// threads (see [`SmcdFilter::step`]), so no thread sleeps between its steps.
    ///
    /// A run is atomic: the sequence is checked (shapes, finite values) before the first
    /// step, and if a step then fails (every likelihood non-finite), the filter is put
    /// back as it was before the run and the error returned; `on_step` has then seen the
    /// reports of steps that no longer apply. Undoing costs one copy of the particles and
    /// estimates per run of more than one step (none per step).
    pub fn run(
        &mut self,
        xs: &[f32],
        zs: &[f32],
        mut on_step: impl FnMut(usize, StepReport) + Send,
    ) -> Result<()> {
        let (n_in, n_out) = (self.model.n_in(), self.model.n_out());
        if !xs.len().is_multiple_of(n_in) {
            return Err(shape(
                "inputs length (steps * n_in)",
                format!("a multiple of {n_in}"),
                xs.len(),
            ));
        }
        let steps = xs.len() / n_in;
        check_len(
            "observations length (steps * n_out)",
            steps * n_out,
            zs.len(),
        )?;
        check_finite_f32("inputs (steps × n_in, row-major)", xs)?;
        check_finite_f32("observations (steps × n_out, row-major)", zs)?;
        // A single step leaves the filter as it was on its own error.
        let undo = steps > 1;
        if undo {
            self.save_run_start();
        }
        // One team for the whole run: its threads stay together between steps.
        let result = run_team(|team| {
            for (t, (x, z)) in xs
                .chunks_exact(n_in)
                .zip(zs.chunks_exact(n_out))
                .enumerate()
            {
                on_step(t, self.step_on(team, x, z)?);
            }
            Ok(())
        });
        if result.is_err() && undo {
            self.restore_run_start();
        }
        result
    }

    fn save_run_start(&mut self) {
        match &mut self.run_start {
            Some(saved) => {
                saved.particles.copy_from(&self.particles);
                saved.estimates.copy_from(&self.estimates);
            }
            None => {
                self.run_start = Some(Box::new(RunStart {
                    particles: self.particles.clone(),
                    estimates: self.estimates.clone(),
                }));
            }
        }
    }

    fn restore_run_start(&mut self) {
        let saved = self
            .run_start
            .as_ref()
            .expect("saved at the start of the run");
        self.particles.copy_from(&saved.particles);
        self.estimates.copy_from(&saved.estimates);
    }

    /// The step proper, its parallel parts run on `team`: the engine's shared work at `x`,
    /// then transition → evaluate (with each chunk's likelihoods) → weight → estimate →
    /// resample. Fails only in the weighting, before any state changes.
    fn step_on(&mut self, team: &Team, x: &[f32], z: &[f32]) -> Result<StepReport> {
        let Some(st) = self.model.standardization() else {
            return self.step_on_network(team, x, z);
        };
        // The engine and the likelihood work in the network's units: the input and
        // observation are standardised here, and the mixture prediction comes back raw.
        let mut io = std::mem::take(&mut self.network_io);
        st.inputs_into(x, &mut io.x);
        st.targets_into(z, &mut io.z);
        let report = self.step_on_network(team, &io.x, &io.z);
        self.network_io = io;
        if report.is_ok() {
            let st = self.model.standardization().expect("checked above");
            st.outputs_in_place(&mut self.estimates.mixture);
        }
        report
    }

    /// [`SmcdFilter::step_on`] with `x` and `z` in the network's units.
    fn step_on_network(&mut self, team: &Team, x: &[f32], z: &[f32]) -> Result<StepReport> {
        let threads = Threads::Team(team);
        let mut clock = PhaseClock::new(self.phase_timing);
        let (evaluation, prefix) = self.prepare(x, self.config.flip_prob, threads, &mut clock);
        let bases = clock.lap();
        self.transition_and_evaluate(team, evaluation, z);
        let transition = clock.lap();
        let weighting = self.weight()?;
        let weighted = clock.lap();
        let resampled = weighting.ess < self.config.ess_threshold * self.config.n_particles as f64;
        self.estimate(threads, evaluation, &weighting, resampled);
        let estimates = clock.lap();
        self.advance(resampled);
        if clock.on() {
            self.phases = Some(StepPhases {
                prefix,
                bases,
                transition,
                weighting: weighted,
                estimates,
                resampling: clock.lap(),
            });
        }
        Ok(StepReport {
            ess: weighting.ess,
            log_evidence_increment: weighting.log_sum,
            max_log_likelihood: weighting.max_log_likelihood,
            resampled,
        })
    }

    /// The engine's shared work at `x` for the current particles, about to be moved by a
    /// transition with flip probability `flip_prob` (0 for predictions), and the time its
    /// prefix took by `clock`.
    fn prepare(
        &mut self,
        x: &[f32],
        flip_prob: f64,
        threads: Threads<'_>,
        clock: &mut PhaseClock,
    ) -> (Evaluation, std::time::Duration) {
        let (masks, families) = (&self.particles.masks, &self.particles.families);
        let lineage = &self.particles.lineage;
        let family_mask = |s: usize| masks.particle(families.representatives[s] as usize);
        let origin = |s: usize| lineage.get(0, families.representatives[s]);
        let parents = |g: usize| lineage.generation(g);
        let population = Population {
            particles: self.config.n_particles,
            families: families.worth_sharing().then_some(Families {
                count: families.count(),
                mask: &family_mask,
                generations: lineage.known(),
                origin: &origin,
                parents: &parents,
            }),
            flip_prob,
        };
        self.engine
            .prepare(&self.model, x, population, threads, clock)
    }

    /// Transition and evaluate each chunk of particles, one team item per chunk: its masks
    /// start as its ancestors', the engine flips and evaluates them, and the chunk's
    /// predictions are scored against `z` at once (their new log-weights).
    fn transition_and_evaluate(&mut self, team: &Team, evaluation: Evaluation, z: &[f32]) {
        let (model, engine, noise) = (&*self.model, &self.engine, &self.noise);
        let particles = &self.particles;
        let (n_out, d) = (model.n_out(), model.mask_dim());
        let wp = particles.masks.words_per();
        let (flip, seed, step) = (
            FlipProb::new(self.config.flip_prob),
            self.config.seed,
            particles.steps,
        );
        let buf = &mut self.step;
        let chunks = buf.flips.counts.len();
        let cap = buf.flips.cap;
        let parts = (
            chunks_mut(buf.weighted.rows_mut(), CHUNK * wp),
            chunks_mut(&mut buf.predictions, CHUNK * n_out),
            chunks_mut(&mut buf.flips.entries[..chunks * cap], cap),
            chunks_mut(&mut buf.flips.counts, 1),
            chunks_mut(&mut buf.new_log_weights, CHUNK),
            chunks_mut(&mut buf.largest, 1),
        );
        let work = |c: usize, (masks, preds, log, logged, new_log_weights, largest): Parts<'_>| {
            let first = c * CHUNK;
            let count = masks.len() / wp;
            let flips = ChunkFlips {
                wp,
                count,
                d,
                flip,
                seed,
                step,
                chunk: c as u64,
            };
            let chunk = StepChunk::from_ancestors(masks, &particles.masks, flips);
            let family = &particles.families.family[first..first + count];
            match evaluation {
                Evaluation::FamilyCorrections => {
                    let log = ChunkLog::new(log, &mut logged[0]);
                    engine.evaluate_chunk(model, chunk.logging_into(log), family, preds);
                }
                Evaluation::EachParticle => engine.evaluate_chunk(model, chunk, family, preds),
            }
            largest[0] =
                noise.score_chunk(z, preds, &particles.log_weights[first..], new_log_weights);
        };
        for_each_chunk_mut(Threads::Team(team), parts, work);
    }

    /// Normalise the new log-weights into the particles' weights (nothing changes when
    /// every likelihood is non-finite).
    fn weight(&mut self) -> Result<Weighting> {
        weighting::normalise(
            &self.step.new_log_weights,
            &self.step.largest,
            &mut self.particles.log_weights,
            &mut self.particles.weights,
        )
    }

    /// The estimates at the step's weighting: ESS and evidence, the MMSE mask (from the
    /// families and the flip log when the flips corrected families, else from every
    /// mask) and the mixture prediction; and, when `resample` (the ESS is below `τN`),
    /// the ancestors (only they are drawn, see [`MaskSet`]). The draw, and a mixture of
    /// few outputs, run as one more item of the MMSE mask's parallel part: they read
    /// only the weights and predictions, and alone on the calling thread they left the
    /// others idle (about 8 µs of a 150 µs step).
    fn estimate(
        &mut self,
        threads: Threads<'_>,
        evaluation: Evaluation,
        weighting: &Weighting,
        resample: bool,
    ) {
        let (p, est, buf) = (&mut self.particles, &mut self.estimates, &mut self.step);
        let (d, n_out) = (self.model.mask_dim(), self.model.n_out());
        let (method, seed) = (self.config.resampling, self.config.seed);
        est.ess = weighting.ess;
        est.log_evidence += weighting.log_sum;
        if evaluation == Evaluation::FamilyCorrections {
            p.families.sum_weights(&p.weights);
        }
        let p = &*p;
        let StepBuffers {
            weighted,
            predictions,
            ancestors,
            flips,
            mean_acc,
            ..
        } = buf;
        let (mixture, predictions) = (&mut est.mixture, &predictions[..]);
        let in_items = mixture_in_items(n_out);
        let also = || {
            if resample {
                let mut rng = Rng::stream(seed, Domain::Resample, p.steps, 0);
                crate::resample::resample(method, &p.weights, &mut rng, ancestors);
            }
            if !in_items {
                weighted_prediction(Threads::Seq, predictions, &p.weights, n_out, mixture);
            }
        };
        match evaluation {
            Evaluation::FamilyCorrections => {
                family_mask_mean(
                    threads,
                    &p.masks,
                    weighted,
                    &p.families,
                    flips,
                    &p.weights,
                    d,
                    mean_acc,
                    &mut est.mmse,
                    also,
                );
            }
            Evaluation::EachParticle => {
                weighted_mask_mean(threads, weighted, &p.weights, d, &mut est.mmse, also);
            }
        }
        if in_items {
            weighted_prediction(threads, predictions, &p.weights, n_out, mixture);
        }
    }

    /// After the estimates: keep the step's weights and predictions, and make the
    /// weighted particles the current ones (from the ancestors [`SmcdFilter::estimate`]
    /// drew, when `resampled`).
    fn advance(&mut self, resampled: bool) {
        self.estimates
            .step_weights
            .copy_from_slice(&self.particles.weights);
        // The step's buffer is rewritten whole by the next step or prediction: a swap
        // keeps these predictions without copying them (164 KB for 1000 × 41).
        std::mem::swap(
            &mut self.estimates.step_predictions,
            &mut self.step.predictions,
        );
        let ancestors = resampled.then_some(&self.step.ancestors[..]);
        self.particles.advance(&mut self.step.weighted, ancestors);
    }

    /// Predict at `x` (length `n_in`) into `out` (length `n_out`).
    pub fn predict_into(&mut self, x: &[f32], mode: PredictMode, out: &mut [f32]) -> Result<()> {
        let model = Arc::clone(&self.model);
        check_len("input length (n_in)", model.n_in(), x.len())?;
        check_len("output length (n_out)", model.n_out(), out.len())?;
        check_finite_f32("input", x)?;
        let (mmse, ws) = (&self.estimates.mmse, &mut self.predict.ws);
        match mode {
            PredictMode::Mmse => model.forward_into(x, 1, Mask::Shared(mmse), out, ws),
            PredictMode::Binarized => {
                for (b, &m) in self.predict.binarized.iter_mut().zip(mmse) {
                    *b = if m > 0.5 { 1.0 } else { 0.0 };
                }
                model.forward_into(x, 1, Mask::Shared(&self.predict.binarized), out, ws)
            }
            PredictMode::Mixture => {
                self.forward_particles_raw(x);
                weighted_prediction(
                    Threads::Pool,
                    &self.step.predictions,
                    &self.particles.weights,
                    model.n_out(),
                    out,
                );
                if let Some(st) = model.standardization() {
                    st.outputs_in_place(out);
                }
                Ok(())
            }
        }
    }

    /// Every particle's prediction at `x`, written `N × n_out` row-major into `out`.
    /// The particles are not changed.
    pub fn predict_particles_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()> {
        check_len("input length (n_in)", self.model.n_in(), x.len())?;
        check_finite_f32("input", x)?;
        check_len(
            "output length (n_particles * n_out)",
            self.config.n_particles * self.model.n_out(),
            out.len(),
        )?;
        self.forward_particles_raw(x);
        out.copy_from_slice(&self.step.predictions);
        if let Some(st) = self.model.standardization() {
            st.outputs_in_place(out);
        }
        Ok(())
    }

    /// [`SmcdFilter::forward_particles`] at a raw input `x`: the predictions are left in
    /// the network's units.
    fn forward_particles_raw(&mut self, x: &[f32]) {
        match self.model.standardization() {
            None => self.forward_particles(x),
            Some(st) => {
                let mut io = std::mem::take(&mut self.network_io);
                st.inputs_into(x, &mut io.x);
                self.forward_particles(&io.x);
                self.network_io = io;
            }
        }
    }

    /// Forward the current particles at `x` into the step's predictions, once per family.
    fn forward_particles(&mut self, x: &[f32]) {
        self.prepare(x, 0.0, Threads::Pool, &mut PhaseClock::new(false));
        let (model, engine, particles) = (&*self.model, &self.engine, &self.particles);
        let n_out = model.n_out();
        let preds = chunks_mut(&mut self.step.predictions, CHUNK * n_out);
        for_each_chunk_mut(Threads::Pool, preds, |c, preds| {
            let count = preds.len() / n_out;
            let chunk = CurrentChunk {
                masks: &particles.masks,
                chunk: c,
                count,
            };
            let family = &particles.families.family[c * CHUNK..c * CHUNK + count];
            engine.evaluate_chunk(model, chunk, family, preds);
        });
    }

    /// Predict at `x`, allocating the output.
    pub fn predict(&mut self, x: &[f32], mode: PredictMode) -> Result<Vec<f32>> {
        let mut out = vec![0.0; self.model.n_out()];
        self.predict_into(x, mode, &mut out)?;
        Ok(out)
    }

    /// The input Jacobian at `x` under the MMSE mask, row-major `n_out × n_in`.
    ///
    /// At the input of the last step (the usual control loop: observe, then linearise at
    /// the same state) the layers before the first mask are not recomputed: the step
    /// carried their tangents along.
    pub fn jacobian_into(&mut self, x: &[f32], jac: &mut [f32]) -> Result<()> {
        let model = Arc::clone(&self.model);
        check_len("input length (n_in)", model.n_in(), x.len())?;
        check_finite_f32("input", x)?;
        check_len(
            "jacobian length (n_out * n_in)",
            model.n_out() * model.n_in(),
            jac.len(),
        )?;
        let (mmse, ws) = (&self.estimates.mmse, &mut self.predict.ws);
        // The prefix was computed at the network's (standardised) input.
        let net_x: &[f32] = match model.standardization() {
            None => x,
            Some(st) => {
                st.inputs_into(x, &mut self.network_io.x);
                &self.network_io.x
            }
        };
        match self.engine.cached_jacobian_start(&model, net_x, mmse, ws) {
            Some(from) => {
                model.jacobian_from(from, Mask::Shared(mmse), jac, ws, &[]);
                Ok(())
            }
            None => model.input_jacobian_with_panels(
                x,
                Mask::Shared(mmse),
                jac,
                ws,
                self.engine.jacobian_panels(),
            ),
        }
    }
}

/// One chunk's parts of the step's buffers: masks, predictions, flip log and its count,
/// new log-weights, largest values.
type Parts<'a> = (
    &'a mut [u64],
    &'a mut [f32],
    &'a mut [u64],
    &'a mut [u32],
    &'a mut [f64],
    &'a mut [Largest],
);
