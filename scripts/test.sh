#!/usr/bin/env bash
# The project's tests, as the README gives them and CI runs them: every test of the
# workspace, once, with the ignored ones (`#[ignore = "needs …"]`) included.
#
#   scripts/test.sh                  build, then run every test
#   scripts/test.sh --lints          the same, and clippy (-D warnings) and rustdoc
#                                    (-D warnings) beside the integration tests
#   scripts/test.sh --soak SECS      the same, and then scripts/soak.sh --duration SECS
#                                    (output in $SOAK_OUT, default /tmp/soak) in the
#                                    integration tests' lane, while the lanes beside
#                                    them finish (CI's soak, issue 8)
#
# Why lanes: the integration tests (tests/tests/it) run the real pipelines in real
# time, and must run one at a time (config/sim.toml and model.toml pin the hot stages
# to CPU 1, where two pipelines would compete). They keep CPU 1 about half busy and
# leave CPU 0 nearly idle for the seven minutes they take. Beside them, at the lowest
# priority (nice 19, so a pipeline's stages take the CPU whenever they want it), run
# the unit tests, the other test binaries and the doctests, on CPU 0 only, and, with
# --lints, clippy and rustdoc in a target dir of their own, on whichever CPU has room.
# Only the integration tests' binary is built before they start; the lane beside them
# builds the other test binaries itself (at nice 19, on whichever CPU has room), so
# that build is not on the path that decides how long the whole takes.
# The plain cargo equivalent, one lane, is in the README.
set -euo pipefail
cd "$(dirname "$0")/.."

usage() { echo "usage: scripts/test.sh [--lints] [--soak SECONDS]" >&2; exit 2; }
lints=false
soak_secs=
while [ $# -gt 0 ]; do
    case "$1" in
        --lints) lints=true; shift ;;
        --soak)
            soak_secs="${2:-}"
            case "$soak_secs" in ''|*[!0-9]*) usage ;; esac
            shift 2 ;;
        *) usage ;;
    esac
done

# Returns the command's own status: called as `step ... || status=$?`, bash turns
# `set -e` off inside, and a plain function would return the echo's 0 instead.
step() {
    local start=$SECONDS status=0
    "$@" || status=$?
    echo "test step: $((SECONDS - start)) s: $*"
    return "$status"
}

# The integration tests run the release binaries, so they are built first. Examples
# are not built here (clippy --all-targets checks that they compile).
step cargo build --release --workspace --locked
# The integration tests' binary only, run directly below: a `cargo test` here would
# wait for the build lock that the lane beside holds while it builds.
it_bin=$(step cargo test --release --workspace --locked --no-run --test it \
    --message-format=json-render-diagnostics | python3 -c '
import json, sys
for line in sys.stdin:
    try:
        m = json.loads(line)
    except ValueError:
        print(line, end="", file=sys.stderr)
        continue
    if m.get("reason") == "compiler-artifact" and m.get("executable") \
            and m["target"]["name"] == "it" and m["profile"]["test"]:
        print(m["executable"])
')
if [ ! -x "$it_bin" ]; then
    echo "scripts/test.sh: the integration tests' binary was not built" >&2
    exit 1
fi

# Every test target but the integration tests' `it`, named from the manifests, so a
# new test file is never left out; and the binaries whose manifest leaves them
# tested (the stage binaries say `test = false`, an explicit --bins would build
# them anyway).
other_tests=$(cargo metadata --no-deps --format-version 1 --locked | python3 -c '
import json, sys
for p in json.load(sys.stdin)["packages"]:
    for t in p["targets"]:
        if "test" in t["kind"] and t["name"] != "it":
            print("--test", t["name"])
        if "bin" in t["kind"] and t["test"]:
            print("--bin", t["name"])
')
# A binary left untested must hold no test (it would never run): its main.rs and
# the modules main.rs declares.
untested_with_tests=$(cargo metadata --no-deps --format-version 1 --locked | python3 -c '
import json, os, re, sys
for p in json.load(sys.stdin)["packages"]:
    for t in p["targets"]:
        if "bin" not in t["kind"] or t["test"]:
            continue
        main = t["src_path"]
        files = [main]
        for m in re.findall(r"^\s*(?:pub\s+)?mod\s+(\w+)\s*;", open(main).read(), re.M):
            d = os.path.dirname(main)
            files += [f for f in (os.path.join(d, m + ".rs"), os.path.join(d, m, "mod.rs"))
                      if os.path.exists(f)]
        for f in files:
            if re.search(r"#\[(cfg\()?test\b", open(f).read()):
                print(f)
')
if [ -n "$untested_with_tests" ]; then
    echo "scripts/test.sh: tests in a binary its manifest leaves untested (test = false):" \
        "$untested_with_tests" >&2
    exit 1
fi

# Beside the integration tests, at the lowest priority: the other test binaries
# built on whichever CPU has room, then run on CPU 0 only (the integration tests'
# recorders are the only hot-path work there); the lints on whichever CPU has room
# (they are pure CPU work and take a few minutes).
lowest_priority() {
    renice -n 19 -p "$BASHPID" >/dev/null
    if [ -n "${1:-}" ]; then
        taskset -p -c "$1" "$BASHPID" >/dev/null
    fi
}
units() {
    lowest_priority
    # shellcheck disable=SC2086 # other_tests is a list of words
    step cargo test --release --workspace --locked --no-run --lib $other_tests
    taskset -p -c 0 "$BASHPID" >/dev/null
    # shellcheck disable=SC2086
    step cargo test --release --workspace --locked --lib $other_tests \
        -- --include-ignored --test-threads=1
    step cargo test --release --workspace --locked --doc -- --include-ignored
}
lints() {
    lowest_priority
    step env CARGO_TARGET_DIR=target/lint cargo clippy --workspace --all-targets \
        --locked -- -D warnings
    step env CARGO_TARGET_DIR=target/lint RUSTDOCFLAGS="-D warnings" \
        cargo doc --workspace --no-deps --locked
}
units_log=$(mktemp)
lints_log=$(mktemp)
(units) > "$units_log" 2>&1 &
units_pid=$!
lints_pid=
if $lints; then
    (lints) > "$lints_log" 2>&1 &
    lints_pid=$!
fi

# As `cargo test` runs it: from its package's folder.
it_status=0
(cd tests && step "$it_bin" --include-ignored --test-threads=1) || it_status=$?

soak_status=0
if [ -n "$soak_secs" ]; then
    step scripts/soak.sh --duration "$soak_secs" --out "${SOAK_OUT:-/tmp/soak}" \
        || soak_status=$?
fi

units_status=0
wait "$units_pid" || units_status=$?
echo "---- beside the integration tests: unit tests, other test binaries, doctests ----"
cat "$units_log"
lints_status=0
if [ -n "$lints_pid" ]; then
    wait "$lints_pid" || lints_status=$?
    echo "---- beside the integration tests: clippy, rustdoc ----"
    cat "$lints_log"
fi
rm -f "$units_log" "$lints_log"

if [ "$it_status" -ne 0 ] || [ "$units_status" -ne 0 ] || [ "$lints_status" -ne 0 ] \
        || [ "$soak_status" -ne 0 ]; then
    echo "scripts/test.sh: FAILED (exit status: integration tests $it_status, other tests $units_status, lints $lints_status, soak $soak_status)" >&2
    exit 1
fi
echo "scripts/test.sh: every test passed"
