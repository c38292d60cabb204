"""The MPC's quadratic program set up in OSQP and solved warm-started (numpy, scipy.sparse and
osqp only). The onboard runner solves each tick with it, and the controller design computes the
self-tests' expected commands with it: one code path, so the self-tests replay exactly.

With the solver setting `unconstrained_shortcut` a tick first tries `KKTShortcut`: the QP's
unconstrained minimiser, U = -H_uu^-1 q_u with the swing slacks at zero, then, where input bounds are
violated, a few active sets of them (from the last tick's): a point meeting every constraint whose
bound multipliers have their sides' signs satisfies the KKT conditions, so it is the QP's exact
optimum (the slacks' cost is non-negative on e >= 0, and H does not couple them to the inputs),
found in tens of microseconds; OSQP solves only the ticks where a rate or swing bound binds
(issue 26: the tick's p99)."""

from __future__ import annotations

import numpy as np
import osqp
import scipy.sparse as sparse  # already loaded by osqp itself

from ..errors import DataError
from .condensed import CondensedQP, condense

#: OSQP statuses whose solution is used (an inaccurate or iteration-capped iterate is still
#: feasible-ish and is clipped to the bounds; anything else is a failure)
USABLE = {"solved", "solved inaccurate", "maximum iterations reached"}
#: a row within this of its bound meets it (rounding of the active-set solves)
KKT_TOLERANCE = 1e-9
#: the active sets whose factors KKTShortcut keeps
FACTORS_KEPT = 8


