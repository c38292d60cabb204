"""Ingest of the real Honeybee flights in ../shared/real-flights (skipped where absent)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from conftest import EXAMPLES, real_flight, run_cli

from payloadctl.logs import read_log
from payloadctl.store.flight import read_flight

pytestmark = pytest.mark.real
HONEYBEE = EXAMPLES / "honeybee.toml"
THESIS = {  # canonical column -> (processed.csv column, factor to SI)
    "vn": ("vel.x", 1), "ve": ("vel.y", 1), "vd": ("vel.z", 1),
    "vn_sp": ("vel_sp.x", 1), "ve_sp": ("vel_sp.y", 1), "vd_sp": ("vel_sp.z", 1),
    "an_sp": ("acc_sp.x", 1), "ae_sp": ("acc_sp.y", 1), "ad_sp": ("acc_sp.z", 1),
    "swing_n": ("angle.y", np.pi / 180), "swing_e": ("angle.x", -np.pi / 180),
}  # fmt: skip
FLIGHTS = ["noload-w0.5", "dp-l1.0-0.6-w0.5", "l0.5-mp0.2-w0.5", "l0.5-mp0.2-w0.5-xy", "l1.0-mp0.1-w0.5", "l1.0-mp0.2-w0.5"]


@pytest.mark.parametrize("name", FLIGHTS)
def test_every_processed_csv_ingests_through_the_thesis_preset(name):
    csv = real_flight(name) / "processed.csv"
    flight = read_log(csv, fmt="thesis-csv")
    ref = pd.read_csv(csv)
    assert flight.ts == 0.03
    np.testing.assert_array_equal(flight.data["time"], ref["time"])  # the grid is kept exactly
    for column, (src, factor) in THESIS.items():
        np.testing.assert_allclose(flight.data[column], ref[src] * factor, rtol=0, atol=1e-15)


def test_thesis_preset_cli_writes_a_readable_table(tmp_path):
    csv = real_flight("l0.5-mp0.2-w0.5") / "processed.csv"
    out = tmp_path / "f.parquet"
    summary = run_cli("ingest", csv, "-o", out, "--json").json()  # detected from its header
    assert summary["format"] == "thesis-csv" and summary["rows"] == len(pd.read_csv(csv))
    flight = read_flight(out)
    assert flight.meta["source"]["format"] == "thesis-csv"
    assert flight.meta["history"][-1]["stage"] == "ingest"
    assert np.isclose(flight.data["swing_n"].mean(), 0, atol=1e-3)  # thesis removed the mean already


def test_hover_thrust_from_ulog2csv_file_and_folder(tmp_path):
    folder = real_flight("noload-w0.5")
    csv = next(folder.glob("*_hover_thrust_estimate_0.csv"))
    ref = pd.read_csv(csv)
    out = tmp_path / "h.parquet"
    run_cli("ingest", csv, "--columns", "hover_thrust", "-o", out)
    flight = read_flight(out)
    assert list(flight.data.columns) == ["time", "hover_thrust"]
    t = ref["timestamp"].to_numpy() * 1e-6
    assert flight.data["time"].iloc[0] == pytest.approx(t[0])
    np.testing.assert_allclose(flight.data["hover_thrust"], np.interp(flight.data["time"], t, ref["hover_thrust"]), atol=1e-12)
    # a folder of ulog2csv files gives the same table
    by_folder = read_log(folder, columns=["hover_thrust"], fmt="ulog-csv")
    np.testing.assert_array_equal(by_folder.data["hover_thrust"], flight.data["hover_thrust"])


def test_ulog_reproduces_the_thesis_extraction(tmp_path):
    """Every column of noload-w0.5/processed.csv from the raw ULog, within 1e-5 (SI units)."""
    folder = real_flight("noload-w0.5")
    ulg = folder / "log_120_2021-8-20-09-13-54.ulg"
    out = tmp_path / "x.parquet"
    run_cli("ingest", ulg, "--profile", HONEYBEE, "--start", "696.469359331476", "--end", "755.929359331476", "-o", out)
    flight = read_flight(out)
    ref = pd.read_csv(folder / "processed.csv")
    assert len(flight.data) == len(ref)
    np.testing.assert_allclose(flight.data["time"], ref["time"], rtol=0, atol=1e-9)
    for column, (src, factor) in THESIS.items():
        err = np.abs(flight.data[column] - ref[src] * factor).max()
        assert err < 1e-5, (column, err)
    # the 0.2 s ULog dropout at 719.4 s is bridged and listed
    assert len(flight.meta["gaps"]) == 1 and 719 < flight.meta["gaps"][0][0] < 720
    assert flight.meta["source"]["format"] == "ulog"
    assert flight.meta["profile"]["name"] == "honeybee"
    assert flight.meta["px4_parameters"]["THR_MDL_FAC"] == 0.0


def test_double_pendulum_segment_auto_shows_the_swing(tmp_path):
    folder = real_flight("dp-l0.5-0.62-w0.5-random")
    ulg = next(folder.glob("log_124_*.ulg"))
    out = tmp_path / "dp.parquet"
    summary = run_cli("ingest", ulg, "--profile", HONEYBEE, "--segment", "auto", "-o", out, "--json").json()
    flight = read_flight(out)
    t = flight.data["time"].to_numpy()
    assert t[-1] - t[0] > 30  # most of the 68 s log, without take-off and landing
    assert 285.3 < t[0] and t[-1] < 353.6 and summary["segment_span"]
    swing = flight.data[["swing_n", "swing_e"]].to_numpy()
    assert np.degrees(swing.std(0)).min() > 3  # swinging by degrees, not sensor noise
    x = swing[:, 0] - swing[:, 0].mean()
    spectrum = np.abs(np.fft.rfft(x))
    freq = np.fft.rfftfreq(len(x), flight.ts)
    assert 0.2 < freq[np.argmax(spectrum)] < 1.5  # pendulum frequencies of a 0.5 + 0.62 m double pendulum


def test_a_joystick_log_without_a_profile_names_the_option(tmp_path):
    """The swing sensor's calibration is the profile's: without --profile, one line naming the log
    and the option (exit 2), and no output."""
    from conftest import run_cli_here

    ulg = next(real_flight("dp-l0.5-0.62-w0.5-random").glob("log_124_*.ulg"))
    out = tmp_path / "dp.parquet"
    r = run_cli_here("ingest", ulg, "-o", out, check=2)
    assert r.stderr.count("\n") == 1 and str(ulg) in r.stderr and "--profile" in r.stderr
    assert not out.exists()
