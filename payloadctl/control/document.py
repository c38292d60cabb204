"""The controller document (`controller.json`, schema `payloadctl.controller` v1 or v2, docs/formats.md):
its schema, the hard limits no controller may exceed, its seal (checksum) and its validation.
What the control design (control.export) and the file loader (store.controller) share, as the
vehicle limits are (control.limits); pure functions on parsed JSON, no file.

Light on purpose: json, hashlib and numpy only, so the onboard runner can load it. The
checksum is the sha256 of the canonical JSON of every key but `checksum` and `signature`
(canonical.content). The checksum guards against corruption only: whatever it says, `validate`
also checks that the document makes sense (signal names and roles the front end provides, the sign
of each input's effect on its velocity, scales, estimator gain, solver settings, self-test tolerance
within fixed limits). Against deliberate edits, sign the file (`store.signing`) and load it with a
trust key.
"""

from __future__ import annotations

import math

import numpy as np

from ..canonical import checksum, is_count, is_number
from ..constants import ACCEL_ABS_MAX, RATE_LIMIT_MAX, SHAPER_KINDS
from ..errors import DataError
from ..linear import SWING_OUTPUTS, VELOCITY_OF, expand_model, wrong_way_inputs

SCHEMA = "payloadctl.controller"
#: the versions this payloadctl reads: 2 where the solver settings carry `unconstrained_shortcut` (a
#: reader of version 1 refuses that setting, so it refuses the version instead, naming it), else 1
#: (`schema_version_of`); a version-1 file with the shortcut (written before version 2 existed) loads too
READ_VERSIONS = (1, 2)
#: the solver settings that need version 2
VERSION_2_SETTINGS = ("unconstrained_shortcut",)

#: limits no controller file may exceed, whatever it asks for
HARD_LIMITS = {
    "accel_abs_max": ACCEL_ABS_MAX,  # m/s^2
    "rate_limit_max": RATE_LIMIT_MAX,  # m/s^3
    "swing_limit_max": math.radians(60.0),  # rad
    "ts_min": 0.002,  # s
    "ts_max": 0.5,  # s
    "horizon_max": 400,
    "states_max": 2000,
    "output_scale": (0.1, 10.0),  # measurement scale factors [1]
    "estimator_gain_abs_max": 10.0,  # largest |entry| of the estimator gain L
    "self_test_tolerance_max": 1e-3,  # m/s^2
}


#: OSQP settings a controller file may carry, each with its allowed values (_OFF: false only,
#: a setting that prints, which would pollute `--json` and the vehicle's tick)
_BOOL = (bool,)
_OFF = (False,)
SOLVER_SETTINGS = {
    "rho": (1e-6, 1e6), "sigma": (1e-9, 1.0), "alpha": (1e-3, 1.999), "scaling": (0, 100),
    "adaptive_rho": _BOOL, "adaptive_rho_interval": (0, 10000), "adaptive_rho_tolerance": (1.0, 1e3),
    "adaptive_rho_fraction": (0.0, 1.0), "max_iter": (1, 100000), "eps_abs": (1e-9, 1e-2),
    "eps_rel": (1e-9, 1e-2), "eps_prim_inf": (1e-9, 1.0), "eps_dual_inf": (1e-9, 1.0),
    "scaled_termination": _BOOL, "check_termination": (0, 10000), "check_dualgap": _BOOL,
    "warm_starting": _BOOL, "shifted_warm_start": _BOOL, "polishing": _BOOL, "polish_refine_iter": (0, 100),
    "unconstrained_shortcut": _BOOL,
    "delta": (1e-9, 1.0), "time_limit": (0.0, 1.0), "verbose": _OFF,
}

REQUIRED = ("schema", "schema_version", "ts", "signals", "u_bar", "model", "roles", "terminal_cost",
            "estimator", "horizon", "weights", "bounds", "solver", "provenance", "self_tests", "checksum")
#: the keys of a shaper file (kind "shaper", `validate_shaper`)
SHAPER_REQUIRED = ("schema", "schema_version", "kind", "ts", "signals", "shaper", "provenance", "self_tests", "checksum")