class KKTShortcut:
    """The condensed QP's exact optimum where at most input bounds bind (module docstring), or None.

    With G = H_uu^-1, the free plan U_f = -G q_u is affine in z = (1, x0, r, u_prev), and so is each
    other row's value less its bounds' shift (rate rows; swing rows at zero slack): both come from one
    precomputed matrix per reference layout (held, or its ramp over the horizon). An active set W of
    input bounds (U_W = b_W) gives U = U_f - G_{:,W} y with y = G_WW^-1 (U_f,W - b_W), and the KKT
    conditions hold when every row is within its bounds and y >= 0 on upper, y <= 0 on lower bounds."""

    def __init__(self, qp: CondensedQP):
        n_u = qp.horizon * qp.n_inputs
        inverse = np.linalg.inv(qp.hessian[:n_u, :n_u])
        self.inverse = 0.5 * (inverse + inverse.T)
        on_inputs = qp.A[:, :n_u]
        # the input bounds: condense's identity rows first, one per input variable, bounds fixed
        if (not np.array_equal(on_inputs[:n_u], np.eye(n_u)) or np.any(qp.A[:n_u, n_u:]) or np.any(qp.bound_x[:n_u])
                or np.any(qp.bound_u[:n_u])):
            raise ValueError("the condensed QP's first rows are not fixed input bounds")
        self.low, self.high = qp.l0[:n_u], qp.u0[:n_u]
        self.low_met, self.high_met = self.low - KKT_TOLERANCE, self.high + KKT_TOLERANCE
        # the other rows, each distinct (input part, bound shift) once with the intersection of its rows'
        # bounds (a swing row's upper and lower sides share theirs); found by their bytes, as
        # np.unique(axis=0) holds the interpreter for 12 ms beside a flying runner
        others, first = n_u + np.flatnonzero(np.any(on_inputs[n_u:] != 0, axis=1)), {}
        index = np.array([first.setdefault(on_inputs[i].tobytes() + qp.bound_x[i].tobytes() + qp.bound_u[i].tobytes(),
                                           (len(first), i))[0] for i in others], dtype=int)
        kept = np.array([i for _, i in first.values()], dtype=int)
        low, high = np.full(len(kept), -np.inf), np.full(len(kept), np.inf)
        np.maximum.at(low, index, qp.l0[others])
        np.minimum.at(high, index, qp.u0[others])
        self.other_low, self.other_high = low - KKT_TOLERANCE, high + KKT_TOLERANCE
        self.other_rows = np.ascontiguousarray(on_inputs[kept])
        #: reference size -> [U_f; other rows' value - shift] as one matrix on z
        self.maps = {}
        for q_reference in (qp.q_r, qp.q_trajectory):
            plan = -self.inverse @ np.hstack([qp.q0[:n_u, None], qp.q_x[:n_u], q_reference[:n_u], qp.q_u[:n_u]])
            shift = np.hstack([np.zeros((len(kept), 1)), qp.bound_x[kept], np.zeros((len(kept), q_reference.shape[1])),
                               qp.bound_u[kept]])
            self.maps[q_reference.shape[1]] = np.ascontiguousarray(np.vstack([plan, self.other_rows @ plan - shift]))
        self.n_u = n_u
        self._factors: dict = {}
        self.forget()

    def forget(self) -> None:
        """Start the next solve from no active bound (a cold start)."""
        self._active = (np.zeros(0, dtype=int), np.zeros(0, dtype=bool))

    def _factor(self, active: np.ndarray):
        """(G_WW^-1, G_{:,W}) of the active input bounds W, kept for the last few active sets (a bound that
        stays active for many ticks costs one inversion)."""
        key = active.tobytes()
        factor = self._factors.pop(key, None)
        if factor is None:
            factor = (np.linalg.inv(self.inverse[np.ix_(active, active)]), np.ascontiguousarray(self.inverse[:, active]))
            if len(self._factors) >= FACTORS_KEPT:
                self._factors.pop(next(iter(self._factors)))
        self._factors[key] = factor  # the most recent last
        return factor

    def solve(self, x0: np.ndarray, r: np.ndarray, u_prev: np.ndarray, rounds: int = 8) -> np.ndarray | None:
        """The optimal centred input plan U (N nu) from the state, the reference (held or its ramp)
        and the previous centred input, or None where a rate or swing bound binds or the active sets
        do not settle. The search starts from the last solve's active set."""
        values = self.maps[r.size] @ np.concatenate(([1.0], x0, r, u_prev))
        free, margin = values[: self.n_u], values[self.n_u:]
        active, upper = self._active
        self.forget()
        plan, others = free, margin
        for _ in range(rounds):
            while active.size:  # the multipliers of the active bounds; those of the wrong sign leave
                inverse, columns = self._factor(active)
                y = inverse @ (free[active] - np.where(upper, self.high[active], self.low[active]))
                wrong = np.where(upper, y < 0, y > 0)
                if not wrong.any():  # (the other rows' G_{:,W} for each new active set cost milliseconds)
                    step = columns @ y
                    plan, others = free - step, margin - self.other_rows @ step
                    break
                active, upper = active[~wrong], upper[~wrong]
            if not active.size:
                plan, others = free, margin
            out = (plan < self.low_met) | (plan > self.high_met)
            out[active] = False
            if not out.any():
                if ((others >= self.other_low) & (others <= self.other_high)).all():
                    self._active = (active, upper)
                    return plan
                return None
            add = np.flatnonzero(out)
            order = np.argsort(np.concatenate([active, add]), kind="stable")  # sorted: one key per active set
            active = np.concatenate([active, add])[order]
            upper = np.concatenate([upper, plan[add] > self.high[add]])[order]
        return None


