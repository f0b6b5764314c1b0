//! What the two-link arm's masks know about its link lengths (appendix A.5).
//!
//! For held-out arms (link lengths drawn from a [`TaskDistribution`]), the SMCD filter on
//! a multi-task network observes a motor-babbling burn-in; its MMSE mask then stands for
//! the arm. The *top-k accuracy* is the fraction of arms whose nearest other arm in
//! link-length space (Euclidean on `(l1, l2)`) is among their `k` nearest arms in mask
//! space (Euclidean on the masks), for several latent widths (the networks' hidden width,
//! which is the mask dimension: the mask sits on the last hidden layer). A random ranking
//! scores `k / (n - 1)` with `n` arms, reported as `chance`. Ties as in [`crate::knn`].
//!
//! The networks are trained like `smcd run`'s (`2 → latent × depth → 2`, ReLU, dropout
//! 0.5 on the last hidden layer, multi-task Adam on motor babbling, the same data sizes
//! and epochs). The default took 233 s on 2 cores shared with other work (load average
//! 8–10), 154 s of it training the 512-wide network.
//!
//! ## Determinism
//! Arm `t`'s trajectory and filter seed depend only on the protocol seed and `t` (the
//! held-out streams of [`crate::experiments::lookahead_grid`]); (width, arm) units run in
//! parallel and the result is the same for any number of threads.

use std::sync::Arc;

use serde::{Deserialize, Serialize};
use smcd_core::train::{self, Dataset};
use smcd_core::{
    Activation, Error, FilterConfig, MaskSpec, MaskedMlp, MultiTaskConfig, Result, SmcdFilter,
    TrainProgress, TrainReport,
};

use crate::knn::{self, Points};
use crate::protocol::{Progress, map_units};
use crate::two_link::{
    BABBLING_STEP_STD_RAD, BabblingConfig, OBS_NOISE_STD_M, TaskDistribution, babbling_dataset,
    check_nonneg, heldout_trajectory, tag,
};

/// Settings of the link-length study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinkMaskConfig {
    /// Latent widths: one network per width, `depth` hidden layers of that width.
    pub latent_widths: Vec<usize>,
    /// Hidden layers of each network.
    pub depth: usize,
    /// Dropout rate on the last hidden layer.
    pub dropout: f32,
    /// The training set (shared by every width).
    pub data: BabblingConfig,
    /// Multi-task training of each network.
    pub training: MultiTaskConfig,
    /// Seed of the initial weights.
    pub init_seed: u64,
    /// Held-out arms.
    pub n_arms: usize,
    /// Burn-in: babbling steps the filter observes before its mask is read.
    pub burn_in_steps: usize,
    /// Where the held-out arms come from.
    pub tasks: TaskDistribution,
    /// Babbling increment standard deviation of the burn-in.
    pub step_std_rad: f64,
    /// Observation noise of the burn-in.
    pub obs_noise_std_m: f64,
    /// SMCD's filter.
    pub filter: FilterConfig,
    /// Whether every arm's filter starts from the same particles and draws the same random
    /// numbers (`filter.seed`), so that masks differ by what the arms show and not by the
    /// filters' luck; otherwise each arm's seed is `filter.seed` mixed with the arm's.
    pub shared_filter_seed: bool,
    /// The `k` of the top-k accuracy.
    pub ks: Vec<usize>,
    /// Seed of the held-out arms, their trajectories and filters.
    pub seed: u64,
}

impl Default for LinkMaskConfig {
    /// Widths 64, 128, 256, 512 (2 hidden layers), each trained as `smcd run` trains its
    /// models: 200 training arms × 50 episodes × 10 steps, 20 epochs of Adam at lr 1e-3,
    /// batch 64. 100 held-out arms, 50 burn-in steps, 1000 particles, flip 0.001, σ =
    /// 0.05 m, one shared filter seed; k = 1..10. The arm does not change during the
    /// burn-in, so the filter drifts slowly (`smcd run`'s flip 0.01 tracks a changing
    /// arm) and gets more particles and steps than the look-ahead's.
    fn default() -> Self {
        LinkMaskConfig {
            latent_widths: vec![64, 128, 256, 512],
            depth: 2,
            dropout: 0.5,
            data: BabblingConfig {
                n_tasks: 200,
                episodes_per_task: 50,
                ..BabblingConfig::default()
            },
            training: MultiTaskConfig {
                epochs: 20,
                batch_size: 64,
                lr: 1e-3,
                seed: 0,
            },
            init_seed: 0,
            n_arms: 100,
            burn_in_steps: 50,
            tasks: TaskDistribution::default(),
            step_std_rad: BABBLING_STEP_STD_RAD,
            obs_noise_std_m: OBS_NOISE_STD_M,
            filter: FilterConfig {
                n_particles: 1000,
                flip_prob: 0.001,
                sigma_obs: 0.05.into(),
                ..FilterConfig::default()
            },
            shared_filter_seed: true,
            ks: (1..=10).collect(),
            seed: 1,
        }
    }
}

