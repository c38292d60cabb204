"""DMDc and HAVOK as estimator objects, in the manner of scikit-learn and pysindy.

    model = DMDc(delays=8, rank=6).fit(flight)        # a Flight: its training window, honest protocol
    model = DMDc(delays=8, rank=6, ts=0.03).fit(y, u) # arrays: every sample trains
    y_pred = model.predict(u_future, history)         # open loop from any delay history
    error = model.nmae(flight)                        # rollouts on the test window (eq. 4.20)

The scikit-learn contract: every setting is a constructor keyword with a default (`DMDc()`
works), stored as given (get_params/set_params); `fit` takes only data and returns the
estimator, whose fitted attributes end in an underscore (`model_`, the identified
linear.LinearModel that `write_model` and `to_controller` take, and read-only views of it:
`A_`, `B_`, `u_bar_`, `singular_values_`, `spectral_radius_`); `score` is higher-is-better
(minus `nmae`). The method itself is a models.methods object, shared with the search.
"""

from __future__ import annotations

import inspect

import numpy as np

from ..errors import DataError, SettingError
from ..linear import Identification, LinearModel, delay_model
from ..table import Flight
from .fitting import AXES, fit_delay_model, identify
from .metrics import nmae, output_range
from .prediction import score as score_model
from .protocol import HORIZON_SECONDS, ROLLOUTS, TEST_SECONDS, Windows, rollout_starts, samples_for
from .rollout import rollout