def schema_version_of(document: dict) -> int:
    """The oldest schema version that holds `document`: 2 where its solver settings carry one of
    VERSION_2_SETTINGS, else 1 (what every payloadctl reads)."""
    solver = document.get("solver")
    settings = solver.get("settings") if isinstance(solver, dict) else None
    return 2 if isinstance(settings, dict) and any(key in settings for key in VERSION_2_SETTINGS) else 1


def seal(document: dict) -> dict:
    """`document` with schema, version (`schema_version_of`) and a fresh checksum (unsigned)."""
    doc = {k: v for k, v in document.items() if k not in ("checksum", "signature")}
    doc["schema"], doc["schema_version"] = SCHEMA, schema_version_of(doc)
    doc["checksum"] = {"algorithm": "sha256", "value": checksum(doc)}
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
    version = doc.get("schema_version")
    if isinstance(version, bool) or version not in READ_VERSIONS:
        raise DataError(f"controller file version {version!r} is not supported "
                        f"(this payloadctl reads versions {', '.join(map(str, READ_VERSIONS))})")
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
    if not is_number(ts) or not lim["ts_min"] <= ts <= lim["ts_max"]:
        raise DataError(f"sample time ts = {ts!r} s is outside [{lim['ts_min']}, {lim['ts_max']}] s")
    if not is_count(N) or not 1 <= N <= lim["horizon_max"]:
        raise DataError(f"horizon {N!r} is outside 1..{lim['horizon_max']}")
    outputs, inputs = doc["signals"].get("outputs", []), doc["signals"].get("inputs", [])
    ny, nu = len(outputs), len(inputs)
    if ny < 1 or nu < 1:
        raise DataError("controller file names no outputs or no inputs")
    model = doc["model"]
    if model.get("layout") == "delay":
        q = model.get("delays")
        if not is_count(q) or q < 1:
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
    if not isinstance(iv, list) or not isinstance(isw, list):
        raise DataError("roles velocity_outputs and swing_outputs must be lists of output indices")
    if len(iv) != nu or any(not is_count(i) or not 0 <= i < ny for i in iv + isw):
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
    check_meaning(doc, ne)
    _validate_swing_source(doc)


def _number(value, low, high) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and low <= value <= high


def check_meaning(doc: dict, estimator_states: int) -> None:
    """Raise DataError unless a structurally valid controller document also makes sense: the
    inputs, outputs and references are signals the front end provides, each in its role; each
    input's step moves its own velocity forward; scales, estimator gain, solver settings and the
    self-test tolerance lie within fixed limits."""
    lim = HARD_LIMITS
    sig, roles = doc["signals"], doc["roles"]
    try:
        outputs = [s["name"] for s in sig["outputs"]]
        inputs = [s["name"] for s in sig["inputs"]]
        references = [s["name"] for s in sig["references"]]
        scales = [s.get("scale", 1.0) for s in sig["outputs"]]
    except (KeyError, TypeError, AttributeError):
        raise DataError("signals must be lists of {name, ...} objects") from None
    known = [v for v, _ in VELOCITY_OF.values()] + list(SWING_OUTPUTS)
    for kind, names, allowed in (("output", outputs, known), ("input", inputs, list(VELOCITY_OF))):
        unknown = [n for n in names if n not in allowed]
        if unknown or len(set(names)) != len(names):
            raise DataError(f"{kind} names {names} are not distinct signals the front end provides "
                            f"(choose from {', '.join(allowed)})")
    iv, isw = roles["velocity_outputs"], roles["swing_outputs"]
    for i, name in enumerate(inputs):
        velocity, reference = VELOCITY_OF[name]
        if outputs[iv[i]] != velocity:
            raise DataError(f"input {name} drives output {outputs[iv[i]]!r} as its velocity; it must be {velocity}")
        if i >= len(references) or references[i] != reference:
            raise DataError(f"reference {i} must be {reference} (the velocity reference of input {name})")
    if len(references) != len(inputs):
        raise DataError(f"{len(references)} references for {len(inputs)} inputs")
    if not isw or any(outputs[j] not in SWING_OUTPUTS for j in isw):
        raise DataError(f"swing_outputs {isw} must name swing-angle outputs ({', '.join(SWING_OUTPUTS)})")
    low, high = lim["output_scale"]
    if not all(_number(v, low, high) for v in scales):
        raise DataError(f"output scales {scales} are not all within [{low}, {high}]")
    gain_max = float(np.max(np.abs(doc["estimator"]["gain"])))
    if gain_max > lim["estimator_gain_abs_max"]:
        raise DataError(f"estimator gain entry {gain_max:.4g} exceeds {lim['estimator_gain_abs_max']} in magnitude")
    _check_input_effect(doc, iv, inputs)
    solver = doc["solver"]
    settings = solver.get("settings") if isinstance(solver, dict) else None
    if not isinstance(settings, dict):
        raise DataError("solver settings are missing")
    for key, value in settings.items():
        allowed = SOLVER_SETTINGS.get(key)
        if allowed is None:
            raise DataError(f"solver setting {key!r} is not one the runner accepts")
        if allowed is _OFF and value is not False:
            raise DataError(f"solver setting {key} = {value!r} must be false (the solver would print on stdout "
                            "on every tick)")
        ok = value is False if allowed is _OFF else isinstance(value, bool) if allowed is _BOOL else _number(value, *allowed)
        if not ok:
            raise DataError(f"solver setting {key} = {value!r} is outside its limits {allowed}")
    tol = solver.get("self_test_tolerance")
    if not _number(tol, 0.0, lim["self_test_tolerance_max"]) or tol <= 0:
        raise DataError(f"self-test tolerance {tol!r} m/s^2 is outside (0, {lim['self_test_tolerance_max']}]")


