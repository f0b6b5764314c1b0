//! Behaviour cloning of the pilots: dropout MLPs `state → command`, trained multi-task
//! (M: every operator's steps pooled) and with Reptile (R: one task per operator), on
//! standardised states.
//!
//! ## Input standardisation
//! The state's entries live on very different scales (positions with a spread of about
//! 3 m, angles of 0.07 rad, the platform's half-extents of 0.1 m, measured on the
//! default dataset), so the networks see each state entry minus its mean over the
//! training steps, divided by its standard deviation there ([`InputScaling`], fitted on
//! the training split only). Commands (sticks in `[-1, 1]`) are not scaled: every
//! prediction, error and observation noise σ is in stick units. [`ScaledAdapter`] puts
//! the scaling in front of any [`Adapter`], so protocols hand it raw states.
//!
//! ## Networks
//! `16 → hidden… → 4`, ReLU, dropout `p` on the last hidden layer (where SMCD's mask
//! sits: its dimension is the last hidden width), PyTorch-style initialisation
//! ([`train::init_mlp`]); the M and R networks start from the same weights and see the
//! same data.

use std::sync::Arc;

use serde::{Deserialize, Serialize};
use smcd_core::train::{self, Dataset};
use smcd_core::{
    Activation, Adapter, Error, MaskSpec, MaskedMlp, MultiTaskConfig, ReptileConfig, Result,
    TrainProgress, TrainReport,
};

use super::dataset::{DroneDataset, Split};
use super::state::{COMMAND_DIM, STATE_DIM};
use crate::protocol::{Progress, map_units};

/// Per-entry standardisation of the state: `(x - mean) / std`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputScaling {
    /// Mean of each state entry over the training steps.
    pub mean: Vec<f32>,
    /// Its standard deviation (1 where the entry is constant, so it passes unscaled).
    pub std: Vec<f32>,
}

impl InputScaling {
    /// Mean and population standard deviation of every input entry of `data`, summed in
    /// `f64` in sample order.
    ///
    /// # Errors
    /// An empty dataset.
    pub fn fit(data: &Dataset) -> Result<Self> {
        let (n, d) = (data.len(), data.n_in());
        if n == 0 {
            return Err(Error::InvalidArgument {
                name: "dataset",
                reason: "has no samples to fit a scaling on".into(),
            });
        }
        let x = data.x();
        let mut mean = vec![0.0f64; d];
        for row in x.chunks(d) {
            for (m, &v) in mean.iter_mut().zip(row) {
                *m += f64::from(v);
            }
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        let mut var = vec![0.0f64; d];
        for row in x.chunks(d) {
            for ((s, &m), &v) in var.iter_mut().zip(&mean).zip(row) {
                *s += (f64::from(v) - m).powi(2);
            }
        }
        let std = var
            .iter()
            .map(|&s| {
                let s = (s / n as f64).sqrt();
                if s > 1e-6 { s as f32 } else { 1.0 }
            })
            .collect();
        Ok(InputScaling {
            mean: mean.iter().map(|&m| m as f32).collect(),
            std,
        })
    }

    /// Width of the input it scales.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// `out = (x - mean) / std`.
    ///
    /// # Panics
    /// If `x` or `out` does not have [`InputScaling::dim`] entries (a bug in the caller).
    pub fn apply_into(&self, x: &[f32], out: &mut [f32]) {
        assert!(
            x.len() == self.dim() && out.len() == self.dim(),
            "scaling of width {} applied to {} entries into {}",
            self.dim(),
            x.len(),
            out.len()
        );
        for (((o, &v), &m), &s) in out.iter_mut().zip(x).zip(&self.mean).zip(&self.std) {
            *o = (v - m) / s;
        }
    }

    /// The scaled copy of `x` (any number of rows).
    pub fn apply(&self, x: &[f32]) -> Vec<f32> {
        let mut out = vec![0.0; x.len()];
        for (o, r) in out.chunks_mut(self.dim()).zip(x.chunks(self.dim())) {
            self.apply_into(r, o);
        }
        out
    }

    /// `data` with its inputs scaled (targets and tasks unchanged).
    ///
    /// # Errors
    /// `data`'s input width differs from the scaling's.
    pub fn scale_dataset(&self, data: &Dataset) -> Result<Dataset> {
        if data.n_in() != self.dim() {
            return Err(Error::ShapeMismatch {
                what: "dataset input width (scaling width)".into(),
                expected: self.dim().to_string(),
                got: data.n_in().to_string(),
            });
        }
        let offsets = (0..data.n_tasks())
            .map(|t| data.task_range(t).start)
            .chain(std::iter::once(data.len()))
            .collect();
        Dataset::new(
            self.apply(data.x()),
            data.y().to_vec(),
            data.n_in(),
            data.n_out(),
            offsets,
        )
    }
}

/// An [`Adapter`] on raw inputs: it scales every input with an [`InputScaling`] and hands
/// it to the adapter inside (whose model was trained on scaled inputs). Jacobians are
/// with respect to the raw input.
#[derive(Debug)]
pub struct ScaledAdapter<A> {
    inner: A,
    scaling: Arc<InputScaling>,
    scratch: Vec<f32>,
}

impl<A: Adapter> ScaledAdapter<A> {
    /// `inner` behind `scaling`.
    ///
    /// # Errors
    /// The scaling's width differs from the adapter's input width.
    pub fn new(inner: A, scaling: Arc<InputScaling>) -> Result<Self> {
        if scaling.dim() != inner.n_in() {
            return Err(Error::ShapeMismatch {
                what: "input scaling width (adapter n_in)".into(),
                expected: inner.n_in().to_string(),
                got: scaling.dim().to_string(),
            });
        }
        let scratch = vec![0.0; scaling.dim()];
        Ok(ScaledAdapter {
            inner,
            scaling,
            scratch,
        })
    }

