#!/usr/bin/env bash
# Reproduces the virtual-preparation table in docs/accuracy.md with the real
# binaries: records two virtual preparations (the conductance-based pyloric
# model of config/model.toml, seeds 1 and 2) offline with `hybrot simulate`,
# trains every sorter of the synthetic table on seed 1, re-sorts seed 2
# offline with each and scores it against the model's ground truth and
# against the threshold classifier, before and after the FSM.
#
#   cargo build --release --workspace && scripts/accuracy_model.sh [OUT_DIR] [SECONDS]
#
# Needs no iceoryx2 prefix: nothing here starts a stage. A sorter that fails to
# train or to sort is reported as such in the table (its error in the row and
# in OUT_DIR/train_NAME.txt / eval_NAME_*.txt), not skipped.
set -uo pipefail
cd "$(dirname "$0")/.."
out=${1:-/tmp/hybrot-accuracy-model}
secs=${2:-130}
h=target/release/hybrot
cfg=config/model.toml
mkdir -p "$out"
: > "$out/times.txt"

# shellcheck source=scripts/lib_accuracy.sh
. scripts/lib_accuracy.sh  # timed

for seed in 1 2; do
  f=$([ "$seed" = 1 ] && echo train || echo test)
  timed "simulate_seed$seed" $h simulate --config "$cfg" --seed "$seed" --duration "$secs" \
    --out "$out/$f.mcap" --force > "$out/simulate_$f.txt" 2>&1 || {
    echo "simulate seed $seed failed:"; cat "$out/simulate_$f.txt"; exit 1; }
done

train() { # name classifier labels [extra...]
  local name=$1; shift
  # Low-confidence maps are written anyway so that the table can score them; the
  # confidence column says which `hybrot train` would have refused.
  timed "train_$name" $h train --from "$out/train.mcap" --classifier "$1" --labels "$2" \
    --out "$out/$name.json" --accept-low-confidence "${@:3}" > "$out/train_$name.txt" 2>&1
}
train kmeans-thesis-threshold kmeans threshold --features thesis
train kmeans-thesis-none kmeans none --features thesis
train kmeans-log-none kmeans none
train kmeans-log-truth kmeans truth
train mlp-threshold mlp threshold
train mlp-truth mlp truth
train mlp-none mlp none
train spikes-none spikes none

evaluate() { # name, then evaluate arguments: writes eval_NAME_{truth,threshold}.json
  local name=$1; shift
  timed "evaluate_${name}_truth" $h evaluate "$out/test.mcap" "$@" --json \
    > "$out/eval_${name}_truth.json" 2> "$out/eval_${name}_truth.txt"
  timed "evaluate_${name}_threshold" $h evaluate "$out/test.mcap" "$@" --against threshold --json \
    > "$out/eval_${name}_threshold.json" 2> "$out/eval_${name}_threshold.txt"
}
evaluate threshold --classifier threshold
for m in kmeans-thesis-threshold kmeans-thesis-none kmeans-log-none kmeans-log-truth; do
  [ -s "$out/$m.json" ] && evaluate "$m" --classifier kmeans --model "$out/$m.json"
done
for m in mlp-threshold mlp-truth mlp-none; do
  [ -s "$out/$m.json" ] && evaluate "$m" --classifier mlp --model "$out/$m.json"
done
[ -s "$out/spikes-none.json" ] && evaluate spikes-none --classifier spikes --model "$out/spikes-none.json"

python3 - "$out" <<'PY' | tee "$out/table.md"
import json, os, re, sys
out = sys.argv[1]
rows = [  # name, sorter, labels
    ("threshold", "threshold (two electrodes)", "—"),
    ("kmeans-thesis-threshold", "k-means, thesis features", "threshold"),
    ("kmeans-thesis-none", "k-means, thesis features", "none"),
    ("kmeans-log-truth", "k-means, log features", "truth"),
    ("kmeans-log-none", "k-means, log features", "none"),
    ("mlp-threshold", "encoder + MLP", "threshold"),
    ("mlp-truth", "encoder + MLP", "truth"),
    ("mlp-none", "encoder + MLP", "none"),
    ("spikes-none", "spike sorter (lvn + PD intracellular)", "none"),
]
f = lambda x: "—" if x is None else f"{100 * x:.1f}"

def load(name, against):
    p = os.path.join(out, f"eval_{name}_{against}.json")
    try:
        with open(p) as fh:
            return json.load(fh)
    except (OSError, ValueError):
        return None

def err(path):
    try:
        lines = [l.strip() for l in open(path) if l.strip()]
    except OSError:
        return "not run"
    bad = [l for l in lines if "rror" in l]
    return (bad or lines or ["no output"])[-1]

def confidence(name):
    if name == "threshold":
        return "—"
    try:
        m = re.search(r"confidence per neuron: (.*)", open(os.path.join(out, f"train_{name}.txt")).read())
    except OSError:
        return "—"
    # The lowest per-neuron confidence (0 for a neuron no class stands for).
    return f"{min(float(x) for x in re.findall(r'[0-9]+[.][0-9]+', m.group(1))):.2f}" if m else "—"

print("Mean Jaccard over LP, PY, PD, in % (trained on seed 1, scored on seed 2):\n")
print("| sorter | labels | vs threshold, before FSM | after FSM | vs truth, before FSM | after FSM | class map confidence |")
print("|---|---|---|---|---|---|---|")
for name, sorter, labels in rows:
    t, r = load(name, "truth"), load(name, "threshold")
    if t is None or r is None:
        why = err(os.path.join(out, f"train_{name}.txt")) if not os.path.exists(os.path.join(out, f"{name}.json")) and name != "threshold" \
            else err(os.path.join(out, f"eval_{name}_{'truth' if t is None else 'threshold'}.txt"))
        print(f"| {sorter} | {labels} | failed: {why} | | | | {confidence(name)} |")
        continue
    print(f"| {sorter} | {labels} | {f(r['before_fsm']['mean'])} | {f(r['after_fsm']['mean'])} "
          f"| {f(t['before_fsm']['mean'])} | {f(t['after_fsm']['mean'])} | {confidence(name)} |")

print("\nPer neuron against truth, in % (LP / PY / PD), and the FSM's events (missed true bursts, spurious events):\n")
print("| sorter | labels | before FSM | after FSM | missed LP / PY / PD | spurious LP / PY / PD |")
print("|---|---|---|---|---|---|")
for name, sorter, labels in rows:
    t = load(name, "truth")
    if t is None:
        continue
    per = lambda s: " / ".join(f(t[s][n]) for n in ("lp", "py", "pd"))
    cnt = lambda k: " / ".join(str(t[k].get(n, 0)) for n in ("LP", "PY", "PD"))
    print(f"| {sorter} | {labels} | {per('before_fsm')} | {per('after_fsm')} | {cnt('missed_bursts')} | {cnt('spurious_events')} |")
t = load("threshold", "truth")
if t is not None:
    rate = 10000.0
    print(f"\nScored samples {t['first_sample']}..={t['last_sample']} "
          f"({(t['last_sample'] - t['first_sample'] + 1) / rate:.1f} s at 10 kHz).")
PY

# One cycle of the test recording (LP, PY, PD on the nerve; the figure in docs/accuracy.md).
timed report $h report "$out/test.mcap" --out "$out/report" --from 20.75 --span 1.4 --force \
  > "$out/report.txt" 2>&1

echo
echo "wall times (s; name, seconds, exit status):"
cat "$out/times.txt"
