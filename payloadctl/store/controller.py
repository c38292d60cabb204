"""Controller files (`controller.json`), schema `payloadctl.controller` v1 (docs/formats.md).

Light on purpose: json, hashlib and numpy only, so the onboard runner can load it. The
checksum is the sha256 of the canonical JSON of every key but `checksum`; a file must also be
byte-identical to its canonical form, so any changed byte is refused.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np

from ..errors import DataError
from .atomic import dumps_json, write_bytes

SCHEMA = "payloadctl.controller"
SCHEMA_VERSION = 1

#: limits no controller file may exceed, whatever it asks for
HARD_LIMITS = {
    "accel_abs_max": 15.0,  # m/s^2
    "rate_limit_max": 500.0,  # m/s^3
    "swing_limit_max": math.radians(60.0),  # rad
    "ts_min": 0.002,  # s
    "ts_max": 0.5,  # s
    "horizon_max": 400,
    "states_max": 2000,
}

REQUIRED = ("schema", "schema_version", "ts", "signals", "u_bar", "model", "roles", "terminal_cost",
            "estimator", "horizon", "weights", "bounds", "solver", "provenance", "self_tests", "checksum")
#: the keys of a shaper file (kind "shaper", `validate_shaper`)
SHAPER_REQUIRED = ("schema", "schema_version", "kind", "ts", "signals", "shaper", "provenance", "self_tests", "checksum")


def checksum(document: dict) -> str:
    """sha256 (hex) of the canonical JSON of `document` without its `checksum` key."""
    body = {k: v for k, v in document.items() if k != "checksum"}
    return hashlib.sha256(dumps_json(body).encode()).hexdigest()


def seal(document: dict) -> dict:
    """`document` with schema, version and a fresh checksum."""
    doc = {k: v for k, v in document.items() if k != "checksum"}
    doc["schema"], doc["schema_version"] = SCHEMA, SCHEMA_VERSION
    doc["checksum"] = {"algorithm": "sha256", "value": checksum(doc)}
    return doc


def write_controller(path, document: dict) -> dict:
    """Seal and write atomically; returns the sealed document."""
    doc = seal(document)
    write_bytes(path, dumps_json(doc).encode())
    return doc


def read_controller(path) -> dict:
    """Read and validate a controller file (format, version, checksum, shapes, finite values, limits)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except (FileNotFoundError, IsADirectoryError):
        raise DataError("controller file not found", str(path)) from None
    try:
        doc = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"not a controller file (JSON does not parse: {exc})", str(path)) from None
    try:
        validate(doc)
        if dumps_json(doc).encode() != raw:
            raise DataError("file differs from its canonical form (edited by hand?)")
    except DataError as exc:
        raise DataError(exc.message, str(path)) from None
    return doc


def _array(doc: dict, key: str, shape: tuple, where: dict | None = None) -> np.ndarray:
    where = doc if where is None else where
    try:
        value = np.asarray(where[key], dtype=float)
    except (KeyError, TypeError, ValueError):
        raise DataError(f"controller key {key} is missing or not numeric") from None
    if value.shape != shape:
        raise DataError(f"controller key {key} has shape {value.shape}, expected {shape}")
    if not np.all(np.isfinite(value)):
        raise DataError(f"controller key {key} holds non-finite values")
    return value


