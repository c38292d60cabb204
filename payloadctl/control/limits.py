"""The vehicle's own limits on what the onboard runner commands (numpy only: the runner uses it).

They come from the vehicle (a profile's [limits] section, or run-controller's flags), never from
the file being flown: a controller file's own bounds may only be tighter. Each tick the runner
refuses a measurement outside its physical range (`table.physical_range`, the flight-table
loader's ranges) or a velocity reference beyond `speed_mps`, and bounds what it sends:

    shaped velocity setpoint v [m/s]:  |v| <= speed_mps,  |v_k - v_{k-1}| <= accel_mps2 ts
    acceleration setpoint a [m/s^2]:   |a| <= accel_mps2, |a_k - a_{k-1}| <= jerk_mps3 ts

(per horizontal axis). PX4's MPC_XY_VEL_MAX and MPC_ACC_HOR_MAX are the defaults of the first two.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields

import numpy as np

from ..constants import ACCEL_ABS_MAX, RATE_LIMIT_MAX
from ..errors import DataError
from ..linear import VELOCITY_OF
from ..table import physical_range

#: the velocity references the runner takes (bounded by the speed limit, not a physical range)
REFERENCES = tuple(reference for _, reference in VELOCITY_OF.values())

#: the largest horizontal speed [m/s] a vehicle's limits may allow
SPEED_ABS_MAX = 30.0
#: the profile section holding the limits (docs/formats.md)
SECTION = "limits"


@dataclass(frozen=True)
class VehicleLimits:
    """Per-axis bounds on the runner's horizontal setpoints: speed [m/s] (velocity references and
    shaped velocity setpoints), acceleration [m/s^2] (acceleration setpoints; the rate of a shaped
    velocity setpoint) and jerk [m/s^3] (the rate of an acceleration setpoint)."""

    speed_mps: float = 12.0  # PX4 MPC_XY_VEL_MAX
    accel_mps2: float = 5.0  # PX4 MPC_ACC_HOR_MAX
    jerk_mps3: float = RATE_LIMIT_MAX

    def __post_init__(self):
        for name, high in (("speed_mps", SPEED_ABS_MAX), ("accel_mps2", ACCEL_ABS_MAX), ("jerk_mps3", RATE_LIMIT_MAX)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value <= high:
                raise ValueError(f"vehicle limit {name} must be a number in (0, {high:g}], got {value!r}")
            object.__setattr__(self, name, float(value))

    @classmethod
    def from_section(cls, section, path: str | None = None) -> "VehicleLimits":
        """The limits of a profile's [limits] table (keys speed_mps, accel_mps2, jerk_mps3; any
        left out: the default); DataError naming the key and `path` otherwise."""
        if not isinstance(section, dict):
            raise DataError(f"profile key {SECTION} must be a table", path)
        known = [f.name for f in fields(cls)]
        for key in section:
            if key not in known:
                raise DataError(f"profile key {SECTION}.{key} is unknown (choose from {', '.join(known)})", path)
        try:
            return cls(**section)
        except ValueError as exc:
            raise DataError(f"profile key {SECTION}.{str(exc).removeprefix('vehicle limit ')}", path) from None

    def overridden(self, **values) -> "VehicleLimits":
        """These limits with those of `values` that are not None replaced (run-controller's flags)."""
        return dataclasses.replace(self, **{k: v for k, v in values.items() if v is not None})

    def check_reference(self, name: str, value: float) -> None:
        """DataError unless a velocity reference [m/s] is finite and within +-speed_mps."""
        if not (math.isfinite(value) and abs(value) <= self.speed_mps):
            raise DataError(f"reference {name} = {value:g} m/s is beyond the vehicle's speed limit "
                            f"{self.speed_mps:g} m/s")

    def check_signals(self, signals: dict) -> None:
        """DataError naming the first implausible signal: a velocity reference (vn_sp, ve_sp)
        beyond the speed limit, or a measurement outside its physical range (what the
        flight-table loader refuses)."""
        for name, value in signals.items():
            value = float(value)
            if name in REFERENCES:
                self.check_reference(name, value)
                continue
            low, high = physical_range(name)
            if not low <= value <= high:
                raise DataError(f"implausible measurement {name} = {value:g}, outside its physical range "
                                f"[{low:g}, {high:g}]")

    def bound_velocity(self, value, previous, ts: float) -> np.ndarray:
        """A velocity setpoint [m/s] within +-speed_mps and within accel_mps2 ts of `previous`."""
        step = self.accel_mps2 * ts
        v = np.clip(np.asarray(value, dtype=float), np.asarray(previous) - step, np.asarray(previous) + step)
        return np.clip(v, -self.speed_mps, self.speed_mps)

    def bound_acceleration(self, value, previous, ts: float) -> np.ndarray:
        """An acceleration setpoint [m/s^2] within +-accel_mps2 and within jerk_mps3 ts of `previous`."""
        step, previous = self.jerk_mps3 * ts, np.asarray(previous, dtype=float)
        a = np.minimum(np.maximum(np.asarray(value, dtype=float), previous - step), previous + step)
        return np.minimum(np.maximum(a, -self.accel_mps2), self.accel_mps2)  # np.clip's dispatch costs more
