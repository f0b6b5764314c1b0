"""Type stubs of the compiled module ``smcd._smcd`` (checked by ``mypy.stubtest``)."""

import os
from collections.abc import Callable, Sequence
from typing import Any, ClassVar, Literal, TypedDict, final

import numpy as np
import numpy.typing as npt

__version__: str
__all__ = [
    "DegenerateWeightsError",
    "DtypeError",
    "EvalAdapter",
    "GdAdapter",
    "InvalidParameterError",
    "MaskedMlp",
    "NonFiniteError",
    "ShapeError",
    "SmcdError",
    "SmcdFilter",
    "StepReport",
    "TrainReport",
    "Vrnn",
    "VrnnAdapter",
    "VrnnTrainReport",
    "WeightsFileError",
    "__version__",
    "evaluate_mse",
    "evaluate_vrnn",
    "init_mlp",
    "train_multitask",
    "train_reptile",
    "train_vrnn",
]

_ArrayLike = npt.ArrayLike
_F32 = npt.NDArray[np.float32]
_F64 = npt.NDArray[np.float64]
_MaskLayers = Literal["last", "all"] | Sequence[int]
_Activation = Literal["relu", "tanh", "elu"]

class SmcdError(Exception):
    """Base class of every error smcd raises (except OSError for files)."""

class ShapeError(SmcdError, ValueError):
    """An array or sequence has the wrong shape or length."""

class NonFiniteError(SmcdError, ValueError):
    """An input contains NaN or infinity."""

class InvalidParameterError(SmcdError, ValueError):
    """A setting is out of range or a layout is not valid for the network."""

class DtypeError(SmcdError, TypeError):
    """An array has a dtype smcd cannot convert to float32."""

class WeightsFileError(SmcdError):
    """A weights file is corrupt, incomplete or not an smcd-mlp/1 model."""

class DegenerateWeightsError(SmcdError):
    """Every particle produced a non-finite likelihood; the step was not applied."""

@final
class MaskedMlp:
    """A dense network whose hidden activations can carry dropout masks."""

    __hash__: ClassVar[None]  # type: ignore[assignment]
    def __new__(
        cls,
        weights: Sequence[_ArrayLike],
        biases: Sequence[_ArrayLike],
        *,
        dropout: float,
        mask_layers: _MaskLayers,
        activation: _Activation = "relu",
    ) -> MaskedMlp: ...
    @staticmethod
    def load(path: str | os.PathLike[str]) -> MaskedMlp: ...
    def save(self, path: str | os.PathLike[str]) -> None: ...
    def to_bytes(self) -> bytes: ...
    @staticmethod
    def from_bytes(data: bytes) -> MaskedMlp: ...
    @classmethod
    def from_torch(
        cls,
        obj: Any,
        *,
        mask_layers: _MaskLayers | None = None,
        dropout: float | None = None,
        activation: _Activation | None = None,
    ) -> MaskedMlp: ...
    def forward(self, x: _ArrayLike, mask: _ArrayLike | None = None) -> _F32: ...
    @property
    def standardization(self) -> dict[str, _F32] | None: ...
    def with_standardization(
        self,
        in_mean: _ArrayLike | None = None,
        in_std: _ArrayLike | None = None,
        out_mean: _ArrayLike | None = None,
        out_std: _ArrayLike | None = None,
    ) -> MaskedMlp: ...
    def jacobian(self, x: _ArrayLike, mask: _ArrayLike | None = None) -> _F32: ...
    @property
    def mask_dim(self) -> int: ...
    @property
    def n_in(self) -> int: ...
    @property
    def n_out(self) -> int: ...
    @property
    def layer_sizes(self) -> list[int]: ...
    @property
    def dropout(self) -> float: ...
    @property
    def mask_layers(self) -> list[int]: ...
    @property
    def activation(self) -> str: ...
    @property
    def weights(self) -> list[_F32]: ...
    @property
    def biases(self) -> list[_F32]: ...
    def __eq__(self, value: object, /) -> bool: ...
    def __reduce__(self) -> tuple[Any, ...]: ...

@final
class StepReport:
    """What one ``SmcdFilter.step`` did."""

    @property
    def ess(self) -> float: ...
    @property
    def log_evidence_increment(self) -> float: ...
    @property
    def max_log_likelihood(self) -> float: ...
    @property
    def resampled(self) -> bool: ...

