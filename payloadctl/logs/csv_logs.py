"""CSV logs: the thesis's processed.csv, pyulog ulog2csv output, and generic CSV mapped by the
profile's [csv] section."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import DataError
from ..profile import Profile
from . import px4
from .raw import GROUPS, RawLog, Signal, group_of, rate_hz

THESIS_COLUMNS = {  # canonical column -> (processed.csv column, factor)
    "vn": ("vel.x", 1.0), "ve": ("vel.y", 1.0), "vd": ("vel.z", 1.0),
    "vn_sp": ("vel_sp.x", 1.0), "ve_sp": ("vel_sp.y", 1.0), "vd_sp": ("vel_sp.z", 1.0),
    "an_sp": ("acc_sp.x", 1.0), "ae_sp": ("acc_sp.y", 1.0), "ad_sp": ("acc_sp.z", 1.0),
    "swing_n": ("angle.y", np.pi / 180), "swing_e": ("angle.x", -np.pi / 180),
}  # fmt: skip
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
ULOG2CSV_NAME = re.compile(r"^(?:log_\d+_[0-9-]+|\d\d_\d\d_\d\d)_(?P<topic>.+)_(?P<instance>\d+)$")


def _read_csv(path: Path) -> pd.DataFrame:
    try:
        return pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError) as exc:
        raise DataError(f"CSV does not parse ({str(exc).splitlines()[0]})", str(path)) from None


def _signals_from_table(table: pd.DataFrame, time: np.ndarray, mapping: dict, path: Path, source: str,
                        warnings: list[str]) -> dict[str, Signal]:
    """One Signal per group from columns {canonical: (csv column, factor)} (rows with every value
    finite; the rows left out are counted in `warnings`)."""
    by_group: dict[str, dict] = {}
    for column, spec in mapping.items():
        by_group.setdefault(group_of(column), {})[column] = spec
    signals = {}
    for group, specs in by_group.items():
        cols = GROUPS[group]
        if set(specs) != set(cols):
            continue  # a partial group (e.g. vn without ve) is not usable
        try:
            values = np.stack([pd.to_numeric(table[specs[c][0]], errors="coerce").to_numpy(float) * specs[c][1] for c in cols], 1)
        except KeyError as exc:
            raise DataError(f"CSV has no column {exc.args[0]!r} (has: {', '.join(map(str, table.columns))})", str(path)) from None
        ok = np.isfinite(values).all(1) & np.isfinite(time)
        names = ", ".join(specs[c][0] for c in cols)
        if ok.sum() < 2:
            raise DataError(f"CSV column(s) {names} hold fewer than two rows of finite numbers "
                            "(empty, NaN, infinite or non-numeric cells)", str(path))
        if not ok.all():  # interpolated over like any dropout (and counted as gaps)
            bad = np.flatnonzero(~ok)
            warnings.append(f"{len(bad)} row(s) of {names} with an empty, NaN, infinite or non-numeric cell "
                            f"(first at row {bad[0] + 2}, t = {time[bad[0]]:.3f} s): interpolated over")
        signals[group] = Signal(time[ok], values[ok], cols, f"{source} {names}")
    return signals


def _check_grid(time: np.ndarray, path: Path) -> None:
    """A processed.csv's time column must be finite, strictly increasing and uniform (to 1 us)."""
    steps = np.diff(time)
    if len(time) < 2 or not np.all(np.isfinite(time)):
        raise DataError("time column has fewer than two rows or non-finite values", str(path))
    if not np.all(steps > 0):
        row = int(np.argmax(steps <= 0)) + 1
        raise DataError(f"time column does not increase strictly (row {row + 1}: {time[row]!r} after {time[row - 1]!r})",
                        str(path))
    ts = float(np.median(steps))
    worst = int(np.argmax(np.abs(steps - ts)))
    if abs(steps[worst] - ts) > 1e-6:
        raise DataError(f"time column is not a uniform grid: step {steps[worst]:.6g} s at row {worst + 2} against "
                        f"the median {ts:.6g} s", str(path))


def read_thesis_csv(path: Path) -> RawLog:
    """processed.csv: a uniform Ts grid already; the swing angles in degrees, mean removed."""
    table = _read_csv(path)
    missing = [c for c in ["time"] + [c for c, _ in THESIS_COLUMNS.values()] if c not in table.columns]
    if missing:
        raise DataError(f"not a thesis processed.csv: no column(s) {', '.join(missing)}", str(path))
    try:
        time = table["time"].to_numpy(float)
    except ValueError:
        raise DataError("time column is not numeric", str(path)) from None
    _check_grid(time, path)
    raw = RawLog("thesis-csv", grid=time)
    raw.signals = _signals_from_table(table, time, THESIS_COLUMNS, path, "processed.csv", raw.warnings)
    raw.sources = {g: s.source for g, s in raw.signals.items()}
    raw.available = {c: round(rate_hz(time), 2) for c in table.columns if c != "time"}
    raw.info = {"log_start_s": float(time[0]), "log_end_s": float(time[-1]), "swing_mean_removed": True}
    # the extraction is cut to the flight already: --segment auto keeps it whole
    raw.conditions = [Signal(time, np.ones((len(time), 1), bool), ("ok",), "processed.csv, the thesis's extraction of the flight")]
    _sibling_topics(path, raw)
    return raw


