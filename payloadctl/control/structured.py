"""A structured (grey-box) control model fitted to an identified model.

Data flown under the velocity PID are correlated (the input is a function of the outputs), so
a delay-embedded DMDc/HAVOK model (thesis eqs. 4.4-4.18) predicts well on such data but not
under another feedback law: its velocity response to the acceleration input drifts (it has
learnt the PID loop's correction), and an MPC that trusts it settles slowly or limit-cycles.
What such models identify robustly is the swing mode. The control model keeps the physics of
a pendulum hanging from the vehicle (thesis sec. 3.5, eq. 4.3) and takes only its free
parameters from the identified model, per axis:

    a'      = (u - a) / tau                          thrust/attitude lag
    v'      = (1 + k / g) a + k theta                vehicle velocity (k = g m_p / m_q)
    theta'' = -w^2 theta - 2 z w theta' - (w^2 / g) a

where the two couplings follow from the laws of a pendulum in steady acceleration a: it hangs
along the apparent gravity (theta = -a / g) and the whole system accelerates at a. The
dominant lightly damped swing mode of the identified model gives the starting (w, z); tau, w,
z and k are then fitted by least squares to the identified model's own responses to
acceleration pulses. One mode even for a double pendulum: its second mode is barely visible
in the upper link's angle, and feedback on a poorly known mode does more harm than good.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import DataError
from ..linear import SWING_DAMPING_MAX, LinearModel, oscillatory_modes, zero_order_hold
from ..constants import GRAVITY


class NoPendulumFitError(DataError):
    """The identified model is no fit for a structured control model (no lightly damped swing mode,
    or pulse responses no pendulum fits): a smeared model, such as an average of several."""

#: fit bounds: lag tau [s], damping ratio, frequency within a factor of the identified one
TAU_BOUNDS = (0.005, 0.5)
DAMPING_BOUNDS = (0.0, 0.3)
FREQUENCY_RANGE = 1.5
#: the guard on a structured fit (issue 21): its pendulum's frequency within this fraction of the
#: identified model's own dominant swing mode, and its damping ratio below SWING_DAMPING_MAX. Fits
#: outside flew limit cycles (1.8-9.4x PID's swing) on simulated flights cut to 15-120 s; chosen on
#: those flights and checked on fresh seeds, payloads and the real flights (benchmarks/bench_own_flight.py)
FREQUENCY_GUARD = 0.05


class SwingModeMismatchError(NoPendulumFitError):
    """The structured pendulum fitted to the pulse responses disagrees with the identified model's
    own dominant swing mode (frequency off by more than FREQUENCY_GUARD, or damping at least
    SWING_DAMPING_MAX): an MPC predicting with it would fight the real swing."""


def dominant_swing_mode(A: np.ndarray, B: np.ndarray, C_swing: np.ndarray, ts: float) -> dict | None:
    """The lightly damped mode of (A, B) that moves the swing output most (linear.oscillatory_modes'
    ranking): {omega [rad/s], damping_ratio}, or None."""
    for m in oscillatory_modes(A, B, C_swing, ts):
        if m["damping_ratio"] <= SWING_DAMPING_MAX:
            zeta = max(m["damping_ratio"], 0.0)
            return {"omega": 2 * math.pi * m["frequency_hz"] / math.sqrt(1.0 - zeta**2), "damping_ratio": zeta}
    return None


def swing_modes_text(A, B, C_swing, ts: float, count: int = 2) -> str:
    """The model's leading swing modes in words, for a refusal: a single well identified model
    shows one lightly damped mode at the pendulum's frequency; an average of models (an
    ensemble) smears it into a well-damped one, which no pendulum fits."""
    modes = oscillatory_modes(A, B, C_swing, ts)[:count]
    if not modes:
        return "it shows no oscillatory mode in the swing"
    return "its leading swing modes: " + ", ".join(
        f"{m['frequency_hz']:.3g} Hz damping {m['damping_ratio']:.2f} ({100 * m['weight']:.0f}% of the swing response)"
        for m in modes) + f" (a well identified model shows one mode damped at most {SWING_DAMPING_MAX})"


def continuous_axis(tau: float, omega: float, zeta: float, k: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous (A, B, C) of one axis, state [v, a, theta, theta'], outputs [v, theta]."""
    A = np.array([[0.0, 1.0 + k / GRAVITY, k, 0.0],
                  [0.0, -1.0 / tau, 0.0, 0.0],
                  [0.0, 0.0, 0.0, 1.0],
                  [0.0, -omega**2 / GRAVITY, -omega**2, -2.0 * zeta * omega]])
    B = np.array([[0.0], [1.0 / tau], [0.0], [0.0]])
    C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    return A, B, C


