"""Recursive DMDc: the delay regression of thesis eq. 4.5 updated one sample at a time (in-flight
identification, issue 26).

The output rows G of eq. 4.5 predict y_{k+1} from the regressor
phi_k = [y_k; y_{k-1}; ...; y_{k-q+1}; u_k; 1] (eq. 4.8's Omega column, plus a constant term that
learns the input offset causally: y_{k+1} = A_top x_k + B u_k + c, c = -B u_bar). Recursive least
squares with exponential forgetting lambda minimises sum_j lambda^(k-j) |y_{j+1} - G phi_j|^2 +
lambda^k delta |G|^2 (delta = 1 / `initial_covariance`): with lambda = 1 exactly the ridge solution
of the batch regression (the full-rank eq. 4.10 as delta -> 0). One update costs O(m^2) for m =
ny q + nu + 1 regressors (a compiled kernel, `rls_update`; `rls_update_reference` is its plain
numpy statement). A core module: numpy arrays in, a linear.LinearModel out, no files.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..errors import DataError
from ..linear import Identification, LinearModel, delay_model, delay_shift


def rls_update_reference(coefficients: np.ndarray, covariance: np.ndarray, phi: np.ndarray, target: np.ndarray,
                         forgetting: float) -> None:
    """One recursive least-squares step in place (plain numpy; `rls_update` is the compiled copy):
    with the parameter covariance P (`covariance`), gain k = P phi / (lambda + phi' P phi),
    coefficients += k (target - coefficients' phi)', P = (P - k phi' P) / lambda.
    `coefficients` (m, ny) regress target (ny,) on phi (m,): G transposed, in phi's order."""
    p_phi = covariance @ phi
    gain = p_phi / (forgetting + phi @ p_phi)
    coefficients += np.outer(gain, target - phi @ coefficients)
    covariance -= np.outer(gain, p_phi)
    covariance /= forgetting


@njit(cache=True)
def rls_update(coefficients, covariance, phi, target, forgetting, work):
    """`rls_update_reference`, compiled, without temporaries (`work`: (2, m) scratch); the covariance stays
    symmetric (the lower triangle mirrors the upper)."""
    m, ny = coefficients.shape
    p_phi = work[0]
    gain = work[1]
    denom = forgetting
    for i in range(m):
        s = 0.0
        for j in range(m):
            s += covariance[i, j] * phi[j]
        p_phi[i] = s
        denom += phi[i] * s
    for i in range(m):
        gain[i] = p_phi[i] / denom
    for o in range(ny):
        pred = 0.0
        for i in range(m):
            pred += phi[i] * coefficients[i, o]
        err = target[o] - pred
        for i in range(m):
            coefficients[i, o] += gain[i] * err
    inv = 1.0 / forgetting
    for i in range(m):
        gi = gain[i]
        for j in range(i, m):
            v = (covariance[i, j] - gi * p_phi[j]) * inv
            covariance[i, j] = v
            covariance[j, i] = v


class RecursiveDMDc:
    """Recursive least squares on the delay regression (module docstring).

    Parameters
    ----------
    delays : int
        q, the outputs' delay count (x_k = [y_k; ...; y_{k-q+1}], thesis eq. 4.8).
    forgetting : float
        lambda in (0, 1]: data k samples old weigh lambda^k (0.999 at 0.03 s: a memory of about 30 s).
    initial_covariance : float
        P_0 = this times the identity: the inverse of the ridge weight on G.
    outputs, inputs : sequence of str
        Names of y and u (the model's signals); ts [s] their sample time.
    compiled : bool
        Use the compiled update (False: the numpy reference, for tests).
    """

    def __init__(self, delays: int, forgetting: float = 0.999, *, outputs=("vn", "swing_n"), inputs=("an_sp",),
                 ts: float = 0.03, initial_covariance: float = 1e4, compiled: bool = True):
        if not (isinstance(delays, (int, np.integer)) and delays >= 1):
            raise DataError(f"delays must be a positive integer, got {delays!r}")
        if not 0.0 < forgetting <= 1.0:
            raise DataError(f"the forgetting factor must be in (0, 1], got {forgetting}")
        if not (ts > 0 and initial_covariance > 0):
            raise DataError("ts and the initial covariance must be positive")
        self.delays, self.forgetting, self.ts = int(delays), float(forgetting), float(ts)
        self.outputs, self.inputs = list(outputs), list(inputs)
        self.initial_covariance = float(initial_covariance)
        self.compiled = compiled
        ny, nu = len(self.outputs), len(self.inputs)
        self._ny, self._nu = ny, nu
        self.n_regressors = ny * self.delays + nu + 1
        self.reset()

    def reset(self) -> None:
        """Forget everything: G = 0, the covariance P_0, no past outputs."""
        m = self.n_regressors
        self.coefficients = np.zeros((m, self._ny))
        self.covariance = self.initial_covariance * np.eye(m)
        self._work = np.zeros((2, m))
        self._phi = np.zeros(m)
        self._phi[-1] = 1.0
        self.samples = 0  # outputs seen
        self.updates = 0  # regression rows absorbed

    def update(self, y, u) -> None:
        """Take the outputs y_k (ny,) and the input u_k (nu,) applied from k to k+1: absorbs the row
        (phi_{k-1} -> y_k) once q outputs precede y_k, then shifts y_k, u_k into the regressor."""
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        u = np.asarray(u, dtype=np.float64).reshape(-1)
        ny, q = self._ny, self.delays
        if len(y) != ny or len(u) != self._nu:
            raise DataError(f"update takes {ny} outputs and {self._nu} inputs, got {len(y)} and {len(u)}")
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(u))):
            return  # a dropped sample: the regressor keeps its last values, nothing absorbed
        phi = self._phi
        if self.samples >= q:
            if self.compiled:
                rls_update(self.coefficients, self.covariance, phi, y, self.forgetting, self._work)
            else:
                rls_update_reference(self.coefficients, self.covariance, phi, y, self.forgetting)
            self.updates += 1
        phi[ny : ny * q] = phi[: ny * (q - 1)].copy()  # the delay shift, newest first
        phi[:ny] = y
        phi[ny * q : ny * q + self._nu] = u
        self.samples += 1

    @property
    def output_rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A_top (ny, ny q), B (ny, nu), c (ny,)): y_{k+1} = A_top x_k + B u_k + c."""
        g = self.coefficients.T
        nq = self._ny * self.delays
        return g[:, :nq].copy(), g[:, nq : nq + self._nu].copy(), g[:, -1].copy()

    def model(self, provenance: dict | None = None) -> LinearModel:
        """The delay-layout LinearModel x_{k+1} = A x_k + B (u_k - u_bar) (thesis eq. 4.8), the constant
        term turned into the input offset u_bar = -B^+ c (least squares where ny > nu); identified
        (method "recursive-dmdc", full rank, no windows), so control.export designs on it as on a
        searched model."""
        if self.updates == 0:
            raise DataError("the recursive identifier has absorbed no samples yet")
        top_a, top_b, c = self.output_rows
        u_bar = -np.linalg.lstsq(top_b, c, rcond=None)[0]
        a, b = delay_shift(top_a, top_b, self.delays)
        info = {"method": "recursive-dmdc", "delays": self.delays, "forgetting": self.forgetting,
                "updates": self.updates, **(provenance or {})}
        identification = Identification("recursive-dmdc", len(self.outputs) * self.delays, np.zeros(0), {},
                                        options={"forgetting": self.forgetting, "updates": self.updates})
        return delay_model(a, b, self.outputs, self.inputs, self.ts, u_bar, self.delays, info, identification)

