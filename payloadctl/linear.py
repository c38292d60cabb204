"""The linear model that identification, control design and the onboard runner share (numpy only).

x_{k+1} = A x_k + B (u_k - u_bar), y_k = C x_k on a grid of ts seconds. In the delay layout
(thesis eq. 4.8, Fig. 4.4) x_k = [y_k; y_{k-1}; ...; y_{k-q+1}]: the first ny rows of (A, B)
are the model, the rows below the exact delay shift with zero input. Here, once each: that shift
(`delay_shift`), its test (`is_delay_shift`), the eigenvalue magnitudes and spectral radius, and
the projection of eigenvalues onto the unit circle (`project_eigenvalues`; HAVOK's thesis
correction of Lambda, models.eigen.correct_eigenvalues, is a different rule with another name),
the input-effect (direction) check (`wrong_way_inputs`), a controller file's model section as
matrices (`expand_model`), the zero-order hold (`zero_order_hold`, with a numpy-only `expm`), the Riccati
iteration (`riccati_iteration`, control and dual) and the mode analysis (`oscillatory_modes`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from .constants import VELOCITY_OF
from .errors import DataError

#: the front end's signals: per input its velocity output and reference (constants.VELOCITY_OF);
#: the swing angles [rad] it can measure
SWING_OUTPUTS = ("swing_n", "swing_e", "swing2_n", "swing2_e")
#: units of the signals a controller knows
UNITS = {"vn": "m/s", "ve": "m/s", "swing_n": "rad", "swing_e": "rad", "swing2_n": "rad", "swing2_e": "rad",
         "an_sp": "m/s^2", "ae_sp": "m/s^2"}


def delay_shift(top_a: np.ndarray, top_b: np.ndarray, delays: int) -> tuple[np.ndarray, np.ndarray]:
    """The delay-layout (A, B) whose first ny rows are `top_a` (ny, ny q), `top_b` (ny, nu) and
    whose other rows are the exact shift y_{k-j} -> y_{k-j} one slot older, with zero input
    (thesis Fig. 4.4)."""
    ny = top_a.shape[0]
    n = ny * delays
    a = np.zeros((n, n))
    a[:ny] = top_a
    a[ny:, : n - ny] = np.eye(n - ny)
    b = np.zeros((n, top_b.shape[1]))
    b[:ny] = top_b
    return a, b


def output_rows(a: np.ndarray, b: np.ndarray, ny: int) -> np.ndarray:
    """G = [B, A, A_d] (ny, nu + n): the first ny rows of a delay model, the rows that predict
    y_{k+1} from [u_k; x_k] (thesis eq. 4.5)."""
    return np.hstack([b[:ny], a[:ny]])


def from_output_rows(rows: np.ndarray, nu: int) -> tuple[np.ndarray, np.ndarray]:
    """The delay-layout (A, B) of output rows G = [B, A, A_d] (ny, nu + ny q) (output_rows' inverse)."""
    ny = rows.shape[0]
    return delay_shift(rows[:, nu:], rows[:, :nu], (rows.shape[1] - nu) // ny)


def is_delay_shift(a: np.ndarray, b: np.ndarray | None, ny: int) -> bool:
    """True when the rows of (A, B) below the first ny are the exact delay shift with zero input."""
    n = a.shape[0]
    if n == ny or n % ny:
        return False
    return (np.array_equal(a[ny:, : n - ny], np.eye(n - ny)) and not np.any(a[ny:, n - ny :])
            and (b is None or not np.any(b[ny:])))


def eigenvalue_magnitudes(a: np.ndarray) -> np.ndarray:
    """|eigenvalues| of A, descending."""
    return np.sort(np.abs(np.linalg.eigvals(a)))[::-1]


def spectral_radius(a: np.ndarray) -> float:
    """The largest eigenvalue magnitude of A."""
    return float(spectral_radii(a))


def spectral_radii(a: np.ndarray) -> np.ndarray:
    """The largest eigenvalue magnitude of each matrix of a stack (..., n, n) (one LAPACK call each)."""
    return np.max(np.abs(np.linalg.eigvals(a)), axis=-1)


#: the seconds over which an input's step must have moved its own velocity output forward
RESPONSE_SECONDS = 0.3


def velocity_pairs(outputs, inputs) -> list[tuple[int, int, str]]:
    """(input index, index of its velocity output, input name) of every acceleration input whose
    velocity (VELOCITY_OF) is among `outputs`."""
    outputs = list(outputs)
    return [(i, outputs.index(VELOCITY_OF[name][0]), name) for i, name in enumerate(inputs)
            if name in VELOCITY_OF and VELOCITY_OF[name][0] in outputs]


def wrong_way_inputs(A, B, C, ts: float, pairs) -> list[str]:
    """The input-effect (direction) check: one message per input whose unit step does not raise its
    own velocity output after RESPONSE_SECONDS (an acceleration setpoint speeds the vehicle up
    along its axis), i.e. a reversed B or labels swapped onto another output; empty when all pass.
    `pairs`: (input index, velocity output index, input name), as velocity_pairs gives."""
    steps = max(1, round(RESPONSE_SECONDS / ts))
    x = np.zeros_like(np.asarray(B, dtype=float))
    for _ in range(steps):
        x = A @ x + B
    response = C @ x  # outputs x inputs, `steps` after the step
    found = []
    for i, j, name in pairs:
        gain = float(response[j, i])
        if not gain > 0:
            found.append(f"a step of input {name} moves its velocity output the wrong way "
                         f"({gain:+.4g} m/s after {steps * ts:.2f} s per m/s^2): reversed or mislabelled model")
    return found


#: the identification methods (models.methods.METHODS holds one object per name) and split protocols
#: (models.protocol) a model file may name
METHOD_NAMES = ("dmdc", "havok")
PROTOCOLS = ("honest", "thesis")


@dataclass(frozen=True)
class Windows:
    """0-based half-open sample ranges [start, stop) of one fit or score."""

    protocol: str
    test: tuple[int, int]
    train: tuple[int, int]
    offset: tuple[int, int]  # samples whose mean input is u_bar
    scale: tuple[int, int]  # samples whose output range normalises NMAE
    guard: int  # samples skipped between test and training windows (honest)

    def to_dict(self, ts: float) -> dict:
        def span(w):
            return {"start_sample": w[0], "stop_sample": w[1], "samples": w[1] - w[0],
                    "start_s": round(w[0] * ts, 9), "stop_s": round(w[1] * ts, 9)}

        return {"protocol": self.protocol, "test": span(self.test), "train": span(self.train),
                "input_offset": span(self.offset), "normalisation": span(self.scale), "guard_samples": self.guard}

    @classmethod
    def from_dict(cls, d: dict) -> "Windows":
        def w(key):
            return (int(d[key]["start_sample"]), int(d[key]["stop_sample"]))

        return cls(d["protocol"], w("test"), w("train"), w("input_offset"), w("normalisation"), int(d["guard_samples"]))


@dataclass(frozen=True)
class Identification:
    """How an identified model was made.

    Parameters
    ----------
    method : str
        "dmdc" (thesis sec. 4.4), "havok" (sec. 4.5) or "recursive-dmdc" (models.recursive).
    rank : int
        The SVD truncation rank p.
    singular_values : numpy.ndarray
        Every singular value of the data matrix, descending (none for an average).
    windows : dict
        The windows it trained on and is scored on (Windows.to_dict with the
        scoring entries: test_seconds, horizon_seconds, rollouts, rule).
    matrices : dict
        The method's own matrices: DMDc A, A_d, B (eq. 4.5); HAVOK A_tilde, B_tilde (eq. 4.12)
        in the thesis's oldest-first order.
    options : dict
        Fit options: output scaling; HAVOK stabilise; refinements; ensemble members.
    """

    method: str
    rank: int
    singular_values: np.ndarray
    windows: dict
    matrices: dict = field(default_factory=dict)
    options: dict = field(default_factory=dict)


@dataclass
class LinearModel:
    """x_{k+1} = A x_k + B (u_k - u_bar), y_k = C x_k, on a grid of `ts` seconds: the one model
    type that identification, the model files, prediction, control design and the runner share.

    Parameters
    ----------
    A, B, C : numpy.ndarray
        (n, n), (n, nu), (ny, n).
    output_to_state : numpy.ndarray
        (n, ny): the state of constant outputs y.
    outputs, inputs : list of str
        The signals' names (units: `units`).
    ts : float
        Sample time [s].
    u_bar : numpy.ndarray
        (nu,): the input offset (thesis sec. 4.6.6).
    layout : str
        "delay" (x_k = [y_k; ...; y_{k-q+1}], eq. 4.8) or "state".
    delays : int, optional
        q of a delay model.
    states : list of str, optional
        The state entries' names of a "state" model.
    provenance : dict
        Where the model comes from (the table's sha256, source, history; control design's notes).
    identification : Identification, optional
        How an identified model was made (read through `method`, `rank`, `windows`, ...); None
        for a model built from physics (the white box).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    output_to_state: np.ndarray
    outputs: list
    inputs: list
    ts: float
    u_bar: np.ndarray
    layout: str
    delays: int | None = None
    states: list | None = None
    provenance: dict = field(default_factory=dict)
    identification: Identification | None = None

    @cached_property
    def eigenvalue_magnitudes(self) -> np.ndarray:
        """|eigenvalues| of A, descending (computed on first use: O(n^3))."""
        return eigenvalue_magnitudes(self.A)

    @property
    def spectral_radius(self) -> float:
        return float(self.eigenvalue_magnitudes[0])

    @property
    def n_outputs(self) -> int:
        return len(self.outputs)

    @property
    def output_rows(self) -> np.ndarray:
        """G = [B, A, A_d] of a delay model (output_rows)."""
        return output_rows(self.A, self.B, self.n_outputs)

    def units(self) -> dict:
        """Signal name -> unit, for the outputs and inputs.

        Returns
        -------
        dict
        """
        return {name: UNITS.get(name, "") for name in [*self.outputs, *self.inputs]}

    def wrong_way_inputs(self) -> list[str]:
        """wrong_way_inputs of this model.

        Returns
        -------
        list of str
            One message per input moving its velocity output the wrong way; empty when none does.
        """
        return wrong_way_inputs(self.A, self.B, self.C, self.ts, velocity_pairs(self.outputs, self.inputs))

    @property
    def warnings(self) -> list[str]:
        """What makes this model a poor one, though still a model fit, search and predict read and
        score: each input moving its velocity output the wrong way (wrong_way_inputs; a controller
        is refused from such a model, control.export)."""
        return self.wrong_way_inputs()

    def _identified(self) -> Identification:
        if self.identification is None:
            raise AttributeError("this model was not identified from data (it has no identification)")
        return self.identification

    method = property(lambda self: self._identified().method, doc="Identification.method")
    rank = property(lambda self: self._identified().rank, doc="Identification.rank")
    singular_values = property(lambda self: self._identified().singular_values, doc="Identification.singular_values")
    windows = property(lambda self: self._identified().windows, doc="Identification.windows")
    matrices = property(lambda self: self._identified().matrices, doc="Identification.matrices")
    options = property(lambda self: self._identified().options, doc="Identification.options")


def delay_model(A, B, outputs, inputs, ts, u_bar, delays, provenance=None,
                identification: Identification | None = None) -> LinearModel:
    """A delay-layout model x_k = [y_k; ...; y_{k-q+1}] (thesis eq. 4.8) from its (A, B)."""
    ny = len(outputs)
    n = ny * delays
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    if A.shape != (n, n) or B.shape != (n, len(inputs)):
        raise DataError(f"model matrices have shapes {A.shape}, {B.shape}; expected ({n}, {n}), ({n}, {len(inputs)})")
    C = np.zeros((ny, n))
    C[:, :ny] = np.eye(ny)
    return LinearModel(A, B, C, np.tile(np.eye(ny), (delays, 1)), list(outputs), list(inputs), float(ts),
                       np.asarray(u_bar, dtype=float), "delay", delays, None, provenance or {}, identification)


def expand_model(model: dict):
    """(A, B, C, output_to_state) of a controller file's `model` section (docs/formats.md; the one
    reading of it that the store's meaning check, control design and the runner share).

    layout "delay": x_k = [y_k; y_{k-1}; ...; y_{k-q+1}], stored as the top rows A_top (ny, ny*q)
    and B_top (ny, nu); the rows below are the exact shift. layout "state": A, B, C and
    output_to_state (the state of a steady output, e.g. [v, 0, 0] for a velocity v) stored whole.
    """
    if model["layout"] == "delay":
        A_top = np.asarray(model["A_top"], dtype=float)
        B_top = np.asarray(model["B_top"], dtype=float)
        ny, n = A_top.shape
        q = n // ny
        A, B = delay_shift(A_top, B_top, q)
        C = np.zeros((ny, n))
        C[:, :ny] = np.eye(ny)
        return A, B, C, np.tile(np.eye(ny), (q, 1))
    return tuple(np.asarray(model[k], dtype=float) for k in ("A", "B", "C", "output_to_state"))


def project_eigenvalues(model: LinearModel) -> LinearModel:
    """Eigenvalues outside the unit circle projected onto it (lambda -> lambda/|lambda|), the real
    part kept; a delay-layout model whose shift rows this changes becomes a "state" model."""
    lam, V = np.linalg.eig(model.A)
    outside = np.abs(lam) > 1.0
    if not outside.any():
        return model
    lam = np.where(outside, lam / np.abs(lam), lam)
    A = np.real(V @ np.diag(lam) @ np.linalg.inv(V))
    layout = model.layout
    if layout == "delay":
        ny, n = len(model.outputs), A.shape[0]
        shift = np.zeros((n - ny, n))
        shift[:, : n - ny] = np.eye(n - ny)
        if not np.allclose(A[ny:], shift, atol=1e-12):  # no longer a pure delay line: store it whole
            layout = "state"
    return replace(model, A=A, layout=layout, provenance=dict(model.provenance, stabilised=True))


def expm(m: np.ndarray) -> np.ndarray:
    """Matrix exponential e^M by scaling and squaring of a 16-term Taylor series (small matrices;
    numpy only, so the onboard runner's swing observer can use it)."""
    m = np.asarray(m, dtype=float)
    s = max(0, int(np.ceil(np.log2(max(np.abs(m).sum(1).max(), 1e-300)))) + 1)  # ||M / 2^s||_inf <= 1/2
    x = m / 2 ** s
    e, term = np.eye(len(m)), np.eye(len(m))
    for k in range(1, 16):
        term = term @ x / k
        e = e + term
    for _ in range(s):
        e = e @ e
    return e


def zero_order_hold(a: np.ndarray, b: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Discrete (A, B) of the continuous x' = a x + b u at step `ts` [s], u held between steps:
    exp([[a, b], [0, 0]] ts) = [[A, B], [0, I]] (the white box, the structured model, the swing observer)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if b.ndim == 1:
        b = b[:, None]
    n, m = b.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n], block[:n, n:] = a * ts, b * ts
    phi = expm(block)
    return phi[:n, :n], phi[:n, n:]


def riccati_iteration(A, B, Q, R, start=None, iterations: int = 5000,
                      tolerance: float = 1e-10) -> tuple[np.ndarray, bool]:
    """The Riccati difference equation X+ = Q + A' X A - A' X B (R + B' X B)^-1 B' X A iterated from
    `start` (default Q) until no entry moves by more than `tolerance` * max(1, max |X|), toward the
    stabilising solution of the discrete algebraic Riccati equation (numpy only). The control
    form (A, B): the LQR cost-to-go; the dual (A', C'): a Kalman filter's prior error covariance.
    Returns (X, converged): the last finite iterate, and whether it met the tolerance (False when it
    diverges or `iterations` pass first)."""
    A, B, Q, R = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, Q, R))
    X = np.array(Q if start is None else start, dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):  # a diverging iteration is an answer, not a fault
        for _ in range(iterations):
            BX = B.T @ X
            nxt = Q + A.T @ X @ A - (BX @ A).T @ np.linalg.solve(R + BX @ B, BX @ A)
            nxt = 0.5 * (nxt + nxt.T)
            if not np.all(np.isfinite(nxt)):
                return X, False
            if np.max(np.abs(nxt - X)) <= tolerance * max(1.0, np.max(np.abs(nxt))):
                return nxt, True
            X = nxt
    return X, False


#: a swing mode is damped at most this much (a well-damped mode is the velocity loop's)
SWING_DAMPING_MAX = 0.2


def discrete_mode(z: complex, ts: float) -> dict:
    """The oscillation of discrete eigenvalue z at step ts [s]: s = ln(z)/ts, its damped
    frequency_hz = |Im s| / 2 pi, damping_ratio = -Re s / |s| and period_s."""
    s = np.log(z) / ts
    omega = abs(s)
    return {"frequency_hz": float(abs(s.imag) / (2 * np.pi)), "damping_ratio": float(-s.real / omega),
            "period_s": float(2 * np.pi / abs(s.imag))}


def oscillatory_modes(A, B, C_swing, ts: float, static: bool = False) -> list:
    """The oscillatory modes of x+ = A x + B r, ranked by their resonant peak in the swing
    outputs, |C_s v_i| |w_i^T B| / (1 - |lambda_i|) (the mode's frequency response at its own
    frequency: a lightly damped swing mode outranks a well-damped velocity-loop mode that
    leans the payload as much), or with `static` by their static contribution,
    |C_s v_i| |w_i^T B| / |1 - lambda_i| (control.mpc.swing_mode's); each `discrete_mode` with
    its weight (share of the total score)."""
    lam, V = np.linalg.eig(np.asarray(A, dtype=float))
    W = np.linalg.inv(V)
    found = []
    for i, z in enumerate(lam):
        if z.imag <= 0 or abs(np.angle(z)) < 1e-3 or abs(z) < 1e-6:
            continue
        score = np.linalg.norm(C_swing @ V[:, i]) * np.linalg.norm(W[i] @ B) / (abs(1.0 - z) if static else max(1.0 - abs(z), 1e-9))
        found.append((float(score), z))
    found.sort(key=lambda item: -item[0])
    total = sum(s for s, _ in found) or 1.0
    return [dict(discrete_mode(z, ts), weight=s / total) for s, z in found]
