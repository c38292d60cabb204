"""The compiled time loop: controller ticks, held thrust setpoint, RK4 substeps, log rows."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from .controller import S_ACC, limit_acceleration, pid_tick
from ..constants import GRAVITY
from .plant import NSTATE, derivative, energy

#: columns of the kernel's output rows
OUT_Q, OUT_QD, OUT_F, OUT_ACC_SP, OUT_ACC, OUT_ENERGY = 0, 7, 14, 17, 20, 23
NOUT = 24

#: integer configuration layout
C_RATIO, C_NSUB, C_PID = range(3)
#: float configuration layout: log step [s], mass the thrust setpoint assumes [kg], IMU offset (3) [m/s^2]
F_TS, F_MEST, F_IMU = 0, 1, 2


class KernelInputs(NamedTuple):
    """The flight's inputs per log sample, each (n, 3) north, east, down: the velocity setpoint
    [m/s] (an external prefilter writes it as the flight goes), the wind [m/s] and the noise of
    the velocity estimate [m/s]."""

    velocity_setpoint: np.ndarray
    wind: np.ndarray
    velocity_noise: np.ndarray


class KernelConfig(NamedTuple):
    """What holds for the whole flight: the plant's parameter vector (plant.P_* layout), its
    active coordinates (bool, 7), the velocity gains (controller.K_* layout) and the integer
    (C_*) and float (F_*) settings."""

    plant_parameters: np.ndarray
    active: np.ndarray
    gains: np.ndarray
    integers: np.ndarray
    floats: np.ndarray


@njit(cache=True)
def run(x, S, i0, i1, inputs, config, ext_acc, out):
    """Advance state x (and controller state S) over log samples i0..i1-1 of `inputs`
    (KernelInputs) under `config` (KernelConfig), writing out[i].

    Row i holds the state at sample i and the acceleration setpoint in effect from it.
    At every `ratio`-th sample the velocity PID ticks (if enabled) on the measured
    velocity x' + velocity_noise[i]; a finite ext_acc[k] replaces the horizontal a_sp of axis k
    (0 north, 1 east) from sample i0 on (the external controller's tick), whatever the PID's
    tick grid; NaN leaves the axis to the PID.
    """
    v_sp, wind, v_noise = inputs.velocity_setpoint, inputs.wind, inputs.velocity_noise
    plant_parameters, active, K, icfg, fcfg = config.plant_parameters, config.active, config.gains, config.integers, config.floats
    ts = fcfg[F_TS]
    h = ts / icfg[C_NSUB]
    n = x.shape[0]
    k1, k2, k3, k4, xt = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    W = np.zeros((12, 7))
    F_sp = np.empty(3)
    vmeas = np.empty(3)
    control_ts = ts * icfg[C_RATIO]
    for i in range(i0, i1):
        tick = i % icfg[C_RATIO] == 0
        if tick and icfg[C_PID]:
            for k in range(3):
                vmeas[k] = x[7 + k] + v_noise[i, k]
            pid_tick(vmeas, v_sp[i], S, K, control_ts, ext_acc)
        external = False
        for k in range(2):  # in effect from the sample it was computed at, not from the PID's next tick
            if not np.isnan(ext_acc[k]):
                S[S_ACC + k] = ext_acc[k]
                external = True
        if tick or external:
            limit_acceleration(S[S_ACC:S_ACC + 3], K)
        for k in range(3):
            F_sp[k] = fcfg[F_MEST] * (S[S_ACC + k] + fcfg[F_IMU + k])
        F_sp[2] -= fcfg[F_MEST] * GRAVITY
        for s in range(icfg[C_NSUB]):
            derivative(x, F_sp, wind[i], plant_parameters, active, k1, W)
            if s == 0:
                out[i, OUT_Q:OUT_Q + NSTATE] = x
                out[i, OUT_ACC_SP:OUT_ACC_SP + 3] = S[S_ACC:S_ACC + 3]
                out[i, OUT_ACC:OUT_ACC + 3] = k1[7:10]
                out[i, OUT_ENERGY] = energy(x, plant_parameters)
            for j in range(n):
                xt[j] = x[j] + 0.5 * h * k1[j]
            derivative(xt, F_sp, wind[i], plant_parameters, active, k2, W)
            for j in range(n):
                xt[j] = x[j] + 0.5 * h * k2[j]
            derivative(xt, F_sp, wind[i], plant_parameters, active, k3, W)
            for j in range(n):
                xt[j] = x[j] + h * k3[j]
            derivative(xt, F_sp, wind[i], plant_parameters, active, k4, W)
            for j in range(n):
                x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
