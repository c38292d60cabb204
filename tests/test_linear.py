"""The equations linear.py keeps once for the whole package (issue 23): the zero-order hold and its
numpy expm, the Riccati iteration (control and dual), the mode analysis; each against scipy or a
closed form."""

import math

import numpy as np
import pytest
from scipy.linalg import expm as scipy_expm
from scipy.linalg import solve_discrete_are

from payloadctl.linear import discrete_mode, expm, oscillatory_modes, riccati_iteration, zero_order_hold
from payloadctl.whitebox.cart_pendulum import cart_pendulum_continuous
from payloadctl.whitebox.swing_estimate import SwingObserver


@pytest.mark.parametrize("scale", [1e-3, 1.0, 40.0])
def test_expm_matches_scipy(scale):
    m = np.random.default_rng(1).normal(size=(5, 5)) * scale
    assert np.allclose(expm(m), scipy_expm(m), rtol=1e-12, atol=1e-14 * np.abs(scipy_expm(m)).max())


def test_zero_order_hold_of_the_cart_pendulum_matches_the_block_exponential():
    a, b = cart_pendulum_continuous(0.796, 0.2, 1.0, damping=0.05)
    A, B = zero_order_hold(a, b, 0.03)
    phi = scipy_expm(np.block([[a, b], [np.zeros((1, 4))]]) * 0.03)
    assert np.allclose(A, phi[:3, :3], rtol=0, atol=1e-14) and np.allclose(B, phi[:3, 3:], rtol=0, atol=1e-14)
    # a double integrator held over ts: the textbook (A, B)
    A, B = zero_order_hold([[0.0, 1.0], [0.0, 0.0]], [0.0, 1.0], 0.5)
    assert np.allclose(A, [[1.0, 0.5], [0.0, 1.0]]) and np.allclose(B, [[0.125], [0.5]])


def test_riccati_iteration_solves_the_control_and_the_dual_equation():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(4, 4)) * 0.5
    B, C = rng.normal(size=(4, 2)), rng.normal(size=(1, 4))
    Q, R = np.eye(4), np.diag([0.5, 2.0])
    X, converged = riccati_iteration(A, B, Q, R)
    assert converged and np.allclose(X, solve_discrete_are(A, B, Q, R), rtol=1e-8)
    W, V = np.diag([0.1, 0.2, 0.3, 0.4]), np.array([[0.05]])
    S, converged = riccati_iteration(A.T, C.T, W, V)  # a Kalman filter's prior covariance
    assert converged and np.allclose(S, solve_discrete_are(A.T, C.T, W, V), rtol=1e-8)
    _, converged = riccati_iteration(np.diag([1.5, 0.5]), np.zeros((2, 1)), np.eye(2), np.eye(1))
    assert not converged  # an unstable mode no input reaches: no stabilising solution


def test_the_swing_observer_gain_is_the_steady_kalman_gain():
    params = {"ratio": 0.25, "drag": 0.0, "length_m": 1.0, "zeta": 0.02, "process_rad_s": 0.3, "noise_rad": 0.01}
    observer = SwingObserver(params, 0.03)
    H = np.array([[1.0, 0.0, 1.0]])
    Q = np.diag([1e-12, 0.3 ** 2, SwingObserver.OFFSET_WALK ** 2]) * 0.03
    prior = solve_discrete_are(observer.A.T, H.T, Q, np.array([[1e-4]]))
    gain = (prior @ H.T / (H @ prior @ H.T + 1e-4))[:, 0]
    assert np.allclose(observer.gain, gain, rtol=1e-6)
    assert math.isclose(observer.std, math.sqrt((prior - np.outer(gain, H @ prior))[0, 0]), rel_tol=1e-6)


def test_oscillatory_modes_recover_a_damped_oscillator_and_rank_the_swing_first():
    ts, swing, loop = 0.03, (0.8, 0.03), (2.0, 0.7)  # (frequency_hz, damping_ratio)
    blocks = []
    for f, zeta in (swing, loop):
        w = 2 * math.pi * f / math.sqrt(1 - zeta ** 2)
        blocks.append(np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]]))
    a = np.zeros((4, 4))
    a[:2, :2], a[2:, 2:] = blocks
    A, B = zero_order_hold(a, [0.0, 1.0, 0.0, 1.0], ts)
    modes = oscillatory_modes(A, B, np.array([[1.0, 0.0, 1.0, 0.0]]), ts)
    assert [(round(m["frequency_hz"], 9), round(m["damping_ratio"], 9)) for m in modes] == [swing, loop]
    assert math.isclose(sum(m["weight"] for m in modes), 1.0) and modes[0]["weight"] > 0.9
    z = np.exp(complex(-0.1, 2 * math.pi) * ts)
    assert math.isclose(discrete_mode(z, ts)["period_s"], 1.0) and math.isclose(discrete_mode(z, ts)["frequency_hz"], 1.0)


def test_the_method_names_a_model_file_may_carry_are_the_methods():
    """store.model refuses a model whose method linear.METHOD_NAMES lacks: the names are the method objects'."""
    from payloadctl.linear import METHOD_NAMES
    from payloadctl.models.methods import METHODS

    assert tuple(METHODS) == METHOD_NAMES
