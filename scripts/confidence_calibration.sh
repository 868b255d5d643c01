#!/usr/bin/env bash
# Calibrates the spike sorter's per-neuron confidence against the accuracy it
# achieves (issue 20, "a confidence that means what it says"): for every test
# bed and seed s in 1..=SEEDS, trains the spike sorter without labels on seed
# s, re-sorts seed s+1 offline with the model and scores it against the
# ground truth; then tabulates the Jaccard index after the FSM per confidence
# bin and per neuron, finds the confidence floor above which every model and
# every neuron scores at least 0.80, and draws confidence against Jaccard.
#
#   scripts/confidence_calibration.sh [OUT_DIR] [SECONDS] [SEEDS]
#       defaults: /tmp/hybrot-confidence 60 3
#   BEDS="fast fast-lvn realistic-lvn" scripts/confidence_calibration.sh ...
#       only those beds (space or comma separated; default: all of them)
#   HYBROT=path/to/hybrot scripts/confidence_calibration.sh ...
#       another binary (default target/release/hybrot)
#   REUSE_RECORDINGS=1 scripts/confidence_calibration.sh ...
#       keep a recording already in OUT_DIR/recordings if it has SECONDS
#       (the recordings depend on the simulator and the seed, not the sorter)
#
# Needs target/release/hybrot (cargo build --release -p hybrot) and builds the
# picture's example itself (cargo build --release -p hybrot-analysis --example
# confidence_calibration). Nothing here starts a stage.
#
# Writes, under OUT_DIR:
#   calibration.csv          one row per (bed, seed, neuron): bed, seed, neuron,
#                            confidence, jaccard_after_fsm,
#                            model_mean_after_fsm, lowest_confidence_of_model,
#                            status ("ok", or what failed)
#   table.md                 the table and the floor (also printed)
#   floor.txt                the combined floor ("none" if no threshold works)
#   confidence-calibration.png
#   times.txt                every step's wall time: name, seconds, exit status
#   binary.txt               the hybrot binary's sha256 (first 16), build time
#                            and the checkout's HEAD (every step runs a copy of
#                            the binary taken at the start)
#   recordings/CFG/seedN.mcap  one recording per configuration and seed, shared
#                            by the beds that use that configuration
#   BED/seedS/               train.txt (its output), model.json, eval.json,
#                            eval.txt, train.rc, eval.rc
# A train or an evaluate that fails is a row with the failure, not skipped.
set -uo pipefail
cd "$(dirname "$0")/.."
out=${1:-/tmp/hybrot-confidence}
secs=${2:-60}
seeds=${3:-3}
h=${HYBROT:-target/release/hybrot}
mkdir -p "$out"
: > "$out/times.txt"
# shellcheck source=scripts/lib_accuracy.sh
. scripts/lib_accuracy.sh  # timed

[ -x "$h" ] || { echo "no $h: cargo build --release -p hybrot first"; exit 1; }
# Which sorter this is (binary_id [PATH], default $h).
binary_id() { local b=${1:-$h}; printf '%s  %s  %s\n' "$(sha256sum < "$b" | cut -c1-16)" \
  "$(date -u -r "$b" +%Y-%m-%dT%H:%M:%SZ)" "$(git rev-parse --short HEAD 2>/dev/null)"; }
binary_id > "$out/binary.txt"
read -r bsha btime bhead < "$out/binary.txt"
echo "hybrot: $h (sha256 $bsha…, built $btime, checkout at $bhead)"
# Every step runs a copy taken now, so that a rebuild during the run cannot
# mix two sorters in one table (removed at the end).
orig=$h
cp "$h" "$out/.hybrot" || { echo "cannot copy $h into $out"; exit 1; }
h=$out/.hybrot
if ! $h train --help 2>/dev/null | grep -q -- '--roles'; then
  echo "warning: this hybrot train has no --roles; the beds that need it will fail (rows say so)"
