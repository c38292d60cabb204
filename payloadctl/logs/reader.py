"""`read_log`: any supported log to the canonical flight table on a uniform grid."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import DataError, SettingError
from ..profile import Profile
from ..store.atomic import sha256_file
from ..store.flight import check_physical
from ..table import COLUMNS, REQUIRED, Flight, new_meta
from . import resample, segment as segmenting, swing
from .detect import FORMATS, detect_format
from .px4 import no_sensor
from .raw import GROUPS, JOYSTICK, RawLog, group_of

DEFAULT_MAX_GAP = 0.25  # s
OPTIONAL = tuple(c for c in COLUMNS if c not in REQUIRED)
SWING = ("swing_n", "swing_e")
#: what `estimate-swing` needs where the vehicle has no swing sensor
SWING_ESTIMATE_NEEDS = ("vn", "ve", "vd", "qw", "qx", "qy", "qz")


def _required(profile: Profile | None) -> tuple[str, ...]:
    """table.REQUIRED, without the swing angles for a vehicle without a swing sensor."""
    return tuple(c for c in REQUIRED if not (no_sensor(profile) and c in SWING))


def _read_raw(fmt: str, path: Path, profile: Profile | None, groups, segment: bool, everything: bool = False) -> RawLog:
    if fmt == "ulog":
        from .ulog import read_ulog

        return read_ulog(path, profile, groups, segment, everything)
    if fmt in ("tlog", "dataflash"):
        from .mavlink import read_mavlink

        return read_mavlink(path, profile, groups, segment, fmt)
    if fmt == "mcap":
        from .ros2_mcap import read_mcap

        return read_mcap(path, profile, groups, segment)
    from . import csv_logs

    if fmt == "thesis-csv":
        return csv_logs.read_thesis_csv(path)
    if fmt == "ulog-csv":
        return csv_logs.read_ulog_csv(path, profile, groups, segment)
    return csv_logs.read_generic_csv(path, profile)


def _sha256(path: Path) -> str:
    if path.is_file():
        return sha256_file(path)
    h = hashlib.sha256()
    for f in sorted(path.glob("*.csv")):
        h.update(f"{f.name}\0{sha256_file(f)}\n".encode())
    return h.hexdigest()


def _provides(raw: RawLog) -> set[str]:
    cols = {c for g in raw.signals if g in GROUPS for c in GROUPS[g]}
    if "joystick" in raw.signals:
        cols |= {"swing_n", "swing_e"}
    return cols


def _wanted(columns: list[str] | None) -> list[str]:
    if columns is None:
        return [c for c in COLUMNS if c != "time"]
    unknown = [c for c in columns if c not in COLUMNS]
    if unknown:
        raise SettingError(f"unknown column(s) {', '.join(unknown)} (canonical: {', '.join(COLUMNS)})")
    return [c for c in COLUMNS if c in columns and c != "time"]


def _holdings(fmt: str, path: Path, profile: Profile | None) -> str:
    """What the log holds, for messages: topic names with rates."""
    try:
        raw = _read_raw(fmt, path, profile, GROUPS, False, everything=True)
    except DataError:
        return "(could not list)"
    return ", ".join(f"{k} ({v:g} Hz)" for k, v in raw.available.items()) or "nothing"


def _window(raw: RawLog, used: list[str], start, end, segment: str | None, max_gap: float, path: Path,
            warnings: list[str]) -> tuple[float, float, str | None]:
    """The window [start, end] [s], clipped to where every used stream has data (with a warning);
    a window that does not overlap the data at all is refused."""
    lo = max(raw.signals[g].time[0] for g in used)
    hi = min(raw.signals[g].time[-1] for g in used)
    chosen = None
    if segment == "auto":
        chosen = segmenting.flight_span(raw.conditions, raw.height)  # within the used streams' data, no warning
        start = max(chosen.start, lo) if start is None else max(start, chosen.start)
        end = min(chosen.end, hi) if end is None else min(end, chosen.end)
    start = lo if start is None else float(start)
    end = hi if end is None else float(end)
    if end <= start:
        raise DataError(f"empty window: start {start:.3f} s is not before end {end:.3f} s", str(path))
    lost = f" (the log is truncated: readable up to {raw.readable_until:.3f} s)" if raw.readable_until is not None else ""
    if start >= hi or end <= lo:
        raise DataError(f"window {start:.3f}..{end:.3f} s is outside the log's data {lo:.3f}..{hi:.3f} s{lost}", str(path))
    if start < lo - max_gap:
        limit = raw.sources.get(max(used, key=lambda g: raw.signals[g].time[0]), "")
        warnings.append(f"window start {start:.3f} s clipped to {lo:.3f} s, where the data begin (limited by {limit})")
        start = lo
    if end > hi + max_gap:
        limit = raw.sources.get(min(used, key=lambda g: raw.signals[g].time[-1]), "")
        warnings.append(f"window end {end:.3f} s clipped to {hi:.3f} s, where the data end (limited by {limit}){lost}")
        end = hi
    return start, end, chosen


def read_log(
    path,
    profile: Profile | None = None,
    *,
    fmt: str | None = None,
    ts: float | None = None,
    start: float | None = None,
    end: float | None = None,
    segment: str | None = None,
    columns: list[str] | None = None,
    max_gap: float = DEFAULT_MAX_GAP,
) -> Flight:
    """Read the log at `path` into a Flight on the grid start, start + ts, ... <= end [s].

    `columns` limits the table to those canonical columns (each then required); otherwise every
    column the log and profile give, failing only if one of table.REQUIRED is missing.
    `segment="auto"` keeps the airborne span between take-off and landing, less its slack-cable
    ends (logs.segment.flight_span; params["segment_auto"] says what and why).
    Dropouts up to `max_gap` [s] are interpolated and listed in meta["gaps"]; a longer one fails
    in a required column (table.REQUIRED, or any of `columns`), and otherwise leaves its columns
    NaN over the dropout, listed in meta["dropouts"] with a warning. A window reaching past the
    data is clipped to it with a warning.
    """
    path = Path(path)
    fmt = fmt or detect_format(path)
    if fmt not in FORMATS:
        raise SettingError(f"the log format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    if not path.exists():
        raise DataError("file not found", str(path))
    if fmt != "ulog-csv" and path.is_file() and path.stat().st_size == 0:
        raise DataError("file is empty", str(path))
    if max_gap <= 0 or (ts is not None and ts <= 0):
        raise SettingError("the sample time ts and the largest gap max_gap must be positive [s]")
    if ts is not None and ts < resample.TS_MIN:
        raise SettingError(f"the sample time ts = {ts} s is below {resample.TS_MIN} s (1 kHz)")
    wanted = _wanted(columns)
    if columns is None and no_sensor(profile):
        wanted = [c for c in wanted if c not in SWING]
    groups = sorted({group_of(c) for c in wanted})
    try:
        raw = _read_raw(fmt, path, profile, groups, segment == "auto")
    except DataError as exc:
        raise DataError(exc.message, exc.path or str(path)) from None

    have = _provides(raw)
    needed = wanted if columns is not None else [c for c in wanted if c in _required(profile)]
    missing = [c for c in needed if c not in have]
    if missing:
        looked = sorted({raw.expected[group_of(c)] for c in missing if group_of(c) in raw.expected})
        wants = f" (looked for {'; '.join(looked)})" if looked else ""
        raise DataError(
            f"log lacks column(s) {', '.join(missing)}{wants}; it holds: {_holdings(fmt, path, profile)}", str(path)
        )
    wanted = [c for c in wanted if c in have]
    used = sorted({("joystick" if c in ("swing_n", "swing_e") and "joystick" in raw.signals else group_of(c)) for c in wanted})
    if "joystick" in used and profile is not None and profile.compose_with_attitude:
        if "attitude" not in raw.signals:
            raise DataError(f"the profile composes the swing angles with the attitude, but the log has no vehicle_attitude; it holds: {_holdings(fmt, path, profile)}", str(path))
        used = sorted(set(used) | {"attitude"})

    start, end, chosen = _window(raw, used, start, end, segment, max_gap, path, raw.warnings)
    grid_ts = ts or (profile.ts if profile else None)
    if raw.grid is not None and (grid_ts is None or abs(grid_ts - np.median(np.diff(raw.grid))) < 1e-9):
        grid = raw.grid[(raw.grid >= start - 1e-9) & (raw.grid <= end + 1e-9)]
        grid_ts = float(np.round(np.median(np.diff(raw.grid)), 9))
        if len(grid) < 2:
            raise DataError(f"window {start:.3f}..{end:.3f} s holds fewer than two rows", str(path))
    else:
        grid_ts = grid_ts or 0.03
        try:
            grid = resample.make_grid(start, end, grid_ts)
        except DataError as exc:
            raise DataError(exc.message, str(path)) from None

    gaps, dropouts = [], []
    values = {g: resample.linear(raw.signals[g].time, raw.signals[g].values, grid) for g in used}
    for g in used:
        sig = raw.signals[g]
        on_grid = raw.grid is not None and len(sig.time) > 1 and bool(np.isin(sig.time, raw.grid).all())
        for a, b, lost in resample.find_gaps(sig.time, grid[0], grid[-1], grid_ts, 1.5 if on_grid else 3.0):
            if lost <= max_gap:
                gaps.append((a, b))
                continue
            composed = "joystick" in used and g == "attitude" and profile is not None and profile.compose_with_attitude
            kept = [c for c in (GROUPS["swing"] if g == "joystick" else GROUPS[g] + (GROUPS["swing"] if composed else ()))
                    if c in wanted]
            if columns is not None or any(c in REQUIRED for c in kept):  # a column the table must have whole
                raise DataError(
                    f"gap of {lost:.3f} s without data in {sig.source} between {a:.3f} and {b:.3f} s is longer than the largest gap interpolated, max_gap = {max_gap} s", str(path)
                )
            values[g][(grid > a) & (grid < b)] = np.nan  # not interpolated: left empty for the stages to skip
            dropouts.append({"columns": kept, "source": sig.source, "start_s": round(a, 6), "end_s": round(b, 6)})
            raw.warnings.append(f"gap of {lost:.3f} s without data in {sig.source} between {a:.3f} and {b:.3f} s "
                                f"(longer than the largest gap interpolated, max_gap = {max_gap} s): {', '.join(kept)} left empty (NaN) there")

    data = {"time": grid}
    for g in used:
        if g != "joystick":
            data.update(dict(zip(raw.signals[g].columns, values[g].T)))
    if "joystick" in used:
        joy = dict(zip(JOYSTICK, values["joystick"].T))
        attitude = values["attitude"] if profile is not None and profile.compose_with_attitude else None
        data["swing_n"], data["swing_e"] = swing.swing_angles(joy["joystick_y"], joy["joystick_x"], attitude)
    remove_mean = profile is not None and profile.remove_mean and not raw.info.get("swing_mean_removed")
    if remove_mean and "swing_n" in wanted:
        data["swing_n"] = data["swing_n"] - data["swing_n"].mean()
        data["swing_e"] = data["swing_e"] - data["swing_e"].mean()
    table = pd.DataFrame({c: np.asarray(data[c], dtype=np.float64) for c in ("time", *wanted)})
    empty = {c for d in dropouts for c in d["columns"]}
    bad = [c for c in table.columns if not np.isfinite(table[c].to_numpy()).all()
           and (c not in empty or np.isinf(table[c].to_numpy()).any())]
    if bad:
        raise DataError(f"column(s) {', '.join(bad)} have non-finite samples in the window {grid[0]:.3f}..{grid[-1]:.3f} s", str(path))
    try:  # the flight table's own ranges, checked here to name the log (the writer checks them again)
        check_physical({c: table[c].to_numpy() for c in table.columns})
    except DataError as exc:
        raise DataError(exc.message, str(path)) from None

    source = {"name": path.name, "sha256": _sha256(path), "format": fmt}
    meta = new_meta(grid_ts, source, profile.summary() if profile else {})
    meta["gaps"] = resample.merge_gaps(gaps)
    meta["dropouts"] = dropouts
    meta["warnings"] = list(raw.warnings)
    meta["mapping"] = {g: raw.sources[g] for g in sorted({group_of(c) for c in wanted}) if g in raw.sources}
    if raw.ground_truth is not None:
        meta["ground_truth"] = raw.ground_truth
    if raw.info.get("parameters"):
        meta["px4_parameters"] = raw.info["parameters"]  # THR_MDL_FAC, MPC_THR_HOVER, MC_BAT_SCALE_EN where the ULog has them
    params = {
        "format": fmt,
        "profile": profile.name if profile else None,
        "ts": grid_ts,
        "start": float(grid[0]),
        "end": float(grid[-1]),
        "segment": segment,
        "segment_span": None if chosen is None else f"{grid[0]:.3f}..{grid[-1]:.3f} s",
        **({} if chosen is None else {"segment_auto": {
            **chosen.to_dict(), "kept_s": round(float(grid[-1] - grid[0]), 6),
            "logged_s": round(max(raw.signals[g].time[-1] for g in used) - min(raw.signals[g].time[0] for g in used), 6)}}),
        "columns": wanted,
        "max_gap": max_gap,
        "swing_mean_removed": bool(remove_mean),
    }
    return Flight(table, meta).with_stage("ingest", params)


def inspect_log(path, profile: Profile | None = None, fmt: str | None = None) -> dict:
    """What a log holds: format, firmware, duration, topics with rates [Hz], and which
    canonical column the profile maps to what (with what is missing)."""
    path = Path(path)
    fmt = fmt or detect_format(path)
    # without a profile the log is shown all the same; only the swing, whose calibration is the profile's, is left out
    groups = GROUPS if profile is not None else {g: c for g, c in GROUPS.items() if g != "swing"}
    try:
        raw = _read_raw(fmt, path, profile, groups, True, everything=True)
    except DataError as exc:
        raise DataError(exc.message, exc.path or str(path)) from None
    have = _provides(raw)
    spans = [s.time for s in raw.signals.values() if len(s.time)]
    t0 = min((t[0] for t in spans), default=raw.info.get("log_start_s"))
    t1 = max((t[-1] for t in spans), default=raw.info.get("log_end_s"))
    mapping = {",".join(GROUPS[g]): src for g, src in raw.sources.items() if g in GROUPS}
    try:
        found = segmenting.flight_span(raw.conditions, raw.height)
        span = (found.start, found.end)
    except DataError:
        span = None
    return {
        "path": str(path),
        "format": fmt,
        "info": {k: v for k, v in raw.info.items() if k != "files"},
        "start_s": t0,
        "end_s": t1,
        "duration_s": None if t0 is None else round(t1 - t0, 3),
        "topics": raw.available,
        "mapping": mapping,
        "missing": [c for c in COLUMNS if c != "time" and c not in have],
        "missing_required": [c for c in _required(profile) if c != "time" and c not in have],
        "swing_sensor": ("not read: the swing sensor's mapping and calibration need a vehicle profile (--profile)"
                         if profile is None and "swing_n" not in have else
                         "none (profile)" if no_sensor(profile) else ("present" if "swing_n" in have else "absent")),
        "estimate_swing": {"needs": list(SWING_ESTIMATE_NEEDS), "missing": [c for c in SWING_ESTIMATE_NEEDS if c not in have]},
        "segment_auto": None if span is None else list(span),
        "warnings": raw.warnings,
        "ground_truth": raw.ground_truth is not None,
    }
