//! The batched rollout (one matrix product per layer and step over all candidates, the
//! step-0 state part of the first layer shared, the next state written in place) gives
//! the returns and predicted states of a naive loop that rolls each candidate out alone
//! with `MaskedMlp::forward`, in eval mode and under one shared real-valued mask, for
//! ReLU and tanh networks of one and two hidden layers, with each product whole or split
//! into blocks of output columns, and for a model that standardises its inputs and
//! targets.

use crate::common;

use common::{normals, random_model};
use smcd_core::plan::{
    Candidate, FnReward, LinearDeltaReward, ModelRollout, Reward, RolloutScratch, Transitions,
};
use smcd_core::rng::Rng;
use smcd_core::{Activation, Mask, MaskSpec, MaskedMlp, Standardization};

const S: usize = 5;
const A: usize = 3;
const H: usize = 7;
const N: usize = 37;

/// The returns of each candidate rolled out alone: `s ← s + f([s, a_t])`, summing
/// `reward(s, a, s')`; and every candidate's states.
fn naive(
    model: &MaskedMlp,
    mask: Mask<'_>,
    s0: &[f32],
    actions: &[f32],
    reward: impl Fn(&[f32], &[f32], &[f32]) -> f32,
) -> (Vec<f32>, Vec<Vec<f32>>) {
    let mut returns = Vec::new();
    let mut states = Vec::new();
    for i in 0..N {
        let mut s = s0.to_vec();
        let mut traj = s.clone();
        let mut ret = 0.0f32;
        for t in 0..H {
            let a = &actions[(i * H + t) * A..(i * H + t + 1) * A];
            let x: Vec<f32> = s.iter().chain(a).copied().collect();
            let d = model.forward(&x, 1, mask).unwrap();
            let next: Vec<f32> = s.iter().zip(&d).map(|(s, d)| s + d).collect();
            ret += reward(&s, a, &next);
            traj.extend_from_slice(&next);
            s = next;
        }
        returns.push(ret);
        states.push(traj);
    }
    (returns, states)
}

fn quadratic(s: &[f32], a: &[f32], next: &[f32]) -> f32 {
    (next[0] - s[0]) + 0.3 * next[2]
        - 0.1 * a.iter().map(|v| v * v).sum::<f32>()
        - 0.05 * next.iter().map(|v| v * v).sum::<f32>()
}

fn close(what: &str, got: &[f32], want: &[f32]) {
    let scale = want.iter().fold(1.0f32, |m, v| m.max(v.abs()));
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= 2e-5 * scale,
            "{what}[{i}]: batched {g} vs naive {w} (scale {scale})"
        );
    }
}

fn check(model: &MaskedMlp, mask: Mask<'_>, seed: u64) {
    let s0: Vec<f32> = normals(seed, S).iter().map(|v| 0.5 * v).collect();
    let mut rng = Rng::from_seed(seed + 100);
    let actions: Vec<f32> = (0..N * H * A)
        .map(|_| (2.0 * rng.uniform() - 1.0) as f32)
        .collect();
    let (want, want_states) = naive(model, mask, &s0, &actions, quadratic);
    let mut scratch = RolloutScratch::default();

    let reward = FnReward::new(|c: Candidate<'_>| {
        let st: Vec<f32> = (0..S).map(|j| c.state(j)).collect();
        let a: Vec<f32> = (0..A).map(|d| c.action(d)).collect();
        let next: Vec<f32> = (0..S).map(|j| c.next_state(j)).collect();
        quadratic(&st, &a, &next)
    });
    let rollout = ModelRollout::new(model, mask, &s0, &reward).unwrap();
    let mut got = vec![0.0f32; N];
    rollout
        .returns_into(&actions, &mut got, &mut scratch)
        .unwrap();
    close("returns", &got, &want);
    // The same scratch again, and a smaller batch after a larger one.
    rollout
        .returns_into(&actions[..5 * H * A], &mut got[..5], &mut scratch)
        .unwrap();
    close("returns of 5", &got[..5], &want[..5]);

    // The linear delta reward reads the model's delta directly.
    let linear = LinearDeltaReward::new(vec![1.0, 0.0, -0.5, 0.0, 2.0], 0.05).unwrap();
    let (want_lin, _) = naive(model, mask, &s0, &actions, |s, _a, n| {
        (n[0] - s[0]) - 0.5 * (n[2] - s[2]) + 2.0 * (n[4] - s[4]) + 0.05
    });
    let rollout_lin = ModelRollout::new(model, mask, &s0, &linear).unwrap();
    rollout_lin
        .returns_into(&actions, &mut got, &mut scratch)
        .unwrap();
    close("linear returns", &got, &want_lin);

    // Each product split into blocks of output columns on rayon's threads.
    for split in [2, 3] {
        let split_rollout = ModelRollout::new(model, mask, &s0, &reward)
            .unwrap()
            .with_product_split(split)
            .unwrap();
        split_rollout
            .returns_into(&actions, &mut got, &mut scratch)
            .unwrap();
        close("returns, split products", &got, &want);
    }

    for i in [0, N / 2, N - 1] {
        let mut states = vec![0.0f32; (H + 1) * S];
        rollout
            .predict_states_into(
                &actions[i * H * A..(i + 1) * H * A],
                &mut states,
                &mut scratch,
            )
            .unwrap();
        close("states", &states, &want_states[i]);
    }
}

