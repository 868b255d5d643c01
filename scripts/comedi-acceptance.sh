#!/usr/bin/env bash
# The comedi backend's acceptance figures against the stand-in board
# (docs/performance.md, "Comedi"): a 10 s loopback and a 30 s closed loop, each in
# hardware and in software timing, with their independent cross-checks.
#
# Usage: scripts/comedi-acceptance.sh [OUT_DIR]   (after cargo build --release --workspace)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-/tmp/hybrot-comedi-acceptance}
mkdir -p "$out"
export HYBROT_COMEDI_LIBRARY=$PWD/target/release/libcomedi_double.so
hybrot=./target/release/hybrot

for timing in hardware software; do
    sed "s/timing = \"hardware\"/timing = \"$timing\"/" config/lab-loopback.toml > "$out/lab-loopback-$timing.toml"
    sed "s/timing = \"hardware\"/timing = \"$timing\"/" config/lab.toml > "$out/lab-$timing.toml"
done

for timing in hardware software; do
    echo "== loopback, $timing timing, 10 s"
    $hybrot loopback --config "$out/lab-loopback-$timing.toml" --duration 10 \
        --record "$out/loop-$timing.mcap" --force --json > "$out/loop-$timing.json"
    python3 scripts/check_recording.py "$out/loop-$timing.mcap" --compare "$out/loop-$timing.json" > /dev/null
    python3 - "$out/loop-$timing.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
p, e, c, s = r["passthrough_periods"], r["echo_delay_samples"], r["sample_clock"], r["stall_baseline"]
print(f"edges {r['edges']}, missed {r['edges_missed']}; passthrough p50 {r['passthrough_us']['p50']:.2f} us = {p['p50']:.3f} periods (p99 {p['p99']:.2f}); echo p50 {e['p50']:.0f} samples")
print(f"samples {c['samples']} distinct, {c['missing']} missing, {c['duplicates']} duplicated; off grid p50 {c['offset_us']['p50']:.1f} us, p99 {c['offset_us']['p99']:.1f} us, max {c['offset_us']['max']:.1f} us; {c['late']} block ends > 1 period")
if s: print(f"stall baseline: {100*s['stalled_fraction']:.2f} % stalled, {s['stalls_over_1ms']} stalls > 1 ms, max {s['max_stall_ms']:.1f} ms")
print(f"acquire late (missed deadlines): {r['missed_deadlines']}")
PY
done

for timing in hardware software; do
    echo "== closed loop, $timing timing, 30 s (pyloric stand-in)"
    HYBROT_COMEDI_DOUBLE_INPUTS=pyloric $hybrot up --config "$out/lab-$timing.toml" \
        --duration 30 --record "$out/lab-$timing.mcap" --force > "$out/lab-$timing.txt"
    $hybrot latency "$out/lab-$timing.mcap" --json > "$out/lab-$timing.json" || true
    python3 scripts/check_recording.py "$out/lab-$timing.mcap" --compare "$out/lab-$timing.json" > /dev/null
    $hybrot latency "$out/lab-$timing.mcap" | grep -E "samples|cycles|reaction|event processing|stall|acquisition|outputs" || true
done