@final
class SmcdFilter:
    """A bootstrap particle filter over the dropout masks of a ``MaskedMlp``."""

    def __new__(
        cls,
        model: MaskedMlp,
        *,
        n_particles: int = 100,
        flip_prob: float = 0.01,
        sigma_obs: float | Sequence[float] = 0.05,
        seed: int = 0,
        resampling: Literal["systematic", "stratified", "multinomial", "residual"] = "systematic",
        ess_threshold: float = 1.0,
        init: Literal["prior", "all_ones"] = "prior",
        precision: Literal["f32", "bf16"] = "f32",
    ) -> SmcdFilter: ...
    def step(self, x: _ArrayLike, z: _ArrayLike) -> StepReport: ...
    def observe(self, x: _ArrayLike, z: _ArrayLike) -> StepReport: ...
    def run(self, xs: _ArrayLike, zs: _ArrayLike) -> _F64: ...
    def predict(
        self, x: _ArrayLike, mode: Literal["mmse", "binarized", "mixture"] = "mmse"
    ) -> _F32: ...
    def predict_particles(self, x: _ArrayLike) -> _F32: ...
    def jacobian(self, x: _ArrayLike) -> _F32: ...
    def mmse_mask(self) -> _F32: ...
    @property
    def masks(self) -> npt.NDArray[np.bool_]: ...
    def set_masks(self, masks: _ArrayLike) -> None: ...
    @property
    def weights(self) -> _F64: ...
    @property
    def log_weights(self) -> _F64: ...
    @property
    def ess(self) -> float: ...
    @property
    def log_evidence(self) -> float: ...
    @property
    def n_particles(self) -> int: ...
    @property
    def mask_dim(self) -> int: ...
    @property
    def steps(self) -> int: ...
    @property
    def model(self) -> MaskedMlp: ...
    @property
    def flip_prob(self) -> float: ...
    @flip_prob.setter
    def flip_prob(self, value: float) -> None: ...
    @property
    def sigma_obs(self) -> float | list[float]: ...
    @sigma_obs.setter
    def sigma_obs(self, value: float | Sequence[float]) -> None: ...
    @property
    def resampling(self) -> str: ...
    @property
    def ess_threshold(self) -> float: ...
    @property
    def seed(self) -> int: ...

@final
class EvalAdapter:
    """No adaptation: the network in eval mode (``observe`` only checks its input)."""

    def __new__(cls, model: MaskedMlp) -> EvalAdapter: ...
    def observe(self, x: _ArrayLike, z: _ArrayLike) -> None: ...
    def predict(self, x: _ArrayLike) -> _F32: ...
    def jacobian(self, x: _ArrayLike) -> _F32: ...
    def reset(self) -> None: ...
    @property
    def model(self) -> MaskedMlp: ...

@final
class GdAdapter:
    """Online gradient descent on a copy of the network over a window of observations."""

    def __new__(
        cls,
        model: MaskedMlp,
        *,
        lr: float = 1e-3,
        steps: int = 1,
        window: int = 16,
        optimizer: Literal["adam", "sgd"] = "adam",
        layers: Literal["all", "last"] = "all",
    ) -> GdAdapter: ...
    def observe(self, x: _ArrayLike, z: _ArrayLike) -> None: ...
    def predict(self, x: _ArrayLike) -> _F32: ...
    def jacobian(self, x: _ArrayLike) -> _F32: ...
    def reset(self) -> None: ...
    @property
    def model(self) -> MaskedMlp:
        """A copy of the adapted network."""
    @property
    def lr(self) -> float: ...
    @property
    def steps(self) -> int: ...
    @property
    def window(self) -> int: ...
    @property
    def optimizer(self) -> str: ...
    @property
    def layers(self) -> str: ...

@final
class TrainReport:
    """What a training run did: the mean loss of every epoch and the throughput."""

    @property
    def epoch_losses(self) -> list[float]: ...
    @property
    def samples_per_s(self) -> float: ...

# progress(epoch, epochs, loss): called once per finished epoch (epoch counts from 1),
# with the GIL reacquired; an exception it raises is re-raised when training ends.
_Progress = Callable[[int, int, float], object]

def init_mlp(
    widths: Sequence[int],
    *,
    activation: _Activation = "relu",
    dropout: float = 0.5,
    mask_layers: _MaskLayers = "last",
    seed: int = 0,
) -> MaskedMlp: ...
def train_multitask(
    model: MaskedMlp,
    x: _ArrayLike,
    y: _ArrayLike,
    *,
    epochs: int = 100,
    batch_size: int = 64,
    lr: float = 1e-4,
    seed: int = 0,
    task_offsets: Sequence[int] | _ArrayLike | None = None,
    progress: _Progress | None = None,
) -> tuple[MaskedMlp, TrainReport]:
    """Train a copy of ``model``; returns ``(trained, report)``, ``model`` is unchanged."""

