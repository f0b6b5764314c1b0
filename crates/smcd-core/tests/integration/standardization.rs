//! A model that carries a standardisation: its statistics round-trip through safetensors
//! bit for bit (and files without them still load), it computes the naive formula
//! `net((x - μ_in) / σ_in) · σ_out + μ_out`, its Jacobian and loss are those of the
//! network on standardised data, training it equals training the network on
//! standardised data, and the filter on it equals the filter on the bare network fed
//! standardised inputs and observations (its likelihood in standardised target units).

use crate::common;

use common::{normals, random_model};
use smcd_core::{
    Activation, Dataset, Error, FilterConfig, Gradients, Mask, MaskSpec, MaskedMlp,
    MultiTaskConfig, PredictMode, SmcdFilter, Standardization, Workspace,
};

const N_IN: usize = 4;
const N_OUT: usize = 3;

fn stats(seed: u64) -> Standardization {
    Standardization::new(
        normals(seed, N_IN).iter().map(|v| 3.0 * v).collect(),
        normals(seed + 1, N_IN)
            .iter()
            .map(|v| 0.1 + v.abs())
            .collect(),
        normals(seed + 2, N_OUT).iter().map(|v| 2.0 * v).collect(),
        normals(seed + 3, N_OUT)
            .iter()
            .map(|v| 0.05 + v.abs())
            .collect(),
    )
    .unwrap()
}

fn models() -> (MaskedMlp, MaskedMlp, Standardization) {
    let net = random_model(
        1,
        &[N_IN, 32, 24, N_OUT],
        MaskSpec::All,
        0.5,
        Activation::Relu,
    );
    let st = stats(10);
    let model = net.clone().with_standardization(Some(st.clone())).unwrap();
    (net, model, st)
}

fn standardise(v: &[f32], mean: &[f32], std: &[f32]) -> Vec<f32> {
    let w = mean.len();
    v.iter()
        .enumerate()
        .map(|(i, x)| (x - mean[i % w]) / std[i % w])
        .collect()
}

#[test]
fn statistics_round_trip_through_safetensors_bit_for_bit() {
    let (net, model, st) = models();
    let bytes = model.to_safetensors_bytes().unwrap();
    let back = MaskedMlp::from_safetensors_bytes(&bytes).unwrap();
    assert_eq!(back, model);
    let got = back.standardization().unwrap();
    for (a, b) in [
        (got.in_mean(), st.in_mean()),
        (got.in_std(), st.in_std()),
        (got.out_mean(), st.out_mean()),
        (got.out_std(), st.out_std()),
    ] {
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(a), bits(b));
    }
    assert_eq!(back.to_safetensors_bytes().unwrap(), bytes);

    // A file without the statistics (every file written before them) loads without.
    let old = MaskedMlp::from_safetensors_bytes(&net.to_safetensors_bytes().unwrap()).unwrap();
    assert_eq!(old.standardization(), None);
    assert_eq!(old, net);
}

#[test]
fn partial_or_misshapen_statistics_are_named_errors() {
    let (net, _, st) = models();
    let with = |tensors: Vec<(&str, Vec<f32>)>| {
        // The network's own tensors plus `tensors`.
        let base = net.to_safetensors_bytes().unwrap();
        let parsed = safetensors::SafeTensors::deserialize(&base).unwrap();
        let (_, meta) = safetensors::SafeTensors::read_metadata(&base).unwrap();
        let mut owned: Vec<(String, Vec<u8>, Vec<usize>)> = parsed
            .iter()
            .map(|(n, v)| (n.to_string(), v.data().to_vec(), v.shape().to_vec()))
            .collect();
        for (n, v) in tensors {
            let data = v.iter().flat_map(|x| x.to_le_bytes()).collect();
            owned.push((n.to_string(), data, vec![v.len()]));
        }
        let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = owned
            .iter()
            .map(|(n, d, s)| {
                let view =
                    safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), d);
                (n.clone(), view.unwrap())
            })
            .collect();
        let bytes = safetensors::serialize(views, meta.metadata().clone()).unwrap();
        MaskedMlp::from_safetensors_bytes(&bytes)
    };
    let err = with(vec![
        ("standardize.in_mean", st.in_mean().to_vec()),
        ("standardize.in_std", st.in_std().to_vec()),
        ("standardize.out_mean", st.out_mean().to_vec()),
    ])
    .unwrap_err();
    assert_eq!(
        err.to_string(),
        "missing tensor \"standardize.out_std\" in weights file"
    );
    let err = with(vec![
        ("standardize.in_mean", st.in_mean().to_vec()),
        ("standardize.in_std", st.in_std().to_vec()),
        ("standardize.out_mean", vec![0.0; N_OUT + 1]),
        ("standardize.out_std", st.out_std().to_vec()),
    ])
    .unwrap_err();
    assert_eq!(
        err.to_string(),
        "shape mismatch for standardize.out_mean: expected [3], got [4]"
    );
    let err = with(vec![
        ("standardize.in_mean", st.in_mean().to_vec()),
        ("standardize.in_std", vec![1.0, 0.0, 1.0, 1.0]),
        ("standardize.out_mean", st.out_mean().to_vec()),
        ("standardize.out_std", st.out_std().to_vec()),
    ])
    .unwrap_err();
    assert_eq!(
        err.to_string(),
        "standardisation in_std[1] = 0 must be finite and > 0"
    );
}

