#!/usr/bin/env python3
"""The soak test's sampler and judge (scripts/soak.sh starts it).

Runs `hybrot up` for the duration under its own IPC prefix, finds each stage's
pid from its stage lock (/dev/shm/<prefix>hybrot_<stage>.lock), samples
/proc/<pid>/stat (utime + stime) and /proc/<pid>/status (VmRSS, RssAnon,
RssFile, RssShmem) every few seconds into samples.csv, then reads the
recording (`hybrot latency --json`, the stages' last health reports) and
writes summary.json and summary.txt. Exit status 1 when a sample was lost
(gaps, missing samples, drops or ring overflows) or a stage's private resident
memory (RssAnon + RssFile) grew by 1 MB or more after warm-up (the recorder:
after its first segment closed, when one did); 2 when the run
itself failed. Shared memory (RssShmem) is reported beside it, not judged: it is
pages of fixed-size iceoryx2 segments, resident up to the deepest backlog so far.
"""

import argparse
import csv
import json
import os
import re
import signal
import subprocess
import sys
import time

# Every stage `hybrot up` may run; a run has those whose stage lock appears by the
# time acquisition's does (`hybrot up` starts acquisition last), e.g. the robot
# only with a `[robot]` kind other than "none".
STAGES = ["acquire", "window", "classify", "fsm", "control", "inject", "record", "robot"]
GROWTH_LIMIT_KB = 1000  # "growth < 1 MB after warm-up"
TICKS = os.sysconf("SC_CLK_TCK")


def proc_sample(pid):
    """(cpu seconds, {VmRSS, RssAnon, RssFile, RssShmem} in kB) or None if gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            rest = f.read().rsplit(")", 1)[1].split()
        cpu = (int(rest[11]) + int(rest[12])) / TICKS
        mem = {}
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key in ("VmRSS", "RssAnon", "RssFile", "RssShmem"):
                    mem[key] = int(value.split()[0])
        return cpu, mem
    except (OSError, IndexError, ValueError):
        return None


def private(row):
    """Resident memory that is the process's own: anonymous plus file-backed."""
    return (row["RssAnon"] or 0) + (row["RssFile"] or 0)


def stage_pids(prefix):
    pids = {}
    for s in STAGES:
        try:
            with open(f"/dev/shm/{prefix}hybrot_{s}.lock") as f:
                text = f.read().strip()
            if text and os.path.exists(f"/proc/{text}"):
                pids[s] = int(text)
        except (OSError, ValueError):
            pass
    return pids


def newest_segment(base):
    """The run's last segment: run.mcap, then run.1.mcap, run.2.mcap, ... (a recorder
    restarted, or `[record] segment_mb` / `segment_minutes`, starts the next)."""
    stem, ext = os.path.splitext(base)
    newest, n = base, 1
    while os.path.exists(f"{stem}.{n}{ext}"):
        newest, n = f"{stem}.{n}{ext}", n + 1
    return newest


def last_health(mcap_path):
    """The last health report of each stage in the run (its newest segment: the
    health counters count from each stage's start)."""
    mcap_path = newest_segment(mcap_path)
    try:
        from mcap.reader import make_reader
    except ImportError:
        print("soak: python mcap package missing (pip install mcap)", file=sys.stderr)
        return None
    last = {}
    try:
        with open(mcap_path, "rb") as f:
            reader = make_reader(f)
            for _schema, channel, message in reader.iter_messages(
                topics=[f"/stages/{s}/health" for s in STAGES]
            ):
                last[channel.topic.split("/")[2]] = json.loads(message.data)
    except Exception as e:  # a damaged file (a killed recorder): say so, judge by the log
        print(f"soak: reading the stages' health from {mcap_path}: {e}", file=sys.stderr)
        return None
    return last


