"""The drone landing environment with gymnasium's API (needs ``gymnasium``).

Also reachable as ``smcd.drone.DroneLandingEnv``; see :mod:`smcd.drone` for the pilots,
the dataset and the protocols.

>>> from smcd import drone
>>> env = drone.DroneLandingEnv()
>>> obs, info = env.reset(seed=3)
>>> obs.shape, info["step"]
((16,), 0)
"""

from __future__ import annotations

import json
from typing import Any, SupportsFloat

import gymnasium
import numpy as np
import numpy.typing as npt
from gymnasium import spaces

from smcd._smcd import _DroneEnv
from smcd.drone import COMMAND_NAMES, STATE_NAMES, Array, Config, default_study_config


class DroneLandingEnv(gymnasium.Env[Array, Array]):
    """Land the quadrotor on the platform (gymnasium API; needs ``gymnasium``).

    ``reset(seed=s)`` draws the platform and start from ``s`` exactly as smcd-sim's
    ``DroneEnv::reset_seeded`` does; ``reset(options={"scenario": {...}})`` starts at a given
    scenario (:func:`scenario`). ``step(action)`` holds the sticks ``(4,)`` (clipped to
    ``[-1, 1]``) for one 0.05 s control step; the reward is 1 on the last step of a landing
    on the platform and 0 otherwise; ``terminated`` when the drone has rested, flipped or left
    the arena, ``truncated`` at the time limit. ``info`` has the contact, the lowest point,
    whether the drone is on the platform and why the episode ended.
    """

    def __init__(
        self, *, env_config: Config | None = None, scenario_config: Config | None = None
    ) -> None:
        dataset = default_study_config()["dataset"]
        env = dataset["env"] if env_config is None else env_config
        scenarios = dataset["scenarios"] if scenario_config is None else scenario_config
        #: The compiled environment (what :meth:`smcd.drone.Pilot.command_for` reads).
        self.core = _DroneEnv(json.dumps(env), json.dumps(scenarios))
        self.observation_space = spaces.Box(
            -np.inf, np.inf, shape=(len(STATE_NAMES),), dtype=np.float32
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(len(COMMAND_NAMES),), dtype=np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Array, dict[str, Any]]:
        super().reset(seed=seed)
        if options is not None and "scenario" in options:
            obs, info = self.core.reset_to(json.dumps(options["scenario"]))
        else:
            s = seed if seed is not None else int(self.np_random.integers(0, 2**63))
            obs, info = self.core.reset_seeded(s)
        return obs, json.loads(info)

    def step(
        self, action: npt.ArrayLike
    ) -> tuple[Array, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.core.step(action)
        return obs, reward, terminated, truncated, json.loads(info)

    @property
    def pose(self) -> Array:
        """The drone's pose ``[x, y, z, qx, qy, qz, qw]`` in the world frame."""
        return self.core.pose()

    @property
    def platform(self) -> Config:
        """The platform: ``centre_xy_m``, ``half_extents_m``, ``height_m``."""
        out: Config = json.loads(self.core.platform())
        return out


__all__ = ["DroneLandingEnv"]
