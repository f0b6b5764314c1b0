"""MaskedMlp.forward equals a plain-numpy forward pass for every layout, activation and mask kind."""

import numpy as np
import pytest
import smcd
from _reference import random_net

LAYOUTS = [
    # sizes, mask_layers
    ([2, 16, 3], [0]),
    ([3, 32, 24, 2], [1]),
    ([3, 32, 24, 2], [0, 1]),
    ([3, 32, 24, 2], [0]),
    ([4, 20, 30, 10, 5], [0, 2]),
    ([4, 20, 30, 10, 5], [1]),
]


@pytest.mark.parametrize("sizes,mask_layers", LAYOUTS)
@pytest.mark.parametrize("activation", ["relu", "tanh", "elu"])
def test_forward_matches_reference(sizes, mask_layers, activation):
    rng = np.random.default_rng(len(sizes) * 100 + sum(mask_layers))
    net = random_net(rng, sizes, activation=activation, dropout=0.25, mask_layers=mask_layers)
    model = net.smcd()
    assert model.mask_dim == net.mask_dim
    assert model.mask_layers == mask_layers
    batch = 7
    x = rng.standard_normal((batch, sizes[0])).astype(np.float32)

    # Eval mode, and the same through a mask of 1 - p everywhere.
    y = model.forward(x)
    assert y.dtype == np.float32 and y.shape == (batch, sizes[-1])
    np.testing.assert_allclose(y, net.forward(x), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(
        model.forward(x, mask=np.full(net.mask_dim, 0.75)), y, rtol=1e-5, atol=1e-6
    )

    # One binary mask for the whole batch, given as bool.
    shared = rng.random(net.mask_dim) < 0.75
    np.testing.assert_allclose(
        model.forward(x, mask=shared), net.forward(x, shared), rtol=1e-5, atol=1e-5
    )

    # Real-valued masks, one per sample.
    per_sample = rng.random((batch, net.mask_dim)).astype(np.float32)
    np.testing.assert_allclose(
        model.forward(x, mask=per_sample), net.forward(x, per_sample), rtol=1e-5, atol=1e-5
    )

    # One input as a vector.
    y1 = model.forward(x[3], mask=shared)
    assert y1.shape == (sizes[-1],)
    np.testing.assert_allclose(y1, net.forward(x[3:4], shared)[0], rtol=1e-5, atol=1e-5)


def test_other_dtypes_and_layouts_are_converted():
    rng = np.random.default_rng(3)
    net = random_net(rng, [3, 12, 2])
    model = net.smcd()
    x64 = rng.standard_normal((5, 3))
    expected = model.forward(x64.astype(np.float32))
    np.testing.assert_array_equal(model.forward(x64), expected)  # float64 in, converted once
    np.testing.assert_array_equal(model.forward(np.asfortranarray(x64)), expected)
    strided = np.repeat(x64.astype(np.float32), 2, axis=1)[:, ::2]  # a float32 view with strides
    assert not strided.flags.c_contiguous
    np.testing.assert_array_equal(model.forward(strided), expected)
    np.testing.assert_array_equal(model.forward(x64.tolist()), expected)  # nested lists
    np.testing.assert_array_equal(
        model.forward(np.arange(3)), model.forward(np.arange(3.0))
    )  # ints
    assert model.forward(x64).dtype == np.float32


def test_model_properties():
    rng = np.random.default_rng(4)
    net = random_net(rng, [3, 12, 9, 2], activation="tanh", dropout=0.1, mask_layers=[0, 1])
    model = net.smcd()
    assert (model.n_in, model.n_out, model.mask_dim) == (3, 2, 21)
    assert model.layer_sizes == [3, 12, 9, 2]
    assert model.dropout == 0.1
    assert model.activation == "tanh"
    for got, want in zip(model.weights, net.weights, strict=True):
        assert got.dtype == np.float32
        np.testing.assert_array_equal(got, want)
    for got, want in zip(model.biases, net.biases, strict=True):
        np.testing.assert_array_equal(got, want)
    assert "3 -> 12 -> 9 -> 2" in repr(model)
    last = smcd.MaskedMlp(net.weights, net.biases, dropout=0.1, mask_layers="last")
    every = smcd.MaskedMlp(net.weights, net.biases, dropout=0.1, mask_layers="all")
    assert last.mask_layers == [1] and every.mask_layers == [0, 1]
    assert model.activation == "tanh" and last.activation == "relu"