#: ulog2csv exports beside a processed.csv that its table picks up: topic -> (group, fields)
SIBLING_TOPICS = {"vehicle_attitude": ("attitude", "q[0..3]"), "hover_thrust_estimate": ("hover_thrust", "hover_thrust"),
                  "battery_status": ("battery", "voltage_filtered_v (or voltage_v)")}


def _sibling_topics(path: Path, raw: RawLog) -> None:
    """The attitude, the hover-thrust estimate and the battery voltage from ulog2csv
    `*_vehicle_attitude_<i>.csv`, `*_hover_thrust_estimate_<i>.csv` and `*_battery_status_<i>.csv`
    beside processed.csv (same PX4 clock), which the thesis's extraction did not keep
    (estimate-swing needs the first, estimate-mass the others)."""
    try:
        files = _ulog2csv_files(path.parent)
    except DataError:
        return
    for topic, (group, fields) in SIBLING_TOPICS.items():
        if topic not in files:
            continue
        table = _read_csv(files[topic])
        if "timestamp" not in table.columns:
            raise DataError("ulog2csv file has no timestamp column", str(files[topic]))
        px4.extract({topic: {c: table[c].to_numpy() for c in table.columns}}, raw, [group], None, False)
        if group in raw.signals:
            raw.sources[group] = f"{files[topic].name} {fields}"
            raw.available[topic] = round(rate_hz(raw.signals[group].time), 2)


def _ulog2csv_files(path: Path) -> dict[str, Path]:
    """topic -> CSV file (lowest instance) of a ulog2csv folder, or of one such file."""
    files = sorted(path.glob("*.csv")) if path.is_dir() else [path]
    found: dict[str, tuple[int, Path]] = {}
    for f in files:
        m = ULOG2CSV_NAME.match(f.stem)
        if m is None:
            known = sorted({t for layouts in px4.LAYOUTS.values() for t, _ in layouts} | set(px4.STATUS_TOPICS) | {"adc_report"}, key=len, reverse=True)
            hit = next((t for t in known if re.search(rf"(^|_){t}_(\d+)$", f.stem)), None)
            if hit is None:
                continue
            topic, instance = hit, int(f.stem.rsplit("_", 1)[1])
        else:
            topic, instance = m["topic"], int(m["instance"])
        if topic not in found or instance < found[topic][0]:
            found[topic] = (instance, f)
    if not found:
        raise DataError("no ulog2csv topic files (<log>_<topic>_<instance>.csv) found", str(path))
    return {t: f for t, (_, f) in found.items()}


def read_ulog_csv(path: Path, profile: Profile | None, groups, segment: bool) -> RawLog:
    files = _ulog2csv_files(path)
    needed = px4.topics_needed(groups, profile, segment)
    topics = {}
    for name in needed:
        if name in files:
            table = _read_csv(files[name])
            if "timestamp" not in table.columns:
                raise DataError("ulog2csv file has no timestamp column", str(files[name]))
            topics[name] = {c: table[c].to_numpy() for c in table.columns}
    raw = RawLog("ulog-csv")
    px4.extract(topics, raw, groups, profile, segment)
    raw.available = {}
    for name, f in sorted(files.items()):
        stamps = topics[name]["timestamp"] if name in topics else pd.read_csv(f, usecols=["timestamp"])["timestamp"].to_numpy()
        raw.available[name] = round(rate_hz(np.asarray(stamps, float) * 1e-6), 2)
    raw.info = {"files": {t: f.name for t, f in sorted(files.items())}}
    return raw


def read_generic_csv(path: Path, profile: Profile | None) -> RawLog:
    """A CSV mapped by the profile's [csv] section: time, time_unit, [csv.columns], [csv.scale]."""
    section = (profile.sections.get("csv") if profile else None) or {}
    if not section:
        raise DataError("a generic CSV needs a profile with a [csv] section mapping its columns (or read it as the thesis-csv format)", str(path))
    time_col = section.get("time", "time")
    unit = section.get("time_unit", "s")
    if unit not in TIME_UNITS:
        raise DataError(f"profile key csv.time_unit must be one of {', '.join(TIME_UNITS)}, got {unit!r}")
    columns, scale = section.get("columns", {}), section.get("scale", {})
    if not isinstance(columns, dict) or not columns:
        raise DataError("profile key csv.columns must be a table {canonical = \"csv column\"}")
    for key in list(columns) + list(scale):
        try:
            group_of(key)
        except KeyError:
            raise DataError(f"profile key csv.columns.{key} is not a canonical column") from None
    table = _read_csv(path)
    if time_col not in table.columns:
        raise DataError(f"CSV has no time column {time_col!r} (profile key csv.time)", str(path))
    time = pd.to_numeric(table[time_col], errors="coerce").to_numpy(float) * TIME_UNITS[unit]
    mapping = {c: (str(src), float(scale.get(c, 1.0))) for c, src in columns.items()}
    raw = RawLog("csv")
    raw.signals = _signals_from_table(table, time, mapping, path, path.name, raw.warnings)
    raw.sources = {g: s.source for g, s in raw.signals.items()}
    raw.available = {c: round(rate_hz(time), 2) for c in table.columns if c != time_col}
    return raw
