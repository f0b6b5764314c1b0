//! Training a dropout MLP in Rust: multi-task (pooled) minibatch Adam and Reptile.
//!
//! Both are deterministic under a seed for any number of threads: each minibatch is split
//! into two halves fixed by its size whose gradients are computed in parallel and mixed
//! in a fixed order, the large matrix products run over fixed blocks of rows, and dropout
//! masks and shuffles come from streams keyed by `(seed, epoch, batch)`.

use std::sync::Mutex;

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, check_finite_f32, check_len};
use crate::mlp::{Activation, Gradients, Layer, Mask, MaskSpec, MaskedMlp, Workspace};
use crate::optim::{Deferred, Optimizer, OptimizerKind, TrainableLayers};
use crate::rng::{Domain, Rng};
use crate::standardize::Standardization;
use crate::team::{Team, Threads, chunks_mut, for_each_chunk_mut, run_team, slot_count};

/// Training data: `x` is `len × n_in`, `y` is `len × n_out` (row-major), and samples
/// `task_offsets[t] .. task_offsets[t + 1]` belong to task `t`.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    x: Vec<f32>,
    y: Vec<f32>,
    n_in: usize,
    n_out: usize,
    task_offsets: Vec<usize>,
}

impl Dataset {
    /// A dataset from inputs, targets and task boundaries (`[0, …, len]`, increasing).
    pub fn new(
        x: Vec<f32>,
        y: Vec<f32>,
        n_in: usize,
        n_out: usize,
        task_offsets: Vec<usize>,
    ) -> Result<Self> {
        if n_in == 0 || n_out == 0 {
            return Err(crate::error::shape(
                "dataset widths",
                "n_in > 0 and n_out > 0",
                format!("[{n_in}, {n_out}]"),
            ));
        }
        if !x.len().is_multiple_of(n_in) {
            return Err(crate::error::shape(
                "dataset x length (multiple of n_in)",
                n_in,
                x.len(),
            ));
        }
        let len = x.len() / n_in;
        check_len("dataset y length (len * n_out)", len * n_out, y.len())?;
        check_finite_f32("dataset x", &x)?;
        check_finite_f32("dataset y", &y)?;
        let ok = task_offsets.first() == Some(&0)
            && task_offsets.last() == Some(&len)
            && task_offsets.windows(2).all(|w| w[0] < w[1]);
        if !ok {
            return Err(Error::InvalidArgument {
                name: "task_offsets",
                reason: format!("must rise strictly from 0 to the sample count {len}"),
            });
        }
        Ok(Dataset {
            x,
            y,
            n_in,
            n_out,
            task_offsets,
        })
    }

    /// The same samples and tasks in a model's standardised units (see
    /// [`crate::standardize`]).
    pub fn standardized(&self, st: &Standardization) -> Result<Self> {
        check_len(
            "standardisation input width (dataset n_in)",
            self.n_in,
            st.n_in(),
        )?;
        check_len(
            "standardisation output width (dataset n_out)",
            self.n_out,
            st.n_out(),
        )?;
        let mut x = vec![0.0; self.x.len()];
        let mut y = vec![0.0; self.y.len()];
        st.inputs_into(&self.x, &mut x);
        st.targets_into(&self.y, &mut y);
        Self::new(x, y, self.n_in, self.n_out, self.task_offsets.clone())
    }

    /// One task holding every sample.
    pub fn single_task(x: Vec<f32>, y: Vec<f32>, n_in: usize, n_out: usize) -> Result<Self> {
        let len = x.len().checked_div(n_in).unwrap_or(0);
        Self::new(x, y, n_in, n_out, vec![0, len])
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.x.len() / self.n_in
    }
    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }
    /// Number of tasks.
    pub fn n_tasks(&self) -> usize {
        self.task_offsets.len() - 1
    }
    /// Input width.
    pub fn n_in(&self) -> usize {
        self.n_in
    }
    /// Output width.
    pub fn n_out(&self) -> usize {
        self.n_out
    }
    /// All inputs.
    pub fn x(&self) -> &[f32] {
        &self.x
    }
    /// All targets.
    pub fn y(&self) -> &[f32] {
        &self.y
    }
    /// Sample range of task `t`.
    pub fn task_range(&self, t: usize) -> std::ops::Range<usize> {
        self.task_offsets[t]..self.task_offsets[t + 1]
    }
}