impl LinkMaskConfig {
    /// The appendix's sizes: the paper-scale 1000 arms × 150 episodes, 100 epochs at lr 1e-4,
    /// batch 64 (A.1), widths 64 to 1024, 200 held-out arms.
    pub fn paper() -> Self {
        LinkMaskConfig {
            latent_widths: vec![64, 128, 256, 512, 1024],
            data: BabblingConfig::default(),
            training: MultiTaskConfig {
                epochs: 100,
                batch_size: 64,
                lr: 1e-4,
                seed: 0,
            },
            n_arms: 200,
            ..Self::default()
        }
    }

    /// `Ok` if usable, else an error naming the setting.
    pub fn validate(&self) -> Result<()> {
        let invalid = |name, reason: String| Err(Error::InvalidArgument { name, reason });
        if self.latent_widths.is_empty() || self.latent_widths.contains(&0) {
            return invalid(
                "latent_widths",
                format!(
                    "needs at least one entry, each >= 1, got {:?}",
                    self.latent_widths
                ),
            );
        }
        if self.depth == 0 {
            return invalid("depth", "must be at least 1".into());
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(Error::InvalidDropout {
                value: f64::from(self.dropout),
            });
        }
        if self.training.epochs == 0 || self.training.batch_size == 0 {
            return invalid(
                "training",
                format!(
                    "epochs and batch_size must be at least 1, got {} and {}",
                    self.training.epochs, self.training.batch_size
                ),
            );
        }
        if !(self.training.lr.is_finite() && self.training.lr > 0.0) {
            return invalid(
                "training.lr",
                format!("must be finite and > 0, got {}", self.training.lr),
            );
        }
        if self.n_arms < 2 {
            return invalid(
                "n_arms",
                format!(
                    "needs at least 2 arms (each needs a neighbour), got {}",
                    self.n_arms
                ),
            );
        }
        if self.burn_in_steps == 0 {
            return invalid("burn_in_steps", "must be at least 1".into());
        }
        if self.ks.is_empty() || self.ks.contains(&0) {
            return invalid(
                "ks",
                format!("needs at least one entry, each >= 1, got {:?}", self.ks),
            );
        }
        self.tasks.validate()?;
        check_nonneg("step_std_rad", self.step_std_rad)?;
        check_nonneg("obs_noise_std_m", self.obs_noise_std_m)
    }

    /// The training set.
    pub fn training_data(&self) -> Result<Dataset> {
        babbling_dataset(&self.data)
    }

    /// The untrained network of width `latent`.
    pub fn init(&self, latent: usize) -> Result<MaskedMlp> {
        self.validate()?;
        let mut widths = vec![2];
        widths.extend(std::iter::repeat_n(latent, self.depth));
        widths.push(2);
        train::init_mlp(
            &widths,
            Activation::Relu,
            self.dropout,
            MaskSpec::Last,
            self.init_seed,
        )
    }
}

/// Train the network of width `latent` on `data` (from [`LinkMaskConfig::training_data`]).
///
/// # Errors
/// A bad configuration or dataset.
pub fn train_link_model(
    config: &LinkMaskConfig,
    data: &Dataset,
    latent: usize,
    progress: &mut dyn FnMut(&TrainProgress),
) -> Result<(MaskedMlp, TrainReport)> {
    let mut model = config.init(latent)?;
    let report = train::train_multitask(&mut model, data, &config.training, progress)?;
    Ok((model, report))
}

/// One (latent width, k) cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinkMaskRow {
    /// Latent width (the mask dimension).
    pub latent: usize,
    /// `k`.
    pub k: usize,
    /// Fraction of arms whose link-space nearest neighbour is among their `k` nearest in
    /// mask space.
    pub accuracy: f64,
    /// `min(k, n_arms - 1) / (n_arms - 1)`, a random ranking's accuracy.
    pub chance: f64,
}

