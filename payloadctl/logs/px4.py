"""PX4 topics to signals, shared by the ULog reader and the ulog2csv-folder reader.

Fields are selected by name. Layouts: vehicle_local_position_setpoint (vx, vy, vz,
acceleration[3]) up to PX4 v1.13 and still published later; trajectory_setpoint
(velocity[3], acceleration[3]) where the former is absent.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from ..errors import DataError, SettingError
from ..profile import Profile
from .raw import GROUPS, JOYSTICK, RawLog, Signal
from .segment import bridge, height_condition

Topic = Mapping[str, np.ndarray]  # field name -> array, including "timestamp" [us]

#: group -> candidate (topic, fields) layouts, first found wins
LAYOUTS: dict[str, list[tuple[str, tuple[str, ...]]]] = {
    "velocity": [("vehicle_local_position", ("vx", "vy", "vz"))],
    "velocity_sp": [
        ("vehicle_local_position_setpoint", ("vx", "vy", "vz")),
        ("trajectory_setpoint", ("velocity[0]", "velocity[1]", "velocity[2]")),
    ],
    "accel_sp": [
        ("vehicle_local_position_setpoint", ("acceleration[0]", "acceleration[1]", "acceleration[2]")),
        ("trajectory_setpoint", ("acceleration[0]", "acceleration[1]", "acceleration[2]")),
    ],
    "attitude": [("vehicle_attitude", ("q[0]", "q[1]", "q[2]", "q[3]"))],
    "hover_thrust": [("hover_thrust_estimate", ("hover_thrust",))],
    "battery": [("battery_status", ("voltage_filtered_v",)), ("battery_status", ("voltage_v",))],
}
STATUS_TOPICS = ("vehicle_status", "vehicle_land_detected")
ARMED = 2  # vehicle_status.arming_state ARMING_STATE_ARMED
VELOCITY_NAV_STATES = (2, 14)  # POSCTL, OFFBOARD
BRIDGE_S = 10.0  # [s] interruptions of the setpoint pattern / estimator validity still counted as flying


def topics_needed(groups, profile: Profile | None, segment: bool) -> list[str]:
    """The topic names to load for `groups` (pyulog's message_name_filter_list)."""
    names = {topic for g in groups if g in LAYOUTS for topic, _ in LAYOUTS[g]}
    if "swing" in groups and not no_sensor(profile):
        names.add(profile.swing_source if profile else "adc_report")
        if profile is None or profile.compose_with_attitude:
            names.add("vehicle_attitude")
    if segment:
        names.update(STATUS_TOPICS)
        names.update({"vehicle_local_position", "vehicle_local_position_setpoint", "hover_thrust_estimate"})
    return sorted(names)


def no_sensor(profile: Profile | None) -> bool:
    """The profile's vehicle has no swing sensor ([swing_sensor] source = "none")."""
    return profile is not None and profile.swing_source == "none"


def _time(topic: Topic) -> np.ndarray:
    return np.asarray(topic["timestamp"], dtype=np.float64) * 1e-6


def _joystick(topic: Topic, name: str, profile: Profile) -> Signal:
    """The calibrated joystick angles [rad] about body y and x from adc_report-like channels."""
    slots = sorted(int(k[len("channel_id["):-1]) for k in topic if k.startswith("channel_id["))
    if not slots:
        raise DataError(f"topic {name} has no channel_id[] field")
    ids = np.stack([np.asarray(topic[f"channel_id[{i}]"]) for i in slots], 1)
    raw = np.stack([np.asarray(topic[f"raw_data[{i}]"], dtype=np.float64) for i in slots], 1)
    t = _time(topic)
    columns, keep = [], np.ones(len(t), bool)
    for axis, cal in (("about_y", profile.about_y), ("about_x", profile.about_x)):
        if cal is None:
            raise DataError(f"profile has no [swing_sensor.{axis}] calibration for {name}")
        hit = ids == cal.channel_id
        present = hit.any(1)
        if not present.any():
            raise DataError(f"{name} never reports channel_id {cal.channel_id} (swing_sensor.{axis})")
        keep &= present
        counts = raw[np.arange(len(t)), np.argmax(hit, 1)]
        columns.append(np.radians(cal.scale_deg * counts + cal.offset_deg) - cal.offset_rad)
    values = np.stack(columns, 1)[keep]
    return Signal(t[keep], values, JOYSTICK, f"{name}.raw_data[channel_id {profile.about_y.channel_id}, {profile.about_x.channel_id}]")


def extract(topics: Mapping[str, Topic], raw: RawLog, groups, profile: Profile | None, segment: bool) -> None:
    """Fill `raw.signals`, `raw.sources` and `raw.conditions` from PX4 topics."""
    for group in groups:
        for name, fields in LAYOUTS.get(group, []):
            topic = topics.get(name)
            if topic is not None and all(f in topic for f in fields):
                values = np.stack([np.asarray(topic[f], dtype=np.float64) for f in fields], 1)
                raw.signals[group] = Signal(_time(topic), values, GROUPS[group], f"{name}.{','.join(fields)}")
                raw.sources[group] = raw.signals[group].source
                break
        else:
            if group in LAYOUTS:
                raw.expected[group] = " or ".join(f"{name}.{','.join(fields)}" for name, fields in LAYOUTS[group])
    if "swing" in groups and not no_sensor(profile):
        source = profile.swing_source if profile else "adc_report"
        if source not in topics:
            raw.expected["swing"] = f"{source} (profile swing_sensor.source)"
        else:
            if profile is None:
                raise SettingError(f"the swing angles come from {source}, whose calibration needs a vehicle profile",
                                   setting="profile")
            raw.signals["joystick"] = _joystick(topics[source], source, profile)
            raw.sources["swing"] = raw.signals["joystick"].source + (
                " composed with vehicle_attitude.q" if profile.compose_with_attitude else ""
            )
            if profile.compose_with_attitude and "vehicle_attitude" in topics:
                att = topics["vehicle_attitude"]
                raw.signals.setdefault(
                    "attitude",
                    Signal(_time(att), np.stack([att[f"q[{i}]"] for i in range(4)], 1), ("qw", "qx", "qy", "qz"), "vehicle_attitude.q"),
                )
    if segment:
        raw.conditions = flying_conditions(topics)
        raw.height = height(topics)


def height(topics: Mapping[str, Topic]) -> Signal | None:
    """vehicle_local_position z (NED [m]), for the take-off, landing and slack-cable trims."""
    position = topics.get("vehicle_local_position")
    if position is None or "z" not in position:
        return None
    return Signal(_time(position), np.asarray(position["z"], dtype=np.float64)[:, None], ("z",), "vehicle_local_position.z")


def flying_conditions(topics: Mapping[str, Topic]) -> list[Signal]:
    """Boolean signals whose conjunction marks 'airborne': armed and in the air (the land
    detector, else the height above the ground level), in any flight mode (climbs and descents
    between position steps are flight); where neither says, armed under velocity/offboard control."""
    conds = []
    status, land = topics.get("vehicle_status"), topics.get("vehicle_land_detected")
    z = height(topics)
    in_air = None
    if land is not None and "landed" in land:
        in_air = Signal(_time(land), np.asarray(land["landed"]) == 0, ("ok",), "vehicle_land_detected in air")
    elif z is not None:
        in_air = height_condition(z)
    if status is not None and "arming_state" in status:
        ok = np.asarray(status["arming_state"]) == ARMED
        what = "vehicle_status armed"
        if in_air is None and "nav_state" in status:
            ok &= np.isin(np.asarray(status["nav_state"]), VELOCITY_NAV_STATES)
            what += ", nav_state POSCTL/OFFBOARD"
        conds.append(Signal(_time(status), ok, ("ok",), what))
    if in_air is not None:
        conds.append(in_air)
    if conds:
        return conds
    sp = topics.get("vehicle_local_position_setpoint")
    if sp is not None and all(k in sp for k in ("x", "vx")):
        t = _time(sp)
        free = bridge(t, np.isnan(np.asarray(sp["x"], float)), BRIDGE_S)
        conds.append(Signal(t, free & np.isfinite(np.asarray(sp["vx"], float)), ("ok",), "vehicle_local_position_setpoint x NaN, vx finite"))
    hte = topics.get("hover_thrust_estimate")
    if hte is not None and "valid" in hte:
        t = _time(hte)
        conds.append(Signal(t, bridge(t, np.asarray(hte["valid"]) != 0, BRIDGE_S), ("ok",), "hover_thrust_estimate.valid"))
    return conds