/// A network initialised like PyTorch's `nn.Linear`: weights and biases uniform in
/// `±1/√fan_in`.
pub fn init_mlp(
    widths: &[usize],
    activation: Activation,
    dropout: f32,
    masks: MaskSpec,
    seed: u64,
) -> Result<MaskedMlp> {
    if widths.len() < 2 {
        return Err(Error::NoLayers);
    }
    let mut rng = Rng::stream(seed, Domain::User, 0, 0x1417);
    let mut layers = Vec::with_capacity(widths.len() - 1);
    for w in widths.windows(2) {
        let (n_in, n_out) = (w[0], w[1]);
        let bound = 1.0 / (n_in as f64).sqrt();
        let mut u = || ((rng.uniform() * 2.0 - 1.0) * bound) as f32;
        let weight = (0..n_in * n_out).map(|_| u()).collect();
        let bias = (0..n_out).map(|_| u()).collect();
        layers.push(Layer::new(weight, bias, n_out, n_in)?);
    }
    MaskedMlp::new(layers, activation, dropout, masks)
}

/// Progress of a training run, reported after every minibatch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainProgress {
    /// Current epoch (0-based).
    pub epoch: usize,
    /// Total epochs.
    pub epochs: usize,
    /// Minibatches (multi-task) or tasks (Reptile) done in this epoch.
    pub done: usize,
    /// Minibatches or tasks per epoch.
    pub per_epoch: usize,
    /// Mean training loss so far in this epoch.
    pub loss: f32,
}

/// What a training run did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    /// Mean training loss (with dropout) of every epoch.
    pub epoch_losses: Vec<f32>,
    /// Samples processed per second of wall time (the whole run).
    pub samples_per_s: f64,
    /// Wall time of every epoch, in seconds.
    #[serde(default)]
    pub epoch_seconds: Vec<f64>,
    /// Samples per second of the median epoch after the first (the first pays for
    /// allocation and cold caches), as `train_peer.py` times PyTorch; with a single epoch,
    /// the whole run's rate.
    #[serde(default)]
    pub steady_samples_per_s: f64,
}

/// [`TrainReport::steady_samples_per_s`] from the epochs' wall times.
fn steady_rate(epoch_seconds: &[f64], samples_per_epoch: usize, overall: f64) -> f64 {
    let mut t: Vec<f64> = epoch_seconds.iter().skip(1).copied().collect();
    if t.is_empty() {
        return overall;
    }
    t.sort_by(f64::total_cmp);
    let n = t.len();
    let median = if n % 2 == 1 {
        t[n / 2]
    } else {
        0.5 * (t[n / 2 - 1] + t[n / 2])
    };
    samples_per_epoch as f64 / median.max(1e-9)
}

/// Multi-task training settings (`docs/architecture.md`, "How training is computed").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MultiTaskConfig {
    /// Passes over the pooled data.
    pub epochs: usize,
    /// Minibatch size.
    pub batch_size: usize,
    /// Adam learning rate.
    pub lr: f32,
    /// Seed for shuffles and dropout masks.
    pub seed: u64,
}

impl Default for MultiTaskConfig {
    fn default() -> Self {
        MultiTaskConfig {
            epochs: 100,
            batch_size: 64,
            lr: 1e-4,
            seed: 0,
        }
    }
}

/// Reptile settings (`docs/architecture.md`, "How training is computed").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReptileConfig {
    /// Outer epochs; each visits every task once, in a shuffled order.
    pub epochs: usize,
    /// Inner minibatch size.
    pub batch_size: usize,
    /// Inner SGD learning rate.
    pub inner_lr: f32,
    /// Inner epochs over the task's data.
    pub inner_epochs: usize,
    /// Outer step size at the start, annealed linearly to `outer_lr_end`.
    pub outer_lr_start: f32,
    /// Outer step size at the end.
    pub outer_lr_end: f32,
    /// Seed.
    pub seed: u64,
}