/// The study's result: rows by model in the given order, then `k` in the listed order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinkMaskResult {
    /// The configuration.
    pub config: LinkMaskConfig,
    /// The rows.
    pub rows: Vec<LinkMaskRow>,
}

impl LinkMaskResult {
    /// The row of `(latent, k)`.
    pub fn row(&self, latent: usize, k: usize) -> Option<&LinkMaskRow> {
        self.rows.iter().find(|r| r.latent == latent && r.k == k)
    }
}

/// The MMSE mask of each held-out arm after the burn-in, and the arms' link lengths
/// (`n_arms × 2`), for one network.
///
/// # Errors
/// A bad configuration, a network that is not `2 → … → 2`, or bad filter settings.
pub fn link_masks(
    model: &Arc<MaskedMlp>,
    config: &LinkMaskConfig,
    progress: Progress<'_>,
) -> Result<(Vec<f32>, Vec<f64>)> {
    config.validate()?;
    if model.n_in() != 2 || model.n_out() != 2 {
        return Err(Error::ShapeMismatch {
            what: "network widths (two-link arm: 2 in, 2 out)".into(),
            expected: "[2, 2]".into(),
            got: format!("[{}, {}]", model.n_in(), model.n_out()),
        });
    }
    SmcdFilter::new(Arc::clone(model), config.filter.clone())?;
    let arms = map_units(config.n_arms, progress, |t| arm_mask(model, config, t))?;
    let mut masks = Vec::with_capacity(config.n_arms * model.mask_dim());
    let mut links = Vec::with_capacity(2 * config.n_arms);
    for (m, l) in arms {
        masks.extend(m);
        links.extend(l);
    }
    Ok((masks, links))
}

/// Arm `t`'s mask after the burn-in, and its link lengths.
fn arm_mask(
    model: &Arc<MaskedMlp>,
    config: &LinkMaskConfig,
    t: usize,
) -> Result<(Vec<f32>, [f64; 2])> {
    let traj = heldout_trajectory(
        config.seed,
        t,
        &config.tasks,
        config.burn_in_steps,
        config.step_std_rad,
        config.obs_noise_std_m,
    )?;
    let seed = if config.shared_filter_seed {
        config.filter.seed
    } else {
        // The unit seed of held-out task t in the two-link look-ahead.
        let unit = tag::stream(config.seed, tag::ADAPTER_SEED, t as u64, 1).next_u64();
        crate::methods::mix_seed(config.filter.seed, unit)
    };
    let cfg = FilterConfig {
        seed,
        ..config.filter.clone()
    };
    let mut filter = SmcdFilter::new(Arc::clone(model), cfg)?;
    for s in 0..traj.len() {
        filter.step(traj.q(s), traj.obs(s))?;
    }
    Ok((
        filter.mmse_mask().to_vec(),
        [traj.links.l1_m, traj.links.l2_m],
    ))
}

/// Top-k accuracy of every network's masks (module docs). `progress` counts (network,
/// arm) units.
///
/// # Errors
/// No networks, a bad configuration, or a network that is not `2 → … → 2`.
pub fn link_mask_top_k(
    models: &[Arc<MaskedMlp>],
    config: &LinkMaskConfig,
    progress: Progress<'_>,
) -> Result<LinkMaskResult> {
    config.validate()?;
    if models.is_empty() {
        return Err(Error::InvalidArgument {
            name: "models",
            reason: "needs at least one network".into(),
        });
    }
    let n = config.n_arms;
    let total = models.len() * n;
    let done = std::sync::atomic::AtomicUsize::new(0);
    let counted = |_: usize, _: usize| {
        let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        progress(d, total);
    };
    let arms: Vec<usize> = (0..n).collect();
    let mut rows = Vec::with_capacity(models.len() * config.ks.len());
    for model in models {
        let (masks, links) = link_masks(model, config, &counted)?;
        let d = model.mask_dim();
        let masks: Vec<f64> = masks.iter().map(|&m| f64::from(m)).collect();
        let acc = knn::top_k_accuracy(
            &Points::new(&masks, d)?,
            &Points::new(&links, 2)?,
            &arms,
            &arms,
            &config.ks,
        )?;
        for (&k, accuracy) in config.ks.iter().zip(acc) {
            rows.push(LinkMaskRow {
                latent: d,
                k,
                accuracy,
                chance: k.min(n - 1) as f64 / (n - 1) as f64,
            });
        }
    }
    Ok(LinkMaskResult {
        config: config.clone(),
        rows,
    })
}
