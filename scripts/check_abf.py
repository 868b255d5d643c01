#!/usr/bin/env python3
"""Reads an ABF file with pyABF (the reference reader) and prints what Hybrot's
importer must reproduce, as JSON: channel count, names, units, sample rate, sweep
count, sweep length and every sweep's values per channel.

    python3 scripts/check_abf.py FILE.abf > pyabf.json

Used by recording/tests/import.rs (`pyabf_agrees_on_the_shared_abf_files`), which
compares it with hybrot_recording::import::abf::parse_abf. Needs `pip install pyabf`.
"""
import json
import sys

import pyabf


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    abf = pyabf.ABF(sys.argv[1])
    sweeps = []
    for sweep in abf.sweepList:
        channels = []
        for channel in abf.channelList:
            abf.setSweep(sweep, channel=channel)
            channels.append([float(v) for v in abf.sweepY])
        sweeps.append(channels)
    json.dump(
        {
            "pyabf_version": pyabf.__version__,
            "abf_version": abf.abfVersionString,
            "channel_count": abf.channelCount,
            "names": list(abf.adcNames),
            "units": list(abf.adcUnits),
            "sample_rate_hz": abf.dataRate,
            "sweep_count": abf.sweepCount,
            "sweep_length": abf.sweepPointCount,
            "protocol": abf.protocol,
            "creation_date": abf.abfDateTimeString,
            "sweeps": sweeps,
        },
        sys.stdout,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
