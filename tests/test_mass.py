"""estimate-mass: RLS on the hover thrust, thrust curves, simulated flights with known payloads."""

import numpy as np
import pandas as pd
import pytest

from conftest import EXAMPLES
from payloadctl.errors import DataError
from payloadctl.sim import SimParams, random_step_schedule, simulate
from payloadctl.store.estimates import read_mass_estimate
from payloadctl.store.flight import write_flight
from payloadctl.table import Flight, new_meta
from payloadctl.whitebox import mass as wm

PROFILE = EXAMPLES / "honeybee.toml"


@pytest.fixture
def cli():
    """`payloadctl ARGS` through the entry point's main in this process (conftest.run_cli_here)."""
    from conftest import run_cli_here

    return run_cli_here


def test_rls_without_forgetting_is_batch_least_squares_and_forgetting_tracks():
    rng = np.random.default_rng(0)
    t = np.arange(500) * 0.1
    phi = np.stack([np.ones_like(t), t], 1)
    y = 0.2 + 0.001 * t + rng.normal(0, 0.01, len(t))
    history, P = wm.rls(phi, y)
    batch, *_ = np.linalg.lstsq(phi, y, rcond=None)
    np.testing.assert_allclose(history[-1], batch, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(P, np.linalg.inv(phi.T @ phi), rtol=1e-4)
    jump = np.where(np.arange(500) < 250, 0.1, 0.3)
    tracked, _ = wm.rls(np.ones((500, 1)), jump, forgetting=0.95)
    assert tracked[-1, 0] == pytest.approx(0.3, abs=1e-6)


@pytest.mark.parametrize("fac", [0.0, 0.5])
def test_thrust_curve_recovers_mass_exactly(fac):
    M, mp = 0.796, 0.25
    # hover thrust u solves (1-f) u + f u^2 = k (M + mp) g with the bare vehicle at u0
    u0 = 0.28
    target = wm.thrust(np.asarray(u0), fac) * (M + mp) / M
    u = u0 * (M + mp) / M if fac == 0 else (-(1 - fac) + np.sqrt((1 - fac) ** 2 + 4 * fac * target)) / (2 * fac)
    t = np.arange(0, 60, 0.03)
    samples = wm.hover_samples(t, np.full_like(t, u), settle_s=0)
    est = wm.estimate_payload_mass(samples, M, u0, fac)
    assert est.payload_mass_kg == pytest.approx(mp, rel=1e-9)
    assert est.samples_used == len(t)


def test_trend_model_removes_a_linear_sag():
    t = np.arange(0, 200, 0.03)
    samples = wm.hover_samples(t, 0.31 * (1 + 0.0004 * t), settle_s=0)
    ref = wm.reference_hover_thrust(wm.hover_samples(t, 0.28 * (1 + 0.0004 * t), settle_s=0), "trend")
    est = wm.estimate_payload_mass(samples, 0.796, ref, sag="trend")
    assert est.payload_mass_kg == pytest.approx(0.796 * (0.31 / 0.28 - 1), rel=1e-6)
    assert est.sag_rate_kg_per_s > 0


def test_hover_samples_drop_settling_and_manoeuvres():
    t = np.arange(0, 30, 0.03)
    u = np.where(t < 1, np.nan, 0.3)
    acc = np.zeros((len(t), 3))
    acc[500:600, 0] = 2.0
    s = wm.hover_samples(t, u, acc, settle_s=5.0, max_accel=1.0)
    assert s.time[0] >= 6.0 - 1e-9 and s.dropped_manoeuvre == 100
    with pytest.raises(DataError, match="hover samples"):
        wm.hover_samples(t[:100], u[:100], settle_s=5.0)


def _sim_table(tmp_path, payload, mass, name, seed):
    params = SimParams(payload=payload, mass=mass, length=1.0, wind_mean=0.5)
    flight = simulate(params, random_step_schedule(120.0, seed=seed), 120.0, seed=seed).to_flight(0.03)
    path = tmp_path / name
    write_flight(path, flight)
    return path


@pytest.mark.parametrize("mass", [0.1, 0.3])
def test_cli_mass_within_2_percent_on_simulated_flights(tmp_path, cli, mass):
    noload = _sim_table(tmp_path, "none", 0.2, "noload.parquet", seed=4)
    loaded = _sim_table(tmp_path, "single", mass, "loaded.parquet", seed=5)
    out = tmp_path / "mass.json"
    png = tmp_path / "mass.png"
    run = cli("estimate-mass", loaded, "--profile", PROFILE, "--reference", noload, "-o", out, "--plot", png, "--json")
    r = run.json()
    assert r["payload_mass_kg"] == pytest.approx(mass, rel=0.02)
    assert 0 < r["statistical_std_kg"] < 0.02 * mass
    # the profile's linear thrust curve is an assumption: a quadratic one reads about twice the mass, and
    # the uncertainty says so (issue 21: the real double pendulum read 29% low with +/- 0.011 kg printed)
    low, high = r["thrust_curve_range_kg"]
    assert not r["thrust_curve_calibrated"] and low == pytest.approx(r["payload_mass_kg"]) and 1.8 * low < high < 2.6 * low
    assert r["std_kg"] == pytest.approx(np.hypot(r["statistical_std_kg"], (high - low) / 2))
    assert "thrust curve is uncalibrated" in run.stderr and "--calibrate-known-mass" in run.stderr
    doc = read_mass_estimate(out)
    assert doc["payload_mass_kg"] == r["payload_mass_kg"] and doc["vehicle_mass_kg"] == 0.796
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_cli_mass_bad_input(tmp_path, cli):
    t = np.arange(1000) * 0.03
    path = tmp_path / "nothrust.parquet"
    write_flight(path, Flight(pd.DataFrame({"time": t, "vn": np.zeros_like(t)}),
                              new_meta(0.03, {"name": "x", "sha256": None, "format": "test"})))
    r = cli("estimate-mass", path, "--profile", PROFILE, "--reference", path, check=3)
    assert "hover_thrust" in r.stderr
    r = cli("estimate-mass", path, "--profile", PROFILE, check=2)
    assert "--reference" in r.stderr


def test_px4_thrust_model_reads_thr_mdl_fac_from_the_ulog(tmp_path):
    """With [thrust] model = "px4" and no factor in the profile, the ULog's THR_MDL_FAC is used."""
    from conftest import EXAMPLES, FIXTURES, run_cli

    profile = tmp_path / "px4.toml"
    profile.write_text((EXAMPLES / "honeybee.toml").read_text().replace('model = "linear"', 'model = "px4"'))
    for name in ("single-l1.0-mp0.2", "noload"):
        run_cli("ingest", FIXTURES / f"{name}.ulg", "--profile", profile, "-o", tmp_path / f"{name}.parquet")
    out = run_cli("estimate-mass", tmp_path / "single-l1.0-mp0.2.parquet", "--profile", profile,
                  "--reference", tmp_path / "noload.parquet", "--json").json()
    assert out["thrust_curve_source"] == "log parameter THR_MDL_FAC"
    assert out["thr_mdl_fac"] == 0.0
    assert abs(out["payload_mass_kg"] - 0.2) < 0.004


def test_voltage_compensation_removes_the_battery_state():
    """Thrust follows u V: a reference on a flat, sagging pack and a payload flight on a fresh one
    bias the plain hover-thrust ratio; the effective throttle u V / V_ref does not."""
    M, mp, u_nominal = 0.796, 0.3, 0.277  # bare hover thrust at 16 V
    t = np.arange(0, 90, 0.03)
    v_ref_flight, v_flight = 14.8 - 0.008 * t, 16.4 - 0.012 * t  # [V]
    ref = wm.hover_samples(t, u_nominal * 16.0 / v_ref_flight, settle_s=0, voltage=v_ref_flight)
    loaded = wm.hover_samples(t, u_nominal * (M + mp) / M * 16.0 / v_flight, settle_s=0, voltage=v_flight)
    plain = wm.estimate_payload_mass(loaded, M, wm.reference_hover_thrust(ref))
    assert plain.payload_mass_kg < mp - 0.07  # 30 % low, as on the Honeybee's flat-battery reference
    v_ref = float(np.median(ref.voltage))
    comp_ref, comp = wm.compensate_voltage(ref, v_ref), wm.compensate_voltage(loaded, v_ref)
    np.testing.assert_allclose(comp_ref.hover_thrust, u_nominal * 16.0 / v_ref, rtol=1e-12)  # constant over the sag
    assert wm.estimate_payload_mass(comp, M, wm.reference_hover_thrust(comp_ref)).payload_mass_kg == pytest.approx(mp, rel=1e-9)
    with pytest.raises(DataError, match="battery voltage"):
        wm.compensate_voltage(wm.hover_samples(t, np.full_like(t, 0.3), settle_s=0), 16.0)
    # a sample without a voltage is dropped as invalid
    gappy = np.where(t < 20, np.nan, v_flight)
    assert wm.hover_samples(t, np.full_like(t, 0.3), settle_s=0, voltage=gappy).dropped_invalid == int((t < 20).sum())


def _battery_log(tmp_path, name, battery_v0, seed, ext, **kw):
    """A 60 s simulated flight on a battery, written by the real writer and ingested."""
    from conftest import run_cli_here

    log = tmp_path / f"{name}.{ext}"
    run_cli_here("simulate", "--battery", battery_v0, "--duration", 60, "--seed", seed, "-o", log, *kw.get("args", ()))
    run_cli_here("ingest", log, "--profile", PROFILE, "-o", tmp_path / f"{name}.parquet")
    return tmp_path / f"{name}.parquet"


def test_cli_mass_voltage_compensated_with_a_flat_reference_battery(tmp_path, cli):
    """The no-load reference flown on a nearly flat pack (as log_120), the payload on a fresh one,
    each sagging under load: the plain ratio reads 0.3 kg as 0.22, the compensated one within 2 %."""
    ref = _battery_log(tmp_path, "ref", 14.8, 10, "ulg", args=("--payload", "none"))
    loaded = _battery_log(tmp_path, "loaded", 16.4, 23, "tlog", args=("--mass", 0.3))
    r = cli("estimate-mass", loaded, "--profile", PROFILE, "--reference", ref, "--json").json()
    assert r["voltage_compensation"]["applied"] and 13.5 < r["voltage_compensation"]["v_ref_v"] < 14.8
    assert r["payload_mass_kg"] == pytest.approx(0.3, rel=0.02)
    off = cli("estimate-mass", loaded, "--profile", PROFILE, "--reference", ref, "--no-voltage-compensation", "--json").json()
    assert not off["voltage_compensation"]["applied"] and off["voltage_compensation"]["reason"] == "--no-voltage-compensation"
    assert off["payload_mass_kg"] < 0.25
    # a reference without battery_v: the plain ratio, saying why
    from conftest import FIXTURES

    plain = cli("estimate-mass", loaded, "--profile", PROFILE, "--reference", FIXTURES / "noload.parquet", "--json").json()
    assert not plain["voltage_compensation"]["applied"]
    assert plain["voltage_compensation"]["reason"] == f"no battery_v in {FIXTURES / 'noload.parquet'}"
    # PX4's own battery scaling already compensated the hover-thrust estimate: not twice
    from payloadctl.store.flight import read_flight

    scaled = read_flight(loaded)
    scaled.meta["px4_parameters"] = {"MC_BAT_SCALE_EN": 1}
    write_flight(tmp_path / "scaled.parquet", scaled)
    r = cli("estimate-mass", tmp_path / "scaled.parquet", "--profile", PROFILE, "--reference", ref, "--json").json()
    assert not r["voltage_compensation"]["applied"] and "MC_BAT_SCALE_EN" in r["voltage_compensation"]["reason"]
    assert r["payload_mass_kg"] == off["payload_mass_kg"]


def test_the_mass_plot_holds_the_truth_and_the_thrust_curve_range():
    """Issue 21: the shared double pendulum read 0.213 kg for 0.3 kg, its truth line off the axis."""
    from payloadctl.plotting.whitebox import mass_axis_limits

    low, high = mass_axis_limits(0.213, 0.011, 0.3)
    assert low < 0.213 and high > 0.3
    low, high = mass_axis_limits(0.213, 0.011, 0.3, (0.213, 0.49))
    assert low < 0.213 and high > 0.49