#[test]
fn bad_statistics_are_errors() {
    let (net, _, _) = models();
    let err = Standardization::new(vec![0.0; 2], vec![1.0; 3], vec![0.0], vec![1.0]);
    assert_eq!(
        err.unwrap_err().to_string(),
        "shape mismatch for in_std length (in_mean length): expected 2, got 3"
    );
    let err = Standardization::new(vec![0.0], vec![1.0], vec![0.0], vec![f32::NAN]);
    assert!(matches!(
        err,
        Err(Error::InvalidStd { what: "out_std", index: 0, value }) if value.is_nan()
    ));
    let wrong = Standardization::new(vec![0.0; 2], vec![1.0; 2], vec![0.0; 3], vec![1.0; 3]);
    let err = net.with_standardization(Some(wrong.unwrap())).unwrap_err();
    assert_eq!(
        err.to_string(),
        "shape mismatch for standardisation input width (n_in): expected 4, got 2"
    );
}

#[test]
fn fit_gives_column_means_and_population_stds() {
    // Column 0: 1, 2, 3, 6 (mean 3, variance 3.5); column 1 is constant.
    let x = [1.0, 5.0, 2.0, 5.0, 3.0, 5.0, 6.0, 5.0];
    let y = [0.0, 0.0, 0.0, 4.0];
    let st = Standardization::fit(&x, &y, 2, 1).unwrap();
    assert_eq!(st.in_mean(), [3.0, 5.0]);
    assert_eq!(st.in_std(), [3.5f64.sqrt() as f32, 1.0]);
    assert_eq!(st.out_mean(), [1.0]);
    assert_eq!(st.out_std(), [3.0f64.sqrt() as f32]);
}

#[test]
fn forward_and_jacobian_follow_the_naive_formula() {
    let (net, model, st) = models();
    let batch = 9;
    let x = normals(30, batch * N_IN);
    let mask: Vec<f32> = (0..net.mask_dim())
        .map(|i| [0.0, 1.0, 0.3][i % 3])
        .collect();
    for m in [Mask::Eval, Mask::Shared(&mask)] {
        let inner = net
            .forward(&standardise(&x, st.in_mean(), st.in_std()), batch, m)
            .unwrap();
        let want: Vec<f32> = inner
            .iter()
            .enumerate()
            .map(|(i, y)| y * st.out_std()[i % N_OUT] + st.out_mean()[i % N_OUT])
            .collect();
        assert_eq!(model.forward(&x, batch, m).unwrap(), want);

        // ∂y/∂x = diag(σ_out) J_net diag(1 / σ_in), and against central differences.
        let x0 = &x[..N_IN];
        let jac = model.input_jacobian(x0, m).unwrap();
        let jnet = net
            .input_jacobian(&standardise(x0, st.in_mean(), st.in_std()), m)
            .unwrap();
        for o in 0..N_OUT {
            for i in 0..N_IN {
                let want = jnet[o * N_IN + i] * st.out_std()[o] / st.in_std()[i];
                assert_eq!(jac[o * N_IN + i], want);
                let h = 1e-2 * st.in_std()[i];
                let (mut xp, mut xm) = (x0.to_vec(), x0.to_vec());
                xp[i] += h;
                xm[i] -= h;
                let fd = (model.forward(&xp, 1, m).unwrap()[o]
                    - model.forward(&xm, 1, m).unwrap()[o])
                    / (2.0 * h);
                let tol = 2e-2 * (1.0 + want.abs());
                assert!((fd - want).abs() <= tol, "J[{o},{i}]: {want} vs fd {fd}");
            }
        }
    }
}

