//! The planning benchmark of `../shared/bench/plan_peer.py`: one planning call through the
//! quadruped-sized dynamics model, beside the dense matrix products of the same shapes.

use std::time::Instant;

use faer::{MatRef, Par};
use serde::Serialize;

use super::bounds::ActionBounds;
use super::objective::PlanScratch;
use super::planner::{Method, Planner};
use super::reward::LinearDeltaReward;
use super::rollout::{Bf16Products, Epilogue, ModelRollout, Precision, Products, layer_product};
use super::setting;
use crate::error::Result;
use crate::mlp::{Activation, Layer, Mask, MaskSpec, MaskedMlp};
use crate::rng::{Domain, Rng};

/// The workload of `plan_peer.py` (appendix C's quadruped model) and how to time it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PeerWorkload {
    /// State width `S` (the model's output width).
    pub state_dim: usize,
    /// Action width `A`.
    pub action_dim: usize,
    /// Width of each hidden layer.
    pub hidden: usize,
    /// Number of hidden layers.
    pub layers: usize,
    /// Planning horizon `H`.
    pub horizon: usize,
    /// Timed planning calls (after one untimed warm-up call).
    pub calls: usize,
    /// Seed of the model's weights, the start state and the planner.
    pub seed: u64,
    /// Candidates per chunk of the planner's parallel pass.
    pub chunk_size: usize,
    /// Threads of each matrix product inside faer (`0` or `1`: `Par::Seq`).
    pub gemm_threads: usize,
    /// Blocks of output columns each product is split into, run on rayon's threads
    /// ([`ModelRollout::with_product_split`]).
    pub product_split: usize,
    /// The arithmetic of the products ([`ModelRollout::with_precision`]).
    pub precision: Precision,
}

impl Default for PeerWorkload {
    fn default() -> Self {
        PeerWorkload {
            state_dim: 41,
            action_dim: 8,
            hidden: 1024,
            layers: 3,
            horizon: 30,
            calls: 5,
            seed: 0,
            // One chunk of every planner's population, each product split in two: on
            // the two cores of the machine this was tuned on, faster than two chunks of
            // candidates (which leave a partial tile of faer's 96-row microkernel in
            // each) and than faer's own threads (which were twice as slow).
            chunk_size: 1000,
            gemm_threads: 0,
            product_split: 2,
            precision: Precision::F32,
        }
    }
}

impl PeerWorkload {
    fn products(&self) -> Products {
        Products {
            par: if self.gemm_threads > 1 {
                Par::rayon(self.gemm_threads)
            } else {
                Par::Seq
            },
            split: self.product_split.max(1),
        }
    }

    /// Multiply-adds of one forward pass of one candidate, times two.
    fn flop_per_forward(&self) -> f64 {
        let (s, a, d) = (self.state_dim, self.action_dim, self.hidden);
        2.0 * ((s + a) * d + (self.layers - 1) * d * d + d * s) as f64
    }
}

/// What [`bench_plan`] measured. Times are wall-clock milliseconds of whole calls.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlanBench {
    /// `cem`, `mppi` or `rs`.
    pub method: String,
    /// Sequences per iteration.
    pub population: usize,
    /// Iterations per call.
    pub iterations: usize,
    /// The workload.
    pub workload: PeerWorkload,
    /// Threads of the rayon pool the calls ran on.
    pub threads: usize,
    /// Floating-point operations of the dense products of one call.
    pub gflop_per_call: f64,
    /// The median of the timed planning calls (sampling, rollouts, updates).
    pub median_plan_ms: f64,
    /// The median time of the dense matrix products of one call alone: the same shapes
    /// in the same chunks on the same threads, with nothing else.
    pub gemm_only_ms: f64,
    /// Every timed planning call.
    pub plan_ms: Vec<f64>,
    /// Every timed products-only call.
    pub gemm_ms: Vec<f64>,
}

