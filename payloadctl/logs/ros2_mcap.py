"""ROS 2 MCAP recordings of mavros topics (mcap + mcap_ros2), converted from ENU/FLU to NED/FRD.

Read sequentially record by record, so an MCAP without its footer (a recording cut short)
gives every message of its complete chunks; the reader reports what was lost.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..profile import Profile
from .mavlink import IGNORE_ACCEL, IGNORE_VELOCITY, IN_AIR, _section, target_pattern, velocity_control
from .raw import GROUPS, RawLog, Signal, rate_hz

MCAP_DEFAULTS = {
    "velocity": "/mavros/local_position/velocity_local",  # geometry_msgs/msg/TwistStamped, ENU
    "target": "/mavros/setpoint_raw/target_local",  # mavros_msgs/msg/PositionTarget, ENU
    "pose": "/mavros/local_position/pose",  # geometry_msgs/msg/PoseStamped, FLU in ENU
    "debug": "/mavros/debug_value/named_value_float",  # mavros_msgs/msg/DebugValue
    "state": "/mavros/state",  # mavros_msgs/msg/State
    "extended_state": "/mavros/extended_state",  # mavros_msgs/msg/ExtendedState
    "battery": "/mavros/battery",  # sensor_msgs/msg/BatteryState
    "swing_n": "swing_n",  # DebugValue names [rad, NED convention]
    "swing_e": "swing_e",
    "hover_thrust": "hover_thr",
}
VELOCITY_MODES = ("POSCTL", "OFFBOARD", "GUIDED", "LOITER", "POSHOLD")
TRUTH = "payloadctl_truth"


def enu_flu_to_ned_frd(q: np.ndarray) -> np.ndarray:
    """Quaternions (n, 4) [w, x, y, z] of FLU body in ENU -> FRD body in NED:
    q_ned_enu * q * q_flu_frd with q_ned_enu = [0, 1, 1, 0]/sqrt(2), q_flu_frd = [0, 1, 0, 0]."""
    w, x, y, z = q.T
    return np.sqrt(0.5) * np.stack([w + z, x + y, x - y, w - z], 1)


def _enu_to_ned(v) -> tuple[float, float, float]:
    return v.y, v.x, -v.z


def _stamp(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def _records(path: Path):
    """(records iterator, stream) over an MCAP, tolerating a missing footer."""
    from mcap.stream_reader import StreamReader

    stream = open(path, "rb")
    return StreamReader(stream, record_size_limit=1 << 31), stream


def read_mcap(path: Path, profile: Profile | None, groups, segment: bool) -> RawLog:
    from mcap.records import Channel, Footer, Message, Metadata, Schema
    from mcap_ros2.decoder import DecoderFactory

    cfg = _section(profile, "mcap", MCAP_DEFAULTS)
    topic_key = {cfg[k]: k for k in ("velocity", "target", "pose", "debug", "state", "extended_state", "battery")}
    factory = DecoderFactory()
    schemas, channels, decoders = {}, {}, {}
    rows: dict[str, list] = {k: [] for k in ("velocity", "vsp", "asp", "pose", "state", "land", "battery", "mode")}
    named: dict[str, list] = {}
    counts: dict[str, list] = {}
    truth = None
    footer = False
    reader, stream = _records(path)
    size = path.stat().st_size
    good_until = 0  # bytes read up to the end of the last complete record or chunk
    error = None
    try:
        for record in reader.records:
            good_until = reader._stream.count  # records of a chunk come once the whole chunk is read
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Metadata) and record.name == TRUTH:
                truth = dict(record.metadata)
            elif isinstance(record, Footer):
                footer = True
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    continue
                counts.setdefault(channel.topic, []).append(record.log_time * 1e-9)
                key = topic_key.get(channel.topic)
                if key is None:
                    continue
                if record.channel_id not in decoders:
                    decoders[record.channel_id] = factory.decoder_for(channel.message_encoding, schemas.get(channel.schema_id))
                decode = decoders[record.channel_id]
                if decode is None:
                    raise DataError(f"MCAP topic {channel.topic} is not ROS 2 CDR with a ros2msg schema", str(path))
                _collect(key, decode(record.data), rows, named)
    except DataError:
        raise
    except Exception as exc:  # a record cut short: keep what the complete chunks held
        error = exc
    finally:
        stream.close()
    if not channels:
        raise DataError("MCAP holds no channels (empty or cut before its first chunk)", str(path))
    raw = RawLog("mcap")
    for group, key, source in (
        ("velocity", "velocity", f"{cfg['velocity']} twist.linear (ENU -> NED)"),
        ("velocity_sp", "vsp", f"{cfg['target']} velocity (ENU -> NED, type_mask: used)"),
        ("accel_sp", "asp", f"{cfg['target']} acceleration_or_force (ENU -> NED, type_mask: used)"),
        ("attitude", "pose", f"{cfg['pose']} orientation (FLU/ENU -> FRD/NED)"),
        ("battery", "battery", f"{cfg['battery']} voltage"),
    ):
        if rows[key]:
            a = np.asarray(rows[key], dtype=np.float64)
            values = enu_flu_to_ned_frd(a[:, 1:]) if group == "attitude" else a[:, 1:]
            raw.signals[group] = Signal(a[:, 0], values, GROUPS[group], source)
    if cfg["swing_n"] in named and cfg["swing_e"] in named:
        n, e = (np.asarray(named[cfg[k]], dtype=np.float64) for k in ("swing_n", "swing_e"))
        n, e = n[np.argsort(n[:, 0], kind="stable")], e[np.argsort(e[:, 0], kind="stable")]
        e_at_n = e[:, 1] if np.array_equal(e[:, 0], n[:, 0]) else np.interp(n[:, 0], e[:, 0], e[:, 1])
        raw.signals["swing"] = Signal(n[:, 0], np.stack([n[:, 1], e_at_n], 1), GROUPS["swing"], f"{cfg['debug']} {cfg['swing_n']}, {cfg['swing_e']}")
    if cfg["hover_thrust"] in named:
        h = np.asarray(named[cfg["hover_thrust"]], dtype=np.float64)
        raw.signals["hover_thrust"] = Signal(h[:, 0], h[:, 1:], ("hover_thrust",), f"{cfg['debug']} {cfg['hover_thrust']}")
    raw.sources = {g: s.source for g, s in raw.signals.items()}
    if segment:
        if rows["state"]:
            s = np.asarray(rows["state"], dtype=np.float64)
            raw.conditions.append(Signal(s[:, 0], s[:, 1] != 0, ("ok",), f"{cfg['state']} armed, velocity/offboard mode"))
        if rows["land"]:
            s = np.asarray(rows["land"], dtype=np.float64)
            raw.conditions.append(Signal(s[:, 0], s[:, 1] == IN_AIR, ("ok",), f"{cfg['extended_state']} in air"))
        raw.conditions = raw.conditions or target_pattern(rows["mode"], cfg["target"])
    raw.available = {topic: round(rate_hz(np.asarray(t)), 2) for topic, t in sorted(counts.items())}
    for name, r in sorted(named.items()):
        raw.available[f"{cfg['debug']} {name}"] = round(rate_hz(np.asarray(r)[:, 0]), 2)
    if truth is not None:
        raw.ground_truth = _truth(truth)
    if not footer:
        stamps = [s.time[-1] for s in raw.signals.values() if len(s.time)]
        raw.readable_until = max(stamps) if stamps else None
        until = f" up to t = {raw.readable_until:.3f} s" if raw.readable_until is not None else ""
        raw.warnings.append(
            f"MCAP has no footer (recording cut short{'' if error is None else ': ' + error.__class__.__name__}): "
            f"read its complete chunks{until}; the last {size - good_until} bytes (an incomplete chunk) are lost"
        )
    return raw


def _collect(key: str, msg, rows: dict, named: dict) -> None:
    t = _stamp(msg)
    if key == "velocity":
        rows["velocity"].append((t, *_enu_to_ned(msg.twist.linear)))
    elif key == "target":
        rows["mode"].append((t, velocity_control(msg.type_mask)))
        if not msg.type_mask & IGNORE_VELOCITY:
            rows["vsp"].append((t, *_enu_to_ned(msg.velocity)))
        if not msg.type_mask & IGNORE_ACCEL:
            rows["asp"].append((t, *_enu_to_ned(msg.acceleration_or_force)))
    elif key == "pose":
        o = msg.pose.orientation
        rows["pose"].append((t, o.w, o.x, o.y, o.z))
    elif key == "debug":
        named.setdefault(msg.name, []).append((t, msg.value_float))
    elif key == "state":
        rows["state"].append((t, bool(msg.armed) and msg.mode.upper() in VELOCITY_MODES))
    elif key == "extended_state":
        rows["land"].append((t, msg.landed_state))
    elif key == "battery":
        rows["battery"].append((t, msg.voltage))


def _truth(metadata: dict) -> dict:
    """The simulator's ground truth: one JSON document under key 'json', or plain key/values."""
    if "json" in metadata:
        try:
            return json.loads(metadata["json"])
        except json.JSONDecodeError:
            pass
    return metadata
