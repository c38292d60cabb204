"""Vehicle profile: vehicle mass, payload-angle sensor, thrust model, rigging offset, battery cells, default ts.

`Profile.from_dict` validates a parsed TOML document; file I/O is in `store.profile`.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field

from .battery import MAX_CELLS
from .control.limits import SECTION as LIMITS_SECTION, VehicleLimits
from .errors import DataError

#: the keys of each core table ("" the top level); the other sections are checked by their readers
#: (the log formats' by the log readers, velocity_controller's by cli.shaping.vehicle_gains)
CORE_KEYS = {
    "": ("name", "vehicle_mass_kg", "ts", "swing_sensor", "thrust", "rigging", "battery", "limits"),
    "swing_sensor.": ("source", "compose_with_attitude", "remove_mean", "about_y", "about_x"),
    "swing_sensor.about_y.": ("channel_id", "scale_deg", "offset_deg", "offset_rad"),
    "swing_sensor.about_x.": ("channel_id", "scale_deg", "offset_deg", "offset_rad"),
    "thrust.": ("model", "thr_mdl_fac", "hover_thrust_noload"),
    "rigging.": ("length_offset_m",),
    "battery.": ("cells",),
}
READER_SECTIONS = ("mavlink", "dataflash", "mcap", "csv", "velocity_controller")


def _check_keys(table: dict, where: str, allowed, path) -> None:
    """Refuse an unknown key of a core table, suggesting the nearest known one."""
    for key in table:
        if key not in allowed:
            near = difflib.get_close_matches(key, allowed, n=1, cutoff=0.6)
            hint = f"; did you mean {where}{near[0]}?" if near else f" (known: {', '.join(allowed)})"
            raise DataError(f"profile key {where}{key} is unknown{hint}", path)


@dataclass(frozen=True)
class AxisCalibration:
    """One joystick axis: angle_rad = radians(scale_deg * raw + offset_deg) - offset_rad."""

    channel_id: int
    scale_deg: float
    offset_deg: float
    offset_rad: float = 0.0


@dataclass(frozen=True)
class Profile:
    name: str
    vehicle_mass_kg: float
    ts: float = 0.03
    swing_source: str = "adc_report"
    compose_with_attitude: bool = True
    remove_mean: bool = True
    about_y: AxisCalibration | None = None
    about_x: AxisCalibration | None = None
    thrust_model: str = "linear"
    thr_mdl_fac: float | None = None
    hover_thrust_noload: float | None = None
    length_offset_m: float = 0.0
    #: cells in series of the flight pack (battery.voltage checks plausibility by it); None: from the voltage
    battery_cells: int | None = None
    #: the vehicle's limits on the onboard runner's setpoints, from [limits] (control.limits)
    limits: VehicleLimits = field(default_factory=VehicleLimits)
    #: format-specific sections ([mavlink], [mcap], [csv]) kept as parsed
    sections: dict = field(default_factory=dict)
    #: the document as parsed, to write back with changes
    document: dict = field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def from_dict(cls, doc: dict, path: str | None = None) -> "Profile":
        def get(table: dict, key: str, kind, where: str, default=...):
            if key not in table:
                if default is ...:
                    raise DataError(f"profile key {where}{key} is missing", path)
                return default
            value = table[key]
            if kind is float and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
                raise DataError(f"profile key {where}{key} must be {kind.__name__}, got {value!r}", path)
            if kind is float and not math.isfinite(value):
                raise DataError(f"profile key {where}{key} must be a finite number, got {value!r}", path)
            return value

        def section(key: str) -> dict:
            value = doc.get(key, {})
            if not isinstance(value, dict):
                raise DataError(f"profile key {key} must be a table", path)
            return value

        def axis(table: dict, key: str) -> AxisCalibration | None:
            if key not in table:
                return None
            t = table[key]
            where = f"swing_sensor.{key}."
            if not isinstance(t, dict):
                raise DataError(f"profile key swing_sensor.{key} must be a table", path)
            _check_keys(t, where, CORE_KEYS[where], path)
            return AxisCalibration(
                channel_id=get(t, "channel_id", int, where),
                scale_deg=get(t, "scale_deg", float, where),
                offset_deg=get(t, "offset_deg", float, where),
                offset_rad=get(t, "offset_rad", float, where, 0.0),
            )

        _check_keys(doc, "", CORE_KEYS[""] + READER_SECTIONS, path)
        sensor, thrust, rigging, battery = section("swing_sensor"), section("thrust"), section("rigging"), section("battery")
        for where, table in (("swing_sensor.", sensor), ("thrust.", thrust), ("rigging.", rigging), ("battery.", battery)):
            _check_keys(table, where, CORE_KEYS[where], path)
        mass = get(doc, "vehicle_mass_kg", float, "")
        ts = get(doc, "ts", float, "", 0.03)
        if mass <= 0:
            raise DataError(f"profile key vehicle_mass_kg must be positive, got {mass}", path)
        if not 0.001 <= ts <= 1.0:
            raise DataError(f"profile key ts must be in [0.001, 1] s, got {ts}", path)
        model = get(thrust, "model", str, "thrust.", "linear")
        if model not in ("linear", "px4"):
            raise DataError(f"profile key thrust.model must be 'linear' or 'px4', got {model!r}", path)
        cells = get(battery, "cells", int, "battery.", None)
        if cells is not None and not 1 <= cells <= MAX_CELLS:
            raise DataError(f"profile key battery.cells must be in [1, {MAX_CELLS}], got {cells}", path)
        thr_mdl_fac = get(thrust, "thr_mdl_fac", float, "thrust.", None)
        if thr_mdl_fac is not None and not 0.0 <= thr_mdl_fac <= 1.0:
            raise DataError(f"profile key thrust.thr_mdl_fac must be in [0, 1], got {thr_mdl_fac}", path)
        hover_noload = get(thrust, "hover_thrust_noload", float, "thrust.", None)
        if hover_noload is not None and not 0.0 < hover_noload < 1.0:
            raise DataError(f"profile key thrust.hover_thrust_noload must be in (0, 1), got {hover_noload}", path)
        known = set(CORE_KEYS[""])
        return cls(
            name=get(doc, "name", str, "", "vehicle"),
            vehicle_mass_kg=mass,
            ts=ts,
            swing_source=get(sensor, "source", str, "swing_sensor.", "adc_report"),
            compose_with_attitude=get(sensor, "compose_with_attitude", bool, "swing_sensor.", True),
            remove_mean=get(sensor, "remove_mean", bool, "swing_sensor.", True),
            about_y=axis(sensor, "about_y"),
            about_x=axis(sensor, "about_x"),
            thrust_model=model,
            thr_mdl_fac=thr_mdl_fac,
            hover_thrust_noload=hover_noload,
            length_offset_m=get(rigging, "length_offset_m", float, "rigging.", 0.0),
            battery_cells=cells,
            limits=VehicleLimits.from_section(doc.get(LIMITS_SECTION, {}), path),
            sections={k: v for k, v in doc.items() if k not in known},
            document=doc,
        )

    def summary(self) -> dict:
        """What a table's metadata records of the profile."""
        return {"name": self.name, "vehicle_mass_kg": self.vehicle_mass_kg, "length_offset_m": self.length_offset_m}


def updated_document(document: dict, section: str, **values) -> dict:
    """A deep copy of a profile document with `values` set in its [section] (a calibration to write back)."""
    import copy

    document = copy.deepcopy(document)
    document.setdefault(section, {}).update(values)
    return document
