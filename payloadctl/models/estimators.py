"""DMDc and HAVOK as estimator objects, in the manner of scikit-learn and pysindy.

    model = DMDc(delays=8, rank=6).fit(flight)        # a Flight: its training window, honest protocol
    model = DMDc(delays=8, rank=6).fit(y, u)          # arrays: every sample trains
    y_pred = model.predict(u_future, history)         # open loop from any delay history
    nmae = model.score(flight)                        # rollouts on the test window (eq. 4.20)

Parameters are set in the constructor; `fit` returns the estimator, whose fitted attributes end
in an underscore (`A_`, `B_`, `u_bar_`, `singular_values_`, `spectral_radius_`, `model_`, the
LinearModel that `write_model` and `to_controller` take).
"""

from __future__ import annotations

import numpy as np

from ..errors import DataError, SettingError
from ..table import Flight
from .protocol import HORIZON_SECONDS, ROLLOUTS, TEST_SECONDS, Windows, rollout_starts, samples_for
from ..linear import Identification, LinearModel, delay_model
from .fitting import AXES, fit_delay_model, identify
from .prediction import score as score_model
from .metrics import nmae, output_range
from .rollout import rollout


class _DelayEstimator:
    """What DMDc and HAVOK share: fitting, prediction from a delay history, scoring."""

    method = ""

    def __init__(self, delays: int, rank: int, scaling: str = "degrees"):
        self.delays = int(delays)
        self.rank = int(rank)
        self.scaling = scaling

    def _options(self) -> dict:
        return {}

    def fit(self, y, u=None, *, outputs=None, inputs=None, ts: float = 1.0, protocol: str = "honest",
            test_seconds: float = TEST_SECONDS, train_seconds: float | None = None, u_bar=None):
        """Fit the model and return the estimator.

        Parameters
        ----------
        y : Flight or array_like, shape (N, ny)
            A flight table (then `u` is omitted and the columns come from `outputs` and `inputs`,
            default vn, swing_n and an_sp), or the measured outputs.
        u : array_like, shape (N, nu), optional
            The measured inputs, with array outputs.
        outputs, inputs : list of str, optional
            Column names; with arrays they name the signals (angles in rad are scaled to degrees
            inside the fit, as the thesis code did).
        ts : float
            Sample time [s] of array data.
        protocol, test_seconds, train_seconds : optional
            With a flight: the train/test windows (the honest protocol trains after the test window).
        u_bar : array_like, optional
            Input offset removed before fitting (default the mean training input, sec. 4.6.6).

        Returns
        -------
        self
            The fitted estimator.
        """
        if isinstance(y, Flight):
            if u is not None:
                raise SettingError("give a flight or arrays (y, u), not both")
            model = identify(y, self.method, self.delays, self.rank, outputs, inputs, protocol, test_seconds,
                             train_seconds, None, self._options().get("stabilise", True), self.scaling, u_bar)
            return self._set(model)
        if u is None:
            raise SettingError("arrays need both outputs y and inputs u")
        y, u = _columns(y), _columns(u)
        if len(y) != len(u):
            raise DataError(f"outputs ({len(y)} samples) and inputs ({len(u)} samples) differ in length")
        outputs = list(outputs or (AXES["n"][0] if y.shape[1] == 2 else [f"y{i}" for i in range(y.shape[1])]))
        inputs = list(inputs or (AXES["n"][1] if u.shape[1] == 1 else [f"u{i}" for i in range(u.shape[1])]))
        if len(outputs) != y.shape[1] or len(inputs) != u.shape[1]:
            raise SettingError(f"{len(outputs)} output and {len(inputs)} input names for {y.shape[1]} and {u.shape[1]} columns")
        u_bar = np.mean(u, axis=0) if u_bar is None else np.asarray(u_bar, dtype=float)
        a, b, singular_values, matrices, options = fit_delay_model(
            self.method, y, u - u_bar, self.delays, self.rank, outputs, self._options().get("stabilise", True),
            self.scaling)
        whole = (0, len(y))
        windows = Windows("honest", (0, 0), whole, whole, whole, 0).to_dict(ts)
        windows["test_seconds"] = 0.0
        identification = Identification(self.method, self.rank, singular_values, windows, matrices, options)
        return self._set(delay_model(a, b, outputs, inputs, float(ts), u_bar, self.delays,
                                     {"source": {"name": "arrays"}}, identification))

    def _set(self, model: LinearModel):
        self.model_ = model
        return self

    A_ = property(lambda self: self._fitted().A, doc="A (ny q, ny q) of the fitted model_.")
    B_ = property(lambda self: self._fitted().B, doc="B (ny q, nu) of the fitted model_.")
    u_bar_ = property(lambda self: self._fitted().u_bar, doc="The input offset u_bar (nu,) of model_.")
    singular_values_ = property(lambda self: self._fitted().singular_values, doc="Every singular value of the data matrix.")
    outputs_ = property(lambda self: list(self._fitted().outputs), doc="The output names.")
    inputs_ = property(lambda self: list(self._fitted().inputs), doc="The input names.")
    spectral_radius_ = property(lambda self: self._fitted().spectral_radius, doc="The largest |eigenvalue| of A_.")

    @classmethod
    def from_model(cls, model: LinearModel):
        """The fitted estimator of an identified model (read from a file, or picked by a search).

        Parameters
        ----------
        model : LinearModel
            A model of this estimator's method.

        Returns
        -------
        estimator
            Fitted, with the model's delays and rank.
        """
        if cls.method and model.method != cls.method:
            raise SettingError(f"a {model.method} model is not a {cls.method} estimator")
        est = cls(model.delays, model.rank, model.options.get("output_scaling", "degrees"))
        if "stabilise" in model.options:
            est.stabilise = bool(model.options["stabilise"])
        return est._set(model)

    def _fitted(self) -> LinearModel:
        if not hasattr(self, "model_"):
            raise SettingError(f"this {type(self).__name__} is not fitted yet: call fit first")
        return self.model_

    def predict(self, u, history) -> np.ndarray:
        """Open-loop prediction from a delay history, driven by the inputs `u`.

        Parameters
        ----------
        u : array_like, shape (R, nu)
            The inputs from the newest history sample on (u_bar is removed here).
        history : array_like, shape (delays, ny)
            The last `delays` outputs, oldest first (the newest is the initial condition).

        Returns
        -------
        numpy.ndarray, shape (R + 1, ny)
            The outputs from the newest history sample on, its own value first.
        """
        m = self._fitted()
        u, h = _columns(u), _columns(history)
        if h.shape != (m.delays, m.n_outputs) or u.shape[1] != len(m.inputs):
            raise DataError(f"history must be ({m.delays}, {m.n_outputs}) and inputs (R, {len(m.inputs)}), "
                            f"got {h.shape} and {u.shape}")
        x0 = h[::-1].reshape(1, -1)
        return rollout(m.A, m.B, x0, (u - m.u_bar)[None], m.n_outputs)[0]

    def nmae(self, y, u=None, *, rollouts: int = ROLLOUTS, horizon_seconds: float = HORIZON_SECONDS) -> float:
        """Mean NMAE (eq. 4.20) of open-loop rollouts on data the model did not train on.

        Parameters
        ----------
        y : Flight or array_like, shape (N, ny)
            A flight (scored on the model's test window, the protocol it was fitted under), or
            held-out outputs (scored over all of them).
        u : array_like, shape (N, nu), optional
            Held-out inputs, with array outputs.
        rollouts : int
            Equispaced rollout starts.
        horizon_seconds : float
            Length of each rollout [s].

        Returns
        -------
        float
            The mean over outputs of the NMAE (lower is better; 0 is a perfect prediction).
        """
        m = self._fitted()
        if isinstance(y, Flight):
            return score_model(m, y, n_rollouts=rollouts, horizon_seconds=horizon_seconds).nmae_mean
        y, u = _columns(y), _columns(u)
        whole = (0, len(y))
        windows = Windows("honest", whole, whole, whole, whole, 0)
        horizon = samples_for(horizon_seconds, m.ts)
        starts = rollout_starts(windows, m.delays, horizon, rollouts)
        preds = np.stack([self.predict(u[s:s + horizon - 1], y[s - m.delays + 1:s + 1]) for s in starts])
        measured = np.stack([y[s:s + horizon] for s in starts])
        return float(np.mean(nmae(preds, measured, output_range(y, whole))))


    def score(self, y, u=None, *, rollouts: int = ROLLOUTS, horizon_seconds: float = HORIZON_SECONDS) -> float:
        """`nmae` (kept until the estimators follow the scikit-learn contract).

        Parameters
        ----------
        y, u, rollouts, horizon_seconds
            As for `nmae`.

        Returns
        -------
        float
            The mean NMAE.
        """
        return self.nmae(y, u, rollouts=rollouts, horizon_seconds=horizon_seconds)


