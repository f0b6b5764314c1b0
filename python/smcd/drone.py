"""Drone landing with many operators (appendix B of the paper, ``smcd-sim``'s ``drone``).

- :class:`DroneLandingEnv` (from :mod:`smcd.drone_env`): the quadrotor landing on a
  platform, with gymnasium's API (``reset(seed=, options=)``, ``step(action)``,
  ``observation_space`` ``Box((16,))``, ``action_space`` ``Box(-1, 1, (4,))``). Needs the
  optional dependency ``gymnasium`` (``pip install 'smcd[drone]'``); the rest of the
  module does not.
- :class:`Pilot`: a scripted operator, ``command(observation)`` → its sticks;
  :func:`operators`: the population of a dataset configuration (known operators first);
- :func:`generate_dataset`: the labelled landings (states, commands, poses, phases,
  per-trajectory labels) exactly as ``smcd drone run`` generates them;
- :func:`study`: both protocols, the look-ahead command-RMSE grid of M+S, M+N, M+G, R+S,
  R+N, R+G and what the masks know, returning the rows of ``smcd drone run``'s
  ``drone.json`` for the same configuration.

Settings are plain dicts with the fields of smcd-sim's serde types;
:func:`default_study_config` gives the embedded default (``"default"``) or the appendix's
sizes (``"paper"``) to start from. Observations are the state relative to the platform
(:data:`STATE_NAMES`), actions the sticks (:data:`COMMAND_NAMES`), float32.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from smcd._smcd import (
    _drone_command_names,
    _drone_dataset,
    _drone_operators,
    _drone_scenario,
    _drone_state_names,
    _drone_study,
    _drone_study_config,
    _DronePilot,
)

if TYPE_CHECKING:
    from smcd.drone_env import DroneLandingEnv

#: The state's entries, in order (position and velocity relative to the centre of the
#: platform's top face, attitude, body rates, the platform's size), from smcd-sim.
STATE_NAMES: tuple[str, ...] = _drone_state_names
#: The command's sticks, in order, each in ``[-1, 1]``, from smcd-sim.
COMMAND_NAMES: tuple[str, ...] = _drone_command_names
#: The dataset's splits.
SPLITS: tuple[str, ...] = ("train", "known_heldout", "unknown")

Config = dict[str, Any]
Array = npt.NDArray[np.float32]


def default_study_config(profile: str = "default") -> Config:
    """The study's settings: ``"default"`` (the CLI's embedded default) or ``"paper"``."""
    out: Config = json.loads(_drone_study_config(profile))
    return out


def _dataset_config(config: Config | None) -> str:
    return json.dumps(default_study_config()["dataset"] if config is None else config)


def operators(config: Config | None = None) -> list[dict[str, Any]]:
    """Every operator of the dataset ``config`` (default: the study's): ``id``, ``known``
    and its ``params`` (strategy, skill, style)."""
    out: list[dict[str, Any]] = json.loads(_drone_operators(_dataset_config(config)))
    return out


def scenario(config: Config | None, operator_id: int, split: str, index: int) -> Config:
    """The scenario (platform, start) of trajectory ``index`` of ``operator_id`` in ``split``."""
    out: Config = json.loads(_drone_scenario(_dataset_config(config), operator_id, split, index))
    return out


class Pilot:
    """A scripted pilot flying with ``params`` (an operator's ``params``), its noise and
    delays drawn from ``seed``."""

    def __init__(self, params: Config, *, env_config: Config | None = None, seed: int = 0) -> None:
        env = default_study_config()["dataset"]["env"] if env_config is None else env_config
        self._inner = _DronePilot(json.dumps(params), json.dumps(env), seed)

    @classmethod
    def of_trajectory(
        cls, config: Config | None, operator_id: int, split: str, index: int
    ) -> Pilot:
        """The pilot of a dataset trajectory: flown from :func:`scenario` of the same
        trajectory (``reset(options={"scenario": ...})``) with :meth:`command_for`, it
        replays the trajectory exactly."""
        pilot = cls.__new__(cls)
        pilot._inner = _DronePilot.of_trajectory(_dataset_config(config), operator_id, split, index)
        return pilot

    @property
    def params(self) -> Config:
        """The operator's parameters."""
        out: Config = json.loads(self._inner.params())
        return out

    def command(self, observation: npt.ArrayLike) -> Array:
        """The sticks ``(4,)`` for ``observation`` ``(16,)`` (yaw rebuilt from its sine and
        cosine)."""
        return self._inner.command(observation)

    def command_for(self, env: DroneLandingEnv) -> Array:
        """The sticks ``(4,)`` for the state ``env`` is in, read as the dataset's pilots read it."""
        return self._inner.command_for(env.core)


@dataclass(frozen=True)
class DroneData:
    """A labelled dataset: per step ``states`` ``(N, 16)``, ``commands`` ``(N, 4)``,
    ``poses`` ``(N, 7)`` (``x, y, z, qx, qy, qz, qw``), ``phase`` ``(N,)`` (0 approach, 1
    descent); per trajectory its labels (``operator_id``, ``split``, ``strategy``,
    ``skill_class``, ``success``, ``steps`` ``{"start", "end"}``, …); the operators."""

    states: Array
    commands: Array
    poses: Array
    phase: npt.NDArray[np.uint8]
    trajectories: list[dict[str, Any]]
    operators: list[dict[str, Any]]

    def steps(self, i: int) -> slice:
        """The rows of trajectory ``i``."""
        r = self.trajectories[i]["steps"]
        return slice(r["start"], r["end"])


def generate_dataset(config: Config | None = None) -> DroneData:
    """Fly every operator's landings of the dataset ``config`` (default: the study's),
    in parallel with the GIL released; the same data for any thread count."""
    d = _drone_dataset(_dataset_config(config))
    return DroneData(
        states=d["states"],
        commands=d["commands"],
        poses=d["poses"],
        phase=d["phase"],
        trajectories=json.loads(d["trajectories"]),
        operators=json.loads(d["operators"]),
    )


def study(config: Config | None = None) -> dict[str, Any]:
    """The drone study of ``config`` (default: :func:`default_study_config`) as
    ``smcd drone run --config`` runs it: data, the multi-task (M) and Reptile (R) networks,
    the filter and GD settings chosen on the known operators' held-out landings, then both
    protocols. Returns ``{"lookahead": [...], "interpret": [...], "adaptation": {...}}``,
    the rows with (at least) the keys of ``drone.json``'s. The GIL is released throughout."""
    out: dict[str, Any] = json.loads(
        _drone_study(json.dumps(default_study_config() if config is None else config))
    )
    return out


def __getattr__(name: str) -> Any:
    # DroneLandingEnv lives in smcd.drone_env, which needs gymnasium: imported on first use
    # so that the rest of this module runs without it.
    if name == "DroneLandingEnv":
        try:
            from smcd.drone_env import DroneLandingEnv
        except ImportError as e:
            raise ImportError(
                "smcd.drone.DroneLandingEnv needs gymnasium: pip install 'smcd[drone]'"
            ) from e
        return DroneLandingEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "COMMAND_NAMES",
    "SPLITS",
    "STATE_NAMES",
    "DroneData",
    "DroneLandingEnv",
    "Pilot",
    "default_study_config",
    "generate_dataset",
    "operators",
    "scenario",
    "study",
]
