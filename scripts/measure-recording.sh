#!/usr/bin/env bash
# Measures a closed-loop run's recording: the recorder's CPU (from /proc, just before the
# end) and the file size per hour. Runs under its own IPC prefix, so it can run beside
# other pipelines. Usage: scripts/measure-recording.sh BIN_DIR OUT.mcap SECONDS [CONFIG]
set -u
bin=$1; out=$2; dur=$3; cfg=${4:-config/sim.toml}
export HYBROT_IPC_PREFIX=fmt$$x
rm -f "$out"
"$bin/hybrot" up --config "$cfg" --duration "$dur" --record "$out" > "$out.log" 2>&1 &
up=$!
sleep $((dur - 3))
rec=$(pgrep -P $up -f hybrot-record | head -1)
if [ -n "$rec" ]; then
  read -r -a st < /proc/$rec/stat
  tck=$(getconf CLK_TCK)
  boot_ticks=${st[21]}
  up_s=$(awk '{print $1}' /proc/uptime)
  cpu=$(( ${st[13]} + ${st[14]} ))
  python3 - "$cpu" "$tck" "$boot_ticks" "$up_s" <<PY
import sys
cpu,tck,start,up=map(float,sys.argv[1:])
el=up-start/tck
print(f"recorder cpu {cpu/tck:.2f}s over {el:.1f}s = {100*cpu/tck/el:.2f}%")
PY
fi
wait $up
echo "rc=$?"
ls -l "$out"
python3 - "$out" "$dur" <<PY
import sys,os
p,d=sys.argv[1],float(sys.argv[2])
s=os.path.getsize(p)
print(f"size {s} B over {d}s -> {s/d*3600/1e6:.1f} MB/h")
PY
