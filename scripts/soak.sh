#!/usr/bin/env bash
# Soak test: the closed loop for a long run, checked for lost samples and for
# memory that keeps growing, with the CPU of every stage reported.
#
#   scripts/soak.sh [--duration SECS] [--load N] [--out DIR] [--config FILE]
#
# --duration  run length (default 3600 s: 1 h at the config's rate, 10 kHz in sim.toml)
# --load N    N busy loops (one process each) run beside the pipeline for the whole run
# --out DIR   samples.csv, summary.json, summary.txt, soak.mcap, hybrot-up.log
#             (default /tmp/hybrot-soak)
# --config    pipeline configuration (default config/sim.toml)
#
# Exit status: 0 pass; 1 a sample lost (gaps, drops, ring overflows) or a
# stage's private resident memory (RssAnon + RssFile; shared memory is
# reported, not judged) grew >= 1 MB after warm-up (20 % of the run or 60 s,
# whichever is shorter; the recorder after its first segment closed, when one
# did: its MCAP writer holds each chunk's index until the segment ends, so it
# grows through the first segment by design); 2 the run itself failed. Needs python3; the
# drop counters come from the recording through python's `mcap` package
# (without it, from hybrot up's last status line).
# Binaries: target/release (override with HYBROT_BIN_DIR), built beforehand.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"
duration=3600
load=0
out=/tmp/hybrot-soak
config="$root/config/sim.toml"

usage() { sed -n '2,21p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit "${1:-0}"; }
while [ $# -gt 0 ]; do
    case "$1" in
        --duration) duration="${2:?--duration needs seconds}"; shift 2 ;;
        --load) load="${2:?--load needs a count}"; shift 2 ;;
        --out) out="${2:?--out needs a directory}"; shift 2 ;;
        --config) config="${2:?--config needs a file}"; shift 2 ;;
        -h|--help) usage 0 ;;
        *) echo "soak: unknown argument $1" >&2; usage 2 ;;
    esac
done
case "$duration" in ''|*[!0-9.]*) echo "soak: --duration must be seconds" >&2; exit 2 ;; esac
case "$load" in ''|*[!0-9]*) echo "soak: --load must be a count" >&2; exit 2 ;; esac

bin_dir="${HYBROT_BIN_DIR:-$root/target/release}"
hybrot="$bin_dir/hybrot"
if [ ! -x "$hybrot" ]; then
    echo "soak: $hybrot not found: cargo build --release --workspace first" >&2
    exit 2
fi
mkdir -p "$out"

loads=()
stop_load() {
    for pid in "${loads[@]}"; do kill "$pid" 2>/dev/null || true; done
    for pid in "${loads[@]}"; do wait "$pid" 2>/dev/null || true; done
}
trap stop_load EXIT
for _ in $(seq 1 "$load"); do
    # Plain busy loops at normal priority: what a careless lab job does.
    bash -c 'while :; do :; done' &
    loads+=("$!")
done

# `cd` so that relative paths inside the config resolve as for `hybrot up`.
cd "$root"
python3 "$here/soak.py" --hybrot "$hybrot" --duration "$duration" --config "$config" \
    --out "$out" --load "$load"
