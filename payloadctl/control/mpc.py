"""Designing a swing-damping MPC from a linear model (pure numpy/scipy, no files).

`export_controller` turns a `linear.LinearModel` (an identified delay-embedded model, thesis eqs.
4.4-4.18, or the white-box cart pendulum) into the content of a controller file: the model in
compact form, a terminal cost from the discrete Riccati equation, a steady-state Kalman gain
for the runner's state estimate, weights, bounds, solver settings and self-test cases.
"""

from __future__ import annotations

import math

import numpy as np

from ..constants import GRAVITY
from ..errors import DataError
from ..linear import UNITS, VELOCITY_OF, LinearModel, oscillatory_modes, riccati_iteration, spectral_radius


DEFAULT_WEIGHTS = {
    "velocity": 3.0,  # per (m/s)^2 per step
    "swing": 1.0,  # per rad^2 per step
    "swing_rate": None,  # per (rad/s)^2 per step; None: SWING_ENERGY_WEIGHT / omega^2 of the identified swing mode
    "input": 0.3,  # per (m/s^2)^2 per step (of the centred command: keeps it gentle, so velocity noise is not amplified)
    "input_rate": 2.0,  # per (m/s^2)^2 change per step
    "slack_quadratic": 2.0e3,  # per rad^2 of swing-bound violation per step (soft: a stiffer bound fights a disturbance hard enough to excite a double pendulum's second mode)
    "slack_linear": 20.0,  # per rad of violation per step (exact-penalty part; keeps an unviolated slack firmly at zero, which ADMM needs to converge fast)
}
#: weight [per rad^2 per step] on the swing rate measured in swing amplitude, (theta_dot / omega)^2: the
#: kinetic part of the swing energy (l theta_dot^2 against g theta^2), so that it damps the residual
#: oscillation alike for short and long cables without penalising the steady lean
SWING_ENERGY_WEIGHT = 100.0
FALLBACK_SWING_RATE = 3.0  # per (rad/s)^2 per step, for a model without an oscillatory swing mode
DEFAULT_BOUNDS = {
    "accel_limit": 3.0,  # m/s^2, symmetric
    "rate_limit": 20.0,  # m/s^3
    "swing_limit_deg": "auto",  # deg, soft; None for no bound; "auto": swing_limit_auto_deg(reference ramp)
}
#: OSQP at this size: check termination every 5 iterations, a fixed rho, warm start from the
#: previous plan shifted by one step (primal and dual), no polishing, no duality-gap test;
#: with the shifted warm start the 1e-3 tolerances fly like 1e-4 at a fraction of the iterations
DEFAULT_SOLVER = {
    "adaptive_rho": False,
    "rho": None,  # None: RHO_PER_VELOCITY_WEIGHT x the velocity weight (ADMM's step follows the cost's scale)
    "check_termination": 5,
    "warm_starting": True,
    "shifted_warm_start": True,
    "polishing": False,
    "eps_abs": 1e-3,
    "eps_rel": 1e-3,
    "check_dualgap": False,
    "max_iter": 1000,
    "verbose": False,
}
#: OSQP's fixed rho per unit of velocity weight: scaling every weight by c scales the QP's cost by c,
#: and rho scaled alike keeps ADMM's iterates (and tick times) the same
RHO_PER_VELOCITY_WEIGHT = 0.1
#: estimator noise model: per-output standard deviations (measurement, and process per step)
DEFAULT_NOISE = {
    "measurement_std": {"vn": 0.02, "ve": 0.02, "swing": 0.01},
    "process_std": {"vn": 0.01, "ve": 0.01, "swing": 0.004},
    "disturbance_std": 0.03,  # m/s^2 per step, None: no disturbance state (fast enough to follow drag as the speed changes)
}
#: the reference generator's ramp [m/s^2], the knob that picks the point on the swing-vs-rise
#: curve: the MPC tracks a ramp of this acceleration toward each new velocity reference (a
#: steady lean of about atan(a/g), 4.7 deg at 0.8), previewed over the horizon, and damps the
#: swing by feedback; lower gives less swing and a slower rise, None tracks the step itself
DEFAULT_REFERENCE_ACCEL = 0.8
#: the smallest automatic soft swing bound [deg]
SWING_LIMIT_MIN_DEG = 10.5


