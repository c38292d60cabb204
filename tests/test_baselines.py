"""The measuring instrument of the closed loop: honest metrics against the unshaped reference,
the simulator's external-command timing, the disturbance scenario and shaper controller files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from payloadctl.control.closed_loop import fly, metrics, step_response_metrics
from payloadctl.sim import Schedule, SimParams, disturbance_scenario, simulate

from conftest import run_cli_here


def test_step_metrics_overshoot_classes_and_hold_oscillation():
    """Steps of 1, 2 and -3.5 m/s, each answered by an underdamped second-order response
    (overshoot exp(-zeta pi / sqrt(1 - zeta^2))); the last hold also carries a sustained
    0.1 m/s sine, whose RMS over the last 4 s is 0.1 / sqrt(2)."""
    dt = 0.005
    t = np.arange(0, 60, dt)
    times, levels = [5.0, 20.0, 35.0], [1.0, 3.0, -0.5]
    ref = np.zeros_like(t)
    v = np.zeros_like(t)
    zeta, wn = 0.3, 3.0
    wd = wn * math.sqrt(1 - zeta**2)
    prev = 0.0
    for t0, level in zip(times, levels):
        ref[t >= t0] = level
        tau = np.clip(t - t0, 0, None)
        resp = 1 - np.exp(-zeta * wn * tau) * (np.cos(wd * tau) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * tau))
        v = np.where(t >= t0, prev + (level - prev) * resp, v)
        prev = level
    v = v + np.where(t >= 40.0, 0.1 * np.sin(2 * math.pi * 1.0 * t), 0.0)
    m = step_response_metrics(t, v, ref)
    overshoot = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    first, second = m["per_step"][0], m["per_step"][1]
    assert [s["class"] for s in m["per_step"]] == ["<1.5", "1.5-3", ">3"]
    assert first["overshoot_pct"] == pytest.approx(overshoot, abs=0.05)
    assert second["overshoot_pct"] == pytest.approx(overshoot, abs=0.05)
    assert first["hold_s"] == pytest.approx(15.0, abs=dt)
    assert m["per_step"][2]["hold_velocity_error_rms_mps"] == pytest.approx(0.1 / math.sqrt(2), rel=1e-3)
    assert first["hold_velocity_error_rms_mps"] < 1e-4
    # 5% settling: the last exit from the band, within the envelope's entry ln(20 / sqrt(1 - zeta^2)) / (zeta wn)
    envelope = math.log(20 / math.sqrt(1 - zeta**2)) / (zeta * wn)
    for step in m["per_step"]:
        assert 0.8 * envelope < step["settling_time_s"] <= envelope + dt
    assert set(m["classes"]) == {"<1.5", "1.5-3", ">3"} and m["classes"][">3"]["steps"] == 1
    # settling is capped at the hold: a response that never gets there counts its whole hold
    stuck = step_response_metrics(t, 0.5 * ref, ref)
    assert stuck["per_step"][0]["settling_time_s"] == pytest.approx(first["hold_s"])
    assert stuck["per_step"][0]["rise_time_s"] == pytest.approx(first["hold_s"])


class _Ramp:
    """An external controller whose k-th command is 0.01 k m/s^2, every 0.03 s."""

    ts = 0.03

    def __init__(self):
        self.k = 0

    def command(self, t, signals):
        self.k += 1
        return 0.01 * (self.k - 1), 0.0


def test_external_command_reaches_the_plant_at_the_sample_it_is_computed_at():
    p = SimParams(sensor_noise_std=0.0, velocity_noise_std=0.0)
    r = simulate(p, Schedule.steps([]), duration=1.0, controller=_Ramp())
    a = np.asarray(r.log["an_sp"])
    ticks = np.arange(0, len(a) - 1, 6)  # 0.03 s at the 200 Hz log: not on the PID's 4-sample grid
    assert a[ticks] == pytest.approx(0.01 * np.arange(len(ticks)), abs=1e-12)
    assert a[ticks[1:] - 1] == pytest.approx(0.01 * np.arange(len(ticks) - 1), abs=1e-12)


def test_disturbance_scenario_pid_swing_is_dominated_by_the_release():
    base = SimParams(length=1.0)
    p, schedule, duration = disturbance_scenario(base)
    assert duration == 60.0 and not schedule.time_s and p.initial_swing[0] == pytest.approx(math.radians(15))
    full = metrics(fly(p, schedule, duration, seed=3))
    release = metrics(fly(p.__class__(**{**p.__dict__, "gusts": ()}), schedule, duration, seed=3))
    gusts = metrics(fly(base.__class__(**{**base.__dict__, "gusts": p.gusts}), schedule, duration, seed=3))
    assert full["steps"] == 0 and full["rise_time_s"] is None
    assert full["swing_peak_rad"] == pytest.approx(math.radians(15), rel=0.02)
    # PID's slow decay of the release is 95-98 % of its swing RMS (as measured in issue 12)
    assert 0.93 < release["swing_rms_rad"] / full["swing_rms_rad"] <= 1.0
    assert gusts["swing_rms_rad"] < 0.3 * full["swing_rms_rad"]
    calm = metrics(fly(base, schedule, duration, seed=3))
    assert gusts["velocity_error_rms_mps"] > 3 * calm["velocity_error_rms_mps"]  # the gusts push the vehicle off its hover


def _length_estimate(path, length=1.0):
    from payloadctl.store.estimates import write_length_estimate

    write_length_estimate(path, {"cable_length_m": length, "effective_length_m": length, "damping_per_s": None,
                                 "method": "fft", "peaks_hz": [0.55], "vehicle_mass_kg": 0.796, "payload_mass_kg": 0.2})


def test_exported_shaper_round_trips_through_the_runner_and_flies(tmp_path):
    from payloadctl.runner import Runner, ShaperRunner

    _length_estimate(tmp_path / "length.json")
    out = run_cli_here("export-shaper", "--from", tmp_path / "length.json", "--kind", "zvd", "-o", tmp_path / "zvd.json", "--json").json()
    assert len(out["times_s"]) == 3 and out["times_s"][1] == pytest.approx(0.5 / out["modes"][0]["frequency_hz"])
    assert 0.50 < out["modes"][0]["frequency_hz"] < 0.545  # the PID-plus-pendulum mode, below the free 0.557 Hz
    runner = Runner.load(tmp_path / "zvd.json")
    assert isinstance(runner, ShaperRunner) and runner.setpoint == "velocity"
    sched = tmp_path / "steps.csv"
    sched.write_text("time_s,vn_sp\n2,2.5\n17,0\n")
    flown = run_cli_here("simulate", "-o", tmp_path / "t.parquet", "--schedule", sched, "--duration", "30",
                         "--controller", tmp_path / "zvd.json", "--compare", "pid", "--json").json()["closed_loop"]
    assert set(flown) == {"shaper", "pid", "ratio"}
    assert flown["ratio"]["shaper"]["swing_rms_rad"] < 0.5
    assert flown["ratio"]["shaper"]["rise_time_s"] > 1.2  # scored against the unshaped reference: the delay counts
    # an edited file is refused
    doc = json.loads((tmp_path / "zvd.json").read_text())
    doc["shaper"]["amplitudes"][0] += 0.01
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    bad = run_cli_here("simulate", "-o", tmp_path / "t.parquet", "--duration", "5", "--controller", tmp_path / "bad.json", check=3)
    assert "checksum" in bad.stderr or "canonical" in bad.stderr


def test_compare_needs_a_source_and_known_names(tmp_path):
    bad = run_cli_here("simulate", "-o", tmp_path / "t.parquet", "--duration", "5", "--compare", "zv", check=2)
    assert "--controller or --shaper-from" in bad.stderr
    bad = run_cli_here("simulate", "-o", tmp_path / "t.parquet", "--duration", "5", "--compare", "zx", "--shaper-from", "x", check=2)
    assert "unknown controller 'zx'" in bad.stderr
    _length_estimate(tmp_path / "length.json", 2.0)
    out = run_cli_here("simulate", "-o", tmp_path / "t.parquet", "--scenario", "disturbance", "--duration", "20",
                       "--shaper-from", tmp_path / "length.json", "--compare-pid", "--compare", "zv", "--json").json()
    loop = out["closed_loop"]
    assert set(loop) == {"pid", "zv", "ratio"} and out["steps"] == 0
    # a hover: the shaper has nothing to shape, it flies exactly as PID
    assert loop["ratio"]["zv"]["swing_rms_rad"] == pytest.approx(1.0, abs=1e-9)


def test_profile_velocity_gains_retune_the_shaper(tmp_path):
    """A stiffer velocity loop in the profile's [velocity_controller] moves the closed-loop mode."""
    from payloadctl.cli.common import DEFAULT_PROFILE

    _length_estimate(tmp_path / "length.json")
    stiff = tmp_path / "stiff.toml"
    stiff.write_text(DEFAULT_PROFILE.read_text() + "\n[velocity_controller]\np_xy = 4.0\n")
    base = run_cli_here("export-shaper", "--from", tmp_path / "length.json", "-o", tmp_path / "a.json", "--json").json()
    other = run_cli_here("export-shaper", "--from", tmp_path / "length.json", "-o", tmp_path / "b.json", "--profile", stiff,
                         "--json").json()
    assert other["modes"][0]["frequency_hz"] < base["modes"][0]["frequency_hz"] - 0.01
    bad = tmp_path / "bad.toml"
    bad.write_text(DEFAULT_PROFILE.read_text() + "\n[velocity_controller]\np_z = 4.0\n")
    res = run_cli_here("export-shaper", "--from", tmp_path / "length.json", "-o", tmp_path / "c.json", "--profile", bad, check=3)
    assert "velocity_controller.p_z" in res.stderr and "bad.toml" in res.stderr and not (tmp_path / "c.json").exists()
