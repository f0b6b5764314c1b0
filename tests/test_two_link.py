"""smcd.two_link: kinematics against numpy, babbling data, held-out trajectories and tiny
runs of both experiment protocols."""

import numpy as np
import pytest
import smcd
from smcd import two_link


def numpy_end_effector(q, l1, l2):
    q1, q2 = q[..., 0], q[..., 1]
    return np.stack(
        [l1 * np.cos(q1) + l2 * np.cos(q1 + q2), l1 * np.sin(q1) + l2 * np.sin(q1 + q2)], axis=-1
    )


def test_end_effector_and_jacobian():
    rng = np.random.default_rng(0)
    q = rng.uniform(-np.pi, np.pi, (50, 2))
    l1, l2 = 0.8, 1.3
    x = two_link.end_effector(q, l1, l2)
    assert x.shape == (50, 2) and x.dtype == np.float64
    np.testing.assert_allclose(x, numpy_end_effector(q, l1, l2), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(two_link.end_effector(q[0], l1, l2), x[0], rtol=1e-12)
    np.testing.assert_allclose(two_link.end_effector([0.0, 0.0]), [2.0, 0.0])
    jac = two_link.jacobian(q, l1, l2)
    assert jac.shape == (50, 2, 2)
    h = 1e-6
    for j in range(2):
        dq = np.zeros(2)
        dq[j] = h
        fd = (numpy_end_effector(q + dq, l1, l2) - numpy_end_effector(q - dq, l1, l2)) / (2 * h)
        np.testing.assert_allclose(jac[:, :, j], fd, rtol=1e-6, atol=1e-8)
    np.testing.assert_array_equal(two_link.jacobian(q[3], l1, l2), jac[3])
    with pytest.raises(smcd.ShapeError, match=r"q: expected shape \(2,\) or \(B, 2\)"):
        two_link.end_effector(np.zeros(3))
    with pytest.raises(smcd.InvalidParameterError):
        two_link.jacobian(np.zeros(2), -1.0, 1.0)


def test_babbling_shapes_and_task_offsets():
    x, y, offsets = two_link.babbling(5, 3, 4, seed=7)
    assert x.shape == (60, 2) and y.shape == (60, 2)
    assert x.dtype == y.dtype == np.float32
    np.testing.assert_array_equal(offsets, np.arange(6) * 12)
    assert offsets.dtype == np.int64
    x2, y2, _ = two_link.babbling(5, 3, 4, seed=7)
    np.testing.assert_array_equal(x, x2)
    np.testing.assert_array_equal(y, y2)
    # Noise-free data lies on each task's arm: |y| <= l1 + l2 and y ~ end_effector(x).
    _, y0, _ = two_link.babbling(2, 2, 5, seed=1, obs_noise_std=0.0)
    assert np.all(np.linalg.norm(y0, axis=1) < 2 * 1.7)
    with pytest.raises(smcd.InvalidParameterError, match="n_tasks"):
        two_link.babbling(0, 3, 4)


def test_heldout_trajectory():
    t = two_link.heldout_trajectory(3, 0, 25, obs_noise_std=0.0)
    assert set(t) == {"l1", "l2", "q", "obs", "truth"}
    assert t["q"].shape == t["obs"].shape == t["truth"].shape == (25, 2)
    np.testing.assert_allclose(
        t["truth"], numpy_end_effector(t["q"].astype(np.float64), t["l1"], t["l2"]), atol=1e-5
    )
    np.testing.assert_array_equal(t["obs"], t["truth"])
    noisy = two_link.heldout_trajectory(3, 0, 25)
    assert noisy["l1"] == t["l1"] and not np.array_equal(noisy["obs"], noisy["truth"])


@pytest.fixture(scope="module")
def models():
    x, y, offsets = two_link.babbling(8, 5, 10, seed=0)
    init = smcd.init_mlp([2, 32, 32, 2], seed=0)
    m, _ = smcd.train_multitask(init, x, y, epochs=5, lr=1e-3)
    r, _ = smcd.train_reptile(init, x, y, task_offsets=offsets, epochs=5)
    return m, r


def test_tiny_lookahead_grid(models):
    m, r = models
    cells = two_link.lookahead_grid(
        m, r, n_tasks=3, burn_in=[0, 5], lookahead=[1, 3], n_particles=20, seed=4
    )
    assert len(cells) == 6 * 2 * 2
    assert [c["method"] for c in cells[::4]] == list(two_link.LOOKAHEAD_METHODS)
    assert {(c["burn_in"], c["lookahead"]) for c in cells} == {(0, 1), (0, 3), (5, 1), (5, 3)}
    assert all(np.isfinite(c["mse"]) and np.isfinite(c["mse_std"]) and c["mse"] >= 0 for c in cells)
    # Without observations, no adaptation and GD agree (same network).
    by = {(c["method"], c["burn_in"], c["lookahead"]): c["mse"] for c in cells}
    assert by[("M+N", 0, 3)] == by[("M+G", 0, 3)]
    again = two_link.lookahead_grid(
        m, r, n_tasks=3, burn_in=[0, 5], lookahead=[1, 3], n_particles=20, seed=4
    )
    assert again == cells
    with pytest.raises(smcd.InvalidParameterError, match="lookahead"):
        two_link.lookahead_grid(m, r, n_tasks=1, lookahead=[0])


def test_tiny_control_experiment(models):
    m, r = models
    result = two_link.control_experiment(
        m, r, repetitions=2, n_steps=12, n_particles=20, pf_particles=20
    )
    assert list(result) == list(two_link.CONTROL_METHODS)
    for stats in result.values():
        assert stats["mean"].shape == stats["std"].shape == (12,)
        assert np.all(np.isfinite(stats["mean"])) and np.all(stats["std"] >= 0)
    # The oracle tracks the target better than the untrained-ish network without adaptation.
    assert result["Oracle"]["mean"][-1] < result["M+None"]["mean"][-1]
    with pytest.raises(smcd.InvalidParameterError, match="repetitions"):
        two_link.control_experiment(m, r, repetitions=0)


def test_control_task_choices_reach_the_experiment(models):
    m, r = models
    kw = {"repetitions": 3, "n_steps": 30, "n_particles": 20, "pf_particles": 20}
    default = two_link.control_experiment(m, r, **kw)
    same = two_link.control_experiment(
        m, r, dt_s=0.05, target_speed_rad_s=0.5, feedback="measured", **kw
    )
    assert all(np.array_equal(default[k]["mean"], same[k]["mean"]) for k in default)
    # Each choice changes the run (same starts: the error at step 0 is the same).
    for choice in ({"target_speed_rad_s": 0.0}, {"dt_s": 0.1}):
        other = two_link.control_experiment(m, r, **choice, **kw)
        assert other["Oracle"]["mean"][0] == default["Oracle"]["mean"][0]
        assert not np.array_equal(other["Oracle"]["mean"], default["Oracle"]["mean"]), choice
    predicted = two_link.control_experiment(m, r, feedback="predicted", **kw)
    assert not np.array_equal(predicted["M+None"]["mean"], default["M+None"]["mean"])
    with pytest.raises(smcd.InvalidParameterError, match="dt_s"):
        two_link.control_experiment(m, r, dt_s=0.0, **kw)
    with pytest.raises(
        smcd.InvalidParameterError, match='feedback: expected one of "measured", "predicted"'
    ):
        two_link.control_experiment(m, r, feedback="guessed", **kw)
