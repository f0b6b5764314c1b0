"""The trainer on numpy data: it fits, it is deterministic under a seed, Reptile with a zero
outer learning rate changes nothing, and bad data raises the mapped exceptions."""

import numpy as np
import pytest
import smcd


def tasks(rng, n_tasks, per_task):
    """y = f(x) + c_t: a shared nonlinear map plus a per-task offset."""
    xs, ys = [], []
    for _ in range(n_tasks):
        c = 0.1 * rng.standard_normal(2)
        x = rng.uniform(-1.5, 1.5, (per_task, 2))
        y = np.stack([np.sin(2 * x[:, 0]) + 0.5 * x[:, 1], np.cos(x[:, 1]) * x[:, 0]], axis=1) + c
        xs.append(x)
        ys.append(y)
    offsets = np.arange(n_tasks + 1) * per_task
    return np.concatenate(xs).astype(np.float32), np.concatenate(ys).astype(np.float32), offsets


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    return tasks(rng, 6, 200), tasks(rng, 3, 200)


def test_init_mlp():
    m = smcd.init_mlp([2, 16, 8, 3], activation="tanh", dropout=0.25, mask_layers="all", seed=3)
    assert m.layer_sizes == [2, 16, 8, 3]
    assert (m.activation, m.dropout, m.mask_layers) == ("tanh", 0.25, [0, 1])
    assert m == smcd.init_mlp(
        [2, 16, 8, 3], activation="tanh", dropout=0.25, mask_layers="all", seed=3
    )
    assert m != smcd.init_mlp(
        [2, 16, 8, 3], activation="tanh", dropout=0.25, mask_layers="all", seed=4
    )
    assert smcd.init_mlp([2, 4, 1]).mask_layers == [0]
    # PyTorch's nn.Linear default: uniform in +-1/sqrt(fan_in).
    assert np.abs(m.weights[0]).max() <= 1 / np.sqrt(2)
    with pytest.raises(smcd.InvalidParameterError):
        smcd.init_mlp([2])


def test_train_multitask_fits_and_is_deterministic(data):
    (x, y, offsets), (hx, hy, _) = data
    model = smcd.init_mlp([2, 64, 64, 2], dropout=0.1, seed=1)
    untrained = smcd.evaluate_mse(model, hx, hy)
    calls = []
    kwargs = {"epochs": 40, "batch_size": 32, "lr": 3e-3, "seed": 5, "task_offsets": offsets}
    trained, report = smcd.train_multitask(
        model, x, y, progress=lambda *a: calls.append(a), **kwargs
    )
    assert model == smcd.init_mlp([2, 64, 64, 2], dropout=0.1, seed=1)  # the input is not changed
    mse = smcd.evaluate_mse(trained, hx, hy)
    assert mse < 0.1 * untrained, (mse, untrained)
    np.testing.assert_allclose(
        mse, np.mean((trained.forward(hx).astype(np.float64) - hy) ** 2), rtol=1e-4
    )
    assert isinstance(report, smcd.TrainReport)
    assert len(report.epoch_losses) == 40 and report.epoch_losses[-1] < report.epoch_losses[0]
    assert report.samples_per_s > 0
    assert [c[:2] for c in calls] == [(e, 40) for e in range(1, 41)]
    assert [c[2] for c in calls] == report.epoch_losses
    again, report2 = smcd.train_multitask(model, x, y, **kwargs)
    for a, b in zip(trained.weights + trained.biases, again.weights + again.biases, strict=True):
        np.testing.assert_array_equal(a, b)
    assert report2.epoch_losses == report.epoch_losses
    other, _ = smcd.train_multitask(model, x, y, **{**kwargs, "seed": 6})
    assert other != trained


def test_train_reptile(data):
    (x, y, offsets), (hx, hy, _) = data
    model = smcd.init_mlp([2, 32, 32, 2], dropout=0.1, seed=2)
    frozen, report = smcd.train_reptile(
        model, x, y, task_offsets=list(offsets), epochs=2, outer_lr_start=0.0, outer_lr_end=0.0
    )
    for a, b in zip(model.weights + model.biases, frozen.weights + frozen.biases, strict=True):
        np.testing.assert_array_equal(a, b)
    assert len(report.epoch_losses) == 2
    calls = []
    trained, _ = smcd.train_reptile(
        model,
        x,
        y,
        task_offsets=offsets,
        epochs=10,
        inner_lr=0.02,
        outer_lr_start=0.5,
        seed=1,
        progress=lambda *a: calls.append(a),
    )
    assert [c[0] for c in calls] == list(range(1, 11))
    assert smcd.evaluate_mse(trained, hx, hy) < smcd.evaluate_mse(model, hx, hy)


def test_progress_exception_is_raised(data):
    (x, y, _), _ = data
    model = smcd.init_mlp([2, 8, 2], seed=0)

    def boom(epoch, epochs, loss):
        raise KeyError("stop")

    with pytest.raises(KeyError, match="stop"):
        smcd.train_multitask(model, x, y, epochs=2, progress=boom)
    with pytest.raises(TypeError, match="callable"):
        smcd.train_multitask(model, x, y, epochs=1, progress=3)


def test_bad_training_data_raises(data):
    (x, y, _offsets), _ = data
    model = smcd.init_mlp([2, 8, 2], seed=0)
    with pytest.raises(smcd.ShapeError, match=r"x: expected shape \(n, 2\)"):
        smcd.train_multitask(model, x[:, :1], y, epochs=1)
    with pytest.raises(smcd.ShapeError, match=r"y: expected shape \(1200, 2\)"):
        smcd.train_multitask(model, x, y[:-1], epochs=1)
    bad = y.copy()
    bad[3, 1] = np.nan
    with pytest.raises(smcd.NonFiniteError):
        smcd.train_multitask(model, x, bad, epochs=1)
    with pytest.raises(smcd.InvalidParameterError, match="task_offsets"):
        smcd.train_reptile(model, x, y, task_offsets=[0, 5, 3, 1200], epochs=1)
    with pytest.raises(smcd.InvalidParameterError, match="batch_size"):
        smcd.train_multitask(model, x, y, epochs=1, batch_size=0)
    with pytest.raises(smcd.ShapeError):
        smcd.evaluate_mse(model, x, y[:, :1])
