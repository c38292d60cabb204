"""MAVLink telemetry logs (.tlog) and ArduPilot DataFlash logs (.bin) through pymavlink's log
readers (mavmmaplog, DFReader_binary), never mavutil.mavlink_connection, which treats some
path names as devices or programs.

tlog messages: LOCAL_POSITION_NED (vx, vy, vz), POSITION_TARGET_LOCAL_NED (vx.., afx..; only
samples whose type_mask marks them used), ATTITUDE_QUATERNION (q1..q4), the swing angles and
hover thrust from NAMED_VALUE_FLOAT or DEBUG_VECT as the profile's [mavlink] section says,
HEARTBEAT and EXTENDED_SYS_STATE for --segment auto. Time: time_boot_ms (autopilot clock).
DataFlash: one "MSG.Field" (or "MSG[Key=value].Field") per canonical column, [dataflash].
"""

from __future__ import annotations

import contextlib
import io
import json
import re
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..profile import Profile
from ..px4_modes import MAIN_OFFBOARD, MAIN_POSCTL
from .raw import GROUPS, RawLog, Signal, rate_hz

MAVLINK_DEFAULTS = {
    "swing": "named_value_float",  # or "debug_vect"
    "swing_n": "swing_n",  # NAMED_VALUE_FLOAT names [rad]
    "swing_e": "swing_e",
    "hover_thrust": "hover_thr",
    "debug_vect": "swing",  # DEBUG_VECT name: x = swing_n, y = swing_e [rad]
}
DATAFLASH_DEFAULTS = {
    "vn": "XKF1[C=0].VN", "ve": "XKF1[C=0].VE", "vd": "XKF1[C=0].VD",
    "vn_sp": "PSCN.TVN", "ve_sp": "PSCE.TVE", "vd_sp": "PSCD.TVD",
    "an_sp": "PSCN.TAN", "ae_sp": "PSCE.TAE", "ad_sp": "PSCD.TAD",
    "qw": "XKQ[C=0].Q1", "qx": "XKQ[C=0].Q2", "qy": "XKQ[C=0].Q3", "qz": "XKQ[C=0].Q4",
    "swing_n": "NVF[Name=swing_n].Value", "swing_e": "NVF[Name=swing_e].Value",
    "hover_thrust": "CTUN.ThH", "battery_v": "BAT[Inst=0].Volt",
}  # fmt: skip
IGNORE_POSITION = 1 | 2 | 4  # POSITION_TARGET_TYPEMASK_{X,Y,Z}_IGNORE
IGNORE_VELOCITY = 8 | 16 | 32  # POSITION_TARGET_TYPEMASK_V{X,Y,Z}_IGNORE
IGNORE_ACCEL = 64 | 128 | 256 | 512  # A{X,Y,Z}_IGNORE, FORCE_SET (not an acceleration)
ARMED_FLAG = 128  # MAV_MODE_FLAG_SAFETY_ARMED
PX4_VELOCITY_MODES = (MAIN_POSCTL, MAIN_OFFBOARD)  # PX4 custom main modes
ARDUPILOT_VELOCITY_MODES = (4, 5, 16)  # GUIDED, LOITER, POSHOLD
IN_AIR = 2  # MAV_LANDED_STATE_IN_AIR
UNKNOWN_VOLTAGE = 65535  # SYS_STATUS.voltage_battery when the autopilot does not know it [mV]
MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4 = 3, 12
FIELD_SPEC = re.compile(r"^(?P<msg>[A-Z0-9_]+)(?:\[(?P<key>\w+)=(?P<value>[^\]]+)\])?\.(?P<field>\w+)$")


def _section(profile: Profile | None, name: str, defaults: dict) -> dict:
    section = dict(defaults)
    given = (profile.sections.get(name) if profile else None) or {}
    for key, value in given.items():
        if key not in defaults:
            raise DataError(f"profile key {name}.{key} is unknown (known: {', '.join(defaults)})")
        if not isinstance(value, str):
            raise DataError(f"profile key {name}.{key} must be str, got {value!r}")
        section[key] = value
    return section


def _stack(rows: list[tuple], n: int) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(rows, dtype=np.float64).reshape(-1, n + 1)
    return a[:, 0], a[:, 1:]