fi

# The beds, one per line: name | configuration | `hybrot train --roles`
# (empty: the configuration's [classify.spikes] roles).
all_beds=(
  "sim|config/sim.toml|"
  "model|config/model.toml|"
  "fast|config/testbeds/fast.toml|"
  "slow|config/testbeds/slow.toml|"
  "mixed|config/testbeds/mixed.toml|"
  "fast-lvn|config/testbeds/fast.toml|lvn,unused"
  "slow-lvn|config/testbeds/slow.toml|lvn,unused"
  "mixed-lvn|config/testbeds/mixed.toml|lvn,unused"
  "realistic-pdn|config/testbeds/realistic.toml|lvn,pdn,unused"
  "realistic-intra|config/testbeds/realistic.toml|lvn,unused,pd-intracellular"
  "realistic-lvn|config/testbeds/realistic.toml|lvn,unused,unused"
)
beds=()
if [ -n "${BEDS:-}" ]; then
  for want in ${BEDS//,/ }; do
    found=
    for b in "${all_beds[@]}"; do
      [ "${b%%|*}" = "$want" ] && { beds+=("$b"); found=1; }
    done
    [ -n "$found" ] || { echo "BEDS: no bed $want (known: $(for b in "${all_beds[@]}"; do printf '%s ' "${b%%|*}"; done))"; exit 1; }
  done
else
  beds=("${all_beds[@]}")
fi

# record CFG SEED: prints the path of that configuration's recording of that
# seed, recording it first unless it is already there (this run, or an earlier
# one with REUSE_RECORDINGS=1 and the same SECONDS). Empty output: it failed.
record() {
  local cfg=$1 seed=$2 name
  name=$(basename "$cfg" .toml)
  local d=$out/recordings/$name f=$out/recordings/$name/seed$seed.mcap
  mkdir -p "$d"
  if [ -s "$f" ] && [ "$(cat "$f.secs" 2>/dev/null)" = "$secs" ] \
     && { [ -n "${REUSE_RECORDINGS:-}" ] || grep -qx "$name/seed$seed" "$out/.recorded"; }; then
    echo "$f"; return 0
  fi
  rm -f "$f" "$f.secs"
  if timed "simulate_${name}_seed$seed" $h simulate --config "$cfg" --seed "$seed" \
      --duration "$secs" --out "$f" --force > "$d/simulate_seed$seed.txt" 2>&1; then
    echo "$secs" > "$f.secs"
    echo "$name/seed$seed" >> "$out/.recorded"
    echo "$f"
  fi
}
: > "$out/.recorded"

for b in "${beds[@]}"; do
  IFS='|' read -r bed cfg roles <<< "$b"
  role_args=()
  [ -n "$roles" ] && role_args=(--roles "$roles")
  for ((s = 1; s <= seeds; s++)); do
    d=$out/$bed/seed$s
    rm -rf "$d"; mkdir -p "$d"
    echo "== $bed seed $s (test on seed $((s + 1)))"
    train_rec=$(record "$cfg" "$s")
    test_rec=$(record "$cfg" $((s + 1)))
    if [ -z "$train_rec" ] || [ -z "$test_rec" ]; then
      echo "simulate failed: see $out/recordings/$(basename "$cfg" .toml)/simulate_seed*.txt" > "$d/train.txt"
      echo 255 > "$d/train.rc"
      continue
    fi
    timed "${bed}_seed${s}_train" $h train --from "$train_rec" --classifier spikes --labels none \
      --accept-low-confidence --out "$d/model.json" "${role_args[@]}" > "$d/train.txt" 2>&1
    echo $? > "$d/train.rc"
    grep -m1 'confidence per neuron' "$d/train.txt" || tail -n 2 "$d/train.txt"
    [ "$(cat "$d/train.rc")" = 0 ] && [ -s "$d/model.json" ] || continue
    timed "${bed}_seed${s}_evaluate" $h evaluate "$test_rec" --classifier spikes \
      --model "$d/model.json" --json > "$d/eval.json" 2> "$d/eval.txt"
    echo $? > "$d/eval.rc"
  done
done

names=$(for b in "${beds[@]}"; do printf '%s ' "${b%%|*}"; done)
python3 - "$out" "$seeds" "$secs" "$names" <<'PY' | tee "$out/table.md"
import csv, json, os, re, statistics, sys

out, seeds, secs, beds = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4].split()
NEURONS = ["LP", "PY", "PD"]
GOOD = 0.80
BINS = [(0.0, 0.2), (0.2, 0.4), (0.4, 0.6), (0.6, 0.7), (0.7, 0.8), (0.8, 0.9), (0.9, 1.0)]


