"""Shared builders for the MPC tests: a cart pendulum discretised here (independently of
payloadctl.whitebox) and controller documents built from it."""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

G = 9.80665


def cart_pendulum(length=1.0, vehicle_mass=0.796, payload_mass=0.2, ts=0.03):
    """ZOH (A, B) of the linearised pendulum on a cart driven by the acceleration setpoint."""
    M, m, l = vehicle_mass, payload_mass, length
    Ac = np.array([[0, m * G / M, 0], [0, 0, 1], [0, -G * (M + m) / (M * l), 0]])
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