    /// The adapter inside.
    pub fn inner(&self) -> &A {
        &self.inner
    }

    fn scale(&mut self, x: &[f32]) -> Result<()> {
        if x.len() != self.scaling.dim() {
            return Err(Error::ShapeMismatch {
                what: "input length (n_in)".into(),
                expected: self.scaling.dim().to_string(),
                got: x.len().to_string(),
            });
        }
        self.scaling.apply_into(x, &mut self.scratch);
        Ok(())
    }
}

impl<A: Adapter> Adapter for ScaledAdapter<A> {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn n_in(&self) -> usize {
        self.inner.n_in()
    }
    fn n_out(&self) -> usize {
        self.inner.n_out()
    }
    fn observe(&mut self, x: &[f32], z: &[f32]) -> Result<()> {
        self.scale(x)?;
        self.inner.observe(&self.scratch, z)
    }
    fn predict_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()> {
        self.scale(x)?;
        self.inner.predict_into(&self.scratch, out)
    }
    fn jacobian_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()> {
        self.scale(x)?;
        self.inner.jacobian_into(&self.scratch, out)?;
        // d/dx f((x - m) / s) = J / s, column by column.
        let n_in = self.n_in();
        for row in out.chunks_mut(n_in) {
            for (j, &s) in row.iter_mut().zip(&self.scaling.std) {
                *j /= s;
            }
        }
        Ok(())
    }
    fn reset(&mut self) -> Result<()> {
        self.inner.reset()
    }
}

/// The behaviour-cloning networks and how they are trained (module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BehaviourConfig {
    /// Hidden layer widths (the paper's 3-layer network has two); SMCD's mask dimension
    /// is the last.
    pub hidden_widths: Vec<usize>,
    /// Dropout rate `p` on the last hidden layer (and the prior of SMCD's masks).
    pub dropout: f32,
    /// Seed of the initial weights (shared by M and R).
    pub init_seed: u64,
    /// Multi-task training (M).
    pub multitask: MultiTaskConfig,
    /// Reptile (R): tasks are operators.
    pub reptile: ReptileConfig,
}

