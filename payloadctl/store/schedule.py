"""Scripted velocity-setpoint schedules on disk: CSV or TOML rows of (time_s, vn_sp, ve_sp).

CSV: a header naming `time_s`, `vn_sp` and optionally `ve_sp` (other columns refused), one
row per step. TOML: `[[step]]` tables with the same keys. Times [s after the flight's start]
strictly increasing, setpoints [m/s] finite and at most 15 m/s in magnitude.
"""

from __future__ import annotations

import csv
import io
import math
import tomllib
from pathlib import Path

from ..errors import DataError, SettingError
from ..sim.schedule import Schedule
from .atomic import read_text

KEYS = ("time_s", "vn_sp", "ve_sp")
MAX_SPEED = 15.0  # m/s


def read_schedule(path) -> Schedule:
    path = Path(path)
    text = read_text(path, "schedule file")
    rows = _toml_rows(text, path) if path.suffix.lower() == ".toml" else _csv_rows(text, path)
    if not rows:
        raise DataError("schedule holds no steps", str(path))
    for k, row in enumerate(rows, 1):
        for key, value in row.items():
            if not math.isfinite(value):
                raise DataError(f"step {k}: {key} is not a finite number", str(path))
        if max(abs(row["vn_sp"]), abs(row.get("ve_sp", 0.0))) > MAX_SPEED:
            raise DataError(f"step {k}: setpoint above {MAX_SPEED} m/s", str(path))
    try:
        return Schedule.steps([(r["time_s"], r["vn_sp"], r.get("ve_sp", 0.0)) for r in rows])
    except SettingError as exc:
        raise DataError(exc.message, str(path)) from None


def _number(value, where: str, path: Path) -> float:
    try:
        if isinstance(value, bool):
            raise ValueError
        return float(value)
    except (TypeError, ValueError):
        raise DataError(f"{where}: {value!r} is not a number", str(path)) from None


def _check_keys(keys, where: str, path: Path) -> None:
    unknown = [k for k in keys if k not in KEYS]
    if unknown:
        raise DataError(f"{where}: unknown column(s) {', '.join(unknown)} (expected {', '.join(KEYS)})", str(path))
    for needed in ("time_s", "vn_sp"):
        if needed not in keys:
            raise DataError(f"{where}: missing {needed}", str(path))


def _csv_rows(text: str, path: Path) -> list[dict]:
    reader = csv.DictReader(io.StringIO(text))
    if reader.fieldnames is None:
        raise DataError("schedule is empty", str(path))
    names = [n.strip() for n in reader.fieldnames]
    _check_keys(names, "header", path)
    rows = []
    for line, row in enumerate(reader, 2):
        if None in row or any(v is None for v in row.values()):
            raise DataError(f"line {line}: wrong number of fields", str(path))
        rows.append({k.strip(): _number(v.strip(), f"line {line}", path) for k, v in row.items()})
    return rows


def _toml_rows(text: str, path: Path) -> list[dict]:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DataError(f"schedule does not parse: {exc}", str(path)) from None
    steps = doc.get("step")
    if not isinstance(steps, list):
        raise DataError("schedule TOML needs [[step]] tables", str(path))
    rows = []
    for k, step in enumerate(steps, 1):
        _check_keys(list(step), f"step {k}", path)
        rows.append({key: _number(v, f"step {k}", path) for key, v in step.items()})
    return rows
