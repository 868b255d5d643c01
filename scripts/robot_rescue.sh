#!/usr/bin/env bash
# Robot-driven injection in the closed loop (docs/robot.md, "Robot-driven
# injection"): `hybrot up` with the simulated robot on, N minutes with
# control.policy = "none" and N minutes with "robot-rescue" (a hyperpolarising
# pulse into PD whenever the real-label robot's hip angle passes the threshold),
# on a card whose rhythm responds to current; prints each run's falls per robot
# from the recording's /robot/state, and the rescue pulses from /inject/output.
#
#   cargo build --release --workspace && scripts/robot_rescue.sh [OUT_DIR] [MINUTES] [CONFIG]
#
# CONFIG: config/sim.toml (default; the synthetic card, current_gain_s_per_na) or
# config/model.toml (the virtual preparation). Its [control.burst_triggered]
# section is dropped, its commented [control.robot_rescue] switched on for the
# rescue run (keys as documented there, THRESHOLD_DEG / CURRENT_NA / DURATION_MS /
# REFRACTORY_MS override them), and [robot] kind = "sim" is required.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-/tmp/hybrot-robot-rescue}
minutes=${2:-5}
config=${3:-config/sim.toml}
secs=$(python3 -c "print(round(float('$minutes') * 60))")
h=$PWD/target/release/hybrot
mkdir -p "$out"
grep -q '^kind = "sim"$' "$config" || {
  echo "$config has no [robot] kind = \"sim\": the simulated robot must be on" >&2
  exit 2
}
for policy in none robot-rescue; do
  cfg="$out/$policy.toml"
  python3 - "$config" "$cfg" "$policy" <<'PY'
import os, re, sys
src, dst, policy = sys.argv[1:]
text = open(src).read()
# Drop the burst-triggered section (a policy section for another policy is an
# error): from its header to the next section or commented section header.
text = re.sub(r"\n\[control\.burst_triggered\]\n.*?(?=\n(# )?\[)", "\n", text, flags=re.S)
text, n = re.subn(r'(?m)^policy = "[a-z-]+"$', f'policy = "{policy}"', text, count=1)
assert n == 1, "no control.policy line"
if policy == "robot-rescue":
    text, n = re.subn(r"(?m)^# \[control\.robot_rescue\]$", "[control.robot_rescue]", text)
    assert n == 1, "no commented [control.robot_rescue] section"
    for key in ["threshold_deg", "current_na", "duration_ms", "refractory_ms"]:
        value = os.environ.get(key.upper())
        pattern = rf"(?m)^# {key} = (\S+)$"
        repl = f"{key} = {value}" if value else rf"{key} = \1"
        # The first commented line after the section header is its key.
        head, sep, tail = text.partition("[control.robot_rescue]\n")
        tail, n = re.subn(pattern, repl, tail, count=1)
        assert n == 1, f"no commented {key} in [control.robot_rescue]"
        text = head + sep + tail
open(dst, "w").write(text)
PY
  echo "$policy: hybrot up --config $cfg --duration $secs" >&2
  HYBROT_IPC_PREFIX="rescue$$_${policy//-/}_" \
    "$h" up --config "$cfg" --duration "$secs" --record "$out/$policy.mcap" --force \
    > "$out/up_$policy.txt" 2>&1
done
python3 - "$out" "$secs" <<'PY'
import json, sys
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

cdr = DecoderFactory()
decoders = {}

def decode(schema, channel, data):
    # /robot/state is CDR (ros2msg schema), /inject/output JSON; older files
    # hold /robot/state as JSON too.
    if channel.message_encoding == "json":
        return json.loads(data)
    if channel.id not in decoders:
        decoders[channel.id] = cdr.decoder_for("cdr", schema)
    m = decoders[channel.id](data)
    return {k: getattr(m, k) for k in m.__slots__}
out, secs = sys.argv[1], float(sys.argv[2])
print(f"{secs:.0f} s per run; falls = increments of /robot/state's `falls` counter")
print("| policy | robot (rotation) | states | falls | falls per minute | longest walk (m) | largest tilt (deg) | rescue pulses |")
print("|---|---|---|---|---|---|---|---|")
for policy in ["none", "robot-rescue"]:
    path = f"{out}/{policy}.mcap"
    robots, pulses = {}, 0
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(
            topics=["/robot/state", "/inject/output"]
        ):
            m = decode(schema, channel, message.data)
            if channel.topic == "/inject/output":
                if m.get("reason") == "command" and m.get("current_na"):
                    pulses += 1
                continue
            r = robots.setdefault(
                str(m.get("rotation")), {"n": 0, "falls": 0, "last": None, "walk": 0.0, "tilt": 0.0}
            )
            r["n"] += 1
            falls = int(m.get("falls") or 0)
            # A restarted robot stage counts from 0 again.
            if r["last"] is not None and falls > r["last"]:
                r["falls"] += falls - r["last"]
            elif r["last"] is None:
                r["falls"] += falls
            r["last"] = falls
            r["walk"] = max(r["walk"], float(m.get("distance_m") or 0.0))
            if not m.get("fallen"):
                r["tilt"] = max(r["tilt"], abs(float(m.get("gyro_rad") or 0.0)) * 57.29577951308232)
    for rotation, r in sorted(robots.items()):
        print(
            f"| {policy} | {rotation} | {r['n']} | {r['falls']} | {r['falls'] * 60 / secs:.2f} "
            f"| {r['walk']:.2f} | {r['tilt']:.1f} | {pulses} |"
        )
PY
