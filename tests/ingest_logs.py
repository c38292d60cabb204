"""Small logs written with pymavlink and mcap_ros2 directly, for the ingest tests: one simulated
signal set (NED truth) into a tlog, a ROS 2 MCAP of mavros topics (ENU) and a DataFlash log."""

from __future__ import annotations

import struct

import numpy as np

HEADER = "builtin_interfaces/Time stamp\nstring frame_id"
TIME = "int32 sec\nuint32 nanosec"
VECTOR3 = "float64 x\nfloat64 y\nfloat64 z"
SEP = "=" * 80


def _msgdef(body: str, *deps: tuple[str, str]) -> str:
    return "\n".join([body] + [f"{SEP}\nMSG: {name}\n{text}" for name, text in deps])


MSGDEFS = {
    "geometry_msgs/msg/TwistStamped": _msgdef(
        "std_msgs/Header header\ngeometry_msgs/Twist twist",
        ("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME),
        ("geometry_msgs/Twist", "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular"), ("geometry_msgs/Vector3", VECTOR3),
    ),
    "geometry_msgs/msg/PoseStamped": _msgdef(
        "std_msgs/Header header\ngeometry_msgs/Pose pose",
        ("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME),
        ("geometry_msgs/Pose", "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation"),
        ("geometry_msgs/Point", VECTOR3), ("geometry_msgs/Quaternion", "float64 x\nfloat64 y\nfloat64 z\nfloat64 w"),
    ),
    "mavros_msgs/msg/PositionTarget": _msgdef(
        "std_msgs/Header header\nuint8 coordinate_frame\nuint16 type_mask\ngeometry_msgs/Point position\n"
        "geometry_msgs/Vector3 velocity\ngeometry_msgs/Vector3 acceleration_or_force\nfloat32 yaw\nfloat32 yaw_rate",
        ("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME), ("geometry_msgs/Point", VECTOR3), ("geometry_msgs/Vector3", VECTOR3),
    ),
    "mavros_msgs/msg/DebugValue": _msgdef(
        "std_msgs/Header header\nint32 index\nstring name\nfloat32 value_float\nint32 value_int\nfloat32[] data\nuint8 type",
        ("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME),
    ),
}  # fmt: skip


def signals(t0: float = 100.0, duration: float = 30.0, rate: float = 50.0) -> dict:
    """A smooth NED flight: velocities, setpoints, swing angles [rad], attitude (yaw 30 deg, small tilt)."""
    t = t0 + np.arange(0, duration, 1 / rate)
    s = {"time": t}
    s["vn"], s["ve"], s["vd"] = np.sin(0.5 * t), 0.5 * np.cos(0.3 * t), 0.1 * np.sin(0.2 * t)
    s["vn_sp"], s["ve_sp"], s["vd_sp"] = np.sign(np.sin(0.1 * t)), 0 * t + 0.2, 0 * t
    s["an_sp"], s["ae_sp"], s["ad_sp"] = np.cos(0.5 * t), -0.2 * np.sin(0.3 * t), 0.05 * np.cos(t)
    s["swing_n"], s["swing_e"] = 0.1 * np.sin(3 * t), 0.05 * np.cos(3.1 * t)
    s["hover_thrust"] = 0.3 + 0.01 * np.sin(0.05 * t)
    yaw, pitch = np.radians(30) + 0 * t, 0.05 * np.sin(t)
    s["qw"], s["qx"], s["qy"], s["qz"] = np.cos(yaw / 2) * np.cos(pitch / 2), -np.sin(yaw / 2) * np.sin(pitch / 2), np.cos(yaw / 2) * np.sin(pitch / 2), np.sin(yaw / 2) * np.cos(pitch / 2)
    return s


def write_tlog(path, s: dict, wall0: float = 1.7e9, debug_vect: bool = False, drop: tuple | None = None, type_mask: int = 0b110000000111,
               hover_drop: tuple | None = None) -> None:
    """`drop` (start, end) [s]: no message at all then; `hover_drop`: no hover_thr then."""
    from pymavlink.dialects.v20 import common as mav

    link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    out = bytearray()

    def put(t, msg, sender=link):
        out.extend(struct.pack(">Q", int((wall0 + t) * 1e6)))
        out.extend(msg.pack(sender))

    for k, t in enumerate(s["time"]):
        if drop and drop[0] <= t < drop[1]:
            continue
        ms = int(round(t * 1000))
        if k % 25 == 0:
            put(t, mav.MAVLink_heartbeat_message(2, 12, 128 | 1, 6 << 16, 4, 3))
            put(t, mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), gcs)
        put(t, mav.MAVLink_local_position_ned_message(ms, 0, 0, 0, s["vn"][k], s["ve"][k], s["vd"][k]))
        put(t, mav.MAVLink_position_target_local_ned_message(ms, 1, type_mask, 0, 0, 0, s["vn_sp"][k], s["ve_sp"][k], s["vd_sp"][k], s["an_sp"][k], s["ae_sp"][k], s["ad_sp"][k], 0, 0))
        put(t, mav.MAVLink_attitude_quaternion_message(ms, s["qw"][k], s["qx"][k], s["qy"][k], s["qz"][k], 0, 0, 0, [0, 0, 0, 0]))
        if debug_vect:
            put(t, mav.MAVLink_debug_vect_message(b"swing", int(round(t * 1e6)), s["swing_n"][k], s["swing_e"][k], 0))
        else:
            put(t, mav.MAVLink_named_value_float_message(ms, b"swing_n", s["swing_n"][k]))
            put(t, mav.MAVLink_named_value_float_message(ms, b"swing_e", s["swing_e"][k]))
        if not (hover_drop and hover_drop[0] <= t < hover_drop[1]):
            put(t, mav.MAVLink_named_value_float_message(ms, b"hover_thr", s["hover_thrust"][k]))
        put(t, mav.MAVLink_position_target_local_ned_message(ms, 1, 0xFFF, 0, 0, 0, 9, 9, 9, 9, 9, 9, 0, 0))  # all ignored: skipped
    with open(path, "wb") as fh:
        fh.write(out)


def write_mcap(path, s: dict, chunk_size: int = 1024 * 1024, truth: dict | None = None) -> None:
    from mcap_ros2.writer import Writer

    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=chunk_size)
        schema = {name: w.register_msgdef(name, text) for name, text in MSGDEFS.items()}
        sqrt_half = np.sqrt(0.5)
        for k, t in enumerate(s["time"]):
            sec = int(np.floor(t))
            header = {"stamp": {"sec": sec, "nanosec": int(round((t - sec) * 1e9))}, "frame_id": "map"}
            ns = int(round(t * 1e9))
            enu = lambda n, e, d: {"x": float(e), "y": float(n), "z": float(-d)}  # noqa: E731
            w.write_message("/mavros/local_position/velocity_local", schema["geometry_msgs/msg/TwistStamped"],
                            {"header": header, "twist": {"linear": enu(s["vn"][k], s["ve"][k], s["vd"][k]), "angular": enu(0, 0, 0)}}, log_time=ns)
            w.write_message("/mavros/setpoint_raw/target_local", schema["mavros_msgs/msg/PositionTarget"],
                            {"header": header, "coordinate_frame": 1, "type_mask": 0b110000000111, "position": enu(0, 0, 0),
                             "velocity": enu(s["vn_sp"][k], s["ve_sp"][k], s["vd_sp"][k]),
                             "acceleration_or_force": enu(s["an_sp"][k], s["ae_sp"][k], s["ad_sp"][k]), "yaw": 0.0, "yaw_rate": 0.0}, log_time=ns)
            # NED/FRD -> ENU/FLU: q_enu_flu = q_enu_ned * q * q_frd_flu, both constants 180-degree turns
            w_, x_, y_, z_ = s["qw"][k], s["qx"][k], s["qy"][k], s["qz"][k]
            qe = sqrt_half * np.array([w_ + z_, x_ + y_, x_ - y_, w_ - z_])
            w.write_message("/mavros/local_position/pose", schema["geometry_msgs/msg/PoseStamped"],
                            {"header": header, "pose": {"position": enu(0, 0, 0), "orientation": {"w": qe[0], "x": qe[1], "y": qe[2], "z": qe[3]}}}, log_time=ns)
            for name, key in (("swing_n", "swing_n"), ("swing_e", "swing_e"), ("hover_thr", "hover_thrust")):
                w.write_message("/mavros/debug_value/named_value_float", schema["mavros_msgs/msg/DebugValue"],
                                {"header": header, "index": -1, "name": name, "value_float": float(s[key][k]), "value_int": 0, "data": [], "type": 2}, log_time=ns)
        if truth is not None:
            import json

            w.add_metadata("payloadctl_truth", {"json": json.dumps(truth)})
        w.finish()


DATAFLASH_TYPES = {  # name -> (id, struct format, DataFlash format, columns)
    "XKF1": (200, "<QBfff", "QBfff", "TimeUS,C,VN,VE,VD"),
    "PSCN": (201, "<Qff", "Qff", "TimeUS,TVN,TAN"),
    "PSCE": (202, "<Qff", "Qff", "TimeUS,TVE,TAE"),
    "PSCD": (203, "<Qff", "Qff", "TimeUS,TVD,TAD"),
    "XKQ": (204, "<QBffff", "QBffff", "TimeUS,C,Q1,Q2,Q3,Q4"),
    "NVF": (205, "<Q16sf", "QNf", "TimeUS,Name,Value"),
    "CTUN": (206, "<Qf", "Qf", "TimeUS,ThH"),
}


def write_dataflash(path, s: dict) -> None:
    """An ArduPilot DataFlash log of the signals: FMT records, then the messages the reader maps."""
    out = bytearray()
    for name, (mid, sfmt, dfmt, cols) in DATAFLASH_TYPES.items():
        length = 3 + struct.calcsize(sfmt)
        out += b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", mid, length, name.encode(), dfmt.encode(), cols.encode())
    for k, t in enumerate(s["time"]):
        us = int(round(t * 1e6))
        rows = [
            ("XKF1", (us, 0, s["vn"][k], s["ve"][k], s["vd"][k])),
            ("XKF1", (us, 1, 9.0, 9.0, 9.0)),  # a second EKF core, not the one mapped
            ("PSCN", (us, s["vn_sp"][k], s["an_sp"][k])),
            ("PSCE", (us, s["ve_sp"][k], s["ae_sp"][k])),
            ("PSCD", (us, s["vd_sp"][k], s["ad_sp"][k])),
            ("XKQ", (us, 0, s["qw"][k], s["qx"][k], s["qy"][k], s["qz"][k])),
            ("NVF", (us, b"swing_n", s["swing_n"][k])),
            ("NVF", (us, b"swing_e", s["swing_e"][k])),
            ("CTUN", (us, s["hover_thrust"][k])),
        ]
        for name, values in rows:
            mid, sfmt, _, _ = DATAFLASH_TYPES[name]
            out += b"\xa3\x95" + bytes([mid]) + struct.pack(sfmt, *values)
    with open(path, "wb") as fh:
        fh.write(out)


def write_px4_v114_ulog(path, s: dict) -> None:
    """A PX4 v1.14-style ULog (trajectory_setpoint velocity[3]/acceleration[3], no
    vehicle_local_position_setpoint; vehicle_local_position logged twice, instance 1 bogus),
    written with the simulator's ULog writer, then instance 1's subscription given multi_id 1."""
    from payloadctl.logs.ulog_writer import ULogWriter, Topic

    position = Topic("vehicle_local_position", (("uint64_t", 0, "timestamp"), ("float", 0, "vx"), ("float", 0, "vy"), ("float", 0, "vz")))
    trajectory = Topic("trajectory_setpoint", (("uint64_t", 0, "timestamp"), ("float", 3, "position"), ("float", 3, "velocity"), ("float", 3, "acceleration"), ("float", 0, "yaw")))
    attitude = Topic("vehicle_attitude", (("uint64_t", 0, "timestamp"), ("float", 4, "q")))
    stamps = np.round(s["time"] * 1e6).astype(np.uint64)
    pos, bogus, traj, att = position.empty(len(stamps)), position.empty(len(stamps)), trajectory.empty(len(stamps)), attitude.empty(len(stamps))
    for rec in (pos, bogus, traj, att):
        rec["timestamp"] = stamps
    pos["vx"], pos["vy"], pos["vz"] = s["vn"], s["ve"], s["vd"]
    bogus["vx"] = bogus["vy"] = bogus["vz"] = 99.0
    traj["position"] = np.nan
    traj["velocity"] = np.stack([s["vn_sp"], s["ve_sp"], s["vd_sp"]], 1)
    traj["acceleration"] = np.stack([s["an_sp"], s["ae_sp"], s["ad_sp"]], 1)
    att["q"] = np.stack([s["qw"], s["qx"], s["qy"], s["qz"]], 1)
    with open(path, "wb") as fh:
        w = ULogWriter(fh, int(stamps[0]) - 1_000_000)
        for topic in (position, trajectory, attitude):
            w.add_format(topic)
        w.add_info("ver_sw_release", 0x010E00FF, "uint32_t")  # v1.14.0 release
        w.write_data([(position, pos), (trajectory, traj), (attitude, att), (position, bogus)])
    data = bytearray(open(path, "rb").read())
    second = b"A\x00" + struct.pack("<H", 3) + b"vehicle_local_position"
    at = data.index(second)
    data[at + 1] = 1  # multi_id 1
    open(path, "wb").write(bytes(data))
