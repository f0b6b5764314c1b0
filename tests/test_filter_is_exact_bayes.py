"""With flip_prob=0 the masks are fixed, and the filter's weights, MMSE mask, ESS and log
evidence must equal the exact Bayesian update over those masks, computed here in numpy."""

import numpy as np
import pytest
import smcd
from _reference import log_likelihoods, logsumexp, random_net

CASES = [
    # sizes, mask_layers, activation, sigma_obs
    ([2, 24, 2], [0], "relu", 0.3),
    ([2, 32, 32, 2], [1], "relu", 0.3),
    ([2, 32, 32, 2], [0, 1], "relu", [0.2, 0.4]),
    ([3, 16, 20, 3], [0], "tanh", 0.25),
    ([2, 20, 16, 12, 2], [0, 2], "elu", 0.3),
]


@pytest.mark.parametrize("sizes,mask_layers,activation,sigma", CASES)
def test_weights_follow_exact_bayes_without_resampling(sizes, mask_layers, activation, sigma):
    rng = np.random.default_rng(len(sizes) + len(mask_layers))
    net = random_net(rng, sizes, activation=activation, mask_layers=mask_layers)
    model = net.smcd()
    n = 150  # more than one chunk of 128 particles
    f = smcd.SmcdFilter(
        model, n_particles=n, flip_prob=0.0, sigma_obs=sigma, ess_threshold=0.0, seed=5
    )
    masks = f.masks.astype(np.float64)
    assert masks.shape == (n, net.mask_dim)
    np.testing.assert_allclose(f.mmse_mask(), masks.mean(axis=0), atol=1e-6)

    truth = (rng.random(net.mask_dim) < 0.5).astype(np.float32)
    loglik = np.zeros(n)
    log_evidence = 0.0
    for t in range(6):
        x = rng.standard_normal(sizes[0]).astype(np.float32)
        z = (net.forward(x[None], truth)[0] + 0.1 * rng.standard_normal(sizes[-1])).astype(
            np.float32
        )
        preds = net.forward(np.broadcast_to(x, (n, sizes[0])), masks)
        np.testing.assert_allclose(f.predict_particles(x), preds, rtol=1e-4, atol=1e-5)
        prev_log_w = loglik - logsumexp(loglik)
        ll = log_likelihoods(preds, z, np.asarray(sigma))
        increment = logsumexp(prev_log_w + ll)
        log_evidence += increment
        loglik += ll

        report = f.step(x, z)

        log_w = loglik - logsumexp(loglik)
        w = np.exp(log_w)
        assert report.resampled is False
        np.testing.assert_allclose(f.log_weights, log_w, atol=1e-3)
        np.testing.assert_allclose(f.weights, w, rtol=1e-3, atol=1e-9)
        np.testing.assert_allclose(f.weights.sum(), 1.0, rtol=1e-12)
        np.testing.assert_allclose(report.ess, 1.0 / (w**2).sum(), rtol=1e-3)
        np.testing.assert_allclose(f.ess, report.ess)
        np.testing.assert_allclose(report.log_evidence_increment, increment, rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(report.max_log_likelihood, ll.max(), rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(f.log_evidence, log_evidence, rtol=1e-5, atol=1e-3)
        np.testing.assert_allclose(f.mmse_mask(), w @ masks, rtol=1e-4, atol=1e-5)
        np.testing.assert_array_equal(f.masks, masks.astype(bool))  # flip_prob = 0: unchanged
        assert f.steps == t + 1

    # Predictions: the network under the MMSE mask, its rounding, the weighted mixture.
    x = rng.standard_normal(sizes[0]).astype(np.float32)
    mmse = f.mmse_mask()
    np.testing.assert_allclose(f.predict(x), model.forward(x, mask=mmse), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(
        f.predict(x, mode="binarized"), model.forward(x, mask=mmse > 0.5), rtol=1e-6, atol=1e-6
    )
    mixture = w @ net.forward(np.broadcast_to(x, (n, sizes[0])), masks)
    np.testing.assert_allclose(f.predict(x, mode="mixture"), mixture, rtol=1e-4, atol=1e-5)
    xs = rng.standard_normal((4, sizes[0])).astype(np.float32)
    np.testing.assert_allclose(f.predict(xs), model.forward(xs, mask=mmse), rtol=1e-6, atol=1e-6)


def test_set_masks_then_exact_update_with_resampling():
    rng = np.random.default_rng(21)
    net = random_net(rng, [2, 16, 16, 2], mask_layers=[1])
    model = net.smcd()
    n, d = 40, net.mask_dim
    f = smcd.SmcdFilter(
        model, n_particles=n, flip_prob=0.0, sigma_obs=0.3, seed=2
    )  # resample every step
    masks = rng.random((n, d)) < 0.5
    f.set_masks(masks)
    np.testing.assert_array_equal(f.masks, masks)
    np.testing.assert_allclose(f.weights, np.full(n, 1.0 / n))
    for _ in range(5):
        x = rng.standard_normal(2).astype(np.float32)
        z = rng.standard_normal(2).astype(np.float32)
        before = f.masks
        ll = log_likelihoods(net.forward(np.broadcast_to(x, (n, 2)), before), z, np.asarray(0.3))
        w = np.exp(ll - logsumexp(ll))
        report = f.step(x, z)
        assert report.resampled is True
        np.testing.assert_allclose(report.ess, 1.0 / (w**2).sum(), rtol=1e-3)
        # The MMSE mask is taken at the weighting, before resampling.
        np.testing.assert_allclose(f.mmse_mask(), w @ before, rtol=1e-4, atol=1e-5)
        # Resampling copies whole masks and resets the weights.
        rows = {r.tobytes() for r in before}
        assert all(r.tobytes() in rows for r in f.masks)
        np.testing.assert_allclose(f.weights, np.full(n, 1.0 / n))


def test_same_seed_same_run_and_run_equals_steps():
    rng = np.random.default_rng(8)
    net = random_net(rng, [2, 32, 32, 2], mask_layers=[0, 1])
    model = net.smcd()
    xs = rng.standard_normal((20, 2)).astype(np.float32)
    zs = rng.standard_normal((20, 2)).astype(np.float32)
    a = smcd.SmcdFilter(model, n_particles=300, flip_prob=0.02, sigma_obs=0.5, seed=9)
    b = smcd.SmcdFilter(model, n_particles=300, flip_prob=0.02, sigma_obs=0.5, seed=9)
    ess_run = a.run(xs, zs)
    ess_steps = [b.step(x, z).ess for x, z in zip(xs, zs, strict=True)]
    assert ess_run.dtype == np.float64 and ess_run.shape == (20,)
    np.testing.assert_array_equal(ess_run, ess_steps)
    np.testing.assert_array_equal(a.masks, b.masks)
    np.testing.assert_array_equal(a.mmse_mask(), b.mmse_mask())
    assert a.log_evidence == b.log_evidence and a.steps == b.steps == 20


def test_filter_settings_and_repr():
    rng = np.random.default_rng(1)
    model = random_net(rng, [2, 8, 2]).smcd()
    f = smcd.SmcdFilter(
        model, n_particles=10, sigma_obs=[0.1, 0.2], resampling="residual", init="all_ones"
    )
    assert f.masks.all()
    assert (f.n_particles, f.mask_dim, f.steps) == (10, 8, 0)
    assert f.sigma_obs == [0.1, 0.2] and f.resampling == "residual" and f.ess_threshold == 1.0
    assert f.ess == 10.0 and f.log_evidence == 0.0
    f.sigma_obs = 0.3
    f.flip_prob = 0.2
    assert f.sigma_obs == 0.3 and f.flip_prob == 0.2
    assert f.model == model
    assert "n_particles=10" in repr(f)
    r = f.step([0.1, 0.2], [0.0, 0.0])
    assert isinstance(r, smcd.StepReport) and "ess=" in repr(r)
