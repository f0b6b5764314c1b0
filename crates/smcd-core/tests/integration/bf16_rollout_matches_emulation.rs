//! The bf16 rollout (`Precision::Bf16`) gives the returns and states of a naive rollout
//! that rounds what the bf16 products round (the weights of every layer after the first
//! and every hidden layer's output, to the nearest bf16) and computes the rest in f64; it
//! predicts one sequence's states as the emulation does; it stays within a stated
//! distance of the f32 rollout; it is bit-identical for any split
//! of the products and any thread count; and it refuses models it does not run.

use crate::common;

use common::{normals, random_model};
use smcd_core::plan::{LinearDeltaReward, ModelRollout, Precision, RolloutScratch};
use smcd_core::rng::Rng;
use smcd_core::{Activation, Error, Mask, MaskSpec, MaskedMlp};

const S: usize = 7;
const A: usize = 3;
const H: usize = 6;
const N: usize = 37;

/// `x` rounded to the nearest bf16, ties to even.
fn bf16(x: f64) -> f64 {
    let b = (x as f32).to_bits();
    f64::from(f32::from_bits(
        (b.wrapping_add(0x7fff + ((b >> 16) & 1))) & 0xffff_0000,
    ))
}

/// The model's delta with the bf16 path's roundings, in f64.
fn emulated_delta(model: &MaskedMlp, scales: &[Vec<f64>], x: &[f64]) -> Vec<f64> {
    let layers = model.layers();
    let mut h = x.to_vec();
    for (l, layer) in layers.iter().enumerate() {
        let rounded = l > 0;
        let w = layer.weight();
        let mut out = vec![0.0; layer.n_out()];
        for (j, o) in out.iter_mut().enumerate() {
            let mut s = f64::from(layer.bias()[j]);
            for (k, &hk) in h.iter().enumerate() {
                let wk = f64::from(w[j * layer.n_in() + k]);
                s += hk * if rounded { bf16(wk) } else { wk };
            }
            *o = if l + 1 < layers.len() {
                bf16(s.max(0.0) * scales[l][j])
            } else {
                s
            };
        }
        h = out;
    }
    h
}

fn setup(seed: u64) -> (Vec<f32>, Vec<f32>) {
    let s0: Vec<f32> = normals(seed, S).iter().map(|v| 0.5 * v).collect();
    let mut rng = Rng::from_seed(seed + 100);
    let actions = (0..N * H * A)
        .map(|_| (2.0 * rng.uniform() - 1.0) as f32)
        .collect();
    (s0, actions)
}

fn returns(
    model: &MaskedMlp,
    mask: Mask<'_>,
    precision: Precision,
    split: usize,
    s0: &[f32],
    actions: &[f32],
) -> Vec<f32> {
    let reward = LinearDeltaReward::new(vec![1.0, 0.0, -0.5, 0.0, 2.0, 0.0, 0.3], 0.05).unwrap();
    let rollout = ModelRollout::new(model, mask, s0, &reward)
        .unwrap()
        .with_product_split(split)
        .unwrap()
        .with_precision(precision)
        .unwrap();
    assert_eq!(rollout.precision(), precision);
    let mut got = vec![0.0f32; N];
    rollout
        .returns_into(actions, &mut got, &mut RolloutScratch::default())
        .unwrap();
    got
}

fn check(model: &MaskedMlp, mask: Mask<'_>, seed: u64) {
    let (s0, actions) = setup(seed);
    let scales: Vec<Vec<f64>> = {
        let layers = model.layers();
        layers[..layers.len() - 1]
            .iter()
            .enumerate()
            .map(|(l, layer)| match (model.layout().entry_for(l), mask) {
                (Some(e), Mask::Shared(m)) => m[e.offset..e.offset + layer.n_out()]
                    .iter()
                    .map(|&v| f64::from(v) * f64::from(model.mask_scale()))
                    .collect(),
                _ => vec![1.0; layer.n_out()],
            })
            .collect()
    };
    let weights = [1.0, 0.0, -0.5, 0.0, 2.0, 0.0, 0.3];
    let mut want = Vec::new();
    let mut want_final = Vec::new();
    for i in 0..N {
        let mut s: Vec<f64> = s0.iter().map(|&v| f64::from(v)).collect();
        let mut r = 0.0;
        for t in 0..H {
            let a = &actions[(i * H + t) * A..(i * H + t + 1) * A];
            let x: Vec<f64> = s
                .iter()
                .copied()
                .chain(a.iter().map(|&v| f64::from(v)))
                .collect();
            let d = emulated_delta(model, &scales, &x);
            r += d.iter().zip(weights).map(|(d, w)| d * w).sum::<f64>() + 0.05;
            for (s, d) in s.iter_mut().zip(&d) {
                *s += d;
            }
        }
        want.push(r);
        want_final.push(s);
    }
    let got = returns(model, mask, Precision::Bf16, 1, &s0, &actions);
    let f32_returns = returns(model, mask, Precision::F32, 1, &s0, &actions);
    let scale = want.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    let mut worst_f32 = 0.0f64;
    for (i, ((g, w), f)) in got.iter().zip(&want).zip(&f32_returns).enumerate() {
        // The emulation rounds the same values; what remains is f32 summation order and a
        // rare activation rounded the other way at a tie of the two orders.
        assert!(
            (f64::from(*g) - w).abs() <= 1e-3 * scale,
            "return {i}: bf16 {g} vs emulated {w} (scale {scale})"
        );
        worst_f32 = worst_f32.max((f64::from(*g) - f64::from(*f)).abs() / scale);
    }
    // bf16 against f32: each rounding is 2^-9 relative; through two rounded layers and
    // six steps the returns stay within 3 % of their largest magnitude.
    assert!(worst_f32 <= 0.03, "bf16 vs f32: {worst_f32} of the scale");
    // One candidate at a time: the last predicted state of a few sequences.
    let reward = LinearDeltaReward::coordinate(S, 0, 1.0, 0.0).unwrap();
    let one = ModelRollout::new(model, mask, &s0, &reward)
        .unwrap()
        .with_precision(Precision::Bf16)
        .unwrap();
    let mut scratch = RolloutScratch::default();
    for i in [0, N / 2, N - 1] {
        let mut states = vec![0.0f32; (H + 1) * S];
        one.predict_states_into(
            &actions[i * H * A..(i + 1) * H * A],
            &mut states,
            &mut scratch,
        )
        .unwrap();
        let sc = want_final[i].iter().fold(1.0f64, |m, v| m.max(v.abs()));
        for (j, (g, w)) in states[H * S..].iter().zip(&want_final[i]).enumerate() {
            assert!(
                (f64::from(*g) - w).abs() <= 1e-3 * sc,
                "candidate {i}, final state {j}: bf16 {g} vs emulated {w}"
            );
        }
    }
    for split in [2, 3] {
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(
            bits(&got),
            bits(&returns(model, mask, Precision::Bf16, split, &s0, &actions)),
            "bf16 returns with products split in {split}"
        );
    }
}

