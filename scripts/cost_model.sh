#!/usr/bin/env bash
# The hot path's cost model (issue 22): the closed loop soaked at several sample
# rates and block sizes, every stage's CPU measured in each run, and, per rate, each
# stage's CPU split by least squares into a cost per block and the rest (samples and
# fixed work: health, timers, the robot's own rate).
#
#   scripts/cost_model.sh [OUT_DIR] [SECONDS]
#       defaults: /tmp/hybrot-cost-model 60
#   RATES="10000 20000 40000"   sample rates (Hz) to run (default: these three)
#   EVERY="1 2 4"               acquire.publish_every values: samples per block
#   CONFIG=config/sim.toml      the configuration each variant is cut from
#
# Each run is `scripts/soak.sh --duration SECONDS --config VARIANT` where VARIANT is
# CONFIG with `sample_rate_hz` and `publish_every` replaced and `acquire.publish` set
# to "every-block" (on demand, block sizes follow the signal, not publish_every;
# docs/performance.md, "On demand") (OUT_DIR/R_P.toml); its
# output is in OUT_DIR/R_P/. A run that loses samples or fails is kept in the table
# with its status and left out of the fit. Writes OUT_DIR/table.md (also printed)
# and OUT_DIR/runs.csv. Needs target/release (cargo build --release --workspace),
# python3 with numpy, and root for the configuration's real-time settings.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"
out="${1:-/tmp/hybrot-cost-model}"
secs="${2:-60}"
rates="${RATES:-10000 20000 40000}"
every="${EVERY:-1 2 4}"
config="${CONFIG:-$root/config/sim.toml}"
mkdir -p "$out"

for key in sample_rate_hz publish_every; do
    if ! grep -q "^$key = " "$config"; then
        echo "cost_model: $config has no \`$key = \` line to replace" >&2
        exit 2
    fi
done

for r in $rates; do
    for p in $every; do
        name="${r}_${p}"
        sed -e "s/^sample_rate_hz = .*/sample_rate_hz = $r/" \
            -e "s/^publish_every = .*/publish_every = $p/" \
            -e 's/^publish = .*/publish = "every-block"/' "$config" > "$out/$name.toml"
        echo "== $r Hz, $p samples per block ($secs s)"
        status=0
        "$here/soak.sh" --duration "$secs" --config "$out/$name.toml" --out "$out/$name" \
            > "$out/$name.log" 2>&1 || status=$?
        echo "$status" > "$out/$name/status"
        tail -3 "$out/$name.log"
    done
done

python3 - "$out" "$rates" "$every" <<'EOF'
import csv, json, os, sys
import numpy as np

out, rates, every = sys.argv[1], sys.argv[2].split(), sys.argv[3].split()
stage_order = ["acquire", "window", "classify", "fsm", "control", "inject", "record", "robot"]
runs = []
for r in rates:
    for p in every:
        d = os.path.join(out, f"{r}_{p}")
        try:
            s = json.load(open(os.path.join(d, "summary.json")))
            status = int(open(os.path.join(d, "status")).read().strip())
        except (OSError, ValueError):
            runs.append({"rate": int(r), "every": int(p), "status": "no summary"})
            continue
        rec = s.get("recording") or {}
        runs.append({
            "rate": int(r), "every": int(p),
            "status": "pass" if status == 0 else "; ".join(s.get("failures") or ["failed"]),
            "cpu": {k: v["cpu_percent"] for k, v in s["stages"].items()},
            "total": s["cpu_percent_total"],
            "event_us_p50": rec.get("event_processing_us_p50"),
            "reaction_p50": rec.get("reaction_ms_p50"),
            "reaction_p99": rec.get("reaction_ms_p99"),
            "stalled": rec.get("stalled_fraction"),
            "max_stall_ms": rec.get("max_stall_ms"),
            "missed": rec.get("missed_deadlines"),
        })
stages = [s for s in stage_order if any(s in r.get("cpu", {}) for r in runs)]
fmt = lambda v, f: "—" if v is None else format(v, f)

lines = ["Measured runs (% of one core per stage; event processing and reaction from the recording):", ""]
lines.append("| rate | samples per block | " + " | ".join(stages)
             + " | total | event processing p50 µs | reaction p50 / p99 ms | stall baseline | missed deadlines | status |")
lines.append("|---" * (len(stages) + 8) + "|")
for r in runs:
    if "cpu" not in r:
        lines.append(f"| {r['rate']} | {r['every']} | " + " | ".join("—" for _ in stages)
                     + f" | — | — | — | — | — | {r['status']} |")
        continue
    lines.append(
        f"| {r['rate']} | {r['every']} | "
        + " | ".join(fmt(r["cpu"].get(s), ".1f") for s in stages)
        + f" | **{r['total']:.1f}** | {fmt(r['event_us_p50'], '.1f')} | "
        f"{fmt(r['reaction_p50'], '.2f')} / {fmt(r['reaction_p99'], '.2f')} | "
        f"{fmt((r['stalled'] or 0) * 100, '.2f')} %, max {fmt(r['max_stall_ms'], '.1f')} ms | "
        f"{fmt(r['missed'], 'd')} | {r['status']} |")

# Per rate, over its passing block sizes: CPU fraction = alpha + b x blocks/s. b is
# what one block costs a stage (its wake-up and the per-block work); alpha is what
# the samples and the fixed work (health, timers, the robot's rate) cost at that
# rate. A fit across rates would also split alpha into per-sample and fixed parts,
# but only where no core is saturated: a stage that cannot get more CPU makes the
# model wrong, so each rate is fitted alone and its largest residual shown.
lines += ["", "Per rate, over its passing runs: CPU fraction = α + b × blocks/s per stage"
          " (least squares; residual: the largest |measured − fitted|, % of one core):", ""]
lines.append("| rate | stage | b: CPU µs per block | α: % of one core at no blocks | largest residual, % | runs |")
lines.append("|---|---|---|---|---|---|")
for rate in sorted({r["rate"] for r in runs}):
    fit = [r for r in runs if r["rate"] == rate and r.get("status") == "pass"]
    if len({r["every"] for r in fit}) < 2:
        lines.append(f"| {rate} | (fewer than two passing block sizes: no fit) | | | | {len(fit)} |")
        continue
    x = np.array([[1.0, r["rate"] / r["every"]] for r in fit])
    for s in stages + ["total"]:
        y = np.array([(r["total"] if s == "total" else r["cpu"].get(s, 0.0)) / 100.0 for r in fit])
        coef, *_ = np.linalg.lstsq(x, y, rcond=None)
        resid = np.max(np.abs(x @ coef - y)) * 100
        name = "**all**" if s == "total" else s
        lines.append(f"| {rate} | {name} | {coef[1] * 1e6:.2f} | {coef[0] * 100:.1f} | {resid:.1f} | {len(fit)} |")

text = "\n".join(lines) + "\n"
open(os.path.join(out, "table.md"), "w").write(text)
with open(os.path.join(out, "runs.csv"), "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["rate_hz", "samples_per_block", *stages, "total", "event_processing_us_p50",
                "reaction_ms_p50", "reaction_ms_p99", "stalled_fraction", "missed_deadlines", "status"])
    for r in runs:
        c = r.get("cpu", {})
        w.writerow([r["rate"], r["every"], *[c.get(s) for s in stages], r.get("total"),
                    r.get("event_us_p50"), r.get("reaction_p50"), r.get("reaction_p99"),
                    r.get("stalled"), r.get("missed"), r["status"]])
print(text, end="")
EOF
