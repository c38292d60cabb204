"""The simulator's fixtures (fixtures/*.ulg, .tlog, .mcap of the same flights) ingest to the same
table and recover the simulated signals stored in the matching .parquet."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import EXAMPLES, FIXTURES

from payloadctl.logs import read_log
from payloadctl.store.flight import read_flight
from payloadctl.store.profile import read_profile

FLIGHTS = ["single-l0.5-mp0.2-ne", "double-l1.0-0.6"]
#: RMS tolerance against the simulator's own table (logged at 50 Hz, then resampled to 0.03 s)
RMS = {"vn": 0.01, "ve": 0.01, "vd": 0.01, "vn_sp": 0.03, "ve_sp": 0.03, "an_sp": 0.08, "ae_sp": 0.08, "ad_sp": 0.06,
       "swing_n": 0.004, "swing_e": 0.004, "hover_thrust": 5e-4, "qw": 1e-3, "qx": 1e-3, "qy": 1e-3, "qz": 1e-3}  # fmt: skip
ADC_COUNT_RAD = np.radians(0.039)  # the ULog carries the joystick as 12-bit counts


@pytest.fixture(scope="module", params=FLIGHTS)
def ingested(request):
    name = request.param
    missing = [ext for ext in ("ulg", "tlog", "mcap", "parquet") if not (FIXTURES / f"{name}.{ext}").is_file()]
    if missing:
        pytest.skip(f"fixture {name}.{{{','.join(missing)}}} not generated (fixtures/make.sh)")
    profile = read_profile(EXAMPLES / "honeybee.toml")
    return name, {ext: read_log(FIXTURES / f"{name}.{ext}", profile) for ext in ("ulg", "tlog", "mcap")}


def test_every_format_gives_the_same_table(ingested):
    _, flights = ingested
    ulg, tlog, mcap = flights["ulg"], flights["tlog"], flights["mcap"]
    assert list(ulg.data.columns) == list(tlog.data.columns) == list(mcap.data.columns)
    np.testing.assert_array_equal(ulg.data["time"], tlog.data["time"])
    for column in ulg.data.columns:
        np.testing.assert_allclose(tlog.data[column], mcap.data[column], atol=1e-6, err_msg=column)  # float32 on both wires
        tol = ADC_COUNT_RAD if column.startswith("swing") else 1e-6
        np.testing.assert_allclose(ulg.data[column], tlog.data[column], atol=tol, err_msg=column)


def test_recovers_the_simulated_signals_and_truth(ingested):
    name, flights = ingested
    sim = read_flight(FIXTURES / f"{name}.parquet")
    for ext, flight in flights.items():
        assert flight.meta["ground_truth"] == sim.meta["ground_truth"], ext
        np.testing.assert_allclose(flight.data["time"], sim.data["time"], atol=1e-9)
        for column, tol in RMS.items():
            truth = sim.data[column].to_numpy()
            if column.startswith("swing"):
                truth = truth - truth.mean()  # the profile's remove_mean
            rms = np.sqrt(np.mean((flight.data[column].to_numpy() - truth) ** 2))
            assert rms < tol, (ext, column, rms)


def test_segment_auto_agrees_across_formats():
    """ULog: vehicle_status; tlog: HEARTBEAT; MCAP (no state topic): the target type_mask pattern."""
    name = "single-l1.0-mp0.2"
    if not all((FIXTURES / f"{name}.{ext}").is_file() for ext in ("ulg", "tlog", "mcap")):
        pytest.skip(f"fixture {name} not generated (fixtures/make.sh)")
    spans = {ext: read_log(FIXTURES / f"{name}.{ext}", columns=["vn"], segment="auto").data["time"].iloc[[0, -1]].tolist() for ext in ("ulg", "tlog", "mcap")}
    assert spans["ulg"] == pytest.approx(spans["tlog"], abs=0.05) and spans["ulg"] == pytest.approx(spans["mcap"], abs=0.05)
