"""What makes a model one no stage can use, checked where a model file is written and read
(store.model); a poor model is judged only where a controller is made (control.export)."""

from __future__ import annotations

import numpy as np

from ..errors import DataError, SettingError
from ..linear import LinearModel
from .fitting import check_signals
from .methods import METHODS
from .protocol import PROTOCOLS, Windows


def validate_model(model: LinearModel) -> None:
    """DataError (no path) naming the first thing that makes `model` one no stage can use: what
    store.model checks before it writes a model and after it reads one. A poor model (unstable,
    or an input moving its velocity the wrong way) is still a model: that is judged where a
    controller is made (control.export)."""
    if model.identification is None or model.layout != "delay":
        raise DataError("not an identified delay model (x_k = [y_k; ...; y_{k-q+1}] with its identification)")
    if model.method not in METHODS:
        raise DataError(f"unknown model method {model.method!r}")
    if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in (model.delays, model.rank)):
        raise DataError("model delays and rank must be positive integers")
    check_seconds(model.ts)
    try:
        check_signals(model.outputs, model.inputs)
    except SettingError as exc:
        raise DataError(f"model {exc.message}") from None
    n, nu = model.n_outputs * model.delays, len(model.inputs)
    for key, shape in (("A", (n, n)), ("B", (n, nu)), ("u_bar", (nu,))):
        a = np.asarray(getattr(model, key))
        if a.shape != shape:
            raise DataError(f"model entry {key!r} has shape {a.shape}, expected {shape}")
        if not np.all(np.isfinite(a)):
            raise DataError(f"model entry {key!r} holds non-finite values")
    for key, a in model.matrices.items():
        if not np.all(np.isfinite(a)):
            raise DataError(f"model entry {key!r} holds non-finite values")
    try:
        windows = Windows.from_dict(model.windows)
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"model windows are incomplete or garbled ({exc})") from None
    if windows.protocol not in PROTOCOLS:
        raise DataError(f"unknown protocol {windows.protocol!r} in the model windows")
    _check_scoring(model.windows)


def check_seconds(ts) -> None:
    """DataError unless the sample time `ts` is a positive finite number [s]."""
    if not (isinstance(ts, (int, float)) and not isinstance(ts, bool) and np.isfinite(ts) and ts > 0):
        raise DataError("model ts must be a positive number of seconds")


def _check_scoring(windows: dict) -> None:
    """The scoring entries of the windows (model file v3, `with_scoring`), where present: horizon
    [s] positive, test window [s] non-negative (0 for an array fit), rollouts a positive integer,
    rule a mapping."""
    for key, zero_ok in (("horizon_seconds", False), ("test_seconds", True)):
        value = windows.get(key, 1.0)
        number = not isinstance(value, bool) and isinstance(value, (int, float)) and bool(np.isfinite(value))
        if not (number and (value > 0 or (zero_ok and value == 0))):
            raise DataError(f"model windows.{key} must be a {'non-negative' if zero_ok else 'positive'} number "
                            f"of seconds, got {value!r}")
    rollouts = windows.get("rollouts", 1)
    if isinstance(rollouts, bool) or not isinstance(rollouts, int) or rollouts < 1:
        raise DataError(f"model windows.rollouts must be a positive integer, got {rollouts!r}")
    if not isinstance(windows.get("rule", {}), dict):
        raise DataError("model windows.rule must be a mapping (the windows rule's choice)")
