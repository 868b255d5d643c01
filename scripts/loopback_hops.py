#!/usr/bin/env python3
"""Per-hop latency of a loopback recording's echo writes (docs/performance.md).

Reads `/inject/output` with the independent `mcap` reader and prints, per file, the
median of each hop of the writes' trace: scan time -> the acquire stage's publisher
pops it from the ring -> publishes it -> the injection stage receives it -> the AO
write. Usage: scripts/loopback_hops.py RECORDING.mcap [...]  (pip install mcap)
"""
import json
import statistics
import sys

from mcap.reader import make_reader

HOPS = ("scan->pop", "pop->publish", "publish->inject", "inject->write")


def hops_of(path):
    hops = [[] for _ in HOPS]
    with open(path, "rb") as f:
        for _schema, _channel, msg in make_reader(f).iter_messages(topics=["/inject/output"]):
            m = json.loads(msg.data)
            trace = m["trace"]
            stamps = trace["stamps"]
            if len(stamps) < 2 or stamps[0]["stage"] != "acquire" or stamps[1]["stage"] != "inject":
                continue
            acq, inj = stamps[0], stamps[1]
            hops[0].append(acq["recv_ns"] - trace["t_acq_ns"])
            hops[1].append(acq["pub_ns"] - acq["recv_ns"])
            hops[2].append(inj["recv_ns"] - acq["pub_ns"])
            hops[3].append(m["t_write_ns"] - inj["recv_ns"])
    return hops


def main():
    if len(sys.argv) < 2:
        print(__doc__.strip().splitlines()[-1], file=sys.stderr)
        return 2
    for path in sys.argv[1:]:
        hops = hops_of(path)
        if not hops[0]:
            print(f"{path}: no echo writes with an acquire and an inject stamp")
            continue
        medians = "  ".join(f"{name} {statistics.median(h) / 1000:.2f}" for name, h in zip(HOPS, hops))
        print(f"{path}: {len(hops[0])} writes; p50 us: {medians}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
