"""The condensed MPC: the QP is the stated cost, the terminal cost makes it LQR when
unconstrained, the default horizon follows the swing mode, bounds hold, unstable models."""

from __future__ import annotations

import math

import numpy as np
import pytest

from payloadctl.control.condensed import condense, design_of, prediction_matrices
from payloadctl.control.mpc import cart_pendulum_model, lqr_gain, swing_mode
from payloadctl.linear import delay_model, project_eigenvalues
from payloadctl.runner import Runner

from mpc_helpers import arx_delay_model, cart_pendulum, controller_document

NO_DISTURBANCE = {"disturbance_std": None}


def test_condensed_cost_equals_the_rollout_cost():
    """0.5 z'Pz + q'z + const equals the stage, terminal, input and rate costs of a rollout."""
    doc, _ = controller_document(horizon=12, noise=NO_DISTURBANCE, bounds={"swing_limit_deg": None},
                                 weights={"swing_rate": 0.7})
    d = design_of(doc)
    qp = condense(d)
    A, B, C = d["A"], d["B"], d["C"]
    w, P, N = doc["weights"], np.asarray(d["terminal_cost"]), d["horizon"]
    rng = np.random.default_rng(3)
    x0, r, u_prev = rng.standard_normal(3), np.array([1.3]), np.array([0.4])

    def cost(U):
        x, J, prev = x0, 0.0, u_prev
        for k in range(N):
            J += w["input"] * U[k] ** 2 + w["input_rate"] * (U[k] - prev) ** 2
            prev, before = U[k], x
            x = A @ x + B[:, 0] * U[k]
            if k < N - 1:
                J += w["velocity"] * (C[0] @ x - r[0]) ** 2 + w["swing"] * (C[1] @ x) ** 2
                J += w["swing_rate"] * (C[1] @ (x - before) / doc["ts"]) ** 2
        e = x - d["output_to_state"][:, 0] * r[0]
        return J + e @ P @ e

    q, _, _ = qp.vectors(x0, r, u_prev)
    base = cost(np.zeros(N))
    for _ in range(3):
        U = rng.standard_normal(N)
        assert cost(U) - base == pytest.approx(U @ qp.hessian @ U + 2 * q @ U, rel=1e-9)


def test_prediction_matrices_match_a_simulation():
    A, B = cart_pendulum()
    phi, gam = prediction_matrices(A, B, 5)
    x0, U = np.array([0.2, -0.1, 0.3]), np.array([1.0, -0.5, 0.2, 0.0, 0.7])
    x = x0
    for k in range(5):
        x = A @ x + B[:, 0] * U[k]
        np.testing.assert_allclose(phi[k] @ x0 + gam[k] @ U, x, rtol=1e-12, atol=1e-14)


def test_unconstrained_mpc_is_the_lqr_law():
    """With the Riccati terminal cost and no rate weight, any horizon gives u = -K x."""
    doc, _ = controller_document(horizon=15, noise=NO_DISTURBANCE, with_lqr=True,
                                 weights={"input_rate": 0.0, "input": 0.05, "swing_rate": 0.0},
                                 bounds={"swing_limit_deg": None, "accel_limit": 15.0, "rate_limit": 500.0},
                                 solver={"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 100000})
    runner = Runner(doc)
    K = np.asarray(doc["lqr"]["gain"])
    for x in ([0.3, 0.05, -0.1], [-1.0, 0.0, 0.2]):
        u = runner.solve(x, [0.0], [-0.1])  # previous input inside the rate bound
        assert u[0] == pytest.approx(-0.1 - K[0] @ np.asarray(x), abs=1e-6)


@pytest.mark.parametrize("length, period", [(0.5, 1.27), (1.0, 1.79), (2.0, 2.54)])
def test_default_horizon_is_one_swing_period(length, period):
    """eq. 4.3: omega^2 = g/l (m_q + m_p)/m_q; the horizon covers one period."""
    A, B = cart_pendulum(length)
    mode = swing_mode(cart_pendulum_model(A, B, 0.03))
    assert mode["period_s"] == pytest.approx(period, rel=0.01)
    doc, warnings = controller_document(length)
    assert doc["horizon"] == round(mode["period_s"] / 0.03) and not warnings
    _, warnings = controller_document(length, horizon=int(0.4 * period / 0.03))
    assert "shorter than half the swing period" in warnings[0]


def test_swing_mode_of_a_delay_model():
    """A 2-delay ARX model of the same pendulum has the same swing period."""
    A, B = cart_pendulum(1.0)
    # exact input-output form on y = [v, theta] needs the third state: fit it from a simulation
    q = 3
    Afull, Bfull = arx_delay_model(A, B, np.eye(3)[:2], q)
    mode = swing_mode(delay_model(Afull, Bfull, ["vn", "swing_n"], ["an_sp"], 0.03, [0.0], q))
    assert mode["period_s"] == pytest.approx(1.79, rel=0.01)


def test_soft_swing_bound_caps_the_swing_of_a_step():
    """On the linear plant, a 2.5 m/s step tracked as a step (no reference ramp): bounded at 11.5 deg vs unbounded."""
    A, B = cart_pendulum(1.0)

    def peak(doc):
        runner = Runner(doc)
        x, worst = np.zeros(3), 0.0
        for _ in range(250):
            u = runner.tick({"vn": x[0], "swing_n": x[1]}, [2.5])
            x = A @ x + B[:, 0] * (u[0] + 0.1)
            worst = max(worst, abs(x[1]))
        return math.degrees(worst), x[0]

    bounded, v1 = peak(controller_document(reference_accel=None)[0])
    free, v2 = peak(controller_document(reference_accel=None, bounds={"swing_limit_deg": None})[0])
    assert bounded < 12.0 < free
    assert abs(v1 - 2.5) < 0.05 and abs(v2 - 2.5) < 0.05


def test_unstable_model_is_refused_or_stabilised():
    A, B = cart_pendulum(1.0)
    A = A * 1.01
    model = cart_pendulum_model(A, B, 0.03)
    assert max(abs(np.linalg.eigvals(model.A))) > 1.0
    fixed = project_eigenvalues(model)
    assert max(abs(np.linalg.eigvals(fixed.A))) == pytest.approx(1.0, abs=1e-9)
    K = lqr_gain(fixed.A, fixed.B, np.diag([1.0, 1.0, 0.0]), np.eye(1))
    assert max(abs(np.linalg.eigvals(fixed.A - fixed.B @ K))) < 1.0
