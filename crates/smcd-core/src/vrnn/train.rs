//! Training a [`Vrnn`] by maximising the ELBO with Adam.
//!
//! An epoch cuts every task's samples into windows of `seq_len` consecutive samples
//! (from an offset drawn per task and epoch, so every pair of neighbours is a window in
//! some epoch), shuffles the windows and visits each once, in minibatches. Each
//! minibatch is split into two halves fixed by its size, whose gradients are computed in
//! parallel (with the `parallel` feature) and added in a fixed order; the noise `ε` is
//! drawn for the whole minibatch from a stream keyed by `(seed, epoch, batch)`. Results
//! are therefore bit-identical for any number of threads.

use serde::{Deserialize, Serialize};

use super::Vrnn;
use super::elbo::{ElboSums, ElboTape};
use crate::error::{Error, Result, check_len};
use crate::rng::{Domain, Rng};
use crate::train::{Dataset, TrainProgress};

/// Training settings. The defaults are the appendix's: windows of 2 steps, 200 epochs;
/// the learning rate and batch size are those of `smcd run`'s multi-task model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VrnnTrainConfig {
    /// Passes over the data.
    pub epochs: usize,
    /// Windows per minibatch.
    pub batch_size: usize,
    /// Adam learning rate.
    pub lr: f32,
    /// Steps per training sequence (paper: 2, to match the memoryless multi-task model).
    pub seq_len: usize,
    /// Seed of the windows' offsets, their order and the reparameterisation noise.
    pub seed: u64,
}

impl Default for VrnnTrainConfig {
    fn default() -> Self {
        VrnnTrainConfig {
            epochs: 200,
            batch_size: 64,
            lr: 1e-3,
            seq_len: 2,
            seed: 0,
        }
    }
}

/// What a training run did; every value is per step of a sequence, averaged over an
/// epoch's windows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VrnnTrainReport {
    /// The negative ELBO per step of every epoch (the loss minimised).
    pub epoch_losses: Vec<f32>,
    /// Its KL part, `KL(q ‖ p)` per step.
    pub epoch_kl: Vec<f32>,
    /// The decoder's squared error at the sampled latent, per output (mean over outputs).
    pub epoch_mse: Vec<f32>,
    /// Samples (window steps) per second of wall time, over the whole run.
    pub samples_per_s: f64,
    /// Wall time of every epoch, in seconds.
    pub epoch_seconds: Vec<f64>,
}

/// Stream indices (with the epoch as the stream's step).
const OFFSETS_STREAM: u64 = 0x5652_4E4E_0002;
const NOISE_STREAM: u64 = 0x5652_4E4E_0003 << 24;

/// Adam (`β1 = 0.9`, `β2 = 0.999`, `ε = 1e-8`, as [`crate::optim`]) over a flat vector.
#[derive(Debug, Clone)]
struct Adam {
    m: Vec<f32>,
    v: Vec<f32>,
    t: i32,
}

impl Adam {
    fn new(n: usize) -> Self {
        Adam {
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
        }
    }

    /// One step on the gradient `grad + extra` (`extra`: the second half of a minibatch,
    /// added element by element as the update reads it).
    fn step(&mut self, params: &mut [f32], grad: &[f32], extra: Option<&[f32]>, lr: f32) {
        const BETA1: f32 = 0.9;
        const BETA2: f32 = 0.999;
        const EPS: f32 = 1e-8;
        self.t += 1;
        let step_size = lr / (1.0 - BETA1.powi(self.t));
        let inv_bc2 = 1.0 / (1.0 - BETA2.powi(self.t));
        let update = |p: &mut [f32], g: &[f32], e: Option<&[f32]>, m: &mut [f32], v: &mut [f32]| {
            // Compiled for the widest vector unit the CPU has (each element's operations
            // and their rounding are the same at any width).
            pulp::Arch::new().dispatch(
                #[inline(always)]
                || match e {
                    None => {
                        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m).zip(v) {
                            *m = BETA1 * *m + (1.0 - BETA1) * g;
                            *v = BETA2 * *v + (1.0 - BETA2) * g * g;
                            *p -= step_size * *m / ((*v * inv_bc2).sqrt() + EPS);
                        }
                    }
                    Some(e) => {
                        for ((((p, &g), &e), m), v) in p.iter_mut().zip(g).zip(e).zip(m).zip(v) {
                            let g = g + e;
                            *m = BETA1 * *m + (1.0 - BETA1) * g;
                            *v = BETA2 * *v + (1.0 - BETA2) * g * g;
                            *p -= step_size * *m / ((*v * inv_bc2).sqrt() + EPS);
                        }
                    }
                },
            );
        };
        // Two halves of the vector in parallel: the update is element-wise, so the split
        // changes no value.
        let mid = params.len() / 2;
        let (p0, p1) = params.split_at_mut(mid);
        let (g0, g1) = grad.split_at(mid);
        let (e0, e1) = match extra {
            Some(e) => {
                let (a, b) = e.split_at(mid);
                (Some(a), Some(b))
            }
            None => (None, None),
        };
        let (m0, m1) = self.m.split_at_mut(mid);
        let (v0, v1) = self.v.split_at_mut(mid);
        join(|| update(p0, g0, e0, m0, v0), || update(p1, g1, e1, m1, v1));
    }
}

