#!/usr/bin/env python3
"""Independent checker for Hybrot MCAP recordings.

Reads a recording with the `mcap` PyPI packages only (pip install mcap
mcap-ros2-support; the second decodes the CDR-encoded /acq/samples, f32 volts
or the converter's codes, which it converts to volts itself), NOT
through the Rust code, recomputes the key statistics with the definitions of
docs/recording.md, and prints them as JSON. With --compare REPORT.json it loads
a `hybrot latency --json` (LatencyReport) or loopback JSON report and exits
with status 1, listing the differences, if any count differs or any statistic
differs by more than 1e-6 relative; a latency report's HDR percentiles
(`percentile_precision` > 0) must lie between the exact value and that
precision above it.

Percentiles are nearest-rank on exact values: the q-th percentile of n values
is the ceil(q*n/100)-th smallest (1-based), computed with integers.

Usage:
  check_recording.py REC.mcap [--loopback IN_CHANNEL ECHO_CHANNEL] [--compare REPORT.json]
                              [--dump-samples DIR]
"""

import argparse
import array
import bisect
import json
import math
import sys

from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

STAGES = ["acquire", "window", "classify", "fsm", "control", "inject"]
DEFAULT_SAMPLE_RATE_HZ = 10_000.0
MAX_GAPS_LISTED = 1000
EDGE_MARGIN_SAMPLES = 20
REL_TOL = 1e-6


