"""The MPC's quadratic program set up in OSQP and solved warm-started (numpy, scipy.sparse and
osqp only). The onboard runner solves each tick with it, and the controller design computes the
self-tests' expected commands with it: one code path, so the self-tests replay exactly."""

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
        self.solver = osqp.OSQP()
        hessian = sparse.triu(sparse.csc_matrix(self.qp.hessian), format="csc")
        q, lo, hi = self.qp.vectors(np.zeros(design["A"].shape[0]), np.zeros(len(design["velocity_outputs"])),
                                    np.zeros(self.nu))
        self.solver.setup(hessian, q, sparse.csc_matrix(self.qp.A), lo, hi, **settings)
        self.status, self.iterations = None, 0

    def cold_start(self) -> None:
        """Forget the previous plan (the next solve starts from zero)."""
        self.solver.warm_start(x=np.zeros(self.qp.hessian.shape[0]), y=np.zeros(self.qp.A.shape[0]))

    def solve(self, state, reference, previous_input) -> np.ndarray:
        """First command [m/s^2] from a model state, references and the previous command, clipped
        to the rate and input bounds; DataError when OSQP fails."""
        x = np.asarray(state, dtype=float)
        r = np.asarray(reference, dtype=float)
        previous_input = np.asarray(previous_input, dtype=float)
        q, lo, hi = self.qp.vectors(x, r, previous_input - self.u_bar)
        self.solver.update(q=q, l=lo, u=hi)
        result = self.solver.solve(raise_error=False)
        self.status = result.info.status
        self.iterations = result.info.iter
        if self.status not in USABLE or result.x is None or not np.all(np.isfinite(result.x[: self.nu])):
            raise DataError(f"QP solver failed ({self.status})", self.path)
        if self.shifted_warm_start:  # start the next solve from this plan advanced by one step
            self.solver.warm_start(x=result.x[self.qp.shift_variables], y=result.y[self.qp.shift_rows])
        u = result.x[: self.nu] + self.u_bar
        u = np.clip(u, previous_input - self.rate_step, previous_input + self.rate_step)
        return np.clip(u, self.accel_min, self.accel_max)
