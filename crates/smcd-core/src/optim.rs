//! First-order optimisers over a [`MaskedMlp`]'s parameters.

use std::sync::Mutex;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, parse_name};
use crate::mlp::{Gradients, MaskedMlp};
use crate::team::{Threads, chunks_mut, for_each_chunk_mut, lock_slot};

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

impl OptimizerKind {
    const ALL: [Self; 2] = [Self::Sgd, Self::Adam];

    fn as_str(self) -> &'static str {
        match self {
            Self::Sgd => "sgd",
            Self::Adam => "adam",
        }
    }
}

impl std::str::FromStr for OptimizerKind {
    type Err = Error;

    /// `"sgd" | "adam"` (serde's `kind`); anything else is an [`Error::InvalidArgument`]
    /// naming `optimizer` and listing these.
    fn from_str(s: &str) -> Result<Self> {
        parse_name("optimizer", s, &Self::ALL, Self::as_str)
    }
}

impl std::fmt::Display for OptimizerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for TrainableLayers {
    type Err = Error;

    /// `"all" | "last"` (the names serde uses); anything else is an
    /// [`Error::InvalidArgument`] naming `layers` and listing these.
    fn from_str(s: &str) -> Result<Self> {
        parse_name("layers", s, &Self::ALL, Self::as_str)
    }
}

impl std::fmt::Display for TrainableLayers {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl TrainableLayers {
    const ALL: [Self; 2] = [Self::All, Self::Last];

    fn as_str(self) -> &'static str {
        match self {
            Self::All => "all",
            Self::Last => "last",
        }
    }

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
    pub(crate) m: Gradients,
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
        self.step_mixed(model, [(grads, 1.0), (grads, 0.0)], lr, Threads::Pool, None);
    }

    /// [`Optimizer::step`] on the gradient `wa · a + wb · b`, formed element by element
    /// inside the update (the trainer's two half-batch gradients, without a pass that
    /// writes their mix first). `1 · a + 0 · b` is exactly `a`. The weights of layers
    /// with at least `deferred.from` entries take their gradient from `deferred.rows`
    /// instead, a block of rows at a time, formed and used inside the block's item.
    pub(crate) fn step_mixed(
        &mut self,
        model: &mut MaskedMlp,
        parts: [(&Gradients, f32); 2],
        lr: f32,
        threads: Threads<'_>,
        deferred: Option<&Deferred<'_>>,
    ) {
        let [(ga, wa), (gb, wb)] = parts;
        self.t += 1;
        let n_layers = model.layers().len();
        let adam_kind = self.kind == OptimizerKind::Adam;
        let (step_size, inv_bc2) = if adam_kind {
            let t = self.t as i32;
            (lr / (1.0 - BETA1.powi(t)), 1.0 / (1.0 - BETA2.powi(t)))
        } else {
            (lr, 0.0)
        };
        let widths: Vec<usize> = model.layers().iter().map(|l| l.n_in()).collect();
        // SGD keeps no moments: its blocks get empty ones.
        let mut moments = self
            .m
            .weights
            .iter_mut()
            .zip(self.v.weights.iter_mut())
            .zip(self.m.biases.iter_mut().zip(self.v.biases.iter_mut()));
        let mut blocks = Vec::new();
        let mut total = 0usize;
        for (l, (w, b)) in model.params_mut().enumerate() {
            let ((mw, vw), (mb, vb)): (Moments<'_>, Moments<'_>) = match moments.next() {
                Some(((mw, vw), (mb, vb))) if adam_kind => ((mw, vw), (mb, vb)),
                _ => ((&mut [], &mut []), (&mut [], &mut [])),
            };
            if !self.layers.includes(l, n_layers) {
                continue;
            }
            let defer = deferred.filter(|d| w.len() >= d.from);
            let tensors = [
                (w, &ga.weights[l], &gb.weights[l], mw, vw, defer),
                (b, &ga.biases[l], &gb.biases[l], mb, vb, None),
            ];
            for (mut p, a, b, mut m, mut v, defer) in tensors {
                let g = Mix { a, wa, b, wb };
                let per = match defer {
                    Some(_) => widths[l] * (DEFER_BLOCK / widths[l]).max(1),
                    None => ADAM_BLOCK,
                };
                total += p.len();
                let mut lo = 0;
                while !p.is_empty() {
                    let n = per.min(p.len());
                    let (pc, mc, vc) = (take(&mut p, n), take(&mut m, n), take(&mut v, n));
                    blocks.push(match defer {
                        Some(_) => Block::Rows {
                            p: pc,
                            m: mc,
                            v: vc,
                            layer: l,
                            row0: lo / widths[l],
                        },
                        None => Block::Mixed {
                            p: pc,
                            g: g.range(lo..lo + n),
                            m: mc,
                            v: vc,
                        },
                    });
                    lo += n;
                }
            }
        }
        // Every tensor's blocks in one parallel pass (element-wise: the split never
        // changes a result), so no thread idles between small tensors.
        let update = |p: &mut [f32], g: Mix<'_>, m: &mut [f32], v: &mut [f32]| {
            if adam_kind {
                adam(p, g, m, v, step_size, inv_bc2);
            } else {
                for (i, p) in p.iter_mut().enumerate() {
                    *p -= step_size * g.at(i);
                }
            }
        };
        // Without a team, rayon only pays for a large update (waking its workers costs
        // tens of µs, more than a small model's whole update).
        let threads = threads.pool_only_if(total >= 1 << 16);
        for_each_chunk_mut(
            threads,
            chunks_mut(&mut blocks, 1),
            |_, block| match &mut block[0] {
                Block::Mixed { p, g, m, v } => update(p, *g, m, v),
                Block::Rows {
                    p,
                    m,
                    v,
                    layer,
                    row0,
                } => {
                    let d = deferred.expect("row blocks only come with a deferred gradient");
                    let mut slot = lock_slot(d.slots);
                    crate::kernels::grow(&mut slot, p.len());
                    let g = &mut slot[..p.len()];
                    (d.rows)(*layer, *row0, g);
                    let g: &[f32] = g;
                    update(
                        p,
                        Mix {
                            a: g,
                            wa: 1.0,
                            b: g,
                            wb: 0.0,
                        },
                        m,
                        v,
                    );
                }
            },
        );
    }
}

