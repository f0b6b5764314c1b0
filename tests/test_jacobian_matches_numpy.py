"""MaskedMlp.jacobian and SmcdFilter.jacobian equal a numpy forward-mode Jacobian and finite differences."""

import numpy as np
import pytest
import smcd
from _reference import random_net


@pytest.mark.parametrize(
    "sizes,mask_layers,activation",
    [
        ([2, 16, 2], [0], "relu"),
        ([3, 24, 20, 2], [1], "tanh"),
        ([3, 24, 20, 4], [0, 1], "elu"),
        ([2, 10, 12, 8, 3], [0, 2], "tanh"),
    ],
)
def test_jacobian_matches_reference(sizes, mask_layers, activation):
    rng = np.random.default_rng(sum(sizes))
    net = random_net(rng, sizes, activation=activation, mask_layers=mask_layers)
    model = net.smcd()
    n_in, n_out = sizes[0], sizes[-1]
    x = rng.standard_normal((5, n_in)).astype(np.float32)
    mask = (rng.random(net.mask_dim) < 0.5).astype(np.float32)
    per_sample = rng.random((5, net.mask_dim)).astype(np.float32)

    j = model.jacobian(x[0])
    assert j.shape == (n_out, n_in) and j.dtype == np.float32
    np.testing.assert_allclose(j, net.jacobian(x[0]), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(
        model.jacobian(x[1], mask=mask), net.jacobian(x[1], mask), rtol=1e-4, atol=1e-5
    )

    jb = model.jacobian(x, mask=per_sample)
    assert jb.shape == (5, n_out, n_in)
    for b in range(5):
        np.testing.assert_allclose(jb[b], net.jacobian(x[b], per_sample[b]), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(
        model.jacobian(x, mask=mask)[2], model.jacobian(x[2], mask=mask), rtol=1e-6
    )

    if activation != "relu":  # smooth: central differences of the float64 reference agree
        eps = 1e-5
        x0 = x[0].astype(np.float64)
        fd = np.stack(
            [
                (net.forward((x0 + eps * e)[None], mask) - net.forward((x0 - eps * e)[None], mask))[
                    0
                ]
                / (2 * eps)
                for e in np.eye(n_in)
            ],
            axis=1,
        )
        np.testing.assert_allclose(model.jacobian(x[0], mask=mask), fd, rtol=1e-3, atol=1e-4)


def test_filter_jacobian_is_model_jacobian_under_mmse_mask():
    rng = np.random.default_rng(11)
    net = random_net(rng, [2, 32, 32, 2], mask_layers=[0, 1])
    model = net.smcd()
    f = smcd.SmcdFilter(model, n_particles=64, sigma_obs=0.2, seed=3)
    for _ in range(4):
        x = rng.standard_normal(2).astype(np.float32)
        f.step(x, model.forward(x) + 0.1)
    x = np.array([0.3, -0.7], dtype=np.float32)
    mmse = f.mmse_mask()
    np.testing.assert_allclose(f.jacobian(x), net.jacobian(x, mmse), rtol=1e-4, atol=1e-5)
    xs = rng.standard_normal((3, 2)).astype(np.float32)
    jb = f.jacobian(xs)
    assert jb.shape == (3, 2, 2)
    for b in range(3):
        np.testing.assert_allclose(jb[b], model.jacobian(xs[b], mask=mmse), rtol=1e-5, atol=1e-6)