impl Default for ReptileConfig {
    fn default() -> Self {
        ReptileConfig {
            epochs: 100,
            batch_size: 64,
            inner_lr: 0.02,
            inner_epochs: 1,
            outer_lr_start: 0.1,
            outer_lr_end: 0.0,
            seed: 0,
        }
    }
}

/// Buffers for minibatch gradients with dropout.
struct Trainer {
    bx: Vec<f32>,
    by: Vec<f32>,
    masks: Vec<f32>,
    /// Two fixed halves of every minibatch, one parallel item each.
    halves: [(Workspace, Gradients); 2],
    /// Weights of the two halves in the minibatch gradient.
    mix: [f32; 2],
    /// Samples in each half of the last minibatch.
    sizes: [usize; 2],
    /// Every layer's `(n_in, n_out)`.
    dims: Vec<(usize, usize)>,
    /// Per-thread buffers of the deferred weight gradients (see [`Trainer::update`]).
    slots: Vec<Mutex<Vec<f32>>>,
}

/// Layers with at least this many weights have their gradient formed block by block
/// inside the optimiser's update ([`Deferred`]), over the whole minibatch: it never goes
/// through memory as two half-batch gradients.
const DEFER_FROM: usize = 1 << 16;

impl Trainer {
    fn new(model: &MaskedMlp, batch: usize) -> Self {
        Trainer {
            bx: vec![0.0; batch * model.n_in()],
            by: vec![0.0; batch * model.n_out()],
            masks: vec![0.0; batch * model.mask_dim()],
            halves: [
                (Workspace::default(), Gradients::zeros_like(model)),
                (Workspace::default(), Gradients::zeros_like(model)),
            ],
            mix: [1.0, 0.0],
            sizes: [0, 0],
            dims: model
                .layers()
                .iter()
                .map(|l| (l.n_in(), l.n_out()))
                .collect(),
            slots: (0..slot_count()).map(|_| Mutex::new(Vec::new())).collect(),
        }
    }

    /// Gather samples `idx` of `data`, draw dropout masks (from two streams seeded by
    /// `rng`, one per half), and compute the mean loss and its gradient
    /// ([`Trainer::grads`]). The minibatch is split into two halves fixed by its size
    /// (never by the thread count) whose gradients are computed in parallel and mixed by
    /// their sizes in the optimiser's update.
    fn batch_grad(
        &mut self,
        model: &MaskedMlp,
        data: &Dataset,
        idx: &[usize],
        rng: &mut Rng,
        team: Option<&Team>,
    ) -> Result<f32> {
        let (n_in, n_out, d) = (data.n_in, data.n_out, model.mask_dim());
        let b = idx.len();
        let h0 = b.div_ceil(2);
        // Each half gathers its samples and draws its masks (from its own stream, seeded
        // here in order), so nothing but the two halves runs between optimiser steps.
        let seeds = [rng.next_u64(), rng.next_u64()];
        let p = model.dropout();
        let half = |k: usize,
                    lo: usize,
                    hi: usize,
                    (bx, by, masks): (&mut [f32], &mut [f32], &mut [f32]),
                    ws: &mut Workspace,
                    g: &mut Gradients|
         -> f32 {
            for (j, &i) in idx[lo..hi].iter().enumerate() {
                bx[j * n_in..(j + 1) * n_in].copy_from_slice(&data.x[i * n_in..(i + 1) * n_in]);
                by[j * n_out..(j + 1) * n_out].copy_from_slice(&data.y[i * n_out..(i + 1) * n_out]);
            }
            let n = hi - lo;
            let mask = if d == 0 {
                Mask::Eval
            } else {
                fill_dropout(&mut masks[..n * d], p, &mut Rng::from_seed(seeds[k]));
                Mask::PerSample(&masks[..n * d])
            };
            // Checked once: the dataset's values when it was made, the masks here, the
            // shapes by `check_data` and the trainer's own buffers.
            model.loss_and_grad_checked(
                &bx[..n * n_in],
                &by[..n * n_out],
                n,
                mask,
                g,
                ws,
                DEFER_FROM,
            )
        };
        let (bx0, bx1) = self.bx[..b * n_in].split_at_mut(h0 * n_in);
        let (by0, by1) = self.by[..b * n_out].split_at_mut(h0 * n_out);
        let (m0, m1) = self.masks[..b * d].split_at_mut(h0 * d);
        if h0 == b {
            let (ws0, g0) = &mut self.halves[0];
            self.mix = [1.0, 0.0];
            self.sizes = [b, 0];
            return Ok(half(0, 0, b, (bx0, by0, m0), ws0, g0));
        }
        let mut bufs = [(bx0, by0, m0), (bx1, by1, m1)];
        let mut losses = [0.0f32; 2];
        let bounds = [(0, h0), (h0, b)];
        let parts = (
            chunks_mut(&mut bufs, 1),
            chunks_mut(&mut self.halves, 1),
            chunks_mut(&mut losses, 1),
        );
        for_each_chunk_mut(
            Threads::team_or_pool(team),
            parts,
            |k, (buf, half_k, loss)| {
                let (bx, by, m) = &mut buf[0];
                let (ws, g) = &mut half_k[0];
                let (lo, hi) = bounds[k];
                loss[0] = half(k, lo, hi, (bx, by, m), ws, g);
            },
        );
        let [l0, l1] = losses;
        let (w0, w1) = (h0 as f32 / b as f32, (b - h0) as f32 / b as f32);
        self.mix = [w0, w1];
        self.sizes = [h0, b - h0];
        Ok(w0 * l0 + w1 * l1)
    }

