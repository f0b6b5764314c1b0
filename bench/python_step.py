#!/usr/bin/env python3
"""Time SmcdFilter.step from Python on the peer workload, against the peers and smcd bench.

The workload of ../shared/bench/smcd_peers.py: in=2 -> d -> d -> out=2, ReLU, dropout 0.5,
flip probability 0.01, sigma 0.1, systematic resampling every step, N particles, masks on
both hidden layers ("all") or the last one ("last"); 3 warm-up steps, then the median of
the timed steps. The network's weights are the peers' (same generator, same seed) and so
are the inputs and observations. In the same run it times

- `SmcdFilter.step` called from Python once per step (what a Python control loop does),
- `SmcdFilter.run` over the timed steps, per step (the loop inside Rust; a mean, not a median),
- the peers named by --peers (`smcd_peers.py --impl ...`, in their own interpreter),
- `smcd bench --json --weights` (the Rust CLI on the same weights, saved to a file),

and prints the medians and the ratios. Usage, from the repository root:

    cargo build --release -p smcd-cli
    .venv/bin/python bench/python_step.py --peers jax --peer-python ~/.venvs/peers/bin/python
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import smcd

ROOT = Path(__file__).resolve().parents[1]


def peer_weights(
    d_in: int, d: int, d_out: int, seed: int = 0
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The peers' network (smcd_peers.make_weights)."""
    rng = np.random.default_rng(seed)
    shapes = [(d, d_in), (d, d), (d_out, d)]
    ws = [(rng.standard_normal(s) / np.sqrt(s[1])).astype(np.float32) for s in shapes]
    bs = [(rng.standard_normal(s[0]) * 0.1).astype(np.float32) for s in shapes]
    return ws, bs


def time_python(n: int, d: int, masked: str, steps: int) -> tuple[float, float]:
    ws, bs = peer_weights(2, d, 2)
    if masked not in ("all", "last"):
        raise SystemExit(f"--masked takes all and last, got {masked!r}")
    model = smcd.MaskedMlp(ws, bs, dropout=0.5, mask_layers="all" if masked == "all" else "last")
    rng = np.random.default_rng(2)
    xs = rng.standard_normal((steps + 3, 2)).astype(np.float32)
    ys = rng.standard_normal((steps + 3, 2)).astype(np.float32)

    f = smcd.SmcdFilter(model, n_particles=n, flip_prob=0.01, sigma_obs=0.1, seed=1)
    for i in range(3):
        f.step(xs[i], ys[i])
    times = []
    for i in range(3, steps + 3):
        t = time.perf_counter()
        f.step(xs[i], ys[i])
        times.append(time.perf_counter() - t)

    g = smcd.SmcdFilter(model, n_particles=n, flip_prob=0.01, sigma_obs=0.1, seed=1)
    g.run(xs[:3], ys[:3])
    t = time.perf_counter()
    g.run(xs[3:], ys[3:])
    run_per_step = (time.perf_counter() - t) / steps
    return 1e3 * statistics.median(times), 1e3 * run_per_step


def time_peer(
    python: str, script: Path, impl: str, n: int, d: int, masked: str, steps: int, threads: int
) -> float:
    cmd = [
        python,
        str(script),
        "--impl",
        impl,
        "--particles",
        str(n),
        "--hidden",
        str(d),
        "--masked",
        masked,
    ]
    cmd += ["--steps", str(steps), "--threads", str(threads)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    match = re.search(r"median_ms=([0-9.]+)", out)
    if match is None:
        raise RuntimeError(f"{impl} printed no median_ms=: {out!r}")
    return float(match.group(1))


def time_rust(binary: Path, n: int, d: int, masked: str, steps: int, threads: int) -> float:
    """`smcd bench` on the same (peer) weights as the Python timing, saved to a file."""
    ws, bs = peer_weights(2, d, 2)
    model = smcd.MaskedMlp(ws, bs, dropout=0.5, mask_layers="all" if masked == "all" else "last")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "peer.safetensors"
        model.save(path)
        cmd = [
            str(binary),
            "bench",
            "--json",
            "--particles",
            str(n),
            "--hidden",
            str(d),
            "--masked",
            masked,
        ]
        cmd += ["--steps", str(steps), "--threads", str(threads), "--weights", str(path)]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    return float(json.loads(out)["median_step_ms"])


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--particles", type=int, default=1000)
    ap.add_argument("--hidden", type=int, default=1024)
    ap.add_argument("--masked", default="all,last", help="comma-separated: all, last")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument(
        "--threads", type=int, default=os.cpu_count() or 1, help="for the peers and smcd bench"
    )
    ap.add_argument(
        "--peers",
        default="jax",
        help="comma-separated smcd_peers.py impls (numpy, torch, jax), or ''",
    )
    ap.add_argument("--peer-python", default=str(Path.home() / ".venvs/peers/bin/python"))
    ap.add_argument("--peer-script", type=Path, default=ROOT.parent / "shared/bench/smcd_peers.py")
    ap.add_argument(
        "--smcd-bin",
        type=Path,
        default=Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")) / "release/smcd",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    n, d, steps = args.particles, args.hidden, args.steps
    peers = [p for p in args.peers.split(",") if p]

    results: dict[str, dict[str, float]] = {}
    for masked in args.masked.split(","):
        row: dict[str, float] = {}
        row["python_step_ms"], row["python_run_per_step_ms"] = time_python(n, d, masked, steps)
        if args.smcd_bin.exists():
            row["rust_bench_ms"] = time_rust(args.smcd_bin, n, d, masked, steps, args.threads)
        else:
            print(
                f"note: {args.smcd_bin} not found (cargo build --release -p smcd-cli); skipping smcd bench",
                file=sys.stderr,
            )
        for impl in peers:
            row[f"{impl}_ms"] = time_peer(
                args.peer_python, args.peer_script, impl, n, d, masked, steps, args.threads
            )
        results[masked] = row

    if args.json:
        print(
            json.dumps(
                {
                    "particles": n,
                    "hidden": d,
                    "steps": steps,
                    "threads": args.threads,
                    "results": results,
                }
            )
        )
        return
    print(
        f"median step, N={n}, d={d}, {steps} timed steps after 3 warm-up, {args.threads} threads for peers/CLI"
    )
    for masked, r in results.items():
        py = r["python_step_ms"]
        print(f"  masked={masked}")
        print(f"    smcd, SmcdFilter.step from Python  {py:9.3f} ms")
        print(f"    smcd, SmcdFilter.run, mean per step{r['python_run_per_step_ms']:9.3f} ms")
        if "rust_bench_ms" in r:
            rust = r["rust_bench_ms"]
            print(
                f"    smcd bench (Rust CLI)              {rust:9.3f} ms   (Python step / Rust = {py / rust:.2f})"
            )
        for impl in peers:
            peer = r[f"{impl}_ms"]
            print(
                f"    peer {impl:<6}                        {peer:9.3f} ms   ({impl} / smcd Python step = {peer / py:.1f}x)"
            )


if __name__ == "__main__":
    main()