def read(path):
    try:
        with open(path) as fh:
            return fh.read()
    except OSError:
        return None


def last_error(text):
    lines = [l.strip() for l in (text or "").splitlines() if l.strip()]
    bad = [l for l in lines if "rror" in l or "failed" in l]
    return (bad or lines or ["no output"])[-1][:200]


rows = []
for bed in beds:
    for s in range(1, seeds + 1):
        d = os.path.join(out, bed, f"seed{s}")
        train = read(os.path.join(d, "train.txt"))
        conf = {}
        m = re.search(r"confidence per neuron: (.*)", train or "")
        if m:
            conf = {n: float(c) for n, c in re.findall(r"\b(LP|PY|PD) ([0-9]+(?:\.[0-9]+)?)", m.group(1))}
        lowest = min(conf.values()) if len(conf) == 3 else None
        status, ev = "ok", None
        if (read(os.path.join(d, "train.rc")) or "").strip() != "0" or not os.path.exists(os.path.join(d, "model.json")):
            status = f"train failed (exit {(read(os.path.join(d, 'train.rc')) or '?').strip()}): {last_error(train)}"
        else:
            try:
                ev = json.loads(read(os.path.join(d, "eval.json")) or "")
            except ValueError:
                status = f"evaluate failed (exit {(read(os.path.join(d, 'eval.rc')) or '?').strip()}): " \
                         f"{last_error(read(os.path.join(d, 'eval.txt')))}"
        a = ev["after_fsm"] if ev else {}
        for n in NEURONS:
            rows.append({
                "bed": bed, "seed": s, "neuron": n,
                "confidence": conf.get(n), "jaccard_after_fsm": a.get(n.lower()),
                "model_mean_after_fsm": a.get("mean"),
                "lowest_confidence_of_model": lowest, "status": status,
            })

fields = ["bed", "seed", "neuron", "confidence", "jaccard_after_fsm", "model_mean_after_fsm",
          "lowest_confidence_of_model", "status"]
with open(os.path.join(out, "calibration.csv"), "w", newline="") as fh:
    w = csv.DictWriter(fh, fieldnames=fields)
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r[k] is None else (f"{float(r[k]):.4f}" if k in fields[3:7] else r[k]))
                    for k in fields})

f2 = lambda x: "—" if x is None else f"{x:.2f}"
# Points with a confidence: a sorter that was trained. A missing Jaccard (the
# evaluation failed, or the score is undefined) counts as 0 for the floor: the
# confidence promised something that was not delivered.
pts = [r for r in rows if r["confidence"] is not None]
ach = lambda r: r["jaccard_after_fsm"] if r["jaccard_after_fsm"] is not None else 0.0
models = {}
for r in pts:
    if r["lowest_confidence_of_model"] is not None:
        models[(r["bed"], r["seed"])] = r
mmean = lambda r: r["model_mean_after_fsm"] if r["model_mean_after_fsm"] is not None else 0.0
failed = sorted({(r["bed"], r["seed"], r["status"]) for r in rows if r["status"] != "ok"})

