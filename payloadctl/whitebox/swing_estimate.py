"""The swing angle without a swing sensor: from the vehicle's velocity and attitude.

The cable pulls the vehicle. Horizontally, per axis of the heading frame (docs/formats.md,
"Swing angles"), with the vehicle mass m_q, payload mass m_p, r = m_p / m_q, thrust T along
minus the body z axis and a linear drag D v:

    m_q a = T_h + m_p g tan(theta) - D v   ->   r g theta = a - (1 + r) f + d v      (1)

where a is the vehicle's acceleration (the velocity's derivative), d = D / m_q, and
f = T_h / (m_q + m_p) = (g - a_d) tan(tilt) the horizontal thrust per unit total mass (the
thrust from the vertical balance near hover, the tilt from the attitude quaternion; thesis
eq. 4.1's force balance written for the vehicle alone). The payload pulls the vehicle toward
itself, so a payload displaced north (theta > 0) accelerates it north beyond what its thrust
explains; sign convention of docs/formats.md, and the cable angle is small enough that
tan(theta) ~ sin(theta) ~ theta. The amplitude scales with 1 / r: a mass ratio 30 % low makes
the swing 30 % too large.

The pendulum on the moving pivot (length l, damping ratio zeta, small angle),

    theta'' + 2 zeta w theta' + w^2 theta = -a / l,   w^2 = g / l                      (2)

driven by the same measured acceleration, makes (1) and (2) a joint regression for r and d
(`fit_swing_model`): (2) filters a into theta_p, and (1) with theta = theta_p is linear in
(r, d) for each (l, zeta) on a grid.

Offline (`estimate_swing`): (1) with a central-difference a, band-limited by a zero-phase
Butterworth band-pass (the high-pass removes the constant offset of a biased attitude estimate
and the mean wind, the low-pass the differentiated velocity noise). It does not impose (2) on
the estimate: a model identified from it learns the swing's dynamics from the data, not from
(2). Causal (`SwingObserver`): a steady-state Kalman filter on (2) with a random-walk offset b,
measured through (1), z = theta + b + noise, using only past samples; numpy only, so that the
onboard runner can import it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..constants import GRAVITY
from ..errors import DataError
from ..geometry import body_z, heading
from ..linear import riccati_iteration, zero_order_hold

BAND_HZ = (0.05, 2.0)  # offline pass band [Hz]
LENGTH_GRID_M = tuple(np.round(np.arange(0.3, 2.51, 0.05), 3))  # joint fit's pendulum lengths [m]
ZETA_GRID = (0.0, 0.02, 0.05, 0.1, 0.2)
SETTLE_S = 10.0  # joint fit: the pendulum filter's start-up transient left out [s]


def quaternion_parts(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(tan of the tilt toward north and east (n, 2), heading [rad] (n,)) of attitude
    quaternions q (n, 4) [w, x, y, z], body FRD to NED: the thrust direction -R e_z."""
    q = np.asarray(q, float)
    z = body_z(q)  # R e_z: minus the thrust direction
    return -z[:, :2] / z[:, 2:], heading(q)


