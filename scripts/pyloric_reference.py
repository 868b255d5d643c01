#!/usr/bin/env python3
"""Reference trajectories of the Prinz/Bucher/Marder pyloric network model.

Runs the compiled `sim_time` of mackelab/pyloric (pyloric/simulator.pyx, MIT,
unmodified) exactly the way `pyloric/interface.py::simulate` calls it, but
without the package's torch/sbi/pandas dependencies: the helpers needed for
that call (`build_conns`, `build_synapse_q10s`, the Q10 defaults) are copied
below.

Differences from `simulate()` (all deliberate, all selectable):
  * the noise current is zero (simulate() draws N(0, 0.001) per step),
  * an optional constant current (--inject-na, nA) is added to AB/PD's Ix.
    The simulator's currents are in uA (conductances in mS, voltages in mV),
    so 1 nA = 1e-3.

The compiled module is looked for in --simulator-dir (default /work/refsim,
built there from simulator.pyx with cythonize; see /work/refsim/setup.py).

Output: CSV with header t_ms,v_abpd,v_lp,v_py,ca_abpd,ca_lp,ca_py; one row
every --every steps starting at step 0 (the initial state), t_ms = i * dt.
Voltages in mV, intracellular Ca in uM.
"""

import argparse
import csv
import os
import sys

import numpy as np

DEFAULT_CSV = (
    "/work/shared/data/gnb-burst-reset/derived_close_to_xo_circuit_parameters_078.csv"
)

NEURONS = ["ABPD", "LP", "PY"]
CHANNELS = ["Na", "CaT", "CaS", "A", "KCa", "Kd", "H", "Leak"]
# Order of pyloric.utils.circuit_parameters._synapse_names():
# AB-LP, PD-LP, AB-PY, PD-PY, LP-PD, LP-PY, PY-LP
SYNAPSE_COLUMNS = [
    "Synapses_AB_LP",
    "Synapses_PD_LP",
    "Synapses_AB_PY",
    "Synapses_PD_PY",
    "Synapses_LP_PD",
    "Synapses_LP_PY",
    "Synapses_PY_LP",
]

# Membrane area factor used by pyloric (membrane_conductances_replaced_with_defaults):
# mS/cm^2 * 0.628e-3 cm^2 -> mS.
MEMBRANE_AREA = 0.628e-3


# ---- copied from pyloric/utils/circuit_parameters.py (mackelab/pyloric, MIT) ----
def build_synapse_q10s(vec):
    """From values of gluatemate and choline, build a 7D vector."""
    return np.asarray([vec[0], vec[1], vec[0], vec[1], vec[0], vec[0], vec[0]])


def build_conns(
    params,
    Esglut=[-70, -70, -70, -70, -70],
    kminusglut=[40, 40, 40, 40, 40],
    Eschol=[-80, -80],
    kminuschol=[100, 100],
    Vth=[-35.0, -35.0, -35.0, -35.0, -35.0, -35.0, -35.0],
    Delta=[5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0],
):
    # Reversal voltages and dissipation time constants for the synapses, taken from
    # Prinz 2004, p. 1351
    return np.asarray(
        [
            [1, 0, params[0], Esglut[0], kminusglut[0], Vth[0], Delta[0]],
            [1, 0, params[1], Eschol[0], kminuschol[0], Vth[1], Delta[1]],
            [2, 0, params[2], Esglut[1], kminusglut[1], Vth[2], Delta[2]],
            [2, 0, params[3], Eschol[1], kminuschol[1], Vth[3], Delta[3]],
            [0, 1, params[4], Esglut[2], kminusglut[2], Vth[4], Delta[4]],
            [2, 1, params[5], Esglut[3], kminusglut[3], Vth[5], Delta[5]],
            [1, 2, params[6], Esglut[4], kminusglut[4], Vth[6], Delta[6]],
        ]
    )
# ---- end of copied code ----


# Q10 defaults of pyloric/interface.py::simulate (defaults_dict); at 283 K every
# factor q10 ** ((temp - 283) / 10) is exactly 1.0.
Q10_GBAR_MEM = [1.5] * 8
Q10_GBAR_SYN = [1.5, 1.5]  # glutamate, choline
Q10_TAU_M = 2.4
Q10_TAU_H = 2.8
Q10_TAU_CABUFF = 2.0
Q10_TAU_SYN = [1.7, 1.7]  # glutamate, choline


