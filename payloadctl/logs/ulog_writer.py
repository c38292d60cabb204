"""A small PX4 ULog writer, from the published ULog file-format specification.

File: a 16-byte header ("ULog", 0x01 0x12 0x35, version 1, start timestamp [us]), then
messages of [uint16 size][uint8 type][payload]. Definitions section: flag bits 'B' (first,
40 bytes, all zero: no appended data, no incompatible features), formats 'F', info 'I',
parameters 'P'; data section: subscriptions 'A', data 'D' (uint16 msg_id then the struct,
little endian, packed, trailing padding not written, as PX4's logger does), logged strings
'L' and sync markers 'S'. Data are written vectorised from numpy structured arrays and
interleaved by timestamp window by window, so large logs stream out with bounded memory.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from ..px4_modes import NAV_STATE, OFFBOARD

MAGIC = b"ULog\x01\x12\x35"
VERSION = 1
SYNC_MAGIC = bytes([0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12])

#: ULog type name -> numpy little-endian dtype
TYPES = {
    "int8_t": "i1", "uint8_t": "u1", "int16_t": "<i2", "uint16_t": "<u2", "int32_t": "<i4",
    "uint32_t": "<u4", "int64_t": "<i8", "uint64_t": "<u8", "float": "<f4", "double": "<f8",
    "bool": "u1", "char": "S1",
}


@dataclass(frozen=True)
class Topic:
    """A uORB message format: name and fields (type, array length or 0, field name)."""

    name: str
    fields: tuple[tuple[str, int, str], ...]

    def format_string(self) -> str:
        parts = [f"{t}[{n}] {f}" if n else f"{t} {f}" for t, n, f in self.fields]
        return f"{self.name}:" + "".join(p + ";" for p in parts)

    def dtype(self, logged: bool = True) -> np.dtype:
        """Packed numpy dtype; `logged` drops the trailing padding PX4 does not write."""
        fields = list(self.fields)
        while logged and fields and fields[-1][2].startswith("_padding"):
            fields.pop()
        return np.dtype([(f, TYPES[t], (n,)) if n else (f, TYPES[t]) for t, n, f in fields])

    def empty(self, n: int) -> np.ndarray:
        """n zeroed records to fill in."""
        return np.zeros(n, dtype=self.dtype())


def _message(kind: bytes, payload: bytes) -> bytes:
    if len(payload) > 0xFFFF:
        raise ValueError(f"ULog message too long ({len(payload)} bytes)")
    return struct.pack("<HB", len(payload), kind[0]) + payload


def _key_value(type_name: str, key: str, value) -> bytes:
    if type_name == "char":
        raw = value.encode()
        name = f"char[{len(raw)}] {key}".encode()
        return bytes([len(name)]) + name + raw
    name = f"{type_name} {key}".encode()
    return bytes([len(name)]) + name + np.array(value, dtype=TYPES[type_name]).tobytes()


class ULogWriter:
    """Write a ULog to an open binary file: definitions first, then `write_data` once."""

    def __init__(self, fh, start_timestamp_us: int):
        self.fh = fh
        self._topics: list[Topic] = []
        self._started = False
        fh.write(MAGIC + bytes([VERSION]) + struct.pack("<Q", int(start_timestamp_us)))
        fh.write(_message(b"B", bytes(16) + struct.pack("<QQQ", 0, 0, 0)))

    def add_format(self, topic: Topic) -> None:
        self._definitions()
        self.fh.write(_message(b"F", topic.format_string().encode()))

    def add_info(self, key: str, value, type_name: str = "char") -> None:
        """Info message: a string (type 'char') or a scalar of the given ULog type."""
        self._definitions()
        self.fh.write(_message(b"I", _key_value(type_name, key, value)))

    def add_parameter(self, name: str, value) -> None:
        """Parameter: int -> int32_t, float -> float."""
        self._definitions()
        kind = "int32_t" if isinstance(value, (int, np.integer)) and not isinstance(value, bool) else "float"
        self.fh.write(_message(b"P", _key_value(kind, name, value)))

    def _definitions(self) -> None:
        if self._started:
            raise ValueError("ULog definitions must come before the data section")

    def write_data(self, streams: list[tuple[Topic, np.ndarray]], log: list[tuple[int, int, str]] = (), window_us: int = 10_000_000) -> None:
        """Subscribe each (topic, records) with multi_id 0 and write all records, merged in
        timestamp order (ties in stream order), one window of `window_us` at a time; `log`
        holds (timestamp_us, level, text) messages. A sync marker opens every window."""
        self._started = True
        for msg_id, (topic, _) in enumerate(streams):
            self.fh.write(_message(b"A", struct.pack("<BH", 0, msg_id) + topic.name.encode()))
        records = []
        for msg_id, (topic, data) in enumerate(streams):
            data = np.ascontiguousarray(data, dtype=topic.dtype())
            head = np.zeros(len(data), dtype=np.dtype([("size", "<u2"), ("type", "u1"), ("msg_id", "<u2")]))
            head["size"] = 2 + topic.dtype().itemsize
            head["type"] = ord("D")
            head["msg_id"] = msg_id
            rec = np.empty((len(data), 5 + topic.dtype().itemsize), dtype=np.uint8)
            rec[:, :5] = head.view(np.uint8).reshape(len(data), 5)
            rec[:, 5:] = data.view(np.uint8).reshape(len(data), -1)
            records.append((data["timestamp"].astype(np.int64), rec))
        log = sorted(log)
        ends = [int(t[-1]) for t, _ in records if len(t)] + [t for t, _, _ in log]
        if not ends:
            return
        starts = [int(t[0]) for t, _ in records if len(t)] + [t for t, _, _ in log]
        lo, last = min(starts), max(ends)
        edge = lo
        while edge <= last:
            hi = edge + window_us
            self.fh.write(_message(b"S", SYNC_MAGIC))
            for t, level, text in log:
                if edge <= t < hi:
                    self.fh.write(_message(b"L", struct.pack("<BQ", level, t) + text.encode()))
            self._write_window(records, edge, hi)
            edge = hi

    def _write_window(self, records, lo: int, hi: int) -> None:
        times, owner, rows = [], [], []
        for i, (t, rec) in enumerate(records):
            a, b = np.searchsorted(t, [lo, hi], side="left")
            times.append(t[a:b])
            owner.append(np.full(b - a, i))
            rows.append(rec[a:b])
        t_all, o_all = np.concatenate(times), np.concatenate(owner)
        if not len(t_all):
            return
        order = np.lexsort((o_all, t_all))
        sizes = np.array([rec.shape[1] for _, rec in records])[o_all[order]]
        start = np.empty(len(order), dtype=np.int64)
        start[0] = 0
        np.cumsum(sizes[:-1], out=start[1:])
        position = np.empty(len(order), dtype=np.int64)
        position[order] = start
        buf = np.empty(int(sizes.sum()), dtype=np.uint8)
        first = 0
        for i, r in enumerate(rows):
            k = len(r)
            if k:
                pos = position[first:first + k]
                buf[pos[:, None] + np.arange(r.shape[1])] = r
            first += k
        self.fh.write(buf.tobytes())


# ---- the PX4 v1.11 topics the simulator writes (formats as in the real Honeybee logs) ----

def _fields(spec: str) -> tuple[tuple[str, int, str], ...]:
    out = []
    for item in spec.split(";"):
        if item.strip():
            t, name = item.split()
            n = 0
            if "[" in t:
                t, n = t[:-1].split("[")
            out.append((t, int(n), name))
    return tuple(out)


VEHICLE_LOCAL_POSITION = Topic("vehicle_local_position", _fields(
    "uint64_t timestamp;uint64_t ref_timestamp;double ref_lat;double ref_lon;float x;float y;float z;"
    "float[2] delta_xy;float delta_z;float vx;float vy;float vz;float z_deriv;float[2] delta_vxy;float delta_vz;"
    "float ax;float ay;float az;float heading;float delta_heading;float ref_alt;float dist_bottom;float eph;float epv;"
    "float evh;float evv;float vxy_max;float vz_max;float hagl_min;float hagl_max;bool xy_valid;bool z_valid;"
    "bool v_xy_valid;bool v_z_valid;uint8_t xy_reset_counter;uint8_t z_reset_counter;uint8_t vxy_reset_counter;"
    "uint8_t vz_reset_counter;uint8_t heading_reset_counter;bool xy_global;bool z_global;bool dist_bottom_valid;"
    "uint8_t[4] _padding0"))
VEHICLE_LOCAL_POSITION_SETPOINT = Topic("vehicle_local_position_setpoint", _fields(
    "uint64_t timestamp;float x;float y;float z;float yaw;float yawspeed;float vx;float vy;float vz;"
    "float[3] acceleration;float[3] jerk;float[3] thrust;uint8_t[4] _padding0"))
VEHICLE_ATTITUDE = Topic("vehicle_attitude", _fields(
    "uint64_t timestamp;float[4] q;float[4] delta_q_reset;uint8_t quat_reset_counter;uint8_t[7] _padding0"))
ADC_REPORT = Topic("adc_report", _fields(
    "uint64_t timestamp;uint32_t device_id;int32_t[12] raw_data;uint32_t resolution;float v_ref;"
    "int16_t[12] channel_id;uint8_t[4] _padding0"))
HOVER_THRUST_ESTIMATE = Topic("hover_thrust_estimate", _fields(
    "uint64_t timestamp;uint64_t timestamp_sample;float hover_thrust;float hover_thrust_var;float accel_innov;"
    "float accel_innov_var;float accel_innov_test_ratio;float accel_noise_var;bool valid;uint8_t[7] _padding0"))
#: PX4 v1.11 vehicle_status (fields ordered by size, as PX4's message generator does)
VEHICLE_STATUS = Topic("vehicle_status", _fields(
    "uint64_t timestamp;uint64_t nav_state_timestamp;uint32_t onboard_control_sensors_present;"
    "uint32_t onboard_control_sensors_enabled;uint32_t onboard_control_sensors_health;uint8_t nav_state;"
    "uint8_t arming_state;uint8_t hil_state;bool failsafe;uint8_t system_type;uint8_t system_id;"
    "uint8_t component_id;uint8_t vehicle_type;bool is_vtol;bool is_vtol_tailsitter;bool vtol_fw_permanent_stab;"
    "bool in_transition_mode;bool in_transition_to_fw;bool rc_signal_lost;uint8_t rc_input_mode;"
    "bool data_link_lost;uint8_t data_link_lost_counter;bool high_latency_data_link_lost;bool engine_failure;"
    "bool mission_failure;uint8_t failure_detector_status;uint8_t latest_arming_reason;"
    "uint8_t latest_disarming_reason;uint8_t[3] _padding0"))
#: the fields of PX4 v1.11 battery_status the readers use (a subset: PX4 logs more)
BATTERY_STATUS = Topic("battery_status", _fields(
    "uint64_t timestamp;float voltage_v;float voltage_filtered_v;float current_a;float current_filtered_a;"
    "float discharged_mah;float remaining;float scale;int32_t cell_count;bool connected;uint8_t warning;"
    "uint8_t[6] _padding0"))
TOPICS = (VEHICLE_LOCAL_POSITION, VEHICLE_LOCAL_POSITION_SETPOINT, VEHICLE_ATTITUDE, ADC_REPORT,
          HOVER_THRUST_ESTIMATE, VEHICLE_STATUS)  # written for every flight; BATTERY_STATUS with a battery

#: adc_report channel ids and the other channels' readings, as on the Honeybee
ADC_CHANNELS = (0, 1, 2, 3, 4, 8, 10, 11, 12, 13, 14, 16)
ADC_IDLE = (1049, 8, 715, 592, 1531, 1391, 3256, 2068, 4039, 3149, 2182, 1698)
ARMING_STATE_ARMED = 2
REF_LAT, REF_LON, REF_ALT = -33.9281, 18.8656, 120.0  # Stellenbosch


def sim_streams(result, profile, max_rate_hz: float | None = None) -> list[tuple[Topic, np.ndarray]]:
    """The simulated flight as PX4 topics (structured arrays), each at its logger rate."""
    from .simulated import ULOG_RATES, joystick_counts, sample_index, timestamps_us

    log, raw = result.log, result.raw
    nan = np.float32(np.nan)
    out = []

    i = sample_index(result, ULOG_RATES["vehicle_local_position"], max_rate_hz)
    r = VEHICLE_LOCAL_POSITION.empty(len(i))
    r["timestamp"] = timestamps_us(result, i)
    r["ref_timestamp"] = r["timestamp"][0]
    r["ref_lat"], r["ref_lon"], r["ref_alt"] = REF_LAT, REF_LON, REF_ALT
    pos, acc = raw["position"][i], raw["acceleration"][i]
    for k, (p, v, a) in enumerate((("x", "vx", "ax"), ("y", "vy", "ay"), ("z", "vz", "az"))):
        r[p], r[a] = pos[:, k], acc[:, k]
    r["vx"], r["vy"], r["vz"], r["z_deriv"] = log["vn"][i], log["ve"][i], log["vd"][i], log["vd"][i]
    r["dist_bottom"] = -pos[:, 2]
    r["eph"], r["epv"], r["evh"], r["evv"] = 0.4, 0.6, 0.08, 0.1
    r["vxy_max"], r["vz_max"], r["hagl_min"], r["hagl_max"] = np.inf, np.inf, np.inf, np.inf
    for flag in ("xy_valid", "z_valid", "v_xy_valid", "v_z_valid", "xy_global", "z_global", "dist_bottom_valid"):
        r[flag] = 1
    out.append((VEHICLE_LOCAL_POSITION, r))

    i = sample_index(result, ULOG_RATES["vehicle_local_position_setpoint"], max_rate_hz)
    r = VEHICLE_LOCAL_POSITION_SETPOINT.empty(len(i))
    r["timestamp"] = timestamps_us(result, i)
    r["x"] = r["y"] = r["z"] = r["yawspeed"] = nan
    r["jerk"] = nan
    r["vx"], r["vy"], r["vz"] = log["vn_sp"][i], log["ve_sp"][i], log["vd_sp"][i]
    r["acceleration"] = np.stack([log["an_sp"][i], log["ae_sp"][i], log["ad_sp"][i]], axis=1)
    r["thrust"] = raw["thrust_sp_normalised"][i]
    out.append((VEHICLE_LOCAL_POSITION_SETPOINT, r))

    i = sample_index(result, ULOG_RATES["vehicle_attitude"], max_rate_hz)
    r = VEHICLE_ATTITUDE.empty(len(i))
    r["timestamp"] = timestamps_us(result, i)
    r["q"] = np.stack([log["qw"][i], log["qx"][i], log["qy"][i], log["qz"][i]], axis=1)
    out.append((VEHICLE_ATTITUDE, r))

    i = sample_index(result, ULOG_RATES["adc_report"], max_rate_hz)
    r = ADC_REPORT.empty(len(i))
    r["timestamp"] = timestamps_us(result, i)
    r["device_id"] = 0xFFFFFFFF
    r["resolution"], r["v_ref"] = 4096, 3.3
    channels, idle = list(ADC_CHANNELS), list(ADC_IDLE)
    joystick = joystick_counts(result, profile, i)
    for channel in joystick:  # a profile may name channels the Honeybee's slots lack
        if channel not in channels:
            slot = next(k for k, c in enumerate(channels) if c not in joystick)
            channels[slot] = channel
    r["channel_id"] = channels
    r["raw_data"] = idle
    for channel, values in joystick.items():
        r["raw_data"][:, channels.index(channel)] = values
    out.append((ADC_REPORT, r))

    i = sample_index(result, ULOG_RATES["hover_thrust_estimate"], max_rate_hz)
    r = HOVER_THRUST_ESTIMATE.empty(len(i))
    r["timestamp"] = r["timestamp_sample"] = timestamps_us(result, i)
    r["hover_thrust"] = log["hover_thrust"][i]
    r["hover_thrust_var"], r["accel_innov_var"], r["accel_noise_var"] = 1e-5, 0.02, 0.05
    r["valid"] = raw["hover_thrust_valid"][i]
    out.append((HOVER_THRUST_ESTIMATE, r))

    i = sample_index(result, ULOG_RATES["vehicle_status"], max_rate_hz)
    r = VEHICLE_STATUS.empty(len(i))
    r["timestamp"] = timestamps_us(result, i)
    r["nav_state_timestamp"] = r["timestamp"][0]
    r["nav_state"], r["arming_state"], r["system_type"], r["system_id"], r["component_id"] = (
        NAV_STATE[OFFBOARD], ARMING_STATE_ARMED, 2, 1, 1)
    if "custom_mode" in raw:  # a flight over MAVLink (simulate --mavlink): the modes it flew in
        r["nav_state"] = [NAV_STATE[m] for m in raw["custom_mode"][i].tolist()]
    r["vehicle_type"] = 1
    out.append((VEHICLE_STATUS, r))

    if "battery_v" in log:  # a simulated battery (simulate --battery)
        i = sample_index(result, ULOG_RATES["battery_status"], max_rate_hz)
        r = BATTERY_STATUS.empty(len(i))
        r["timestamp"] = timestamps_us(result, i)
        r["voltage_v"] = r["voltage_filtered_v"] = log["battery_v"][i]
        r["current_a"] = r["current_filtered_a"] = raw["battery_current_a"][i]
        dt = 1.0 / float(result.truth["params"]["rate_hz"])
        r["discharged_mah"] = np.cumsum(raw["battery_current_a"])[i] * dt / 3.6
        r["remaining"], r["scale"], r["cell_count"], r["connected"] = -1.0, -1.0, 4, 1
        out.append((BATTERY_STATUS, r))
    return out


def write_sim_ulog(fh, result, profile, max_rate_hz: float | None = None) -> None:
    """Write a simulated flight as a PX4 ULog to the open binary file `fh`."""
    from .. import __version__
    from ..errors import SettingError
    from .simulated import truth_json

    streams = sim_streams(result, profile, max_rate_hz)
    start = int(min(int(r["timestamp"][0]) for _, r in streams))
    w = ULogWriter(fh, start)
    for topic, _ in streams:
        w.add_format(topic)
    w.add_info("sys_name", "PX4")
    w.add_info("ver_hw", "PAYLOADCTL_SIM")
    w.add_info("ver_sw", f"payloadctl-{__version__}")
    w.add_info("ver_sw_release", 0x010B00FF, "uint32_t")  # v1.11.0 release (major, minor, patch, type)
    w.add_info("sys_os_name", "payloadctl")
    w.add_info("sys_toolchain", "payloadctl simulate")
    w.add_info("ver_data_format", 1, "uint32_t")
    w.add_info("time_ref_utc", 0, "int32_t")
    truth = truth_json(result)
    if len(truth) > 65000:
        raise SettingError(f"ground truth ({len(truth)} bytes, {len(result.truth['schedule']['time_s'])} steps) "
                         "exceeds a ULog info message (64 kB): simulate a shorter flight")
    w.add_info("payloadctl_truth", truth)
    params = result.truth["params"]
    gains = params["gains"]
    for name, value in sorted({
        "THR_MDL_FAC": 0.0,
        "MPC_THR_HOVER": float(result.truth["hover_thrust_noload"]),
        "MPC_USE_HTE": 1,
        "MPC_XY_VEL_P_ACC": gains["p_xy"], "MPC_XY_VEL_I_ACC": gains["i_xy"], "MPC_XY_VEL_D_ACC": gains["d_xy"],
        "MPC_Z_VEL_P_ACC": gains["p_z"], "MPC_Z_VEL_I_ACC": gains["i_z"], "MPC_Z_VEL_D_ACC": gains["d_z"],
        "MPC_ACC_UP_MAX": gains["acc_up_max"], "MPC_ACC_DOWN_MAX": gains["acc_down_max"],
        "MPC_VELD_LP": gains["veld_lp_hz"],
    }.items()):
        w.add_parameter(name, value)
    seed = result.truth["seed"]
    w.write_data(streams, log=[(start, ord("6"), f"[payloadctl] simulated flight, seed {seed}")])
