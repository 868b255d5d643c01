#!/usr/bin/env bash
# Sizing a machine (issue 22): the shipped closed loop on the pyloric model
# (config/model.toml: on-demand publishing, the chain's priorities, the robot
# stage) soaked at several sample rates and channel counts, each stage's CPU,
# event processing and samples lost per run.
#
#   scripts/sizing.sh [OUT_DIR] [SECONDS]
#       defaults: /tmp/hybrot-sizing 60
#   RATES="10000 20000 40000"   sample rates (Hz)
#   CHANNELS="2 3 4"            channels per sample (2..=8: the threshold classifier
#                               needs two, a sample block carries at most eight;
#                               above four a block holds fewer samples, 32 at eight,
#                               and block_max_samples is set to that)
#   CONFIG=config/model.toml    the configuration each variant is cut from; any
#                               other than the model's (config/sim.toml: the
#                               synthetic card, two channels, cheap to compute)
#                               runs two channels only
#
# The pyloric model computes its conductance-based network in the card reader
# thread, more of it per second the higher the rate: on this VM it falls behind
# at 20 kHz (acquisition is killed as hung and restarted). Use CONFIG=config/sim.toml
# for the rate axis.
#
# Channel k of a variant carries, in order: the lvn (the threshold classifier's
# extracellular), PD's membrane potential (its intracellular), the pdn, an unused
# input (reads 0), then the lvn, the pdn, PD's membrane and the lvn again (copies,
# so that the recorder compresses noise, not zeros; no stage uses them). Each run is `scripts/soak.sh --duration SECONDS --config
# OUT_DIR/R_C.toml`, output in OUT_DIR/R_C/. The model's own time constants
# (bursts, the FSM's counts in samples) are not rescaled with the rate: the
# figures are the cost of carrying and classifying that many samples, and the
# events decided at 20 and 40 kHz are not checked for sense. Writes
# OUT_DIR/table.md (also printed). Needs target/release and root for the
# configuration's real-time settings.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"
out="${1:-/tmp/hybrot-sizing}"
secs="${2:-60}"
rates="${RATES:-10000 20000 40000}"
channels="${CHANNELS:-2 3 4}"
config="${CONFIG:-$root/config/model.toml}"
model=0
grep -q "^# channel_signals = " "$config" && model=1
mkdir -p "$out"

names=('"extracellular"' '"intracellular"' '"pdn"' '"spare"' '"lvn2"' '"pdn2"' '"intra2"' '"lvn3"')
signals=('"lvn"' '"pd-intracellular"' '"pdn"' '"unused"' '"lvn"' '"pdn"' '"pd-intracellular"' '"lvn"')
roles=('"lvn"' '"pd-intracellular"' '"unused"' '"unused"' '"unused"' '"unused"' '"unused"' '"unused"')
join() { local IFS=,; echo "$*"; }

for r in $rates; do
    for c in $channels; do
        if [ "$c" -lt 2 ] || [ "$c" -gt 8 ] || { [ "$model" = 0 ] && [ "$c" != 2 ]; }; then
            echo "sizing: $c channels: the threshold classifier needs 2, a block carries at most 8, and only the model's card has more than 2" >&2
            exit 2
        fi
        name="${r}_${c}"
        n=$(join "${names[@]:0:$c}")
        s=$(join "${signals[@]:0:$c}")
        o=$(join "${roles[@]:0:$c}")
        # A block holds 256 values: 64 samples up to four channels, fewer above.
        block=$(( 256 / c )); [ "$block" -gt 64 ] && block=64
        sed -e "s/^sample_rate_hz = .*/sample_rate_hz = $r/" \
            -e "s/^block_max_samples = .*/block_max_samples = $block/" \
            -e "s/^channels = .*/channels = [$n]/" \
            -e "s/^# channel_signals = .*/channel_signals = [$s]/" \
            -e "s/^roles = .*/roles = [$o]/" "$config" > "$out/$name.toml"
        keys=("sample_rate_hz = $r" "channels = \[$n\]" "roles = \[$o\]" "block_max_samples = $block")
        [ "$model" = 1 ] && keys+=("channel_signals = \[$s\]")
        for key in "${keys[@]}"; do
            grep -q "^$key" "$out/$name.toml" || { echo "sizing: could not set $key in $out/$name.toml" >&2; exit 2; }
        done
        echo "== $r Hz, $c channels ($secs s)"
        status=0
        "$here/soak.sh" --duration "$secs" --config "$out/$name.toml" --out "$out/$name" \
            > "$out/$name.log" 2>&1 || status=$?
        echo "$status" > "$out/$name/status"
        tail -2 "$out/$name.log"
    done
done

python3 - "$out" "$rates" "$channels" <<'PY'
import json, os, sys
out, rates, channels = sys.argv[1], sys.argv[2].split(), sys.argv[3].split()
order = ["acquire", "window", "classify", "fsm", "control", "inject", "record", "robot"]
lines = ["| rate (Hz) | channels | " + " | ".join(order)
         + " | **total** | samples, gaps / missing | event processing p50 | reaction p50 / p99 | stall baseline | status |",
         "|" + "---|" * (len(order) + 8)]
for r in rates:
    for c in channels:
        d = os.path.join(out, f"{r}_{c}")
        try:
            s = json.load(open(os.path.join(d, "summary.json")))
            status = int(open(os.path.join(d, "status")).read().strip())
        except (OSError, ValueError):
            lines.append(f"| {r} | {c} | " + " | ".join("—" for _ in order) + " | — | — | — | — | — | no summary |")
            continue
        rec = s.get("recording") or {}
        cpu = {k: v["cpu_percent"] for k, v in s["stages"].items()}
        f = lambda v, spec: "—" if v is None else format(v, spec)
        verdict = "pass" if status == 0 else "; ".join(s.get("failures") or ["failed"])
        lines.append(
            f"| {r} | {c} | " + " | ".join(f(cpu.get(k), ".1f") for k in order)
            + f" | **{s['cpu_percent_total']:.1f}** | {f(rec.get('samples'), ',')}, "
            f"{f(rec.get('gaps'), 'd')} / {f(rec.get('missing_samples'), 'd')} | "
            f"{f(rec.get('event_processing_us_p50'), '.1f')} µs | "
            f"{f(rec.get('reaction_ms_p50'), '.2f')} / {f(rec.get('reaction_ms_p99'), '.2f')} ms | "
            f"{100 * (rec.get('stalled_fraction') or 0):.2f} %, max {f(rec.get('max_stall_ms'), '.1f')} ms | {verdict} |")
text = "\n".join(lines)
open(os.path.join(out, "table.md"), "w").write(text + "\n")
print(text)
PY