def train_reptile(
    model: MaskedMlp,
    x: _ArrayLike,
    y: _ArrayLike,
    *,
    task_offsets: Sequence[int] | _ArrayLike,
    epochs: int = 100,
    batch_size: int = 64,
    inner_lr: float = 0.02,
    inner_epochs: int = 1,
    outer_lr_start: float = 0.1,
    outer_lr_end: float = 0.0,
    seed: int = 0,
    progress: _Progress | None = None,
) -> tuple[MaskedMlp, TrainReport]:
    """Train a copy of ``model``; returns ``(trained, report)``, ``model`` is unchanged."""

def evaluate_mse(model: MaskedMlp, x: _ArrayLike, y: _ArrayLike) -> float: ...

# The latent-variable baseline LV+N.

@final
class Vrnn:
    """A variational recurrent network of ``y`` given ``x`` (GRU state, latent, prior,
    encoder, decoder); safetensors format ``smcd-vrnn/1``."""

    __hash__: ClassVar[None]  # type: ignore[assignment]
    def __new__(
        cls,
        *,
        n_in: int = 2,
        n_out: int = 2,
        latent_dim: int = 8,
        state_dim: int = 64,
        feature_dim: int = 32,
        hidden_width: int = 64,
        hidden_layers: int = 2,
        activation: _Activation = "relu",
        seed: int = 0,
    ) -> Vrnn: ...
    @staticmethod
    def load(path: str | os.PathLike[str]) -> Vrnn: ...
    def save(self, path: str | os.PathLike[str]) -> None: ...
    def to_bytes(self) -> bytes: ...
    @staticmethod
    def from_bytes(data: bytes) -> Vrnn: ...
    @property
    def n_in(self) -> int: ...
    @property
    def n_out(self) -> int: ...
    @property
    def latent_dim(self) -> int: ...
    @property
    def state_dim(self) -> int: ...
    @property
    def feature_dim(self) -> int: ...
    @property
    def hidden_width(self) -> int: ...
    @property
    def hidden_layers(self) -> int: ...
    @property
    def activation(self) -> str: ...
    @property
    def n_params(self) -> int: ...
    @property
    def sigma_y(self) -> _F32: ...
    @property
    def tensors(self) -> dict[str, _F32]: ...
    def __eq__(self, value: object, /) -> bool: ...
    def __reduce__(self) -> tuple[Any, ...]: ...

@final
class VrnnTrainReport:
    """What a VRNN training run did, per step of a window, averaged over every epoch."""

    @property
    def epoch_losses(self) -> list[float]: ...
    @property
    def epoch_kl(self) -> list[float]: ...
    @property
    def epoch_mse(self) -> list[float]: ...
    @property
    def samples_per_s(self) -> float: ...
    @property
    def epoch_seconds(self) -> list[float]: ...

def train_vrnn(
    model: Vrnn,
    x: _ArrayLike,
    y: _ArrayLike,
    *,
    task_offsets: Sequence[int] | _ArrayLike | None = None,
    epochs: int = 200,
    batch_size: int = 64,
    lr: float = 1e-3,
    seq_len: int = 2,
    seed: int = 0,
    progress: _Progress | None = None,
) -> tuple[Vrnn, VrnnTrainReport]:
    """Train a copy of ``model`` on the ELBO; returns ``(trained, report)``."""

class _VrnnEvaluation(TypedDict):
    neg_elbo: float
    kl: float
    recon_mse: float
    windows: int

def evaluate_vrnn(
    model: Vrnn,
    x: _ArrayLike,
    y: _ArrayLike,
    *,
    task_offsets: Sequence[int] | _ArrayLike | None = None,
    seq_len: int = 2,
) -> _VrnnEvaluation: ...

# "posterior", "prior" or "recent:N" (N >= 1).
_LatentEstimate = str