class DMDc(_DelayEstimator):
    """DMDc with delay coordinates (thesis sec. 4.4, eqs. 4.4-4.10).

    Parameters
    ----------
    delays : int
        Delay coordinates q [samples], the current one included.
    rank : int
        SVD truncation rank p of the data matrix Omega.
    scaling : str
        "degrees" (angles enter the fit in degrees, as the thesis code) or "none".
    """

    method = "dmdc"


class HAVOK(_DelayEstimator):
    """HAVOK with control (thesis sec. 4.5, eqs. 4.11-4.18).

    Parameters
    ----------
    delays : int
        Delay coordinates q [samples].
    rank : int
        SVD truncation rank p of the Hankel matrix Pi.
    scaling : str
        "degrees" or "none", as for DMDc.
    stabilise : bool
        The thesis code's eigenvalue correction of Lambda (protocol step 8).
    """

    method = "havok"

    def __init__(self, delays: int, rank: int, scaling: str = "degrees", stabilise: bool = True):
        super().__init__(delays, rank, scaling)
        self.stabilise = bool(stabilise)

    def _options(self) -> dict:
        return {"stabilise": self.stabilise}


ESTIMATORS = {"dmdc": DMDc, "havok": HAVOK}


def estimator(model: LinearModel):
    """The fitted DMDc or HAVOK estimator of an identified model."""
    return ESTIMATORS[model.method].from_model(model)


def _columns(a) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    return a[:, None] if a.ndim == 1 else a
