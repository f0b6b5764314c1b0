#!/usr/bin/env bash
# Every speed comparison of the project in one run, smcd beside the peers of
# ../shared/bench on the same machine: the six filter-step rows of issue 10 (N=1000,
# d=1024: the random workload, tracking with 2 inputs, and the wide 49 -> 3 x 1024 -> 41
# model at sigma 1.0, each with masks on all hidden layers and on the last one) against
# JAX (and numpy/PyTorch where they run), with the ESS and distinct ancestors the filter
# met; one planning call against plan_peer.py; memory at N=5000; the 1 kHz control-loop
# budget (d=512, N=100, one thread); training throughput against train_peer.py; and the
# step from Python. Medians of 30 steps (smcd's back to back, as the peers time theirs; the
# step after a Jacobian is reported beside them); repeat the script to see the noise.
#
#   bench/compare.sh                    # PEERS_PY: python with numpy+jax (default ~/.venvs/peers)
#                                       # TORCH_PY: python with torch (default .venv)
#   SECTIONS="steps plan" bench/compare.sh   # only some sections (steps plan memory control train python)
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
SECTIONS=${SECTIONS:-steps plan memory control train python}
want() { case " $SECTIONS " in *" $1 "*) return 0 ;; *) return 1 ;; esac; }
PLAN_SCRIPT=${PLAN_SCRIPT:-../shared/bench/plan_peer.py}
WL=$(mktemp -d "${TMPDIR:-/tmp}/smcd-workloads.XXXXXX")
trap 'rm -rf "$WL"' EXIT
# One peer's median step on a workload, from its one printed line.
peer_ms() { "$@" | sed -n 's/.*median_ms=\([0-9.]*\).*/\1/p'; }
# smcd's JSON and the peers' milliseconds as one row: ESS, ancestors, times, ratios.
row() {
  python3 - "$@" <<'PY'
import json, sys
label, smcd = sys.argv[1], json.loads(sys.argv[2])
peers = dict(p.split("=") for p in sys.argv[3:] if not p.endswith("="))
s = smcd["median_step_ms"]
ratios = "  ".join(f"{k} {float(v):.2f} ms ({float(v) / s:.1f}x)" for k, v in peers.items())
print(f"  {label:<22} ESS {smcd['ess_median']:7.1f}  ancestors {smcd['distinct_ancestors_median']:5.0f}"
      f"  evaluated {smcd['evaluated_bases_median']:5.0f}"
      f"  smcd {s:8.3f} ms  after a jacobian {smcd['median_step_after_jacobian_ms']:.3f} ms"
      f"  jacobian {smcd['median_jacobian_ms']:.4f} ms"
      f"  gemm-only {smcd['gemm_only_ms']:.3f} ms  {ratios}")
ph = smcd.get("median_phase_ms", {})
order = ["prefix", "bases", "transition", "weighting", "estimates", "resampling"]
if ph:
    print("    phases (median ms): " + ", ".join(f"{k} {ph[k]:.3f}" for k in order if k in ph))
PY
}
if want steps; then
  for masked in all last; do
    echo "== filter step N=1000 d=1024 masked=$masked, random workload"
    $smcd bench --masked $masked --peers numpy,jax --python "$PEERS_PY" --peer-script "$SCRIPT"
    if [ -x "$TORCH_PY" ]; then
      t=$("$TORCH_PY" "$SCRIPT" --impl torch --masked $masked | sed 's/.*median_ms=//')
      echo "  peer torch  median step   $t ms"
    fi
  done
  echo "== filter step N=1000 d=1024: the six rows of issue 10, each smcd beside the peers in the same run"
  for shape in random tracking wide; do
    for masked in all last; do
      case $shape in
        random) gen=(--workload random) ;;
        tracking) gen=(--workload tracking) ;;
        wide) gen=(--workload tracking --inputs 49 --outputs 41 --layers 3 --sigma 1.0) ;;
      esac
      dir="$WL/$shape-$masked"
      "$PEERS_PY" "$SCRIPT" --export "$dir" "${gen[@]}" --masked $masked --steps 30 >/dev/null
      json=$($smcd bench --workload "$dir" --steps 30 --json)
      jax=$(peer_ms "$PEERS_PY" "$SCRIPT" --impl jax "${gen[@]}" --masked $masked --steps 30)
      np=$(peer_ms "$PEERS_PY" "$SCRIPT" --impl numpy "${gen[@]}" --masked $masked --steps 30)
      torch=
      if [ -x "$TORCH_PY" ]; then
        torch=$(peer_ms "$TORCH_PY" "$SCRIPT" --impl torch "${gen[@]}" --masked $masked --steps 30)
      fi
      row "$shape $masked" "$json" "jax=$jax" "numpy=$np" "torch=$torch"
      # The opt-in bf16 products (FilterConfig::precision), where the CPU has them.
      if grep -q avx512_bf16 /proc/cpuinfo; then
        json=$($smcd bench --workload "$dir" --steps 30 --json --precision bf16)
        row "$shape $masked bf16" "$json" "jax=$jax" "numpy=$np" "torch=$torch"
      fi
    done
  done
fi
if want plan; then
  echo "== one planning call (plan_peer.py: state 41, action 8, 3 x 1024, population 200, horizon 30)"
  for planner in cem mppi rs; do
    $smcd bench --plan $planner
  done
  for impl in jax torch; do
    py=$PEERS_PY
    [ $impl = torch ] && py=$TORCH_PY
    if [ -x "$py" ] && "$py" -c "import $impl" 2>/dev/null; then
      echo "  peer $impl CEM call $(peer_ms "$py" "$PLAN_SCRIPT" --impl $impl) ms"
    fi
  done
fi
if want memory; then
  echo "== memory N=5000 d=1024 masked=all"
  $smcd bench --particles 5000 --hidden 1024 --masked all --steps 10
fi
if want control; then
  for masked in all last; do
    echo "== control-loop budget d=512 N=100 one thread masked=$masked"
    $smcd bench --particles 100 --hidden 512 --masked $masked --threads 1
  done
fi
if want train; then
  echo "== training throughput d=512 batch 64 (train_peer.py configuration)"
  if [ -x "$TORCH_PY" ]; then "$TORCH_PY" ../shared/bench/train_peer.py --hidden 512 --batch 64; fi
  $smcd train --method multitask --hidden 512 --batch-size 64 --lr 1e-4 --tasks 100 \
    --episodes 20 --episode-steps 10 --epochs 3 --out "${TMPDIR:-/tmp}/smcd-compare-train.safetensors" \
    | grep -E "samples per second"
  target/release/examples/train_throughput --hidden 512 --batch 64
fi
if want python; then
  if [ -x "$TORCH_PY" ] && [ -f bench/python_step.py ]; then
    echo "== the step from Python"
    "$TORCH_PY" bench/python_step.py --peers jax --peer-python "$PEERS_PY" --peer-script "$SCRIPT"
  fi
fi
