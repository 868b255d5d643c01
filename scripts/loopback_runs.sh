#!/usr/bin/env bash
# Consecutive loopback runs on the stand-in Comedi board (issue 22, "every run
# alike"): RUNS runs of `hybrot loopback --config config/lab-loopback.toml` in each
# timing mode, and each run's median pass-through (t_write − t_acq of the edge
# sample, in sample periods) with its echo delay and the stall baseline of the same
# run. The acceptance: every hardware-timed median ≤ 0.1 period, every
# software-timed one ≤ 0.05.
#
# Usage: scripts/loopback_runs.sh [RUNS] [SECONDS] [OUT_DIR]
#        (after cargo build --release --workspace; as root for SCHED_FIFO)
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:-10}
secs=${2:-10}
out=${3:-/tmp/hybrot-loopback-runs}
mkdir -p "$out"
export HYBROT_COMEDI_LIBRARY=$PWD/target/release/libcomedi_double.so
hybrot=./target/release/hybrot

status=0
for timing in hardware software; do
    sed "s/timing = \"hardware\"/timing = \"$timing\"/" config/lab-loopback.toml > "$out/lab-loopback-$timing.toml"
    limit=0.1
    [ "$timing" = software ] && limit=0.05
    echo "== $timing timing: $runs runs of ${secs} s (pass-through median limit $limit period)"
    for i in $(seq 1 "$runs"); do
        $hybrot loopback --config "$out/lab-loopback-$timing.toml" --duration "$secs" \
            --record "$out/loop-$timing-$i.mcap" --force --json > "$out/loop-$timing-$i.json" \
            2> "$out/loop-$timing-$i.log"
        python3 - "$out/loop-$timing-$i.json" "$i" "$limit" <<'PY' || status=1
import json, sys
r = json.load(open(sys.argv[1]))
run, limit = sys.argv[2], float(sys.argv[3])
p, e, s = r["passthrough_periods"], r["echo_delay_samples"], r["stall_baseline"]
stall = f"{100 * s['stalled_fraction']:.2f} % stalled, max {s['max_stall_ms']:.1f} ms" if s else "no baseline"
ok = p["p50"] <= limit
print(f"run {run:>2}: pass-through p50 {p['p50']:.3f} period (p99 {p['p99']:.2f}), "
      f"echo p50 {e['p50']:.0f} samples, edges {r['edges']} missed {r['edges_missed']}; "
      f"stall baseline {stall}  {'ok' if ok else 'OVER ' + str(limit)}")
sys.exit(0 if ok else 1)
PY
    done
done
exit $status