impl Default for BehaviourConfig {
    /// The embedded default: 2 × 256 hidden units, 40 epochs of M (Adam, lr 1e-3, batch
    /// 64) and 40 of R (inner SGD lr 0.02, 1 inner epoch, outer step 0.1 annealed to 0).
    fn default() -> Self {
        BehaviourConfig {
            hidden_widths: vec![256, 256],
            dropout: 0.5,
            init_seed: 0,
            multitask: MultiTaskConfig {
                epochs: 40,
                batch_size: 64,
                lr: 1e-3,
                seed: 0,
            },
            reptile: ReptileConfig {
                epochs: 40,
                ..ReptileConfig::default()
            },
        }
    }
}

impl BehaviourConfig {
    /// The appendix's sizes (B.2, B.4): 2 × 512 hidden units, dropout 0.5, batch 64;
    /// M 400 epochs at lr 1e-4; R 1000 epochs with the two-link arm's inner settings
    /// (inner lr 0.02, 1 inner epoch, outer step 0.1 annealed to 0).
    pub fn paper() -> Self {
        BehaviourConfig {
            hidden_widths: vec![512, 512],
            dropout: 0.5,
            init_seed: 0,
            multitask: MultiTaskConfig {
                epochs: 400,
                batch_size: 64,
                lr: 1e-4,
                seed: 0,
            },
            reptile: ReptileConfig {
                epochs: 1000,
                ..ReptileConfig::default()
            },
        }
    }

    /// Layer widths, input to output.
    pub fn widths(&self) -> Vec<usize> {
        let mut w = vec![STATE_DIM];
        w.extend(&self.hidden_widths);
        w.push(COMMAND_DIM);
        w
    }

    /// `Ok` if every setting is usable, else the error naming it.
    pub fn validate(&self) -> Result<()> {
        let invalid = |name, reason: String| Err(Error::InvalidArgument { name, reason });
        if self.hidden_widths.is_empty() || self.hidden_widths.contains(&0) {
            return invalid(
                "hidden_widths",
                format!(
                    "needs at least one layer, each >= 1, got {:?}",
                    self.hidden_widths
                ),
            );
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(Error::InvalidDropout {
                value: f64::from(self.dropout),
            });
        }
        let m = &self.multitask;
        for (name, v) in [
            ("multitask.epochs", m.epochs),
            ("multitask.batch_size", m.batch_size),
            ("reptile.epochs", self.reptile.epochs),
            ("reptile.batch_size", self.reptile.batch_size),
            ("reptile.inner_epochs", self.reptile.inner_epochs),
        ] {
            if v == 0 {
                return invalid(name, "must be at least 1".into());
            }
        }
        for (name, v) in [
            ("multitask.lr", m.lr),
            ("reptile.inner_lr", self.reptile.inner_lr),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return invalid(name, format!("must be finite and > 0, got {v}"));
            }
        }
        for (name, v) in [
            ("reptile.outer_lr_start", self.reptile.outer_lr_start),
            ("reptile.outer_lr_end", self.reptile.outer_lr_end),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return invalid(name, format!("must lie in [0, 1], got {v}"));
            }
        }
        Ok(())
    }

    /// The untrained network (the same for M and R).
    pub fn init(&self) -> Result<MaskedMlp> {
        self.validate()?;
        train::init_mlp(
            &self.widths(),
            Activation::Relu,
            self.dropout,
            MaskSpec::Last,
            self.init_seed,
        )
    }
}

/// The trained M and R networks and the scaling in front of them.
#[derive(Debug, Clone)]
pub struct DroneModels {
    /// The multi-task network (on scaled states).
    pub multitask: Arc<MaskedMlp>,
    /// The Reptile network (on scaled states).
    pub reptile: Arc<MaskedMlp>,
    /// The state scaling both were trained with.
    pub scaling: Arc<InputScaling>,
}

impl DroneModels {
    /// The networks as the method registry's [`Models`](crate::methods::Models) (the
    /// scaling stays here: [`DroneMethodFactory`](super::methods::DroneMethodFactory) puts
    /// it in front).
    pub fn registry_models(&self) -> crate::methods::Models {
        crate::methods::Models::new(Arc::clone(&self.multitask), Arc::clone(&self.reptile))
    }
}

