#!/usr/bin/env bash
# Wall time and peak RSS of each analysis command on one recording, measured
# with /usr/bin/time -v (docs/performance.md, "Analysis in bounded memory").
#
#   scripts/analysis_scaling.sh HYBROT REC.mcap WORKDIR MINUTES
#
# HYBROT: the hybrot binary to measure (an older build's, to compare).
# REC.mcap: a recording made by `hybrot simulate` (its samples and truth; the
# configuration recorded in it is used). WORKDIR receives the models, reports
# and logs. MINUTES: the falls experiment's --minutes (the recording's length
# to use all of it).
# Prints one tab-separated row per command: command, wall s, peak RSS MB, exit.
set -uo pipefail
hybrot=$(realpath "$1")
rec=$(realpath "$2")
work=$3
mkdir -p "$work"
work=$(realpath "$work")
minutes=$4

measure() {
    local name=$1
    shift
    local log="$work/$name.log"
    /usr/bin/time -v "$@" >"$log.out" 2>"$log"
    local rc=$?
    local wall rss
    wall=$(awk -F': ' '/Elapsed \(wall clock\)/ {n = split($2, p, ":"); s = 0; for (i = 1; i <= n; i++) s = s * 60 + p[i]; print s}' "$log")
    rss=$(awk -F': ' '/Maximum resident set size/ {printf "%.0f", $2 / 1024}' "$log")
    printf '%s\t%s\t%s\t%s\n' "$name" "$wall" "$rss" "$rc"
}

rm -f "$work/spikes.json" "$work/kmeans.json"
measure "train spikes" "$hybrot" train --from "$rec" --classifier spikes --out "$work/spikes.json"
measure "train kmeans --labels truth" "$hybrot" train --from "$rec" --classifier kmeans --labels truth --out "$work/kmeans.json"
measure "evaluate --classifier threshold" "$hybrot" evaluate "$rec" --classifier threshold
measure "evaluate --classifier spikes" "$hybrot" evaluate "$rec" --classifier spikes --model "$work/spikes.json"
measure "evaluate --classifier kmeans" "$hybrot" evaluate "$rec" --classifier kmeans --model "$work/kmeans.json"
measure "evaluate --against threshold --classifier spikes" "$hybrot" evaluate "$rec" --against threshold --classifier spikes --model "$work/spikes.json"
measure "latency" "$hybrot" latency "$rec"
measure "report" "$hybrot" report "$rec" --out "$work/report" --force
measure "invariants" "$hybrot" invariants "$rec"
measure "experiment falls --minutes $minutes" "$hybrot" experiment falls "$rec" --minutes "$minutes"
