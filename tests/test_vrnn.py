"""The latent-variable baseline LV+N from Python: a Vrnn survives every round trip bit for
bit, training is deterministic (any thread count) and lowers the bound, the adapter beats a
constant prediction after a burn-in on held-out two-link arms and is the look-ahead grid's
LV+N, and bad input raises the exact error and leaves the adapter as it was."""

import os
import pickle
import subprocess
import sys

import numpy as np
import pytest
import smcd
from smcd import two_link

SMALL = {"state_dim": 16, "feature_dim": 16, "hidden_width": 32}


@pytest.fixture(scope="module")
def babbling():
    return two_link.babbling(30, 10, 10, seed=3)


@pytest.fixture(scope="module")
def trained(babbling):
    x, y, offsets = babbling
    model = smcd.Vrnn(**SMALL, seed=1)
    return smcd.train_vrnn(model, x, y, task_offsets=offsets, epochs=20, lr=3e-3, seed=2)


def test_constructor_and_properties():
    m = smcd.Vrnn(**SMALL, latent_dim=4, hidden_layers=1, activation="tanh", seed=5)
    assert (m.n_in, m.n_out, m.latent_dim, m.state_dim, m.feature_dim) == (2, 2, 4, 16, 16)
    assert (m.hidden_width, m.hidden_layers, m.activation) == (32, 1, "tanh")
    assert m.n_params == sum(t.size for t in m.tensors.values())
    assert all(t.dtype == np.float32 for t in m.tensors.values())
    gru = m.tensors["gru.weight_hh"]
    assert gru.shape[1] == 16 and gru.shape[0] == 3 * 16
    assert m.sigma_y.shape == (2,) and np.all(m.sigma_y > 0)
    assert m == smcd.Vrnn(**SMALL, latent_dim=4, hidden_layers=1, activation="tanh", seed=5)
    assert m != smcd.Vrnn(**SMALL, latent_dim=4, hidden_layers=1, activation="tanh", seed=6)
    # The defaults are the paper's latent of 8 and smcd run's widths.
    d = smcd.Vrnn()
    assert (d.latent_dim, d.state_dim, d.feature_dim, d.hidden_width, d.hidden_layers) == (
        8,
        64,
        32,
        64,
        2,
    )
    assert repr(d).startswith("Vrnn(n_in=2, n_out=2, latent_dim=8")


def test_round_trips_are_bit_exact(tmp_path, trained):
    model, _ = trained
    path = tmp_path / "lv.safetensors"
    model.save(path)
    assert path.read_bytes() == model.to_bytes()
    for copy in (
        smcd.Vrnn.load(path),
        smcd.Vrnn.from_bytes(model.to_bytes()),
        pickle.loads(pickle.dumps(model)),
    ):
        assert copy == model
        for name, t in model.tensors.items():
            np.testing.assert_array_equal(copy.tensors[name], t, err_msg=name)
    # The safetensors file is readable by the reference implementation, with its format.
    st = pytest.importorskip("safetensors")
    with st.safe_open(str(path), framework="numpy") as f:
        assert f.metadata()["format"] == "smcd-vrnn/1"
        assert set(f.keys()) == set(model.tensors)
        np.testing.assert_array_equal(f.get_tensor("gru.weight_hh"), model.tensors["gru.weight_hh"])
    # A loaded model predicts exactly as the original.
    traj = two_link.heldout_trajectory(1, 0, 8)
    a, b = smcd.VrnnAdapter(model), smcd.VrnnAdapter(smcd.Vrnn.load(path))
    for q, z in zip(traj["q"], traj["obs"], strict=True):
        a.observe(q, z)
        b.observe(q, z)
    np.testing.assert_array_equal(a.predict(traj["q"]), b.predict(traj["q"]))