/// Asking `model`'s rollout for bf16 is the `precision` argument error.
fn assert_bf16_refused(model: &MaskedMlp) {
    let (s0, _) = setup(1);
    let reward = LinearDeltaReward::coordinate(S, 0, 1.0, 0.0).unwrap();
    let err = ModelRollout::new(model, Mask::Eval, &s0, &reward)
        .unwrap()
        .with_precision(Precision::Bf16)
        .unwrap_err();
    assert!(
        matches!(
            err,
            Error::InvalidArgument {
                name: "precision",
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn bf16_rollout_matches_the_emulated_roundings() {
    if !Precision::bf16_available() {
        let model = random_model(1, &[S + A, 40, S], MaskSpec::Last, 0.5, Activation::Relu);
        assert_bf16_refused(&model);
        eprintln!("this CPU has no AVX-512 BF16: only the error is tested");
        return;
    }
    // Widths that are not whole panels (32) or tiles, one and two hidden layers.
    let one = random_model(1, &[S + A, 40, S], MaskSpec::Last, 0.5, Activation::Relu);
    check(&one, Mask::Eval, 11);
    let two = random_model(2, &[S + A, 70, 33, S], MaskSpec::All, 0.5, Activation::Relu);
    let mut rng = Rng::from_seed(4);
    let mask: Vec<f32> = (0..two.mask_dim()).map(|_| rng.uniform() as f32).collect();
    check(&two, Mask::Shared(&mask), 12);
    check(&two, Mask::Eval, 13);
}

#[test]
fn bf16_refuses_what_it_does_not_run() {
    let tanh = random_model(1, &[S + A, 40, S], MaskSpec::Last, 0.5, Activation::Tanh);
    assert_bf16_refused(&tanh);
    assert_eq!("bf16".parse::<Precision>().unwrap(), Precision::Bf16);
    assert_eq!("f32".parse::<Precision>().unwrap(), Precision::F32);
    let err = "fp16".parse::<Precision>().unwrap_err();
    assert!(err.to_string().contains("fp16"), "{err}");
}

/// Weights packed once (`PackedWeights`) and reused by objectives at other states and
/// masks give the same bits as packing in each objective; a packing of another shape is
/// an error naming both shapes.
#[test]
fn packed_weights_reused_give_the_same_bits() {
    use smcd_core::plan::PackedWeights;
    if !Precision::bf16_available() {
        eprintln!("skipped: this CPU has no AVX-512 BF16");
        return;
    }
    let model = random_model(
        21,
        &[S + A, 64, 48, S],
        MaskSpec::All,
        0.5,
        Activation::Relu,
    );
    let reward = LinearDeltaReward::coordinate(S, 0, 1.0, 0.05).unwrap();
    let packed = PackedWeights::new(&model).unwrap();
    let mut rng = Rng::from_seed(5);
    for seed in 0..3 {
        let (s0, actions) = setup(30 + seed);
        let mask: Vec<f32> = (0..model.mask_dim())
            .map(|_| rng.uniform() as f32)
            .collect();
        let run = |rollout: ModelRollout<'_, _>| {
            let mut got = vec![0.0f32; N];
            rollout
                .returns_into(&actions, &mut got, &mut RolloutScratch::default())
                .unwrap();
            got.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        };
        let fresh = ModelRollout::new(&model, Mask::Shared(&mask), &s0, &reward)
            .unwrap()
            .with_precision(Precision::Bf16)
            .unwrap();
        let reused = ModelRollout::new(&model, Mask::Shared(&mask), &s0, &reward)
            .unwrap()
            .with_packed(&packed)
            .unwrap();
        assert_eq!(reused.precision(), Precision::Bf16);
        assert_eq!(run(fresh), run(reused));
    }
    let other = random_model(22, &[S + A, 32, S], MaskSpec::Last, 0.5, Activation::Relu);
    let (s0, _) = setup(1);
    let err = ModelRollout::new(&other, Mask::Eval, &s0, &reward)
        .unwrap()
        .with_packed(&packed)
        .unwrap_err();
    assert_eq!(
        err.to_string(),
        format!(
            "shape mismatch for packed weights' widths: expected {:?} (the model's), got {:?}",
            [S + A, 32, S],
            [S + A, 64, 48, S]
        )
    );
}
