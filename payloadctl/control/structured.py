"""A structured (grey-box) control model fitted to an identified model.

Data flown under the velocity PID are correlated (the input is a function of the outputs), so
a delay-embedded DMDc/HAVOK model (thesis eqs. 4.4-4.18) predicts well on such data but not
necessarily under another feedback law: its velocity and swing responses can carry spurious,
controllable modes that an aggressive MPC excites. What such models identify robustly is the
swing modes' frequencies. The control model here keeps the physics of a pendulum chain hanging
from the vehicle and takes only its free parameters from the identified model, per axis:

    a'       = (u - a) / tau                                  thrust/attitude lag
    v'       = c0 a + sum_i k_i eta_i                         vehicle velocity
    eta_i''  = -w_i^2 eta_i - 2 z_i w_i eta_i' + b_i a        swing mode i
    swing    = sum_i eta_i

with the two laws every pendulum chain obeys in steady acceleration a (thesis eq. 4.3 is the
one-link case): the cable hangs along the apparent gravity, sum_i b_i / w_i^2 = -1/g, and the
whole system accelerates at a, c0 + sum_i k_i b_i / w_i^2 = 1. The lightly damped swing modes
of the identified model give the number of modes and the starting point; every parameter is
then fitted by least squares to the identified model's own responses to acceleration pulses.
"""

from __future__ import annotations

import math
import os

import numpy as np

from ..errors import DataError
from .mpc import G, VELOCITY_OF, ControlModel

#: a mode counts as a swing mode when damped at most this much and contributing at least
#: SWING_SHARE of the dominant mode's static swing response (swing_mode's ranking)
SWING_DAMPING_MAX = 0.2
SWING_SHARE = float(os.environ.get("SHARE", "0.1"))
#: fit bounds: lag tau [s], damping ratio, frequency within a factor of the identified one
TAU_BOUNDS = (0.005, 0.5)
DAMPING_BOUNDS = (0.0, 0.3)
FREQUENCY_RANGE = 1.5


def swing_modes(A: np.ndarray, B: np.ndarray, C_swing: np.ndarray, ts: float) -> list[dict]:
    """The lightly damped modes of (A, B) that move the swing output (shaper.oscillatory_modes'
    ranking), dominant first: [{omega [rad/s], damping_ratio}]."""
    from .shaper import oscillatory_modes

    modes = [m for m in oscillatory_modes(A, B, C_swing, ts) if m["damping_ratio"] <= SWING_DAMPING_MAX]
    if not modes:
        return []
    top = modes[0]["weight"]
    return [{"omega": 2 * math.pi * m["frequency_hz"] / math.sqrt(1.0 - m["damping_ratio"] ** 2),
             "damping_ratio": max(m["damping_ratio"], 0.0)} for m in modes if m["weight"] >= SWING_SHARE * top]


def continuous_axis(tau: float, omegas, zetas, b, k) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous (A, B, C) of one axis, state [v, a, eta_1, eta_1', ...], outputs [v, swing];
    b holds all but the last mode's input gains (the lean law gives the last), c0 follows from
    the momentum law."""
    m = len(omegas)
    w2 = np.asarray(omegas, dtype=float) ** 2
    b = np.append(np.asarray(b, dtype=float), 0.0)
    b[-1] = (-1.0 / G - np.sum(b[:-1] / w2[:-1])) * w2[-1]
    k = np.asarray(k, dtype=float)
    c0 = 1.0 - np.sum(k * b / w2)
    n = 2 + 2 * m
    A = np.zeros((n, n))
    A[0, 1] = c0
    A[1, 1] = -1.0 / tau
    for i in range(m):
        j = 2 + 2 * i
        A[0, j] = k[i]
        A[j, j + 1] = 1.0
        A[j + 1, j] = -w2[i]
        A[j + 1, j + 1] = -2.0 * zetas[i] * omegas[i]
        A[j + 1, 1] = b[i]
    Bc = np.zeros((n, 1))
    Bc[1, 0] = 1.0 / tau
    C = np.zeros((2, n))
    C[0, 0] = 1.0
    C[1, 2::2] = 1.0
    return A, Bc, C


def discretise(A: np.ndarray, B: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order hold."""
    from scipy.linalg import expm

    n, m = B.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n], block[:n, n:] = A * ts, B * ts
    phi = expm(block)
    return phi[:n, :n], phi[:n, n:]


def pulse_input(ts: float, period: float) -> np.ndarray:
    """The fit's excitation [m/s^2]: a 1 s pulse, and after two swing periods a pulse of a
    third of a period the other way, then four periods at rest."""
    short = max(int(round(period / 3 / ts)), 1)
    gap = int(round(2 * period / ts))
    u = np.concatenate([np.ones(int(round(1.0 / ts))), np.zeros(gap), -np.ones(short), np.zeros(int(round(4 * period / ts)))])
    return u


def response(A, B, C, u) -> np.ndarray:
    """Outputs (T, ny) from rest under input u (T,)."""
    x = np.zeros(A.shape[0])
    out = np.empty((len(u), C.shape[0]))
    for t, ut in enumerate(u):
        out[t] = C @ x
        x = A @ x + B[:, 0] * ut
    return out


