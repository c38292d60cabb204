"""PX4-like velocity controller (mc_pos_control's velocity PID, v1.11 acceleration form).

    a_sp = K_p (v_sp - v) + integral(K_i (v_sp - v)) - K_d dv/dt,

with dv/dt the derivative of the measured velocity through a first-order low-pass
(MPC_VELD_LP), the horizontal acceleration limited in norm and the vertical one in
[-up_max, down_max]; the integrator is clamped to the same limits (anti-windup).
Default gains are the Honeybee's (parameters of the real flight log noload-w0.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

#: gain vector layout
K_P_XY, K_I_XY, K_D_XY, K_P_Z, K_I_Z, K_D_Z, K_ACC_HOR, K_ACC_UP, K_ACC_DOWN, K_VELD_LP = range(10)
#: controller state layout: integrator (3), filtered dv/dt (3), previous velocity (3), held a_sp (3)
S_INT, S_VDOT, S_VPREV, S_ACC = 0, 3, 6, 9
NSTATE = 12


@dataclass(frozen=True)
class VelocityGains:
    """Velocity-loop gains [1/s, 1/s^2, 1] and limits [m/s^2], PX4 parameter names in comments."""

    p_xy: float = 1.5925  # MPC_XY_VEL_P_ACC
    i_xy: float = 0.79624  # MPC_XY_VEL_I_ACC
    d_xy: float = 0.3185  # MPC_XY_VEL_D_ACC
    p_z: float = 8.3002  # MPC_Z_VEL_P_ACC
    i_z: float = 0.83  # MPC_Z_VEL_I_ACC
    d_z: float = 0.0  # MPC_Z_VEL_D_ACC
    acc_hor_max: float = 5.0  # horizontal acceleration limit [m/s^2]
    acc_up_max: float = 4.0  # MPC_ACC_UP_MAX [m/s^2]
    acc_down_max: float = 3.0  # MPC_ACC_DOWN_MAX [m/s^2]
    veld_lp_hz: float = 5.0  # MPC_VELD_LP [Hz]

    def vector(self) -> np.ndarray:
        return np.array(
            [self.p_xy, self.i_xy, self.d_xy, self.p_z, self.i_z, self.d_z,
             self.acc_hor_max, self.acc_up_max, self.acc_down_max, self.veld_lp_hz],
            dtype=np.float64,
        )


@njit(cache=True)
def limit_acceleration(acc, K):
    """Clamp a_sp in place: horizontal norm, then vertical range (NED: up is negative)."""
    hor = math.sqrt(acc[0] * acc[0] + acc[1] * acc[1])
    if hor > K[K_ACC_HOR]:
        acc[0] *= K[K_ACC_HOR] / hor
        acc[1] *= K[K_ACC_HOR] / hor
    acc[2] = min(max(acc[2], -K[K_ACC_UP]), K[K_ACC_DOWN])


@njit(cache=True)
def pid_tick(v, v_sp, S, K, ts, external):
    """One controller tick: update S in place and leave a_sp in S[S_ACC:S_ACC+3].

    A finite `external[k]` (k = 0 north, 1 east) leaves that horizontal axis's a_sp and
    integrator to an external controller; NaN lets the PID fly it.
    """
    if math.isnan(S[S_VPREV]):
        for k in range(3):
            S[S_VPREV + k] = v[k]
    alpha = 1.0 - math.exp(-2.0 * math.pi * K[K_VELD_LP] * ts)
    for k in range(3):
        raw = (v[k] - S[S_VPREV + k]) / ts
        S[S_VDOT + k] += alpha * (raw - S[S_VDOT + k])
        S[S_VPREV + k] = v[k]
    for k in range(3):
        if k < 2 and not math.isnan(external[k]):
            continue
        p, i, d = (K[K_P_XY], K[K_I_XY], K[K_D_XY]) if k < 2 else (K[K_P_Z], K[K_I_Z], K[K_D_Z])
        err = v_sp[k] - v[k]
        lim = K[K_ACC_HOR] if k < 2 else max(K[K_ACC_UP], K[K_ACC_DOWN])
        S[S_INT + k] = min(max(S[S_INT + k] + i * err * ts, -lim), lim)
        S[S_ACC + k] = p * err + S[S_INT + k] - d * S[S_VDOT + k]
