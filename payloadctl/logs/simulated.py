"""What the log writers need from a SimResult: decimated sample indices, ADC counts, truth JSON."""

from __future__ import annotations

import json
import math

import numpy as np

from ..errors import SettingError
from ..profile import AxisCalibration, Profile

#: native rates of the Honeybee's PX4 logger profile [Hz] (real log noload-w0.5)
ULOG_RATES = {
    "vehicle_attitude": 200.0,
    "vehicle_local_position": 100.0,
    "adc_report": 100.0,
    "vehicle_local_position_setpoint": 50.0,
    "hover_thrust_estimate": 50.0,
    "vehicle_status": 1.0,
    "battery_status": 10.0,
}
#: telemetry (tlog, MCAP) stream rate [Hz]
TELEMETRY_RATE = 50.0


def sample_index(result, rate_hz: float, max_rate_hz: float | None = None) -> np.ndarray:
    """Indices of the 200 Hz log samples a stream of `rate_hz` (capped at max_rate_hz) keeps."""
    if max_rate_hz is not None:
        rate_hz = min(rate_hz, max_rate_hz)
    base = float(result.truth["params"]["rate_hz"])
    step = max(1, int(round(base / rate_hz)))
    return np.arange(0, len(result.log["time"]), step)


def timestamps_us(result, index: np.ndarray) -> np.ndarray:
    """Autopilot clock [us] of the given samples."""
    return np.round(result.log["time"][index] * 1e6).astype(np.int64)


def counts(angle: np.ndarray, axis: AxisCalibration) -> np.ndarray:
    """12-bit ADC counts whose calibration radians(scale*raw + offset_deg) - offset_rad gives `angle`."""
    raw = (np.degrees(angle + axis.offset_rad) - axis.offset_deg) / axis.scale_deg
    return np.clip(np.round(raw), 0, 4095).astype(np.int32)


def joystick_counts(result, profile: Profile, index: np.ndarray) -> dict[int, np.ndarray]:
    """{channel_id: counts} of the two joystick axes at the given samples."""
    if profile.about_y is None or profile.about_x is None:
        raise SettingError(f"profile {profile.name!r} lacks swing_sensor.about_y/about_x calibrations needed to write adc_report")
    return {
        profile.about_y.channel_id: counts(result.raw["joystick_about_y"][index], profile.about_y),
        profile.about_x.channel_id: counts(result.raw["joystick_about_x"][index], profile.about_x),
    }


def truth_json(result) -> str:
    """The ground truth as compact canonical JSON (sorted keys, no NaN)."""
    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v

    return json.dumps(clean(result.ground_truth()), sort_keys=True, separators=(",", ":"), allow_nan=False)