def validate(doc) -> None:
    """Raise DataError (no path) naming the first problem of a parsed controller document."""
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        raise DataError(f"not a controller file (schema {doc.get('schema') if isinstance(doc, dict) else None!r})")
    if doc.get("schema_version") != SCHEMA_VERSION:
        raise DataError(f"controller file version {doc.get('schema_version')!r} is not supported "
                        f"(this payloadctl reads version {SCHEMA_VERSION})")
    missing = [k for k in (SHAPER_REQUIRED if doc.get("kind") == "shaper" else REQUIRED) if k not in doc]
    if missing:
        raise DataError(f"controller file lacks {', '.join(missing)}")
    ck = doc["checksum"]
    if not isinstance(ck, dict) or ck.get("algorithm") != "sha256" or ck.get("value") != checksum(doc):
        raise DataError("checksum mismatch: the controller file is corrupt or was edited")
    if doc.get("kind") == "shaper":
        return validate_shaper(doc)
    lim = HARD_LIMITS
    ts, N = doc["ts"], doc["horizon"]
    if not isinstance(ts, (int, float)) or not lim["ts_min"] <= ts <= lim["ts_max"]:
        raise DataError(f"sample time ts = {ts!r} s is outside [{lim['ts_min']}, {lim['ts_max']}] s")
    if not isinstance(N, int) or not 1 <= N <= lim["horizon_max"]:
        raise DataError(f"horizon {N!r} is outside 1..{lim['horizon_max']}")
    outputs, inputs = doc["signals"].get("outputs", []), doc["signals"].get("inputs", [])
    ny, nu = len(outputs), len(inputs)
    if ny < 1 or nu < 1:
        raise DataError("controller file names no outputs or no inputs")
    model = doc["model"]
    if model.get("layout") == "delay":
        q = model.get("delays")
        if not isinstance(q, int) or q < 1:
            raise DataError(f"model delays {q!r} is not a positive integer")
        n = ny * q
        _array(model, "A_top", (ny, n), model)
        _array(model, "B_top", (ny, nu), model)
    elif model.get("layout") == "state":
        A = np.asarray(model.get("A", []), dtype=float)
        n = A.shape[0] if A.ndim == 2 else -1
        if n < 1:
            raise DataError("model A is not a square matrix")
        _array(model, "A", (n, n), model)
        _array(model, "B", (n, nu), model)
        _array(model, "C", (ny, n), model)
        _array(model, "output_to_state", (n, ny), model)
    else:
        raise DataError(f"model layout {model.get('layout')!r} is not 'delay' or 'state'")
    if n > lim["states_max"]:
        raise DataError(f"model has {n} states, more than {lim['states_max']}")
    _array(doc, "u_bar", (nu,))
    _array(doc, "terminal_cost", (n, n))
    ne = n + (nu if doc["estimator"].get("input_disturbance") else 0)  # estimator state
    _array(doc["estimator"], "gain", (ne, ny), doc["estimator"])
    roles = doc["roles"]
    iv, isw = roles.get("velocity_outputs", []), roles.get("swing_outputs", [])
    if len(iv) != nu or any(not isinstance(i, int) or not 0 <= i < ny for i in iv + isw):
        raise DataError("roles name outputs that do not exist (one velocity output per input)")
    ref = doc.get("reference")  # optional: the runner's reference generator
    if ref is not None:
        a = ref.get("acceleration_mps2") if isinstance(ref, dict) else None
        if not isinstance(a, (int, float)) or ref.get("kind") != "ramp" or not 0 < a <= lim["accel_abs_max"]:
            raise DataError(f"reference {ref!r} is not a ramp of acceleration in (0, {lim['accel_abs_max']}] m/s^2")
    w, b = doc["weights"], doc["bounds"]
    for key in ("velocity", "swing", "swing_rate", "input", "input_rate", "slack_quadratic", "slack_linear"):
        value = w.get(key, 0.0)
        if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
            raise DataError(f"weight {key} = {value!r} is not a finite non-negative number")
    if w["input"] + w["input_rate"] <= 0:
        raise DataError("weights input and input_rate are both zero (the QP would not be strictly convex)")
    lo, hi, rate = b.get("accel_min"), b.get("accel_max"), b.get("rate_limit")
    amax = lim["accel_abs_max"]
    if not all(isinstance(v, (int, float)) for v in (lo, hi, rate)) or not -amax <= lo < hi <= amax:
        raise DataError(f"acceleration bounds [{lo!r}, {hi!r}] m/s^2 are not within the hard limit +-{amax} m/s^2")
    if not 0 < rate <= lim["rate_limit_max"]:
        raise DataError(f"rate limit {rate!r} m/s^3 is outside (0, {lim['rate_limit_max']}]")
    smax = b.get("swing_limit")
    if smax is not None and (not isinstance(smax, (int, float)) or not 0 < smax <= lim["swing_limit_max"]):
        raise DataError(f"swing limit {smax!r} rad is outside (0, {lim['swing_limit_max']:.4f}]")
    u_bar = np.asarray(doc["u_bar"])
    if np.any(u_bar <= lo) or np.any(u_bar >= hi):
        raise DataError("input offset u_bar lies outside the acceleration bounds")
    tests = doc["self_tests"]
    if not isinstance(tests, list) or not tests:
        raise DataError("controller file has no self-test cases")
    nv = len(iv)
    for i, case in enumerate(tests):
        try:
            _array(case, "state", (ne,), case)
            _array(case, "reference", (nv,), case)
            _array(case, "previous_input", (nu,), case)
            _array(case, "expected_command", (nu,), case)
        except DataError as exc:
            raise DataError(f"self-test {i}: {exc.message}") from None


SHAPER_REFERENCES = ("vn_sp", "ve_sp")
SHAPER_MAX_DURATION_S = 30.0


def validate_shaper(doc: dict) -> None:
    """Raise DataError (no path) naming the first problem of a shaper controller document
    (kind "shaper": impulses on the velocity setpoint, docs/formats.md) after `validate` checked
    its schema, version, keys and checksum."""
    ts = doc["ts"]
    if not isinstance(ts, (int, float)) or not HARD_LIMITS["ts_min"] <= ts <= HARD_LIMITS["ts_max"]:
        raise DataError(f"sample time ts = {ts!r} s is outside [{HARD_LIMITS['ts_min']}, {HARD_LIMITS['ts_max']}] s")
    refs = [r.get("name") if isinstance(r, dict) else None for r in doc["signals"].get("references", [])]
    if not refs or any(r not in SHAPER_REFERENCES for r in refs) or len(set(refs)) != len(refs):
        raise DataError(f"shaper references {refs!r} are not distinct names from {', '.join(SHAPER_REFERENCES)}")
    sh = doc["shaper"]
    times = np.asarray(sh.get("times_s", []), dtype=float) if isinstance(sh, dict) else np.zeros(0)
    if times.ndim != 1 or not len(times):
        raise DataError("shaper times_s is not a non-empty list")
    amplitudes = _array(sh, "amplitudes", times.shape, sh)
    if not np.all(np.isfinite(times)) or times[0] != 0 or np.any(np.diff(times) <= 0) or times[-1] > SHAPER_MAX_DURATION_S:
        raise DataError(f"shaper times_s must start at 0, increase and end by {SHAPER_MAX_DURATION_S:g} s")
    if abs(float(amplitudes.sum()) - 1.0) > 1e-9:
        raise DataError(f"shaper amplitudes sum to {amplitudes.sum()!r}, not 1")
    tests = doc["self_tests"]
    if not isinstance(tests, list) or not tests:
        raise DataError("controller file has no self-test cases")
    for i, case in enumerate(tests):
        rows = len(case.get("references", [])) if isinstance(case, dict) else 0
        try:
            _array(case, "references", (rows, len(refs)), case)
            _array(case, "expected", (rows, len(refs)), case)
        except DataError as exc:
            raise DataError(f"self-test {i}: {exc.message}") from None
        if not rows:
            raise DataError(f"self-test {i} has no ticks")