print(f"Spike sorter: per-neuron confidence against the Jaccard index after the FSM "
      f"({len(beds)} beds × {seeds} seeds, {secs} s recordings; trained on seed s without labels, "
      f"scored on seed s+1). {len(models)} models, {len(pts)} (bed, seed, neuron) points"
      f"{f', {len(failed)} runs failed' if failed else ''}.")
b = (read(os.path.join(out, "binary.txt")) or "").split()
if len(b) >= 2:
    print(f"hybrot binary: sha256 {b[0]}…, built {b[1]}" + (f", checkout at {b[2]}" if len(b) > 2 else "") + ".")
print()


def in_bin(c, lo, hi):
    return lo <= c < hi or (hi == 1.0 and c == 1.0)


def cell(vals):
    if not vals:
        return "—"
    return f"{len(vals)}: {min(vals):.2f} / {statistics.median(vals):.2f} / {max(vals):.2f}"


print("Per confidence bin, per neuron: points: lowest / median / highest Jaccard after the FSM "
      "(a point whose evaluation failed counts as 0).\n")
print("| confidence | LP | PY | PD | all |")
print("|---|---|---|---|---|")
for lo, hi in BINS:
    cells = [cell([ach(r) for r in pts if r["neuron"] == n and in_bin(r["confidence"], lo, hi)]) for n in NEURONS]
    cells.append(cell([ach(r) for r in pts if in_bin(r["confidence"], lo, hi)]))
    print(f"| {lo:.1f}–{hi:.1f} | " + " | ".join(cells) + " |")
print(f"| all | " + " | ".join([cell([ach(r) for r in pts if r["neuron"] == n]) for n in NEURONS]
                               + [cell([ach(r) for r in pts])]) + " |")

print("\nPer bin of the model's lowest neuron confidence: models: lowest / median / highest mean Jaccard after the FSM.\n")
print("| lowest confidence | models |")
print("|---|---|")
for lo, hi in BINS:
    print(f"| {lo:.1f}–{hi:.1f} | {cell([mmean(r) for r in models.values() if in_bin(r['lowest_confidence_of_model'], lo, hi)])} |")


def floor(cands, bad):
    """The lowest candidate c such that no bad point has confidence >= c."""
    worst = max(bad, default=None)
    ok = [c for c in cands if worst is None or c > worst]
    return min(ok) if ok else None


cands = sorted({r["confidence"] for r in pts})
cands_all = [r["confidence"] for r in pts]
bad_models = [r["lowest_confidence_of_model"] for r in models.values() if mmean(r) < GOOD]
bad_points = [r["confidence"] for r in pts if ach(r) < GOOD]
fa = floor(cands, bad_models)
fb = floor(cands, bad_points)
both = None if fa is None or fb is None else max(fa, fb)
none = f"none (something at the highest confidence seen scores below {GOOD:.2f})"


def show(c, what, noun):
    if c is None:
        return none
    return f"{c:.2f} ({sum(x >= c for x in what)} {noun} at or above it)"


mlow = [r["lowest_confidence_of_model"] for r in models.values()]
print(f"\nFloor (thresholds from the observed confidences; Jaccard after the FSM ≥ {GOOD:.2f}):\n")
print(f"- every model whose lowest neuron confidence is ≥ c has mean ≥ {GOOD:.2f}: c = {show(fa, mlow, 'models')}")
print(f"- every neuron whose confidence is ≥ c has Jaccard ≥ {GOOD:.2f}: c = {show(fb, cands_all, 'neuron points')}")
print(f"- both: **floor = {show(both, cands_all, 'neuron points')}**"
      + ("" if both is None else f", {sum(x >= both for x in mlow)} models at or above it"))
with open(os.path.join(out, "floor.txt"), "w") as fh:
    fh.write("none\n" if both is None else f"{both:.2f}\n")

