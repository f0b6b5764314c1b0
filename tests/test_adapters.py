"""The baselines: EvalAdapter is the eval-mode network, GdAdapter adapts it by online gradient
descent, and the two share observe/predict/jacobian/reset with SmcdFilter."""

import numpy as np
import pytest
import smcd
from _reference import random_net


@pytest.fixture
def net():
    return random_net(np.random.default_rng(0), [2, 32, 32, 2], mask_layers=[1])


def shifted_stream(net, rng, n, shift):
    xs = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
    return xs, (net.forward(xs) + shift).astype(np.float32)


def test_eval_adapter_is_the_eval_mode_network(net):
    a = smcd.EvalAdapter(net.smcd())
    x = np.random.default_rng(1).standard_normal((5, 2)).astype(np.float32)
    np.testing.assert_allclose(a.predict(x), net.forward(x), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(a.predict(x[0]), net.forward(x[:1])[0], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(a.jacobian(x[0]), net.jacobian(x[0]), rtol=1e-4, atol=1e-5)
    assert a.jacobian(x).shape == (5, 2, 2)
    a.observe(x[0], np.zeros(2))  # checks only
    np.testing.assert_allclose(a.predict(x), net.forward(x), rtol=1e-5, atol=1e-5)
    a.reset()
    assert a.model == net.smcd()


def test_gd_adapter_lowers_error_on_a_shifted_target(net):
    shift = np.array([0.5, -0.3])
    rng = np.random.default_rng(2)
    xs, zs = shifted_stream(net, rng, 60, shift)
    test_x, test_z = shifted_stream(net, rng, 200, shift)
    eval_a = smcd.EvalAdapter(net.smcd())
    gd = smcd.GdAdapter(net.smcd(), lr=1e-2, steps=2, window=16)
    for x, z in zip(xs, zs, strict=True):
        eval_a.observe(x, z)
        gd.observe(x, z)
    eval_err = np.mean((eval_a.predict(test_x) - test_z) ** 2)
    np.testing.assert_allclose(eval_err, np.mean(shift**2), rtol=1e-3)  # numpy reference forward
    gd_err = np.mean((gd.predict(test_x) - test_z) ** 2)
    assert gd_err < 0.2 * eval_err, (gd_err, eval_err)
    # The adapted model is a copy and agrees with the adapter's predictions.
    np.testing.assert_allclose(gd.model.forward(test_x), gd.predict(test_x), rtol=1e-5, atol=1e-6)
    assert gd.model != net.smcd()
    assert gd.jacobian(test_x[:3]).shape == (3, 2, 2)
    gd.reset()
    assert gd.model == net.smcd()


def test_gd_adapter_settings_and_sgd_last_layer(net):
    gd = smcd.GdAdapter(net.smcd(), lr=0.1, steps=3, window=4, optimizer="sgd", layers="last")
    assert (gd.lr, gd.steps, gd.window, gd.optimizer, gd.layers) == (0.1, 3, 4, "sgd", "last")
    xs, zs = shifted_stream(net, np.random.default_rng(3), 5, 0.5)
    for x, z in zip(xs, zs, strict=True):
        gd.observe(x, z)
    before, after = net.smcd(), gd.model
    for k in range(2):
        np.testing.assert_array_equal(before.weights[k], after.weights[k])
    assert not np.array_equal(before.weights[2], after.weights[2])
    for kwargs, match in [
        ({"optimizer": "rmsprop"}, "optimizer"),
        ({"layers": "first"}, "layers"),
        ({"lr": 0.0}, "lr"),
        ({"window": 0}, "window"),
    ]:
        with pytest.raises(smcd.InvalidParameterError, match=match):
            smcd.GdAdapter(net.smcd(), **kwargs)


def test_bad_observe_raises_and_keeps_the_model(net):
    gd = smcd.GdAdapter(net.smcd(), lr=1e-2)
    xs, zs = shifted_stream(net, np.random.default_rng(4), 3, 0.5)
    for x, z in zip(xs, zs, strict=True):
        gd.observe(x, z)
    before = gd.model
    with pytest.raises(smcd.NonFiniteError):
        gd.observe(xs[0], np.array([np.nan, 0.0]))
    with pytest.raises(smcd.NonFiniteError):
        gd.observe(np.array([np.inf, 0.0]), zs[0])
    with pytest.raises(smcd.ShapeError, match=r"z: expected shape \(2,\), got \(3,\)"):
        gd.observe(xs[0], np.zeros(3))
    with pytest.raises(smcd.ShapeError, match=r"x: expected shape \(2,\)"):
        gd.observe(xs[:2], zs[0])
    with pytest.raises(smcd.DtypeError):
        gd.observe(np.array(["a", "b"]), zs[0])
    assert gd.model == before
    e = smcd.EvalAdapter(net.smcd())
    with pytest.raises(smcd.NonFiniteError):
        e.observe(xs[0], np.array([np.nan, 0.0]))
    with pytest.raises(smcd.ShapeError):
        e.predict(np.zeros(3))


def test_the_three_share_one_interface(net):
    model = net.smcd()
    adapters = [
        smcd.EvalAdapter(model),
        smcd.GdAdapter(model),
        smcd.SmcdFilter(model, n_particles=20, seed=1),
    ]
    x, z = np.array([0.1, 0.2], np.float32), np.array([0.3, -0.1], np.float32)
    for a in adapters:
        a.observe(x, z)
        assert a.predict(x).shape == (2,)
        assert a.predict(np.stack([x, x])).shape == (2, 2)
        assert a.jacobian(x).shape == (2, 2)
    f = adapters[2]
    assert isinstance(f, smcd.SmcdFilter) and f.steps == 1