def load_row(csv_path, row):
    """Return (membrane (3, 8) in mS/cm^2, synapses (7,) in log(mS)) of a CSV row."""
    with open(csv_path, newline="") as f:
        reader = csv.DictReader(f)
        for k, rec in enumerate(reader):
            if k == row:
                memb = np.array(
                    [[float(rec[f"{n}_{c}"]) for c in CHANNELS] for n in NEURONS],
                    dtype=np.float64,
                )
                syn = np.array([float(rec[c]) for c in SYNAPSE_COLUMNS], dtype=np.float64)
                return memb, syn
    raise IndexError(f"row {row} not in {csv_path}")


def import_sim_time(simulator_dir):
    sys.path.insert(0, simulator_dir)
    from simulator import sim_time  # compiled from pyloric/simulator.pyx

    return sim_time


def simulate(
    sim_time,
    membrane_mS_per_cm2,
    synapses_log_mS,
    t_max_ms,
    dt=0.025,
    inject_na=0.0,
    temperature=283,
):
    """Mirror of pyloric.interface.simulate with zero noise (+ optional DC into AB/PD)."""
    # membrane_conductances_replaced_with_defaults: value * 0.628e-3 -> mS
    modelx = np.reshape(membrane_mS_per_cm2 * MEMBRANE_AREA, (3, 8))

    membrane_q10_gbar = np.asarray(Q10_GBAR_MEM)
    synapse_q10_gbar = build_synapse_q10s(Q10_GBAR_SYN)
    synapse_q10_tau = build_synapse_q10s(Q10_TAU_SYN)
    q10_tau_m = [Q10_TAU_M] * 7
    q10_tau_h = [Q10_TAU_H] * 4
    q10_tau_cabuff = [Q10_TAU_CABUFF]
    q10_tau_m[2] = 2.0  # CaS activation (Caplan 2014), as in interface.py
    q10_tau_m[4] = 1.6  # KCa activation (Caplan 2014), as in interface.py

    t = np.arange(0, t_max_ms, dt)

    # simulate() uses I = rng.normal(scale=noise_std, size=(3, len(t))); here: 0.
    I = np.zeros((3, len(t)))
    I[0, :] += inject_na * 1e-3  # nA -> uA (simulator units)

    # Convert conductances from log(mS) to mS (negative sign as in interface.py).
    conns = build_conns(
        -np.exp(synapses_log_mS),
        Esglut=[-70, -70, -70, -70, -70],
        kminusglut=[40, 40, 40, 40, 40],
        Eschol=[-80, -80],
        kminuschol=[100, 100],
        Vth=[-35, -35, -35, -35, -35, -35, -35],
        Delta=[5, 5, 5, 5, 5, 5, 5],
    )
    data = sim_time(
        dt,
        t,
        I,
        modelx,
        conns_=conns,
        g_q10_conns_gbar=synapse_q10_gbar,
        g_q10_conns_tau=synapse_q10_tau,
        g_q10_memb_gbar=membrane_q10_gbar,
        g_q10_memb_tau_m=q10_tau_m,
        g_q10_memb_tau_h=q10_tau_h,
        g_q10_memb_tau_CaBuff=q10_tau_cabuff,
        temp=temperature,
        num_energy_timesteps=0,
        num_energyscape_timesteps=0,
        energy_measure="power",
        init=None,
        start_val_input=0.0,
        verbose=False,
    )
    return t, data["Vs"], data["Cas"]


def write_csv(path, t, V, Ca, every):
    idx = np.arange(0, len(t), every)
    with open(path, "w") as f:
        f.write("t_ms,v_abpd,v_lp,v_py,ca_abpd,ca_lp,ca_py\n")
        for i in idx:
            vals = [V[0, i], V[1, i], V[2, i], Ca[0, i], Ca[1, i], Ca[2, i]]
            f.write("%.10g," % t[i] + ",".join("%.10g" % v for v in vals) + "\n")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--row", type=int, default=0, help="0-based data row of the CSV")
    p.add_argument("--csv", default=DEFAULT_CSV)
    p.add_argument("--t-max-ms", type=float, default=3000.0)
    p.add_argument("--dt", type=float, default=0.025)
    p.add_argument("--every", type=int, default=40, help="output every N steps")
    p.add_argument("--inject-na", type=float, default=0.0, help="DC into AB/PD, nA")
    p.add_argument("--out", required=True)
    p.add_argument("--simulator-dir", default=os.environ.get("PYLORIC_SIM_DIR", "/work/refsim"))
    a = p.parse_args(argv)

    sim_time = import_sim_time(a.simulator_dir)
    memb, syn = load_row(a.csv, a.row)
    t, V, Ca = simulate(sim_time, memb, syn, a.t_max_ms, dt=a.dt, inject_na=a.inject_na)
    write_csv(a.out, t, V, Ca, a.every)


if __name__ == "__main__":
    main()
