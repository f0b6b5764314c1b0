#!/usr/bin/env python3
"""Train a dropout MLP in PyTorch on two-link-arm data, then adapt it online with smcd.

The network maps joint angles q = (q1, q2) to the end-effector position
    x = l1 [cos q1, sin q1] + l2 [cos(q1 + q2), sin(q1 + q2)]
and is trained on many arms at once (link lengths l1, l2 ~ N(1, 0.3^2) clipped to
[0.3, 1.7], q ~ U(-pi, pi)): 2 -> 256 -> 256 -> 2 with Dropout(0.5) after the last hidden
ReLU, as in the SMCD paper. MaskedMlp.from_torch hands it to smcd; for each of a few arms
the network has not seen, a particle filter over its dropout masks watches 40 steps of
motor babbling, and the network under the MMSE mask predicts the next 20 steps (the
paper's look-ahead protocol) and the whole workspace; the script prints the MSE before
(eval mode) and after adaptation.

What to expect from this small, quickly trained network: arms that are larger or smaller
overall (1.4, 1.4), (0.6, 0.6) are recovered well (MSE about 7-9x lower), while trading
length between the links, (1.5, 0.5) or (1.2, 0.8), is barely found: its dropout masks
encode the arm's size much more than how the length is split.

    scripts/python-env && .venv/bin/pip install .     # in this repository
    .venv/bin/python examples/python/two_link_torch.py [--arm 1.5,0.5 ...]

Runs in about 12 s on two cores (PyTorch on one thread).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import smcd
import torch
from torch import nn


def forward_kinematics(q: np.ndarray, l1: np.ndarray | float, l2: np.ndarray | float) -> np.ndarray:
    """End-effector positions (B, 2) of joint angles q (B, 2)."""
    q1, q12 = q[:, 0], q[:, 0] + q[:, 1]
    return np.stack(
        [l1 * np.cos(q1) + l2 * np.cos(q12), l1 * np.sin(q1) + l2 * np.sin(q12)], axis=1
    )


def babbling_data(
    rng: np.random.Generator, tasks: int, per_task: int
) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles q ~ U(-pi, pi) on `tasks` random arms, `per_task` samples each."""
    lengths = np.clip(rng.normal(1.0, 0.3, size=(tasks, 2)), 0.3, 1.7)
    q = rng.uniform(-np.pi, np.pi, size=(tasks, per_task, 2))
    x = np.stack([forward_kinematics(q[t], *lengths[t]) for t in range(tasks)])
    return q.reshape(-1, 2).astype(np.float32), x.reshape(-1, 2).astype(np.float32)


