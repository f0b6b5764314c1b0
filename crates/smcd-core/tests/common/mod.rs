//! Helpers shared by the integration tests: random networks and a naive f64 reference.
#![allow(dead_code)]

use smcd_core::rng::Rng;
use smcd_core::{Activation, FilterConfig, Layer, MaskSpec, MaskedMlp, SmcdFilter};

/// A random network with the given widths (`[in, h1, ..., out]`).
pub fn random_model(
    seed: u64,
    widths: &[usize],
    spec: MaskSpec,
    dropout: f32,
    act: Activation,
) -> MaskedMlp {
    let mut rng = Rng::from_seed(seed);
    let mut layers = Vec::new();
    for w in widths.windows(2) {
        let (i, o) = (w[0], w[1]);
        let s = 1.5 / (i as f64).sqrt();
        let weight = (0..o * i).map(|_| (rng.normal() * s) as f32).collect();
        let bias = (0..o).map(|_| (rng.normal() * 0.3) as f32).collect();
        layers.push(Layer::new(weight, bias, o, i).unwrap());
    }
    MaskedMlp::new(layers, act, dropout, spec).unwrap()
}

fn act_f64(a: Activation, z: f64) -> f64 {
    match a {
        Activation::Relu => z.max(0.0),
        Activation::Tanh => z.tanh(),
        Activation::Elu => {
            if z > 0.0 {
                z
            } else {
                z.exp_m1()
            }
        }
    }
}

/// The network in f64, one input, one mask (`None` = eval mode), written from the
/// definition without any of the library's kernels.
pub fn naive_forward(model: &MaskedMlp, x: &[f64], mask: Option<&[f64]>) -> Vec<f64> {
    let mut h: Vec<f64> = x.to_vec();
    let n = model.layers().len();
    let scale = 1.0 / (1.0 - f64::from(model.dropout()));
    for (l, layer) in model.layers().iter().enumerate() {
        let mut z = vec![0.0; layer.n_out()];
        for (o, zo) in z.iter_mut().enumerate() {
            let mut s = f64::from(layer.bias()[o]);
            for (i, hi) in h.iter().enumerate() {
                s += f64::from(layer.weight()[o * layer.n_in() + i]) * hi;
            }
            *zo = s;
        }
        if l + 1 < n {
            for v in z.iter_mut() {
                *v = act_f64(model.activation(), *v);
            }
            if let (Some(e), Some(m)) = (model.layout().entry_for(l), mask) {
                for (j, v) in z.iter_mut().enumerate() {
                    *v *= m[e.offset + j] * scale;
                }
            }
        }
        h = z;
    }
    h
}

/// Random 0/1 masks, `n × d`, each bit on with probability `keep`.
pub fn random_masks(seed: u64, n: usize, d: usize, keep: f64) -> Vec<u8> {
    let mut rng = Rng::from_seed(seed);
    (0..n * d).map(|_| u8::from(rng.uniform() < keep)).collect()
}

/// Random vector of standard normals.
pub fn normals(seed: u64, n: usize) -> Vec<f32> {
    let mut rng = Rng::from_seed(seed);
    (0..n).map(|_| rng.normal() as f32).collect()
}

/// `max |a - b| / max |b|`.
pub fn rel_err(a: &[f32], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    let num = a
        .iter()
        .zip(b)
        .map(|(x, y)| (f64::from(*x) - y).abs())
        .fold(0.0, f64::max);
    let den = b.iter().map(|y| y.abs()).fold(0.0, f64::max).max(1e-12);
    num / den
}

/// A filter on `model` with `n` particles, flip probability `q`, σ `sigma` and `seed`
/// (the other settings the defaults).
pub fn filter_on(model: MaskedMlp, n: usize, q: f64, sigma: f64, seed: u64) -> SmcdFilter {
    let cfg = FilterConfig {
        n_particles: n,
        flip_prob: q,
        sigma_obs: sigma.into(),
        seed,
        ..Default::default()
    };
    SmcdFilter::new(model, cfg).unwrap()
}

/// A filter's state as bits: every particle's mask words, the log-weights, the MMSE mask.
pub fn filter_state(f: &SmcdFilter) -> (Vec<u64>, Vec<u64>, Vec<u32>) {
    (
        (0..f.n_particles())
            .flat_map(|p| f.mask_words(p).to_vec())
            .collect(),
        f.log_weights().iter().map(|v| v.to_bits()).collect(),
        f.mmse_mask().iter().map(|v| v.to_bits()).collect(),
    )
}
