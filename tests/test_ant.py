"""smcd.ant: the quadruped through the gymnasium API, the planners on a MaskedMlp with a
linear delta reward, and a model's standardisation round-tripping through Python."""

import threading
import time

import numpy as np
import pytest
import smcd
from smcd import ant


def test_env_api_is_gymnasium_shaped_and_deterministic():
    a, b = ant.AntEnv(seed=3), ant.AntEnv(seed=3)
    obs, info = a.reset()
    assert obs.shape == (41,) and obs.dtype == np.float32 and "torso_com" in info
    np.testing.assert_array_equal(b.reset()[0], obs)
    rng = np.random.default_rng(0)
    for _ in range(20):
        act = rng.uniform(-1, 1, 8).astype(np.float32)
        o1, r1, term, trunc, _ = a.step(act)
        o2, r2, _, _, _ = b.step(act)
        assert o1.dtype == np.float32 and isinstance(r1, float)
        assert term is False and trunc is False
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2
    # reset(seed=...) starts a fresh stream: the same seed gives the same start.
    np.testing.assert_array_equal(a.reset(seed=9)[0], b.reset(seed=9)[0])
    with pytest.raises(smcd.ShapeError, match=r"action: expected shape \(8,\)"):
        a.step(np.zeros(7))


def test_reward_is_forward_velocity_plus_bonus():
    env = ant.AntEnv(seed=1)
    obs, _ = env.reset()
    for _ in range(5):
        nxt, reward, *_ = env.step(np.full(8, 0.3))
        want = (nxt[ant.COM_X] - obs[ant.COM_X]) / ant.CONTROL_DT + ant.FORWARD_REWARD_OFFSET
        assert reward == pytest.approx(float(want), rel=1e-5, abs=1e-5)
        obs = nxt


def test_crippled_leg_ignores_its_commands():
    # Back-right (3) is actions 0 and 1: changing them changes nothing.
    a, b = ant.AntEnv(cripple_leg=3, seed=2), ant.AntEnv(cripple_leg="back-right", seed=2)
    assert a.cripple_leg == 3 and b.cripple_leg == 3
    a.reset(), b.reset()
    for t in range(10):
        act = np.full(8, 0.5, dtype=np.float32)
        other = act.copy()
        other[:2] = -1.0 if t % 2 else 1.0
        np.testing.assert_array_equal(a.step(act)[0], b.step(other)[0])
    with pytest.raises(smcd.InvalidParameterError, match="leg"):
        ant.AntEnv(cripple_leg=4)


def test_gymnasium_spaces_and_registration():
    gym = pytest.importorskip("gymnasium")
    env = ant.AntEnv()
    assert env.observation_space.shape == (41,) and env.action_space.shape == (8,)
    assert env.action_space.low.min() == -1.0 and env.action_space.high.max() == 1.0
    made = gym.make("smcd/Ant-v0", cripple_leg=1, seed=5)
    obs, _ = made.reset()
    assert obs.shape == (41,)
    assert made.unwrapped.cripple_leg == 1


def test_step_releases_the_gil():
    env = ant.AntEnv(seed=0)
    env.reset()
    ticks = []
    stop = threading.Event()

    def count():
        while not stop.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0)

    t = threading.Thread(target=count)
    t.start()
    start = time.perf_counter()
    for _ in range(200):
        env.step(np.zeros(8))
    stop.set()
    t.join()
    during = [x for x in ticks if x > start]
    assert len(during) > 50


def linear_model(seed=0):
    """A model whose delta is exactly [a0, 0, ...]: state 3, action 2."""
    # hidden = relu([a0, -a0]); delta0 = h0 - h1 = a0.
    w0 = np.zeros((2, 5), np.float32)
    w0[0, 3], w0[1, 3] = 1.0, -1.0
    w1 = np.zeros((3, 2), np.float32)
    w1[0, 0], w1[0, 1] = 1.0, -1.0
    return smcd.MaskedMlp([w0, w1], [np.zeros(2), np.zeros(3)], dropout=0.0, mask_layers="last")


