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

import math

import numpy as np
from numba import njit

from ..constants import GRAVITY
from ..errors import DataError
from ..linear import Identification, LinearModel, delay_model, delay_shift, zero_order_hold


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


def band_pass_filter(low_rad_s: float, high_rad_s: float, ts: float) -> tuple[np.ndarray, np.ndarray, float]:
    """The state-variable filter F(s) = w_h^3 s^2 / ((s + w_l)^2 (s + w_h)^3) discretised with the input
    held over each tick: (Ad (5, 5), Bd (5,), gain). With the state z of D(s) = (s + w_l)^2 (s + w_h)^3's
    controllable form (z_i = s^i X / D), gain * z[2:5] are F x, s F x and s^2 F x: a signal and its
    first two derivatives, each band-passed alike, so a linear law between signals holds between their
    filtered copies; offsets and slow drifts (drag at speed, an input offset) are taken out."""
    d = np.polymul(np.polymul([1.0, low_rad_s], [1.0, low_rad_s]),
                   np.polymul(np.polymul([1.0, high_rad_s], [1.0, high_rad_s]), [1.0, high_rad_s]))
    n = len(d) - 1
    a = np.zeros((n, n))
    a[:-1, 1:] = np.eye(n - 1)
    a[-1] = -d[:0:-1]  # -(d_0, d_1, ..., d_{n-1}) for s^0..s^{n-1}
    b = np.zeros(n)
    b[-1] = 1.0
    ad, bd = zero_order_hold(a, b, ts)
    return ad, bd[:, 0], high_rad_s**3