/// What training one network did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelReport {
    /// The optimiser's report (losses with dropout, rates).
    pub train: TrainReport,
    /// Eval-mode MSE of the commands over the training steps (stick units²).
    pub train_mse: f32,
    /// Eval-mode MSE over the known operators' held-out steps (NaN if there are none).
    pub heldout_mse: f32,
    /// Wall time of training, in seconds.
    pub seconds: f64,
}

/// What [`train_models`] did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingReport {
    /// Training samples (steps of the training split).
    pub samples: usize,
    /// Tasks (known operators).
    pub tasks: usize,
    /// Multi-task network.
    pub multitask: ModelReport,
    /// Reptile network.
    pub reptile: ModelReport,
}

/// Train the M and R networks on the training split of `data` (module docs). `progress`
/// gets `"M"` or `"R"` and the optimiser's progress after every minibatch (M) or task (R).
/// Deterministic under the config's seeds for any number of threads.
///
/// # Errors
/// A bad configuration, or a dataset without training trajectories.
pub fn train_models(
    data: &DroneDataset,
    config: &BehaviourConfig,
    progress: &mut dyn FnMut(&str, &TrainProgress),
) -> Result<(DroneModels, TrainingReport)> {
    config.validate()?;
    let raw = data.training_data(Split::Train)?;
    let scaling = InputScaling::fit(&raw)?;
    let train_set = scaling.scale_dataset(&raw)?;
    let heldout = match data.training_data(Split::KnownHeldout) {
        Ok(d) => Some(scaling.scale_dataset(&d)?),
        Err(_) => None,
    };
    let init = config.init()?;
    let evaluate = |model: &MaskedMlp, report: TrainReport, seconds: f64| -> Result<ModelReport> {
        let train_mse = train::evaluate_mse(model, &train_set, 0..train_set.len())?;
        let heldout_mse = match &heldout {
            Some(h) => train::evaluate_mse(model, h, 0..h.len())?,
            None => f32::NAN,
        };
        Ok(ModelReport {
            train: report,
            train_mse,
            heldout_mse,
            seconds,
        })
    };

    let start = std::time::Instant::now();
    let mut multitask = init.clone();
    let report = train::train_multitask(&mut multitask, &train_set, &config.multitask, &mut |p| {
        progress("M", p)
    })?;
    let m_report = evaluate(&multitask, report, start.elapsed().as_secs_f64())?;

    let start = std::time::Instant::now();
    let mut reptile = init;
    let report = train::train_reptile(&mut reptile, &train_set, &config.reptile, &mut |p| {
        progress("R", p)
    })?;
    let r_report = evaluate(&reptile, report, start.elapsed().as_secs_f64())?;

    Ok((
        DroneModels {
            multitask: Arc::new(multitask),
            reptile: Arc::new(reptile),
            scaling: Arc::new(scaling),
        },
        TrainingReport {
            samples: train_set.len(),
            tasks: train_set.n_tasks(),
            multitask: m_report,
            reptile: r_report,
        },
    ))
}

/// Settings of [`per_operator_fit`]: how each known operator's own model is fine-tuned
/// from the multi-task network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatorFitConfig {
    /// Adam on the operator's training steps, starting from the multi-task weights.
    pub training: MultiTaskConfig,
}

impl Default for OperatorFitConfig {
    /// 5 epochs of Adam at lr 3e-4, batch 64.
    fn default() -> Self {
        OperatorFitConfig {
            training: MultiTaskConfig {
                epochs: 5,
                batch_size: 64,
                lr: 3e-4,
                seed: 0,
            },
        }
    }
}