fn real_mask(model: &MaskedMlp, seed: u64) -> Vec<f32> {
    let mut rng = Rng::from_seed(seed);
    (0..model.mask_dim())
        .map(|_| rng.uniform() as f32)
        .collect()
}

#[test]
fn relu_two_hidden_layers_eval_and_shared_mask() {
    let model = random_model(1, &[S + A, 64, 48, S], MaskSpec::All, 0.5, Activation::Relu);
    check(&model, Mask::Eval, 1);
    let mask = real_mask(&model, 2);
    check(&model, Mask::Shared(&mask), 3);
}

#[test]
fn relu_last_layer_mask() {
    let model = random_model(
        4,
        &[S + A, 40, 72, S],
        MaskSpec::Last,
        0.3,
        Activation::Relu,
    );
    let mask = real_mask(&model, 5);
    check(&model, Mask::Shared(&mask), 6);
    check(&model, Mask::Eval, 7);
}

#[test]
fn tanh_one_hidden_layer() {
    let model = random_model(8, &[S + A, 33, S], MaskSpec::Last, 0.5, Activation::Tanh);
    check(&model, Mask::Eval, 9);
    let mask = real_mask(&model, 10);
    check(&model, Mask::Shared(&mask), 11);
}

#[test]
fn standardised_model_eval_and_shared_mask() {
    // Means and scales far from 0 and 1, so that a missing or doubled standardisation
    // changes the returns by much more than the tolerance.
    let st = Standardization::new(
        normals(20, S + A),
        normals(21, S + A).iter().map(|v| 0.2 + v.abs()).collect(),
        normals(22, S).iter().map(|v| 0.1 * v).collect(),
        normals(23, S)
            .iter()
            .map(|v| 0.05 + 0.3 * v.abs())
            .collect(),
    )
    .unwrap();
    let model = random_model(
        24,
        &[S + A, 64, 48, S],
        MaskSpec::All,
        0.5,
        Activation::Relu,
    )
    .with_standardization(Some(st))
    .unwrap();
    check(&model, Mask::Eval, 25);
    let mask = real_mask(&model, 26);
    check(&model, Mask::Shared(&mask), 27);
}

/// A reward that checks what it is shown: the views and the candidate agree, and the
/// next state is the state plus the delta.
struct Consistent;

impl Reward for Consistent {
    fn accumulate(&self, steps: &Transitions<'_>, returns: &mut [f32]) {
        let (states, actions) = (steps.states(), steps.actions());
        let (next, deltas) = (steps.next_states(), steps.deltas());
        assert_eq!((states.nrows(), states.ncols()), (steps.len(), S));
        assert_eq!((actions.nrows(), actions.ncols()), (steps.len(), A));
        for (i, r) in returns.iter_mut().enumerate() {
            let c = steps.candidate(i);
            for j in 0..S {
                assert_eq!(c.state(j) + c.delta(j), c.next_state(j));
                assert_eq!(states[(i, j)], c.state(j));
                assert_eq!(deltas[(i, j)], c.delta(j));
                assert_eq!(next[(i, j)], c.next_state(j));
                assert_eq!(steps.delta_column(j)[i], c.delta(j));
            }
            for d in 0..A {
                assert_eq!(actions[(i, d)], c.action(d));
            }
            assert_eq!(c.step(), steps.step());
            *r += c.action(0) * (1 + steps.step()) as f32;
        }
    }
}

#[test]
fn transitions_show_states_actions_and_deltas() {
    let model = random_model(12, &[S + A, 16, S], MaskSpec::Last, 0.5, Activation::Relu);
    let s0 = normals(13, S);
    let actions: Vec<f32> = (0..N * H * A).map(|i| (i % 7) as f32 / 7.0).collect();
    let rollout = ModelRollout::new(&model, Mask::Eval, &s0, &Consistent).unwrap();
    let mut got = vec![0.0f32; N];
    rollout
        .returns_into(&actions, &mut got, &mut RolloutScratch::default())
        .unwrap();
    for (i, g) in got.iter().enumerate() {
        let want: f32 = (0..H)
            .map(|t| actions[(i * H + t) * A] * (1 + t) as f32)
            .sum();
        assert!((g - want).abs() < 1e-5, "candidate {i}: {g} vs {want}");
    }
}
