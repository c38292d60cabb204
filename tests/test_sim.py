"""The simulator's physics, controller, sensors and schedules, checked against known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from payloadctl.errors import SettingError
from payloadctl.sim import Schedule, SimParams, random_step_schedule, simulate
from payloadctl.constants import GRAVITY

#: a frictionless plant with the velocity controller off: free swing
FREE = dict(velocity_control=False, pivot_damping=0.0, vehicle_drag=0.0, payload_drag=0.0,
            sensor_noise_std=0.0, velocity_noise_std=0.0, imu_accel_offset=(0.0, 0.0))


def crossing_period(t: np.ndarray, x: np.ndarray) -> float:
    """Mean period between upward zero crossings (linearly interpolated) [s]."""
    i = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))
    tc = t[i] - x[i] * (t[i + 1] - t[i]) / (x[i + 1] - x[i])
    return float(np.mean(np.diff(tc)))


@pytest.mark.parametrize("axes", ["n", "ne"])
def test_small_swing_period_is_eq_4_3(axes):
    p = SimParams(length=1.0, mass=0.2, axes=axes, initial_swing=(0.02, 0.01 if axes == "ne" else 0.0, 0, 0), **FREE)
    s = simulate(p, Schedule.steps([]), 60.0).truth["signals"]
    expected = 2 * math.pi * math.sqrt(p.length / GRAVITY * p.vehicle_mass / (p.vehicle_mass + p.mass))
    assert crossing_period(s["time"], s["angles"][:, 0]) == pytest.approx(expected, rel=1e-3)


def test_energy_is_conserved_in_a_large_3d_swing():
    p = SimParams(length=0.8, mass=0.3, axes="ne", pivot_offset=0.05, initial_swing=(0.5, 0.3, 0, 0), **FREE)
    s = simulate(p, Schedule.steps([]), 60.0).truth["signals"]
    swing_energy = p.mass * GRAVITY * p.length * (1 - math.cos(0.5) * math.cos(0.3))
    assert np.ptp(s["energy"]) < 1e-3 * swing_energy
    assert np.max(np.abs(s["angles"][:, 1])) > 0.25  # it really swings in 3D


def test_double_pendulum_modes_match_the_linearisation():
    mq, m1, m2, l1, l2 = 0.796, 0.2, 0.1, 0.5, 0.62
    # linearised floating double pendulum, coordinates (x, theta1, theta2)
    M = np.array([[mq + m1 + m2, (m1 + m2) * l1, m2 * l2],
                  [(m1 + m2) * l1, (m1 + m2) * l1 ** 2, m2 * l1 * l2],
                  [m2 * l2, m2 * l1 * l2, m2 * l2 ** 2]])
    K = np.diag([0.0, (m1 + m2) * GRAVITY * l1, m2 * GRAVITY * l2])
    w2, modes = scipy.linalg.eigh(K, M)
    for k in (1, 2):  # start at rest in mode shape k: the swing oscillates at that mode alone
        shape = modes[1:, k] / np.max(np.abs(modes[1:, k])) * 0.01
        p = SimParams(payload="double", length=l1, mass=m1, length2=l2, mass2=m2,
                      initial_swing=(shape[0], 0.0, shape[1], 0.0), **FREE)
        s = simulate(p, Schedule.steps([]), 40.0).truth["signals"]
        omega = 2 * math.pi / crossing_period(s["time"], s["angles"][:, 0])
        assert omega == pytest.approx(math.sqrt(w2[k]), rel=1e-2)


def test_velocity_loop_tracks_steps_and_the_imu_offset_biases_the_setpoint():
    p = SimParams(imu_accel_offset=(0.2, 0.0))
    r = simulate(p, Schedule.steps([(2.0, 1.5)]), 30.0)
    t = r.log["time"] - p.clock_start_s
    late = t > 22.0
    assert np.mean(r.log["vn"][late]) == pytest.approx(1.5, abs=0.03)
    drag = (p.vehicle_drag + p.payload_drag) * 1.5 ** 2  # still air: drag at 1.5 m/s [N]
    assert np.mean(r.log["an_sp"][late]) == pytest.approx(-0.2 + drag / p.total_mass, abs=0.015)
    swing = r.truth["signals"]["swing_n"]
    assert np.max(np.abs(swing[(t > 2) & (t < 8)])) > 0.1  # the step excites a swing
    # the acceleration setpoint changes only on the 50 Hz controller ticks
    changes = np.flatnonzero(np.diff(r.log["an_sp"]) != 0) + 1
    assert np.all(changes % 4 == 0)


def test_hover_thrust_recovers_the_payload_mass_within_2_percent():
    p = SimParams(mass=0.2, wind_mean=0.5)
    r = simulate(p, random_step_schedule(120, seed=3), 120.0, seed=3)
    valid = r.raw["hover_thrust_valid"] > 0
    ht0 = p.vehicle_mass * GRAVITY / p.max_thrust
    assert ht0 == pytest.approx(0.277, abs=0.002)  # the real bare Honeybee hovers at 0.277
    mp = p.vehicle_mass * np.mean(r.log["hover_thrust"][valid]) / ht0 - p.vehicle_mass
    assert mp == pytest.approx(0.2, rel=0.02)


def test_measured_swing_is_the_composition_of_attitude_and_joystick():
    quiet = SimParams(axes="ne", sensor_noise_std=0.0, imu_accel_offset=(0.0, 0.0), wind_mean=1.0)
    r = simulate(quiet, random_step_schedule(20, seed=1, axes="ne"), 20.0, seed=1)
    s = r.truth["signals"]
    tilt = np.degrees(np.arccos(1 - 2 * (r.log["qx"] ** 2 + r.log["qy"] ** 2)))
    assert np.max(tilt) > 5  # the vehicle tilts, so the composition matters
    assert np.max(np.abs(r.raw["joystick_about_y"] - s["swing_n"])) > 0.05
    np.testing.assert_allclose(r.log["swing_n"], s["swing_n"], atol=1e-9)
    np.testing.assert_allclose(r.log["swing_e"], s["swing_e"], atol=1e-9)
    noisy = simulate(SimParams(axes="ne", imu_accel_offset=(0.0, 0.0), wind_mean=1.0),
                     random_step_schedule(20, seed=1, axes="ne"), 20.0, seed=1)
    error = noisy.log["swing_n"] - s["swing_n"]
    assert np.std(error) == pytest.approx(math.radians(0.3), rel=0.3)


def test_external_controller_replaces_the_horizontal_pid():
    class Damper:
        ts = 0.03

        def __init__(self):
            self.calls = []

        def command(self, t, signals):
            self.calls.append((t, dict(signals)))
            return 1.2 * (signals["vn_sp"] - signals["vn"]), 0.25

    ctl = Damper()
    r = simulate(SimParams(axes="ne"), Schedule.steps([(1.0, 1.0, 0.0)]), 12.0, controller=ctl)
    assert len(ctl.calls) == pytest.approx(12.0 / 0.03, abs=2)
    assert set(ctl.calls[0][1]) == {"vn", "ve", "vd", "swing_n", "swing_e", "vn_sp", "ve_sp", "pn", "pe", "pd", "qw", "qx", "qy", "qz",
                                    "an_sp", "ae_sp"}
    t0, _ = ctl.calls[100]
    i = int(round((t0 - r.log["time"][0]) * 200))
    # the acceleration setpoint in effect just before the tick: the previous command, as logged
    assert ctl.calls[100][1]["an_sp"] == r.log["an_sp"][i - 1] and ctl.calls[100][1]["ae_sp"] == 0.25
    np.testing.assert_allclose([ctl.calls[100][1][k] for k in ("qw", "qx", "qy", "qz")],
                               [r.log[k][i] for k in ("qw", "qx", "qy", "qz")], atol=1e-12)  # the logged attitude
    assert r.log["ae_sp"][i] == 0.25
    assert r.log["an_sp"][i] == pytest.approx(1.2 * (1.0 - ctl.calls[100][1]["vn"]))
    assert np.mean(r.log["vn"][-400:]) > 0.5  # the external loop flew the step
    assert np.all(np.abs(r.log["ad_sp"]) < 1.0)  # vertical stays with the PID


def test_external_controller_nan_leaves_an_axis_to_the_pid_and_can_set_its_velocity():
    """The hook's NaN acceleration hands the axis back to the PID, which tracks the hook's
    velocity setpoint where it gives one (logged as the setpoint), else the schedule's."""

    class Mixed:
        ts = 0.02

        def __init__(self):
            self.calls = []

        def command(self, t, signals):
            self.calls.append((t, dict(signals)))
            return math.nan, math.nan, (0.6 if t > 13.0 else math.nan), math.nan

    hook = Mixed()
    r = simulate(SimParams(axes="ne"), Schedule.steps([(1.0, -1.0, 0.5)]), 24.0, controller=hook)
    t = r.log["time"] - r.log["time"][0]
    when, signals = hook.calls[200]
    i = int(round((when - r.log["time"][0]) * 200))
    for name in ("qw", "qx", "qy", "qz"):  # as the logs carry it
        assert signals[name] == pytest.approx(r.log[name][i], abs=1e-12)
    assert (signals["pn"], signals["pe"]) == pytest.approx(tuple(r.raw["position"][i, :2]), abs=1e-12)
    assert np.all(r.log["vn_sp"][(t > 1.5) & (t < 2.9)] == -1.0) and np.all(r.log["vn_sp"][t > 3.1] == 0.6)
    assert np.all(r.log["ve_sp"][t > 1.5] == 0.5)
    late = t > 20.0
    assert np.mean(r.log["vn"][late]) == pytest.approx(0.6, abs=0.05)
    assert np.mean(r.log["ve"][late]) == pytest.approx(0.5, abs=0.05)


