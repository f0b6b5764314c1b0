"""Read a PyTorch ``nn.Sequential`` or state dict into the arrays ``MaskedMlp`` takes.

Used by :meth:`smcd.MaskedMlp.from_torch`; torch is imported only when a module or a tensor
is given (a state dict of numpy arrays needs no torch).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from smcd._smcd import InvalidParameterError

_KEY = re.compile(r"^(?P<prefix>.*?)(?P<index>\d+)\.(?P<kind>weight|bias)$")


def _to_numpy(value: Any, name: str) -> np.ndarray:
    if hasattr(value, "detach"):  # a torch tensor (or parameter)
        import torch

        array: np.ndarray = value.detach().to(device="cpu", dtype=torch.float32).numpy()
        return array
    try:
        return np.asarray(value, dtype=np.float32)
    except (TypeError, ValueError) as e:
        raise InvalidParameterError(f"{name}: not an array or tensor ({e})") from e


def _flatten(module: Any, torch: Any) -> list[Any]:
    out = []
    for child in module.children() if isinstance(module, torch.nn.Sequential) else [module]:
        if isinstance(child, torch.nn.Sequential):
            out.extend(_flatten(child, torch))
        else:
            out.append(child)
    return out


def _from_module(
    module: Any,
) -> tuple[list[np.ndarray], list[np.ndarray], str | None, list[int], float | None]:
    import torch

    nn = torch.nn
    if not isinstance(module, nn.Sequential):
        raise TypeError(
            f"from_torch takes an nn.Sequential (Linear, ReLU/Tanh/ELU, Dropout) or a state dict, "
            f"got {type(module).__name__}; pass the Sequential inside it, or its state_dict() "
            f"with mask_layers= and dropout="
        )
    weights: list[np.ndarray] = []
    biases: list[np.ndarray] = []
    activation: str | None = None
    mask_layers: list[int] = []
    rates: list[float] = []
    last = "input"  # what the previous module was: input, linear, activation, dropout
    for i, m in enumerate(_flatten(module, torch)):
        where = f"module {i} ({type(m).__name__})"
        if isinstance(m, nn.Identity):
            continue
        if isinstance(m, nn.Linear):
            if last == "linear":
                raise InvalidParameterError(
                    f"{where}: two Linear layers with no activation between them; smcd puts "
                    f"an activation between every pair of dense layers"
                )
            weights.append(_to_numpy(m.weight, f"{where}.weight"))
            if m.bias is None:
                biases.append(np.zeros(m.out_features, dtype=np.float32))
            else:
                biases.append(_to_numpy(m.bias, f"{where}.bias"))
            last = "linear"
        elif isinstance(m, (nn.ReLU, nn.Tanh, nn.ELU)):
            name = "relu" if isinstance(m, nn.ReLU) else "tanh" if isinstance(m, nn.Tanh) else "elu"
            if last != "linear":
                raise InvalidParameterError(f"{where}: an activation must follow a Linear layer")
            if isinstance(m, nn.ELU) and m.alpha != 1.0:
                raise InvalidParameterError(
                    f"{where}: only ELU(alpha=1.0) is supported, got alpha={m.alpha}"
                )
            if activation is not None and name != activation:
                raise InvalidParameterError(
                    f"{where}: smcd uses one activation between all layers, found {activation} and {name}"
                )
            activation = name
            last = "activation"
        elif isinstance(m, nn.Dropout):
            if last != "activation":
                raise InvalidParameterError(
                    f"{where}: a Dropout must directly follow a hidden activation (ReLU/Tanh/ELU): "
                    f"smcd's masks sit on hidden activations"
                )
            mask_layers.append(len(weights) - 1)
            rates.append(float(m.p))
            last = "dropout"
        else:
            raise InvalidParameterError(
                f"{where}: unsupported module; smcd reads Linear, ReLU, Tanh, ELU, Dropout and Identity"
            )
    if not weights:
        raise InvalidParameterError("the module has no Linear layer")
    if last != "linear":
        raise InvalidParameterError(
            "the module must end with a Linear layer (smcd's output layer has no activation)"
        )
    if len(set(rates)) > 1:
        raise InvalidParameterError(f"every Dropout must have the same rate, got {rates}")
    return weights, biases, activation, mask_layers, (rates[0] if rates else None)


def _from_state_dict(state: Mapping[str, Any]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    layers: dict[int, dict[str, np.ndarray]] = {}
    prefixes = set()
    for key, value in state.items():
        match = _KEY.match(str(key))
        if match is None:
            raise InvalidParameterError(
                f"state dict key {key!r}: expected '<index>.weight' or '<index>.bias' of an "
                f"nn.Sequential of Linear layers"
            )
        prefixes.add(match["prefix"])
        layers.setdefault(int(match["index"]), {})[match["kind"]] = _to_numpy(value, str(key))
    if not layers:
        raise InvalidParameterError("the state dict is empty")
    if len(prefixes) > 1:
        raise InvalidParameterError(f"state dict keys have different prefixes: {sorted(prefixes)}")
    weights, biases = [], []
    for index in sorted(layers):
        entry = layers[index]
        if "weight" not in entry:
            raise InvalidParameterError(f"state dict: {index}.bias has no {index}.weight")
        w = entry["weight"]
        weights.append(w)
        b = entry.get("bias")
        biases.append(np.zeros(w.shape[0], dtype=np.float32) if b is None else b)
    return weights, biases


def extract(
    obj: Any,
    mask_layers: str | Sequence[int] | None,
    dropout: float | None,
    activation: str | None,
) -> tuple[list[np.ndarray], list[np.ndarray], float, str | Sequence[int], str]:
    """Return ``(weights, biases, dropout, mask_layers, activation)`` for ``MaskedMlp``."""
    if isinstance(obj, Mapping):
        weights, biases = _from_state_dict(obj)
        missing = [
            name for name, v in (("mask_layers", mask_layers), ("dropout", dropout)) if v is None
        ]
        if missing:
            raise InvalidParameterError(
                f"a state dict does not say where its Dropout layers sit: pass {' and '.join(missing)}="
            )
        assert mask_layers is not None and dropout is not None
        return weights, biases, float(dropout), mask_layers, activation or "relu"
    weights, biases, found_activation, found_layers, found_rate = _from_module(obj)
    if activation is not None and found_activation is not None and activation != found_activation:
        raise InvalidParameterError(
            f"activation={activation!r}, but the module uses {found_activation}"
        )
    layers: str | Sequence[int] | None = (
        mask_layers if mask_layers is not None else (found_layers or None)
    )
    rate = dropout if dropout is not None else found_rate
    if layers is None or rate is None:
        raise InvalidParameterError(
            "the module has no Dropout layer, so it does not say which activations carry masks: "
            "pass mask_layers= and dropout="
        )
    return weights, biases, float(rate), layers, found_activation or activation or "relu"