def test_training_lowers_the_bound_and_is_deterministic(babbling, trained):
    x, y, offsets = babbling
    model, report = trained
    init = smcd.Vrnn(**SMALL, seed=1)
    assert model != init and init == smcd.Vrnn(**SMALL, seed=1)  # the input is not changed
    assert isinstance(report, smcd.VrnnTrainReport)
    assert len(report.epoch_losses) == len(report.epoch_kl) == len(report.epoch_mse) == 20
    assert len(report.epoch_seconds) == 20 and report.samples_per_s > 0
    assert report.epoch_losses[-1] < report.epoch_losses[0] - 1.0
    assert all(kl >= 0 for kl in report.epoch_kl)
    before = smcd.evaluate_vrnn(init, x, y, task_offsets=offsets)
    after = smcd.evaluate_vrnn(model, x, y, task_offsets=offsets)
    assert after["neg_elbo"] < before["neg_elbo"] and after["recon_mse"] < 0.1 * before["recon_mse"]
    # Windows of 2 from each task's start: 30 tasks of 100 samples.
    assert after["windows"] == 30 * 50
    assert smcd.evaluate_vrnn(model, x, y, task_offsets=offsets, seq_len=3)["windows"] == 30 * 33
    calls = []
    again, report2 = smcd.train_vrnn(
        init,
        x,
        y,
        task_offsets=offsets,
        epochs=20,
        lr=3e-3,
        seed=2,
        progress=lambda *a: calls.append(a),
    )
    assert again.to_bytes() == model.to_bytes()
    assert report2.epoch_losses == report.epoch_losses
    assert [c[:2] for c in calls] == [(e, 20) for e in range(1, 21)]
    assert [c[2] for c in calls] == report.epoch_losses
    other, _ = smcd.train_vrnn(init, x, y, task_offsets=offsets, epochs=1, seed=3)
    assert other != smcd.train_vrnn(init, x, y, task_offsets=offsets, epochs=1, seed=4)[0]


TRAIN_IN_A_SUBPROCESS = """
import hashlib, sys, smcd
from smcd import two_link
x, y, offsets = two_link.babbling(6, 4, 10, seed=1)
m, _ = smcd.train_vrnn(smcd.Vrnn(state_dim=8, feature_dim=8, hidden_width=16, seed=0), x, y,
                       task_offsets=offsets, epochs=3, batch_size=16, seed=7)
print(hashlib.sha256(m.to_bytes()).hexdigest())
"""


def test_training_is_the_same_in_any_thread_count():
    digests = set()
    for threads in ("1", "2", "8"):
        env = dict(os.environ, RAYON_NUM_THREADS=threads)
        out = subprocess.run(
            [sys.executable, "-c", TRAIN_IN_A_SUBPROCESS],
            env=env,
            capture_output=True,
            text=True,
            check=True,
        )
        digests.add(out.stdout.strip())
    assert len(digests) == 1, digests


def constant_mse(mean, traj, start):
    return float(np.mean((traj["truth"][start:].astype(np.float64) - mean) ** 2))


def test_adapter_beats_a_constant_after_burn_in_on_heldout_arms(babbling, trained):
    _, y, _ = babbling
    model, _ = trained
    mean = y.astype(np.float64).mean(axis=0)
    burn_in, steps = 5, 15
    for estimate in ("posterior", "prior", "recent:1"):
        lvn = smcd.VrnnAdapter(model, estimate=estimate)
        assert lvn.estimate == estimate
        errors, constant = [], []
        for t in range(20):
            traj = two_link.heldout_trajectory(11, t, steps)
            lvn.reset()
            assert lvn.observations == 0 and not np.any(lvn.state)
            for s in range(burn_in):
                lvn.observe(traj["q"][s], traj["obs"][s])
            assert lvn.observations == burn_in
            pred = lvn.predict(traj["q"][burn_in:])
            assert pred.shape == (steps - burn_in, 2) and pred.dtype == np.float32
            # Batched and one-by-one predictions agree, and predicting leaves the state alone.
            np.testing.assert_allclose(
                lvn.predict(traj["q"][burn_in]), pred[0], rtol=1e-6, atol=1e-6
            )
            errors.append(np.mean((pred.astype(np.float64) - traj["truth"][burn_in:]) ** 2))
            constant.append(constant_mse(mean, traj, burn_in))
        # Measured: about a tenth of the constant's error for every estimate.
        assert np.mean(errors) < 0.25 * np.mean(constant), (
            estimate,
            np.mean(errors),
            np.mean(constant),
        )


