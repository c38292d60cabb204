"""What a log reader hands to the assembler: signals at their own rates, before resampling."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: canonical column groups; a reader delivers each group as one Signal
GROUPS: dict[str, tuple[str, ...]] = {
    "velocity": ("vn", "ve", "vd"),
    "velocity_sp": ("vn_sp", "ve_sp", "vd_sp"),
    "accel_sp": ("an_sp", "ae_sp", "ad_sp"),
    "swing": ("swing_n", "swing_e"),
    "hover_thrust": ("hover_thrust",),
    "attitude": ("qw", "qx", "qy", "qz"),
    "battery": ("battery_v",),
}
#: the joystick's calibrated angles [rad] about body y and body x, before composition
JOYSTICK = ("joystick_y", "joystick_x")


def group_of(column: str) -> str:
    for group, cols in GROUPS.items():
        if column in cols:
            return group
    raise KeyError(column)


@dataclass
class Signal:
    """Samples of one source at its own rate: `time` [s], increasing; `values` (n, len(columns)).
    Samples with a non-finite value (PX4's NaN setpoints on the ground) are dropped: to the
    resampler they are missing data, i.e. a gap."""

    time: np.ndarray
    values: np.ndarray
    columns: tuple[str, ...]
    source: str

    def __post_init__(self):
        self.time = np.asarray(self.time, dtype=np.float64)
        self.values = np.asarray(self.values, dtype=np.float64).reshape(len(self.time), len(self.columns))
        finite = np.isfinite(self.values).all(1) & np.isfinite(self.time)
        if not finite.all():
            self.time, self.values = self.time[finite], self.values[finite]
        if len(self.time) > 1 and np.any(np.diff(self.time) < 0):
            order = np.argsort(self.time, kind="stable")
            self.time, self.values = self.time[order], self.values[order]


@dataclass
class RawLog:
    """A log as read: signals keyed by group ("velocity", ..., "joystick"), plus what is known of it.

    `sources` names, per group, what in the log the reader would use (for --inspect and for
    error messages); `available` lists every topic/message the log holds; `conditions` are
    boolean Signals whose conjunction marks the flying span (for --segment auto); `grid` is a
    fixed time grid where the format already has one (thesis CSV).
    """

    format: str
    signals: dict[str, Signal] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)
    available: dict[str, float] = field(default_factory=dict)  # name -> rate [Hz]
    info: dict = field(default_factory=dict)
    conditions: list[Signal] = field(default_factory=list)
    height: Signal | None = None  # NED z [m] for --segment auto's slack-cable trims, where logged
    warnings: list[str] = field(default_factory=list)
    grid: np.ndarray | None = None
    #: readable span [s] of a truncated log (None if complete)
    readable_until: float | None = None
    ground_truth: dict | None = None
    #: group -> what the reader looked for and did not find (for error messages)
    expected: dict[str, str] = field(default_factory=dict)


def rate_hz(time: np.ndarray) -> float:
    """Mean sample rate [Hz] of a timestamp array."""
    if len(time) < 2 or time[-1] <= time[0]:
        return 0.0
    return float((len(time) - 1) / (time[-1] - time[0]))