def _messages(log, types):
    """The log's messages of `types` in order (pymavlink's recv_match until it runs out); the log is
    closed when they end or the reader stops."""
    try:
        while True:
            m = log.recv_match(type=types)
            if m is None:
                return
            yield m
    finally:
        log.close()


def read_mavlink(path: Path, profile: Profile | None, groups, segment: bool, fmt: str) -> RawLog:
    if fmt == "dataflash":
        return _read_dataflash(path, profile, groups)
    return _read_tlog(path, profile, groups, segment)


def _open_tlog(path: Path):
    from pymavlink import mavutil

    with contextlib.redirect_stdout(io.StringIO()):
        try:
            return mavutil.mavmmaplog(str(path))
        except Exception as exc:
            raise DataError(f"MAVLink tlog does not parse ({exc.__class__.__name__}: {exc})", str(path)) from None


def _unparsed_tail(log) -> int:
    """Bytes after the end of the last message pymavlink indexed: 0 for a complete tlog, negative
    when that message itself is cut short."""
    offsets = [max(v) for v in log.offsets.values() if len(v)]
    if not offsets:
        return log.data_len
    last = max(offsets)
    marker, payload = log.data_map[last + 8], log.data_map[last + 9]
    size = 8 + payload + (8 if marker == 0xFE else 12 + (13 if log.data_map[last + 10] & 1 else 0))
    return log.data_len - (last + size)