def fit_axis(A, B, C, ts: float, iv: int, isw: int, column: int) -> dict:
    """Fit one axis's structured model to input `column`'s responses of the identified (A, B, C)
    in velocity output iv and swing output isw."""
    from scipy.optimize import least_squares

    modes = swing_modes(A, B[:, [column]], C[[isw]], ts)
    if not modes:
        raise DataError("the identified model has no lightly damped swing mode to build a structured control model from")
    modes.sort(key=lambda m: m["omega"])
    m = len(modes)
    period = 2 * math.pi / modes[0]["omega"]
    u = pulse_input(ts, period)
    target = response(A, B[:, [column]], C[[iv, isw]], u)
    scale = np.sqrt(np.mean(target ** 2, axis=0)) + 1e-9
    w0 = np.array([md["omega"] for md in modes])
    # start: the one-link split of the lean among modes (b_i ~ -w_i^2 / (m g)), a light payload (k ~ 0.2 g / m)
    x0 = np.concatenate([[0.06], w0, [md["damping_ratio"] for md in modes], -w0[:-1] ** 2 / (m * G), np.full(m, 0.2 * G / m)])
    lo = np.concatenate([[TAU_BOUNDS[0]], w0 / FREQUENCY_RANGE, np.full(m, DAMPING_BOUNDS[0]), np.full(m - 1, -np.inf),
                         np.full(m, -np.inf)])
    hi = np.concatenate([[TAU_BOUNDS[1]], w0 * FREQUENCY_RANGE, np.full(m, DAMPING_BOUNDS[1]), np.full(m - 1, np.inf),
                         np.full(m, np.inf)])
    x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)

    def unpack(x):
        return x[0], x[1:1 + m], x[1 + m:1 + 2 * m], x[1 + 2 * m:3 * m], x[3 * m:4 * m]

    def residual(x):
        Ad, Bd = discretise(*continuous_axis(*unpack(x))[:2], ts)
        got = response(Ad, Bd, continuous_axis(*unpack(x))[2], u)
        return ((got - target) / scale).ravel()

    sol = least_squares(residual, x0, bounds=(lo, hi), x_scale="jac")
    tau, omegas, zetas, b, k = unpack(sol.x)
    fit_error = float(np.sqrt(np.mean(sol.fun ** 2)))
    return {"tau_s": float(tau), "omega": omegas.tolist(), "damping_ratio": zetas.tolist(), "b": b.tolist(),
            "k": k.tolist(), "fit_nrmse": fit_error}


def axis_matrices(params: dict, ts: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Discrete (A, B, C) of one axis from fit_axis's parameters."""
    A, B, C = continuous_axis(params["tau_s"], params["omega"], params["damping_ratio"], params["b"], params["k"])
    Ad, Bd = discretise(A, B, ts)
    return Ad, Bd, C


def structured_model(model: ControlModel, axes_params: list | None = None) -> ControlModel:
    """The structured control model of `model` (one fitted axis per input, block-diagonal), or
    of given per-axis parameters. Outputs are ordered velocities first, then swings."""
    iv_of, isw_of = [], []
    for name in model.inputs:
        vel = VELOCITY_OF[name][0]
        swing = "swing_" + vel[1:]
        if vel not in model.outputs or swing not in model.outputs:
            raise DataError(f"a structured control model needs outputs {vel} and {swing} for input {name}")
        iv_of.append(model.outputs.index(vel))
        isw_of.append(model.outputs.index(swing))
    if axes_params is None:
        axes_params = [fit_axis(model.A, model.B, model.C, model.ts, iv, isw, j) for j, (iv, isw) in enumerate(zip(iv_of, isw_of))]
    blocks = [axis_matrices(p, model.ts) for p in axes_params]
    nu = len(blocks)
    sizes = [b[0].shape[0] for b in blocks]
    n = sum(sizes)
    A, B, C = np.zeros((n, n)), np.zeros((n, nu)), np.zeros((2 * nu, n))
    M = np.zeros((n, 2 * nu))
    states, outputs = [], [None] * (2 * nu)
    off = 0
    for j, ((Ad, Bd, Cd), size) in enumerate(zip(blocks, sizes)):
        sl = slice(off, off + size)
        A[sl, sl], B[sl, j] = Ad, Bd[:, 0]
        C[j, sl], C[nu + j, sl] = Cd[0], Cd[1]
        M[off, j] = 1.0  # a steady velocity
        M[off + 2, nu + j] = 1.0  # a steady swing angle, in the first mode
        vel = VELOCITY_OF[model.inputs[j]][0]
        outputs[j], outputs[nu + j] = vel, "swing_" + vel[1:]
        axis = vel[1:]
        states += [vel, f"a{axis}"] + [s for i in range(size // 2 - 1) for s in (f"mode{i + 1}_{axis}", f"mode{i + 1}_{axis}_rate")]
        off += size
    u_bar = np.asarray(model.u_bar, dtype=float)
    provenance = dict(model.provenance, control_model="structured", structured_fit=axes_params)
    return ControlModel(A, B, C, M, outputs, list(model.inputs), model.ts, u_bar, "state", None, states, provenance)