viol = sorted([r for r in pts if ach(r) < GOOD], key=lambda r: -r["confidence"])
print(f"\nPoints below {GOOD:.2f}, highest confidence first (each rules out every floor at or below its confidence):\n")
if not viol:
    print("none")
else:
    print("| bed | seed | neuron | confidence | Jaccard | model mean | model's lowest confidence | status |")
    print("|---|---|---|---|---|---|---|---|")
    for r in viol:
        print(f"| {r['bed']} | {r['seed']} | {r['neuron']} | {r['confidence']:.2f} | {f2(r['jaccard_after_fsm'])} "
              f"| {f2(r['model_mean_after_fsm'])} | {f2(r['lowest_confidence_of_model'])} | {r['status']} |")
vm = sorted([r for r in models.values() if mmean(r) < GOOD], key=lambda r: -r["lowest_confidence_of_model"])
print(f"\nModels with mean below {GOOD:.2f}, highest lowest-confidence first:\n")
if not vm:
    print("none")
else:
    print("| bed | seed | lowest confidence | mean | LP | PY | PD |")
    print("|---|---|---|---|---|---|---|")
    for r in vm:
        per = {p["neuron"]: p for p in pts if (p["bed"], p["seed"]) == (r["bed"], r["seed"])}
        print(f"| {r['bed']} | {r['seed']} | {r['lowest_confidence_of_model']:.2f} | {f2(r['model_mean_after_fsm'])} | "
              + " | ".join(f"{f2(per[n]['confidence'])} → {f2(per[n]['jaccard_after_fsm'])}" if n in per else "—"
                           for n in NEURONS) + " |")

print("\nCandidate floors: violations at or above each (neurons below 0.80 / models below 0.80):\n")
print("| c | neurons ≥ c | of them < 0.80 | models ≥ c | of them < 0.80 |")
print("|---|---|---|---|---|")
for c in sorted({0.5, 0.6, 0.7, 0.8, 0.9} | ({both} if both is not None else set())):
    n_all = [r for r in pts if r["confidence"] >= c]
    m_all = [r for r in models.values() if r["lowest_confidence_of_model"] >= c]
    print(f"| {c:.2f} | {len(n_all)} | {sum(ach(r) < GOOD for r in n_all)} | {len(m_all)} | {sum(mmean(r) < GOOD for r in m_all)} |")

if failed:
    print("\nFailed runs (rows in calibration.csv; a train that failed has no point here):\n")
    for bed, s, st in failed:
        print(f"- {bed} seed {s}: {st}")
PY

floor=$(cat "$out/floor.txt" 2>/dev/null || echo none)
ex=target/release/examples/confidence_calibration
# Built only when missing or older than its source: cargo would wait for the
# build directory's lock while anything else builds.
src=analysis/examples/confidence_calibration.rs
if [ -x "$ex" ] && [ "$ex" -nt "$src" ] && [ "$ex" -nt analysis/src/report/draw.rs ]; then
  echo "$ex is newer than its source: not rebuilt" > "$out/build_example.txt"
  built=0
else
  timed build_example nice -n 10 cargo build --release -p hybrot-analysis --example confidence_calibration \
    > "$out/build_example.txt" 2>&1
  built=$?
fi
if [ "$built" = 0 ]; then
  timed draw "$ex" --csv "$out/calibration.csv" --floor "$floor" --png "$out/confidence-calibration.png" \
    --subtitle "$(echo "$names" | wc -w) beds × $seeds seeds, ${secs} s recordings; trained on seed s, scored on s+1" \
    || echo "drawing failed"
else
  echo "building the example failed: see $out/build_example.txt"
fi

rm -f "$out/.hybrot"
if [ "$(binary_id "$orig" | cut -c1-16)" != "$bsha" ]; then
  echo "note: $orig was rebuilt during the run (now $(binary_id "$orig")); this run used the binary of its start throughout"
fi
echo
echo "wall times (s; name, seconds, exit status):"
cat "$out/times.txt"
