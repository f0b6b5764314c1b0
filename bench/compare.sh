#!/usr/bin/env bash
# Every speed comparison of the project in one run, smcd beside the peers of
# ../shared/bench on the same machine: filter steps (N=1000, d=1024, masked all/last)
# against numpy, PyTorch and JAX; memory at N=5000; the 1 kHz control-loop budget
# (d=512, N=100, one thread); training throughput against train_peer.py; and the step
# from Python. Medians of 30 steps; repeat the script to see the machine's noise.
#
#   bench/compare.sh                    # PEERS_PY: python with numpy+jax (default ~/.venvs/peers)
#                                       # TORCH_PY: python with torch (default .venv)
set -euo pipefail
cd "$(dirname "$0")/.."
PEERS_PY=${PEERS_PY:-$HOME/.venvs/peers/bin/python}
TORCH_PY=${TORCH_PY:-.venv/bin/python}
SCRIPT=${PEER_SCRIPT:-../shared/bench/smcd_peers.py}
if [ ! -x "$PEERS_PY" ]; then
  echo "== creating $PEERS_PY (numpy, jax)"
  python3 -m venv "$(dirname "$(dirname "$PEERS_PY")")"
  "$PEERS_PY" -m pip install -q numpy jax
fi
# Two builds: a target filter such as `--example` would apply to every package named.
cargo build --release -q -p smcd-cli
cargo build --release -q -p smcd-core --example train_throughput
smcd=target/release/smcd
echo "== machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs); load $(cut -d' ' -f1-3 /proc/loadavg)"
for masked in all last; do
  echo "== filter step N=1000 d=1024 masked=$masked"
  $smcd bench --masked $masked --peers numpy,jax --python "$PEERS_PY" --peer-script "$SCRIPT"
  if [ -x "$TORCH_PY" ]; then
    t=$("$TORCH_PY" "$SCRIPT" --impl torch --masked $masked | sed 's/.*median_ms=//')
    echo "  peer torch  median step   $t ms"
  fi
done
echo "== memory N=5000 d=1024 masked=all"
$smcd bench --particles 5000 --hidden 1024 --masked all --steps 10
for masked in all last; do
  echo "== control-loop budget d=512 N=100 one thread masked=$masked"
  $smcd bench --particles 100 --hidden 512 --masked $masked --threads 1
done
echo "== training throughput d=512 batch 64 (train_peer.py configuration)"
if [ -x "$TORCH_PY" ]; then "$TORCH_PY" ../shared/bench/train_peer.py --hidden 512 --batch 64; fi
$smcd train --method multitask --hidden 512 --batch-size 64 --lr 1e-4 --tasks 100 \
  --episodes 20 --episode-steps 10 --epochs 3 --out "${TMPDIR:-/tmp}/smcd-compare-train.safetensors" \
  | grep -E "samples per second"
target/release/examples/train_throughput --hidden 512 --batch 64
if [ -x "$TORCH_PY" ] && [ -f bench/python_step.py ]; then
  echo "== the step from Python"
  "$TORCH_PY" bench/python_step.py --peers jax --peer-python "$PEERS_PY" --peer-script "$SCRIPT"
fi