def last_status_line(log_path):
    """The supervisor's last status counters (drops, ring overflows) from its log."""
    found = None
    with open(log_path, errors="replace") as f:
        for line in f:
            m = re.search(r"drops (\d+) \| missed deadlines (\d+) \| ring overflows (\d+)", line)
            if m:
                found = {"drops": int(m.group(1)), "ring_overflows": int(m.group(3))}
    return found


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--hybrot", required=True)
    ap.add_argument("--duration", type=float, required=True)
    ap.add_argument("--config", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--load", type=int, default=0)
    ap.add_argument("--interval", type=float, default=None)
    args = ap.parse_args()

    os.makedirs(args.out, exist_ok=True)
    record = os.path.join(args.out, "soak.mcap")
    prefix = f"soak{os.getpid()}_"
    interval = args.interval or max(1.0, min(5.0, args.duration / 60))
    # Warm-up: the first 20 % of the run or 60 s, whichever is shorter.
    warmup_s = min(0.2 * args.duration, 60.0)

    env = dict(os.environ, HYBROT_IPC_PREFIX=prefix)
    log = open(os.path.join(args.out, "hybrot-up.log"), "w")
    up = subprocess.Popen(
        [args.hybrot, "up", "--config", args.config, "--duration", str(args.duration),
         "--record", record, "--force"],
        env=env, stdout=log, stderr=subprocess.STDOUT,
    )

    def stop(signum, _frame):
        up.send_signal(signal.SIGINT)

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)

    rows = []
    pids = {}
    t0 = None
    # When the recorder first closed a segment (soak.1.mcap appeared), run time.
    segment_closed_s = None
    next_segment = os.path.join(args.out, "soak.1.mcap")
    next_at = time.monotonic()
    while up.poll() is None:
        now = time.monotonic()
        if now < next_at:
            time.sleep(min(0.2, next_at - now))
            continue
        next_at += interval
        if "acquire" not in pids:
            pids = stage_pids(prefix)
            if "acquire" not in pids:
                continue  # still starting
        if t0 is None:
            # `hybrot up` counts its duration from here (every stage up).
            t0 = now
        elif now - t0 > args.duration - interval:
            # The stop sequence has begun or is due: disconnecting ports touches
            # shared pages that the run itself never did (a step at the very end).
            continue
        if segment_closed_s is None and os.path.exists(next_segment):
            segment_closed_s = round(now - t0, 3)
        for s, pid in pids.items():
            got = proc_sample(pid)
            if got is None:
                continue
            cpu, mem = got
            rows.append({"t_s": round(now - t0, 3), "stage": s, "pid": pid,
                         "cpu_s": round(cpu, 3), **{k: mem.get(k) for k in
                                                    ("VmRSS", "RssAnon", "RssFile", "RssShmem")}})
    log.close()
    rc = up.returncode

    with open(os.path.join(args.out, "samples.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["t_s", "stage", "pid", "cpu_s", "VmRSS", "RssAnon",
                                          "RssFile", "RssShmem"])
        w.writeheader()
        w.writerows(rows)

    summary = {"duration_s": args.duration, "load": args.load, "config": args.config,
               "interval_s": interval, "warmup_s": warmup_s, "hybrot_up_rc": rc,
               "first_segment_closed_s": segment_closed_s,
               "euid": os.geteuid(), "stages": {}}
    failures = []
    if rc != 0:
        failures.append(f"hybrot up exited with {rc} (see hybrot-up.log)")
    total_cpu = 0.0
    for s in [s for s in STAGES if s in pids]:
        mine = [r for r in rows if r["stage"] == s]
        if len(mine) < 2:
            failures.append(f"{s}: fewer than two samples")
            continue
        first, last = mine[0], mine[-1]
        span = last["t_s"] - first["t_s"]
        cpu_pct = 100.0 * (last["cpu_s"] - first["cpu_s"]) / span if span > 0 else None
        # The recorder's MCAP writer holds every chunk's index until its segment
        # ends ([record] segment_minutes / segment_mb): it grows through its first
        # segment by design and is judged after that segment closed, when one did,
        # so what is judged is whether the next segments stay at that plateau.
        from_s = warmup_s
        if s == "record" and segment_closed_s is not None:
            from_s = max(warmup_s, segment_closed_s + interval)
        after = [r for r in mine if r["t_s"] >= from_s] or [last]
        warm = after[0]
        entry = {
            "cpu_percent": round(cpu_pct, 2) if cpu_pct is not None else None,
            "rss_kb_first": first["VmRSS"],
            "rss_kb_warm": warm["VmRSS"],
            "rss_kb_end": last["VmRSS"],
            "rss_kb_max_after_warmup": max(r["VmRSS"] or 0 for r in after),
            # Judged: the process's own memory (heap, stacks, mapped files). Shared
            # memory (RssShmem) is pages of fixed-size iceoryx2 segments, touched up
            # to the deepest backlog so far (a stalled recorder): bounded by the
            # segments' size, reported but not judged (docs/performance.md).
            "judged_from_s": from_s,
            "growth_kb_after_warmup": private(last) - private(warm),
            "rss_growth_kb_after_warmup": (last["VmRSS"] or 0) - (warm["VmRSS"] or 0),
            "anon_kb_warm": warm["RssAnon"], "anon_kb_end": last["RssAnon"],
            "shmem_kb_warm": warm["RssShmem"], "shmem_kb_end": last["RssShmem"],
            "file_kb_warm": warm["RssFile"], "file_kb_end": last["RssFile"],
        }
        summary["stages"][s] = entry
        total_cpu += cpu_pct or 0.0
        if entry["growth_kb_after_warmup"] >= GROWTH_LIMIT_KB:
            failures.append(f"{s}: private resident memory grew "
                            f"{entry['growth_kb_after_warmup']} kB after warm-up "
                            f"(limit {GROWTH_LIMIT_KB} kB)")
    summary["cpu_percent_total"] = round(total_cpu, 2)

    if os.path.exists(record):
        lat = subprocess.run([args.hybrot, "latency", record, "--json"], capture_output=True,
                             text=True)
        try:
            report = json.loads(lat.stdout)
        except json.JSONDecodeError:
            report = None
            failures.append(f"hybrot latency failed: {lat.stderr.strip()}")
        if report is not None:
            smp = report.get("samples", {})
            clock = report.get("sample_clock") or {}
            reaction = report.get("reaction_ms") or {}
            event = report.get("event_processing_us") or {}
            stall = report.get("stall_baseline") or {}
            summary["recording"] = {
                "samples": clock.get("samples"),
                "gaps": smp.get("gap_count"),
                "missing_samples": smp.get("missing_samples"),
                "clock_missing": clock.get("missing"),
                "clock_duplicates": clock.get("duplicates"),
                "reaction_ms_p50": reaction.get("p50"),
                "reaction_ms_p99": reaction.get("p99"),
                "reaction_n": reaction.get("count"),
                "event_processing_us_p50": event.get("p50"),
                "stalled_fraction": stall.get("stalled_fraction"),
                "max_stall_ms": stall.get("max_stall_ms"),
                "missed_deadlines": report.get("missed_deadlines"),
            }
            for key in ("gaps", "missing_samples", "clock_missing", "clock_duplicates"):
                if summary["recording"][key]:
                    failures.append(f"recording: {key} = {summary['recording'][key]}")
        health = last_health(record)
        if health is None:
            status = last_status_line(os.path.join(args.out, "hybrot-up.log"))
            if status is None:
                failures.append("no drop counters: neither the recording's health topics "
                                "nor hybrot up's status lines could be read")
            else:
                health = {"pipeline (hybrot up status line)": status}
        if health is not None:
            summary["drops"] = {s: {"drops": h.get("drops"), "ring_overflows":
                                    h.get("ring_overflows")} for s, h in health.items()}
            for s, h in health.items():
                if h.get("drops") or h.get("ring_overflows"):
                    failures.append(f"{s}: drops {h.get('drops')}, ring overflows "
                                    f"{h.get('ring_overflows')}")
    else:
        failures.append("no recording was written")
    summary["failures"] = failures

    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    lines = [f"soak: {args.duration:.0f} s, {args.load} busy loop(s), {args.config}, "
             f"euid {os.geteuid()}, samples every {interval:.1f} s, warm-up {warmup_s:.0f} s"
             + (f", first segment closed at {segment_closed_s:.0f} s (the recorder judged "
                f"from {summary['stages'].get('record', {}).get('judged_from_s', 0):.0f} s)"
                if segment_closed_s is not None else ""),
             f"{'stage':<9} {'cpu %':>7} {'rss MiB warm':>13} {'end':>7} {'rss growth kB':>14} "
             f"{'private growth kB':>18} {'anon kB warm→end':>18} {'shmem kB warm→end':>19}"]
    for s, e in summary["stages"].items():
        mib = lambda kb: f"{(kb or 0) / 1024:.1f}"
        lines.append(f"{s:<9} {e['cpu_percent'] or 0:>7.1f} {mib(e['rss_kb_warm']):>13} "
                     f"{mib(e['rss_kb_end']):>7} {e['rss_growth_kb_after_warmup']:>14} "
                     f"{e['growth_kb_after_warmup']:>18} "
                     f"{str(e['anon_kb_warm']) + '→' + str(e['anon_kb_end']):>18} "
                     f"{str(e['shmem_kb_warm']) + '→' + str(e['shmem_kb_end']):>19}")
    lines.append(f"{'total':<9} {summary['cpu_percent_total']:>7.1f}  (% of one core)")
    rec = summary.get("recording")
    if rec:
        fmt = lambda v, spec: "-" if v is None else format(v, spec)
        lines.append(
            f"samples {rec['samples']}, gaps {rec['gaps']}, missing {rec['missing_samples']}; "
            f"reaction p50 {fmt(rec['reaction_ms_p50'], '.2f')} ms, "
            f"p99 {fmt(rec['reaction_ms_p99'], '.2f')} ms (n {rec['reaction_n']}); "
            f"event processing p50 {fmt(rec['event_processing_us_p50'], '.1f')} us; "
            f"stall baseline {fmt((rec['stalled_fraction'] or 0) * 100, '.2f')} % stalled, "
            f"max {fmt(rec['max_stall_ms'], '.1f')} ms")
    lines.append("PASS" if not failures else "FAIL: " + "; ".join(failures))
    text = "\n".join(lines) + "\n"
    with open(os.path.join(args.out, "summary.txt"), "w") as f:
        f.write(text)
    print(text, end="")
    if rc != 0 or not rows:
        return 2
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
