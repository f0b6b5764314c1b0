"""Hyper-parameter sweeps of smcd's protocols, here or on a Ray cluster (``smcd-sim``).

A sweep is a protocol, the values of its swept parameters, all of the grid or a seeded
sample of it, and a seed:

>>> from smcd import sweep
>>> spec = sweep.SweepSpec("train", {"latent": [8, 16], "tasks": 4, "episodes": 4, "epochs": 1})
>>> spec.n_cells
2
>>> rows = sweep.run(spec)                      # or backend="ray", out="runs/latent"
>>> [r["params"]["latent"] for r in rows]
[8, 16]
>>> sorted(rows[0])
['metrics', 'params', 'protocol', 'seed', 'wall_s']

- :func:`protocols`, :func:`parameters` and :func:`metrics` say what can be swept: every
  parameter with its type, range, unit, default and the values of the protocol's
  embedded default sweep (``SweepSpec(protocol)`` with no axes runs that one).
- :func:`run` returns one dict per cell, in the spec's order: ``protocol``, ``params``
  (every parameter of the cell), ``seed``, ``metrics``, ``wall_s`` (and ``error`` for a
  cell that failed). Everything but ``wall_s`` is the same whatever the backend, the
  number of threads or workers, and whether the sweep was resumed.
- With ``out``, rows are appended to ``out/sweep.jsonl`` as cells finish and models kept
  in ``out/models/``; a sweep run again skips the cells already written.
- ``backend="ray"`` sends each model's training and each cell to a Ray task
  (``ray.remote``) that calls the same Rust functions; install Ray with
  ``pip install smcd[ray]`` and start or join a cluster with ``ray.init(...)`` first
  (see ``docs/sweeps.md``). Without a running Ray, ``ray.init()`` starts a local one.

A bad specification (an unknown parameter, an empty list, a value listed twice or out of
range) raises :class:`smcd.InvalidParameterError`, a ``ValueError``, before anything runs.
"""

from __future__ import annotations

import importlib
import json
import os
from collections.abc import Mapping
from typing import Any, Literal

from smcd._smcd import (
    InvalidParameterError,
    SweepSpec,
    _sweep_append_row,
    _sweep_cached_model,
    _sweep_collect,
    _sweep_metrics,
    _sweep_parameters,
    _sweep_plan,
    _sweep_protocols,
    _sweep_run,
    _sweep_run_cell,
    _sweep_save_model,
    _sweep_train_model,
)

__all__ = ["SweepSpec", "metrics", "parameters", "protocols", "run"]

Row = dict[str, Any]


def protocols() -> tuple[str, ...]:
    """The protocols that can be swept: ``("train", "filter", "control")``."""
    return _sweep_protocols


def parameters(protocol: str) -> list[dict[str, Any]]:
    """The parameters of ``protocol``: ``name``, ``aliases``, ``kind``, ``range``, ``unit``,
    ``doc``, ``default`` and ``sweep_default``, in the order a grid nests them."""
    return _sweep_parameters(protocol)


def metrics(protocol: str) -> list[dict[str, Any]]:
    """The metrics of ``protocol``'s rows (``name``, ``doc``, ``lower_is_better``)."""
    return _sweep_metrics(protocol)


def _as_spec(spec: SweepSpec | Mapping[str, Any]) -> SweepSpec:
    if isinstance(spec, SweepSpec):
        return spec
    if isinstance(spec, Mapping):
        return SweepSpec.from_dict(dict(spec))
    raise TypeError(f"spec must be a SweepSpec or a dict, got {type(spec).__name__}")


def _out(out: str | os.PathLike[str] | None) -> str | None:
    return None if out is None else os.fspath(out)


def run(
    spec: SweepSpec | Mapping[str, Any],
    *,
    backend: Literal["local", "ray"] = "local",
    out: str | os.PathLike[str] | None = None,
    threads: int | None = None,
) -> list[Row]:
    """Run ``spec`` (a :class:`SweepSpec` or its dict form) and return one row per cell.

    ``backend="local"`` runs the cells here on ``threads`` threads (default: every
    core), the GIL released. ``backend="ray"`` runs each model's training and each cell
    as a Ray task on ``threads`` threads per task (default 1, one CPU per task).
    """
    spec = _as_spec(spec)
    out_path = _out(out)
    if backend == "local":
        rows = _sweep_run(spec, out_path, threads)
    elif backend == "ray":
        rows = _run_on_ray(spec, out_path, 1 if threads is None else threads)
    else:
        raise InvalidParameterError(f"backend must be 'local' or 'ray', got {backend!r}")
    return [json.loads(r) for r in rows]


# Ray tasks: plain functions of this module, so that a worker imports them by name (the
# workers need smcd installed, nothing else).


def _train_task(key: str, threads: int) -> bytes:
    return _sweep_train_model(key, threads)


def _cell_task(spec_json: str, index: int, threads: int, *models: bytes) -> str:
    return _sweep_run_cell(SweepSpec.from_json(spec_json), index, list(models), threads)


def _import_ray() -> Any:
    try:
        return importlib.import_module("ray")
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(
            "backend='ray' needs Ray: pip install 'smcd[ray]' (or pip install ray)"
        ) from e


def _run_on_ray(spec: SweepSpec, out: str | None, threads: int) -> list[str]:
    ray = _import_ray()
    if not ray.is_initialized():
        ray.init()
    plan = _sweep_plan(spec, out)
    train = ray.remote(num_cpus=threads)(_train_task)
    cell = ray.remote(num_cpus=threads)(_cell_task)
    # Each distinct model once: from the sweep folder if it is there, else trained by a
    # task; cells get the models as object references (Ray hands them the bytes).
    model_refs: list[Any] = []
    training: dict[Any, str] = {}
    for key, cached in zip(plan["models"], plan["cached"], strict=True):
        data = _sweep_cached_model(out, key) if (cached and out is not None) else None
        if data is not None:
            model_refs.append(ray.put(data))
        else:
            ref = train.remote(key, threads)
            model_refs.append(ref)
            training[ref] = key
    spec_json = spec.to_json()
    cells = {
        cell.remote(spec_json, index, threads, *[model_refs[m] for m in needs]): index
        for index, needs in zip(plan["pending"], plan["cell_models"], strict=True)
    }
    rows: list[str] = []
    waiting = list(cells) + (list(training) if out is not None else [])
    while waiting:
        done, waiting = ray.wait(waiting, num_returns=1)
        for ref in done:
            if ref in cells:
                row = ray.get(ref)
                if out is not None:
                    _sweep_append_row(out, row)
                rows.append(row)
            elif out is not None:
                _sweep_save_model(out, training[ref], ray.get(ref))
    return _sweep_collect(spec, rows, out)