def swing_limit_auto_deg(reference_accel: float | None) -> float:
    """The automatic soft swing bound [deg]: a safety net above the swing the reference asks for,
    twice the ramp's steady lean (the peak of a pendulum released into a constant acceleration a
    is 2 a / g), and at least SWING_LIMIT_MIN_DEG; so the knob is not capped by the bound."""
    if reference_accel is None:
        return SWING_LIMIT_MIN_DEG
    return max(SWING_LIMIT_MIN_DEG, math.degrees(2.0 * math.atan(float(reference_accel) / GRAVITY)))


def cart_pendulum_model(A, B, ts, u_bar=0.0, provenance=None) -> LinearModel:
    """The white-box pendulum on a cart, state [vn, swing_n, swing_n_rate], input an_sp."""
    C = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    M = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    return LinearModel(np.asarray(A, dtype=float), np.asarray(B, dtype=float).reshape(3, 1), C, M,
                       ["vn", "swing_n"], ["an_sp"], float(ts), np.atleast_1d(np.asarray(u_bar, dtype=float)),
                       "state", None, ["vn", "swing_n", "swing_n_rate"], provenance or {})


def roles(model: LinearModel) -> tuple[list, list, list]:
    """(velocity output index per input, swing output indices, reference names)."""
    iv, refs = [], []
    for name in model.inputs:
        if name not in VELOCITY_OF or VELOCITY_OF[name][0] not in model.outputs:
            raise DataError(f"model input {name} has no matching velocity output (needs one of {sorted(VELOCITY_OF)})")
        out, ref = VELOCITY_OF[name]
        iv.append(model.outputs.index(out))
        refs.append(ref)
    isw = [i for i, name in enumerate(model.outputs) if name.startswith("swing")]
    if not isw:
        raise DataError("model has no swing-angle output (swing_*)")
    return iv, isw, refs


def swing_mode(model: LinearModel) -> dict | None:
    """The oscillatory mode that dominates the input-to-swing response: frequency, damping, period.

    Each complex mode is ranked by its static contribution to the swing outputs,
    |C_s v_i| |w_i^T B| / |1 - lambda_i| (linear.oscillatory_modes with `static`).
    """
    _, isw, _ = roles(model)
    modes = oscillatory_modes(model.A, model.B, model.C[isw], model.ts, static=True)
    if not modes or not modes[0].pop("weight") > 0:
        return None
    return modes[0]


def swing_rate_weight(mode: dict | None) -> float:
    """Default swing-rate weight [per (rad/s)^2 per step]: SWING_ENERGY_WEIGHT / omega_d^2 of the swing mode."""
    if mode is None:
        return FALLBACK_SWING_RATE
    omega = 2 * math.pi / mode["period_s"]
    return SWING_ENERGY_WEIGHT / omega**2


#: per-step discount of the fallback terminal cost for models with marginally stable modes
DISCOUNT = 0.999


def riccati(A, B, Q, R, iterations: int = 5000) -> np.ndarray:
    """The solution of the discrete algebraic Riccati equation (terminal cost, LQR, Kalman).

    Where scipy's Schur method fails (eigenvalues on the unit circle, as after --stabilise),
    the Riccati difference equation is iterated from Q to convergence instead; where that
    diverges too (a mode on the unit circle that the input cannot reach but the cost weighs),
    the solution is the discounted cost-to-go, the Riccati solution for (sqrt(DISCOUNT) A, sqrt(DISCOUNT) B)."""
    from scipy.linalg import solve_discrete_are

    try:
        solution = solve_discrete_are(A, B, Q, R)
        if np.all(np.isfinite(solution)):
            return 0.5 * (solution + solution.T)
    except (np.linalg.LinAlgError, ValueError):
        pass
    solution, converged = riccati_iteration(A, B, Q, R, iterations=iterations)
    if converged:
        return solution
    scale = math.sqrt(DISCOUNT) if spectral_radius(A) <= 1.0 + 1e-9 else 0.0
    if scale:
        try:
            solution = solve_discrete_are(scale * A, scale * B, Q, R)
            if np.all(np.isfinite(solution)):
                return 0.5 * (solution + solution.T)
        except (np.linalg.LinAlgError, ValueError):
            pass
    raise DataError("the discrete Riccati equation has no stabilising solution; is the model stabilisable? "
                    "project its eigenvalues onto the unit circle first (stabilise)")


