"""Issue 21: every shared real flight to a flyable controller (../shared/real-flights; skipped where absent).

Each flight as a user runs it: ingest -> smooth -> estimate-mass (against the no-load flight) and
estimate-length -> search (a coarse grid to stay lean; its windows the defaults where the flight
holds them) -> export-mpc with the white-box fallback -> export-shaper. The controller then flies
the simulator built from that flight's own estimates (a single pendulum of the estimated length
and mass) on a step schedule against the PID alone: less swing, and no sustained oscillation
(the hold swing, after each step has settled, below PID's).
"""

from __future__ import annotations

import pytest

from conftest import EXAMPLES, REAL_FLIGHTS, real_flight, run_cli
from payloadctl.control.closed_loop import step_test_schedule

pytestmark = pytest.mark.real
PROFILE = EXAMPLES / "honeybee.toml"
FLIGHTS = ["l1.0-mp0.1-w0.5", "l1.0-mp0.2-w0.5", "l0.5-mp0.2-w0.5", "l0.5-mp0.2-w0.5-xy", "dp-l1.0-0.6-w0.5",
           "dp-l0.5-0.62-w0.5-random"]
#: a coarse grid of the search (the defaults' 2:60 x 2:60 take minutes per flight)
GRID = ("--delays", "10:60:10", "--rank", "2:20")
#: the 45 s in the air of the shared ULog hold no 50 s test window (until the search derives its windows)
WINDOWS = {"dp-l0.5-0.62-w0.5-random": ("--test-seconds", "15", "--horizon-seconds", "6", "--validation-seconds", "10",
                                        "--train-seconds", "25")}


def ingest(folder, work, name: str):
    """(flight table, hover-thrust table) of a shared flight."""
    table = work / f"{name}.parquet"
    processed = folder / "processed.csv"
    if processed.is_file():
        run_cli("ingest", processed, "-o", table)
        hover = work / f"{name}-hover.parquet"
        # l0.5-mp0.2-w0.5's hover-thrust export has a 0.34 s dropout (the default bridges 0.25 s)
        run_cli("ingest", next(folder.glob("*_hover_thrust_estimate_0.csv")), "--columns", "hover_thrust", "--max-gap", "0.5",
                "-o", hover)
        return table, hover
    run_cli("ingest", next(folder.glob("*.ulg")), "--profile", PROFILE, "--segment", "auto", "-o", table)
    return table, table


@pytest.fixture(scope="module")
def noload(tmp_path_factory):
    folder = REAL_FLIGHTS / "noload-w0.5"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent (../shared is not beside this clone)")
    path = tmp_path_factory.mktemp("noload") / "noload.parquet"
    run_cli("ingest", next(folder.glob("*_hover_thrust_estimate_0.csv")), "--columns", "hover_thrust", "-o", path)
    return path


@pytest.mark.parametrize("name", FLIGHTS)
def test_real_flight_to_a_controller_that_damps_its_own_swing(name, noload, tmp_path):
    folder = real_flight(name)
    table, hover = ingest(folder, tmp_path, name)
    w = tmp_path
    run_cli("smooth", table, "-o", w / "smooth.parquet")
    run_cli("estimate-mass", hover, "--profile", PROFILE, "--reference", noload, "-o", w / "mass.json")
    length = run_cli("estimate-length", w / "smooth.parquet", "--profile", PROFILE, "-o", w / "length.json",
                     "--json").json()
    mass = run_cli("estimate-mass", hover, "--profile", PROFILE, "--reference", noload, "--json").json()
    run_cli("search", w / "smooth.parquet", "--method", "dmdc", *GRID, *WINDOWS.get(name, ()), "-o", w / "search.parquet",
            "--model", w / "model.json")
    exported = run_cli("export-mpc", w / "model.json", "-o", w / "controller.json", "--mass-estimate", w / "mass.json",
                       "--length-estimate", w / "length.json", "--json").json()
    assert exported["built_on"]["model"] in ("identified", "whitebox") and exported["built_on"]["reason"]
    shaper = run_cli("export-shaper", "--from", w / "controller.json", "-o", w / "shaper.json", "--json").json()
    assert shaper["kind"] == "zvd" and 0.3 < shaper["modes"][0]["frequency_hz"] < 1.0
    schedule, duration = step_test_schedule(3, seed=5)
    (w / "steps.csv").write_text("time_s,vn_sp\n" + "".join(f"{t},{v}\n" for t, v in zip(schedule.time_s, schedule.vn_sp)))
    loop = run_cli("simulate", "-o", w / "fly.parquet", "--schedule", w / "steps.csv", "--duration", f"{duration:.3f}",
                   "--seed", "5", "--length", f"{length['cable_length_m']:.4f}", "--mass",
                   f"{max(mass['payload_mass_kg'], 0.02):.4f}", "--controller", w / "controller.json", "--compare", "pid",
                   "--json").json()["closed_loop"]
    mpc, pid = loop["mpc"], loop["pid"]
    assert mpc["swing_rms_rad"] < 0.8 * pid["swing_rms_rad"], (name, exported["built_on"])
    assert mpc["hold_swing_rms_rad"] < 0.5 * pid["hold_swing_rms_rad"], (name, exported["built_on"])  # no limit cycle
