"""Plain-numpy (float64) references for the tests: forward pass, input Jacobian, filter update."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import smcd

ACTIVATIONS = {
    "relu": (lambda z: np.maximum(z, 0.0), lambda z: (z > 0).astype(np.float64)),
    "tanh": (np.tanh, lambda z: 1.0 - np.tanh(z) ** 2),
    "elu": (
        lambda z: np.where(z > 0, z, np.expm1(np.minimum(z, 0.0))),
        lambda z: np.where(z > 0, 1.0, np.exp(np.minimum(z, 0.0))),
    ),
}


@dataclass
class Net:
    """A random network and its smcd twin."""

    weights: list[np.ndarray]
    biases: list[np.ndarray]
    activation: str
    dropout: float
    mask_layers: list[int]

    @property
    def widths(self) -> list[int]:
        return [self.weights[k].shape[0] for k in self.mask_layers]

    @property
    def mask_dim(self) -> int:
        return sum(self.widths)

    def smcd(self) -> smcd.MaskedMlp:
        return smcd.MaskedMlp(
            self.weights,
            self.biases,
            dropout=self.dropout,
            mask_layers=self.mask_layers,
            activation=self.activation,
        )

    def _scales(self, mask: np.ndarray | None, batch: int) -> dict[int, np.ndarray]:
        """Per masked activation, the (batch, width) multiplier m / (1 - p)."""
        out: dict[int, np.ndarray] = {}
        if mask is None:
            return out
        mask = np.broadcast_to(np.asarray(mask, dtype=np.float64), (batch, self.mask_dim))
        offset = 0
        for k, width in zip(self.mask_layers, self.widths, strict=False):
            out[k] = mask[:, offset : offset + width] / (1.0 - self.dropout)
            offset += width
        return out

    def forward(self, x: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """x (B, in) -> (B, out); mask None (eval), (D,) or (B, D)."""
        act, _ = ACTIVATIONS[self.activation]
        h = np.asarray(x, dtype=np.float64)
        scales = self._scales(mask, h.shape[0])
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=False)):
            z = h @ w.astype(np.float64).T + b.astype(np.float64)
            if i == last:
                return z
            h = act(z) * scales.get(i, 1.0)
        raise AssertionError("unreachable")

    def jacobian(self, x: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """x (in,) -> (out, in), forward mode in float64."""
        act, dact = ACTIVATIONS[self.activation]
        h = np.asarray(x, dtype=np.float64)
        jac = np.eye(h.shape[0])
        scales = {k: v[0] for k, v in self._scales(mask, 1).items()}
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=False)):
            w64 = w.astype(np.float64)
            z = w64 @ h + b
            jac = w64 @ jac
            if i == last:
                return jac
            s = scales.get(i, 1.0)
            jac = (dact(z) * s)[:, None] * jac
            h = act(z) * s
        raise AssertionError("unreachable")


def random_net(
    rng: np.random.Generator,
    sizes: list[int],
    *,
    activation: str = "relu",
    dropout: float = 0.5,
    mask_layers: list[int] | None = None,
) -> Net:
    weights = [
        (rng.standard_normal((o, i)) / np.sqrt(i)).astype(np.float32)
        for i, o in itertools.pairwise(sizes)
    ]
    biases = [(0.1 * rng.standard_normal(o)).astype(np.float32) for o in sizes[1:]]
    layers = [len(sizes) - 3] if mask_layers is None else mask_layers
    return Net(weights, biases, activation, dropout, layers)


def log_likelihoods(pred: np.ndarray, z: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """log N(z; pred_i, diag(sigma^2)) for every row of pred (N, out)."""
    sigma = np.broadcast_to(np.asarray(sigma, dtype=np.float64), z.shape)
    e = (np.asarray(z, dtype=np.float64)[None, :] - pred) / sigma
    return -0.5 * (e**2).sum(axis=1) - np.log(sigma).sum() - 0.5 * z.shape[0] * np.log(2 * np.pi)


def logsumexp(v: np.ndarray) -> float:
    m = float(np.max(v))
    return m + float(np.log(np.exp(v - m).sum()))
