"""The linear model that identification, control design and the onboard runner share (numpy only).

x_{k+1} = A x_k + B (u_k - u_bar), y_k = C x_k on a grid of ts seconds. In the delay layout
(thesis eq. 4.8, Fig. 4.4) x_k = [y_k; y_{k-1}; ...; y_{k-q+1}]: the first ny rows of (A, B)
are the model, the rows below the exact delay shift with zero input. Here, once each: that shift
(`delay_shift`), its test (`is_delay_shift`), the eigenvalue magnitudes and spectral radius, and
the projection of eigenvalues onto the unit circle (`project_eigenvalues`; HAVOK's thesis
correction of Lambda, models.eigen.correct_eigenvalues, is a different rule with another name),
the input-effect (direction) check (`wrong_way_inputs`) and a controller file's model section as
matrices (`expand_model`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from .errors import DataError

#: the front end's signals: per input (an acceleration setpoint [m/s^2]) its velocity output and
#: velocity reference; the swing angles [rad] it can measure
VELOCITY_OF = {"an_sp": ("vn", "vn_sp"), "ae_sp": ("ve", "ve_sp")}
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
    return float(np.max(np.abs(np.linalg.eigvals(a))))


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


@dataclass(frozen=True)
class Identification:
    """How an identified model was made.

    Parameters
    ----------
    method : str
        "dmdc" (thesis sec. 4.4) or "havok" (sec. 4.5).
    rank : int
        The SVD truncation rank p.
    singular_values : numpy.ndarray
        Every singular value of the data matrix, descending (none for an average).
    windows : dict
        The windows it trained on and is scored on (models.protocol.Windows.to_dict with the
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
