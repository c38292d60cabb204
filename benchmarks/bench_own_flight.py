"""Issue 21: a controller from every flight that can have one, never a destabilising one.

Simulated flights of T = 15, 30, 60, 120 s (single pendulum 0.5/1/2 m, double pendulum), each
through smooth -> search (windows scaled to the flight, below) -> export-mpc's workflow on the
single best validated model with the white-box fallback from the flight's own mass and length
estimates -> flown on a step schedule against the PID alone (same seed and noise). Also flies
the structured controller the guard refused (guard off) and the ensemble's, to count what the
guard kept out. Prints one JSON line per case and a table.

    python benchmarks/bench_own_flight.py --seeds 101,102 --cuts 15,30,60,120 [--payloads l0.5,l1,l2,double]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time


import payloadctl as pc
from payloadctl.control import structured
from payloadctl.control.closed_loop import fly, metrics, step_test_schedule
from payloadctl.control.export import NO_CONTROLLER, design_controller, whitebox_model
from payloadctl.sim import SimParams, random_step_schedule, simulate

PAYLOADS = {"l0.5": SimParams(length=0.5), "l1": SimParams(length=1.0), "l2": SimParams(length=2.0),
            "double": SimParams(payload="double", length=1.0, mass=0.2, length2=0.6, mass2=0.1),
            "l1.5-mp0.1": SimParams(length=1.5, mass=0.1), "l1-wind3": SimParams(length=1.0, wind_mean=3.0)}


def windows(T: float) -> dict:
    """Search windows for a T s flight (a stand-in until the search derives its own)."""
    test = min(50.0, T / 3)
    horizon = min(20.0, test / 2.5)
    train = T - test - 1.0
    return {"test_seconds": test, "horizon_seconds": horizon, "validation_seconds": min(30.0, 2 * horizon),
            "train_seconds": sorted({min(t, train) for t in (30, 60, 90, 120)}),
            "delays": range(2, min(60, int(train / 0.03 / 10)) + 1)}


def controller_of(model, fallback=None):
    try:
        return design_controller(model, fallback=fallback), None
    except NO_CONTROLLER as exc:
        return None, exc.message


def unguarded(model):
    """The structured controller with the swing-mode guard off (what export-mpc made before)."""
    saved = structured.check_swing_mode
    structured.check_swing_mode = lambda fit: None
    try:
        return controller_of(model)[0]
    finally:
        structured.check_swing_mode = saved


def swing_ratio(design, params, schedule, duration, seed, pid):
    if design is None:
        return None
    m = metrics(fly(params, schedule, duration, seed, pc.Runner(design.document)))
    return {"ratio": m["swing_rms_rad"] / pid["swing_rms_rad"], "swing_rms_deg": math.degrees(m["swing_rms_rad"]),
            "hold_ratio": m["hold_swing_rms_rad"] / pid["hold_swing_rms_rad"]}


def case(name: str, seed: int, T: float, profile, noload) -> dict:
    params = PAYLOADS[name]
    flight = pc.smooth(simulate(params, random_step_schedule(T, seed=seed), T, seed=seed).to_flight(0.03))
    w = windows(T)
    t0 = time.perf_counter()
    found = pc.search(flight, "dmdc", **w)
    reported = found.select()
    best = found.select("best")
    model = found.fit_selected(best).model_
    out = {"payload": name, "seed": seed, "T": T, "reported": reported.how, "best": [model.delays, model.rank],
           "search_s": round(time.perf_counter() - t0, 1)}
    try:
        mass = pc.estimate_mass(flight, profile, noload).to_dict()
        length = pc.estimate_length(flight, profile).to_dict()
        fallback = whitebox_model(mass, length, flight.ts)
        out["estimates"] = [round(mass["payload_mass_kg"], 3), round(length["cable_length_m"], 3)]
    except pc.DataError as exc:
        fallback, out["estimates"] = None, str(exc)
    design, why = controller_of(model, fallback)
    out["built_on"] = None if design is None else design.built_on["model"]
    out["refusal"] = why or (design.built_on["reason"] if design and design.built_on["model"] == "whitebox" else None)
    if design is not None and design.built_on["model"] == "identified":
        fit = design.model.provenance["structured_fit"][0]
        out["fit"] = [round(fit["omega_rad_s"], 2), round(fit["mode_omega_rad_s"], 2), round(fit["damping_ratio"], 3)]
    schedule, duration = step_test_schedule(4, seed=seed)
    pid = metrics(fly(params, schedule, duration, seed))
    out["pid_swing_rms_deg"] = math.degrees(pid["swing_rms_rad"])
    out["exported"] = swing_ratio(design, params, schedule, duration, seed, pid)
    if design is None or design.built_on["model"] == "whitebox":
        out["unguarded"] = swing_ratio(unguarded(model), params, schedule, duration, seed, pid)
    if reported.how == "ensemble":
        ens = found.fit_selected(reported).model_
        ens_design, out["ensemble_refusal"] = controller_of(ens)
        out["ensemble"] = swing_ratio(unguarded(ens), params, schedule, duration, seed, pid)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="101,102")
    ap.add_argument("--cuts", default="15,30,60,120")
    ap.add_argument("--payloads", default=",".join(PAYLOADS))
    a = ap.parse_args(argv)
    profile = pc.read_profile("examples/honeybee.toml")
    noload = simulate(SimParams(payload="none"), random_step_schedule(60, seed=0), 60, seed=0).to_flight(0.03)
    for seed in [int(s) for s in a.seeds.split(",")]:
        for name in a.payloads.split(","):
            for T in [float(t) for t in a.cuts.split(",")]:
                print(json.dumps(case(name, seed, T, profile, noload)), flush=True)


if __name__ == "__main__":
    sys.exit(main())
