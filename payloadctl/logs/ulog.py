"""PX4 ULog through pyulog, loading only the topics needed."""

from __future__ import annotations

import contextlib
import io
import json
import mmap
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..profile import Profile
from . import px4
from .raw import RawLog, rate_hz

VERSION_TYPES = {255: "", 192: "rc", 128: "beta", 64: "alpha", 0: "dev"}


def _parse(path: Path, names: list[str] | None):
    from pyulog import ULog

    sink = io.StringIO()  # pyulog prints corruption notices on stdout, which --json keeps clean
    try:
        with contextlib.redirect_stdout(sink):
            return ULog(str(path), names, disable_str_exceptions=True)
    except DataError:
        raise
    except Exception as exc:  # pyulog raises bare exceptions for bad headers
        raise DataError(f"ULog does not parse ({exc.__class__.__name__}: {exc})", str(path)) from None


SYNC = b"\x08\x00S" + bytes([0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12])  # a whole sync message
TAIL = 1 << 20  # bytes searched back from the end for the last sync message


def partial_tail(path: Path) -> int:
    """Bytes at the end of the file that are not a complete message (a log cut short), 0 if it
    ends on a message boundary: a walk over the 3-byte message headers from the last sync
    message in the final MiB (from the data section's start where there is none)."""
    with open(path, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        n = len(mm)
        sync = mm.rfind(SYNC, max(16, n - TAIL))
        pos = last = sync if sync >= 0 else 16
        while pos + 3 <= n:
            last = pos
            pos += 3 + (mm[pos] | mm[pos + 1] << 8)
        if pos == n:
            return 0
        return n - (last if pos > n else pos)


def firmware_version(ulog) -> str | None:
    v = ulog.get_version_info()
    if v is None:
        return None
    major, minor, patch, kind = v
    suffix = next((name for floor, name in VERSION_TYPES.items() if kind >= floor), "")
    return f"v{major}.{minor}.{patch}" + (f"-{suffix}" if suffix else "")


def _topics(ulog) -> dict[str, dict[str, np.ndarray]]:
    """name -> fields of the lowest multi-instance that has data."""
    topics: dict[str, dict] = {}
    for d in sorted(ulog.data_list, key=lambda d: d.multi_id):
        topics.setdefault(d.name, d.data)
    return topics


def _available(ulog) -> dict[str, float]:
    out = {}
    for d in ulog.data_list:
        key = d.name if d.multi_id == 0 else f"{d.name}[{d.multi_id}]"
        out[key] = round(rate_hz(d.data["timestamp"] * 1e-6), 2)
    return dict(sorted(out.items()))


def read_ulog(path: Path, profile: Profile | None, groups, segment: bool, everything: bool = False) -> RawLog:
    """Signals for `groups` (and flight-span conditions when `segment`); only their topics are
    loaded unless `everything` (for --inspect, which lists every topic)."""
    names = None if everything else px4.topics_needed(groups, profile, segment)
    ulog = _parse(path, names)
    raw = RawLog("ulog")
    px4.extract(_topics(ulog), raw, groups, profile, segment)
    raw.available = _available(ulog)
    raw.info = {
        "firmware": firmware_version(ulog),
        "sys_name": ulog.msg_info_dict.get("sys_name"),
        "ver_hw": ulog.msg_info_dict.get("ver_hw"),
        "log_start_s": ulog.start_timestamp * 1e-6,
        "log_end_s": ulog.last_timestamp * 1e-6,
        "dropouts": len(ulog.dropouts),
        "appended_data": bool(ulog.has_data_appended),
        "parameters": {k: ulog.initial_parameters[k] for k in ("THR_MDL_FAC", "MPC_THR_HOVER", "MC_BAT_SCALE_EN") if k in ulog.initial_parameters},
    }
    truth = ulog.msg_info_dict.get("payloadctl_truth")
    if truth:
        try:
            raw.ground_truth = json.loads(truth)
        except json.JSONDecodeError:
            raw.warnings.append("info message payloadctl_truth is not JSON; ignored")
    cut = partial_tail(path)
    if ulog.file_corruption or cut:
        raw.readable_until = ulog.last_timestamp * 1e-6
        what = "has corrupt data (pyulog's corruption flag): skipped what could not be parsed" if ulog.file_corruption else "is cut short or garbled"
        tail = f"; its last {cut} bytes are not a complete message" if cut else ""
        raw.warnings.append(f"ULog {what}{tail}; data up to t = {raw.readable_until:.3f} s")
    return raw