class SwingLawMonitor:
    """The suspended pendulum's laws (thesis sec. 3.5, eq. 4.3; control.structured) fitted recursively
    to what any controller flies, no probe needed:

        theta'' = -w_0^2 (theta + v' / g) - 2 z w_0 theta'      (the pendulum under its pivot's acceleration)
        v' - a  = k (theta + a / g) + d v |v|                   (the vehicle, k = g m_p / m_q; d its drag)

    v' the vehicle's measured acceleration, a its thrust acceleration (d v |v| its quadratic drag): the commanded acceleration u
    [m/s^2] through the lag tau [s] (the engaged controller's fit). Together they give the structured
    model's swing mode, w = w_0 sqrt(1 + k / g). Both are physics, not the feedback loop, so unlike a
    black-box regression they identify under an MPC. Every signal passes the same band-pass
    (band_pass_filter) that gives the derivatives and removes offsets and drag's slow drift; least
    squares over the samples whose filtered swing is above `min_swing_rad` (its RMS over about a
    second: below it the sensor noise biases w_0 upward; a damped swing carries no information about
    the pendulum, a changed payload rings), each weighted by the inverse of that mean square (every
    second of evidence counts alike: a large swing long ago does not outweigh a small one now), with a memory of `memory_s` [s] (exponential forgetting:
    while the swing is quiet the estimate holds, on the evidence of fewer and fewer seconds).
    One `update` per tick (tens of microseconds); `estimate()` gives the laws' parameters.
    """

    def __init__(self, ts: float, tau_s: float, *, band_rad_s: tuple[float, float] = (1.0, 8.0),
                 memory_s: float = 8.0, min_swing_rad: float = 0.01):
        if not (ts > 0 and tau_s > 0 and 0 < band_rad_s[0] < band_rad_s[1] and memory_s > 0 and min_swing_rad >= 0):
            raise DataError("ts, tau_s, the band (low < high) and memory_s must be positive, min_swing_rad non-negative")
        self.ts, self.tau_s, self.min_swing_rad = float(ts), float(tau_s), float(min_swing_rad)
        self._ad, self._bd, self._gain = band_pass_filter(band_rad_s[0], band_rad_s[1], ts)
        self._lag = math.exp(-ts / tau_s)
        self._forget = math.exp(-ts / memory_s)
        self._rms_decay = math.exp(-ts / 1.0)
        self._settle = 3.0 / band_rad_s[0]  # [s] the filter's start-up transient
        self._a = 0.0  # the thrust acceleration [m/s^2]
        self._state = np.zeros((5, 4))  # the filter's state (rows) of (theta, a, v, v |v|) (columns)
        self._power = 0.0  # the filtered swing's mean square over about a second [rad^2]
        self.samples = 0
        self.reset()

    def set_lag(self, tau_s: float) -> None:
        """The thrust lag tau [s] from now on (a controller's fit)."""
        if not tau_s > 0:
            raise DataError(f"the thrust lag must be positive, got {tau_s}")
        self.tau_s, self._lag = float(tau_s), math.exp(-self.ts / tau_s)

    def reset(self) -> None:
        """Forget the evidence (a new payload); the filters run on."""
        self._swing_normal = np.zeros((2, 2))  # forgetting normal equations of the swing law
        self._swing_rhs = np.zeros(2)
        self._swing_target = 0.0  # the swing law's weighted sum of squared targets (its fit's scale)
        self._vehicle_normal = np.zeros((2, 2))  # and of the vehicle's
        self._vehicle_rhs = np.zeros(2)
        self.evidence_s = 0.0  # the forgetting-weighted seconds of swing above min_swing_rad

    def update(self, swing_rad: float, command_mps2: float, velocity_mps: float) -> None:
        """One tick: the measured swing [rad] and velocity [m/s] now, the command [m/s^2] in effect
        from now to the next tick."""
        if not (math.isfinite(swing_rad) and math.isfinite(command_mps2) and math.isfinite(velocity_mps)):
            return
        z = self._state
        if self.samples * self.ts > self._settle:
            g = self._gain
            theta, dtheta, ddtheta = g * z[2, 0], g * z[3, 0], g * z[4, 0]
            a_f, dv, drag = g * z[2, 1], g * z[3, 2], g * z[2, 3]
            self._power = self._rms_decay * self._power + (1 - self._rms_decay) * theta * theta
            f = self._forget
            self._swing_normal *= f
            self._swing_rhs *= f
            self._swing_target *= f
            self._vehicle_normal *= f
            self._vehicle_rhs *= f
            self.evidence_s *= f
            if self._power > self.min_swing_rad**2:
                weight = 1.0 / self._power  # each second of swing counts alike, large or small
                phi = np.array([theta + dv / GRAVITY, dtheta])
                self._swing_normal += weight * np.outer(phi, phi)
                self._swing_rhs += weight * phi * -ddtheta
                self._swing_target += weight * ddtheta * ddtheta
                psi = np.array([theta + a_f / GRAVITY, drag])
                self._vehicle_normal += weight * np.outer(psi, psi)
                self._vehicle_rhs += weight * psi * (dv - a_f)
                self.evidence_s += self.ts
        # the filter and the lag advance with this tick's samples (the command held over the tick)
        self._state = self._ad @ z + np.outer(self._bd, (swing_rad, self._a, velocity_mps, velocity_mps * abs(velocity_mps)))
        self._a = self._lag * self._a + (1 - self._lag) * command_mps2
        self.samples += 1

    def estimate(self) -> dict | None:
        """{omega [rad/s] (the swing mode w), omega_pendulum [rad/s] (w_0), damping_ratio, k_mps2_rad,
        explained (the share of the swing's weighted squared acceleration the swing law explains: near 1
        for a single pendulum, less where a lower link swings too), evidence_s [s]} of the laws so
        far, or None (no swing above min_swing_rad yet, or no pendulum)."""
        if self.evidence_s <= 0:
            return None
        try:
            w2, two_zw = np.linalg.solve(self._swing_normal, self._swing_rhs)
            k, _ = np.linalg.solve(self._vehicle_normal, self._vehicle_rhs)
        except np.linalg.LinAlgError:
            return None
        if not (w2 > 0 and k > -GRAVITY):
            return None
        w0 = math.sqrt(w2)
        explained = 1.0 - max(self._swing_target - self._swing_rhs @ (w2, two_zw), 0.0) / self._swing_target
        return {"omega": w0 * math.sqrt(1 + k / GRAVITY), "omega_pendulum": w0, "damping_ratio": float(two_zw / (2 * w0)),
                "k_mps2_rad": float(k), "explained": float(explained), "evidence_s": round(self.evidence_s, 3)}
