"""Issue 21: every shared real flight to a flyable controller (../shared/real-flights; skipped where absent).

Each flight: ingest -> smooth -> estimate-mass (against the no-load flight) and estimate-length ->
search (a coarse grid to stay lean; its windows the defaults, derived from the flight's length;
the model file with its control section) through the library, then `export-mpc` with the white-box
fallback and `export-shaper` with their defaults as a user runs them. The controller then flies
the simulator built from that flight's own estimates (a single pendulum of the estimated length
and mass) on a step schedule against the PID alone: less swing, and no sustained oscillation (the
swing's oscillation once each step has settled, about its steady lean, well below PID's).
"""

from __future__ import annotations

import pytest

from conftest import EXAMPLES, REAL_FLIGHTS, real_flight, run_cli_here

pytestmark = pytest.mark.real
FLIGHTS = ["l1.0-mp0.1-w0.5", "l1.0-mp0.2-w0.5", "l0.5-mp0.2-w0.5", "l0.5-mp0.2-w0.5-xy", "dp-l1.0-0.6-w0.5",
           "dp-l0.5-0.62-w0.5-random"]
#: a coarse grid: six delay counts up to the windows rule's largest and ranks 2-20 (the defaults'
#: full 2:60 x 2:60 take minutes per flight)
RANKS = (2, 20)
#: l0.5-mp0.2-w0.5's hover-thrust export has a 0.34 s dropout (ingest bridges 0.25 s by default)
MAX_GAP_S = 0.5


def hover_table(folder):
    from payloadctl.logs import read_log

    return read_log(next(folder.glob("*_hover_thrust_estimate_0.csv")), columns=["hover_thrust"], max_gap=MAX_GAP_S)


def hold_oscillation_rad(result) -> float:
    """RMS swing [rad] over the last closed_loop.HOLD_TAIL_S of every hold, each about its own mean:
    the oscillation left once a step has settled (hold_swing_rms_rad also counts the steady lean
    that drag gives a light payload at speed, which no controller removes)."""
    import numpy as np

    from payloadctl.control.closed_loop import HOLD_TAIL_S, swing_links

    sig = result.truth["signals"]
    time, reference = np.asarray(sig["time"]), np.asarray(sig["reference"])[:, 0]
    swing = swing_links(result)["swing_n"]
    ends = list(np.flatnonzero(np.abs(np.diff(reference)) > 1e-9) + 1)[1:] + [len(time)]
    tails = [swing[(time > time[e - 1] - HOLD_TAIL_S) & (np.arange(len(time)) < e)] for e in ends]
    return float(np.sqrt(np.mean(np.concatenate([t - t.mean() for t in tails]) ** 2)))


@pytest.fixture(scope="module")
def noload():
    folder = REAL_FLIGHTS / "noload-w0.5"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent (../shared is not beside this clone)")
    return hover_table(folder)


@pytest.mark.parametrize("name", FLIGHTS)
def test_real_flight_to_a_controller_that_damps_its_own_swing(name, noload, tmp_path):
    import payloadctl as pc
    from payloadctl.control.closed_loop import fly, metrics, step_test_schedule
    from payloadctl.logs import read_log
    from payloadctl.models.protocol import flight_windows
    from payloadctl.sim import SimParams

    folder = real_flight(name)
    profile = pc.read_profile(EXAMPLES / "honeybee.toml")
    if (folder / "processed.csv").is_file():
        flight, hover = read_log(folder / "processed.csv"), hover_table(folder)
    else:
        flight = read_log(next(folder.glob("*.ulg")), profile, segment="auto")
        hover = flight
    flight = pc.smooth(flight)
    mass = pc.estimate_mass(hover, profile, noload).to_dict()
    length = pc.estimate_length(flight, profile).to_dict()
    pc.write_mass_estimate(tmp_path / "mass.json", mass)
    pc.write_length_estimate(tmp_path / "length.json", length)
    rule = flight_windows(len(flight), flight.ts)  # search's default windows, from the flight's length
    step = max(rule.delays[1] // 6, 1)
    found = pc.search(flight, "dmdc", delays=range(step, rule.delays[1] + 1, step), ranks=RANKS,
                      train_seconds=rule.train_seconds, test_seconds=rule.test_seconds,
                      horizon_seconds=rule.horizon_seconds, validation_seconds=rule.validation_seconds)
    pick = found.select()
    best = found.fit_selected(found.select("best")).model_
    pc.write_model(tmp_path / "model.json", found.fit_selected(pick).model_, best if pick.model is not None else None)

    exported = run_cli_here("export-mpc", tmp_path / "model.json", "-o", tmp_path / "controller.json", "--mass-estimate",
                            tmp_path / "mass.json", "--length-estimate", tmp_path / "length.json", "--json").json()
    assert exported["built_on"]["model"] in ("identified", "whitebox") and exported["built_on"]["reason"]
    if exported["built_on"]["model"] == "identified":
        assert f"(q = {best.delays}, p = {best.rank})" in exported["built_on"]["reason"]  # never the ensemble
    shaper = run_cli_here("export-shaper", "--from", tmp_path / "controller.json", "-o", tmp_path / "shaper.json",
                          "--json").json()
    assert shaper["kind"] == "zvd" and 0.3 < shaper["modes"][0]["frequency_hz"] < 1.0

    plant = SimParams(length=length["cable_length_m"], mass=max(mass["payload_mass_kg"], 0.02))
    schedule, duration = step_test_schedule(3, seed=5)
    flown = fly(plant, schedule, duration, 5, pc.Runner(pc.read_controller(tmp_path / "controller.json")))
    alone = fly(plant, schedule, duration, 5)
    assert metrics(flown)["swing_rms_rad"] < 0.8 * metrics(alone)["swing_rms_rad"], (name, exported["built_on"])
    assert hold_oscillation_rad(flown) < 0.5 * hold_oscillation_rad(alone), (name, exported["built_on"])  # no limit cycle