def test_same_seed_same_flight_and_seed_matters():
    a = simulate(SimParams(wind_mean=1.0), random_step_schedule(30, 5), 30.0, seed=5)
    b = simulate(SimParams(wind_mean=1.0), random_step_schedule(30, 5), 30.0, seed=5)
    c = simulate(SimParams(wind_mean=1.0), random_step_schedule(30, 6), 30.0, seed=6)
    for k in a.log:
        np.testing.assert_array_equal(a.log[k], b.log[k])
    assert not np.array_equal(a.log["swing_n"], c.log["swing_n"])


def test_random_schedule_follows_table_4_1():
    s = random_step_schedule(3000, seed=0, axes="ne")
    gaps = np.diff(s.time_s)
    assert 10 <= gaps.min() and gaps.max() <= 25
    assert np.max(np.abs(s.vn_sp)) <= 3 and np.max(np.abs(s.ve_sp)) <= 3
    assert np.max(np.abs(s.vn_sp)) > 2.5 and np.min(np.abs(s.vn_sp)) < 0.5
    big = random_step_schedule(600, seed=0, min_step=2.0, max_step=3.0)
    assert np.all((np.abs(big.vn_sp) >= 2.0) & (np.abs(big.vn_sp) <= 3.0))
    assert random_step_schedule(600, seed=1) == random_step_schedule(600, seed=1)


@pytest.mark.parametrize("kwargs", [dict(length=-1.0), dict(mass=0.0), dict(payload="triple"), dict(axes="x"),
                                    dict(mass=3.0), dict(payload="double", mass2=-0.1)])
def test_impossible_parameters_are_refused(kwargs):
    with pytest.raises(SettingError):
        SimParams(**kwargs)


def test_to_flight_gives_the_canonical_table():
    r = simulate(SimParams(), random_step_schedule(10, 0), 10.0)
    f = r.to_flight(0.03)
    assert f.ts == 0.03 and len(f.data) == 334
    np.testing.assert_allclose(np.diff(f.data["time"]), 0.03, atol=1e-9)
    assert {"vn", "an_sp", "swing_n", "swing_e", "hover_thrust", "qw"} <= set(f.data.columns)
    assert f.meta["ground_truth"]["payload_mass_kg"] == 0.2
    assert "signals" not in f.meta["ground_truth"]