/// One half of a minibatch: its tape and its gradient.
#[derive(Debug)]
struct Half {
    tape: ElboTape<f32>,
    grad: Vec<f32>,
}

impl Half {
    /// Loss sums and gradient (scaled by `scale`) of windows `starts`, noise `eps`
    /// (`seq_len × latent` per window).
    fn run(
        &mut self,
        model: &Vrnn,
        data: &Dataset,
        starts: &[usize],
        eps: &[f32],
        scale: f32,
    ) -> ElboSums {
        self.grad.fill(0.0);
        if starts.is_empty() {
            return ElboSums::default();
        }
        let sums = self.forward(model, data, starts, eps);
        let b = starts.len();
        self.tape
            .backward(model.arch(), model.params(), &mut self.grad, b, scale);
        sums
    }

    /// The forward pass alone (the gradient is left alone).
    fn forward(&mut self, model: &Vrnn, data: &Dataset, starts: &[usize], eps: &[f32]) -> ElboSums {
        if starts.is_empty() {
            return ElboSums::default();
        }
        let (n_in, n_out) = (data.n_in(), data.n_out());
        let seq_len = self.tape.seq_len();
        let z = model.arch().latent;
        for (c, &s) in starts.iter().enumerate() {
            for t in 0..seq_len {
                let i = s + t;
                let e = &eps[(c * seq_len + t) * z..(c * seq_len + t + 1) * z];
                self.tape.set_column(
                    t,
                    c,
                    &data.x()[i * n_in..(i + 1) * n_in],
                    &data.y()[i * n_out..(i + 1) * n_out],
                    e,
                );
            }
        }
        self.tape
            .forward(model.arch(), model.params(), starts.len())
    }
}