def _check_input_effect(doc: dict, iv: list, inputs: list) -> None:
    A, B, C, _ = expand_model(doc["model"])
    check_input_effect(A, B, C, float(doc["ts"]), [(i, iv[i], name) for i, name in enumerate(inputs)])


def check_input_effect(A, B, C, ts: float, pairs) -> None:
    """Raise DataError with the first message of linear.wrong_way_inputs (a controller is never
    made from, or loaded with, a model whose input moves its velocity the wrong way)."""
    wrong = wrong_way_inputs(A, B, C, ts, pairs)
    if wrong:
        raise DataError(wrong[0])


SHAPER_REFERENCES = ("vn_sp", "ve_sp")
SHAPER_MAX_DURATION_S = 30.0
#: the largest |amplitude| of any shaper's impulse (the kinds export-shaper designs, the ZV/ZVD
#: families of SHAPER_KINDS, have non-negative ones; other kinds may be negative)
SHAPER_AMPLITUDE_MAX = 1.0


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
    kind = sh.get("type")
    if kind in SHAPER_KINDS and np.any(amplitudes < 0):
        raise DataError(f"shaper amplitudes {amplitudes.tolist()} of a {kind} shaper must be non-negative")
    if np.any(np.abs(amplitudes) > SHAPER_AMPLITUDE_MAX):
        raise DataError(f"shaper amplitudes {amplitudes.tolist()} exceed {SHAPER_AMPLITUDE_MAX:g} in magnitude")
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


#: the causal swing estimator's parameters (whitebox.swing_estimate.SwingObserver)
SWING_ESTIMATOR_KEYS = ("ratio", "drag", "length_m", "zeta", "noise_rad", "process_rad_s")


def _validate_swing_source(doc: dict) -> None:
    """`swing_source` "sensor" (default where absent) or "estimate", with `swing_estimator`."""
    source = doc.get("swing_source", "sensor")
    if source not in ("sensor", "estimate"):
        raise DataError(f"swing_source {source!r} is not 'sensor' or 'estimate'")
    if source == "sensor":
        return
    est = doc.get("swing_estimator")
    if not isinstance(est, dict):
        raise DataError("swing_source 'estimate' needs a swing_estimator table")
    for key in SWING_ESTIMATOR_KEYS:
        value = est.get(key)
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            raise DataError(f"swing_estimator.{key} = {value!r} is not a finite number")
    if not (est["ratio"] > 0 and est["length_m"] > 0 and est["zeta"] >= 0 and est["noise_rad"] >= 0 and est["process_rad_s"] >= 0):
        raise DataError("swing_estimator: ratio and length_m must be positive, zeta and the noise levels non-negative")
