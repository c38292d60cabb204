"""Input shapers: closed-form impulses, zero residual vibration at the design mode, the causal
per-tick form, and the closed-loop swing mode they are tuned to."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from payloadctl.control import shaper as S
from payloadctl.sim.controller import VelocityGains

G = 9.80665


def test_zv_and_zvd_impulses_are_the_closed_form_ones():
    f, zeta = 0.6, 0.05
    K = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    half = 0.5 / f  # half the damped period
    a = S.zv(f, zeta)
    assert a.amplitudes == pytest.approx([1 / (1 + K), K / (1 + K)], abs=1e-12)
    assert a.times_s == pytest.approx([0.0, half], abs=1e-12)
    b = S.zvd(f, zeta)
    assert b.amplitudes == pytest.approx(np.array([1, 2 * K, K * K]) / (1 + K) ** 2, abs=1e-12)
    assert b.times_s == pytest.approx([0.0, half, 2 * half], abs=1e-12)
    assert a.amplitudes[0] == pytest.approx(0.5395, abs=1e-3)  # K = 0.8545 at zeta 0.05


def _oscillator_residual(shaper, f_d, zeta, ts=0.001, duration=30.0):
    """Peak |x| after the shaper's last impulse of a damped oscillator driven by a shaped unit step
    (relative to the unshaped step's), x'' + 2 zeta w x' + w^2 x = w^2 u, deviation from 1."""
    wn = 2 * math.pi * f_d / math.sqrt(1 - zeta**2)
    Ac = np.array([[0, 1], [-wn**2, -2 * zeta * wn]])
    Bc = np.array([[0], [wn**2]])
    E = expm(np.block([[Ac, Bc], [np.zeros((1, 3))]]) * ts)
    A, B = E[:2, :2], E[:2, 2:]
    t = np.arange(0, duration, ts)
    u = shaper.shape(t, (t >= 1.0).astype(float)) if shaper else (t >= 1.0).astype(float)
    x, out = np.zeros(2), []
    for uk in u:
        out.append(x[0])
        x = A @ x + B[:, 0] * uk
    out = np.array(out)
    late = t > 1.0 + (shaper.duration_s if shaper else 0.0) + 0.01
    return float(np.max(np.abs(out[late] - 1.0)))


@pytest.mark.parametrize("kind", ["zv", "zvd"])
def test_shaped_step_leaves_no_residual_vibration_at_the_design_mode(kind):
    f, zeta = 0.55, 0.04
    plain = _oscillator_residual(None, f, zeta)
    shaped = _oscillator_residual(S.design(kind, [{"frequency_hz": f, "damping_ratio": zeta}]), f, zeta)
    assert plain > 0.8  # an unshaped step rings at almost full amplitude
    assert shaped < 0.01 * plain
    # ZVD tolerates a 15 % frequency error far better than ZV
    off = {k: _oscillator_residual(S.design(k, [{"frequency_hz": f * 1.15, "damping_ratio": zeta}]), f, zeta)
           for k in ("zv", "zvd")}
    assert off["zvd"] < 0.5 * off["zv"] < 0.5 * plain


def test_two_mode_shaper_cancels_both_modes():
    a, b = S.zvd(0.5, 0.03), S.zv(1.4, 0.02)
    c = S.two_mode(a, b)
    assert c.amplitudes.sum() == pytest.approx(1.0)
    assert len(c.times_s) == 6 and c.duration_s == pytest.approx(a.duration_s + b.duration_s)
    for f, zeta in ((0.5, 0.03), (1.4, 0.02)):
        assert _oscillator_residual(c, f, zeta) < 0.02 * _oscillator_residual(None, f, zeta)


def test_causal_shaper_matches_the_offline_shaping_of_a_step():
    shaper = S.zvd(0.5, 0.05)  # impulses at 0, 1, 2 s: whole ticks at ts = 0.02
    ts = 0.02
    t = np.arange(0, 6, ts)
    r = np.where(t >= 1.0, 2.0, -0.5)
    causal = S.ShapedSetpoint(shaper, ts)
    got = np.array([causal.step(v) for v in r])
    assert got == pytest.approx(shaper.shape(t, r), abs=1e-12)
    assert got[0] == pytest.approx(-0.5) and got[-1] == pytest.approx(2.0)
    # a fractional delay (0.9 s at 0.03 s: 30 ticks; 1.8 s: 60) and a ramp: exact on the ramp
    ramp = S.ShapedSetpoint(S.zv(1 / 1.85, 0.0), 0.03)  # impulse at 0.925 s, 30.83 ticks
    t = 0.03 * np.arange(200)
    vals = [ramp.step(v) for v in t]
    assert vals[-1] == pytest.approx(t[-1] - 0.5 * 0.925, abs=1e-9)


def test_closed_loop_swing_mode_without_gains_is_the_free_pendulum_and_pid_shifts_it():
    from payloadctl.whitebox.cart_pendulum import cart_pendulum

    M, m, l, ts = 0.796, 0.2, 1.0, 0.03
    A, B = cart_pendulum(M, m, l, ts)
    C = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    free = S.closed_loop_swing_modes(A, B, C, 0, [1], ts, {"p_xy": 0.0, "i_xy": 0.0, "d_xy": 0.0, "veld_lp_hz": 5.0})
    assert free[0]["frequency_hz"] == pytest.approx(math.sqrt(G / l * (M + m) / M) / (2 * math.pi), rel=1e-6)
    assert free[0]["damping_ratio"] == pytest.approx(0.0, abs=1e-6)
    loop = S.closed_loop_swing_modes(A, B, C, 0, [1], ts, VelocityGains())
    # the Honeybee's PID slows the swing and damps it a little (the residual oscillation a shaper must cancel)
    assert 0.50 < loop[0]["frequency_hz"] < 0.545 < free[0]["frequency_hz"]
    assert 0.02 < loop[0]["damping_ratio"] < 0.06
    assert loop[0]["weight"] > 0.9


def test_two_mode_shaper_from_a_length_estimate_shapes_the_second_swing_mode(tmp_path):
    """Issue 21: from a length estimate that names a double pendulum, --kind two-mode shapes its
    second swing mode (the FFT's 1.17 Hz on the shared double pendulum), never the velocity loop's
    well-damped 0.08 Hz mode; a single pendulum's estimate has no second swing mode to shape."""
    from conftest import run_cli
    from payloadctl.store.estimates import write_length_estimate

    doc = {"cable_length_m": 1.3, "effective_length_m": 1.3, "damping_per_s": 0.02, "method": "regression",
           "peaks_hz": [0.44, 1.17], "double_pendulum_like": True, "vehicle_mass_kg": 0.796, "payload_mass_kg": 0.3}
    write_length_estimate(tmp_path / "double.json", doc)
    out = run_cli("export-shaper", "--from", tmp_path / "double.json", "--kind", "two-mode", "-o", tmp_path / "s.json",
                  "--json").json()
    assert out["times_s"][-1] < 3.0  # ZVD at the swing mode (one period, ~2 s) convolved with ZVD at 1.17 Hz (0.85 s)
    shaped = sorted(m["frequency_hz"] for m in out["modes"] if m["damping_ratio"] <= 0.2)
    assert shaped[-1] == pytest.approx(1.17)
    write_length_estimate(tmp_path / "single.json", dict(doc, peaks_hz=[0.44], double_pendulum_like=False))
    r = run_cli("export-shaper", "--from", tmp_path / "single.json", "--kind", "two-mode", "-o", tmp_path / "t.json", check=3)
    assert "needs two swing modes" in r.stderr and not (tmp_path / "t.json").exists()
