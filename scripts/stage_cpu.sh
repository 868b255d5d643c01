#!/usr/bin/env bash
# The CPU each stage process of one hybrot command used (docs/performance.md,
# "Replay speed"): runs the command, reads /proc/<pid>/stat of every
# hybrot-<stage> process every 50 ms until the command ends, and prints each
# stage's last user and system time in seconds, then the command's `replay:` line.
#
#   scripts/stage_cpu.sh target/release/hybrot replay REC.mcap --speed max --record OUT.mcap
#
# The command's output goes to $STAGE_CPU_LOG (default /tmp/stage_cpu.out). A stage
# that ends between two reads loses its last 50 ms.
set -uo pipefail
log="${STAGE_CPU_LOG:-/tmp/stage_cpu.out}"
"$@" >"$log" 2>&1 &
main=$!
declare -A user sys
while kill -0 "$main" 2>/dev/null; do
    for pid in $(pgrep 'hybrot-'); do
        name=$(cat "/proc/$pid/comm" 2>/dev/null) || continue
        read -r u s < <(awk '{print $14, $15}' "/proc/$pid/stat" 2>/dev/null) || continue
        user[$name]=$u
        sys[$name]=$s
    done
    sleep 0.05
done
wait "$main"
rc=$?
ticks=$(getconf CLK_TCK)
for name in "${!user[@]}"; do
    awk -v n="$name" -v u="${user[$name]}" -v s="${sys[$name]}" -v t="$ticks" \
        'BEGIN { printf "%s user %.2f s, system %.2f s\n", n, u / t, s / t }'
done | sort
grep "replay:" "$log"
exit "$rc"