    /// The minibatch gradient of the last [`Trainer::batch_grad`]: its two halves' gradients
    /// with the weights that mix them (except the weights of deferred layers).
    fn grads(&self) -> [(&Gradients, f32); 2] {
        [
            (&self.halves[0].1, self.mix[0]),
            (&self.halves[1].1, self.mix[1]),
        ]
    }

    /// Rows `row0 ..` of deferred layer `l`'s minibatch weight gradient into `out`
    /// (row-major): `Σ_k mix_k · dZ_k[rows] · A_kᵀ` over the halves `k`.
    fn weight_grad_rows(&self, l: usize, row0: usize, out: &mut [f32]) {
        let (n_in, n_out) = self.dims[l];
        let rows = out.len() / n_in;
        let mut dst = MatMut::from_row_major_slice_mut(out, rows, n_in);
        let mut first = 0;
        let mut accum = Accum::Replace;
        for k in 0..2 {
            let nb = self.sizes[k];
            if nb == 0 {
                continue;
            }
            let ws = &self.halves[k].0;
            let dz = MatRef::from_column_major_slice(&ws.kept_dz(l)[..n_out * nb], n_out, nb)
                .subrows(row0, rows);
            let input: &[f32] = if l == 0 {
                &self.bx[first * n_in..(first + nb) * n_in]
            } else {
                &ws.layer_input(l)[..n_in * nb]
            };
            let a = MatRef::from_column_major_slice(input, n_in, nb).transpose();
            matmul(dst.as_mut(), accum, dz, a, self.mix[k], Par::Seq);
            accum = Accum::Add;
            first += nb;
        }
    }

    /// One optimiser step on the last minibatch's gradient.
    fn update(&self, opt: &mut Optimizer, model: &mut MaskedMlp, lr: f32, team: &Team) {
        let rows = |l: usize, row0: usize, out: &mut [f32]| self.weight_grad_rows(l, row0, out);
        let deferred = Deferred {
            from: DEFER_FROM,
            rows: &rows,
            slots: &self.slots,
        };
        opt.step_mixed(
            model,
            self.grads(),
            lr,
            Threads::Team(team),
            Some(&deferred),
        );
    }
}