def lqr_gain(A, B, Q, R) -> np.ndarray:
    """K of u = -K (x - x_ref), the unconstrained infinite-horizon special case of the MPC."""
    terminal_cost = riccati(A, B, Q, R)
    return np.linalg.solve(R + B.T @ terminal_cost @ B, B.T @ terminal_cost @ A)


def kalman_gain(model: LinearModel, measurement_std, process_std, disturbance_std=None) -> np.ndarray:
    """Steady-state Kalman gain L of x = x_pred + L (y - C x_pred): process noise enters the
    outputs' rows (the newest delay block, or the states that are outputs), measurement noise
    each output; with `disturbance_std` [m/s^2 per step] the state is augmented with a
    random-walk input disturbance (offset-free tracking)."""
    from .condensed import augment_disturbance

    A, C = model.A, model.C
    Gw = model.output_to_state if model.layout == "state" else model.C.T
    W = Gw @ np.diag(np.asarray(process_std) ** 2) @ Gw.T
    if disturbance_std is not None:
        nu = model.B.shape[1]
        A, _, C, _, _ = augment_disturbance(A, model.B, C, model.output_to_state, np.zeros_like(A))
        W = np.block([[W, np.zeros((W.shape[0], nu))], [np.zeros((nu, W.shape[0])), disturbance_std ** 2 * np.eye(nu)]])
    W = W + 1e-12 * np.eye(A.shape[0])
    Vm = np.diag(np.asarray(measurement_std) ** 2)
    S = riccati(A.T, C.T, W, Vm)  # prior covariance
    return S @ C.T @ np.linalg.inv(C @ S @ C.T + Vm)


def _per_output(model: LinearModel, table: dict) -> np.ndarray:
    return np.array([table.get(name, table.get("swing" if name.startswith("swing") else name)) for name in model.outputs],
                    dtype=float)


