#!/usr/bin/env bash
# Checks the units of config/systemd/ as installed: runs scripts/install-systemd.sh
# into a temporary root and `systemd-analyze verify --root` on every unit there, so
# the ExecStart binaries are the installed ones. Fails on any complaint, warnings
# included (verify exits 0 on an unknown key or an unparsable value, which would
# otherwise pass a typo), and on an After= naming a Hybrot unit that does not exist.
#
# Needs the release binaries (cargo build --release --workspace) and systemd-analyze
# (Debian: the systemd package). systemd need not be running: verify reads files only.
set -euo pipefail

repo="$(cd "$(dirname "$0")/.." && pwd)"
command -v systemd-analyze >/dev/null || {
    echo "verify-systemd.sh: systemd-analyze not found (apt-get install systemd)" >&2
    exit 2
}

root="$(mktemp -d)"
trap 'rm -rf "$root"' EXIT
"$repo/scripts/install-systemd.sh" --root "$root" >/dev/null

# verify loads the units the ones under test depend on (sysinit.target, ...) from
# the same root: give it the host's.
for dir in /usr/lib/systemd/system /lib/systemd/system; do
    if [ -d "$dir" ]; then
        mkdir -p "$root/usr/lib/systemd"
        cp -a "$dir" "$root/usr/lib/systemd/"
        break
    fi
done

units_dir="$root/etc/systemd/system"
mapfile -t units < <(find "$units_dir" -maxdepth 1 -name 'hybrot*' -type f | sort)
expected=$(find "$repo/config/systemd" -maxdepth 1 -type f \( -name '*.service' -o -name '*.target' \) | wc -l)
if [ "${#units[@]}" -ne "$expected" ] || [ "$expected" -eq 0 ]; then
    echo "verify-systemd.sh: installed ${#units[@]} units, config/systemd has $expected" >&2
    exit 1
fi

status=0
# Not from $root: verify resolves the paths it is given inside --root.
out=$(cd / && systemd-analyze verify --root="$root" "${units[@]}" 2>&1) || status=$?
if [ "$status" -ne 0 ] || [ -n "$out" ]; then
    echo "verify-systemd.sh: systemd-analyze verify failed (exit $status):" >&2
    echo "$out" >&2
    exit 1
fi

for u in "${units[@]}"; do
    for dep in $(sed -n 's/^\(After\|Wants\|PartOf\)=//p' "$u"); do
        case "$dep" in
            hybrot*) [ -f "$units_dir/$dep" ] || {
                echo "verify-systemd.sh: $(basename "$u") names $dep, which is not installed" >&2
                exit 1
            } ;;
        esac
    done
done

echo "verify-systemd.sh: ${#units[@]} units verified"
