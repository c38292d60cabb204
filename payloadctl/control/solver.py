"""The MPC's quadratic program set up in OSQP and solved warm-started (numpy, scipy.sparse and
osqp only). The onboard runner solves each tick with it, and the controller design computes the
self-tests' expected commands with it: one code path, so the self-tests replay exactly.

With the solver setting `unconstrained_shortcut` a tick first tries the QP's unconstrained
minimiser, U = -H_uu^-1 q_u with the swing slacks at zero, then, where only input bounds are
violated, a few active sets of them: a point meeting every constraint whose bound multipliers
have their sides' signs satisfies the KKT conditions, so it is the QP's exact optimum (the slacks'
cost is non-negative on e >= 0, and H does not couple them to the inputs), found in tens to a few
hundred microseconds; OSQP solves only the ticks where a rate or swing bound binds (issue 26: the
tick's p99)."""

from __future__ import annotations

import numpy as np
import osqp
import scipy.sparse as sparse  # already loaded by osqp itself

from ..errors import DataError
from .condensed import condense

#: OSQP statuses whose solution is used (an inaccurate or iteration-capped iterate is still
#: feasible-ish and is clipped to the bounds; anything else is a failure)
USABLE = {"solved", "solved inaccurate", "maximum iterations reached"}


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
        n_u = self.qp.horizon * self.nu
        #: the unconstrained minimiser's gain -H_uu^-1 (on q's input part) and the constraint rows' input
        #: columns; the plan a shortcut tick leaves for OSQP's next warm start
        self._gain = -np.linalg.inv(self.qp.hessian[:n_u, :n_u]) if self.unconstrained_shortcut else None
        self._rows = np.ascontiguousarray(self.qp.A[:, :n_u]) if self.unconstrained_shortcut else None
        self._shortcut_plan = None
        self.solver = osqp.OSQP()
        hessian = sparse.triu(sparse.csc_matrix(self.qp.hessian), format="csc")
        q, lo, hi = self.qp.vectors(np.zeros(design["A"].shape[0]), np.zeros(len(design["velocity_outputs"])),
                                    np.zeros(self.nu))
        self.solver.setup(hessian, q, sparse.csc_matrix(self.qp.A), lo, hi, **settings)
        self.status, self.iterations = None, 0

    def cold_start(self) -> None:
        """Forget the previous plan (the next solve starts from zero)."""
        self.solver.warm_start(x=np.zeros(self.qp.hessian.shape[0]), y=np.zeros(self.qp.A.shape[0]))
        self._shortcut_plan = None

    def _unconstrained(self, q, lo, hi, rounds: int = 8):
        """The QP's optimum where at most input bounds bind (slacks zero), else None: the unconstrained
        minimiser, then active sets of input bounds (z = z_free - G_W y, y = G_WW^-1 (z_free_W - b_W),
        G = H_uu^-1), accepted only where the KKT conditions hold: every row within its bounds, each
        bound's multiplier of its side's sign (convex: the global optimum)."""
        n_u = self._gain.shape[0]
        free = self._gain @ q[:n_u]
        plan, active, bound = free, np.zeros(0, dtype=int), np.zeros(0)
        for _ in range(rounds):
            # the input-bound rows are the plan itself (condense: identity rows first); an active one holds to rounding
            add = np.setdiff1d(np.flatnonzero((plan < lo[:n_u] - 1e-9) | (plan > hi[:n_u] + 1e-9)), active)
            if not add.size:
                rows = self._rows @ plan  # then the rate and swing rows
                return plan if np.all(rows[n_u:] >= lo[n_u:] - 1e-9) and np.all(rows[n_u:] <= hi[n_u:] + 1e-9) else None
            active = np.concatenate([active, add])
            bound = np.concatenate([bound, np.where(plan[add] > hi[add], hi[add], lo[add])])
            while active.size:
                g = -self._gain[:, active]  # G's columns of the active inputs
                y = np.linalg.solve(g[active], free[active] - bound)
                wrong = np.where(bound >= hi[active], y < 0, y > 0)  # upper: y >= 0; lower: y <= 0
                if not wrong.any():
                    break
                active, bound = active[~wrong], bound[~wrong]
            plan = free - g @ y if active.size else free
        return None

    def solve(self, state, reference, previous_input) -> np.ndarray:
        """First command [m/s^2] from a model state, references and the previous command, clipped
        to the rate and input bounds; DataError when OSQP fails."""
        x = np.asarray(state, dtype=float)
        r = np.asarray(reference, dtype=float)
        previous_input = np.asarray(previous_input, dtype=float)
        q, lo, hi = self.qp.vectors(x, r, previous_input - self.u_bar)
        plan = self._unconstrained(q, lo, hi) if self.unconstrained_shortcut else None
        if plan is not None:
            self.status, self.iterations, self._shortcut_plan = "solved", 0, plan
            return self._bounded(plan[: self.nu], previous_input)
        if self._shortcut_plan is not None:  # OSQP starts from the last shortcut's plan (duals: none bound)
            start = np.zeros(self.qp.hessian.shape[0])
            start[: len(self._shortcut_plan)] = self._shortcut_plan
            shift = self.qp.shift_variables if self.shifted_warm_start else slice(None)
            self.solver.warm_start(x=start[shift], y=np.zeros(self.qp.A.shape[0]))
            self._shortcut_plan = None
        self.solver.update(q=q, l=lo, u=hi)
        result = self.solver.solve(raise_error=False)
        self.status = result.info.status
        self.iterations = result.info.iter
        if self.status not in USABLE or result.x is None or not np.all(np.isfinite(result.x[: self.nu])):
            raise DataError(f"QP solver failed ({self.status})", self.path)
        if self.shifted_warm_start:  # start the next solve from this plan advanced by one step
            self.solver.warm_start(x=result.x[self.qp.shift_variables], y=result.y[self.qp.shift_rows])
        return self._bounded(result.x[: self.nu], previous_input)

    def _bounded(self, first, previous_input) -> np.ndarray:
        """The first centred input as a command [m/s^2], clipped to the rate and input bounds."""
        u = first + self.u_bar
        u = np.clip(u, previous_input - self.rate_step, previous_input + self.rate_step)
        return np.clip(u, self.accel_min, self.accel_max)