/// Inverted-dropout training masks: each entry 1 with probability `1 - p`, else 0.
fn fill_dropout(masks: &mut [f32], p: f32, rng: &mut Rng) {
    if p == 0.5 {
        for chunk in masks.chunks_mut(64) {
            let bits = rng.next_u64();
            for (j, m) in chunk.iter_mut().enumerate() {
                *m = ((bits >> j) & 1) as f32;
            }
        }
    } else {
        let keep = 1.0 - f64::from(p);
        for m in masks.iter_mut() {
            *m = if rng.uniform() < keep { 1.0 } else { 0.0 };
        }
    }
}

fn shuffle(idx: &mut [usize], rng: &mut Rng) {
    for i in (1..idx.len()).rev() {
        let j = rng.below(i as u64 + 1) as usize;
        idx.swap(i, j);
    }
}

fn check_data(model: &MaskedMlp, data: &Dataset, batch_size: usize) -> Result<()> {
    check_len("dataset input width (model n_in)", model.n_in(), data.n_in)?;
    check_len(
        "dataset output width (model n_out)",
        model.n_out(),
        data.n_out,
    )?;
    if batch_size == 0 {
        return Err(Error::InvalidArgument {
            name: "batch_size",
            reason: "must be at least 1".into(),
        });
    }
    if data.is_empty() {
        return Err(Error::InvalidArgument {
            name: "dataset",
            reason: "has no samples".into(),
        });
    }
    Ok(())
}

/// Multi-task training: pool every task, shuffle, minibatch Adam with dropout at the
/// model's mask layout. `progress` is called after every minibatch.
///
/// # Examples
///
/// ```
/// use smcd_core::train::{Dataset, MultiTaskConfig, evaluate_mse, init_mlp, train_multitask};
/// use smcd_core::{Activation, MaskSpec};
///
/// # fn main() -> smcd_core::Result<()> {
/// // y = sin(x) from 200 samples, a 1 → 32 → 32 → 1 network.
/// let x: Vec<f32> = (0..200).map(|i| i as f32 / 100.0 - 1.0).collect();
/// let y: Vec<f32> = x.iter().map(|v| v.sin()).collect();
/// let data = Dataset::single_task(x, y, 1, 1)?;
/// let mut model = init_mlp(&[1, 32, 32, 1], Activation::Relu, 0.1, MaskSpec::Last, 0)?;
/// let before = evaluate_mse(&model, &data, 0..data.len())?;
/// let config = MultiTaskConfig { epochs: 30, batch_size: 16, lr: 1e-2, seed: 0 };
/// let report = train_multitask(&mut model, &data, &config, &mut |_| {})?;
/// assert_eq!(report.epoch_losses.len(), 30);
/// assert!(evaluate_mse(&model, &data, 0..data.len())? < before / 4.0);
/// # Ok(()) }
/// ```
pub fn train_multitask(
    model: &mut MaskedMlp,
    data: &Dataset,
    config: &MultiTaskConfig,
    progress: &mut dyn FnMut(&TrainProgress),
) -> Result<TrainReport> {
    if let Some(st) = model.standardization.take() {
        // The network trains on standardised data; the model keeps its statistics.
        let result = data
            .standardized(&st)
            .and_then(|net_data| train_multitask(model, &net_data, config, progress));
        model.standardization = Some(st);
        return result;
    }
    check_data(model, data, config.batch_size)?;
    let start = std::time::Instant::now();
    let mut trainer = Trainer::new(model, config.batch_size);
    let mut opt = Optimizer::new(OptimizerKind::Adam, TrainableLayers::All, model);
    let mut idx: Vec<usize> = (0..data.len()).collect();
    let per_epoch = data.len().div_ceil(config.batch_size);
    let mut epoch_losses = Vec::with_capacity(config.epochs);
    let mut epoch_seconds = Vec::with_capacity(config.epochs);
    for epoch in 0..config.epochs {
        let epoch_start = std::time::Instant::now();
        let mut rng = Rng::stream(config.seed, Domain::User, epoch as u64, u64::MAX);
        shuffle(&mut idx, &mut rng);
        let mut total = 0.0f64;
        let mut seen = 0usize;
        for (bi, batch) in idx.chunks(config.batch_size).enumerate() {
            let mut mrng = Rng::stream(config.seed, Domain::User, epoch as u64, bi as u64);
            // One team per minibatch: its halves and the update run on threads that stay
            // awake between them.
            let loss = run_team(|team| -> Result<f32> {
                let loss = trainer.batch_grad(model, data, batch, &mut mrng, Some(team))?;
                trainer.update(&mut opt, model, config.lr, team);
                Ok(loss)
            })?;
            total += f64::from(loss) * batch.len() as f64;
            seen += batch.len();
            progress(&TrainProgress {
                epoch,
                epochs: config.epochs,
                done: bi + 1,
                per_epoch,
                loss: (total / seen as f64) as f32,
            });
        }
        epoch_losses.push((total / seen as f64) as f32);
        epoch_seconds.push(epoch_start.elapsed().as_secs_f64());
    }
    let secs = start.elapsed().as_secs_f64();
    let samples_per_s = (config.epochs * data.len()) as f64 / secs.max(1e-9);
    Ok(TrainReport {
        epoch_losses,
        samples_per_s,
        steady_samples_per_s: steady_rate(&epoch_seconds, data.len(), samples_per_s),
        epoch_seconds,
    })
}