/// Train `model` on `data` (inputs `x`, targets `y`, one dataset task per arm) by
/// minimising the negative ELBO per step. `progress` is called after every minibatch
/// with the epoch's mean loss so far.
///
/// ```
/// use smcd_core::Dataset;
/// use smcd_core::vrnn::{Vrnn, VrnnConfig, VrnnTrainConfig, train_vrnn};
///
/// let x: Vec<f32> = (0..80).map(|i| (i as f32 * 0.37).sin()).collect();
/// let y: Vec<f32> = x.iter().map(|v| 0.5 * v).collect();
/// let data = Dataset::new(x, y, 2, 2, vec![0, 20, 40]).unwrap();
/// let config = VrnnConfig { state_dim: 4, feature_dim: 4, hidden_width: 8, ..Default::default() };
/// let mut model = Vrnn::init(config, 0).unwrap();
/// let train = VrnnTrainConfig { epochs: 2, batch_size: 4, ..Default::default() };
/// let mut calls = 0;
/// let report = train_vrnn(&mut model, &data, &train, &mut |_| calls += 1).unwrap();
/// assert_eq!(calls, 2 * 5); // 2 epochs × 18 to 20 windows of 2 in 5 minibatches
/// assert_eq!(report.epoch_losses.len(), 2);
/// ```
pub fn train_vrnn(
    model: &mut Vrnn,
    data: &Dataset,
    config: &VrnnTrainConfig,
    progress: &mut dyn FnMut(&TrainProgress),
) -> Result<VrnnTrainReport> {
    check_len("dataset input width (VRNN n_in)", model.n_in(), data.n_in())?;
    check_len(
        "dataset output width (VRNN n_out)",
        model.n_out(),
        data.n_out(),
    )?;
    let invalid = |name, reason: String| Error::InvalidArgument { name, reason };
    if config.batch_size == 0 {
        return Err(invalid("batch_size", "must be at least 1".into()));
    }
    if config.seq_len == 0 {
        return Err(invalid("seq_len", "must be at least 1".into()));
    }
    if !(config.lr.is_finite() && config.lr > 0.0) {
        return Err(invalid(
            "lr",
            format!("must be finite and > 0, got {}", config.lr),
        ));
    }
    let seq_len = config.seq_len;
    if (0..data.n_tasks()).all(|t| data.task_range(t).len() < seq_len) {
        return Err(invalid(
            "dataset",
            format!("has no task with at least seq_len = {seq_len} samples"),
        ));
    }
    let start = std::time::Instant::now();
    let arch = model.arch().clone();
    let half_cap = config.batch_size.div_ceil(2);
    let mut halves = [0, 1].map(|_| Half {
        tape: ElboTape::new(&arch, half_cap, seq_len),
        grad: vec![0.0; arch.n_params],
    });
    let z = arch.latent;
    let mut eps = vec![0.0f32; config.batch_size * seq_len * z];
    let mut adam = Adam::new(arch.n_params);
    let mut starts: Vec<usize> = Vec::with_capacity(data.len() / seq_len + data.n_tasks());
    let mut report = VrnnTrainReport {
        epoch_losses: Vec::with_capacity(config.epochs),
        epoch_kl: Vec::with_capacity(config.epochs),
        epoch_mse: Vec::with_capacity(config.epochs),
        samples_per_s: 0.0,
        epoch_seconds: Vec::with_capacity(config.epochs),
    };
    let mut samples = 0usize;
    for epoch in 0..config.epochs {
        let epoch_start = std::time::Instant::now();
        let mut rng = Rng::stream(config.seed, Domain::User, epoch as u64, OFFSETS_STREAM);
        starts.clear();
        for t in 0..data.n_tasks() {
            let r = data.task_range(t);
            let offset = rng.below(seq_len as u64) as usize;
            let mut s = r.start + offset;
            while s + seq_len <= r.end {
                starts.push(s);
                s += seq_len;
            }
        }
        for i in (1..starts.len()).rev() {
            let j = rng.below(i as u64 + 1) as usize;
            starts.swap(i, j);
        }
        let per_epoch = starts.len().div_ceil(config.batch_size);
        let mut total = ElboSums::default();
        let mut steps = 0usize;
        for (bi, batch) in starts.chunks(config.batch_size).enumerate() {
            let mut nrng = Rng::stream(
                config.seed,
                Domain::User,
                epoch as u64,
                NOISE_STREAM | bi as u64,
            );
            let eps = &mut eps[..batch.len() * seq_len * z];
            for e in eps.iter_mut() {
                *e = nrng.normal() as f32;
            }
            let b = batch.len();
            let scale = 1.0 / (b * seq_len) as f32;
            let h0 = b.div_ceil(2);
            let (e0, e1) = eps.split_at(h0 * seq_len * z);
            let [first, second] = &mut halves;
            let m: &Vrnn = model;
            let (s0, s1) = join(
                || first.run(m, data, &batch[..h0], e0, scale),
                || second.run(m, data, &batch[h0..], e1, scale),
            );
            let extra = (h0 < b).then_some(&second.grad[..]);
            adam.step(model.params_mut(), &first.grad, extra, config.lr);
            for s in [s0, s1] {
                total.nll += s.nll;
                total.kl += s.kl;
                total.sq_err += s.sq_err;
            }
            steps += b * seq_len;
            progress(&TrainProgress {
                epoch,
                epochs: config.epochs,
                done: bi + 1,
                per_epoch,
                loss: ((total.nll + total.kl) / steps as f64) as f32,
            });
        }
        let n = steps.max(1) as f64;
        report
            .epoch_losses
            .push(((total.nll + total.kl) / n) as f32);
        report.epoch_kl.push((total.kl / n) as f32);
        report
            .epoch_mse
            .push((total.sq_err / (n * data.n_out() as f64)) as f32);
        report
            .epoch_seconds
            .push(epoch_start.elapsed().as_secs_f64());
        samples += steps;
    }
    report.samples_per_s = samples as f64 / start.elapsed().as_secs_f64().max(1e-9);
    Ok(report)
}