def train(q: np.ndarray, x: np.ndarray, *, hidden: int, epochs: int, seed: int) -> nn.Sequential:
    torch.manual_seed(seed)
    net = nn.Sequential(
        nn.Linear(2, hidden), nn.ReLU(),
        nn.Linear(hidden, hidden), nn.ReLU(), nn.Dropout(0.5),
        nn.Linear(hidden, 2),
    )  # fmt: skip
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    qt, xt = torch.from_numpy(q), torch.from_numpy(x)
    net.train()
    for epoch in range(epochs):
        perm = torch.randperm(len(qt))
        total = 0.0
        for i in range(0, len(qt), 128):
            idx = perm[i : i + 128]
            loss = nn.functional.mse_loss(net(qt[idx]), xt[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        if epoch % 5 == 4 or epoch == epochs - 1:
            print(f"  epoch {epoch + 1:3d}  train MSE (dropout on) {total / len(qt):.4f}")
    return net.eval()


def episode(
    model: smcd.MaskedMlp,
    rng: np.random.Generator,
    l1: float,
    l2: float,
    args: argparse.Namespace,
    seed: int,
) -> tuple[float, float, float, float]:
    """One look-ahead episode on the arm (l1, l2), as in the paper: watch `burn_in` steps of
    motor babbling (q_{t+1} = q_t + u, u ~ N(0, 1), observation noise std 0.001), freeze the
    estimate, predict the next `ahead` steps. Also scores the frozen estimate on joint angles
    drawn from the whole workspace. Returns (look-ahead MSE before, after, global before, after)."""
    steps = args.burn_in + args.ahead
    q = np.cumsum(rng.normal(0.0, 1.0, size=(steps, 2)), axis=0) + rng.uniform(-np.pi, np.pi, 2)
    q = ((q + np.pi) % (2 * np.pi) - np.pi).astype(np.float32)
    x = forward_kinematics(q, l1, l2) + rng.normal(0.0, 1e-3, size=(steps, 2))
    f = smcd.SmcdFilter(
        model, n_particles=args.particles, flip_prob=0.01, sigma_obs=args.sigma, seed=seed
    )
    f.run(q[: args.burn_in], x[: args.burn_in])  # every step inside Rust, GIL released
    q_ahead, x_ahead = q[args.burn_in :], x[args.burn_in :]
    q_all = rng.uniform(-np.pi, np.pi, size=(500, 2)).astype(np.float32)
    x_all = forward_kinematics(q_all, l1, l2)

    def mse(pred: np.ndarray, truth: np.ndarray) -> float:
        return float(np.mean((pred - truth) ** 2))

    return (
        mse(model.forward(q_ahead), x_ahead),  # eval mode: no adaptation
        mse(f.predict(q_ahead), x_ahead),  # the network under the MMSE mask
        mse(model.forward(q_all), x_all),
        mse(f.predict(q_all), x_all),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--tasks", type=int, default=1000, help="training arms")
    ap.add_argument("--per-task", type=int, default=20, help="training samples per arm")
    ap.add_argument("--hidden", type=int, default=256)
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--particles", type=int, default=500)
    ap.add_argument("--sigma", type=float, default=0.2, help="the filter's observation noise")
    ap.add_argument("--burn-in", type=int, default=40, help="observed steps before predicting")
    ap.add_argument("--ahead", type=int, default=20, help="predicted steps")
    ap.add_argument("--episodes", type=int, default=20, help="episodes per arm")
    ap.add_argument("--arm", action="append", type=lambda s: tuple(map(float, s.split(","))),
                    help="l1,l2 of an arm to adapt to (repeatable)")  # fmt: skip
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    arms = args.arm or [(1.5, 0.5), (1.4, 1.4), (0.6, 0.6), (1.2, 0.8)]
    # Small matrices: one thread is as fast, and robust when the other core is busy.
    torch.set_num_threads(1)
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()

    print(
        f"training 2 -> {args.hidden} -> {args.hidden} -> 2 on {args.tasks} arms x {args.per_task} samples"
    )
    q, x = babbling_data(rng, args.tasks, args.per_task)
    net = train(q, x, hidden=args.hidden, epochs=args.epochs, seed=args.seed)
    t_train = time.perf_counter() - t0

    model = smcd.MaskedMlp.from_torch(net)
    print(f"smcd model: {model}")
    q_check = rng.uniform(-np.pi, np.pi, size=(256, 2)).astype(np.float32)
    with torch.no_grad():
        assert np.allclose(
            model.forward(q_check), net(torch.from_numpy(q_check)).numpy(), atol=1e-5
        )

    print(
        f"\nadapting: {args.particles} particles, flip 0.01, sigma {args.sigma}; {args.episodes} episodes per arm of "
        f"{args.burn_in} observed + {args.ahead} predicted steps"
    )
    print("  arm (l1, l2)   look-ahead MSE before -> after   whole-workspace MSE before -> after")
    t1 = time.perf_counter()
    for l1, l2 in arms:
        r = np.mean(
            [episode(model, rng, l1, l2, args, seed) for seed in range(args.episodes)], axis=0
        )
        print(
            f"  ({l1:.1f}, {l2:.1f})       {r[0]:8.4f} -> {r[1]:.4f} ({r[0] / r[1]:4.1f}x)     {r[2]:8.4f} -> {r[3]:.4f} ({r[2] / r[3]:4.1f}x)"
        )
    t_adapt = time.perf_counter() - t1
    print(
        f"(training {t_train:.1f} s, adaptation {t_adapt:.1f} s, total {time.perf_counter() - t0:.1f} s)"
    )


if __name__ == "__main__":
    main()