/// Reptile (first-order meta-learning): for each task in a shuffled order, run
/// `inner_epochs` of SGD with dropout on a copy, then move the weights toward the copy by
/// `ε`, annealed linearly from `outer_lr_start` to `outer_lr_end` over the run.
pub fn train_reptile(
    model: &mut MaskedMlp,
    data: &Dataset,
    config: &ReptileConfig,
    progress: &mut dyn FnMut(&TrainProgress),
) -> Result<TrainReport> {
    if let Some(st) = model.standardization.take() {
        // The network trains on standardised data; the model keeps its statistics.
        let result = data
            .standardized(&st)
            .and_then(|net_data| train_reptile(model, &net_data, config, progress));
        model.standardization = Some(st);
        return result;
    }
    check_data(model, data, config.batch_size)?;
    let start = std::time::Instant::now();
    let mut trainer = Trainer::new(model, config.batch_size);
    let mut inner = model.clone();
    let mut sgd = Optimizer::new(OptimizerKind::Sgd, TrainableLayers::All, model);
    let n_tasks = data.n_tasks();
    let total_outer = (config.epochs * n_tasks).max(1);
    let mut order: Vec<usize> = (0..n_tasks).collect();
    let mut idx: Vec<usize> = Vec::new();
    let mut epoch_losses = Vec::with_capacity(config.epochs);
    let mut samples = 0usize;
    let mut epoch_seconds = Vec::with_capacity(config.epochs);
    for epoch in 0..config.epochs {
        let epoch_start = std::time::Instant::now();
        let mut rng = Rng::stream(config.seed, Domain::User, epoch as u64, u64::MAX);
        shuffle(&mut order, &mut rng);
        let mut total = 0.0f64;
        let mut seen = 0usize;
        for (ti, &task) in order.iter().enumerate() {
            let outer = epoch * n_tasks + ti;
            let frac = outer as f32 / total_outer as f32;
            let eps = config.outer_lr_start + (config.outer_lr_end - config.outer_lr_start) * frac;
            inner.clone_from(model);
            let range = data.task_range(task);
            for ie in 0..config.inner_epochs {
                idx.clear();
                idx.extend(range.clone());
                let mut trng = Rng::stream(
                    config.seed,
                    Domain::User,
                    outer as u64,
                    (ie as u64) << 32 | 0xFFFF_FFFF,
                );
                shuffle(&mut idx, &mut trng);
                for (bi, batch) in idx.chunks(config.batch_size).enumerate() {
                    let mut mrng = Rng::stream(
                        config.seed,
                        Domain::User,
                        outer as u64,
                        (ie as u64) << 32 | bi as u64,
                    );
                    let loss = run_team(|team| -> Result<f32> {
                        let loss =
                            trainer.batch_grad(&inner, data, batch, &mut mrng, Some(team))?;
                        trainer.update(&mut sgd, &mut inner, config.inner_lr, team);
                        Ok(loss)
                    })?;
                    total += f64::from(loss) * batch.len() as f64;
                    seen += batch.len();
                    samples += batch.len();
                }
            }
            // θ ← θ + ε (φ − θ)
            for ((w, b), l) in model.params_mut().zip(inner.layers()) {
                for (p, &q) in w.iter_mut().zip(l.weight()) {
                    *p += eps * (q - *p);
                }
                for (p, &q) in b.iter_mut().zip(l.bias()) {
                    *p += eps * (q - *p);
                }
            }
            progress(&TrainProgress {
                epoch,
                epochs: config.epochs,
                done: ti + 1,
                per_epoch: n_tasks,
                loss: (total / seen.max(1) as f64) as f32,
            });
        }
        epoch_losses.push((total / seen.max(1) as f64) as f32);
        epoch_seconds.push(epoch_start.elapsed().as_secs_f64());
    }
    let secs = start.elapsed().as_secs_f64();
    let samples_per_s = samples as f64 / secs.max(1e-9);
    // Every epoch visits every task's samples `inner_epochs` times.
    let per_epoch = samples / config.epochs.max(1);
    Ok(TrainReport {
        epoch_losses,
        samples_per_s,
        steady_samples_per_s: steady_rate(&epoch_seconds, per_epoch, samples_per_s),
        epoch_seconds,
    })
}