def heading_frame(ne: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """NED horizontal vectors (n, 2) in the heading frame of the swing angles: Rz(-yaw)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * ne[:, 0] + s * ne[:, 1], -s * ne[:, 0] + c * ne[:, 1]], 1)


def force_terms(v: np.ndarray, q: np.ndarray, accel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heading-frame (a, f, v) of eq. (1), each (n, 2), from NED velocity v (n, 3) [m/s], its
    derivative `accel` (n, 3) [m/s^2] and the attitude q (n, 4)."""
    tilt, yaw = quaternion_parts(q)
    f = (GRAVITY - accel[:, 2:3]) * tilt
    return heading_frame(accel[:, :2], yaw), heading_frame(f, yaw), heading_frame(np.asarray(v, float)[:, :2], yaw)


def force_balance(a, f, v, ratio: float, drag: float) -> np.ndarray:
    """Eq. (1) solved for theta [rad] (n, 2), unfiltered."""
    return (a - (1.0 + ratio) * f + drag * v) / (ratio * GRAVITY)


def _bandpass(x: np.ndarray, ts: float, band=BAND_HZ) -> np.ndarray:
    """Zero-phase second-order Butterworth band-pass (low-pass where band[0] is None) along axis 0."""
    from scipy import signal

    hi = min(band[1], 0.45 / ts)
    b, a = signal.butter(2, hi if band[0] is None else [band[0], hi], btype="low" if band[0] is None else "band", fs=1.0 / ts)
    return signal.filtfilt(b, a, x, axis=0)


def pendulum_response(a: np.ndarray, ts: float, length: float, zeta: float) -> np.ndarray:
    """Eq. (2): theta (n, k) driven by the pivot acceleration a (n, k), bilinear discretisation."""
    from scipy import signal

    w = np.sqrt(GRAVITY / length)
    b, den = signal.bilinear([-1.0 / length], [1.0, 2 * zeta * w, w * w], fs=1.0 / ts)
    return signal.lfilter(b, den, a, axis=0)


@dataclass
class SwingModel:
    """What eq. (1) and (2) need: mass ratio r = m_p / m_q, drag d [1/s], pendulum length [m] and
    damping ratio, the measurement noise of eq. (1) [rad] and the pendulum's process noise
    [rad/s per sqrt(s)]; `ratio_source` says where r came from, `joint_fit` the fit's outcome."""

    ratio: float
    drag: float
    length_m: float
    zeta: float
    noise_rad: float
    process_rad_s: float
    ratio_source: str
    joint_fit: dict
    disagreement_rad: float = 0.0
    band_hz: tuple = BAND_HZ

    def to_dict(self) -> dict:
        return asdict(self)

    def record(self, ts: float, causal: bool, replaced: bool) -> dict:
        """The table metadata `swing_estimator` (docs/formats.md): the model, sample time [s],
        which estimate and whether it replaced swing_n, swing_e."""
        return {**self.to_dict(), "causal": causal, "ts": ts, "replaced": replaced, "band_hz": list(self.band_hz)}


def _terms(v, q, ts):
    accel = np.gradient(np.asarray(v, float), ts, axis=0)
    return force_terms(v, q, accel)


def _regress(ab, fb, vb, ts, length, zeta, ratio):
    """Least squares of eq. (1) with theta = eq. (2)'s response, a - f = r (g theta + f) - d v,
    band-limited (ab, fb, vb), for (r >= 0, d) or d alone (r given): (r, d, relative residual)."""
    th = pendulum_response(ab, ts, length, zeta)
    k = min(int(SETTLE_S / ts), len(ab) // 4)
    y, pend, vv = (ab - fb)[k:].ravel(), (GRAVITY * th + fb)[k:].ravel(), -vb[k:].ravel()
    r = ratio
    if ratio is None:
        r, d = np.linalg.lstsq(np.stack([pend, vv], 1), y, rcond=None)[0]
        r = max(r, 0.0)  # a mass ratio is not negative: the constrained optimum is then on r = 0
    if ratio is not None or r == 0.0:
        d = float(np.dot(vv, y - r * pend) / max(np.dot(vv, vv), 1e-300))
    resid = y - r * pend - d * vv
    return float(r), float(d), float(np.sum(resid ** 2) / max(np.sum(y ** 2), 1e-300))


#: a payload mass below this many standard deviations counts as no payload
SIGNIFICANT_SIGMAS = 2.0


def mass_ratio(estimate: dict) -> tuple[float, float, bool]:
    """The payload-to-vehicle mass ratio m_p / m_q [1] of a mass estimate (`MassReport.to_dict()`,
    or a file read by `read_mass_estimate`), its relative std [1], and whether the payload is
    significant; a payload within SIGNIFICANT_SIGMAS of zero gives ratio 0 (no payload)."""
    std = float(estimate.get("statistical_std_kg", estimate.get("std_kg", 0.0)))  # is there a payload at all
    mp, mq = float(estimate["payload_mass_kg"]), float(estimate["vehicle_mass_kg"])
    if mp <= SIGNIFICANT_SIGMAS * std or mp <= 0:
        return 0.0, 0.0, False
    return mp / mq, std / mp, True


class NoConvergence(DataError):
    """The joint fit does not converge: the mass ratio must be given."""


def swing_model(v, q, ts: float, ratio: float | None = None, ratio_source: str = "given",
                length: float | None = None) -> SwingModel:
    """The swing estimator's model: the joint fit's (ratio None; NoConvergence when it does not
    converge), with the mass ratio fixed (ratio > 0), or the zero estimate of no payload (ratio
    0). `joint_fit` records the joint fit's outcome either way.

    Parameters
    ----------
    v : array_like, shape (N, 3)
        Velocity NED [m/s].
    q : array_like, shape (N, 4)
        Attitude quaternion (w, x, y, z).
    ts : float
        Sample time [s].
    ratio : float, optional
        Payload-to-vehicle mass ratio; None fits it.
    ratio_source : str
        Where a given ratio comes from (recorded).
    length : float, optional
        Pendulum length [m]; None fits it over a grid.

    Returns
    -------
    SwingModel
    """
    joint = fit_swing_model(v, q, ts, None, length)
    if ratio is None:
        if not joint.joint_fit["converged"]:
            raise NoConvergence("the joint fit of force balance and pendulum does not converge ("
                                + "; ".join(joint.joint_fit["reasons"]) + ")")
        joint.ratio_source = "joint fit of force balance and pendulum"
        return joint
    if ratio > 0:
        model = fit_swing_model(v, q, ts, ratio, length)
        model.ratio_source = ratio_source
    else:
        model = SwingModel(0.0, 0.0, length or 1.0, 0.0, 0.0, 0.0, ratio_source, joint.joint_fit, band_hz=BAND_HZ)
    model.joint_fit = joint.joint_fit
    return model


def fit_swing_model(v, q, ts: float, ratio: float | None = None, length: float | None = None,
                    max_residual: float = 0.5) -> SwingModel:
    """Eq. (1) and (2) fitted jointly to velocity v (n, 3) [m/s] and attitude q (n, 4): the drag,
    the pendulum length and damping ratio (over a grid, or `length` [m] given) and, when `ratio`
    is None, the mass ratio. The joint fit converges when r > 0, the length is inside the grid
    and the relative residual is below `max_residual`; `joint_fit` says which held."""
    a, f, vh = _terms(v, q, ts)
    band = [_bandpass(x, ts) for x in (a, f, vh)]
    lengths = (length,) if length is not None else LENGTH_GRID_M
    best = None
    for l in lengths:
        for z in ZETA_GRID:
            r, d, res = _regress(*band, ts, l, z, ratio)
            if best is None or res < best[0]:
                best = (res, l, z, r, d)
    res, l, z, r, d = best
    edge = length is None and l in (LENGTH_GRID_M[0], LENGTH_GRID_M[-1])
    reasons = [text for bad, text in ((ratio is None and not r > 0, "no positive mass ratio explains the data"),
                                      (edge, f"length {l:.2f} m is at the grid's edge"),
                                      (res > max_residual, f"relative residual {res:.2f} > {max_residual:g}")) if bad]
    fit = {"ratio": r, "drag_per_s": d, "length_m": float(l), "zeta": float(z), "relative_residual": res,
           "converged": not reasons, "reasons": reasons}
    model = SwingModel(ratio=float(r), drag=float(d), length_m=float(l), zeta=float(z), noise_rad=0.0,
                       process_rad_s=0.0, ratio_source="given" if ratio is not None else "joint fit", joint_fit=fit,
                       band_hz=estimate_band(float(l), float(r)))
    return _with_noise(model, a, f, vh, band[0], ts)


def estimate_band(length_m: float, ratio: float) -> tuple[float, float]:
    """The offline estimate's pass band [Hz]: BAND_HZ, its upper edge lowered to twice the swing
    frequency of eq. 4.3 (w^2 = g / l (1 + r)): above it the differentiated velocity noise
    outweighs the swing, and would teach a model identified from the estimate a swing that
    follows the velocity's noise."""
    mode_hz = np.sqrt(GRAVITY / length_m * (1.0 + max(ratio, 0.0))) / (2 * np.pi)
    return (BAND_HZ[0], float(min(BAND_HZ[1], 2.0 * mode_hz)))


def _with_noise(model: SwingModel, a, f, v, ab, ts) -> SwingModel:
    """The noise levels, from the data: of eq. (1), its content above the pass band; of eq. (2)
    (the observer's process noise), its per-step residual on the band-limited eq. (1); and the
    two equations' in-band RMS disagreement (the offline estimate's uncertainty); `ab` is `a`
    band-passed, as the fit has it."""
    if not model.ratio > 0:
        return model
    raw = force_balance(a, f, v, model.ratio, model.drag)
    th = _bandpass(raw, ts)
    model.noise_rad = float(np.std(raw - _bandpass(raw, ts, (None, BAND_HZ[1]))))
    w2, c = GRAVITY / model.length_m, 2 * model.zeta * np.sqrt(GRAVITY / model.length_m)
    rate = np.gradient(th, ts, axis=0)
    model.process_rad_s = float(np.std(np.gradient(rate, ts, axis=0) + c * rate + w2 * th + ab / model.length_m) * np.sqrt(ts))
    k = min(int(SETTLE_S / ts), len(th) // 4)
    model.disagreement_rad = float(np.std((th - pendulum_response(ab, ts, model.length_m, model.zeta))[k:]))
    return model


@dataclass
class SwingEstimate:
    swing: np.ndarray  # (n, 2) [rad], heading frame (swing_n, swing_e)
    std: np.ndarray  # (n, 2) [rad]

    def columns(self, table: dict, measured: tuple[str, str] | None, replace: bool) -> dict:
        """The table's columns (name -> array) plus swing_n_est, swing_e_est and their *_std; with
        `replace`, the estimate also as swing_n, swing_e, and a measured swing_n, swing_e (the
        `measured` columns) kept as swing_n_measured, swing_e_measured."""
        out = dict(table)
        for i, axis in enumerate("ne"):
            out[f"swing_{axis}_est"], out[f"swing_{axis}_est_std"] = self.swing[:, i], self.std[:, i]
        if replace:
            if measured == SWING:
                out["swing_n_measured"], out["swing_e_measured"] = out["swing_n"], out["swing_e"]
            out["swing_n"], out["swing_e"] = self.swing[:, 0].copy(), self.swing[:, 1].copy()
        return out


SWING, MEASURED = ("swing_n", "swing_e"), ("swing_n_measured", "swing_e_measured")


def measured_columns(names, meta: dict) -> tuple[str, str] | None:
    """The columns of a table (column `names`, metadata `meta`) holding a measured swing: those a
    replacing estimate kept (MEASURED), else swing_n, swing_e unless such an estimate wrote them."""
    found = next((c for c in (MEASURED, SWING) if all(n in names for n in c)), None)
    if MEASURED[0] not in names and meta.get("swing_estimator", {}).get("replaced"):
        return None  # swing_n is an earlier estimate, not a measurement
    return found


def estimate_swing(v, q, ts: float, model: SwingModel, causal: bool = False, ratio_std: float = 0.0) -> SwingEstimate:
    """The swing from velocity and attitude: offline, eq. (1) with central differences through
    the zero-phase band-pass `model.band_hz`; causal, `SwingObserver`'s filter. Zero where the
    model has no payload (r <= 0). 1-sigma uncertainty: offline, the in-band RMS disagreement of
    eq. (1) and eq. (2); causal, the filter's steady-state one; plus `ratio_std` times |theta|.

    Parameters
    ----------
    v, q, ts
        Velocity NED (N, 3) [m/s], attitude quaternion (N, 4) (w, x, y, z), sample time [s].
    model : SwingModel
        From `swing_model`.
    causal : bool
        The onboard (causal) filter instead of the offline estimate.
    ratio_std : float
        Relative error of the mass ratio.

    Returns
    -------
    SwingEstimate
        swing (N, 2) [rad] in the heading frame (swing_n, swing_e), and its std.
    """
    v = np.asarray(v, float)
    if not model.ratio > 0:
        zero = np.zeros((len(v), 2))
        return SwingEstimate(zero, zero.copy())
    if causal:
        observer = SwingObserver(model.to_dict(), ts)
        theta, base = observer.run(v, q), observer.std
    else:
        a, f, vh = _terms(v, q, ts)
        theta, base = _bandpass(force_balance(a, f, vh, model.ratio, model.drag), ts, model.band_hz), model.disagreement_rad
    return SwingEstimate(theta, np.hypot(base, theta * ratio_std))


class SwingObserver:
    """The causal estimate: a steady-state Kalman filter on eq. (2) per axis, state
    [theta, theta', b], driven by the backward-difference acceleration and measured by eq. (1),
    z = theta + b; one sample at a time, numpy only (the onboard runner uses it)."""

    OFFSET_WALK = 0.002  # offset random walk [rad per sqrt(s)]: attitude bias and wind drift

    def __init__(self, params: dict, ts: float):
        self.ratio, self.drag = float(params["ratio"]), float(params["drag"])
        self.ts = float(ts)
        l, zeta = float(params["length_m"]), float(params["zeta"])
        w = np.sqrt(GRAVITY / l)
        a = np.array([[0.0, 1.0, 0.0], [-w * w, -2 * zeta * w, 0.0], [0.0, 0.0, 0.0]])
        b = np.array([0.0, -1.0 / l, 0.0])  # acceleration enters theta'' as -a / l
        self.A, B = zero_order_hold(a, b, self.ts)  # the acceleration held over the step
        self.B = B[:, 0]
        Q = np.diag([1e-12, float(params["process_rad_s"]) ** 2, self.OFFSET_WALK ** 2]) * self.ts
        Rn = max(float(params["noise_rad"]), 1e-4) ** 2
        H = np.array([1.0, 0.0, 1.0])
        # the steady prior error covariance: the control Riccati iteration on the dual (A', H'), from
        # the prior of the posterior 0.1 I (slow modes, the offset's, may still creep after 20000 steps)
        start = 0.1 * self.A @ self.A.T + Q
        prior, _ = riccati_iteration(self.A.T, H[:, None], Q, [[Rn]], start, iterations=20000, tolerance=1e-15)
        self.gain = prior @ H / (H @ prior @ H + Rn)
        error_covariance = prior - np.outer(self.gain, H @ prior)
        self.std = float(np.sqrt(max(error_covariance[0, 0], 0.0)))
        self.reset()

    def reset(self) -> None:
        self.x = None
        self.v_prev = None

    def update(self, v, q) -> np.ndarray:
        """One sample: NED velocity v (3,) [m/s], attitude q (4,) -> heading-frame swing (2,) [rad]."""
        v = np.asarray(v, float).reshape(1, 3)
        accel = np.zeros((1, 3)) if self.v_prev is None else (v - self.v_prev) / self.ts
        self.v_prev = v
        a, f, vh = force_terms(v, np.asarray(q, float).reshape(1, 4), accel)
        z = force_balance(a, f, vh, self.ratio, self.drag)[0]
        if self.x is None:
            self.x = np.zeros((3, 2))
            self.x[2] = z  # the offset absorbs the first measurement
        x = self.A @ self.x + np.outer(self.B, a[0])
        self.x = x + np.outer(self.gain, z - x[0] - x[2])
        return self.x[0].copy()

    def signals(self, signals: dict) -> dict:
        """`update` from named signals (vn, ve, vd, qw..qz): {"swing_n", "swing_e"} [rad]."""
        th = self.update([signals[k] for k in ("vn", "ve", "vd")], [signals[k] for k in ("qw", "qx", "qy", "qz")])
        return {"swing_n": float(th[0]), "swing_e": float(th[1])}

    def run(self, v, q) -> np.ndarray:
        """`update` over every sample of v (n, 3) and q (n, 4): the causal estimate (n, 2) [rad]."""
        self.reset()
        return np.array([self.update(v[i], q[i]) for i in range(len(v))])


def swing_observer(controller: dict, ts: float) -> SwingObserver | None:
    """The observer a controller document asks for (swing_source "estimate"), else None."""
    if controller.get("swing_source", "sensor") != "estimate":
        return None
    return SwingObserver(controller["swing_estimator"], ts)


def compare(estimate: np.ndarray, measured: np.ndarray, ts: float, max_lag_s: float = 1.0) -> dict:
    """Estimate vs measured swing (one axis, [rad], same band): correlation, gain (least-squares
    slope of the estimate on the measurement), lag [s] (cross-correlation peak, parabolic
    interpolation; positive: the estimate is late), RMS error [deg], measured RMS [deg]."""
    e, m = estimate - estimate.mean(), measured - measured.mean()
    if not np.any(e):  # a zero estimate (no payload) has no correlation or lag
        return {"correlation": None, "gain": 0.0, "lag_s": None, "rms_error_deg": float(np.degrees(np.std(m))),
                "measured_rms_deg": float(np.degrees(np.std(m))), "estimate_rms_deg": 0.0}
    k = int(round(max_lag_s / ts))
    lags = np.arange(-k, k + 1)
    xc = np.array([np.dot(e[max(j, 0):len(e) + min(j, 0)], m[max(-j, 0):len(m) - max(j, 0)]) for j in lags])
    i = int(np.argmax(xc))
    frac = 0.0
    if 0 < i < len(xc) - 1:
        den = xc[i - 1] - 2 * xc[i] + xc[i + 1]
        frac = 0.5 * (xc[i - 1] - xc[i + 1]) / den if den != 0 else 0.0
    return {
        "correlation": float(np.corrcoef(e, m)[0, 1]),
        "gain": float(np.dot(e, m) / max(np.dot(m, m), 1e-300)),
        "lag_s": float((lags[i] + frac) * ts),
        "rms_error_deg": float(np.degrees(np.sqrt(np.mean((e - m) ** 2)))),
        "measured_rms_deg": float(np.degrees(np.std(m))),
        "estimate_rms_deg": float(np.degrees(np.std(e))),
    }


def compare_axes(estimate: np.ndarray, measured: np.ndarray, ts: float, band=BAND_HZ) -> dict:
    """`compare` per axis {"n", "e"}, both signals through the same zero-phase pass band [Hz]."""
    e, m = _bandpass(np.asarray(estimate, float), ts, band), _bandpass(np.asarray(measured, float), ts, band)
    return {axis: compare(e[:, i], m[:, i], ts) for i, axis in enumerate("ne")}