def test_adapter_jacobian_matches_finite_differences(trained):
    model, _ = trained
    lvn = smcd.VrnnAdapter(model, estimate="prior")
    traj = two_link.heldout_trajectory(2, 0, 4)
    for q, z in zip(traj["q"], traj["obs"], strict=True):
        lvn.observe(q, z)
    x = np.array([0.3, -0.7])
    jac = lvn.jacobian(x)
    assert jac.shape == (2, 2) and jac.dtype == np.float32
    h = 1e-2
    for j in range(2):
        dx = np.zeros(2)
        dx[j] = h
        fd = (lvn.predict(x + dx).astype(np.float64) - lvn.predict(x - dx)) / (2 * h)
        np.testing.assert_allclose(jac[:, j], fd, rtol=2e-2, atol=2e-3)
    assert lvn.jacobian(np.stack([x, x])).shape == (2, 2, 2)


def test_adapter_is_the_lookahead_grids_lv_n(trained):
    """The grid's LV+N cells are this adapter run by the grid's protocol on its held-out arms."""
    model, _ = trained
    m = smcd.init_mlp([2, 16, 2], seed=0)
    burn_in, lookahead, n_tasks, seed = [0, 3], [1, 4], 4, 9
    cells = two_link.lookahead_grid(
        m,
        m,
        lv=model,
        lv_estimate="recent:2",
        n_tasks=n_tasks,
        burn_in=burn_in,
        lookahead=lookahead,
        n_particles=10,
        seed=seed,
    )
    assert two_link.LATENT_VARIABLE_METHOD == "LV+N"
    assert [c["method"] for c in cells[::4]] == [*two_link.LOOKAHEAD_METHODS, "LV+N"]
    lv_cells = {(c["burn_in"], c["lookahead"]): c for c in cells if c["method"] == "LV+N"}
    lvn = smcd.VrnnAdapter(model, estimate="recent:2")
    per_task = {key: [] for key in lv_cells}
    for t in range(n_tasks):
        traj = two_link.heldout_trajectory(seed, t, max(burn_in) + max(lookahead))
        lvn.reset()
        seen = 0
        for bs in burn_in:
            while seen < bs:
                lvn.observe(traj["q"][seen], traj["obs"][seen])
                seen += 1
            for ls in lookahead:
                pred = np.stack([lvn.predict(q) for q in traj["q"][bs : bs + ls]])
                # The grid's error: the difference in float32, squared and summed in float64.
                diff = (pred - traj["truth"][bs : bs + ls]).astype(np.float64)
                per_task[(bs, ls)].append(np.mean(diff**2))
    for key, cell in lv_cells.items():
        np.testing.assert_allclose(
            cell["mse"], np.mean(per_task[key]), rtol=1e-12, err_msg=str(key)
        )
        np.testing.assert_allclose(
            cell["mse_std"], np.std(per_task[key]), rtol=1e-6, atol=1e-12, err_msg=str(key)
        )
    # Without lv the grid is the six methods, unchanged.
    six = two_link.lookahead_grid(
        m, m, n_tasks=n_tasks, burn_in=burn_in, lookahead=lookahead, n_particles=10, seed=seed
    )
    assert six == cells[: len(six)] and len(cells) == len(six) + 4


ESTIMATE_ERROR = 'invalid argument latent_estimate: expected "posterior", "prior" or "recent:N" (N >= 1 observations), got "{}"'


