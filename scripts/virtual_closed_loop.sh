#!/usr/bin/env bash
# The closed loop's effect on the virtual preparation (docs/virtual-preparation.md):
# `hybrot up` on config/model.toml with the burst-triggered policy (one 100 ms
# pulse into PD at each detected PD onset) at 0 nA (the control: the same
# pipeline, no current) and at several hyperpolarising currents; each run's rhythm is read off the model's ground truth with
# `hybrot invariants`, and its pulses off /inject/output.
#
#   cargo build --release --workspace && scripts/virtual_closed_loop.sh [OUT_DIR] [SECONDS]
#
# DELAY_MS and DURATION_MS (environment) set the pulse's delay after the onset and
# its length (defaults 0 and 100, config/model.toml's).
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-/tmp/hybrot-closed-loop}
secs=${2:-90}
delay=${DELAY_MS:-0.0}
duration=${DURATION_MS:-100.0}
h=$PWD/target/release/hybrot
mkdir -p "$out"
echo "pulse: $duration ms, $delay ms after each detected PD onset"
echo "| current (nA) | pulses | period (s) | PD burst (s, mean) | LP → PY → PD |"
echo "|---|---|---|---|---|"
for v in ${CURRENTS:-0 -0.01 -0.03 -0.1}; do
  cfg="$out/model_$v.toml"
  cp config/model.toml "$cfg"
  sed -i "s/^current_na = -0.01$/current_na = $v/" "$cfg"
  grep -q "^current_na = $v$" "$cfg"
  grep -q '^policy = "burst-triggered"$' "$cfg"
  sed -i "s/^delay_ms = 0.0$/delay_ms = $delay/; s/^duration_ms = 100.0$/duration_ms = $duration/" "$cfg"
  grep -q "^delay_ms = $delay$" "$cfg" && grep -q "^duration_ms = $duration$" "$cfg"
  HYBROT_IPC_PREFIX="closedloop$$_${v//[-.]/}_" \
    "$h" up --config "$cfg" --duration "$secs" --record "$out/run_$v.mcap" --force \
    > "$out/up_$v.txt" 2>&1
  "$h" invariants "$out/run_$v.mcap" > "$out/invariants_$v.txt"
  python3 - "$v" "$out/run_$v.mcap" "$out/invariants_$v.txt" <<'PY'
import json, sys
from mcap.reader import make_reader
v, path, inv = sys.argv[1:]
pulses = 0
with open(path, "rb") as f:
    for _, channel, message in make_reader(f).iter_messages(topics=["/inject/output"]):
        m = json.loads(message.data)
        if m.get("reason") == "command":
            pulses += 1
text = open(inv).read()
period = next((l for l in text.splitlines() if l.startswith("period:")), "period: -")
order = next((l for l in text.splitlines() if l.startswith("order")), "order: -")
pd = next((l for l in text.splitlines() if l.startswith("PD burst")), "PD burst -")
print(f"| {v} | {pulses} | {period[8:]} | {pd.split()[3] if len(pd.split()) > 3 else '-'} | {order.split(': ')[-1]} |")
PY
done | tee "$out/table.md"
