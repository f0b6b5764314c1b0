"""The quadruped of the paper's appendix C (``smcd-sim``'s rapier robot), for Python.

- :class:`AntEnv`: one robot with the gymnasium API (``reset(seed=None) -> (obs, info)``,
  ``step(action) -> (obs, reward, terminated, truncated, info)``), float32 numpy in and
  out, the GIL released while it steps. With gymnasium installed it is a
  ``gymnasium.Env`` with ``observation_space`` (41 values) and ``action_space``
  (8 commands in ``[-1, 1]``), registered as ``smcd/Ant-v0``.
- :class:`Planner` (``smcd._smcd.Planner``): CEM, MPPI or random shooting through a
  :class:`smcd.MaskedMlp` dynamics model ``[state, action] -> state delta`` with a linear
  reward on the predicted delta; :data:`FORWARD_REWARD_WEIGHTS` and
  :data:`FORWARD_REWARD_OFFSET` give the quadruped's (forward velocity plus 0.05).

The robot never terminates; episodes are truncated at ``max_episode_steps`` (1000).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from smcd._smcd import _ANT_ACTION_DIM, _ANT_OBS_DIM, Planner, _AntCore

OBS_DIM: int = _ANT_OBS_DIM
ACTION_DIM: int = _ANT_ACTION_DIM
#: Control step (s): 5 physics steps of 0.01 s.
CONTROL_DT: float = 0.05
#: Index of the torso centre of mass's forward coordinate in the observation.
COM_X: int = 38
#: ``w`` of the reward ``w · delta + offset``: the forward velocity ``delta[38] / 0.05``.
FORWARD_REWARD_WEIGHTS: npt.NDArray[np.float32] = np.zeros(OBS_DIM, dtype=np.float32)
FORWARD_REWARD_WEIGHTS[COM_X] = 1.0 / CONTROL_DT
#: The survive bonus added per step.
FORWARD_REWARD_OFFSET: float = 0.05

try:
    import gymnasium as _gym

    _Base: Any = _gym.Env
except ImportError:  # gymnasium is optional
    _gym = None  # type: ignore[assignment]
    _Base = object


class AntEnv(_Base):  # type: ignore[misc]
    """The quadruped, optionally with one leg crippled (0-3 or ``"front-left"``,
    ``"front-right"``, ``"back-left"``, ``"back-right"``: its two commands are zeroed)."""

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 (gymnasium.Env declares it a plain dict)

    def __init__(
        self, cripple_leg: int | str | None = None, seed: int = 0, max_episode_steps: int = 1000
    ):
        self._core = _AntCore(cripple_leg, seed)
        self._max_steps = max_episode_steps
        self._steps = 0
        if _gym is not None:
            self.observation_space = _gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
            self.action_space = _gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)

    @property
    def cripple_leg(self) -> int | None:
        """The crippled leg's index, or ``None``."""
        return self._core.cripple_leg

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[npt.NDArray[np.float32], dict[str, Any]]:
        """Reset (a new seed stream when ``seed`` is given) and return ``(obs, info)``."""
        self._steps = 0
        obs = self._core.reset(seed)
        return obs, {"torso_com": self._core.torso_com()}

    def step(
        self, action: npt.ArrayLike
    ) -> tuple[npt.NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """One control step: ``(obs, reward, terminated, truncated, info)``."""
        obs, reward = self._core.step(action)
        self._steps += 1
        truncated = self._steps >= self._max_steps
        return obs, reward, False, truncated, {"torso_com": self._core.torso_com()}


if _gym is not None:
    _gym.register(id="smcd/Ant-v0", entry_point="smcd.ant:AntEnv")

__all__ = [
    "ACTION_DIM",
    "COM_X",
    "CONTROL_DT",
    "FORWARD_REWARD_OFFSET",
    "FORWARD_REWARD_WEIGHTS",
    "OBS_DIM",
    "AntEnv",
    "Planner",
]