#[test]
fn loss_and_gradients_are_the_networks_on_standardised_data() {
    let (net, model, st) = models();
    let batch = 7;
    let x = normals(40, batch * N_IN);
    let y = normals(41, batch * N_OUT);
    let mut ws = Workspace::default();
    let (mut g_model, mut g_net) = (Gradients::zeros_like(&net), Gradients::zeros_like(&net));
    let l_model = model
        .loss_and_grad(&x, &y, batch, Mask::Eval, &mut g_model, &mut ws)
        .unwrap();
    let l_net = net
        .loss_and_grad(
            &standardise(&x, st.in_mean(), st.in_std()),
            &standardise(&y, st.out_mean(), st.out_std()),
            batch,
            Mask::Eval,
            &mut g_net,
            &mut Workspace::default(),
        )
        .unwrap();
    assert_eq!(l_model, l_net);
    assert_eq!(g_model, g_net);
}

#[test]
fn training_a_standardised_model_trains_its_network_on_standardised_data() {
    let (net, model, st) = models();
    let len = 64;
    let x = normals(50, len * N_IN);
    let y = normals(51, len * N_OUT);
    let raw = Dataset::single_task(x.clone(), y.clone(), N_IN, N_OUT).unwrap();
    let standardised = Dataset::single_task(
        standardise(&x, st.in_mean(), st.in_std()),
        standardise(&y, st.out_mean(), st.out_std()),
        N_IN,
        N_OUT,
    )
    .unwrap();
    assert_eq!(raw.standardized(&st).unwrap(), standardised);
    let config = MultiTaskConfig {
        epochs: 3,
        batch_size: 16,
        lr: 1e-2,
        seed: 5,
    };
    let (mut model, mut net) = (model, net);
    let r_model =
        smcd_core::train::train_multitask(&mut model, &raw, &config, &mut |_| {}).unwrap();
    let r_net =
        smcd_core::train::train_multitask(&mut net, &standardised, &config, &mut |_| {}).unwrap();
    assert_eq!(r_model.epoch_losses, r_net.epoch_losses);
    assert_eq!(model.standardization(), Some(&st));
    assert_eq!(model.layers(), net.layers());
}

#[test]
fn the_filter_works_in_standardised_target_units() {
    let (net, model, st) = models();
    let config = FilterConfig {
        n_particles: 300,
        flip_prob: 0.02,
        sigma_obs: 0.3.into(),
        seed: 7,
        ..Default::default()
    };
    let mut f_model = SmcdFilter::new(model, config.clone()).unwrap();
    let mut f_net = SmcdFilter::new(net, config).unwrap();
    let steps = 6;
    let xs = normals(60, steps * N_IN);
    let zs = normals(61, steps * N_OUT);
    for t in 0..steps {
        let (x, z) = (
            &xs[t * N_IN..(t + 1) * N_IN],
            &zs[t * N_OUT..(t + 1) * N_OUT],
        );
        let (xn, zn) = (
            standardise(x, st.in_mean(), st.in_std()),
            standardise(z, st.out_mean(), st.out_std()),
        );
        let r_model = f_model.step(x, z).unwrap();
        let r_net = f_net.step(&xn, &zn).unwrap();
        assert_eq!(r_model, r_net, "step {t}");
        assert_eq!(f_model.weights(), f_net.weights());
        assert_eq!(f_model.mmse_mask(), f_net.mmse_mask());
        assert_eq!(f_model.step_predictions(), f_net.step_predictions());
        let mut mixture = f_net.mixture_prediction().to_vec();
        st.outputs_in_place(&mut mixture);
        assert_eq!(f_model.mixture_prediction(), mixture);

        // Predictions come back in raw units, the Jacobian is ∂y/∂x.
        for mode in [PredictMode::Mmse, PredictMode::Mixture] {
            let mut want = f_net.predict(&xn, mode).unwrap();
            st.outputs_in_place(&mut want);
            assert_eq!(f_model.predict(x, mode).unwrap(), want);
        }
        let mut jac = vec![0.0; N_OUT * N_IN];
        let mut jnet = vec![0.0; N_OUT * N_IN];
        f_model.jacobian_into(x, &mut jac).unwrap();
        f_net.jacobian_into(&xn, &mut jnet).unwrap();
        for o in 0..N_OUT {
            for i in 0..N_IN {
                let want = jnet[o * N_IN + i] * st.out_std()[o] / st.in_std()[i];
                assert_eq!(jac[o * N_IN + i], want);
            }
        }
        let n = f_model.n_particles();
        let (mut p_model, mut p_net) = (vec![0.0; n * N_OUT], vec![0.0; n * N_OUT]);
        f_model.predict_particles_into(x, &mut p_model).unwrap();
        f_net.predict_particles_into(&xn, &mut p_net).unwrap();
        st.outputs_in_place(&mut p_net);
        assert_eq!(p_model, p_net);
    }
}
