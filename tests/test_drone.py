"""smcd.drone: the landing environment with gymnasium's API, the pilots and population,
the dataset, and both protocols returning the rows ``smcd drone run`` writes."""

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
import smcd
from smcd import drone

ROOT = Path(__file__).resolve().parents[1]


def tiny_dataset() -> dict:
    d = drone.default_study_config()["dataset"]
    d.update(
        n_known_operators=4,
        n_unknown_operators=2,
        train_per_operator=2,
        heldout_per_operator=1,
        unknown_per_operator=1,
    )
    return d


@pytest.fixture(scope="module")
def data() -> drone.DroneData:
    return drone.generate_dataset(tiny_dataset())


def test_spaces_and_a_gymnasium_loop():
    gym = pytest.importorskip("gymnasium")
    env = drone.DroneLandingEnv()
    assert isinstance(env, gym.Env)
    assert env.observation_space.shape == (16,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (4,) and env.action_space.dtype == np.float32
    assert np.all(env.action_space.low == -1.0) and np.all(env.action_space.high == 1.0)
    assert len(drone.STATE_NAMES) == 16 and drone.COMMAND_NAMES == (
        "throttle",
        "roll",
        "pitch",
        "yaw",
    )
    obs, info = env.reset(seed=4)
    assert obs.dtype == np.float32 and obs in env.observation_space
    assert info["step"] == 0 and info["end"] is None
    # The observation is relative to the platform's top centre; the pose is in the world.
    plat = env.platform
    pose = env.pose
    np.testing.assert_allclose(
        obs[:2], pose[:2] - np.asarray(plat["centre_xy_m"], np.float32), atol=1e-5
    )
    np.testing.assert_allclose(obs[2], pose[2] - plat["height_m"], atol=1e-5)
    np.testing.assert_allclose(obs[13:16], [*plat["half_extents_m"], plat["height_m"]], rtol=1e-6)
    # The same seed, the same scenario; another seed, another.
    again, _ = env.reset(seed=4)
    np.testing.assert_array_equal(obs, again)
    other, _ = env.reset(seed=5)
    assert not np.array_equal(obs, other)
    # Full throttle climbs; motors off fall (a command's sign moves the drone its way).
    env.reset(seed=4)
    z0 = env.pose[2]
    for _ in range(10):
        obs, reward, terminated, truncated, info = env.step(np.array([1.0, 0, 0, 0], np.float32))
    assert env.pose[2] > z0 + 0.2 and reward == 0.0 and not terminated and not truncated
    env.reset(seed=4)
    for _ in range(10):
        env.step([-1.0, 0, 0, 0])
    assert env.pose[2] < z0 - 0.2


# The observation space is unbounded (as MuJoCo's are); the checker warns about that only.
@pytest.mark.filterwarnings("ignore:.*observation space (minimum|maximum) value is (-)?infinity")
def test_passes_gymnasiums_env_checker():
    pytest.importorskip("gymnasium")
    from gymnasium.utils.env_checker import check_env

    check_env(drone.DroneLandingEnv(), skip_render_check=True)


def test_python_pilot_on_the_python_env_replays_the_dataset(data):
    """A dataset trajectory, flown again step by step in Python: the same states, sticks and
    length as the Rust dataset (the env, the pilot and the scenario are the same code)."""
    pytest.importorskip("gymnasium")
    cfg = tiny_dataset()
    env = drone.DroneLandingEnv(env_config=cfg["env"], scenario_config=cfg["scenarios"])
    for i in (0, len(data.trajectories) - 1):
        t = data.trajectories[i]
        rows = data.steps(i)
        sc = drone.scenario(cfg, t["operator_id"], t["split"], t["index"])
        assert sc == t["scenario"]
        pilot = drone.Pilot.of_trajectory(cfg, t["operator_id"], t["split"], t["index"])
        obs, _ = env.reset(options={"scenario": sc})
        states, commands = [obs], []
        while True:
            c = pilot.command_for(env)
            commands.append(c)
            obs, _, terminated, truncated, info = env.step(c)
            if terminated or truncated:
                break
            states.append(obs)
        assert len(commands) == rows.stop - rows.start
        np.testing.assert_array_equal(np.stack(states), data.states[rows])
        np.testing.assert_array_equal(np.stack(commands), data.commands[rows])
        assert info["end"] == t["end"]
        assert info["on_platform"] == t["success"]


def test_population_and_labels(data):
    cfg = tiny_dataset()
    ops = drone.operators(cfg)
    assert [o["id"] for o in ops] == list(range(6))
    assert [o["known"] for o in ops] == [True] * 4 + [False] * 2
    # Strategies round-robin within known and within unknown operators.
    strategies = [o["params"]["strategy"] for o in ops]
    assert (
        len(set(strategies[:4])) == 4
        and strategies[4] == strategies[0]
        and strategies[5] == strategies[1]
    )
    for o, d in zip(ops, data.operators, strict=True):
        assert (d["id"], d["known"], d["params"]) == (o["id"], o["known"], o["params"])
        assert d["skill_class"] in ("Novice", "Intermediate", "Expert")
    n = len(data.phase)
    assert (
        data.states.shape == (n, 16)
        and data.commands.shape == (n, 4)
        and data.poses.shape == (n, 7)
    )
    assert data.states.dtype == np.float32 and data.phase.dtype == np.uint8
    splits = [t["split"] for t in data.trajectories]
    assert [splits.count(x) for x in ("Train", "KnownHeldout", "Unknown")] == [8, 4, 2]
    assert sum(t["steps"]["end"] - t["steps"]["start"] for t in data.trajectories) == n
    assert np.all(np.abs(data.commands) <= 1.0)
    for i in range(len(data.trajectories)):
        ph = data.phase[data.steps(i)]
        assert ph[0] == 0, "every landing starts in approach"
        assert np.all(np.diff(ph.astype(int)) >= 0), (
            "the phase changes at most once, approach to descent"
        )
    # The pilot's params round-trip through the Python Pilot.
    p = drone.Pilot(ops[0]["params"], seed=1)
    assert p.params == ops[0]["params"]
    obs = data.states[0]
    c = p.command(obs)
    assert c.shape == (4,) and c.dtype == np.float32 and np.all(np.abs(c) <= 1)


def test_bad_input_raises_and_keeps_the_env():
    pytest.importorskip("gymnasium")
    env = drone.DroneLandingEnv()
    env.reset(seed=2)
    before = env.pose.copy()
    with pytest.raises(smcd.ShapeError, match="action"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(smcd.NonFiniteError):
        env.step(np.array([0.0, np.nan, 0.0, 0.0]))
    np.testing.assert_array_equal(env.pose, before)
    with pytest.raises(smcd.InvalidParameterError, match="profile"):
        drone.default_study_config("huge")
    with pytest.raises(smcd.InvalidParameterError, match="config"):
        drone.operators({"n_known_operators": "many"})
    with pytest.raises(smcd.InvalidParameterError, match="no trajectory 9"):
        drone.scenario(tiny_dataset(), 0, "train", 9)
    with pytest.raises(smcd.InvalidParameterError, match="split"):
        drone.Pilot.of_trajectory(tiny_dataset(), 0, "test", 0)
    with pytest.raises(smcd.NonFiniteError):
        drone.Pilot(drone.operators(tiny_dataset())[0]["params"]).command(np.full(16, np.inf))


def smcd_binary() -> Path | None:
    env = os.environ.get("SMCD_BIN")
    if env:
        return Path(env)
    for profile in ("release", "debug"):
        p = ROOT / "target" / profile / "smcd"
        if p.is_file():
            return p
    return None


def test_study_rows_are_the_clis(tmp_path):
    """``smcd drone run --tiny`` and ``smcd.drone.study`` on its configuration: the same rows."""
    exe = smcd_binary()
    if exe is None:
        pytest.skip("no smcd binary (cargo build -p smcd-cli, or set SMCD_BIN)")
    out = subprocess.run(
        [str(exe), "drone", "run", "--tiny", "--out", str(tmp_path / "cli"), "--json", "--quiet"],
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
    )
    cli = json.loads(out.stdout)
    py = drone.study(cli["config"]["study"])
    assert py["adaptation"] == cli["config"]["adaptation"]
    for key in ("lookahead", "interpret"):
        assert len(py[key]) == len(cli[key]) > 0
        for mine, theirs in zip(py[key], cli[key], strict=True):
            assert {k: mine[k] for k in theirs} == theirs
    methods = {r["method"] for r in py["lookahead"]}
    assert methods == {"M+S", "M+N", "M+G", "R+S", "R+N", "R+G"}
    for r in py["interpret"]:
        assert 0.0 <= r["accuracy"] <= 1.0 and 0.0 <= r["chance"] <= 1.0
