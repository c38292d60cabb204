"""`--segment auto` keeps the flight: the airborne part between take-off and landing, climbs and
descents between position steps included, less the slack-cable ends (logs.segment.flight_span)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from payloadctl.logs import read_log
from payloadctl.px4_modes import LOITER, POSCTL

sys.path.insert(0, str(Path(__file__).parent))
from conftest import EXAMPLES, run_cli  # noqa: E402


@pytest.fixture(scope="module")
def position_step_log(tmp_path_factory):
    """A 65 s simulated log like the held-back real one: 10 s on the ground, take-off, position
    steps at 5 m with climbs to 8 m and descents between them (PX4 in AUTO_LOITER there, POSCTL on
    the steps), landing at 55 s, 10 s on the ground: about 45 s in the air."""
    from payloadctl.logs.ulog_writer import write_sim_ulog
    from payloadctl.sim import Schedule, SimParams, simulate
    from payloadctl.store.profile import read_profile

    result = simulate(SimParams(), Schedule.steps([(12.0, 1.0), (20.0, -1.0), (34.0, 1.0), (42.0, 0.0)]), 65.0, seed=3)
    t = result.log["time"] - result.log["time"][0]
    height = np.interp(t, [0, 10, 14, 24, 28, 32, 36, 51, 55, 65], [0, 0, 5, 5, 8, 8, 5, 5, 0, 0])
    result.raw["position"][:, 2] = -height
    steps = ((t >= 14) & (t < 24)) | ((t >= 36) & (t < 51))
    result.raw["custom_mode"] = np.where(steps, POSCTL, LOITER)
    path = tmp_path_factory.mktemp("segment") / "steps.ulg"
    with open(path, "wb") as fh:
        write_sim_ulog(fh, result, read_profile(EXAMPLES / "honeybee.toml"))
    return path, float(result.log["time"][0])


def test_segment_auto_keeps_the_airborne_part_of_a_position_step_flight(position_step_log, tmp_path):
    path, t0 = position_step_log
    out = run_cli("ingest", path, "--profile", EXAMPLES / "honeybee.toml", "--segment", "auto",
                  "-o", tmp_path / "f.parquet", "--json")
    kept = out.json()["segment_auto"]
    assert kept["take_off"] - t0 == pytest.approx(10.16, abs=0.03)  # 0.2 m up at 1.25 m/s
    assert kept["landing"] - t0 == pytest.approx(54.84, abs=0.03)
    assert kept["trimmed_start_s"] == pytest.approx(1.04, abs=0.05)  # to 1.5 m: the payload hangs clear
    assert kept["trimmed_end_s"] == pytest.approx(1.04, abs=0.05)
    assert kept["kept_s"] == pytest.approx(42.6, abs=0.1) and kept["logged_s"] == pytest.approx(65.0, abs=0.1)
    assert "kept 42.6 s of 65.0 s logged" in out.stderr and "take-off at" in out.stderr and "slack cable" in out.stderr
    flight = read_log(path, None, columns=["vn"], segment="auto")
    assert flight.data["time"].iloc[-1] - flight.data["time"].iloc[0] == pytest.approx(42.6, abs=0.1)


def test_a_hover_at_constant_height_is_flight_throughout(tmp_path):
    """A simulated log that starts and ends in the air (no take-off in it): kept whole, nothing trimmed."""
    from payloadctl.logs.ulog_writer import write_sim_ulog
    from payloadctl.sim import Schedule, SimParams, simulate
    from payloadctl.store.profile import read_profile

    result = simulate(SimParams(), Schedule.steps([(2.0, 1.0)]), 12.0)
    with open(tmp_path / "hover.ulg", "wb") as fh:
        write_sim_ulog(fh, result, read_profile(EXAMPLES / "honeybee.toml"))
    flight = read_log(tmp_path / "hover.ulg", None, columns=["vn"], segment="auto")
    kept = flight.meta["history"][-1]["params"]["segment_auto"]
    assert kept["take_off"] is None and kept["landing"] is None and kept["trimmed_start_s"] == 0.0
    assert kept["kept_s"] == pytest.approx(12.0, abs=0.05)