@final
class VrnnAdapter:
    """LV+N: a trained :class:`Vrnn` with its latent and state inferred from the observations."""

    def __new__(cls, model: Vrnn, *, estimate: _LatentEstimate = "posterior") -> VrnnAdapter: ...
    def observe(self, x: _ArrayLike, z: _ArrayLike) -> None: ...
    def predict(self, x: _ArrayLike) -> _F32: ...
    def jacobian(self, x: _ArrayLike) -> _F32: ...
    def reset(self) -> None: ...
    @property
    def model(self) -> Vrnn: ...
    @property
    def estimate(self) -> str: ...
    @property
    def latent(self) -> _F32: ...
    @property
    def state(self) -> _F32: ...
    @property
    def observations(self) -> int: ...

# The two-link arm (re-exported by ``smcd.two_link`` under the names without ``_two_link_``).

class _Trajectory(TypedDict):
    l1: float
    l2: float
    q: _F32
    obs: _F32
    truth: _F32

class _LookaheadCell(TypedDict):
    method: str
    burn_in: int
    lookahead: int
    mse: float
    mse_std: float

class _ControlStats(TypedDict):
    mean: _F64
    std: _F64

_Resampling = Literal["systematic", "stratified", "multinomial", "residual"]

_two_link_lookahead_methods: tuple[str, ...]
_two_link_control_methods: tuple[str, ...]
_two_link_latent_variable_method: str

def _two_link_end_effector(q: _ArrayLike, l1: float = 1.0, l2: float = 1.0) -> _F64: ...
def _two_link_jacobian(q: _ArrayLike, l1: float = 1.0, l2: float = 1.0) -> _F64: ...
def _two_link_babbling(
    n_tasks: int,
    episodes: int,
    steps: int,
    *,
    seed: int = 0,
    step_std: float = 1.0,
    obs_noise_std: float = 0.001,
) -> tuple[_F32, _F32, npt.NDArray[np.int64]]: ...
def _two_link_heldout_trajectory(
    seed: int, index: int, steps: int, *, step_std: float = 1.0, obs_noise_std: float = 0.001
) -> _Trajectory: ...
def _two_link_lookahead_grid(
    multitask: MaskedMlp,
    reptile: MaskedMlp,
    *,
    lv: Vrnn | None = None,
    lv_estimate: _LatentEstimate = "posterior",
    n_tasks: int = 100,
    burn_in: Sequence[int] = ...,
    lookahead: Sequence[int] = ...,
    seed: int = 1,
    n_particles: int = 100,
    flip_prob: float = 0.01,
    sigma_obs: float | Sequence[float] = ...,
    resampling: _Resampling = "systematic",
    ess_threshold: float = 1.0,
    filter_seed: int = 0,
    gd_lr: float = 1e-3,
    gd_steps: int = 1,
    gd_window: int = 16,
    gd_optimizer: Literal["adam", "sgd"] = "adam",
    gd_layers: Literal["all", "last"] = "all",
) -> list[_LookaheadCell]:
    """Defaults: ``burn_in=[0, 5, 10, 20]``, ``lookahead=[1, 5, 10, 20]``, ``sigma_obs=0.05``."""

def _two_link_control_experiment(
    multitask: MaskedMlp,
    reptile: MaskedMlp,
    *,
    repetitions: int = 1000,
    seed: int = 2,
    n_steps: int = 101,
    dt_s: float = 0.05,
    target_speed_rad_s: float = 0.5,
    feedback: Literal["measured", "predicted"] = "measured",
    n_particles: int = 100,
    flip_prob: float = 0.01,
    sigma_obs: float | Sequence[float] = ...,
    resampling: _Resampling = "systematic",
    ess_threshold: float = 1.0,
    filter_seed: int = 0,
    gd_lr: float = 1e-3,
    gd_steps: int = 1,
    gd_window: int = 16,
    gd_optimizer: Literal["adam", "sgd"] = "adam",
    gd_layers: Literal["all", "last"] = "all",
    pf_particles: int = 200,
    pf_walk_std: float = 0.02,
) -> dict[str, _ControlStats]:
    """Defaults: ``sigma_obs=0.05``."""

# The quadruped and the planners (re-exported by ``smcd.ant``).
_ANT_OBS_DIM: int
_ANT_ACTION_DIM: int

@final
class _AntCore:
    def __new__(cls, cripple_leg: int | str | None = None, seed: int = 0) -> _AntCore: ...
    def reset(self, seed: int | None = None) -> _F32: ...
    def step(self, action: _ArrayLike) -> tuple[_F32, float]: ...
    @property
    def cripple_leg(self) -> int | None: ...
    def torso_com(self) -> list[float]: ...

