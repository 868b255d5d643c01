#!/usr/bin/env bash
# Reproduces the accuracy table in docs/accuracy.md with the real binaries:
# records two synthetic preparations (seeds 1 and 2) with `hybrot up`, trains
# every sorter on the first, re-sorts the second offline with each and scores
# it against ground truth and against the threshold classifier, then sorts the
# second live with the encoder + MLP.
#
#   cargo build --release --workspace && scripts/accuracy_table.sh [OUT_DIR] [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-/tmp/hybrot-accuracy}
secs=${2:-65}
h=target/release/hybrot
mkdir -p "$out"
sed 's/^seed = 1$/seed = 2/' config/sim.toml > "$out/seed2.toml"
grep -q '^seed = 2$' "$out/seed2.toml"

$h up --config config/sim.toml --duration "$secs" --record "$out/train.mcap" > "$out/up_train.txt" 2>&1
$h up --config "$out/seed2.toml" --duration "$secs" --record "$out/test.mcap" > "$out/up_test.txt" 2>&1

train() { # name classifier labels [extra...]
  local name=$1; shift
  $h train --from "$out/train.mcap" --classifier "$1" --labels "$2" --out "$out/$name.json" --accept-low-confidence "${@:3}" \
    > "$out/train_$name.txt" 2>&1
}
train kmeans-thesis-threshold kmeans threshold --features thesis
train kmeans-thesis-none kmeans none --features thesis
train kmeans-log-none kmeans none
train kmeans-log-truth kmeans truth
train mlp-threshold mlp threshold
train mlp-truth mlp truth
train mlp-none mlp none

row() { # label, then evaluate arguments
  local label=$1; shift
  local t; t=$($h evaluate "$out/test.mcap" "$@" --json)
  local r; r=$($h evaluate "$out/test.mcap" "$@" --against threshold --json)
  python3 - "$label" "$t" "$r" <<'PY'
import json, sys
label, t, r = sys.argv[1], json.loads(sys.argv[2]), json.loads(sys.argv[3])
f = lambda x: "-" if x is None else f"{100 * x:.1f}"
print(f"| {label} | {f(r['before_fsm']['mean'])} | {f(r['after_fsm']['mean'])} "
      f"| {f(t['before_fsm']['mean'])} | {f(t['after_fsm']['mean'])} |")
PY
}
{
  echo "| sorter (trained on seed 1, scored on seed 2) | vs threshold, before FSM | vs threshold, after FSM | vs truth, before FSM | vs truth, after FSM |"
  echo "|---|---|---|---|---|"
  row "threshold (two electrodes)" --classifier threshold
  for m in kmeans-thesis-threshold kmeans-thesis-none kmeans-log-none kmeans-log-truth; do
    row "$m" --classifier kmeans --model "$out/$m.json"
  done
  for m in mlp-threshold mlp-truth mlp-none; do
    row "$m" --classifier mlp --model "$out/$m.json"
  done
} | tee "$out/table.md"

$h up --config "$out/seed2.toml" --duration "$secs" --record "$out/live_mlp.mcap" \
  --classifier mlp --model "$out/mlp-none.json" > "$out/up_live_mlp.txt" 2>&1
echo "live, mlp-none on seed 2:"
$h evaluate "$out/live_mlp.mcap" | tee "$out/live_mlp_eval.txt"
grep -E "classify processing|reaction  |stall baseline" "$out/up_live_mlp.txt" || true