#: largest normalised RMS residual of a structured fit that is still a model of the same system
#: (fits of identified models of the simulated Honeybee: 0.3-0.5; failed fits 10 or more)
MAX_FIT_NRMSE = 1.0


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
    in velocity output iv and swing output isw: {tau_s, omega_rad_s, damping_ratio, k_mps2_rad, fit_nrmse}."""
    from scipy.optimize import least_squares

    mode = dominant_swing_mode(A, B[:, [column]], C[[isw]], ts)
    if mode is None:
        raise NoPendulumFitError("the identified model has no lightly damped swing mode (damping ratio at most "
                        f"{SWING_DAMPING_MAX}) to build a structured control model from; {swing_modes_text(A, B[:, [column]], C[[isw]], ts)}")
    u = pulse_input(ts, 2 * math.pi / mode["omega"])
    target = response(A, B[:, [column]], C[[iv, isw]], u)
    scale = np.sqrt(np.mean(target**2, axis=0)) + 1e-9
    w0 = mode["omega"]
    lo = np.array([TAU_BOUNDS[0], w0 / FREQUENCY_RANGE, DAMPING_BOUNDS[0], 0.0])
    hi = np.array([TAU_BOUNDS[1], w0 * FREQUENCY_RANGE, DAMPING_BOUNDS[1], 5.0 * GRAVITY])
    x0 = np.clip([0.06, w0, mode["damping_ratio"], 0.2 * GRAVITY], lo + 1e-9, hi - 1e-9)  # a light payload to start

    def residual(x):
        return ((response(*axis_matrices(*x, ts), u) - target) / scale).ravel()

    sol = least_squares(residual, x0, bounds=(lo, hi), x_scale="jac")
    tau, omega, zeta, k = (float(v) for v in sol.x)
    nrmse = float(np.sqrt(np.mean(sol.fun**2)))
    if not nrmse <= MAX_FIT_NRMSE:
        raise NoPendulumFitError(f"the identified model's pulse responses do not fit a pendulum under a thrust lag (normalised "
                        f"RMS residual {nrmse:.3g} > {MAX_FIT_NRMSE}, started from its {mode['omega'] / (2 * math.pi):.3g} Hz "
                        f"mode): the model is no fit for control; {swing_modes_text(A, B[:, [column]], C[[isw]], ts)}")
    fit = {"tau_s": tau, "omega_rad_s": omega, "damping_ratio": zeta, "k_mps2_rad": k, "fit_nrmse": nrmse,
           "mode_omega_rad_s": float(w0), "mode_damping_ratio": float(mode["damping_ratio"])}
    check_swing_mode(fit)
    return fit


def check_swing_mode(fit: dict) -> None:
    """Refuse a structured fit whose pendulum is not the identified model's dominant swing mode
    (SwingModeMismatchError naming both): |omega / omega_mode - 1| <= FREQUENCY_GUARD and damping
    ratio < SWING_DAMPING_MAX (issue 21's guard against limit-cycling controllers)."""
    off = fit["omega_rad_s"] / fit["mode_omega_rad_s"] - 1.0
    if abs(off) > FREQUENCY_GUARD or not fit["damping_ratio"] < SWING_DAMPING_MAX:
        raise SwingModeMismatchError(
            f"the structured pendulum fitted to the identified model ({fit['omega_rad_s'] / (2 * math.pi):.3g} Hz, "
            f"damping {fit['damping_ratio']:.2f}) is not the model's own dominant swing mode "
            f"({fit['mode_omega_rad_s'] / (2 * math.pi):.3g} Hz, damping {fit['mode_damping_ratio']:.2f}): frequency off by "
            f"{100 * abs(off):.0f}% (at most {100 * FREQUENCY_GUARD:.0f}%) or damping at least {SWING_DAMPING_MAX}; "
            "an MPC predicting with it would fight the real swing")


def axis_matrices(tau: float, omega: float, zeta: float, k: float, ts: float):
    """Discrete (A, B, C) of one axis."""
    A, B, C = continuous_axis(tau, omega, zeta, k)
    Ad, Bd = zero_order_hold(A, B, ts)
    return Ad, Bd, C


def _parameters(fit: dict) -> tuple:
    return fit["tau_s"], fit["omega_rad_s"], fit["damping_ratio"], fit["k_mps2_rad"]


#: the horizontal axes a structured controller always flies: (input, velocity, swing output)
AXES = (("an_sp", "vn", "swing_n"), ("ae_sp", "ve", "swing_e"))


def structured_model(model: LinearModel, fits: list | None = None) -> LinearModel:
    """The structured control model of `model` on both horizontal axes, block-diagonal, state
    [vn, an, swing_n, swing_n_rate, ve, ...], outputs [vn, ve, swing_n, swing_e]. An axis the
    identified model has no input for takes the other axis's fit (the pendulum swings alike in
    every horizontal direction), so a north-only model gives a controller that also holds east
    velocity and damps east swing. `fits` (one per axis) skips the fitting."""
    if fits is None:
        by_axis = {}
        for name, vel, swing in AXES:
            if name in model.inputs:
                if vel not in model.outputs or swing not in model.outputs:
                    raise DataError(f"a structured control model needs outputs {vel} and {swing} for input {name}")
                by_axis[name] = fit_axis(model.A, model.B, model.C, model.ts, model.outputs.index(vel),
                                         model.outputs.index(swing), model.inputs.index(name))
        if not by_axis:
            raise DataError(f"a structured control model needs input an_sp or ae_sp (the model has {model.inputs})")
        fits = [by_axis.get(name) or next(iter(by_axis.values())) for name, _, _ in AXES]
    A, B, C, M = np.zeros((8, 8)), np.zeros((8, 2)), np.zeros((4, 8)), np.zeros((8, 4))
    states = []
    for j, (fit, (_, vel, swing)) in enumerate(zip(fits, AXES)):
        Ad, Bd, Cd = axis_matrices(*_parameters(fit), model.ts)
        sl = slice(4 * j, 4 * j + 4)
        A[sl, sl], B[sl, j] = Ad, Bd[:, 0]
        C[j, sl], C[2 + j, sl] = Cd
        M[4 * j, j] = M[4 * j + 2, 2 + j] = 1.0  # a steady velocity; a steady swing angle
        states += [vel, "a" + vel[1:], swing, swing + "_rate"]
    u_bar = np.array([model.u_bar[model.inputs.index(name)] if name in model.inputs else 0.0 for name, _, _ in AXES])
    provenance = dict(model.provenance, control_model="structured", structured_fit=fits)
    return LinearModel(A, B, C, M, [a[1] for a in AXES] + [a[2] for a in AXES], [a[0] for a in AXES], model.ts,
                        u_bar, "state", None, states, provenance)