def distribution(values):
    values = [v for v in values if not math.isnan(v)]
    if not values:
        return None
    total = 0.0
    for v in values:  # plain left-to-right sum, as the Rust code does
        total += v
    n = len(values)
    s = sorted(values)

    def at(q):
        rank = max(1, (q * n + 99) // 100)
        return s[min(rank, n) - 1]

    return {
        "count": n,
        "mean": total / n,
        "min": s[0],
        "p50": at(50),
        "p90": at(90),
        "p99": at(99),
        "max": s[-1],
    }


def f32_values(values):
    """JSON numbers as the Rust reader sees them: f32 (null = NaN), widened."""
    return array.array("f", [math.nan if v is None else v for v in values]).tolist()


def samples_dict(msg):
    """A CDR /acq/samples message (hybrot/msg/SamplesRecord) as the JSON record."""
    return {
        "first_sample": msg.first_sample,
        "count": msg.count,
        "t_first_ns": msg.t_first_ns,
        "t_acq_ns": msg.t_acq_ns,
        "channels": {c.name: list(c.values) for c in msg.channels},
    }


_CODE_TABLES = {}
# Channels of /acq/samples blocks seen as codes and as volts (codes encoding).
SAMPLE_CHANNELS = {"coded": 0, "as_values": 0}


def code_volts(max_code, origin, coefficients, codes):
    """The volts of `codes` under a Comedi-style polynomial, as docs/recording.md
    defines them: sum of coefficients[i] * (code - origin)**i in float64, in the
    order i = 0, 1, ..., then rounded once to float32 (and widened back)."""

    def volts(code):
        x = float(code) - origin
        value, term = 0.0, 1.0
        for c in coefficients:
            value += c * term
            term *= x
        return value

    if max_code <= 0xFFFF:
        key = (max_code, origin, tuple(coefficients))
        table = _CODE_TABLES.get(key)
        if table is None:
            table = array.array("f", [volts(c) for c in range(0x10000)]).tolist()
            _CODE_TABLES[key] = table
        return [table[c] for c in codes]
    return array.array("f", [volts(c) for c in codes]).tolist()


def sample_codes_dict(msg):
    """A /acq/samples message in the codes encoding (hybrot/msg/SampleCodes) as
    the JSON record: each channel's codes converted to volts, or its values."""
    channels = {}
    for c in msg.channels:
        codes = list(c.codes) or list(c.wide_codes)
        if codes:
            SAMPLE_CHANNELS["coded"] += 1
            channels[c.name] = code_volts(
                c.max_code, c.expansion_origin, list(c.coefficients), codes
            )
        else:
            SAMPLE_CHANNELS["as_values"] += 1
            channels[c.name] = list(c.values)
    return {
        "first_sample": msg.first_sample,
        "count": msg.count,
        "t_first_ns": msg.t_first_ns,
        "t_acq_ns": msg.t_acq_ns,
        "channels": channels,
    }


def decoder_for(schema, channel):
    """A function from message bytes to the record (a dict), by the channel's
    message encoding: json, or cdr with a ros2msg schema (mcap-ros2-support)."""
    if channel.message_encoding == "json":
        return json.loads
    if channel.message_encoding == "cdr" and schema is not None:
        from mcap_ros2.decoder import DecoderFactory  # only needed for CDR files

        decode = DecoderFactory().decoder_for("cdr", schema)
        if decode is None:
            raise ValueError(f"no CDR decoder for schema {schema.name}")
        if channel.topic == "/acq/samples" and schema.name == "hybrot/msg/SampleCodes":
            return lambda data: sample_codes_dict(decode(data))
        if channel.topic == "/acq/samples":
            return lambda data: samples_dict(decode(data))
        return decode
    raise ValueError(f"{channel.topic}: unsupported message encoding {channel.message_encoding!r}")


def read(path):
    """Messages grouped by topic, in file order, as (decoder, bytes) pairs,
    plus a damage note.

    Intact files go through make_reader (summary-indexed, file order). Its
    seeking reader needs the footer, so for a damaged file (recorder killed)
    fall back to a linear scan that keeps every message before the damage.
    """
    try:
        by_topic, decoders = {}, {}
        with open(path, "rb") as f:
            for schema, channel, message in make_reader(f).iter_messages(
                log_time_order=False
            ):
                if channel.id not in decoders:
                    decoders[channel.id] = decoder_for(schema, channel)
                by_topic.setdefault(channel.topic, []).append(
                    (decoders[channel.id], message.data))
        return by_topic, None
    except Exception as e:  # noqa: BLE001 - any failure means "read linearly"
        first_error = f"{type(e).__name__}: {e}"
    by_topic, channels, schemas, damage = {}, {}, {}, None
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = (record.topic,
                                           decoder_for(schemas.get(record.schema_id), record))
                elif isinstance(record, Message):
                    topic, decoder = channels.get(
                        record.channel_id,
                        (f"(undefined channel {record.channel_id})", json.loads))
                    by_topic.setdefault(topic, []).append((decoder, record.data))
        except Exception as e:  # noqa: BLE001 - damage: keep what was read
            damage = f"{type(e).__name__}: {e}"
    if damage is None:
        damage = f"indexed read failed ({first_error}); linear read succeeded"
    return by_topic, damage


def decode(by_topic, topic):
    return [decoder(d) for decoder, d in by_topic.get(topic, [])]


def sample_stats(samples):
    stats = {"blocks": len(samples), "channels": {}, "gaps": [], "gap_count": 0,
             "missing_samples": 0}
    expected = None
    for b in samples:
        first = b["first_sample"]
        if expected is not None and first != expected:
            stats["gap_count"] += 1
            if len(stats["gaps"]) < MAX_GAPS_LISTED:
                stats["gaps"].append({"expected": expected, "got": first})
            stats["missing_samples"] += max(0, first - expected)
        expected = first + b["count"]
        for name, values in b["channels"].items():
            c = stats["channels"].setdefault(
                name, {"samples": 0, "first_sample": None, "last_sample": None})
            c["samples"] += len(values)
            if values:
                last = first + len(values) - 1
                c["first_sample"] = first if c["first_sample"] is None else min(c["first_sample"], first)
                c["last_sample"] = last if c["last_sample"] is None else max(c["last_sample"], last)
    return stats


def stage_rank(stage):
    return STAGES.index(stage) if stage in STAGES else len(STAGES)


def trace_hops(trace, t_write_ns=None):
    """(order, name, stages, value_us) for one trace."""
    stamps = trace["stamps"]
    if not stamps:
        return []
    first = stamps[0]
    hops = [((stage_rank(first["stage"]), 1), f"sample→{first['stage']} publish",
             [first["stage"]], (first["pub_ns"] - trace["t_acq_ns"]) / 1e3)]
    for a, b in zip(stamps, stamps[1:]):
        r = stage_rank(b["stage"])
        hops.append(((r, 0), f"{a['stage']}→{b['stage']}", [a["stage"], b["stage"]],
                     (b["recv_ns"] - a["pub_ns"]) / 1e3))
        hops.append(((r, 1), f"{b['stage']} processing", [b["stage"]],
                     (b["pub_ns"] - b["recv_ns"]) / 1e3))
    if t_write_ns is not None:
        last = stamps[-1]
        hops.append(((stage_rank(last["stage"]), 2), f"{last['stage']} write", [last["stage"]],
                     (t_write_ns - last["recv_ns"]) / 1e3))
    return hops


def output_side(stages):
    return any(s in ("control", "inject") for s in stages)


def hop_stats(events, outputs):
    acc = {}
    for e in events:
        for order, name, stages, us in trace_hops(e["trace"]):
            if not output_side(stages):
                acc.setdefault((order, name), []).append(us)
    for o in outputs:
        if o["reason"] != "command":
            continue
        for order, name, stages, us in trace_hops(o["trace"], o["t_write_ns"]):
            if output_side(stages):
                acc.setdefault((order, name), []).append(us)
    return [{"name": name, "unit": "us", "dist": distribution(v)}
            for (_, name), v in sorted(acc.items())]


def complete_cycles(events):
    ordered = sorted(events, key=lambda e: e["onset_sample"])
    names = [e["neuron"] for e in ordered]
    return sum(1 for i in range(len(names) - 3) if names[i:i + 4] == ["LP", "PY", "PD", "LP"])


def series(samples, name):
    out = []
    for b in samples:
        values = b["channels"].get(name)
        if values is not None:
            first = b["first_sample"]
            out.extend((first + i, v) for i, v in enumerate(f32_values(values)))
    return out


def crossings(s, mid):
    out = []
    for (k0, v0), (k1, v1) in zip(s, s[1:]):
        if k1 == k0 + 1 and (v0 > mid) != (v1 > mid):
            out.append((k1, v1 > mid))
    return out


def sample_clock(samples, sample_rate):
    """Coverage and grid offsets of the samples (analysis/src/sample_clock.rs)."""
    blocks = [b for b in samples if b["count"] > 0]
    if not blocks:
        return None
    first = min(b["first_sample"] for b in samples)
    last = max(b["first_sample"] + b["count"] - 1 for b in blocks)
    seen, duplicates = set(), 0
    period_ns = 1e9 / sample_rate
    ends = []
    for b in blocks:
        lo, n = b["first_sample"], b["count"]
        for i in range(lo, lo + n):
            if i in seen:
                duplicates += 1
            else:
                seen.add(i)
        ends.append((lo, b["t_first_ns"]))
        ends.append((lo + n - 1, b["t_acq_ns"]))
    raw = [float(t) - float(i - first) * period_ns for i, t in ends]
    floor = min(raw)
    offsets = [(r - floor) / 1e3 for r in raw]
    return {"samples": len(seen), "first_sample": first, "last_sample": last,
            "duplicates": duplicates, "missing": (last - first + 1) - len(seen),
            "offset_us": distribution(offsets),
            "late": sum(1 for o in offsets if o * 1e3 > period_ns)}


def loopback(samples, outputs, sample_rate, input_channel, echo_channel):
    period_us = 1e6 / sample_rate
    report = {"input_channel": input_channel, "echo_channel": echo_channel, "edges": 0,
              "edges_missed": 0, "passthrough_us": None, "passthrough_periods": None,
              "echo_delay_samples": None, "sample_period_us": period_us}
    inp = series(samples, input_channel)
    echo = series(samples, echo_channel)
    finite = [v for _, v in inp if not math.isnan(v)]
    if not finite:
        return report
    mid = (min(finite) + max(finite)) / 2.0
    first = min(k for k, _ in inp)
    last = max(k for k, _ in inp)
    writes = {}
    for o in outputs:
        if o["reason"] == "passthrough":
            writes.setdefault(o["trace"]["origin_sample"], o)
    ec = sorted(crossings(echo, mid), key=lambda c: c[0])
    ec_js = [j for j, _ in ec]
    passthrough, delays = [], []
    for k, rising in crossings(inp, mid):
        if k < first + EDGE_MARGIN_SAMPLES or k > last - EDGE_MARGIN_SAMPLES:
            continue
        report["edges"] += 1
        w = writes.get(k)
        if w is not None:
            passthrough.append((w["t_write_ns"] - w["trace"]["t_acq_ns"]) / 1e3)
        echo_at = None
        # A write caused by sample k reaches the card at tick k + 1 at the earliest.
        for j, r in ec[bisect.bisect_right(ec_js, k):]:
            if j > k + EDGE_MARGIN_SAMPLES:
                break
            if r == rising:
                echo_at = j
                break
        if echo_at is not None:
            delays.append(float(echo_at - k))
        if w is None or echo_at is None:
            report["edges_missed"] += 1
    report["passthrough_us"] = distribution(passthrough)
    report["passthrough_periods"] = distribution([us / period_us for us in passthrough])
    report["echo_delay_samples"] = distribution(delays)
    report["sample_clock"] = sample_clock(samples, sample_rate)
    return report


def dump_samples(samples, directory):
    """Each channel's volts in block order as little-endian float32, to
    DIRECTORY/<channel>.f32: what a test compares bit for bit with its own."""
    import os

    os.makedirs(directory, exist_ok=True)
    columns = {}
    for b in samples:
        for name, values in b["channels"].items():
            columns.setdefault(name, array.array("f")).extend(
                math.nan if v is None else v for v in values)
    for name, column in columns.items():
        if sys.byteorder != "little":
            column.byteswap()
        with open(os.path.join(directory, name + ".f32"), "wb") as f:
            column.tofile(f)


def analyse(path, loop_channels, dump_dir=None):
    by_topic, damage = read(path)
    run_info = decode(by_topic, "/run/info")
    rate = DEFAULT_SAMPLE_RATE_HZ
    if run_info and isinstance(run_info[0].get("sample_rate_hz"), (int, float)) \
            and run_info[0]["sample_rate_hz"] > 0:
        rate = float(run_info[0]["sample_rate_hz"])
    samples = decode(by_topic, "/acq/samples")
    events = decode(by_topic, "/fsm/events")
    outputs = decode(by_topic, "/inject/output")
    by_neuron = {}
    for e in events:
        by_neuron[e["neuron"]] = by_neuron.get(e["neuron"], 0) + 1
    result = {
        "file": path,
        "damage": damage,
        "topics": {t: len(m) for t, m in sorted(by_topic.items())},
        "sample_rate_hz": rate,
        "samples": sample_stats(samples),
        "hops": hop_stats(events, outputs),
        "event_processing_us": distribution(
            [(e["t_pub_ns"] - e["t_acq_ns"]) / 1e3 for e in events]),
        "reaction_ms": distribution(
            [(o["t_write_ns"] - o["t_acq_onset_ns"]) / 1e6 for o in outputs
             if o["reason"] == "command" and o["cause_onset_sample"] is not None
             and o["t_acq_onset_ns"] is not None]),
        "events_by_neuron": dict(sorted(by_neuron.items())),
        "complete_cycles": complete_cycles(events),
        "outputs": len(outputs),
        "sample_channels": dict(SAMPLE_CHANNELS),
    }
    if dump_dir:
        dump_samples(samples, dump_dir)
    if loop_channels:
        result["loopback"] = loopback(samples, outputs, rate, *loop_channels)
    return result


def close(a, b):
    if isinstance(a, bool) or isinstance(b, bool) or not isinstance(a, (int, float)) \
            or not isinstance(b, (int, float)):
        return a == b
    if isinstance(a, int) and isinstance(b, int):
        return a == b
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return abs(a - b) <= REL_TOL * max(abs(a), abs(b)) or a == b


def compare_dist(diffs, name, ours, theirs, precision=0.0, one_ns=0.0):
    """Exact fields within REL_TOL; with `precision` > 0 (an HDR summary: the
    report's percentile_precision) each percentile of the report must be at
    least the checker's exact nearest-rank value and at most `precision`
    (relative) plus one nanosecond (`one_ns` in the distribution's unit) above it."""
    if ours is None or theirs is None:
        if ours is not theirs and not (ours is None and theirs is None):
            diffs.append(f"{name}: checker {ours} vs report {theirs}")
        return
    for key in ("count", "mean", "min", "p50", "p90", "p99", "max"):
        a, b = ours.get(key), theirs.get(key)
        if precision > 0 and key in ("p50", "p90", "p99") \
                and isinstance(a, (int, float)) and isinstance(b, (int, float)):
            lo = a - REL_TOL * abs(a) - one_ns * 1e-3
            hi = a + precision * abs(a) + one_ns * (1 + 1e-3)
            if not lo <= b <= hi:
                diffs.append(f"{name}.{key}: checker {a} (exact) vs report {b}, "
                             f"outside the HDR precision {precision}")
        elif not close(a, b):
            diffs.append(f"{name}.{key}: checker {a} vs report {b}")


def compare_value(diffs, name, ours, theirs):
    if not close(ours, theirs):
        diffs.append(f"{name}: checker {ours} vs report {theirs}")


def compare_latency(ours, rep):
    diffs = []
    s, rs = ours["samples"], rep.get("samples", {})
    for key in ("blocks", "gap_count", "missing_samples", "gaps"):
        compare_value(diffs, f"samples.{key}", s[key], rs.get(key))
    rch = rs.get("channels", {})
    for name in sorted(set(s["channels"]) | set(rch)):
        compare_value(diffs, f"samples.channels.{name}", s["channels"].get(name), rch.get(name))
    compare_value(diffs, "sample_rate_hz", ours["sample_rate_hz"], rep.get("sample_rate_hz"))
    precision = rep.get("percentile_precision") or 0.0
    compare_dist(diffs, "event_processing_us", ours["event_processing_us"],
                 rep.get("event_processing_us"), precision, 1e-3)
    compare_dist(diffs, "reaction_ms", ours["reaction_ms"], rep.get("reaction_ms"),
                 precision, 1e-6)
    compare_value(diffs, "events_by_neuron", ours["events_by_neuron"], rep.get("events_by_neuron"))
    compare_value(diffs, "complete_cycles", ours["complete_cycles"], rep.get("complete_cycles"))
    compare_value(diffs, "outputs", ours["outputs"], rep.get("outputs"))
    our_hops = [h["name"] for h in ours["hops"]]
    rep_hops = [h.get("name") for h in rep.get("hops", [])]
    compare_value(diffs, "hop names (in order)", our_hops, rep_hops)
    rep_by_name = {h.get("name"): h for h in rep.get("hops", [])}
    for h in ours["hops"]:
        if h["name"] in rep_by_name:
            compare_dist(diffs, f"hop {h['name']}", h["dist"], rep_by_name[h["name"]].get("dist"),
                         precision, 1e-3)
    budget = rep.get("budget_ms")
    if isinstance(budget, (int, float)):
        within = ours["reaction_ms"] is None or ours["reaction_ms"]["p99"] <= budget
        compare_value(diffs, "within_budget", within, rep.get("within_budget"))
    return diffs


def compare_loopback(ours, rep):
    diffs = []
    for key in ("edges", "edges_missed", "sample_period_us"):
        compare_value(diffs, key, ours[key], rep.get(key))
    for key in ("passthrough_us", "passthrough_periods", "echo_delay_samples"):
        compare_dist(diffs, key, ours[key], rep.get(key))
    ours_clock, rep_clock = ours["sample_clock"], rep.get("sample_clock")
    if ours_clock is None or rep_clock is None:
        compare_value(diffs, "sample_clock", ours_clock, rep_clock)
    else:
        for key in ("samples", "first_sample", "last_sample", "duplicates", "missing", "late"):
            compare_value(diffs, f"sample_clock.{key}", ours_clock[key], rep_clock.get(key))
        compare_dist(diffs, "sample_clock.offset_us", ours_clock["offset_us"],
                     rep_clock.get("offset_us"))
    return diffs


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recording")
    ap.add_argument("--loopback", nargs=2, metavar=("IN_CHANNEL", "ECHO_CHANNEL"))
    ap.add_argument("--compare", metavar="REPORT.json")
    ap.add_argument("--dump-samples", metavar="DIR",
                    help="write each channel's volts to DIR/<channel>.f32 (float32 LE)")
    args = ap.parse_args()

    report = None
    loop_channels = args.loopback
    if args.compare:
        with open(args.compare) as f:
            report = json.load(f)
        if "edges" in report and not loop_channels:
            loop_channels = (report["input_channel"], report["echo_channel"])

    ours = analyse(args.recording, loop_channels, args.dump_samples)
    print(json.dumps(ours, indent=2, ensure_ascii=False))
    if report is None:
        return 0
    if "edges" in report:
        diffs = compare_loopback(ours["loopback"], report)
    elif "hops" in report:
        diffs = compare_latency(ours, report)
    else:
        print("--compare: not a latency or loopback report", file=sys.stderr)
        return 2
    if diffs:
        print(f"MISMATCH: {len(diffs)} differences", file=sys.stderr)
        for d in diffs:
            print(f"  {d}", file=sys.stderr)
        return 1
    print("OK: checker agrees with the report", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