/// Mean squared error of the eval-mode network over a dataset (or a task's samples), in
/// the data's (raw) target units.
pub fn evaluate_mse(
    model: &MaskedMlp,
    data: &Dataset,
    range: std::ops::Range<usize>,
) -> Result<f32> {
    check_len("dataset input width (model n_in)", model.n_in(), data.n_in)?;
    check_len(
        "dataset output width (model n_out)",
        model.n_out(),
        data.n_out,
    )?;
    let (n_in, n_out) = (data.n_in, data.n_out);
    let mut ws = Workspace::default();
    let mut out = vec![0.0f32; 256 * n_out];
    let mut total = 0.0f64;
    let mut i = range.start;
    while i < range.end {
        let b = (range.end - i).min(256);
        model.forward_into(
            &data.x[i * n_in..(i + b) * n_in],
            b,
            Mask::Eval,
            &mut out[..b * n_out],
            &mut ws,
        )?;
        for (p, t) in out[..b * n_out]
            .iter()
            .zip(&data.y[i * n_out..(i + b) * n_out])
        {
            total += f64::from(p - t).powi(2);
        }
        i += b;
    }
    Ok((total / (range.len().max(1) * n_out) as f64) as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A minibatch step of the trainer (two halves, the wide layer's gradient formed by
    /// blocks inside the update) equals the plain one: the full-batch gradient of
    /// `loss_and_grad` under the same masks, then `Optimizer::step`; the same on pools of
    /// 1 and 2 threads, bit for bit.
    #[test]
    fn trainer_step_equals_full_batch_gradient_step() {
        let model = init_mlp(&[2, 300, 300, 2], Activation::Relu, 0.5, MaskSpec::All, 1).unwrap();
        assert!(model.layers()[1].weight().len() >= DEFER_FROM);
        let mut rng = Rng::from_seed(2);
        let n = 80;
        let x: Vec<f32> = (0..2 * n).map(|_| rng.normal() as f32).collect();
        let y: Vec<f32> = (0..2 * n).map(|_| rng.normal() as f32).collect();
        let data = Dataset::single_task(x, y, 2, 2).unwrap();
        // 37 samples: halves of 19 and 18, mixed by their sizes.
        let idx: Vec<usize> = (0..37).map(|i| (i * 7) % n).collect();
        let d = model.mask_dim();
        let lr = 1e-2;
        for kind in [OptimizerKind::Sgd, OptimizerKind::Adam] {
            let step = |threads: usize| {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                pool.install(|| {
                    let mut m = model.clone();
                    let mut trainer = Trainer::new(&m, 64);
                    let mut opt = Optimizer::new(kind, TrainableLayers::All, &m);
                    run_team(|team| {
                        let mut r = Rng::from_seed(3);
                        trainer
                            .batch_grad(&m, &data, &idx, &mut r, Some(team))
                            .unwrap();
                        trainer.update(&mut opt, &mut m, lr, team);
                    });
                    let masks = trainer.masks[..idx.len() * d].to_vec();
                    (m, opt, masks)
                })
            };
            let (m1, opt1, masks) = step(2);
            let (m1b, opt1b, _) = step(1);
            assert_eq!(m1, m1b, "{kind:?}: 1 and 2 threads differ");
            assert_eq!(opt1.m, opt1b.m);

            let mut m2 = model.clone();
            let mut opt2 = Optimizer::new(kind, TrainableLayers::All, &m2);
            let bx: Vec<f32> = idx
                .iter()
                .flat_map(|&i| data.x()[2 * i..2 * i + 2].to_vec())
                .collect();
            let by: Vec<f32> = idx
                .iter()
                .flat_map(|&i| data.y()[2 * i..2 * i + 2].to_vec())
                .collect();
            let mut g = Gradients::zeros_like(&m2);
            let mut ws = Workspace::default();
            m2.loss_and_grad(
                &bx,
                &by,
                idx.len(),
                Mask::PerSample(&masks),
                &mut g,
                &mut ws,
            )
            .unwrap();
            opt2.step(&mut m2, &g, lr);
            // SGD: the parameters; Adam: the first moments, (1 - β1) times the gradient
            // (its first update is about ±lr whatever the gradient's size).
            let (got, want): (Vec<f32>, Vec<f32>) = match kind {
                OptimizerKind::Sgd => (flat_params(&m1), flat_params(&m2)),
                OptimizerKind::Adam => (flat_grads(&opt1.m), flat_grads(&opt2.m)),
            };
            let scale = want.iter().fold(0.0f32, |a, v| a.max(v.abs()));
            assert!(scale > 0.0);
            for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                assert!(
                    (a - b).abs() <= 1e-5 * scale,
                    "{kind:?}, entry {i}: {a} vs {b} (scale {scale})"
                );
            }
        }
    }

    /// The steady rate is taken from the median epoch after the first.
    #[test]
    fn steady_rate_skips_the_first_epoch() {
        assert_eq!(steady_rate(&[9.0, 1.0, 4.0, 2.0], 100, 7.0), 50.0);
        assert_eq!(steady_rate(&[9.0, 1.0, 3.0], 100, 7.0), 50.0);
        assert_eq!(steady_rate(&[9.0], 100, 7.0), 7.0);
        assert_eq!(steady_rate(&[], 100, 7.0), 7.0);
    }

    /// Reptile's steady rate counts its `inner_epochs` passes over the data per epoch.
    #[test]
    fn reptile_steady_rate_counts_inner_epochs() {
        let model = init_mlp(&[2, 8, 2], Activation::Relu, 0.5, MaskSpec::Last, 1).unwrap();
        let x: Vec<f32> = (0..40).map(|i| (i as f32 * 0.37).sin()).collect();
        let y: Vec<f32> = x.iter().map(|v| v * 0.5).collect();
        let data = Dataset::new(x, y, 2, 2, vec![0, 10, 20]).unwrap();
        let config = ReptileConfig {
            epochs: 3,
            inner_epochs: 2,
            ..Default::default()
        };
        let mut m = model.clone();
        let r = train_reptile(&mut m, &data, &config, &mut |_| {}).unwrap();
        let mut t = r.epoch_seconds[1..].to_vec();
        t.sort_by(f64::total_cmp);
        let want = (2 * data.len()) as f64 / (0.5 * (t[0] + t[1]));
        assert!(
            (r.steady_samples_per_s - want).abs() <= 1e-9 * want,
            "{} vs {want}",
            r.steady_samples_per_s
        );
    }

    fn flat_params(m: &MaskedMlp) -> Vec<f32> {
        m.layers()
            .iter()
            .flat_map(|l| l.weight().iter().chain(l.bias()).copied())
            .collect()
    }

    fn flat_grads(g: &Gradients) -> Vec<f32> {
        g.weights
            .iter()
            .chain(&g.biases)
            .flatten()
            .copied()
            .collect()
    }
}
