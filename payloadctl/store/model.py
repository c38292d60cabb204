"""Identified-model files: canonical JSON, schema `payloadctl.model` v3, v2 still read (docs/formats.md)."""

from __future__ import annotations

import numpy as np

from ..errors import DataError, SettingError
from ..linear import METHOD_NAMES, PROTOCOLS, Identification, LinearModel, Windows, delay_model
from ..table import UNITS, check_signals
from ..canonical import checksum, dumps_json, is_count
from .atomic import read_json, write_bytes

SCHEMA = "payloadctl.model"
SCHEMA_VERSION = 3
#: versions read: 2 has no `control` section (its model is its own control model)
READABLE_VERSIONS = (2, 3)


def _matrix(a: np.ndarray) -> list:
    return np.asarray(a, dtype=np.float64).tolist()


def model_document(model: LinearModel, control: LinearModel | None = None) -> dict:
    """The JSON document of `model` (plain lists of floats: written back, they read bit-identical),
    with its checksum (sha256 of the canonical JSON of every other key); `control`, a single model
    for export-mpc where `model` is not one (search's ensemble or refined pick), goes under `control`."""
    doc = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, **_fields(model)}
    if control is not None:
        doc["control"] = _fields(control)
    doc["checksum"] = {"algorithm": "sha256", "value": checksum(doc)}
    return doc


def _fields(model: LinearModel) -> dict:
    """A model's entries of the document (everything but schema, version, control and checksum)."""
    return {
        "method": model.method,
        "delays": int(model.delays),
        "rank": int(model.rank),
        "ts": float(model.ts),
        "outputs": [{"name": o, "unit": UNITS.get(o, "")} for o in model.outputs],
        "inputs": [{"name": i, "unit": UNITS.get(i, "")} for i in model.inputs],
        "u_bar": _matrix(model.u_bar),
        "state": "x_k = [y_k; y_{k-1}; ...; y_{k-q+1}]; x_{k+1} = A x_k + B (u_k - u_bar); y_k = first len(outputs) entries",
        "A": _matrix(model.A),
        "B": _matrix(model.B),
        "matrices": {k: _matrix(v) for k, v in sorted(model.matrices.items())},
        "singular_values": _matrix(model.singular_values),
        "eigenvalue_magnitudes": _matrix(model.eigenvalue_magnitudes),
        "windows": model.windows,
        "options": model.options,
        "provenance": model.provenance,
    }


def validate_model(model: LinearModel) -> None:
    """DataError (no path) naming the first thing that makes `model` one no stage can use: what
    store.model checks before it writes a model and after it reads one. A poor model (unstable,
    or an input moving its velocity the wrong way) is still a model: that is judged where a
    controller is made (control.export)."""
    if model.identification is None or model.layout != "delay":
        raise DataError("not an identified delay model (x_k = [y_k; ...; y_{k-q+1}] with its identification)")
    if model.method not in METHOD_NAMES:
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
    _check_online_offset(model.options.get("online_offset"), model.n_outputs)


def _check_online_offset(estimate, ny: int) -> None:
    """options.online_offset (models.disturbance), where present: past_seconds a positive number,
    gain in (0, 1], weights ny positive finite numbers."""
    if estimate is None:
        return
    try:
        past, gain = estimate["past_seconds"], estimate["gain"]
        weights = np.asarray(estimate["weights"], dtype=float)
    except (KeyError, TypeError, ValueError):
        raise DataError("model options.online_offset must hold past_seconds, gain and weights") from None
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in (past, gain)):
        raise DataError("model options.online_offset past_seconds and gain must be numbers")
    if not (past > 0 and 0 < gain <= 1):
        raise DataError(f"model options.online_offset needs past_seconds > 0 and 0 < gain <= 1, got {past!r}, {gain!r}")
    if weights.shape != (ny,) or not np.all(np.isfinite(weights) & (weights > 0)):
        raise DataError(f"model options.online_offset weights must be {ny} positive numbers (1 / each output's range)")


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


def model_bytes(model: LinearModel, control: LinearModel | None = None) -> bytes:
    """The canonical bytes of `model` (and its `control` model), validated first
    (validate_model, the check read_model applies): no stage writes a model a
    later stage refuses."""
    validate_model(model)
    if control is not None:
        validate_model(control)
    return dumps_json(model_document(model, control)).encode()


def write_model(path, model: LinearModel, control: LinearModel | None = None) -> None:
    """Write `model` atomically; the same model gives the same bytes; DataError (nothing written)
    for a model read_model would refuse.

    Parameters
    ----------
    path : str or path-like
        The JSON model file to write (schema payloadctl.model).
    model : LinearModel
        The model (an estimator's `model_`).
    control : LinearModel, optional
        The single model export-mpc builds a controller from, where `model` is not one (search:
        the single best validated combination beside its ensemble or refined pick).
    """
    write_bytes(path, model_bytes(model, control))


def _array(doc: dict, key: str, shape: tuple, path: str) -> np.ndarray:
    try:
        a = np.array(doc[key], dtype=np.float64)
    except KeyError:
        raise DataError(f"model file lacks {key!r}", path) from None
    except (TypeError, ValueError):
        raise DataError(f"model entry {key!r} is not a numeric array", path) from None
    if a.shape != shape:
        raise DataError(f"model entry {key!r} has shape {a.shape}, expected {shape}", path)
    if not np.all(np.isfinite(a)):
        raise DataError(f"model entry {key!r} holds non-finite values", path)
    return a


