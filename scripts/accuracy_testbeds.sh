#!/usr/bin/env bash
# Scores the sorters on the harder test beds (config/testbeds/*.toml: the
# synthetic fast, slow and mixed cards and the realistic virtual preparation;
# docs/accuracy.md, "Harder synthetic test beds"): for each card records a
# training (seed 1) and a test recording (seed 2) offline with `hybrot
# simulate`, trains every trainable sorter on the first without labels,
# re-sorts the second offline with each and scores it against the card's
# ground truth, then prints a Markdown table of the mean and per-neuron
# Jaccard index after the FSM (and the mean before it).
#
#   cargo build --release --workspace && scripts/accuracy_testbeds.sh [OUT_DIR] [SECONDS]
#
# Needs no iceoryx2 prefix: nothing here starts a stage. A sorter that fails to
# train or to sort is reported as such in the table (its error in
# OUT_DIR/CARD/train_NAME.txt / eval_NAME.txt), not skipped.
set -uo pipefail
cd "$(dirname "$0")/.."
out=${1:-/tmp/hybrot-accuracy-testbeds}
secs=${2:-120}
h=target/release/hybrot
cards=(${CARDS:-fast slow mixed realistic})
mkdir -p "$out"
: > "$out/times.txt"
# shellcheck source=scripts/lib_accuracy.sh
. scripts/lib_accuracy.sh  # timed

# `hybrot train` may refuse a model whose class map confidence is low unless
# told otherwise; pass the flag only where this build has it.
accept=()
if $h train --help 2>/dev/null | grep -q -- '--accept-low-confidence'; then
  accept=(--accept-low-confidence)
fi

# The sorters, one per line: name | `hybrot train` arguments (empty: nothing to
# train) | `hybrot evaluate` arguments, where @MODEL@ stands for the trained
# model's path | the cards it runs on (a regular expression). Adding a sorter is
# adding a line. The spike sorter runs with each card's electrodes: the default
# roles (fast, slow, mixed: lvn + PD intracellular; realistic: lvn + pdn), the
# realistic card's lvn + PD intracellular, and the lvn alone.
sorters=(
  "threshold||--classifier threshold|.*"
  "kmeans|--classifier kmeans --labels none|--classifier kmeans --model @MODEL@|.*"
  "mlp|--classifier mlp --labels none|--classifier mlp --model @MODEL@|.*"
  "spikes|--classifier spikes --labels none|--classifier spikes --model @MODEL@|.*"
  "spikes-intra|--classifier spikes --labels none --roles lvn,unused,pd-intracellular|--classifier spikes --model @MODEL@|realistic"
  "spikes-lvn|--classifier spikes --labels none --roles lvn,unused|--classifier spikes --model @MODEL@|fast|slow|mixed"
  "spikes-lvn|--classifier spikes --labels none --roles lvn,unused,unused|--classifier spikes --model @MODEL@|realistic"
)

for card in "${cards[@]}"; do
  cfg=config/testbeds/$card.toml
  d=$out/$card
  mkdir -p "$d"
  for seed in 1 2; do
    f=$([ "$seed" = 1 ] && echo train || echo test)
    timed "${card}_simulate_seed$seed" $h simulate --config "$cfg" --seed "$seed" \
      --duration "$secs" --out "$d/$f.mcap" --force > "$d/simulate_$f.txt" 2>&1 || {
      echo "$card: simulate seed $seed failed:"; cat "$d/simulate_$f.txt"; exit 1; }
  done
  for s in "${sorters[@]}"; do
    IFS='|' read -r name train_args eval_args on <<< "$s"
    [[ $card =~ ^($on)$ ]] || continue
    rm -f "$d/$name.json" "$d/eval_$name.json"
    if [ -n "$train_args" ]; then
      # shellcheck disable=SC2086 # the argument lists are meant to split
      timed "${card}_train_$name" $h train --from "$d/train.mcap" $train_args \
        --out "$d/$name.json" "${accept[@]}" > "$d/train_$name.txt" 2>&1 || continue
    fi
    # shellcheck disable=SC2086
    timed "${card}_evaluate_$name" $h evaluate "$d/test.mcap" ${eval_args//@MODEL@/$d/$name.json} \
      --json > "$d/eval_$name.json" 2> "$d/eval_$name.txt"
  done
done

names=$(for s in "${sorters[@]}"; do echo "${s%%|*}"; done | awk '!seen[$0]++')
python3 - "$out" "${cards[*]}" "$names" <<'PY' | tee "$out/table.md"
import json, os, re, sys
out, cards, names = sys.argv[1], sys.argv[2].split(), sys.argv[3].split()
f = lambda x: "—" if x is None else f"{100 * x:.1f}"

def load(card, name):
    try:
        with open(os.path.join(out, card, f"eval_{name}.json")) as fh:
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

def confidence(card, name):
    try:
        text = open(os.path.join(out, card, f"train_{name}.txt")).read()
    except OSError:
        return "—"
    # The lowest per-neuron confidence `hybrot train` printed (0 for a neuron
    # no class stands for).
    m = re.search(r"confidence per neuron: (.*)", text)
    if not m:
        return "—"
    return f"{min(float(x) for x in re.findall(r'[0-9]+[.][0-9]+', m.group(1))):.2f}"

print("Jaccard index against the ground truth, in % (trained on seed 1 without labels, scored on seed 2):\n")
print("| test bed | sorter | mean, after FSM | LP | PY | PD | mean, before FSM | lowest neuron confidence |")
print("|---|---|---|---|---|---|---|---|")
for card in cards:
    for name in names:
        t = load(card, name)
        if t is None and not os.path.exists(os.path.join(out, card, f"eval_{name}.txt")):
            continue  # not run on this card
        if t is None:
            d = os.path.join(out, card)
            why = err(os.path.join(d, f"train_{name}.txt")) \
                if os.path.exists(os.path.join(d, f"train_{name}.txt")) and not os.path.exists(os.path.join(d, f"{name}.json")) \
                else err(os.path.join(d, f"eval_{name}.txt"))
            print(f"| {card} | {name} | failed: {why} | | | | | {confidence(card, name)} |")
            continue
        a = t["after_fsm"]
        print(f"| {card} | {name} | {f(a['mean'])} | {f(a['lp'])} | {f(a['py'])} | {f(a['pd'])} "
              f"| {f(t['before_fsm']['mean'])} | {confidence(card, name)} |")
t = load(cards[0], names[0])
if t is not None:
    print(f"\nScored samples {t['first_sample']}..={t['last_sample']} of each test recording "
          f"({(t['last_sample'] - t['first_sample'] + 1) / 10000.0:.1f} s at 10 kHz).")
PY

echo
echo "wall times (s; name, seconds, exit status):"
cat "$out/times.txt"