@pytest.mark.parametrize("method", ["cem", "mppi", "rs"])
def test_planners_push_the_rewarded_coordinate(method):
    model = linear_model()
    planner = ant.Planner(method, 5, 2, seed=1)
    assert planner.method == method
    # Reward +delta0: the best first action has a0 = +1 (the bound); a1 is irrelevant.
    # CEM and random shooting return the best sequence they found; MPPI a reward-weighted
    # average of its samples, which moves toward the bound but not all the way in one call.
    push = 0.25 if method == "mppi" else 0.5
    action = planner.plan(model, np.zeros(3), [1.0, 0.0, 0.0], 0.05)
    assert action.shape == (2,) and action.dtype == np.float32
    assert action[0] > push, action
    assert planner.solution().shape == (5, 2)
    flipped = ant.Planner(method, 5, 2, seed=1).plan(model, np.zeros(3), [-1.0, 0.0, 0.0])
    assert flipped[0] < -push, flipped
    with pytest.raises(smcd.ShapeError, match=r"reward_weights: expected shape \(3,\)"):
        planner.plan(model, np.zeros(3), [1.0, 0.0])


def test_standardization_round_trips_and_is_applied():
    rng = np.random.default_rng(0)
    w = [
        rng.standard_normal((16, 4)).astype(np.float32),
        rng.standard_normal((3, 16)).astype(np.float32),
    ]
    net = smcd.MaskedMlp(w, [np.zeros(16), np.zeros(3)], dropout=0.5, mask_layers="last")
    assert net.standardization is None
    st = {
        "in_mean": rng.standard_normal(4).astype(np.float32),
        "in_std": (0.5 + rng.random(4)).astype(np.float32),
        "out_mean": rng.standard_normal(3).astype(np.float32),
        "out_std": (0.5 + rng.random(3)).astype(np.float32),
    }
    model = net.with_standardization(**st)
    back = smcd.MaskedMlp.from_bytes(model.to_bytes())
    assert back == model
    for k, v in st.items():
        np.testing.assert_array_equal(back.standardization[k], v)
    x = rng.standard_normal((5, 4)).astype(np.float32)
    inner = net.forward((x - st["in_mean"]) / st["in_std"])
    np.testing.assert_allclose(
        back.forward(x), inner * st["out_std"] + st["out_mean"], rtol=1e-6, atol=1e-6
    )
    assert model.with_standardization().standardization is None
    with pytest.raises(smcd.InvalidParameterError, match=r"in_std\[0\] = 0"):
        net.with_standardization(st["in_mean"], np.zeros(4), st["out_mean"], st["out_std"])
    with pytest.raises(smcd.InvalidParameterError, match="all four"):
        net.with_standardization(st["in_mean"])


def test_experiment_rows_match_ant_json_and_repeat():
    rng = np.random.default_rng(4)
    w = [rng.normal(0, 0.2, (16, 49)), rng.normal(0, 0.05, (41, 16))]
    net = smcd.MaskedMlp(w, [np.zeros(16), np.zeros(41)], dropout=0.5, mask_layers="last")
    config = ant.experiment_config(episodes=1, steps=3, horizon=2, seed=2)
    config["adaptation"]["filter"]["n_particles"] = 16
    out = ant.run_experiment(net, config)
    rows = out["results"]
    assert len(rows) == 18
    cells = [(r["planner"], r["adapt"], r["setting"]) for r in rows]
    assert cells == [
        (p, a, s)
        for p in ("cem", "mppi", "rs")
        for a in ("none", "smcd", "gd")
        for s in ("intact", "crippled")
    ]
    for r in rows:
        for key in ("return_mean", "return_std", "speed_mean"):
            assert np.isfinite(r[key])
        assert (r["episodes"], r["steps"]) == (1, 3)
        assert len(r["reward_per_step"]) == 3
        assert r["return_mean"] == pytest.approx(sum(r["reward_per_step"]))
    assert out["config"]["steps"] == 3
    again = ant.run_experiment(net, config)["results"]
    assert [r["returns"] for r in again] == [r["returns"] for r in rows]


def test_experiment_bad_settings_are_precise():
    with pytest.raises(KeyError, match="unknown experiment settings"):
        ant.experiment_config(episode=3)
    with pytest.raises(smcd.InvalidParameterError, match='profile: expected "default" or "paper"'):
        ant.experiment_config("huge")
    net = smcd.MaskedMlp(
        [np.zeros((8, 49)), np.zeros((41, 8))],
        [np.zeros(8), np.zeros(41)],
        dropout=0.5,
        mask_layers="last",
    )
    with pytest.raises(smcd.SmcdError, match="episodes, steps and horizon must be at least 1"):
        ant.run_experiment(net, ant.experiment_config(steps=0))