/// Weight gradients formed inside [`Optimizer::step_mixed`]'s items: `rows(layer, row0,
/// out)` writes rows `row0 ..` of `layer`'s weight gradient (row-major, `out.len()` a
/// multiple of the row length) into `out`, a buffer of `slots` (one per thread, reused).
pub(crate) struct Deferred<'a> {
    /// Layers with at least this many weights take their gradient from `rows`.
    pub(crate) from: usize,
    pub(crate) rows: &'a (dyn Fn(usize, usize, &mut [f32]) + Sync),
    pub(crate) slots: &'a [Mutex<Vec<f32>>],
}

/// A tensor's first and second moments (empty for SGD).
type Moments<'a> = (&'a mut [f32], &'a mut [f32]);

/// One work item of [`Optimizer::step_mixed`].
enum Block<'a> {
    /// Elements of a tensor with the mixed gradient at the same positions.
    Mixed {
        p: &'a mut [f32],
        g: Mix<'a>,
        m: &'a mut [f32],
        v: &'a mut [f32],
    },
    /// Whole rows of a weight whose gradient is formed in the item.
    Rows {
        p: &'a mut [f32],
        m: &'a mut [f32],
        v: &'a mut [f32],
        layer: usize,
        row0: usize,
    },
}

/// The first `n` elements of `s` (all of them if fewer), leaving the rest in `s`.
fn take<'a>(s: &mut &'a mut [f32], n: usize) -> &'a mut [f32] {
    let n = n.min(s.len());
    let (a, b) = std::mem::take(s).split_at_mut(n);
    *s = b;
    a
}

/// Weights per item of a deferred gradient (rounded to whole rows): 128 KiB, so a
/// block's gradient stays in cache between being formed and being used.
const DEFER_BLOCK: usize = 1 << 15;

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
///
/// A moment below `f32::MIN_POSITIVE` is stored as zero ([`flush_tiny`]). The moments of a
/// weight whose gradient stays zero (a dead ReLU unit, a dropped-out input) decay by β1
/// and β2 every step; left alone they sink into the subnormal range, where every
/// operation on them costs a microcode assist of about a hundred cycles. Flushed, such a
/// moment takes one subnormal result on its way down and is zero from then on. The
/// weights do not notice: an update from `|m| < 2^-126` is below `lr · 2^-126 / ε`, far
/// under the last bit of any weight above about 1e-25, and `√v < 2^-63` vanishes beside
/// `ε` in the denominator (a test checks the weights bit for bit against plain IEEE
/// arithmetic). The floating-point environment is left as it is.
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
                *m = flush_tiny(BETA1 * *m + (1.0 - BETA1) * g);
                *v = flush_tiny(BETA2 * *v + (1.0 - BETA2) * g * g);
                *p -= step_size * *m / ((*v * inv_bc2).sqrt() + EPS);
            }
        },
    )
}

