"""MAVLink telemetry log (.tlog) writer, with pymavlink's MAVLink 2 message classes.

A tlog is a sequence of [uint64 big-endian unix time in microseconds][one MAVLink frame].
The unix time is a fixed epoch plus the autopilot clock (no wall clock: deterministic);
time_boot_ms inside the messages is the autopilot clock. Frames come from system 1,
component 1 (the autopilot), sequence numbers counting up.
"""

from __future__ import annotations

import math
import struct

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from ..px4_modes import BASE_MODE as VEHICLE_BASE_MODE, OFFBOARD

#: unix time [s] the autopilot clock's zero is mapped to in tlog timestamps (2021-08-20 09:00 UTC)
EPOCH_S = 1_629_450_000
#: POSITION_TARGET_LOCAL_NED type_mask: position and yaw rate ignored; velocity, acceleration, yaw used
TYPE_MASK = 1 | 2 | 4 | 2048
BASE_MODE = 1 | 8 | 16 | 128  # custom mode enabled, guided, stabilize, safety armed
MAV_LANDED_STATE_IN_AIR = 2
BATTERY_RATE = 5.0  # SYS_STATUS rate [Hz]


class TlogWriter:
    """Append MAVLink messages with their tlog timestamps to an open binary file."""

    def __init__(self, fh):
        self.fh = fh
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)

    def write(self, time_s: float, message) -> None:
        frame = message.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.fh.write(struct.pack(">Q", int(round((EPOCH_S + time_s) * 1e6))) + frame)


def write_sim_tlog(fh, result, max_rate_hz: float | None = None) -> None:
    """Write a simulated flight as a tlog: HEARTBEAT (OFFBOARD, or the modes a MAVLink flight
    flew in) and EXTENDED_SYS_STATE at 1 Hz;
    LOCAL_POSITION_NED, POSITION_TARGET_LOCAL_NED, ATTITUDE_QUATERNION and NAMED_VALUE_FLOAT
    swing_n, swing_e [rad], hover_thr [1] at the telemetry rate; SYS_STATUS (battery voltage
    and current) at 5 Hz where the simulation has a battery."""
    from .simulated import TELEMETRY_RATE, sample_index

    log, raw = result.log, result.raw
    w = TlogWriter(fh)
    fast = set(sample_index(result, TELEMETRY_RATE, max_rate_hz).tolist())
    slow = set(sample_index(result, 1.0).tolist())
    battery = set(sample_index(result, BATTERY_RATE, max_rate_hz).tolist()) if "battery_v" in log else set()
    time = log["time"]
    pos = raw["position"]
    cols = {k: np.asarray(log[k], dtype=float).tolist() for k in log}
    for i in sorted(fast | slow | battery):
        t = float(time[i])
        ms = int(round(t * 1e3))
        if i in slow:
            mode, base = OFFBOARD, BASE_MODE
            if "custom_mode" in raw:  # a flight over MAVLink (simulate --mavlink): the modes it flew in
                mode = int(raw["custom_mode"][i])
                base = VEHICLE_BASE_MODE[mode]
            w.write(t, mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, mode, mavlink.MAV_STATE_ACTIVE, 3))
            w.write(t, mavlink.MAVLink_extended_sys_state_message(0, MAV_LANDED_STATE_IN_AIR))
        if i in battery:
            w.write(t, mavlink.MAVLink_sys_status_message(
                0, 0, 0, 0, int(round(cols["battery_v"][i] * 1e3)), int(round(raw["battery_current_a"][i] * 100)), -1,
                0, 0, 0, 0, 0, 0))
        if i not in fast:
            continue
        w.write(t, mavlink.MAVLink_local_position_ned_message(
            ms, pos[i, 0], pos[i, 1], pos[i, 2], cols["vn"][i], cols["ve"][i], cols["vd"][i]))
        w.write(t, mavlink.MAVLink_position_target_local_ned_message(
            ms, mavlink.MAV_FRAME_LOCAL_NED, TYPE_MASK, math.nan, math.nan, math.nan,
            cols["vn_sp"][i], cols["ve_sp"][i], cols["vd_sp"][i], cols["an_sp"][i], cols["ae_sp"][i], cols["ad_sp"][i], 0.0, 0.0))
        w.write(t, mavlink.MAVLink_attitude_quaternion_message(
            ms, cols["qw"][i], cols["qx"][i], cols["qy"][i], cols["qz"][i], 0.0, 0.0, 0.0))
        for name, key in ((b"swing_n", "swing_n"), (b"swing_e", "swing_e"), (b"hover_thr", "hover_thrust")):
            w.write(t, mavlink.MAVLink_named_value_float_message(ms, name, cols[key][i]))