/// The peer benchmark's model: `S + A → hidden (× layers) → S`, ReLU, weights
/// `N(0, 1/fan_in)`, biases `N(0, 0.1²)` from `seed` (smcd's generator, not numpy's: the
/// numbers differ from the peer's, the cost does not), dropout 0.5 on the last hidden
/// layer (used in eval mode).
pub fn peer_model(workload: &PeerWorkload, seed: u64) -> Result<MaskedMlp> {
    setting(
        "layers",
        workload.layers as f64,
        workload.layers >= 1,
        "≥ 1",
    )?;
    let mut rng = Rng::stream(seed, Domain::User, 0, 0x9ea7);
    let mut widths = vec![workload.state_dim + workload.action_dim];
    widths.extend(std::iter::repeat_n(workload.hidden, workload.layers));
    widths.push(workload.state_dim);
    let layers = widths
        .windows(2)
        .map(|w| {
            let (i, o) = (w[0], w[1]);
            let sd = 1.0 / (i as f64).sqrt();
            let weight = (0..o * i).map(|_| (rng.normal() * sd) as f32).collect();
            let bias = (0..o).map(|_| (rng.normal() * 0.1) as f32).collect();
            Layer::new(weight, bias, o, i)
        })
        .collect::<Result<Vec<_>>>()?;
    MaskedMlp::new(layers, Activation::Relu, 0.5, MaskSpec::Last)
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

/// Time planning calls of `method` on the peer workload (in eval mode, the reward the
/// summed forward progress of state coordinate 0, actions in `[-1, 1]`, from a start
/// state `0.1·N(0, 1)`), and the dense products of the same calls alone, on the current
/// rayon pool.
///
/// The products alone are, per call, iterations × horizon forward passes of every chunk
/// as the planner splits the population, each layer's full product (the first layer's
/// state columns included at every step), run as the planner runs them: the chunks on
/// rayon's threads, each product split into `product_split` blocks of output columns
/// with `gemm_threads` threads inside faer.
///
/// # Examples
/// ```
/// use smcd_core::plan::{Method, PeerWorkload, bench_plan};
/// // A small version of the workload.
/// let workload = PeerWorkload { hidden: 32, horizon: 5, calls: 2, ..Default::default() };
/// let report = bench_plan(Method::cem(), &workload)?;
/// assert_eq!(report.plan_ms.len(), 2);
/// assert!(report.median_plan_ms > 0.0 && report.gemm_only_ms > 0.0);
/// # Ok::<(), smcd_core::Error>(())
/// ```
pub fn bench_plan(method: Method, workload: &PeerWorkload) -> Result<PlanBench> {
    setting("calls", workload.calls as f64, workload.calls >= 1, "≥ 1")?;
    let model = peer_model(workload, workload.seed)?;
    let mut rng = Rng::stream(workload.seed, Domain::User, 1, 0x9ea7);
    let state: Vec<f32> = (0..workload.state_dim)
        .map(|_| (0.1 * rng.normal()) as f32)
        .collect();
    let reward = LinearDeltaReward::coordinate(workload.state_dim, 0, 1.0, 0.0)?;
    let bounds = ActionBounds::symmetric(workload.action_dim, 1.0)?;
    let mut planner = Planner::new(method.clone(), workload.horizon, bounds, workload.seed)?
        .with_chunk_size(workload.chunk_size)?;
    let products = workload.products();
    let objective = ModelRollout::new(&model, Mask::Eval, &state, &reward)?
        .with_gemm_par(products.par)
        .with_product_split(products.split)?
        .with_precision(workload.precision)?;
    let mut scratch = PlanScratch::default();
    planner.plan(&objective, &mut scratch)?;
    let mut plan_ms = Vec::with_capacity(workload.calls);
    for _ in 0..workload.calls {
        let t = Instant::now();
        std::hint::black_box(planner.plan(&objective, &mut scratch)?);
        plan_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }

    let b = method.population();
    let n_chunks = b.div_ceil(workload.chunk_size);
    let sizes: Vec<usize> = (0..n_chunks)
        .map(|c| (c + 1) * b / n_chunks - c * b / n_chunks)
        .collect();
    let steps = method.iterations() * workload.horizon;
    let mut gemm_ms = Vec::with_capacity(workload.calls);
    match workload.precision {
        Precision::F32 => {
            let mut buffers: Vec<GemmBuffers> =
                sizes.iter().map(|&n| GemmBuffers::new(&model, n)).collect();
            products_call(&model, &mut buffers, steps, products);
            for _ in 0..workload.calls {
                let t = Instant::now();
                products_call(&model, &mut buffers, steps, products);
                gemm_ms.push(t.elapsed().as_secs_f64() * 1e3);
            }
        }
        Precision::Bf16 => {
            let mut buffers = sizes
                .iter()
                .map(|&n| Bf16Products::new(&model, n))
                .collect::<Result<Vec<_>>>()?;
            bf16_products_call(&mut buffers, steps, products);
            for _ in 0..workload.calls {
                let t = Instant::now();
                bf16_products_call(&mut buffers, steps, products);
                gemm_ms.push(t.elapsed().as_secs_f64() * 1e3);
            }
        }
    }
    Ok(PlanBench {
        method: method.name().into(),
        population: b,
        iterations: method.iterations(),
        workload: workload.clone(),
        threads: rayon_threads(),
        gflop_per_call: workload.flop_per_forward() * (b * steps) as f64 * 1e-9,
        median_plan_ms: median(&plan_ms),
        gemm_only_ms: median(&gemm_ms),
        plan_ms,
        gemm_ms,
    })
}

fn rayon_threads() -> usize {
    #[cfg(feature = "parallel")]
    return rayon::current_num_threads();
    #[cfg(not(feature = "parallel"))]
    1
}

/// One chunk's inputs and outputs of every layer.
struct GemmBuffers {
    n: usize,
    io: Vec<Vec<f32>>,
}

impl GemmBuffers {
    fn new(model: &MaskedMlp, n: usize) -> Self {
        let mut io = vec![vec![0.01f32; model.n_in() * n]];
        io.extend(model.layers().iter().map(|l| vec![0.0f32; l.n_out() * n]));
        GemmBuffers { n, io }
    }

    /// Every layer's product as the rollout makes it: `Z = X Wᵀ`, the batch column-major
    /// `n × width`, split as the rollout splits it.
    fn forward(&mut self, model: &MaskedMlp, products: Products) {
        let n = self.n;
        for (l, layer) in model.layers().iter().enumerate() {
            let (src, dst) = self.io.split_at_mut(l + 1);
            layer_product(
                products,
                MatRef::from_column_major_slice(&src[l], n, layer.n_in()),
                MatRef::from_row_major_slice(layer.weight(), layer.n_out(), layer.n_in())
                    .transpose(),
                layer.bias(),
                Epilogue::None,
                &mut dst[0],
                0,
                products.split,
            );
        }
    }
}

/// The products of one planning call: `steps` forward passes of every chunk, the chunks
/// split over rayon's threads as the planner splits them.
fn products_call(model: &MaskedMlp, buffers: &mut [GemmBuffers], steps: usize, par: Products) {
    fn split(model: &MaskedMlp, buffers: &mut [GemmBuffers], steps: usize, par: Products) {
        if buffers.len() == 1 {
            for _ in 0..steps {
                buffers[0].forward(model, par);
            }
            return;
        }
        let mid = buffers.len() / 2;
        let (b0, b1) = buffers.split_at_mut(mid);
        #[cfg(feature = "parallel")]
        rayon::join(
            || split(model, b0, steps, par),
            || split(model, b1, steps, par),
        );
        #[cfg(not(feature = "parallel"))]
        {
            split(model, b0, steps, par);
            split(model, b1, steps, par);
        }
    }
    split(model, buffers, steps, par);
}

/// [`products_call`] on the bf16 products: `steps` forward passes of every chunk through
/// the packed layers (the first layer in f32 on all its inputs), their epilogues fused.
fn bf16_products_call(buffers: &mut [Bf16Products], steps: usize, par: Products) {
    if buffers.len() == 1 {
        for _ in 0..steps {
            buffers[0].forward(par);
        }
        return;
    }
    let mid = buffers.len() / 2;
    let (b0, b1) = buffers.split_at_mut(mid);
    #[cfg(feature = "parallel")]
    rayon::join(
        || bf16_products_call(b0, steps, par),
        || bf16_products_call(b1, steps, par),
    );
    #[cfg(not(feature = "parallel"))]
    {
        bf16_products_call(b0, steps, par);
        bf16_products_call(b1, steps, par);
    }
}