def export_controller(model: LinearModel, horizon: int | None = None, weights: dict | None = None,
                      bounds: dict | None = None, solver: dict | None = None, noise: dict | None = None,
                      with_lqr: bool = False, self_test_seed: int = 0,
                      reference_accel: float | None = DEFAULT_REFERENCE_ACCEL) -> tuple[dict, list]:
    """The content of a controller file for `model` (unsealed), and a list of warnings;
    `reference_accel` [m/s^2] is the reference generator's ramp (None: the reference held)."""
    warnings: list[str] = []
    iv, isw, refs = roles(model)
    w = dict(DEFAULT_WEIGHTS, **(weights or {}))
    b = dict(DEFAULT_BOUNDS, **(bounds or {}))
    settings = dict(DEFAULT_SOLVER, **(solver or {}))
    nz = dict(DEFAULT_NOISE, **(noise or {}))
    mode = swing_mode(model)
    if w["swing_rate"] is None:
        w["swing_rate"] = swing_rate_weight(mode)
    if settings["rho"] is None:
        settings["rho"] = RHO_PER_VELOCITY_WEIGHT * max(float(w["velocity"]), 1e-3)
    if horizon is None:
        if mode is None:
            raise DataError("model has no oscillatory swing mode to size the horizon from; give the horizon")
        horizon = int(round(mode["period_s"] / model.ts))
    elif mode is not None and horizon * model.ts < 0.5 * mode["period_s"]:
        warnings.append(f"horizon {horizon} steps ({horizon * model.ts:.2f} s) is shorter than half the swing "
                        f"period ({mode['period_s']:.2f} s)")
    if horizon < 2:
        raise DataError(f"horizon {horizon} is too short (at least 2 steps)")
    C = model.C
    Qy = np.zeros((len(model.outputs),) * 2)
    Qy[iv, iv] = w["velocity"]
    Qy[isw, isw] = w["swing"]
    Q = C.T @ Qy @ C
    R = (w["input"] + 1e-9) * np.eye(len(model.inputs))
    terminal_cost = riccati(model.A, model.B, Q, R)
    dist = nz.get("disturbance_std")
    L = kalman_gain(model, _per_output(model, nz["measurement_std"]), _per_output(model, nz["process_std"]), dist)
    limit = float(b["accel_limit"])
    if b.get("swing_limit_deg") == "auto":
        b["swing_limit_deg"] = swing_limit_auto_deg(reference_accel)
    swing_limit = None if b.get("swing_limit_deg") is None else math.radians(float(b["swing_limit_deg"]))
    if model.layout == "delay":
        section = {"layout": "delay", "delays": model.delays, "A_top": model.A[: len(model.outputs)].tolist(),
                   "B_top": model.B[: len(model.outputs)].tolist()}
    else:
        section = {"layout": "state", "A": model.A.tolist(), "B": model.B.tolist(), "C": C.tolist(),
                   "output_to_state": model.output_to_state.tolist(), "states": model.states}
        if model.delays:
            section["delays"] = model.delays
    doc = {
        "ts": model.ts,
        "signals": {
            "outputs": [{"name": o, "unit": UNITS.get(o, ""), "scale": 1.0} for o in model.outputs],
            "inputs": [{"name": u, "unit": "m/s^2"} for u in model.inputs],
            "references": [{"name": r, "unit": "m/s", "output": model.outputs[i]} for r, i in zip(refs, iv)],
        },
        "u_bar": model.u_bar.tolist(),
        "model": section,
        "roles": {"velocity_outputs": iv, "swing_outputs": isw},
        "swing_mode": mode,
        "terminal_cost": terminal_cost.tolist(),
        "estimator": {"kind": "steady-state kalman", "gain": L.tolist(), "input_disturbance": dist is not None,
                      "disturbance_std": dist,
                      "measurement_std": _per_output(model, nz["measurement_std"]).tolist(),
                      "process_std": _per_output(model, nz["process_std"]).tolist()},
        "horizon": int(horizon),
        "reference": None if reference_accel is None else {"kind": "ramp", "acceleration_mps2": float(reference_accel)},
        "weights": {k: float(v) for k, v in w.items()},
        "bounds": {"accel_min": -limit, "accel_max": limit, "rate_limit": float(b["rate_limit"]),
                   "swing_limit": swing_limit},
        "solver": {"name": "osqp", "settings": settings, "self_test_tolerance": 1e-6},
        "provenance": dict(model.provenance, eigenvalue_magnitude_max=float(model.eigenvalue_magnitudes[0])),
        "self_tests": [],
    }
    if with_lqr:
        doc["lqr"] = {"gain": lqr_gain(model.A, model.B, Q, R).tolist(),
                      "law": "u = u_bar - K (x - output_to_state y_ref)"}
    doc["self_tests"] = self_test_cases(doc, model, iv, isw, seed=self_test_seed)
    return doc, warnings


def self_test_cases(doc: dict, model: LinearModel, iv, isw, seed: int = 0) -> list:
    """Cases (state, reference, previous input -> first command), computed by the runner's own
    solver (control.solver), which replays them on load."""
    from .condensed import design_of
    from .solver import MPCSolver

    rng = np.random.default_rng(seed)
    nu = len(model.inputs)
    cases = []
    for speed, swing in ((0.0, 0.0), (2.0, 0.0), (1.0, 0.15), (-1.5, -0.05)):
        y = np.zeros(len(model.outputs))
        y[isw] = swing
        x = model.output_to_state @ y + 0.01 * rng.standard_normal(model.A.shape[0])
        if doc["estimator"]["input_disturbance"]:
            x = np.concatenate([x, 0.05 * rng.standard_normal(nu)])
        cases.append({"state": x.tolist(), "reference": [speed] * len(iv),
                      "previous_input": (model.u_bar + 0.1 * np.sign(speed)).tolist(), "expected_command": [0.0] * nu})
    mpc = MPCSolver(design_of(doc), doc["solver"]["settings"])
    for case in cases:
        mpc.cold_start()
        case["expected_command"] = mpc.solve(case["state"], case["reference"], case["previous_input"]).tolist()
    return cases
