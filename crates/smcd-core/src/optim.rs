//! First-order optimisers over a [`MaskedMlp`]'s parameters.

use serde::{Deserialize, Serialize};

use crate::mlp::{Gradients, MaskedMlp};

/// Which optimiser.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", tag = "kind")]
pub enum OptimizerKind {
    /// Plain stochastic gradient descent.
    Sgd,
    /// Adam with the usual `β1 = 0.9`, `β2 = 0.999`, `ε = 1e-8`.
    Adam,
}

/// Which layers an optimiser updates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrainableLayers {
    /// Every layer (the default).
    #[default]
    All,
    /// The output layer only.
    Last,
}

impl TrainableLayers {
    fn includes(self, layer: usize, n_layers: usize) -> bool {
        match self {
            TrainableLayers::All => true,
            TrainableLayers::Last => layer + 1 == n_layers,
        }
    }
}

/// An optimiser with its state (Adam's moment estimates), shaped like one model.
#[derive(Debug, Clone)]
pub struct Optimizer {
    kind: OptimizerKind,
    layers: TrainableLayers,
    m: Gradients,
    v: Gradients,
    t: u64,
}

const BETA1: f32 = 0.9;
const BETA2: f32 = 0.999;
const EPS: f32 = 1e-8;

impl Optimizer {
    /// A fresh optimiser for `model`'s shapes.
    pub fn new(kind: OptimizerKind, layers: TrainableLayers, model: &MaskedMlp) -> Self {
        let zeros = Gradients::zeros_like(model);
        let (m, v) = match kind {
            OptimizerKind::Adam => (zeros.clone(), zeros),
            // SGD keeps no state; empty vectors cost nothing.
            OptimizerKind::Sgd => (Gradients::empty(), Gradients::empty()),
        };
        Optimizer {
            kind,
            layers,
            m,
            v,
            t: 0,
        }
    }

    /// Forget the moment estimates.
    pub fn reset(&mut self) {
        self.t = 0;
        for g in self.m.weights.iter_mut().chain(self.m.biases.iter_mut()) {
            g.fill(0.0);
        }
        for g in self.v.weights.iter_mut().chain(self.v.biases.iter_mut()) {
            g.fill(0.0);
        }
    }

    /// One update `θ ← θ - lr · step(grads)`.
    pub fn step(&mut self, model: &mut MaskedMlp, grads: &Gradients, lr: f32) {
        self.step_mixed(model, [(grads, 1.0), (grads, 0.0)], lr);
    }

    /// [`Optimizer::step`] on the gradient `wa · a + wb · b`, formed element by element
    /// inside the update (the trainer's two half-batch gradients, without a pass that
    /// writes their mix first). `1 · a + 0 · b` is exactly `a`.
    pub(crate) fn step_mixed(
        &mut self,
        model: &mut MaskedMlp,
        parts: [(&Gradients, f32); 2],
        lr: f32,
    ) {
        let [(ga, wa), (gb, wb)] = parts;
        self.t += 1;
        let n_layers = model.layers().len();
        let t = self.t as i32;
        let bc1 = 1.0 - BETA1.powi(t);
        let bc2 = 1.0 - BETA2.powi(t);
        if self.kind == OptimizerKind::Sgd {
            for (l, (w, b)) in model.params_mut().enumerate() {
                if !self.layers.includes(l, n_layers) {
                    continue;
                }
                for (p, a, b) in [
                    (w, &ga.weights[l], &gb.weights[l]),
                    (b, &ga.biases[l], &gb.biases[l]),
                ] {
                    let mix = Mix { a, wa, b, wb };
                    for (i, p) in p.iter_mut().enumerate() {
                        *p -= lr * mix.at(i);
                    }
                }
            }
            return;
        }
        let mut blocks = Vec::new();
        let moments = (self.m.weights.iter_mut().zip(self.v.weights.iter_mut()))
            .zip(self.m.biases.iter_mut().zip(self.v.biases.iter_mut()));
        for (l, ((w, b), ((mw, vw), (mb, vb)))) in model.params_mut().zip(moments).enumerate() {
            if !self.layers.includes(l, n_layers) {
                continue;
            }
            let tensors = [
                (w, &ga.weights[l], &gb.weights[l], mw, vw),
                (b, &ga.biases[l], &gb.biases[l], mb, vb),
            ];
            for (p, a, b, m, v) in tensors {
                let g = Mix { a, wa, b, wb };
                for (i, ((p, m), v)) in p
                    .chunks_mut(ADAM_BLOCK)
                    .zip(m.chunks_mut(ADAM_BLOCK))
                    .zip(v.chunks_mut(ADAM_BLOCK))
                    .enumerate()
                {
                    let lo = i * ADAM_BLOCK;
                    let hi = lo + p.len();
                    blocks.push((p, g.range(lo..hi), m, v));
                }
            }
        }
        // Every tensor's blocks in one parallel pass (element-wise: the split never
        // changes a result), so no thread idles between small tensors.
        let (step_size, inv_bc2) = (lr / bc1, 1.0 / bc2);
        #[cfg(feature = "parallel")]
        {
            use rayon::prelude::*;
            blocks
                .into_par_iter()
                .for_each(|(p, g, m, v)| adam(p, g, m, v, step_size, inv_bc2));
        }
        #[cfg(not(feature = "parallel"))]
        for (p, g, m, v) in blocks {
            adam(p, g, m, v, step_size, inv_bc2);
        }
    }
}

/// `wa · a[i] + wb · b[i]`.
#[derive(Clone, Copy)]
struct Mix<'a> {
    a: &'a [f32],
    wa: f32,
    b: &'a [f32],
    wb: f32,
}

impl<'a> Mix<'a> {
    #[inline(always)]
    fn at(&self, i: usize) -> f32 {
        self.wa * self.a[i] + self.wb * self.b[i]
    }

    fn range(self, r: std::ops::Range<usize>) -> Mix<'a> {
        Mix {
            a: &self.a[r.clone()],
            wa: self.wa,
            b: &self.b[r],
            wb: self.wb,
        }
    }
}

/// Elements per parallel Adam work unit.
const ADAM_BLOCK: usize = 1 << 14;

/// The Adam update of one block.
#[inline]
fn adam(p: &mut [f32], g: Mix<'_>, m: &mut [f32], v: &mut [f32], step_size: f32, inv_bc2: f32) {
    crate::kernels::with_simd(
        #[inline(always)]
        || {
            for (((p, (&ga, &gb)), m), v) in p
                .iter_mut()
                .zip(g.a.iter().zip(g.b))
                .zip(m.iter_mut())
                .zip(v.iter_mut())
            {
                let g = g.wa * ga + g.wb * gb;
                *m = BETA1 * *m + (1.0 - BETA1) * g;
                *v = BETA2 * *v + (1.0 - BETA2) * g * g;
                *p -= step_size * *m / ((*v * inv_bc2).sqrt() + EPS);
            }
        },
    )
}