class MPCSolver:
    """The condensed QP of a controller design (`condensed.design_of`) in OSQP."""

    def __init__(self, design: dict, settings: dict, path: str | None = None):
        self.path = path
        self.qp = condense(design)
        self.u_bar = np.asarray(design["u_bar"], dtype=float)
        self.nu = len(self.u_bar)
        b = design["bounds"]
        self.accel_min, self.accel_max = float(b["accel_min"]), float(b["accel_max"])
        self.rate_step = float(b["rate_limit"]) * float(design["ts"])
        settings = {**settings, "verbose": False}  # never a banner on stdout (--json, the vehicle's tick)
        self.shifted_warm_start = bool(settings.pop("shifted_warm_start", False))
        self.unconstrained_shortcut = bool(settings.pop("unconstrained_shortcut", False))
        #: the exact optimum where at most input bounds bind (None: OSQP every tick); the plan a shortcut
        #: tick leaves for OSQP's next warm start
        self.shortcut = KKTShortcut(self.qp) if self.unconstrained_shortcut else None
        self._shortcut_plan = None
        self._settings, self._osqp = settings, None
        if self.shortcut is None:
            self._setup()
        self.status, self.iterations = None, 0

    def _setup(self) -> None:
        self._osqp = osqp.OSQP()
        hessian = sparse.triu(sparse.csc_matrix(self.qp.hessian), format="csc")
        q, lo, hi = self.qp.vectors(np.zeros(self.qp.q_x.shape[1]), np.zeros(self.qp.q_r.shape[1]), np.zeros(self.nu))
        self._osqp.setup(hessian, q, sparse.csc_matrix(self.qp.A), lo, hi, **self._settings)

    @property
    def solver(self):
        """The QP in OSQP; with the shortcut set up on first use (the first tick a rate or swing bound
        binds, perhaps never: its 5-15 ms set-up, one call that holds the interpreter, stays out of
        building a runner beside a flying one)."""
        if self._osqp is None:
            self._setup()
        return self._osqp

    def prepare(self) -> None:
        """Set OSQP up and solve once, then cold start: the one-time costs of its first fallback tick
        (5-15 ms of set-up, a slower first solve), paid in a caller's idle time instead."""
        self.solver.solve(raise_error=False)
        self.cold_start()

    def cold_start(self) -> None:
        """Forget the previous plan (the next solve starts from zero)."""
        if self._osqp is not None:  # a fresh OSQP starts from zero
            self._osqp.warm_start(x=np.zeros(self.qp.hessian.shape[0]), y=np.zeros(self.qp.A.shape[0]))
        self._shortcut_plan = None
        if self.shortcut is not None:
            self.shortcut.forget()

    def solve(self, state, reference, previous_input) -> np.ndarray:
        """First command [m/s^2] from a model state, references and the previous command, clipped
        to the rate and input bounds; DataError when OSQP fails."""
        x = np.asarray(state, dtype=float)
        r = np.asarray(reference, dtype=float)
        previous_input = np.asarray(previous_input, dtype=float)
        plan = None if self.shortcut is None else self.shortcut.solve(x, r.ravel(), previous_input - self.u_bar)
        if plan is not None:
            self.status, self.iterations, self._shortcut_plan = "solved", 0, plan
            return self._bounded(plan[: self.nu], previous_input)
        if self._shortcut_plan is not None:  # OSQP starts from the last shortcut's plan (duals: none bound)
            start = np.zeros(self.qp.hessian.shape[0])
            start[: len(self._shortcut_plan)] = self._shortcut_plan
            shift = self.qp.shift_variables if self.shifted_warm_start else slice(None)
            self.solver.warm_start(x=start[shift], y=np.zeros(self.qp.A.shape[0]))
            self._shortcut_plan = None
        q, lo, hi = self.qp.vectors(x, r, previous_input - self.u_bar)
        self.solver.update(q=q, l=lo, u=hi)
        result = self.solver.solve(raise_error=False)
        self.status = result.info.status
        self.iterations = result.info.iter
        if self.status not in USABLE or result.x is None or not np.all(np.isfinite(result.x[: self.nu])):
            raise DataError(f"QP solver failed ({self.status})", self.path)
        if self.shifted_warm_start:  # start the next solve from this plan advanced by one step
            self.solver.warm_start(x=result.x[self.qp.shift_variables], y=result.y[self.qp.shift_rows])
        return self._bounded(result.x[: self.nu], previous_input)

    def self_test(self, cases: list, tolerance: float) -> None:
        """Replay a controller document's self-tests (each from a cold start); DataError naming the first
        whose command differs from its expected one by more than `tolerance` [m/s^2]. Ends cold."""
        for i, case in enumerate(cases):
            self.cold_start()
            got = self.solve(case["state"], case["reference"], case["previous_input"])
            want = np.asarray(case["expected_command"])
            if not np.allclose(got, want, rtol=0.0, atol=tolerance):
                raise DataError(f"self-test {i} failed: command {got.tolist()} differs from the expected "
                                f"{want.tolist()} by more than {tolerance} m/s^2", self.path)
        self.cold_start()

    def _bounded(self, first, previous_input) -> np.ndarray:
        """The first centred input as a command [m/s^2], clipped to the rate and input bounds."""
        u = np.minimum(np.maximum(first + self.u_bar, previous_input - self.rate_step), previous_input + self.rate_step)
        return np.minimum(np.maximum(u, self.accel_min), self.accel_max)  # np.clip's dispatch costs more than these
