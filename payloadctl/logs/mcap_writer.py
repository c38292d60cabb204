"""ROS 2 MCAP writer (mcap + mcap-ros2-support, cdr encoding) with mavros's topics.

mavros republishes PX4 in ROS conventions: positions and velocities in ENU (x east, y north,
z up), orientation of base_link (FLU) in ENU; header.stamp is the autopilot clock. The swing
angles and hover thrust travel as mavros_msgs/DebugValue NAMED_VALUE_FLOAT records (swing in
the NED convention of the flight table, rad). Schemas are the ROS 2 .msg definitions in the
concatenated form rosbag2 writes (dependencies after lines of '=').
"""

from __future__ import annotations

import numpy as np
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer

SEPARATOR = "=" * 80 + "\n"
TIME = "int32 sec\nuint32 nanosec\n"
HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
VECTOR3 = "float64 x\nfloat64 y\nfloat64 z\n"
POINT = VECTOR3
QUATERNION = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
TWIST = "Vector3 linear\nVector3 angular\n"
POSE = "Point position\nQuaternion orientation\n"


def _msgdef(main: str, *deps: tuple[str, str]) -> str:
    return main + "".join(f"{SEPARATOR}MSG: {name}\n{text}" for name, text in deps)


TWIST_STAMPED = _msgdef(
    "std_msgs/Header header\nTwist twist\n",
    ("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME),
    ("geometry_msgs/Twist", TWIST), ("geometry_msgs/Vector3", VECTOR3),
)
POSE_STAMPED = _msgdef(
    "std_msgs/Header header\nPose pose\n",
    ("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME),
    ("geometry_msgs/Pose", POSE), ("geometry_msgs/Point", POINT), ("geometry_msgs/Quaternion", QUATERNION),
)
POSITION_TARGET = _msgdef(
    "std_msgs/Header header\n"
    "uint8 coordinate_frame\nuint8 FRAME_LOCAL_NED = 1\nuint8 FRAME_LOCAL_OFFSET_NED = 7\n"
    "uint8 FRAME_BODY_NED = 8\nuint8 FRAME_BODY_OFFSET_NED = 9\n"
    "uint16 type_mask\nuint16 IGNORE_PX = 1\nuint16 IGNORE_PY = 2\nuint16 IGNORE_PZ = 4\n"
    "uint16 IGNORE_VX = 8\nuint16 IGNORE_VY = 16\nuint16 IGNORE_VZ = 32\nuint16 IGNORE_AFX = 64\n"
    "uint16 IGNORE_AFY = 128\nuint16 IGNORE_AFZ = 256\nuint16 FORCE = 512\nuint16 IGNORE_YAW = 1024\n"
    "uint16 IGNORE_YAW_RATE = 2048\n"
    "geometry_msgs/Point position\ngeometry_msgs/Vector3 velocity\ngeometry_msgs/Vector3 acceleration_or_force\n"
    "float32 yaw\nfloat32 yaw_rate\n",
    ("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME),
    ("geometry_msgs/Point", POINT), ("geometry_msgs/Vector3", VECTOR3),
)
DEBUG_VALUE = _msgdef(
    "std_msgs/Header header\nint32 index\nint32 array_id\nstring name\nfloat32 value_float\nint32 value_int\n"
    "float32[] data\nuint8 type\nuint8 TYPE_DEBUG = 0\nuint8 TYPE_DEBUG_VECT = 1\nuint8 TYPE_DEBUG_FLOAT_ARRAY = 2\n"
    "uint8 TYPE_NAMED_VALUE_FLOAT = 3\nuint8 TYPE_NAMED_VALUE_INT = 4\n",
    ("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME),
)
BATTERY_STATE = _msgdef(
    "std_msgs/Header header\nfloat32 voltage\nfloat32 temperature\nfloat32 current\nfloat32 charge\nfloat32 capacity\n"
    "float32 design_capacity\nfloat32 percentage\nuint8 power_supply_status\nuint8 power_supply_health\n"
    "uint8 power_supply_technology\nbool present\nfloat32[] cell_voltage\nfloat32[] cell_temperature\n"
    "string location\nstring serial_number\n",
    ("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME),
)
TOPICS = {
    "velocity": ("/mavros/local_position/velocity_local", "geometry_msgs/msg/TwistStamped", TWIST_STAMPED),
    "pose": ("/mavros/local_position/pose", "geometry_msgs/msg/PoseStamped", POSE_STAMPED),
    "target": ("/mavros/setpoint_raw/target_local", "mavros_msgs/msg/PositionTarget", POSITION_TARGET),
    "debug": ("/mavros/debug_value/named_value_float", "mavros_msgs/msg/DebugValue", DEBUG_VALUE),
    "battery": ("/mavros/battery", "sensor_msgs/msg/BatteryState", BATTERY_STATE),
}
BATTERY_EVERY = 10  # one BatteryState per this many telemetry samples (5 Hz)
TYPE_MASK = 1 | 2 | 4 | 2048  # position and yaw rate ignored
NAMED_VALUE_FLOAT = 3
#: NED -> ENU and FRD -> FLU
NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FRD_TO_FLU = np.diag([1.0, -1.0, -1.0])


def enu_orientation(q_ned: np.ndarray) -> np.ndarray:
    """Quaternions (n, 4) [w, x, y, z] of base_link FLU in ENU from PX4's FRD-in-NED ones."""
    from ..geometry import matrix_to_quaternion, quaternion_to_matrix

    R = quaternion_to_matrix(q_ned)
    return matrix_to_quaternion(NED_TO_ENU @ R @ FRD_TO_FLU)


def write_sim_mcap(fh, result, max_rate_hz: float | None = None) -> None:
    """Write a simulated flight as a ROS 2 MCAP (zstd chunks) with the ground truth as the
    metadata record `payloadctl_truth` (key "json")."""
    from .simulated import TELEMETRY_RATE, sample_index, timestamps_us, truth_json

    log, raw = result.log, result.raw
    writer = Writer(fh, compression=CompressionType.ZSTD)
    schemas = {k: writer.register_msgdef(datatype, text) for k, (_, datatype, text) in TOPICS.items()
               if k != "battery" or "battery_v" in log}
    i = sample_index(result, TELEMETRY_RATE, max_rate_hz)
    stamps = timestamps_us(result, i) * 1000
    pos = raw["position"][i]
    q_enu = enu_orientation(np.stack([log[k][i] for k in ("qw", "qx", "qy", "qz")], axis=1))
    c = {k: np.asarray(log[k][i], dtype=float).tolist() for k in log}
    seq = 0
    for j, ns in enumerate(stamps.tolist()):
        header = {"stamp": {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}, "frame_id": "map"}

        def put(key, message):
            nonlocal seq
            writer.write_message(TOPICS[key][0], schemas[key], message, log_time=ns, publish_time=ns, sequence=seq)
            seq += 1

        put("velocity", {"header": header, "twist": {
            "linear": {"x": c["ve"][j], "y": c["vn"][j], "z": -c["vd"][j]}, "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}})
        put("pose", {"header": {**header, "frame_id": "map"}, "pose": {
            "position": {"x": float(pos[j, 1]), "y": float(pos[j, 0]), "z": float(-pos[j, 2])},
            "orientation": {"w": float(q_enu[j, 0]), "x": float(q_enu[j, 1]), "y": float(q_enu[j, 2]), "z": float(q_enu[j, 3])}}})
        put("target", {"header": header, "coordinate_frame": 1, "type_mask": TYPE_MASK,
                       "position": {"x": 0.0, "y": 0.0, "z": 0.0},
                       "velocity": {"x": c["ve_sp"][j], "y": c["vn_sp"][j], "z": -c["vd_sp"][j]},
                       "acceleration_or_force": {"x": c["ae_sp"][j], "y": c["an_sp"][j], "z": -c["ad_sp"][j]},
                       "yaw": float(np.pi / 2), "yaw_rate": 0.0})  # heading north is ENU yaw pi/2
        for name, key in (("swing_n", "swing_n"), ("swing_e", "swing_e"), ("hover_thr", "hover_thrust")):
            put("debug", {"header": header, "index": -1, "array_id": -1, "name": name, "value_float": c[key][j],
                          "value_int": 0, "data": [], "type": NAMED_VALUE_FLOAT})
        if "battery" in schemas and j % BATTERY_EVERY == 0:
            nan = float("nan")
            put("battery", {"header": {**header, "frame_id": ""}, "voltage": c["battery_v"][j], "temperature": nan,
                            "current": -float(raw["battery_current_a"][i[j]]), "charge": nan, "capacity": nan,
                            "design_capacity": nan, "percentage": nan, "power_supply_status": 2,
                            "power_supply_health": 0, "power_supply_technology": 3, "present": True,
                            "cell_voltage": [], "cell_temperature": [], "location": "", "serial_number": ""})
    writer.add_metadata("payloadctl_truth", {"json": truth_json(result)})
    writer.finish()
