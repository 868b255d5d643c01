#!/usr/bin/env python3
"""A reference burst annotation (hybrot import --truth format) for the thesis lab's
recording ../shared/data/gnb-interplay/example_var_exp1.csv (GNB-UAM, CC BY-NC-SA 4.0).

Not independent truth: it is derived from the signals, z-scored over the whole file.
PD = runs of the intracellular above 2 z joined across gaps under 40 ms; LP = runs of the
extracellular above 5 z outside the PD bursts (+ 40 ms), joined across gaps under 100 ms.
No PY (nothing in the file shows it on its own). See docs/accuracy.md.

    python3 scripts/gnb_reference_bursts.py CSV > gnb_truth.csv
"""
import sys

import numpy as np


def runs(mask, gap):
    out = []
    for i in np.where(mask)[0]:
        if out and i - out[-1][1] <= gap:
            out[-1][1] = i
        else:
            out.append([i, i])
    return out


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    d = np.loadtxt(sys.argv[1], delimiter=",", skiprows=1)
    ex, ic = d[:, 0], d[:, 1]
    zx = (ex - ex.mean()) / ex.std()
    zi = (ic - ic.mean()) / ic.std()
    rate = 10_000.0
    pd = runs(zi > 2, 400)
    lp_mask = zx > 5
    for a, b in pd:
        lp_mask[a : b + 401] = False
    lp = runs(lp_mask, 1000)
    print("# reference annotation derived from the signals (scripts/gnb_reference_bursts.py)")
    print("neuron,on_s,off_s")
    for name, bursts in (("PD", pd), ("LP", lp)):
        for a, b in bursts:
            print(f"{name},{a / rate},{b / rate}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
