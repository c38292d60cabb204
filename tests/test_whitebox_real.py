"""White-box estimates on the real Honeybee flights (../shared/real-flights; skipped where absent).

Length: calibrate the rigging offset once on l1.0-mp0.2-w0.5, then the regression must be within
5 % on every other single-pendulum flight (the thesis's FFT was 19-32 % off). Mass: RLS against
the no-load flight; the numbers document the battery-sag limit (see docs/formats.md)."""

import tomllib

import numpy as np
import pandas as pd
import pytest

from conftest import EXAMPLES, real_flight
from payloadctl.logs import read_log
from payloadctl.store.flight import write_flight
from payloadctl.whitebox import length as wl
from payloadctl.whitebox import mass as wm

pytestmark = pytest.mark.real
SINGLE = ["l1.0-mp0.1-w0.5", "l0.5-mp0.2-w0.5", "l0.5-mp0.2-w0.5-xy"]


def truth(name):
    return tomllib.loads((real_flight(name) / "flight.toml").read_text())


def hover_samples(name):
    """The flight's ulog2csv hover_thrust_estimate, samples with valid = 0 dropped."""
    csv = next(real_flight(name).glob("*_hover_thrust_estimate_0.csv"))
    data = pd.read_csv(csv)
    hover = np.where(data["valid"].to_numpy() == 1, data["hover_thrust"].to_numpy(), np.nan)
    return wm.hover_samples(data["timestamp"].to_numpy() * 1e-6, hover)


def test_regression_with_rigging_offset_within_5_percent(tmp_path, cli):
    cal = tmp_path / "cal.parquet"
    write_flight(cal, read_log(real_flight("l1.0-mp0.2-w0.5") / "processed.csv", fmt="thesis-csv"))
    profile = tmp_path / "calibrated.toml"
    r = cli("estimate-length", cal, "--profile", EXAMPLES / "honeybee.toml", "--calibrate-known-length", "1.0",
            "-o", profile, "--json").json()
    offset = tomllib.loads(profile.read_text())["rigging"]["length_offset_m"]
    assert offset == pytest.approx(r["effective_length_m"] - 1.0) and 0.0 < offset < 0.1
    for name in SINGLE:
        d = read_log(real_flight(name) / "processed.csv", fmt="thesis-csv").data
        est = wl.regression_length(d.swing_n.to_numpy(), d.vn.to_numpy(), 0.03, 41)
        fft = wl.fft_length(d.swing_n.to_numpy(), d.vn_sp.to_numpy(), 0.03, 0.796, truth(name)["mp"])
        length = truth(name)["l"]
        assert abs(wl.percent_error(length, est.effective_length_m - offset)) < 5.0, name
        assert abs(wl.percent_error(length, fft.effective_length_m)) > 5.0, name  # the thesis's method is off
        assert not fft.double_pendulum_like


def test_fft_sees_two_modes_on_the_double_pendulum():
    d = read_log(real_flight("dp-l1.0-0.6-w0.5") / "processed.csv", fmt="thesis-csv").data
    fft = wl.fft_length(d.swing_n.to_numpy(), d.vn_sp.to_numpy(), 0.03, 0.796, 0.3)
    assert fft.double_pendulum_like and fft.peaks_hz[1] > 2 * fft.peaks_hz[0]


def test_both_length_methods_name_the_double_pendulum(tmp_path, cli):
    """Issue 21: the regression (the default) says double pendulum where the FFT does, and not on
    a single pendulum; its second mode is the FFT's (about 1.2 Hz on the shared double pendulum)."""
    for name, double in [("dp-l1.0-0.6-w0.5", True), ("l1.0-mp0.2-w0.5", False)]:
        table = tmp_path / f"{name}.parquet"
        write_flight(table, read_log(real_flight(name) / "processed.csv", fmt="thesis-csv"))
        r = cli("estimate-length", table, "--profile", EXAMPLES / "honeybee.toml", "--true-length",
                str(truth(name)["l"] if "l" in truth(name) else truth(name)["l1"]), "--json")
        doc = r.json()
        assert doc["double_pendulum_like"] is double, name
        assert ("double pendulum" in r.stderr) is double
        if double:
            assert 1.0 < doc["peaks_hz"][1] < 1.4 and doc["peaks_hz"][0] < 0.6
        human = cli("estimate-length", table, "--profile", EXAMPLES / "honeybee.toml", "--true-length", "1.0").stderr
        assert "than the truth (eq. 7.1" in " ".join(human.split())


def test_mass_against_noload_reference_documents_the_sag_limit():
    ref = wm.reference_hover_thrust(hover_samples("noload-w0.5"))
    errors = {}
    for name in ["l1.0-mp0.1-w0.5", "l1.0-mp0.2-w0.5", "l0.5-mp0.2-w0.5", "dp-l1.0-0.6-w0.5"]:
        est = wm.estimate_payload_mass(hover_samples(name), 0.796, ref)
        errors[name] = est.payload_mass_kg - truth(name)["mp"]
        # RLS without forgetting is the mean of the per-sample observations
        assert est.payload_mass_kg == pytest.approx(np.mean(0.796 * (hover_samples(name).hover_thrust / ref - 1)), rel=1e-6)
    # linear thrust: every flight under-estimated, by 0.03-0.1 kg (battery state, thrust curve)
    assert all(-0.1 < e < -0.02 for e in errors.values()), errors