/// The bound of a trained model on data it may not have seen, per step of its windows.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VrnnEvaluation {
    /// The negative ELBO per step at the encoder's mean (`ε = 0`).
    pub neg_elbo: f64,
    /// Its KL part per step.
    pub kl: f64,
    /// The decoder's squared error at the encoder's mean, per output: how well the
    /// latent inferred from `(x_t, y_t)` and the state explains `y_t`.
    pub recon_mse: f64,
    /// Windows evaluated.
    pub windows: usize,
}

/// [`VrnnEvaluation`] of `model` on every task of `data`, cut into consecutive windows
/// of `seq_len` samples from each task's start (a shorter tail is left out), with the
/// latent at the encoder's mean. Deterministic.
///
/// ```
/// use smcd_core::Dataset;
/// use smcd_core::vrnn::{Vrnn, VrnnConfig, evaluate_vrnn};
///
/// let x: Vec<f32> = (0..40).map(|i| (i as f32 * 0.37).sin()).collect();
/// let y: Vec<f32> = x.iter().map(|v| 0.5 * v).collect();
/// let data = Dataset::new(x, y, 2, 2, vec![0, 9, 20]).unwrap();
/// let model = Vrnn::init(VrnnConfig { state_dim: 4, feature_dim: 4, hidden_width: 8, ..Default::default() }, 0).unwrap();
/// let eval = evaluate_vrnn(&model, &data, 2).unwrap();
/// assert_eq!(eval.windows, 4 + 5);
/// assert!(eval.recon_mse > 0.0 && eval.neg_elbo.is_finite());
/// ```
pub fn evaluate_vrnn(model: &Vrnn, data: &Dataset, seq_len: usize) -> Result<VrnnEvaluation> {
    check_len("dataset input width (VRNN n_in)", model.n_in(), data.n_in())?;
    check_len(
        "dataset output width (VRNN n_out)",
        model.n_out(),
        data.n_out(),
    )?;
    if seq_len == 0 {
        return Err(Error::InvalidArgument {
            name: "seq_len",
            reason: "must be at least 1".into(),
        });
    }
    let starts: Vec<usize> = (0..data.n_tasks())
        .flat_map(|t| {
            let r = data.task_range(t);
            (r.start..r.end.saturating_sub(seq_len - 1)).step_by(seq_len)
        })
        .collect();
    const BATCH: usize = 64;
    let arch = model.arch();
    let mut half = Half {
        tape: ElboTape::new(arch, BATCH, seq_len),
        grad: Vec::new(),
    };
    let eps = vec![0.0f32; BATCH * seq_len * arch.latent];
    let mut total = ElboSums::default();
    for batch in starts.chunks(BATCH) {
        let s = half.forward(model, data, batch, &eps);
        total.nll += s.nll;
        total.kl += s.kl;
        total.sq_err += s.sq_err;
    }
    let steps = (starts.len() * seq_len).max(1) as f64;
    Ok(VrnnEvaluation {
        neg_elbo: (total.nll + total.kl) / steps,
        kl: total.kl / steps,
        recon_mse: total.sq_err / (steps * data.n_out() as f64),
        windows: starts.len(),
    })
}