/// `x`, or zero when `|x|` is below the smallest normal `f32` (a select, which vectorises).
#[inline(always)]
fn flush_tiny(x: f32) -> f32 {
    if x.abs() < f32::MIN_POSITIVE { 0.0 } else { x }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// The vectorised update equals the same arithmetic written out element by element,
    /// bit for bit; against plain IEEE arithmetic (no flushing) every weight is the same
    /// bit for bit and every moment within 2^-126, with moments and gradients in and
    /// around the subnormal range; no moment it stores is subnormal.
    #[test]
    fn flushed_adam_moves_weights_as_ieee_arithmetic() {
        let n = 4096;
        let mut rng = Rng::from_seed(7);
        let tiny = |rng: &mut Rng| {
            // Magnitudes from 1e-44 to 1e-30 (subnormal below about 1.2e-38), or zero.
            let e = -44.0 + 14.0 * rng.uniform();
            let s = if rng.uniform() < 0.5 { -1.0 } else { 1.0 };
            if rng.uniform() < 0.1 {
                0.0
            } else {
                (s * 10f64.powf(e)) as f32
            }
        };
        let mut p: Vec<f32> = (0..n)
            .map(|_| ((rng.uniform() - 0.5) * 2.0 * 10f64.powf(-3.0 * rng.uniform())) as f32)
            .collect();
        let ga: Vec<f32> = (0..n)
            .map(|i| {
                if i % 3 == 0 {
                    (rng.normal() * 1e-3) as f32
                } else {
                    tiny(&mut rng)
                }
            })
            .collect();
        let gb: Vec<f32> = (0..n).map(|_| tiny(&mut rng)).collect();
        let mut m: Vec<f32> = (0..n).map(|_| tiny(&mut rng)).collect();
        let mut v: Vec<f32> = (0..n).map(|_| tiny(&mut rng).abs()).collect();
        assert!(m.iter().any(|x| x.is_subnormal()) && v.iter().any(|x| x.is_subnormal()));
        let (wa, wb, step_size, inv_bc2) = (0.6f32, 0.4f32, 1e-4f32, 1.0 / (1.0 - 0.999f32));
        // Element by element: with the explicit flush, and plain IEEE arithmetic.
        let (mut p_flush, mut m_flush, mut v_flush) = (p.clone(), m.clone(), v.clone());
        let (mut p_ieee, mut m_ieee, mut v_ieee) = (p.clone(), m.clone(), v.clone());
        for i in 0..n {
            let g = wa * ga[i] + wb * gb[i];
            m_flush[i] = flush_tiny(BETA1 * m_flush[i] + (1.0 - BETA1) * g);
            v_flush[i] = flush_tiny(BETA2 * v_flush[i] + (1.0 - BETA2) * g * g);
            p_flush[i] -= step_size * m_flush[i] / ((v_flush[i] * inv_bc2).sqrt() + EPS);
            m_ieee[i] = BETA1 * m_ieee[i] + (1.0 - BETA1) * g;
            v_ieee[i] = BETA2 * v_ieee[i] + (1.0 - BETA2) * g * g;
            p_ieee[i] -= step_size * m_ieee[i] / ((v_ieee[i] * inv_bc2).sqrt() + EPS);
        }
        let g = Mix {
            a: &ga,
            wa,
            b: &gb,
            wb,
        };
        adam(&mut p, g, &mut m, &mut v, step_size, inv_bc2);
        let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(
            bits(&p),
            bits(&p_flush),
            "weights, against the written-out flush"
        );
        assert_eq!(
            bits(&m),
            bits(&m_flush),
            "first moments, against the written-out flush"
        );
        assert_eq!(
            bits(&v),
            bits(&v_flush),
            "second moments, against the written-out flush"
        );
        let mut flushed = 0;
        for i in 0..n {
            assert_eq!(
                p[i].to_bits(),
                p_ieee[i].to_bits(),
                "weight {i}: {} vs {}",
                p[i],
                p_ieee[i]
            );
            for (what, a, b) in [("m", m[i], m_ieee[i]), ("v", v[i], v_ieee[i])] {
                assert!((a - b).abs() < f32::MIN_POSITIVE, "{what} {i}: {a} vs {b}");
                assert!(!a.is_subnormal(), "{what} {i} stored subnormal: {a}");
                flushed += usize::from(a != b);
            }
        }
        assert!(flushed > n / 4, "only {flushed} moments were flushed");
    }
}
