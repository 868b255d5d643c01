#!/usr/bin/env bash
# Installs Hybrot as systemd services: the release binaries, the configuration, the
# units of config/systemd/ (docs/operations.md).
#
#   scripts/install-systemd.sh [--root DIR] [--prefix /usr/local] [--config FILE]
#
# --root DIR   install under DIR instead of / (a staging tree or a test): nothing
#              outside DIR is touched, no user is created, systemd is not told.
# --prefix P   where the binaries go (P/bin) and what the units' ExecStart name
#              (default /usr/local).
# --config F   the pipeline configuration to install as /etc/hybrot/lab.toml
#              (default config/lab.toml). An existing lab.toml is kept; the new
#              one is written beside it as lab.toml.new.
#
# The binaries come from ${CARGO_TARGET_DIR:-target}/release: build them first
# (cargo build --release --workspace).
set -euo pipefail

repo="$(cd "$(dirname "$0")/.." && pwd)"
root=""
prefix="/usr/local"
config="$repo/config/lab.toml"

usage() {
    # The comment block at the top of this file.
    awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"
    exit "${1:-0}"
}

while [ $# -gt 0 ]; do
    case "$1" in
        --root) root="${2:?--root needs a directory}"; shift 2 ;;
        --root=*) root="${1#*=}"; shift ;;
        --prefix) prefix="${2:?--prefix needs a path}"; shift 2 ;;
        --prefix=*) prefix="${1#*=}"; shift ;;
        --config) config="${2:?--config needs a file}"; shift 2 ;;
        --config=*) config="${1#*=}"; shift ;;
        -h|--help) usage 0 ;;
        *) echo "install-systemd.sh: unknown argument $1" >&2; usage 2 >&2 ;;
    esac
done

# The prefix is pasted into the units' ExecStart lines: absolute, and nothing
# that sed or systemd's command-line parsing would read differently.
case "$prefix" in
    /*) ;;
    *) echo "install-systemd.sh: --prefix must be an absolute path, got $prefix" >&2; exit 2 ;;
esac
if ! [[ "$prefix" =~ ^[A-Za-z0-9_./-]+$ ]]; then
    echo "install-systemd.sh: --prefix may only hold [A-Za-z0-9_./-], got $prefix" >&2
    exit 2
fi
prefix="${prefix%/}"
if [ -n "$root" ]; then
    mkdir -p "$root"
    root="$(cd "$root" && pwd)"
    [ "$root" != "/" ] || root=""
fi
[ -f "$config" ] || { echo "install-systemd.sh: no config file $config" >&2; exit 2; }

live=0
if [ -z "$root" ]; then
    live=1
    if [ "$(id -u)" -ne 0 ]; then
        echo "install-systemd.sh: installing into the live system needs root (or use --root DIR)" >&2
        exit 1
    fi
fi

target_dir="${CARGO_TARGET_DIR:-$repo/target}"
bin_src="$target_dir/release"
binaries=(hybrot hybrot-acquire hybrot-window hybrot-classify hybrot-fsm hybrot-control hybrot-inject hybrot-record)
for b in "${binaries[@]}"; do
    if [ ! -x "$bin_src/$b" ]; then
        echo "install-systemd.sh: $bin_src/$b is missing: run cargo build --release --workspace first" >&2
        exit 1
    fi
done

say() { echo "  $*"; }
echo "Installing Hybrot into ${root:-/} (prefix $prefix)"

bindir="$root$prefix/bin"
install -d -m 0755 "$bindir"
for b in "${binaries[@]}"; do
    install -m 0755 "$bin_src/$b" "$bindir/$b"
done
say "binaries -> $bindir"

etc="$root/etc/hybrot"
install -d -m 0755 "$etc"
if [ -e "$etc/lab.toml" ] && ! cmp -s "$config" "$etc/lab.toml"; then
    install -m 0644 "$config" "$etc/lab.toml.new"
    say "config   -> $etc/lab.toml.new (the existing lab.toml is kept: compare and merge)"
else
    install -m 0644 "$config" "$etc/lab.toml"
    say "config   -> $etc/lab.toml"
fi

units="$root/etc/systemd/system"
install -d -m 0755 "$units"
for u in "$repo"/config/systemd/*.service "$repo"/config/systemd/*.target; do
    # The units name /usr/local; point them at the prefix actually used.
    sed "s|/usr/local/|$prefix/|g" "$u" >"$units/$(basename "$u").tmp"
    chmod 0644 "$units/$(basename "$u").tmp"
    mv "$units/$(basename "$u").tmp" "$units/$(basename "$u")"
done
say "units    -> $units"

docdir="$root$prefix/share/doc/hybrot"
install -d -m 0755 "$docdir"
install -m 0644 "$repo/docs/operations.md" "$docdir/operations.md"
say "docs     -> $docdir"

state="$root/var/lib/hybrot"
install -d -m 0750 "$state"
say "state    -> $state (recordings)"

if [ "$live" -eq 1 ]; then
    if ! id -u hybrot >/dev/null 2>&1; then
        useradd --system --home-dir /var/lib/hybrot --no-create-home \
            --shell /usr/sbin/nologin hybrot
        say "user     -> hybrot (system user the stages run as)"
    fi
    chown hybrot:hybrot "$state"
    cat <<EOF

Next:
  - give the hybrot user access to the board (e.g. a udev rule for /dev/comedi*)
  - systemctl daemon-reload
  - systemctl enable --now hybrot.target
  - journalctl -u 'hybrot-*' -f
EOF
else
    cat <<EOF

Installed under $root only; the live system was not touched. On the target machine:
  - create the system user: useradd --system --home-dir /var/lib/hybrot --shell /usr/sbin/nologin hybrot
  - chown hybrot:hybrot /var/lib/hybrot, and give it access to /dev/comedi*
  - systemctl daemon-reload
  - systemctl enable --now hybrot.target
Check the units here with:
  systemd-analyze verify --root=$root $units/hybrot-*.service $units/hybrot.target
EOF
fi