/// One known operator's held-out command MSE under the pooled multi-task network and
/// under its own fine-tuned copy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatorFit {
    /// The operator.
    pub operator_id: usize,
    /// Held-out steps.
    pub n_steps: usize,
    /// Eval-mode MSE of the multi-task network (stick units²).
    pub pooled_mse: f64,
    /// Eval-mode MSE of the copy fine-tuned on the operator's training steps.
    pub own_mse: f64,
    /// The same copy on the held-out steps of another operator of the same strategy (the
    /// next one by id), beside that operator's pooled MSE: whether what the copy learnt is
    /// the operator's own or only its strategy's. `None` where no other operator has the
    /// strategy.
    pub other_mse: Option<f64>,
    /// The pooled network's MSE on those steps.
    pub other_pooled_mse: Option<f64>,
}

/// How much of the pilots' commands a per-operator model predicts that the pooled one
/// does not: what any adaptation to the operator at hand can hope to find.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatorFitReport {
    /// The settings.
    pub config: OperatorFitConfig,
    /// Per known operator with held-out steps, by id.
    pub operators: Vec<OperatorFit>,
    /// Step-weighted MSE of the pooled network over every known held-out step.
    pub pooled_mse: f64,
    /// Step-weighted MSE of the operators' own models over the same steps.
    pub own_mse: f64,
    /// `1 - own_mse / pooled_mse`: the fraction of the pooled network's error that a
    /// per-operator model removes.
    pub reduction: f64,
    /// `1 - other_mse / other_pooled_mse` over the operators that have a partner of their
    /// strategy: what an operator's model removes of *another* operator's error (the part
    /// of `reduction` that is strategy, or just more training, rather than the individual);
    /// `None` if no operator has such a partner.
    pub cross_reduction: Option<f64>,
}

