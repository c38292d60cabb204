"""Shared builders for the MPC tests: a cart pendulum discretised here (independently of
payloadctl.whitebox) and controller documents built from it."""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from payloadctl.constants import GRAVITY


def cart_pendulum(length=1.0, vehicle_mass=0.796, payload_mass=0.2, ts=0.03):
    """ZOH (A, B) of the linearised pendulum on a cart driven by the acceleration setpoint."""
    M, m, l = vehicle_mass, payload_mass, length
    Ac = np.array([[0, m * GRAVITY / M, 0], [0, 0, 1], [0, -GRAVITY * (M + m) / (M * l), 0]])
    Bc = np.array([[(M + m) / M], [0], [-(M + m) / (M * l)]])
    E = expm(np.block([[Ac, Bc], [np.zeros((1, 4))]]) * ts)
    return E[:3, :3], E[:3, 3:]


def controller_document(length=1.0, ts=0.03, **kwargs):
    """A sealed controller document for the cart pendulum."""
    from payloadctl.control.mpc import cart_pendulum_model, export_controller
    from payloadctl.store.controller import seal

    A, B = cart_pendulum(length, ts=ts)
    doc, warnings = export_controller(cart_pendulum_model(A, B, ts, u_bar=-0.1), **kwargs)
    return seal(doc), warnings


def arx_delay_model(A, B, C, q, samples=3000, seed=0):
    """(A, B) of a q-delay model x_k = [y_k; ...; y_{k-q+1}] fitted by least squares to a random-input
    simulation of x+ = A x + B u, y = C x (exact when q covers the state)."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(samples)
    x, Y = np.zeros(A.shape[0]), []
    for k in range(samples):
        Y.append(C @ x)
        x = A @ x + B[:, 0] * u[k]
    Y = np.array(Y)
    ny = Y.shape[1]
    rows = np.array([np.concatenate([Y[k - j] for j in range(q)] + [[u[k]]]) for k in range(q - 1, samples - 1)])
    coef = np.linalg.lstsq(rows, Y[q:samples], rcond=None)[0].T
    Ad = np.zeros((ny * q, ny * q))
    Ad[:ny], Ad[ny:, :-ny] = coef[:, :-1], np.eye(ny * q - ny)
    Bd = np.zeros((ny * q, 1))
    Bd[:ny, 0] = coef[:, -1]
    return Ad, Bd
