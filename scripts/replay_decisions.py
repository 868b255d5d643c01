#!/usr/bin/env python3
"""What a run decided, as a hash per topic, so that two replays (or two builds) can
be compared (docs/performance.md, "Replay speed"): the labels, events, commands,
outputs and joint targets of each recording, every field but times and traces,
decoded independently (JSON with `json`, CDR with mcap-ros2-support).

    python3 scripts/replay_decisions.py A.mcap B.mcap ...
"""
import hashlib
import json
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

TOPICS = ["/fsm/events", "/classify/labels", "/control/commands", "/inject/output",
          "/control/joints"]


def decisions(path):
    factory, decoders, out = DecoderFactory(), {}, {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=TOPICS):
            if channel.message_encoding == "json":
                d = json.loads(message.data)
            else:
                if channel.id not in decoders:
                    decoders[channel.id] = factory.decoder_for("cdr", schema)
                m = decoders[channel.id](message.data)
                d = {k: getattr(m, k) for k in m.__slots__}
            d.pop("trace", None)
            for k in list(d):
                if k.startswith("t_") or k.endswith("_ns"):
                    d.pop(k)
            out.setdefault(channel.topic, []).append(json.dumps(d, sort_keys=True, default=str))
    return {t: (len(v), hashlib.sha1("\n".join(v).encode()).hexdigest()[:10])
            for t, v in sorted(out.items())}


if __name__ == "__main__":
    for p in sys.argv[1:]:
        print(p, decisions(p))