/// The fine-tuning diagnostic: for every known operator, fine-tune a copy of the
/// multi-task network on that operator's training trajectories alone and compare its
/// held-out MSE with the pooled network's on the operator's held-out trajectories.
/// Operators run in parallel (the `parallel` feature); the result is the same for any
/// number of threads. `progress` counts operators.
///
/// # Errors
/// A bad training configuration, or a dataset without known held-out trajectories.
pub fn per_operator_fit(
    models: &DroneModels,
    data: &DroneDataset,
    config: &OperatorFitConfig,
    progress: Progress<'_>,
) -> Result<OperatorFitReport> {
    let train_set = models
        .scaling
        .scale_dataset(&data.training_data(Split::Train)?)?;
    let heldout = models
        .scaling
        .scale_dataset(&data.training_data(Split::KnownHeldout)?)?;
    // Both splits hold one task per known operator, in id order.
    let ids: Vec<usize> = data
        .operators()
        .iter()
        .filter(|o| o.known)
        .map(|o| o.id)
        .collect();
    if train_set.n_tasks() != ids.len() || heldout.n_tasks() != ids.len() {
        return Err(Error::InvalidArgument {
            name: "data",
            reason: format!(
                "needs training and held-out trajectories of each of the {} known operators, got {} and {} operators",
                ids.len(),
                train_set.n_tasks(),
                heldout.n_tasks()
            ),
        });
    }
    let task = |d: &Dataset, t: usize| -> Result<Dataset> {
        let r = d.task_range(t);
        let (i, o) = (d.n_in(), d.n_out());
        Dataset::new(
            d.x()[r.start * i..r.end * i].to_vec(),
            d.y()[r.start * o..r.end * o].to_vec(),
            i,
            o,
            vec![0, r.len()],
        )
    };
    let strategy = |t: usize| data.operators()[ids[t]].params.strategy;
    let partner = |t: usize| {
        (1..ids.len())
            .map(|k| (t + k) % ids.len())
            .find(|&u| strategy(u) == strategy(t))
    };
    let operators = map_units(ids.len(), progress, |t| {
        let own_train = task(&train_set, t)?;
        let range = heldout.task_range(t);
        let mut own = (*models.multitask).clone();
        let cfg = MultiTaskConfig {
            seed: config.training.seed ^ ids[t] as u64,
            ..config.training.clone()
        };
        train::train_multitask(&mut own, &own_train, &cfg, &mut |_| {})?;
        let (other_mse, other_pooled_mse) = match partner(t) {
            Some(u) => {
                let r = heldout.task_range(u);
                (
                    Some(f64::from(train::evaluate_mse(&own, &heldout, r.clone())?)),
                    Some(f64::from(train::evaluate_mse(
                        &models.multitask,
                        &heldout,
                        r,
                    )?)),
                )
            }
            None => (None, None),
        };
        Ok(OperatorFit {
            operator_id: ids[t],
            n_steps: range.len(),
            pooled_mse: f64::from(train::evaluate_mse(
                &models.multitask,
                &heldout,
                range.clone(),
            )?),
            own_mse: f64::from(train::evaluate_mse(&own, &heldout, range)?),
            other_mse,
            other_pooled_mse,
        })
    })?;
    let steps: f64 = operators.iter().map(|o| o.n_steps as f64).sum();
    let weighted = |f: fn(&OperatorFit) -> f64| {
        operators
            .iter()
            .map(|o| f(o) * o.n_steps as f64)
            .sum::<f64>()
            / steps
    };
    let pooled_mse = weighted(|o| o.pooled_mse);
    let own_mse = weighted(|o| o.own_mse);
    let paired: Vec<(f64, f64)> = operators
        .iter()
        .filter_map(|o| Some((o.other_mse?, o.other_pooled_mse?)))
        .collect();
    let cross_reduction = (!paired.is_empty()).then(|| {
        1.0 - paired.iter().map(|p| p.0).sum::<f64>() / paired.iter().map(|p| p.1).sum::<f64>()
    });
    Ok(OperatorFitReport {
        config: config.clone(),
        operators,
        pooled_mse,
        own_mse,
        reduction: 1.0 - own_mse / pooled_mse,
        cross_reduction,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use smcd_core::EvalAdapter;

    #[test]
    fn scaling_standardises_and_the_adapter_applies_it() {
        let x = vec![1.0, 10.0, 3.0, 10.0, 5.0, 10.0];
        let data = Dataset::single_task(x, vec![0.0; 3], 2, 1).unwrap();
        let s = InputScaling::fit(&data).unwrap();
        assert_eq!(s.mean, [3.0, 10.0]);
        assert!((s.std[0] - (8.0f32 / 3.0).sqrt()).abs() < 1e-6);
        assert_eq!(s.std[1], 1.0, "a constant entry passes unscaled");
        let scaled = s.scale_dataset(&data).unwrap();
        assert_eq!(scaled.x()[1], 0.0);
        assert!((scaled.x()[4] - 2.0 / s.std[0]).abs() < 1e-6);

        // The scaled adapter predicts what the inner model predicts on the scaled input,
        // and its Jacobian is the inner one divided by std (finite differences).
        let model = train::init_mlp(&[2, 8, 1], Activation::Tanh, 0.0, MaskSpec::Last, 3).unwrap();
        let model = Arc::new(model);
        let mut a =
            ScaledAdapter::new(EvalAdapter::new(Arc::clone(&model)), Arc::new(s.clone())).unwrap();
        let mut b = EvalAdapter::new(model);
        let x = [4.0f32, 9.0];
        let (mut ya, mut yb) = ([0.0f32], [0.0f32]);
        a.predict_into(&x, &mut ya).unwrap();
        let mut xs = [0.0f32; 2];
        s.apply_into(&x, &mut xs);
        b.predict_into(&xs, &mut yb).unwrap();
        assert_eq!(ya, yb);
        let mut jac = [0.0f32; 2];
        a.jacobian_into(&x, &mut jac).unwrap();
        for i in 0..2 {
            let h = 1e-2f32;
            let (mut up, mut dn) = (x, x);
            up[i] += h;
            dn[i] -= h;
            let (mut yu, mut yd) = ([0.0f32], [0.0f32]);
            a.predict_into(&up, &mut yu).unwrap();
            a.predict_into(&dn, &mut yd).unwrap();
            let fd = (yu[0] - yd[0]) / (2.0 * h);
            assert!((fd - jac[i]).abs() < 1e-3, "entry {i}: {fd} vs {}", jac[i]);
        }
        assert!(a.predict_into(&[1.0], &mut ya).is_err());
    }
}
