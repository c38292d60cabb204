"""Identified-model files: canonical JSON, schema `payloadctl.model` v1 (docs/formats.md)."""

from __future__ import annotations

import numpy as np

from ..errors import DataError
from ..models.identified import METHODS, IdentifiedModel
from ..table import UNITS
from .atomic import dumps_json, is_count, is_number, read_json, write_bytes
from ..linear import VELOCITY_OF
from .controller import checksum, check_input_effect

SCHEMA = "payloadctl.model"
SCHEMA_VERSION = 2


def _matrix(a: np.ndarray) -> list:
    return np.asarray(a, dtype=np.float64).tolist()


def model_document(model: IdentifiedModel) -> dict:
    """The JSON document of `model` (plain lists of floats: written back, they read bit-identical),
    with its checksum (sha256 of the canonical JSON of every other key)."""
    doc = {
        "schema": SCHEMA,
        "schema_version": SCHEMA_VERSION,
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
    doc["checksum"] = {"algorithm": "sha256", "value": checksum(doc)}
    return doc


def model_bytes(model: IdentifiedModel) -> bytes:
    return dumps_json(model_document(model)).encode()


def write_model(path, model: IdentifiedModel) -> None:
    """Write `model` atomically; the same model gives the same bytes.

    Parameters
    ----------
    path : str or path-like
        The JSON model file to write (schema payloadctl.model).
    model : IdentifiedModel
        The model (an estimator's `model_`).
    """
    write_bytes(path, model_bytes(model))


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


def read_model(path) -> IdentifiedModel:
    """Read and validate a model file (schema, version, checksum, shapes, finiteness, meaning).

    Parameters
    ----------
    path : str or path-like
        A model file from fit-dmdc, fit-havok or search.

    Returns
    -------
    IdentifiedModel
    """
    path = str(path)
    doc = read_json(path)
    if doc.get("schema") != SCHEMA:
        raise DataError(f"not a payloadctl model file (schema {doc.get('schema')!r})", path)
    if doc.get("schema_version") != SCHEMA_VERSION:
        raise DataError(
            f"model schema version {doc.get('schema_version')} is not supported (this payloadctl reads version {SCHEMA_VERSION})",
            path,
        )
    ck = doc.get("checksum")
    if not isinstance(ck, dict) or ck.get("algorithm") != "sha256" or ck.get("value") != checksum(doc):
        raise DataError("checksum mismatch: the model file is corrupt or was edited", path)
    try:
        method, delays, rank, ts = doc["method"], doc["delays"], doc["rank"], doc["ts"]
        outputs = [o["name"] for o in doc["outputs"]]
        inputs = [i["name"] for i in doc["inputs"]]
        windows, provenance, options = doc["windows"], doc["provenance"], doc.get("options", {})
        matrices_doc = doc["matrices"]
    except (KeyError, TypeError) as exc:
        raise DataError(f"model file lacks or garbles {exc}", path) from None
    if method not in METHODS:
        raise DataError(f"unknown model method {method!r}", path)
    if not all(is_count(k) and k >= 1 for k in (delays, rank)):
        raise DataError("model delays and rank must be positive integers", path)
    if not (is_number(ts) and ts > 0):
        raise DataError("model ts must be a positive number of seconds", path)
    if not outputs or not inputs:
        raise DataError("model has no outputs or no inputs", path)
    if len(set(outputs)) != len(outputs) or len(set(inputs)) != len(inputs):
        raise DataError(f"model outputs {outputs} or inputs {inputs} repeat a name", path)
    ny, nu, n = len(outputs), len(inputs), len(outputs) * delays
    a = _array(doc, "A", (n, n), path)
    b = _array(doc, "B", (n, nu), path)
    u_bar = _array(doc, "u_bar", (nu,), path)
    pairs = [(i, outputs.index(VELOCITY_OF[name][0]), name) for i, name in enumerate(inputs)
             if name in VELOCITY_OF and VELOCITY_OF[name][0] in outputs]
    try:
        check_input_effect(a, b, np.eye(ny, n), float(ts), pairs)
    except DataError as exc:
        raise DataError(exc.message, path) from None
    sv = _array(doc, "singular_values", (len(doc.get("singular_values") or []),), path) if doc.get("singular_values") else np.zeros(0)
    shapes = {"A": (ny, ny), "A_d": (ny, n - ny), "B": (ny, nu), "A_tilde": (n, n), "B_tilde": (n, nu)}
    matrices = {k: _array(matrices_doc, k, shapes.get(k, np.shape(v)), path) for k, v in matrices_doc.items()}
    from ..models.protocol import PROTOCOLS, Windows

    try:
        parsed = Windows.from_dict(windows)
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"model windows are incomplete or garbled ({exc})", path) from None
    if parsed.protocol not in PROTOCOLS:
        raise DataError(f"unknown protocol {parsed.protocol!r} in the model windows", path)
    return IdentifiedModel(method=method, delays=delays, rank=rank, ts=float(ts), outputs=outputs, inputs=inputs,
                           u_bar=u_bar, A=a, B=b, singular_values=sv, windows=windows,
                           provenance=provenance, matrices=matrices, options=options)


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