def _read_tlog(path: Path, profile: Profile | None, groups, segment: bool) -> RawLog:
    mapping = _section(profile, "mavlink", MAVLINK_DEFAULTS)
    if mapping["swing"] not in ("named_value_float", "debug_vect"):
        raise DataError(f"profile key mavlink.swing must be 'named_value_float' or 'debug_vect', got {mapping['swing']!r}")
    log = _open_tlog(path)
    raw = RawLog("tlog")
    trailing = _unparsed_tail(log)
    if trailing:  # negative: the last message pymavlink indexed runs past the end of the file
        what = (f"ends with {trailing} byte(s) that are not a whole MAVLink message" if trailing > 0 else
                f"ends in a message cut short by {-trailing} byte(s) (not a whole MAVLink message)")
        raw.warnings.append(f"the tlog {what}: truncated (a copy cut short, or the logger stopped mid-write)?")
    counts = {log.id_to_name[k]: n for k, n in log.counts.items()}
    types = {"LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED", "ATTITUDE_QUATERNION", "NAMED_VALUE_FLOAT", "DEBUG_VECT", "HEARTBEAT", "EXTENDED_SYS_STATE", "SYS_STATUS"}
    rows: dict[str, list] = {k: [] for k in ("vel", "vsp", "asp", "att", "hb", "land", "dbg", "mode", "bat")}
    named: dict[str, list] = {}
    autopilot_sys = None
    clock = []  # (tlog wall time [s], autopilot time [s]) pairs, to place HEARTBEATs on the autopilot clock
    last = None
    for m in _messages(log, types):
        kind = m.get_type()
        if kind == "BAD_DATA":
            continue
        sysid = m.get_srcSystem()
        if kind == "HEARTBEAT":
            if m.autopilot in (MAV_AUTOPILOT_PX4, MAV_AUTOPILOT_ARDUPILOTMEGA) and (autopilot_sys in (None, sysid)):
                rows["hb"].append((m._timestamp, m.base_mode, m.custom_mode, m.autopilot))
            continue
        if autopilot_sys is None and kind == "LOCAL_POSITION_NED":
            autopilot_sys = sysid
        if autopilot_sys is not None and sysid != autopilot_sys:
            continue
        if kind == "EXTENDED_SYS_STATE":
            rows["land"].append((m._timestamp, m.landed_state))
            continue
        if kind == "SYS_STATUS":
            if m.voltage_battery != UNKNOWN_VOLTAGE:
                rows["bat"].append((m._timestamp, m.voltage_battery * 1e-3))
            continue
        if kind == "DEBUG_VECT":
            if m.name == mapping["debug_vect"]:
                rows["dbg"].append((m.time_usec * 1e-6, m.x, m.y))
            continue
        t = m.time_boot_ms * 1e-3
        clock.append((m._timestamp, t))
        last = t
        if kind == "LOCAL_POSITION_NED":
            rows["vel"].append((t, m.vx, m.vy, m.vz))
        elif kind == "POSITION_TARGET_LOCAL_NED":
            rows["mode"].append((t, velocity_control(m.type_mask)))
            if not m.type_mask & IGNORE_VELOCITY:
                rows["vsp"].append((t, m.vx, m.vy, m.vz))
            if not m.type_mask & IGNORE_ACCEL:
                rows["asp"].append((t, m.afx, m.afy, m.afz))
        elif kind == "ATTITUDE_QUATERNION":
            rows["att"].append((t, m.q1, m.q2, m.q3, m.q4))
        elif kind == "NAMED_VALUE_FLOAT":
            named.setdefault(m.name, []).append((t, m.value))
    if not clock and not rows["dbg"]:
        raise DataError("tlog holds no MAVLink message with an autopilot timestamp (LOCAL_POSITION_NED, ...)", str(path))
    for group, key, source in (
        ("velocity", "vel", "LOCAL_POSITION_NED.vx,vy,vz"),
        ("velocity_sp", "vsp", "POSITION_TARGET_LOCAL_NED.vx,vy,vz (type_mask: used)"),
        ("accel_sp", "asp", "POSITION_TARGET_LOCAL_NED.afx,afy,afz (type_mask: used)"),
        ("attitude", "att", "ATTITUDE_QUATERNION.q1..q4"),
    ):
        if rows[key]:
            t, v = _stack(rows[key], len(GROUPS[group]))
            raw.signals[group] = Signal(t, v, GROUPS[group], source)
    if mapping["swing"] == "debug_vect":
        if rows["dbg"]:
            t, v = _stack(rows["dbg"], 2)
            raw.signals["swing"] = Signal(t, v, GROUPS["swing"], f"DEBUG_VECT {mapping['debug_vect']}.x,y")
    elif mapping["swing_n"] in named and mapping["swing_e"] in named:
        tn, vn = _stack(named[mapping["swing_n"]], 1)
        te, ve = _stack(named[mapping["swing_e"]], 1)
        order_n, order_e = np.argsort(tn, kind="stable"), np.argsort(te, kind="stable")
        tn, vn, te, ve = tn[order_n], vn[order_n, 0], te[order_e], ve[order_e, 0]
        ve_at_n = ve if np.array_equal(te, tn) else np.interp(tn, te, ve)
        raw.signals["swing"] = Signal(tn, np.stack([vn, ve_at_n], 1), GROUPS["swing"], f"NAMED_VALUE_FLOAT {mapping['swing_n']}, {mapping['swing_e']}")
    if mapping["hover_thrust"] in named:
        t, v = _stack(named[mapping["hover_thrust"]], 1)
        raw.signals["hover_thrust"] = Signal(t, v, ("hover_thrust",), f"NAMED_VALUE_FLOAT {mapping['hover_thrust']}")
    raw.sources = {g: s.source for g, s in raw.signals.items()}
    if clock:
        wall, boot = np.asarray(clock).T
        offset = float(np.median(wall - boot))  # tlog wall clock minus autopilot clock [s]
    else:
        offset = 0.0
    if rows["bat"]:  # SYS_STATUS has no autopilot timestamp: placed by the tlog's wall clock
        t, v = _stack(rows["bat"], 1)
        raw.signals["battery"] = Signal(t - offset, v, GROUPS["battery"], "SYS_STATUS.voltage_battery / 1000")
        raw.sources["battery"] = raw.signals["battery"].source
    if segment:
        raw.conditions = _tlog_conditions(rows, offset)
    span = (clock[-1][0] - clock[0][0]) if len(clock) > 1 else 0.0
    raw.available = {name: round(n / span, 2) if span > 0 else float(n) for name, n in sorted(counts.items())}
    for name, r in sorted(named.items()):
        raw.available[f"NAMED_VALUE_FLOAT {name}"] = round(rate_hz(np.asarray(r)[:, 0]), 2)
    raw.info = {"autopilot_system": autopilot_sys}
    if rows["hb"]:
        raw.info["autopilot"] = {MAV_AUTOPILOT_PX4: "PX4", MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot"}.get(int(rows["hb"][0][3]))
    if last is not None:
        raw.info["log_end_s"] = last
    sidecar = path.with_name(path.name + ".truth.json")  # a tlog has no place for it inside
    if sidecar.is_file():
        try:
            raw.ground_truth = json.loads(sidecar.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            raw.warnings.append(f"{sidecar.name} is not JSON; ground truth ignored")
    return raw


def velocity_control(type_mask: int) -> bool:
    """A position target that commands velocity, not position (PX4's NaN-position pattern)."""
    return (type_mask & IGNORE_POSITION) == IGNORE_POSITION and not type_mask & IGNORE_VELOCITY


def target_pattern(rows: list, source: str) -> list[Signal]:
    """--segment auto where no state is logged: the span of velocity-commanding targets."""
    if not rows:
        return []
    a = np.asarray(rows, dtype=np.float64)
    return [Signal(a[:, 0], a[:, 1] != 0, ("ok",), f"{source} velocity control (type_mask)")]


def _tlog_conditions(rows: dict, offset: float) -> list[Signal]:
    conds = []
    if rows["hb"]:
        hb = np.asarray(rows["hb"], dtype=np.float64)
        t = hb[:, 0] - offset
        base, custom, autopilot = hb[:, 1].astype(int), hb[:, 2].astype(np.int64), hb[:, 3].astype(int)
        armed = (base & ARMED_FLAG) != 0
        px4_mode = np.isin((custom >> 16) & 0xFF, PX4_VELOCITY_MODES)
        apm_mode = np.isin(custom, ARDUPILOT_VELOCITY_MODES)
        ok = armed & np.where(autopilot == MAV_AUTOPILOT_PX4, px4_mode, apm_mode)
        conds.append(Signal(t, ok, ("ok",), "HEARTBEAT armed, velocity/offboard mode"))
    if rows["land"]:
        land = np.asarray(rows["land"], dtype=np.float64)
        conds.append(Signal(land[:, 0] - offset, land[:, 1] == IN_AIR, ("ok",), "EXTENDED_SYS_STATE in air"))
    return conds or target_pattern(rows["mode"], "POSITION_TARGET_LOCAL_NED")


def _read_dataflash(path: Path, profile: Profile | None, groups) -> RawLog:
    from pymavlink import DFReader

    mapping = _section(profile, "dataflash", DATAFLASH_DEFAULTS)
    specs = {}
    for column, text in mapping.items():
        m = FIELD_SPEC.match(text)
        if m is None:
            raise DataError(f"profile key dataflash.{column} must look like 'MSG.Field' or 'MSG[Key=value].Field', got {text!r}")
        specs[column] = m
    with contextlib.redirect_stdout(io.StringIO()):
        try:
            log = DFReader.DFReader_binary(str(path), zero_time_base=True)
        except Exception as exc:
            raise DataError(f"DataFlash log does not parse ({exc.__class__.__name__}: {exc})", str(path)) from None
    wanted = {c for g in groups for c in GROUPS.get(g, ())}
    types = {specs[c]["msg"] for c in wanted if c in specs}
    series: dict[str, list] = {c: [] for c in specs}
    seen: dict[str, list] = {}  # message -> [count, first, last TimeUS [s]]
    for m in _messages(log, types):
        kind = m.get_type()
        stamp = getattr(m, "TimeUS", 0) * 1e-6
        entry = seen.setdefault(kind, [0, stamp, stamp])
        entry[0], entry[2] = entry[0] + 1, stamp
        for column in wanted:
            spec = specs.get(column)
            if spec is None or spec["msg"] != kind:
                continue
            if spec["key"] and str(getattr(m, spec["key"], None)) != spec["value"]:
                continue
            value = getattr(m, spec["field"], None)
            if value is not None:
                series[column].append((m.TimeUS * 1e-6, float(value)))
    raw = RawLog("dataflash")
    for group, cols in GROUPS.items():
        if all(series[c] for c in cols):
            t0, v0 = _stack(series[cols[0]], 1)
            values = [v0[:, 0]]
            for c in cols[1:]:
                t, v = _stack(series[c], 1)
                values.append(v[:, 0] if np.array_equal(t, t0) else np.interp(t0, t, v[:, 0]))
            raw.signals[group] = Signal(t0, np.stack(values, 1), cols, ", ".join(mapping[c] for c in cols))
    raw.sources = {g: s.source for g, s in raw.signals.items()}
    span = max((b for _, _, b in seen.values()), default=0.0) - min((a for _, a, _ in seen.values()), default=0.0)
    every = {log.formats[i].name: n for i, n in enumerate(log.counts) if n and i in log.formats}  # all message types
    raw.available = {k: round((n - 1) / span, 2) if span > 0 else float(n) for k, n in sorted(every.items())}
    return raw