def read_model(path) -> LinearModel:
    """Read and validate a model file (schema, version, checksum, shapes, finiteness, meaning).

    Parameters
    ----------
    path : str or path-like
        A model file from fit-dmdc, fit-havok or search.

    Returns
    -------
    LinearModel
    """
    path = str(path)
    return _parse(_document(path), path)


def read_control_model(path) -> tuple[LinearModel, bool]:
    """The model export-mpc builds a controller from: the file's `control` section (search's single
    best validated model) where it has one, else its model; and whether it was the section.

    Parameters
    ----------
    path : str or path-like
        A model file from fit-dmdc, fit-havok or search.

    Returns
    -------
    (LinearModel, bool)
    """
    path = str(path)
    doc = _document(path)
    if doc.get("control") is None:
        return _parse(doc, path), False
    if not isinstance(doc["control"], dict):
        raise DataError("model entry 'control' is not a model section", path)
    return _parse(doc["control"], path, "control section: "), True


def _document(path: str) -> dict:
    """A model file's JSON, its schema, version and checksum checked."""
    doc = read_json(path)
    if doc.get("schema") != SCHEMA:
        raise DataError(f"not a payloadctl model file (schema {doc.get('schema')!r})", path)
    if doc.get("schema_version") not in READABLE_VERSIONS:
        raise DataError(
            f"model schema version {doc.get('schema_version')} is not supported (this payloadctl reads versions "
            f"{', '.join(map(str, READABLE_VERSIONS))})", path)
    ck = doc.get("checksum")
    if not isinstance(ck, dict) or ck.get("algorithm") != "sha256" or ck.get("value") != checksum(doc):
        raise DataError("checksum mismatch: the model file is corrupt or was edited", path)
    return doc


def _parse(doc: dict, path: str, where: str = "") -> LinearModel:
    """The validated LinearModel of a document's model entries (`where` prefixes the errors)."""
    try:
        return _entries(doc, path)
    except DataError as exc:
        raise DataError(where + exc.message, path) from None


def _entries(doc: dict, path: str) -> LinearModel:
    try:
        method, delays, rank, ts = doc["method"], doc["delays"], doc["rank"], doc["ts"]
        outputs = [o["name"] for o in doc["outputs"]]
        inputs = [i["name"] for i in doc["inputs"]]
        windows, provenance, options = doc["windows"], doc["provenance"], doc.get("options", {})
        matrices_doc = doc["matrices"]
    except (KeyError, TypeError) as exc:
        raise DataError(f"model file lacks or garbles {exc}", path) from None
    if not (is_count(delays) and delays >= 1):  # before the shapes it sets; the rest: validate_model
        raise DataError("model delays and rank must be positive integers", path)
    if not outputs or not inputs:
        raise DataError("model has no outputs or no inputs", path)
    ny, nu, n = len(outputs), len(inputs), len(outputs) * delays
    a = _array(doc, "A", (n, n), path)
    b = _array(doc, "B", (n, nu), path)
    u_bar = _array(doc, "u_bar", (nu,), path)
    sv = _array(doc, "singular_values", (len(doc.get("singular_values") or []),), path) if doc.get("singular_values") else np.zeros(0)
    shapes = {"A": (ny, ny), "A_d": (ny, n - ny), "B": (ny, nu), "A_tilde": (n, n), "B_tilde": (n, nu)}
    matrices = {k: _array(matrices_doc, k, shapes.get(k, np.shape(v)), path) for k, v in matrices_doc.items()}
    try:
        check_seconds(ts)  # before delay_model takes it as a float
        model = delay_model(a, b, outputs, inputs, ts, u_bar, delays, provenance,
                            Identification(method, rank, sv, windows, matrices, options))
        validate_model(model)
    except DataError as exc:
        raise DataError(exc.message, path) from None
    return model


PREDICTION_SCHEMA = "payloadctl.prediction"
PREDICTION_VERSION = 1


def write_prediction(path, prediction, time: np.ndarray, meta: dict) -> None:
    """Rollouts as Parquet, one row per run and step: run, step, sample, time [s], then per output
    `<name>` (measured) and `<name>_predicted`; `meta` (model, table, scores) as JSON under `payloadctl`."""
    from .parquet import numeric_array, write_parquet

    runs, horizon, _ = prediction.predicted.shape
    samples = (prediction.starts[:, None] + np.arange(horizon)[None, :]).reshape(-1)
    columns = {
        "run": numeric_array(np.repeat(np.arange(runs, dtype=np.int32), horizon)),
        "step": numeric_array(np.tile(np.arange(horizon, dtype=np.int32), runs)),
        "sample": numeric_array(samples.astype(np.int64)),
        "time": numeric_array(np.asarray(time, dtype=np.float64)[samples]),
    }
    units = {"run": "", "step": "", "sample": "", "time": "s"}
    for j, name in enumerate(prediction.outputs):
        columns[name] = numeric_array(prediction.measured[:, :, j].reshape(-1))
        columns[f"{name}_predicted"] = numeric_array(prediction.predicted[:, :, j].reshape(-1))
        units[name] = units[f"{name}_predicted"] = UNITS.get(name, "")
    write_parquet(path, columns, units, meta, PREDICTION_SCHEMA, PREDICTION_VERSION)


def read_prediction(path):
    """(DataFrame of the rollouts, metadata dict) of a prediction file."""
    from .parquet import read_parquet

    table, meta = read_parquet(path, PREDICTION_SCHEMA, PREDICTION_VERSION, "prediction file")
    return table.to_pandas(), meta