@final
class Planner:
    def __new__(
        cls,
        method: str,
        horizon: int,
        action_dim: int,
        *,
        low: float = ...,
        high: float = 1.0,
        seed: int = 0,
    ) -> Planner: ...
    def plan(
        self,
        model: MaskedMlp,
        state: _ArrayLike,
        reward_weights: _ArrayLike,
        reward_offset: float = 0.0,
        mask: _ArrayLike | None = None,
    ) -> _F32: ...
    def solution(self) -> _F32: ...
    def reset(self) -> None: ...
    @property
    def method(self) -> str: ...

def _ant_experiment_config(profile: str) -> str: ...
def _ant_experiment(model: MaskedMlp, config: str) -> str: ...

# The drone landing task (wrapped by ``smcd.drone``). Settings and results are JSON text of
# smcd-sim's serde types.
_drone_state_names: tuple[str, ...]
_drone_command_names: tuple[str, ...]

@final
class _DroneEnv:
    def __new__(cls, env_config: str, scenario_config: str) -> _DroneEnv: ...
    def reset_seeded(self, seed: int) -> tuple[_F32, str]: ...
    def reset_to(self, scenario: str) -> tuple[_F32, str]: ...
    def step(self, action: _ArrayLike) -> tuple[_F32, float, bool, bool, str]: ...
    def pose(self) -> _F32: ...
    def platform(self) -> str: ...
    def config(self) -> str: ...

@final
class _DronePilot:
    def __new__(cls, params: str, env_config: str, seed: int) -> _DronePilot: ...
    @staticmethod
    def of_trajectory(config: str, operator_id: int, split: str, index: int) -> _DronePilot: ...
    def command(self, observation: _ArrayLike) -> _F32: ...
    def command_for(self, env: _DroneEnv) -> _F32: ...
    def params(self) -> str: ...

def _drone_scenario(config: str, operator_id: int, split: str, index: int) -> str: ...
def _drone_operators(config: str) -> str: ...
def _drone_dataset(config: str) -> dict[str, Any]: ...
def _drone_study_config(profile: str) -> str: ...
def _drone_study(config: str) -> str: ...

# Sweeps (re-exported by ``smcd.sweep``; the ``_sweep_*`` functions are its building blocks).

@final
class SweepSpec:
    """A sweep: a protocol, the values of its swept parameters, a grid or sample, a seed."""

    __hash__: ClassVar[None]  # type: ignore[assignment]
    def __new__(
        cls,
        protocol: str,
        axes: dict[str, Any] | None = None,
        *,
        sample: int | None = None,
        sample_seed: int = 0,
        seed: int = 0,
    ) -> SweepSpec: ...
    @staticmethod
    def from_dict(spec: Any) -> SweepSpec: ...
    @staticmethod
    def from_json(text: str) -> SweepSpec: ...
    def to_json(self) -> str: ...
    def to_dict(self) -> dict[str, Any]: ...
    @property
    def protocol(self) -> str: ...
    @property
    def seed(self) -> int: ...
    @property
    def axes(self) -> dict[str, list[int | float | str]]: ...
    @property
    def n_cells(self) -> int: ...
    def cells(self) -> list[dict[str, int | float | str]]: ...
    def __reduce__(self) -> tuple[Any, ...]: ...
    def __eq__(self, value: object, /) -> bool: ...

class _SweepPlan(TypedDict):
    pending: list[int]
    models: list[str]
    cached: list[bool]
    cell_models: list[list[int]]
    reused: int

_sweep_protocols: tuple[str, ...]

def _sweep_run(
    spec: SweepSpec, out: str | os.PathLike[str] | None = None, threads: int | None = None
) -> list[str]: ...
def _sweep_plan(spec: SweepSpec, out: str | os.PathLike[str] | None = None) -> _SweepPlan: ...
def _sweep_train_model(key: str, threads: int | None = None) -> bytes: ...
def _sweep_cached_model(out: str | os.PathLike[str], key: str) -> bytes | None: ...
def _sweep_save_model(out: str | os.PathLike[str], key: str, data: bytes) -> None: ...
def _sweep_run_cell(
    spec: SweepSpec, index: int, models: Sequence[bytes], threads: int | None = None
) -> str: ...
def _sweep_append_row(out: str | os.PathLike[str], row: str) -> None: ...
def _sweep_collect(
    spec: SweepSpec, rows: Sequence[str], out: str | os.PathLike[str] | None = None
) -> list[str]: ...
def _sweep_parameters(protocol: str) -> list[dict[str, Any]]: ...
def _sweep_metrics(protocol: str) -> list[dict[str, Any]]: ...
