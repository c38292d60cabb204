"""The linearised pendulum on a cart (thesis sec. 3.5, Fig. 4.1): the white-box plant.

State x = [v_n, swing_n, swing_n_rate] ([m/s, rad, rad/s]), input the acceleration setpoint
a_sp [m/s^2]. Plant-input convention as the simulator's: a_sp becomes a horizontal force
(m_q + m_p) a_sp on the vehicle; the payload hangs from the vehicle's centre of mass on a
massless rigid link of length l. Linearised about the hanging equilibrium (Lagrange):

    dv/dt      = (m_q + m_p)/m_q a_sp + (m_p/m_q) g theta
    d2theta/dt2 = -(m_q + m_p)/(m_q l) a_sp - omega^2 theta - d dtheta/dt

with omega^2 = g/l (m_q + m_p)/m_q (eq. 4.3) and d the damping c/l [1/s].
"""

from __future__ import annotations

import numpy as np

from ..constants import GRAVITY
from ..errors import DataError
from ..linear import zero_order_hold


def cart_pendulum_continuous(vehicle_mass: float, payload_mass: float, length: float,
                             damping: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Continuous (A, B) of the linearised pendulum on a cart; masses [kg], length [m], damping [1/s]."""
    if not (vehicle_mass > 0 and payload_mass >= 0 and length > 0 and damping >= 0):
        raise DataError(
            f"white-box parameters out of range: vehicle mass {vehicle_mass} kg, payload mass {payload_mass} kg, "
            f"length {length} m, damping {damping} 1/s"
        )
    total = vehicle_mass + payload_mass
    a = np.array([
        [0.0, payload_mass / vehicle_mass * GRAVITY, 0.0],
        [0.0, 0.0, 1.0],
        [0.0, -GRAVITY / length * total / vehicle_mass, -damping],
    ])
    b = np.array([[total / vehicle_mass], [0.0], [-total / (vehicle_mass * length)]])
    return a, b


def cart_pendulum(vehicle_mass: float, payload_mass: float, length: float, ts: float,
                  damping: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Discrete (A, B) at step `ts` [s] under a zero-order hold on a_sp."""
    return zero_order_hold(*cart_pendulum_continuous(vehicle_mass, payload_mass, length, damping), ts)


def initial_states(vn: np.ndarray, swing: np.ndarray, starts: np.ndarray, ts: float) -> np.ndarray:
    """[v_n, theta, dtheta/dt] at each start (runs, 3); the rate by backward difference of the angle."""
    starts = np.asarray(starts, dtype=int)
    if np.any(starts < 1):
        raise DataError("a white-box rollout needs one sample before its start for the swing rate")
    rate = (swing[starts] - swing[starts - 1]) / ts
    return np.column_stack([vn[starts], swing[starts], rate])