def test_bad_input_raises_the_exact_error_and_keeps_the_state(trained):
    model, _ = trained
    for bad in ("bogus", "recent:0", "recent:"):
        with pytest.raises(smcd.InvalidParameterError) as info:
            smcd.VrnnAdapter(model, estimate=bad)
        assert str(info.value) == ESTIMATE_ERROR.format(bad)
        with pytest.raises(smcd.InvalidParameterError) as info:
            two_link.lookahead_grid(
                smcd.init_mlp([2, 4, 2]), smcd.init_mlp([2, 4, 2]), lv=model, lv_estimate=bad
            )
        assert str(info.value) == ESTIMATE_ERROR.format(bad)
    lvn = smcd.VrnnAdapter(model)
    traj = two_link.heldout_trajectory(1, 0, 3)
    lvn.observe(traj["q"][0], traj["obs"][0])
    state, latent = lvn.state, lvn.latent
    with pytest.raises(smcd.ShapeError) as info:
        lvn.observe(traj["q"][1], np.zeros(3))
    assert str(info.value) == "z: expected shape (2,), got (3,)"
    with pytest.raises(smcd.ShapeError) as info:
        lvn.predict(np.zeros((4, 3)))
    assert str(info.value) == "x: expected shape (2,) or (B, 2), got (4, 3)"
    with pytest.raises(smcd.NonFiniteError):
        lvn.observe(traj["q"][1], np.array([np.nan, 0.0]))
    with pytest.raises(smcd.DtypeError):
        lvn.observe(np.array(["a", "b"]), traj["obs"][1])
    assert lvn.observations == 1
    np.testing.assert_array_equal(lvn.state, state)
    np.testing.assert_array_equal(lvn.latent, latent)


def test_bad_models_and_training_settings_raise_the_exact_error(tmp_path, babbling):
    x, y, offsets = babbling
    with pytest.raises(smcd.InvalidParameterError) as info:
        smcd.Vrnn(latent_dim=0)
    assert str(info.value) == "invalid argument latent_dim: must be at least 1"
    with pytest.raises(smcd.InvalidParameterError, match="activation"):
        smcd.Vrnn(activation="gelu")
    m = smcd.Vrnn(**SMALL)
    with pytest.raises(smcd.ShapeError) as info:
        smcd.train_vrnn(m, x, y[:, :1], task_offsets=offsets, epochs=1)
    assert str(info.value) == "y: expected shape (3000, 2) (n_out = 2), got (3000, 1)"
    with pytest.raises(smcd.InvalidParameterError) as info:
        smcd.train_vrnn(m, x, y, task_offsets=offsets, epochs=1, seq_len=0)
    assert str(info.value) == "invalid argument seq_len: must be at least 1"
    with pytest.raises(smcd.InvalidParameterError) as info:
        smcd.evaluate_vrnn(m, x, y, seq_len=0)
    assert str(info.value) == "invalid argument seq_len: must be at least 1"
    with pytest.raises(TypeError, match="progress"):
        smcd.train_vrnn(m, x, y, epochs=1, progress=3)

    def fail(epoch, epochs, loss):
        raise KeyError("stop")

    with pytest.raises(KeyError, match="stop"):
        smcd.train_vrnn(m, x, y, task_offsets=offsets, epochs=2, progress=fail)
    # A dropout MLP's file is not a VRNN's.
    mlp = tmp_path / "mlp.safetensors"
    smcd.init_mlp([2, 4, 2]).save(mlp)
    with pytest.raises(smcd.WeightsFileError, match=r"mlp\.safetensors"):
        smcd.Vrnn.load(mlp)
    with pytest.raises(smcd.WeightsFileError):
        smcd.Vrnn.from_bytes(m.to_bytes()[:100])
    with pytest.raises(FileNotFoundError):
        smcd.Vrnn.load(tmp_path / "missing.safetensors")


def test_length_2_windows_leave_the_recurrent_weights_at_their_initial_values(babbling):
    """The paper's windows of 2 steps start from h_0 = 0 and run the GRU once, on h_0: W_hh
    gets no gradient and keeps its initial values (Adam moves nothing without one); with a
    third step it trains."""
    x, y, offsets = babbling
    init = smcd.Vrnn(**SMALL, seed=4)
    for seq_len, unchanged in ((2, {"gru.weight_hh"}), (3, set())):
        m, _ = smcd.train_vrnn(init, x, y, task_offsets=offsets, epochs=2, seq_len=seq_len)
        same = {k for k, t in m.tensors.items() if np.array_equal(t, init.tensors[k])}
        assert same == unchanged, seq_len
