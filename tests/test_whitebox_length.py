"""estimate-length: the thesis's FFT method and the equation-error regression, on simulated flights
(known truth) and synthetic signals; bad input exits 3."""

import tomllib

import numpy as np
import pandas as pd
import pytest

from conftest import EXAMPLES
from payloadctl.errors import DataError
from payloadctl.sim import SimParams, random_step_schedule, simulate
from payloadctl.store.estimates import read_length_estimate, write_mass_estimate
from payloadctl.store.flight import write_flight
from payloadctl.table import Flight, new_meta
from payloadctl.whitebox import length as wl

PROFILE = EXAMPLES / "honeybee.toml"


def sim_flight(length, wind=1.0, duration=90.0, seed=1, **kw):
    params = SimParams(length=length, mass=0.2, wind_mean=wind, **kw)
    return simulate(params, random_step_schedule(duration, seed=seed), duration, seed=seed).to_flight(0.03)


@pytest.mark.parametrize("length", [0.5, 1.0, 2.0])
def test_regression_within_3_percent_with_controller_and_wind(length):
    d = sim_flight(length).data
    est = wl.regression_length(d.swing_n.to_numpy(), d.vn.to_numpy(), 0.03, 41)
    assert est.effective_length_m == pytest.approx(length, rel=0.03)
    assert est.r_squared > 0.7
    # the thesis's FFT method on the same flight: the controller shifts the swing frequency
    fft = wl.fft_length(d.swing_n.to_numpy(), d.vn_sp.to_numpy(), 0.03, 0.796, 0.2)
    assert fft.effective_length_m == pytest.approx(length, rel=0.15)
    assert abs(fft.effective_length_m / length - 1) > abs(est.effective_length_m / length - 1)


def test_fft_peak_interpolation_and_eq_4_3_on_a_decaying_swing():
    ts, f0 = 0.03, 0.5373
    t = np.arange(0, 60, ts)
    vsp = np.where(t >= 5.0, 1.0, 0.0)
    swing = np.where(t >= 5.0, 0.2 * np.exp(-0.02 * (t - 5)) * np.sin(2 * np.pi * f0 * (t - 5)), 0.0)
    est = wl.fft_length(swing, vsp, ts, 0.796, 0.2, skip_s=3.0)
    assert est.peaks_hz[0] == pytest.approx(f0, abs=2e-3)  # bins are 0.01 Hz: interpolation refines
    assert est.effective_length_m == pytest.approx(float(wl.length_from_frequency(f0, 0.796, 0.2)), rel=1e-2)
    assert not est.double_pendulum_like
    assert wl.length_from_frequency(wl.pendulum_frequency_hz(1.3, 0.796, 0.3), 0.796, 0.3) == pytest.approx(1.3)


def test_two_separated_peaks_say_double_pendulum():
    ts = 0.03
    t = np.arange(0, 60, ts)
    vsp = np.where(t >= 2.0, 1.0, 0.0)
    swing = np.where(t >= 2.0, 0.2 * np.sin(2 * np.pi * 0.47 * t) + 0.12 * np.sin(2 * np.pi * 1.05 * t), 0.0)
    est = wl.fft_length(swing, vsp, ts, 0.796, 0.3)
    assert est.double_pendulum_like
    assert sorted(round(f, 2) for f in est.peaks_hz) == [0.47, 1.05]


def test_velocity_steps_find_ramped_setpoint_changes():
    v = np.zeros(1000)
    v[100:104] = [0.25, 0.5, 0.75, 1.0]
    v[104:600] = 1.0
    v[600:] = -1.0
    v[800:] += 0.001  # setpoint jitter is not a step
    assert wl.velocity_steps(v, 0.03) == [(99, 103), (599, 600)]


def test_percent_error_is_thesis_eq_7_1_and_effective_double_length():
    assert wl.percent_error(1.0, 0.8) == pytest.approx(20.0)
    assert wl.error_words(1.0, 0.8) == "20.0 % shorter than the truth"
    assert wl.error_words(0.5, 0.903) == "80.6 % longer than the truth"  # printed as "-80.6 %" before issue 21
    assert wl.effective_double_length(0.2, 1.0, 0.1, 0.6) == pytest.approx(1.2)


def _write(tmp_path, flight, name="flight.parquet"):
    path = tmp_path / name
    write_flight(path, flight)
    return path


def test_cli_calibrate_then_estimate_subtracts_offset(tmp_path, cli):
    # a pivot 0.08 m below the centre of mass lengthens the effective swing: calibration removes it
    cal = _write(tmp_path, sim_flight(1.0, pivot_offset=0.08, seed=2), "cal.parquet")
    other = _write(tmp_path, sim_flight(1.5, pivot_offset=0.08, seed=3), "other.parquet")
    out = tmp_path / "calibrated.toml"
    before = PROFILE.read_bytes()
    r = cli("estimate-length", cal, "--profile", PROFILE, "--calibrate-known-length", "1.0", "-o", out, "--json").json()
    assert PROFILE.read_bytes() == before
    offset = tomllib.loads(out.read_text())["rigging"]["length_offset_m"]
    assert offset == pytest.approx(r["effective_length_m"] - 1.0) and r["cable_length_m"] == pytest.approx(1.0)
    length_json = tmp_path / "length.json"
    r = cli("estimate-length", other, "--profile", out, "--true-length", "1.5", "-o", length_json, "--json").json()
    assert r["cable_length_m"] == pytest.approx(r["effective_length_m"] - offset)
    assert abs(r["error_percent"]) < 3.0
    doc = read_length_estimate(length_json)
    assert doc["method"] == "regression" and doc["cable_length_m"] == r["cable_length_m"]
    mass = tmp_path / "mass.json"
    write_mass_estimate(mass, {"payload_mass_kg": 0.2, "std_kg": 0.01, "vehicle_mass_kg": 0.796})
    fft = cli("estimate-length", other, "--profile", out, "--method", "fft", "--mass-estimate", mass, "--json").json()
    assert fft["method"] == "fft" and len(fft["peaks_hz"]) == 2 and fft["payload_mass_kg"] == 0.2


def _table(tmp_path, n=3000, step=True, drop=()):
    t = np.arange(n) * 0.03
    cols = {"time": t, "vn": np.zeros(n), "vn_sp": np.where((t > 10) & step, 1.0, 0.0),
            "swing_n": 0.1 * np.sin(2 * np.pi * 0.5 * t)}
    return _write(tmp_path, Flight(pd.DataFrame({k: v for k, v in cols.items() if k not in drop}),
                                   new_meta(0.03, {"name": "synthetic", "sha256": None, "format": "test"})))


@pytest.mark.parametrize("case, args, message", [
    ("no swing", dict(drop=("swing_n",)), "swing_n"),
    ("no step", dict(step=False), "no velocity step"),
    ("too short", dict(n=450), "too short"),
])
def test_bad_input_exits_3_with_message(tmp_path, cli, case, args, message):
    path = _table(tmp_path, **args)
    r = cli("estimate-length", path, "--profile", PROFILE, "--method", "fft", "--payload-mass", "0.2",
            "-o", tmp_path / "out.json", check=3)
    assert message in r.stderr and str(path) in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "out.json").exists()


def test_fft_without_payload_mass_is_a_usage_error(tmp_path, cli):
    r = cli("estimate-length", _table(tmp_path), "--profile", PROFILE, "--method", "fft", check=2)
    assert "--payload-mass" in r.stderr


def test_regression_rejects_flat_swing():
    with pytest.raises(DataError, match="barely swings"):
        wl.regression_length(np.zeros(2000), np.zeros(2000), 0.03, 41)
