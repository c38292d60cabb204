"""`--segment auto`: the airborne span (the longest in which every flying condition holds), its
take-off and landing, less the slack-cable ends."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DataError
from .raw import Signal


def longest_span(conditions: list[Signal]) -> tuple[float, float]:
    """(start, end) [s] of the longest run in which all boolean `conditions` hold, each held
    from one sample to the next (false before its first sample and after its last)."""
    if not conditions:
        raise DataError("automatic segmentation: the log holds no status topic or setpoint pattern to find the flight")
    times = np.unique(np.concatenate([c.time for c in conditions]))
    ok = np.ones(len(times), bool)
    for c in conditions:
        idx = np.searchsorted(c.time, times, side="right") - 1
        held = np.where(idx >= 0, c.values[np.clip(idx, 0, None), 0] != 0, False)
        held &= times <= c.time[-1]
        ok &= held
    if not ok.any():
        names = "; ".join(c.source for c in conditions)
        raise DataError(f"automatic segmentation: no span in which all of ({names}) hold")
    edges = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    k = int(np.argmax(times[stops] - times[starts]))
    return float(times[starts[k]]), float(times[stops[k]])


def bridge(time: np.ndarray, ok: np.ndarray, max_false_s: float) -> np.ndarray:
    """`ok` with its False runs that last at most `max_false_s` [s] between two True samples set True
    (PX4's position lock between stick inputs, the hover-thrust estimator's flickering validity)."""
    ok = np.asarray(ok, bool).copy()
    edges = np.diff(np.concatenate([[0], (~ok).astype(np.int8), [0]]))
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        if a > 0 and b < len(ok) and time[b] - time[a - 1] <= max_false_s:
            ok[a:b] = True
    return ok


TAKEOFF_M = 0.2  # [m] above the ground level: in the air (where no land detector says)
TAUT_M = 1.5  # [m] above the ground level: the payload hangs clear (cables up to about 1.3 m)


def ground_level(z: Signal) -> float | None:
    """The ground's NED z [m] in a log's local frame: PX4's origin (z = 0, where the estimator
    started, on the ground) or the lowest point flown if that is below it; None where the log never
    rises TAUT_M above it (a log that starts in the air and holds its height tells nothing of the ground)."""
    values = z.values[:, 0]
    ground = max(0.0, float(np.max(values)))
    return ground if float(np.min(values)) < ground - TAUT_M else None


def height_condition(z: Signal) -> Signal | None:
    """In the air: more than TAKEOFF_M above the ground level (None where it is unknown)."""
    ground = ground_level(z)
    if ground is None:
        return None
    return Signal(z.time, (z.values[:, 0] < ground - TAKEOFF_M)[:, None], ("ok",),
                  f"{z.source} more than {TAKEOFF_M:g} m above the ground")


@dataclass(frozen=True)
class FlightSpan:
    """What `--segment auto` keeps [s, the log's clock]: start..end; the take-off and landing
    inside the log (None where it starts or ends in the air); the seconds trimmed after take-off
    and before landing while the payload hung below TAUT_M (a slack cable); the conditions used."""

    start: float
    end: float
    take_off: float | None
    landing: float | None
    trimmed_start_s: float
    trimmed_end_s: float
    reason: str

    def to_dict(self) -> dict:
        r = lambda v: None if v is None else round(v, 6)  # noqa: E731
        return {"start": r(self.start), "end": r(self.end), "take_off": r(self.take_off), "landing": r(self.landing),
                "trimmed_start_s": r(self.trimmed_start_s), "trimmed_end_s": r(self.trimmed_end_s), "reason": self.reason}


def flight_span(conditions: list[Signal], z: Signal | None = None) -> FlightSpan:
    """The airborne span: the longest run of all `conditions` (take-off and landing where it begins
    after and ends before their data), trimmed at a take-off and a landing to where the vehicle is
    at least TAUT_M above the ground level of `z` (NED [m]), so the payload hangs on a taut cable."""
    t0, t1 = longest_span(conditions)
    take_off = t0 if t0 > max(c.time[0] for c in conditions) else None
    landing = t1 if t1 < min(c.time[-1] for c in conditions) else None
    start, end = t0, t1
    ground = ground_level(z) if z is not None else None
    if ground is not None and (take_off is not None or landing is not None):
        inside = (z.time >= t0) & (z.time <= t1)
        clear = np.flatnonzero(inside & (z.values[:, 0] <= ground - TAUT_M))
        if len(clear):
            start = float(z.time[clear[0]]) if take_off is not None else t0
            end = float(z.time[clear[-1]]) if landing is not None else t1
    names = "; ".join(c.source for c in conditions)
    reason = f"airborne ({names})"
    if start > t0 or end < t1:
        reason += f", less the slack-cable ends below {TAUT_M:g} m"
    return FlightSpan(start, end, take_off, landing, start - t0, t1 - end, reason)