class _DelayEstimator:
    """What DMDc and HAVOK share: the scikit-learn contract (keyword parameters with defaults that
    `__init__` only stores, get_params/set_params, a data-only `fit`, `score` higher-is-better),
    prediction from a delay history, and the error `nmae`."""

    method = ""

    def __init__(self, delays: int = 10, rank: int = 8, *, scaling: str = "degrees", outputs=None, inputs=None,
                 ts: float = 1.0, protocol: str = "honest", test_seconds: float = TEST_SECONDS,
                 train_seconds: float | None = None, u_bar=None, horizon_seconds: float = HORIZON_SECONDS,
                 rollouts: int = ROLLOUTS):
        self.delays = delays
        self.rank = rank
        self.scaling = scaling
        self.outputs = outputs
        self.inputs = inputs
        self.ts = ts
        self.protocol = protocol
        self.test_seconds = test_seconds
        self.train_seconds = train_seconds
        self.u_bar = u_bar
        self.horizon_seconds = horizon_seconds
        self.rollouts = rollouts

    @classmethod
    def _parameter_names(cls) -> list[str]:
        """The constructor keywords of `cls` and its bases (a subclass passes the shared ones on)."""
        names = []
        for klass in reversed(cls.__mro__):
            if "__init__" in vars(klass) and klass is not object:
                names += [p.name for p in inspect.signature(klass.__init__).parameters.values()
                          if p.name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD) and p.name not in names]
        return names

    def get_params(self, deep: bool = True) -> dict:
        """The constructor's parameters as set (scikit-learn's contract).

        Parameters
        ----------
        deep : bool
            Accepted for scikit-learn; there are no nested estimators.

        Returns
        -------
        dict
            Parameter name -> value; `type(est)(**est.get_params())` is an unfitted copy.
        """
        return {name: getattr(self, name) for name in self._parameter_names()}

    def set_params(self, **params):
        """Set constructor parameters by name (scikit-learn's contract).

        Parameters
        ----------
        **params
            Any of get_params' names.

        Returns
        -------
        self
        """
        known = self._parameter_names()
        for name, value in params.items():
            if name not in known:
                raise SettingError(f"{type(self).__name__} has no parameter {name!r} (it has {', '.join(known)})")
            setattr(self, name, value)
        return self

    def _stabilise(self) -> bool:
        return True

    def fit(self, y, u=None):
        """Fit the model with the constructor's settings and return the estimator.

        Parameters
        ----------
        y : Flight or array_like, shape (N, ny)
            A flight table (then `u` is omitted; the columns are `outputs` and `inputs`, default
            vn, swing_n and an_sp; the training window as `protocol`, `test_seconds` and
            `train_seconds` say), or the measured outputs (every sample trains, sample time `ts`).
        u : array_like, shape (N, nu), optional
            The measured inputs, with array outputs.

        Returns
        -------
        self
            The fitted estimator (`model_`, the identified linear.LinearModel).
        """
        delays, rank = int(self.delays), int(self.rank)
        if isinstance(y, Flight):
            if u is not None:
                raise SettingError("give a flight or arrays (y, u), not both")
            model = identify(y, self.method, delays, rank, outputs=self.outputs, inputs=self.inputs,
                             protocol=self.protocol, test_seconds=self.test_seconds, train_seconds=self.train_seconds,
                             stabilise=self._stabilise(), scaling=self.scaling, u_bar=self.u_bar)
            return self._set(model)
        if u is None:
            raise SettingError("arrays need both outputs y and inputs u")
        y, u = _columns(y), _columns(u)
        if len(y) != len(u):
            raise DataError(f"outputs ({len(y)} samples) and inputs ({len(u)} samples) differ in length")
        outputs = list(self.outputs or (AXES["n"][0] if y.shape[1] == 2 else [f"y{i}" for i in range(y.shape[1])]))
        inputs = list(self.inputs or (AXES["n"][1] if u.shape[1] == 1 else [f"u{i}" for i in range(u.shape[1])]))
        if len(outputs) != y.shape[1] or len(inputs) != u.shape[1]:
            raise SettingError(f"{len(outputs)} output and {len(inputs)} input names for {y.shape[1]} and {u.shape[1]} columns")
        u_bar = np.mean(u, axis=0) if self.u_bar is None else np.asarray(self.u_bar, dtype=float)
        a, b, singular_values, matrices, options = fit_delay_model(
            self.method, y, u - u_bar, delays, rank, outputs, self._stabilise(), self.scaling)
        whole = (0, len(y))
        windows = Windows("honest", (0, 0), whole, whole, whole, 0).to_dict(self.ts)
        windows["test_seconds"] = 0.0
        identification = Identification(self.method, rank, singular_values, windows, matrices, options)
        return self._set(delay_model(a, b, outputs, inputs, float(self.ts), u_bar, delays,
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
        """The fitted estimator of an identified model (read from a file, or picked by a search),
        its parameters those the model was fitted with.

        Parameters
        ----------
        model : LinearModel
            An identified model of this estimator's method.

        Returns
        -------
        estimator
            Fitted: `model_` is `model`.
        """
        if cls.method and model.method != cls.method:
            raise SettingError(f"a {model.method} model is not a {cls.method} estimator")
        w = model.windows
        params = dict(delays=model.delays, rank=model.rank, scaling=model.options.get("output_scaling", "degrees"),
                      outputs=list(model.outputs), inputs=list(model.inputs), ts=model.ts,
                      protocol=w.get("protocol", "honest"), test_seconds=w.get("test_seconds", TEST_SECONDS),
                      horizon_seconds=w.get("horizon_seconds", HORIZON_SECONDS), rollouts=w.get("rollouts", ROLLOUTS))
        if "stabilise" in cls._parameter_names():
            params["stabilise"] = bool(model.options.get("stabilise", True))
        return cls(**params)._set(model)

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

    def nmae(self, y, u=None, *, rollouts: int | None = None, horizon_seconds: float | None = None) -> float:
        """Mean NMAE (eq. 4.20) of open-loop rollouts on data the model did not train on.

        Parameters
        ----------
        y : Flight or array_like, shape (N, ny)
            A flight (scored on the model's test window, the protocol it was fitted under), or
            held-out outputs (scored over all of them).
        u : array_like, shape (N, nu), optional
            Held-out inputs, with array outputs.
        rollouts : int, optional
            Equispaced rollout starts (default the `rollouts` parameter).
        horizon_seconds : float, optional
            Length of each rollout [s] (default the `horizon_seconds` parameter).

        Returns
        -------
        float
            The mean over outputs of the NMAE (lower is better; 0 is a perfect prediction).
        """
        m = self._fitted()
        rollouts = self.rollouts if rollouts is None else rollouts
        horizon_seconds = self.horizon_seconds if horizon_seconds is None else horizon_seconds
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

    def score(self, y, u=None) -> float:
        """Higher is better (scikit-learn's contract): minus `nmae` at its defaults.

        Parameters
        ----------
        y, u
            As for `nmae`: a flight, or held-out outputs and inputs.

        Returns
        -------
        float
            -nmae (0 is a perfect prediction).
        """
        return -self.nmae(y, u)


#: the parameters both estimators take (numpydoc), after their own
_SHARED_PARAMETERS = """    outputs, inputs : list of str, optional
        Column names (default vn, swing_n and an_sp); with arrays they name the signals (angles
        in rad enter the fit in degrees under "degrees").
    ts : float
        Sample time [s] of array data (a flight brings its own).
    protocol : str
        With a flight: "honest" (train after the test window) or "thesis".
    test_seconds, train_seconds : float, optional
        With a flight: the test window [s] and the training length [s] (default all the rest).
    u_bar : array_like, optional
        Input offset removed before fitting (default the mean training input, sec. 4.6.6).
    horizon_seconds, rollouts : float, int
        What `nmae` and `score` roll out by default: the length [s] and number of rollouts.
"""


class DMDc(_DelayEstimator):
    method = "dmdc"


DMDc.__doc__ = """DMDc with delay coordinates (thesis sec. 4.4, eqs. 4.4-4.10).

    Parameters
    ----------
    delays : int
        Delay coordinates q [samples], the current one included.
    rank : int
        SVD truncation rank p of the data matrix Omega.
    scaling : str
        "degrees" (angles enter the fit in degrees, as the thesis code) or "none".
""" + _SHARED_PARAMETERS


class HAVOK(_DelayEstimator):
    method = "havok"

    def __init__(self, delays: int = 10, rank: int = 8, *, stabilise: bool = True, **params):
        super().__init__(delays, rank, **params)
        self.stabilise = stabilise

    def _stabilise(self) -> bool:
        return bool(self.stabilise)


HAVOK.__doc__ = """HAVOK with control (thesis sec. 4.5, eqs. 4.11-4.18).

    Parameters
    ----------
    delays : int
        Delay coordinates q [samples].
    rank : int
        SVD truncation rank p of the Hankel matrix Pi.
    stabilise : bool
        The thesis code's eigenvalue correction of Lambda (protocol step 8).
    **params
        scaling ("degrees" or "none", as for DMDc) and the parameters below, as for DMDc.
""" + _SHARED_PARAMETERS


ESTIMATORS = {"dmdc": DMDc, "havok": HAVOK}


def estimator(model: LinearModel):
    """The fitted DMDc or HAVOK estimator of an identified model."""
    return ESTIMATORS[model.method].from_model(model)


def _columns(a) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    return a[:, None] if a.ndim == 1 else a