/// `(a(), b())`, on two threads with the `parallel` feature.
fn join<A: Send, B: Send>(a: impl FnOnce() -> A + Send, b: impl FnOnce() -> B + Send) -> (A, B) {
    #[cfg(feature = "parallel")]
    {
        rayon::join(a, b)
    }
    #[cfg(not(feature = "parallel"))]
    {
        (a(), b())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mlp::Activation;
    use crate::vrnn::VrnnConfig;
    use crate::{Layer, MaskSpec, MaskedMlp, OptimizerKind, TrainableLayers};

    fn data() -> Dataset {
        let x: Vec<f32> = (0..2 * 30).map(|i| (i as f32 * 0.71).sin() * 2.0).collect();
        let y: Vec<f32> = (0..2 * 30).map(|i| (i as f32 * 0.37).cos()).collect();
        Dataset::new(x, y, 2, 2, vec![0, 12, 30]).unwrap()
    }

    /// A minibatch's gradient from two halves (each scaled by the whole batch) is the
    /// gradient of one pass over the whole batch, to f32 rounding; 5 windows split 3 + 2.
    #[test]
    fn halves_add_up_to_the_full_batch_gradient() {
        let config = VrnnConfig {
            state_dim: 6,
            feature_dim: 5,
            hidden_width: 7,
            ..Default::default()
        };
        let model = Vrnn::init(config, 4).unwrap();
        let data = data();
        let (seq_len, z) = (3, model.arch().latent);
        let starts = [0, 4, 13, 20, 26];
        let mut rng = Rng::from_seed(1);
        let eps: Vec<f32> = (0..starts.len() * seq_len * z)
            .map(|_| rng.normal() as f32)
            .collect();
        let scale = 1.0 / (starts.len() * seq_len) as f32;
        let half = |cap| Half {
            tape: ElboTape::new(model.arch(), cap, seq_len),
            grad: vec![0.0; model.n_params()],
        };
        let mut whole = half(5);
        let s = whole.run(&model, &data, &starts, &eps, scale);
        let (mut a, mut b) = (half(3), half(3));
        let sa = a.run(&model, &data, &starts[..3], &eps[..3 * seq_len * z], scale);
        let sb = b.run(&model, &data, &starts[3..], &eps[3 * seq_len * z..], scale);
        let total = sa.nll + sa.kl + sb.nll + sb.kl;
        assert!((s.nll + s.kl - total).abs() < 1e-9 * total.abs().max(1.0));
        let big = whole.grad.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(big > 0.0);
        for (i, w) in whole.grad.iter().enumerate() {
            let split = a.grad[i] + b.grad[i];
            assert!(
                (w - split).abs() <= 1e-5 * big,
                "parameter {i}: {w} vs {split}"
            );
        }
    }

    /// A step on two gradient halves moves the parameters exactly as a step on their sum.
    #[test]
    fn adam_on_two_halves_equals_adam_on_their_sum() {
        let k = 101;
        let mut rng = Rng::from_seed(7);
        let mut draw = |n| -> Vec<f32> { (0..n).map(|_| rng.normal() as f32).collect() };
        let start = draw(k);
        let (mut split, mut summed) = (start.clone(), start);
        let (mut a, mut b) = (Adam::new(k), Adam::new(k));
        for _ in 0..5 {
            let (g, e) = (draw(k), draw(k));
            let sum: Vec<f32> = g.iter().zip(&e).map(|(g, e)| g + e).collect();
            a.step(&mut split, &g, Some(&e), 1e-2);
            b.step(&mut summed, &sum, None, 1e-2);
        }
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&split), bits(&summed));
        assert_eq!(bits(&a.m), bits(&b.m));
    }

    /// The flat Adam here moves parameters exactly as [`crate::optim`]'s Adam does.
    #[test]
    fn adam_equals_the_crate_optimiser() {
        let k = 37;
        let mut rng = Rng::from_seed(3);
        let mut flat: Vec<f32> = (0..2 * k).map(|_| rng.normal() as f32).collect();
        let layer = Layer::new(flat[..k].to_vec(), flat[k..].to_vec(), k, 1).unwrap();
        let mut mlp =
            MaskedMlp::new(vec![layer], Activation::Relu, 0.0, MaskSpec::Layers(vec![])).unwrap();
        let mut reference =
            crate::optim::Optimizer::new(OptimizerKind::Adam, TrainableLayers::All, &mlp);
        let mut adam = Adam::new(2 * k);
        let mut g = crate::Gradients::zeros_like(&mlp);
        for step in 0..20 {
            let grad: Vec<f32> = (0..2 * k)
                .map(|_| (rng.normal() * 10f64.powi(step % 4 - 2)) as f32)
                .collect();
            g.weights[0].copy_from_slice(&grad[..k]);
            g.biases[0].copy_from_slice(&grad[k..]);
            reference.step(&mut mlp, &g, 1e-3);
            adam.step(&mut flat, &grad, None, 1e-3);
        }
        let l = &mlp.layers()[0];
        let want: Vec<u32> = l
            .weight()
            .iter()
            .chain(l.bias())
            .map(|v| v.to_bits())
            .collect();
        let got: Vec<u32> = flat.iter().map(|v| v.to_bits()).collect();
        assert_eq!(got, want);
    }
}
